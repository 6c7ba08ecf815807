"""The :class:`Effect` base class: what a pluggable effect declares and what the stepper calls.

An effect adds per-cell state, a force contribution and/or a state update to the vertex
model. It is a dataclass whose fields are its float parameters (the keys of its
``[effects.<name>]`` scene table) plus class attributes that tell the stepper generator
(:mod:`epimodel.stepper`) which numba kernels to call. The stepper is generated from exactly
the effects a scene lists, so an absent effect costs nothing at run time.

This module holds only the base class; the shipped effects live in :mod:`epimodel.effects`
(motility), :mod:`epimodel.feedback` (MCFL-I, MCFL-II, coupled motility) and
:mod:`epimodel.division`, and the name -> class table in :mod:`epimodel.registry`.

Units: lengths in model units (the square root of the mean cell area at density 1), time in
model time units (1 unit = 2 min), forces in energy per length (``dr/dt = F / zeta``).
Arrays passed to the kernels (C cells, V vertices, H half-edges; layout in
:mod:`epimodel.mesh`):

* ``F`` (V, 2) float64: vertex forces; a force kernel *adds* to it;
* ``pos`` (V, 2) float64: vertex positions (not wrapped into the box between checks);
* ``he_origin``, ``he_next``, ``he_cell`` (H,) int32: the vertex each half-edge leaves, the
  next half-edge counter-clockwise around the same cell, the cell on its left;
* ``cell_he`` (C,) int32: one half-edge of each cell;
* ``dvec`` (H, 2), ``elen`` (H,) float64: edge vectors and lengths (current only for an
  effect that sets ``uses_edges``);
* ``area``, ``perim`` (C,) float64: cell areas and perimeters of the current geometry;
* ``A0``, ``P0`` (C,) float64: preferred areas and perimeters (an update may change them);
* ``noise`` (C, k) float64: the step's standard normals, k the sum of the effects' ``noise``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields as dc_fields
from typing import ClassVar

import numpy as np


@dataclass
class Effect:
    """Base class of the pluggable effects (subclass it as a ``@dataclass``).

    The dataclass fields are the effect's parameters: floats (or ints) passed to its kernels,
    in field order, after its per-cell state arrays. The class attributes below declare the
    kernels; all have inert defaults, so an effect overrides only what it uses.

    Attributes
    ----------
    name : str
        Key of the effect in the scene's ``[effects]`` table and in
        :data:`epimodel.registry.EFFECTS`.
    fields : tuple of str
        Names of the effect's per-cell float64 state arrays, each (C,). They are created by
        :meth:`init_fields`, kept in the simulation state as ``state.fields["e{i}_{name}"]``
        (``i``: the effect's position in the scene), checkpointed, recorded per frame as
        columns of ``Trajectory.cells`` and passed to both kernels, in this order, before the
        parameters.
    noise : int
        Number of standard normal numbers the update kernel consumes per cell per step. The
        driver (:func:`epimodel.simulate.advance`) draws them for a whole block from the
        run's seeded generator, so a run and a resumed run are bit-identical.
    module : str
        Dotted name of the module that defines the kernels named by ``force`` and
        ``update``; the generated stepper imports them from there, and its cache key hashes
        that module's source (so an edited kernel recompiles). Default
        ``"epimodel.effects"``: a subclass whose kernels live elsewhere must set it.
    force : str or None
        Name of a numba (``@njit``) function in ``module`` with the signature
        ``force(F, pos, he_origin, he_next, he_cell, cell_he, dvec, elen, area, perim,
        *fields, *params)`` that *adds* the effect's vertex forces to ``F`` (V, 2) and
        returns nothing. The stepper calls it at every force evaluation (every step, every
        mechanical sub-step, both Heun stages), right after the vertex-model forces, with
        ``area``/``perim`` computed at the positions being evaluated. ``None``: no force.
    uses_edges : bool
        ``True`` if the force kernel reads ``dvec``/``elen``. The serial stepper computes
        geometry and forces in one walk per cell and then does not keep those arrays
        current; such an effect makes it use the separate geometry and force kernels
        instead (slower at large N). Default ``False``: the shipped effects walk the cells
        (``cell_he``/``he_next``) and read per-cell arrays only.
    update : str or None
        Name of a numba function in ``module`` with the signature
        ``update(dt, noise, k0, area, perim, A0, P0, *fields, *params)`` that advances the
        effect's state by one step of ``dt`` in place and returns nothing. ``noise`` is the
        step's (C, k_total) array of standard normals; the effect's columns are
        ``k0 .. k0 + self.noise - 1`` (effects take their columns in scene order).
        ``area``/``perim`` are those of the step's last force evaluation (Euler: the
        positions at the start of the step; Heun: the predictor's). The kernel may change
        ``A0``/``P0`` (the feedback loops do). Called once per step, after the move.
        ``None``: no update.
    cell_force : str or None
        Optional per-cell form of ``force``: an ``@njit(inline="always")`` function in
        ``module``, ``cell_force(c, A, P, *fields, *params) -> (fx, fy)``, the vector the
        effect adds to every vertex of cell ``c`` (``A``, ``P`` its current area and
        perimeter). With it the stepper adds the force inside its own cell walks instead of
        calling ``force`` (one walk less per evaluation); ``force`` must give the same
        numbers (it is used where the per-cell form does not apply). ``None``: only ``force``.
    cell_update : str or None
        Optional per-cell form of ``update``: ``cell_update(c, dt, noise, k0, area, perim,
        A0, P0, *fields, *params)`` does the update of cell ``c`` alone with the same
        operations (results bit-identical), so the threaded stepper can run it in its cell
        pass. The threaded two-region loop applies only when every effect that has a
        ``force``/``update`` also has these forms (:mod:`epimodel.stepper`).
    changes_topology : bool
        ``True`` for an effect that adds or removes cells (division). Such an effect has an
        integer parameter ``every`` and implements :meth:`topology_hook`, which
        :mod:`epimodel.simulate` runs between stepper blocks at every multiple of
        ``every`` steps (blocks are cut to end there, so resumed runs stay identical).
    """

    name: ClassVar[str] = ""
    fields: ClassVar[tuple] = ()
    noise: ClassVar[int] = 0
    module: ClassVar[str] = "epimodel.effects"
    force: ClassVar[str | None] = None
    uses_edges: ClassVar[bool] = False
    update: ClassVar[str | None] = None
    cell_force: ClassVar[str | None] = None
    cell_update: ClassVar[str | None] = None
    changes_topology: ClassVar[bool] = False

    def inherit(self, name: str, value: float) -> None:
        """Set parameter ``name`` from another effect of the scene (e.g. ``Ahat`` of MCFL-I).

        The value is used by the run, but :meth:`scene_params` leaves it out, so a scene
        written back and re-read (``Scene.with_overrides``, a sweep over the other effect's
        parameter) inherits it again instead of keeping the old value.
        """
        setattr(self, name, float(value))
        self.__dict__.setdefault("_inherited", set()).add(name)

    def scene_params(self) -> dict:
        """The parameters as written to a scene file: every field but the inherited ones."""
        skip = self.__dict__.get("_inherited", ())
        return {f.name: getattr(self, f.name) for f in dc_fields(self) if f.name not in skip}

    def params(self) -> tuple:
        """The parameter values passed to the kernels, in field order.

        Returns
        -------
        tuple of float
            One value per dataclass field (see :meth:`param_names`). A subclass may
            override it to resolve derived defaults (e.g. ``Mcfl2`` turns a NaN ``E0`` into
            the Brusselator fixed point); the length must stay that of :meth:`param_names`.
        """
        return tuple(float(getattr(self, f.name)) for f in dc_fields(self))

    @classmethod
    def param_names(cls) -> tuple:
        """Names of the kernel parameters, in field order.

        Returns
        -------
        tuple of str
            The dataclass field names, in the order :meth:`params` passes their values to
            the kernels (after the effect's field arrays, ``stepper.effect_args``).
        """
        return tuple(f.name for f in dc_fields(cls))

    def init_fields(self, n_cells: int, rng: np.random.Generator) -> dict:
        """Initial per-cell state of a new run (not called on resume: state is restored).

        Parameters
        ----------
        n_cells : int
            Number of cells C of the initial mesh.
        rng : numpy.random.Generator
            The run's generator (seeded by ``run.seed``), shared by all effects in scene
            order; draw from it (not from a new generator) so runs are reproducible.

        Returns
        -------
        dict
            ``{field name: (C,) array}`` for every name in :attr:`fields` (converted to
            contiguous float64 by the caller). The base class has no fields and returns
            ``{}``.
        """
        return {}

    def validate(self) -> None:
        """Check the parameters on their own; called by :meth:`epimodel.Scene.validate`.

        Raises
        ------
        epitool.errors.InputError
            A one-line message naming the ``effects.<name>`` key and the bad value.
        """

    def validate_scene(self, scene) -> None:
        """Cross-effect checks (e.g. an effect that requires another one listed before it).

        Called by :meth:`epimodel.Scene.validate` after every effect's :meth:`validate`.

        Parameters
        ----------
        scene : epimodel.Scene
            The whole scene (its ``effects`` dict is in scene order).

        Raises
        ------
        epitool.errors.InputError
            When the combination of effects or their parameters is inconsistent.
        """

    def topology_hook(self, st, index: int) -> np.ndarray:
        """Change the tissue's topology between blocks (only if :attr:`changes_topology`).

        Parameters
        ----------
        st : epimodel.State
            The simulation state, changed in place: the hook may replace ``st.mesh`` and
            ``st.ws`` and must then resize every per-cell array (``K``, ``A0``, ``G``,
            ``P0``, ``fields``, the centroid trackers) to the new cell count.
        index : int
            The effect's position in the scene (its state arrays are
            ``st.fields[f"e{index}_{field}"]``).

        Returns
        -------
        numpy.ndarray
            The events (n, 6) int64 it logged (step, kind, four cell ids); (0, 6) if none.
        """
        return np.zeros((0, 6), np.int64)
