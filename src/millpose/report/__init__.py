"""Figures, HTML report and robot-program export, all from result documents."""

# the figures' defaults, here so that the command line reads them without importing matplotlib
DEFAULT_MAP_STEP_DEG = 2.0  # alpha step of the report's maps
DEFAULT_MAP_STEP_MM = 10.0  # rail step of the report's maps
FORMATS = ("png", "svg", "pdf")  # figure files
