"""epimodel: an active vertex model with mechanochemical feedback (numba).

Simulations are rendered to :class:`epitool.Movie` objects and analysed by the identical
epitool pipeline. Entry points: :class:`Scene` (``Scene.from_toml``), :func:`simulate`
-> :class:`Trajectory`; the mesh (:func:`voronoi_mesh`, :func:`hexagonal_mesh`,
:func:`check_invariants`) and mechanics (:func:`energy`, :func:`forces`,
:func:`t1_transitions`) are public for tests and analysis. See docs/model.md.
"""

__version__ = "0.1.0"

from .effects import EFFECTS, Effect, Motility  # noqa: E402
from .mechanics import (Workspace, energy, folded_vertices, force_t1, forces, geometry,  # noqa: E402
                        node_switch, rewrap, t1_transitions)
from .mesh import (InvariantError, Mesh, box_for, cell_centroids, check_invariants,  # noqa: E402
                   hexagonal_mesh, voronoi_mesh)
from .scene import Scene  # noqa: E402
from .simulate import SimulationError, State, StepSizeError, advance, simulate  # noqa: E402
from .store import Trajectory  # noqa: E402
