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

# spatial statistics (contacts -> Moran / LISA / correlogram; epitool.spatial)
VALUE = "value"                # the analysed per-cell value
Z = "z"                        # value minus the mean of the valid cells of the frame
LAG = "lag"                    # spatial lag of z: mean z of the valid neighbours
N_VALID_NEIGHBORS = "n_valid_neighbors"
II = "Ii"                      # local Moran I_i (the paper's formula, n-1 variance)
EII = "EIi"                    # analytic E[I_i] under lisa(moments=...) (conditional default)
VII = "VIi"                    # analytic Var[I_i]
ZII = "ZIi"                    # (I_i - E[I_i]) / sqrt(Var[I_i])
P_NORM = "p_norm"              # two-sided normal-approximation p
P_SIM = "p_sim"                # permutation pseudo p (folded or two-sided rule)
Q_SIM = "q_sim"                # Benjamini-Hochberg adjusted p_sim (fdr=True)
QUADRANT = "quadrant"          # HH, LH, LL, HL (Moran scatter quadrant)
CLUSTER = "cluster"            # HH, LL, HL, LH or NS (not significant)
RIM = "rim"                    # HH / LL / mixed: cell touching an HH / LL core
STATUS = "status"              # ok, missing (NaN value), island (no valid neighbour)
MORAN_I = "I"
MORAN_EI = "EI"
VI_NORM = "VI_norm"
VI_RAND = "VI_rand"
Z_NORM = "z_norm"
Z_RAND = "z_rand"
P_RAND = "p_rand"
N_CELLS = "n"                  # cells entering a statistic
N_ISLANDS = "n_islands"
N_MISSING = "n_missing"
ORDER = "order"                # neighbour order (shortest-path distance) in a correlogram

# --- oscillations (grid signals -> wavelet ridge; epitool.oscillations, issue 5) ---
TILE = "tile"                  # grid tile id (row-major), or the signal id of a track signal
TILE_ROW = "tile_row"
TILE_COL = "tile_col"
PERIOD = "period"              # instantaneous (ridge) period, time units
POWER = "power"                # wavelet power normalised by the signal variance
AMPLITUDE = "amplitude"        # ridge amplitude estimate, signal units
PHASE = "phase"                # ridge phase in [0, 2*pi)
IN_COI = "in_coi"              # ridge point inside the cone of influence (edge-affected)
DOMINANT_PERIOD = "dominant_period"  # peak period of the time-averaged wavelet spectrum
MEAN_POWER = "mean_power"      # ridge power averaged over the signal length (pyBOAT rhythmicity)
CONSTANT = "constant"          # the signal has zero variance: powers are NaN
N_MASKED = "n_masked"          # time points without usable data (long gaps, outside the span)

# --- vertex-model simulations (epimodel, issue 6) ---
STEP = "step"                  # integration step of a recorded frame
CELL_ID = "cell_id"            # stable simulation cell id (label = cell_id + 1 in rendered masks)
X_UNWRAPPED = "x_unwrapped"    # centroid followed across periodic boundaries (for MSD)
Y_UNWRAPPED = "y_unwrapped"
PRESSURE = "pressure"          # -tr(force-moment tensor) / (2 A)
SIGMA_XX = "sigma_xx"          # force-moment tensor sum_i r_i (x) f_i (SI S53-S54)
SIGMA_XY = "sigma_xy"
SIGMA_YX = "sigma_yx"
SIGMA_YY = "sigma_yy"
PREF_AREA = "A0"               # preferred area of the cell at this frame
PREF_PERIMETER = "P0"          # preferred perimeter
ENERGY = "energy"
MEAN_SHAPE_INDEX = "mean_shape_index"
PRESSURE_STD = "pressure_std"  # pressure fluctuations: standard deviation over cells
N_T1 = "n_t1"                  # T1 transitions since the previous recorded frame
N_NODE_SWITCH = "n_node_switch"
EVENT_KIND = "kind"

# --- epimodel effect fields (issue 7): per-cell columns of Trajectory.cells ---
POLARITY = "theta"             # motility polarity angle (motility, motility_mcfl1)
ERK_REGULATOR = "M"            # MCFL-II Brusselator: MEK-like regulator of ERK
ERK = "E"                      # MCFL-II ERK level
ERK_DEGRADER = "D"             # MCFL-II degrader of ERK (raised by compression)
CYCLIN = "cyclin"              # division clock, time units since birth
PARENT_ID = "parent_id"        # cell_id of the mother (-1 for initial cells)
