"""Column names shared by every epitool table.

One module defines the vocabulary; every other module imports the names from here so a
rename happens in one place. Positions ``y``, ``x`` and lengths/areas are in physical units
(µm for microscopy, model length units for simulations, pixels when the pixel size is
unknown); the unit travels in the table's ``attrs`` (``df.attrs["space_unit"]``).
"""

from __future__ import annotations

# identifiers
FRAME = "frame"
LABEL = "label"
TRACK_ID = "track_id"
PARENT_TRACK_ID = "parent_track_id"
GENERATION = "generation"

# positions and geometry (cell table)
Y = "y"
X = "x"
AREA = "area"
PERIMETER = "perimeter"
SHAPE_INDEX = "shape_index"
MAJOR_AXIS = "major_axis"
MINOR_AXIS = "minor_axis"
ORIENTATION = "orientation"
ASPECT_RATIO = "aspect_ratio"
ASPHERICITY = "asphericity"
N_NEIGHBORS = "n_neighbors"
TOUCHES_BORDER = "touches_border"
MEAN_PREFIX = "mean_"  # mean_<channel>, one column per intensity channel

CELL_COLUMNS = (
    FRAME, LABEL, Y, X, AREA, PERIMETER, SHAPE_INDEX, MAJOR_AXIS, MINOR_AXIS,
    ORIENTATION, ASPECT_RATIO, ASPHERICITY, N_NEIGHBORS, TOUCHES_BORDER,
)

# contact table
FOCAL = "focal"
NEIGHBOR = "neighbor"
LENGTH = "length"
CONTACT_COLUMNS = (FRAME, FOCAL, NEIGHBOR, LENGTH)

# time
TIME = "time"


def mean_column(channel: str) -> str:
    """Name of the mean-intensity column of ``channel`` in the cell table."""
    return f"{MEAN_PREFIX}{channel}"

# --- tracking and dynamics (issue 4) ---
LINK_IOU = "link_iou"          # IoU of a cell with its predecessor in the track (tracking)
VY = "vy"                      # velocity components, space unit per time unit
VX = "vx"
SPEED = "speed"
LAG = "lag"                    # lag in frames
LAG_TIME = "lag_time"          # lag in time units
MSD = "msd"
MSD_STD = "msd_std"
Q = "q"                        # overlap function Q(lag)
Q_STD = "q_std"
FS = "fs"                      # self-intermediate scattering function Fs(k, lag)
FS_STD = "fs_std"
N_ORIGINS = "n_origins"        # number of time origins averaged
N_PAIRS = "n_pairs"            # number of (cell, origin) displacements averaged
T_ORIGIN = "t_origin"          # first frame of an ageing window of time origins
