"""What ``phgs synth`` makes unless told otherwise, in a module that loads nothing, so that
the command line reads these without importing the generator."""

PRESETS = ("flash3d", "sharp")
DEFAULT_PRESET = "flash3d"
DEFAULT_SIZE = (256, 384)  # (height, width), RealEstate10K as Flash3D evaluates it
DEFAULT_FIT_STEPS = 24
DEFAULT_TARGETS = 4
