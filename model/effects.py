"""Self-propulsion: the :class:`Motility` effect (and, for compatibility, :class:`Effect`).

The effect protocol (what an effect declares, which kernels the stepper calls, when and with
which arrays) is documented on :class:`epimodel.effect.Effect`; the table of effects by scene
name is :data:`epimodel.registry.EFFECTS`. The other shipped effects are in
:mod:`epimodel.feedback` and :mod:`epimodel.division`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from epitool.errors import InputError

from .effect import Effect
from .kernels import _sincos

__all__ = ["Effect", "Motility"]


# --- motility -------------------------------------------------------------------------

@njit(inline="always")
def _motility_force_cell(c, A, P, theta, v0, Dr):
    # each vertex belongs to exactly three cells: the mean of v0 p over them is the sum of
    # v0 p_c / 3 over the cells c it belongs to (the stepper adds it in its own walk)
    s = v0 / 3.0
    sn, cs = _sincos(theta[c])
    return s * cs, s * sn


@njit(inline="always")
def _motility_update_cell(c, dt, noise, k0, area, perim, A0, P0, theta, v0, Dr):
    # the same operations as _motility_update for one cell (bit for bit)
    amp = math.sqrt(2.0 * Dr * dt)
    theta[c] += amp * noise[c, k0]


@njit(cache=True)
def _motility_force(F, pos, he_origin, he_next, he_cell, cell_he, dvec, elen, area, perim,
                    theta, v0, Dr):
    # the whole-array form of the protocol (the stepper uses _motility_force_cell)
    for c in range(cell_he.shape[0]):
        fx, fy = _motility_force_cell(c, area[c], perim[c], theta, v0, Dr)
        h0 = cell_he[c]
        h = h0
        while True:
            a = he_origin[h]
            F[a, 0] += fx
            F[a, 1] += fy
            h = he_next[h]
            if h == h0:
                break


@njit(cache=True)
def _motility_update(dt, noise, k0, area, perim, A0, P0, theta, v0, Dr):
    amp = math.sqrt(2.0 * Dr * dt)
    for c in range(theta.shape[0]):
        theta[c] += amp * noise[c, k0]


@dataclass
class Motility(Effect):
    """Self-propulsion (SI eq. S47-S48, cellGPU convention).

    Each cell has a polarity angle ``theta`` with ``d theta = sqrt(2 Dr) dW``; vertex i
    is pushed by the mean of ``v0 (cos theta, sin theta)`` over its three cells.
    Initial angles are uniform in [0, 2 pi), drawn from the run's generator (``run.seed``).

    Parameters
    ----------
    v0 : float
        Self-propulsion speed (model length per model time unit, at unit friction).
    Dr : float
        Rotational diffusion constant of the polarity (per model time unit).
    """

    v0: float = 0.125
    Dr: float = 0.5

    name: ClassVar[str] = "motility"
    module: ClassVar[str] = "epimodel.effects"
    fields: ClassVar[tuple] = ("theta",)
    noise: ClassVar[int] = 1
    force: ClassVar[str | None] = "_motility_force"
    update: ClassVar[str | None] = "_motility_update"
    # per-cell forms for the stepper's fused walks (epimodel.stepper: "Per-cell effect hooks")
    cell_force: ClassVar[str | None] = "_motility_force_cell"
    cell_update: ClassVar[str | None] = "_motility_update_cell"

    def init_fields(self, n_cells, rng):
        return {"theta": rng.uniform(0.0, 2.0 * np.pi, n_cells)}

    def validate(self):
        if not (self.v0 >= 0 and self.Dr >= 0 and math.isfinite(self.v0) and math.isfinite(self.Dr)):
            raise InputError(f"effects.motility: v0 and Dr must be finite and >= 0 (got {self.v0}, {self.Dr})")
