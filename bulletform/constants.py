"""Physical constants of the P3-DX-shaped robot and the paper's task parameters (SI units)."""

WHEEL_SEPARATION_M = 0.331  # paper's l, distance between left and right wheels
WHEEL_RADIUS_M = 0.0975  # P3-DX drive wheel radius
MAX_WHEEL_SPEED_MPS = 1.2  # P3-DX top speed; action 1.0 maps to this
FOOTPRINT_RADIUS_M = 0.2967  # half-diagonal of the 0.455 x 0.381 m footprint
BODY_TOP_M = 0.237  # top of the body above ground
ROBOT_TOP_M = 0.3087  # top of the VLP-16 above ground
LIDAR_HEIGHT_M = 0.275  # VLP-16 optical centre above ground
D_STAR_M = 2.0  # paper's desired inter-robot distance d*
DT_S = 0.05  # control period
START_RADIUS_M = 5.0  # paper: random starts uniform in a disc of this radius
START_DENSITY_ROBOTS = 20  # above this many robots the start disc grows as sqrt(N / 20)
MIN_START_SEPARATION_M = 0.65  # random starts keep footprints apart by this much
TRIANGULATION_EXPERTS = ("lattice", "paper", "switched")  # the triangulation teachers, tasks.py
