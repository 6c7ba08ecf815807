"""Pluggable effects: per-cell state, an update kernel and a force contribution.

An effect is a dataclass whose fields are its (float) parameters, plus class attributes
that tell the stepper generator (:mod:`epimodel.stepper`) how to call it:

``name``
    key in the scene's ``[effects]`` table.
``fields``
    names of its per-cell float64 state arrays (C,); created by :meth:`Effect.init_fields`,
    stored in the simulation state, checkpointed and recorded per frame.
``noise``
    number of standard normal numbers it consumes per cell per step (drawn by the driver
    from the run's seeded Generator, so runs and resumed runs are bit-identical).
``force``
    name of a numba function in :attr:`module` with signature
    ``force(F, pos, he_origin, he_next, he_cell, cell_he, dvec, elen, area, perim, *fields,
    *params)`` that
    *adds* its vertex forces to ``F`` (V, 2); or ``None``.
``uses_edges``
    ``True`` if the force kernel reads the per-half-edge arrays ``dvec``/``elen``. The
    serial stepper's hot loop computes geometry and forces in one walk per cell and does
    not keep those arrays current, so such an effect makes it fall back to the separate
    geometry and force kernels (default ``False``: the shipped effects read only cell
    walks and per-cell arrays).
``update``
    name of a numba function with signature
    ``update(dt, noise, k0, area, perim, A0, P0, *fields, *params)`` advancing the state
    one step (``noise`` (C, k_total), its columns ``k0 .. k0 + self.noise``); may change
    ``A0``/``P0`` (the feedback loops of the next issue do); or ``None``.

The stepper is generated from exactly the listed effects: absent effects cost nothing.
A topology-changing effect (division) additionally needs a hook between blocks
(``topology_hook``, run by :mod:`epimodel.simulate`; see docs/model.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields as dc_fields
from typing import ClassVar

import numpy as np
from numba import njit

try:
    from epitool.errors import InputError
except Exception:  # pragma: no cover
    class InputError(ValueError):
        pass


@dataclass
class Effect:
    name: ClassVar[str] = ""
    fields: ClassVar[tuple] = ()
    noise: ClassVar[int] = 0
    module: ClassVar[str] = "epimodel.effects"
    force: ClassVar[str | None] = None
    uses_edges: ClassVar[bool] = False
    update: ClassVar[str | None] = None

    def params(self) -> tuple:
        return tuple(float(getattr(self, f.name)) for f in dc_fields(self))

    @classmethod
    def param_names(cls) -> tuple:
        return tuple(f.name for f in dc_fields(cls))

    def init_fields(self, n_cells: int, rng: np.random.Generator) -> dict:
        return {}

    def validate(self) -> None:
        pass


# --- motility -------------------------------------------------------------------------

@njit(cache=True)
def _motility_force(F, pos, he_origin, he_next, he_cell, cell_he, dvec, elen, area, perim,
                    theta, v0, Dr):
    # each vertex belongs to exactly three cells: the mean of v0 p over them is the sum of
    # v0 p_c / 3 over the cells c it belongs to (one sincos per cell, then a walk)
    s = v0 / 3.0
    for c in range(cell_he.shape[0]):
        fx = s * math.cos(theta[c])
        fy = s * math.sin(theta[c])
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
    Initial angles are uniform in [0, 2 pi) from the run's seed.
    """

    v0: float = 0.125
    Dr: float = 0.5

    name: ClassVar[str] = "motility"
    fields: ClassVar[tuple] = ("theta",)
    noise: ClassVar[int] = 1
    force: ClassVar[str | None] = "_motility_force"
    update: ClassVar[str | None] = "_motility_update"

    def init_fields(self, n_cells, rng):
        return {"theta": rng.uniform(0.0, 2.0 * np.pi, n_cells)}

    def validate(self):
        if not (self.v0 >= 0 and self.Dr >= 0 and math.isfinite(self.v0) and math.isfinite(self.Dr)):
            raise InputError(f"effects.motility: v0 and Dr must be finite and >= 0 (got {self.v0}, {self.Dr})")


#: effect classes by scene name; the next issue registers mcfl1, mcfl2, division here
EFFECTS: dict[str, type[Effect]] = {"motility": Motility}

from .feedback import FeedbackMotility, Mcfl1, Mcfl2  # noqa: E402
from .division import Division  # noqa: E402

EFFECTS.update({"motility_mcfl1": FeedbackMotility, "mcfl1": Mcfl1, "mcfl2": Mcfl2,
                "division": Division})
