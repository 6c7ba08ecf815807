"""epimodel: an active vertex model with mechanochemical feedback (numba).

Simulations are rendered to :class:`epitool.Movie` objects and analysed by the identical
epitool pipeline. Entry points: :class:`Scene` (``Scene.from_toml``), :func:`simulate`
-> :class:`Trajectory` -> :func:`render` (an epitool Movie); the effects (:class:`Motility`,
:class:`Mcfl1`, :class:`Mcfl2`, :class:`FeedbackMotility`, :class:`Division`; their base
class and protocol :class:`Effect`, the table by scene name :data:`EFFECTS`); the mesh
(:func:`voronoi_mesh`, :func:`hexagonal_mesh`, :func:`check_invariants`) and mechanics
(:func:`energy`, :func:`forces`, :func:`t1_transitions`) are public for tests and analysis.
See docs/model.md.
"""

from epitool._version import __version__  # noqa: E402  (released together)

from .effect import Effect  # noqa: E402
from .effects import Motility  # noqa: E402
from .registry import EFFECTS  # noqa: E402
from .mechanics import (Workspace, energy, folded_vertices, force_t1, forces, geometry,  # noqa: E402
                        node_switch, rewrap, t1_transitions)
from .mesh import (InvariantError, Mesh, box_for, cell_centroids, check_invariants,  # noqa: E402
                   hexagonal_mesh, voronoi_mesh)
from .scene import Scene  # noqa: E402
from .simulate import SimulationError, State, StepSizeError, advance, simulate  # noqa: E402
from .store import Trajectory  # noqa: E402
from .feedback import FeedbackMotility, Mcfl1, Mcfl2  # noqa: E402
from .division import Division, divide_cells  # noqa: E402
from .render import render, render_frames  # noqa: E402
from .sweep import sweep  # noqa: E402
