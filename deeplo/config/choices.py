"""Named choices that several commands offer: trajectory alignments, baselines, and the loss landscape's axes."""

ALIGNMENTS = ("none", "se3", "sim3", "posyaw")
BASELINES = ("identity", "constant-velocity", "stereo-vo", "kiss-icp", "alignment")
AXES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw")
DEFAULT_RANGE = (0.5, 0.5, 0.5, 2.0, 2.0, 2.0)  # +- m, m, m, deg, deg, deg
DEFAULT_STEP = (0.01, 0.01, 0.01, 0.05, 0.05, 0.05)
DEFAULT_SLICES = (("dx", "dy"), ("dpitch", "dyaw"))
