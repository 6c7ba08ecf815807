"""epitool: analysis of epithelial monolayer movies.

Label masks or raw images in; per-cell tables, contact graphs, Moran/LISA maps, tracks,
glassy-dynamics observables and oscillation spectra out. See README.md for a tour.
"""

from ._version import __version__  # noqa: E402

from .errors import EpitoolWarning, InputError  # noqa: E402
from .movie import FrameStack, Movie  # noqa: E402
from .io import read_movie, write_tiff  # noqa: E402
from .measure import measure_cells  # noqa: E402
from .segmentation import match_scores, segment  # noqa: E402
from .contacts import contacts, to_weights  # noqa: E402
from .spatial import correlogram, lisa, moran  # noqa: E402
from .tracking import lineage, relabel, track, track_cells, write_tracked_labels  # noqa: E402
from .dynamics import (ageing, heterogeneity_size, lag_statistics, msd, overlap,  # noqa: E402
                       self_intermediate, structure_factor, velocities, velocity_field)
from .trackio import link_centroids, read_trackmate_xml, read_tracks_csv  # noqa: E402
from .oscillations import (compare_classes, ensemble_dynamics, fourier_power, grid_signals,  # noqa: E402
                           sinc_detrend, summarize, tile_contacts, tile_values, track_signals,
                           wavelet)
from .pipeline import Analysis, AnalysisConfig, analyze  # noqa: E402
from . import stages  # noqa: E402  (run_<stage>, <Stage>Settings, write_<stage>)
