"""vorcal: VOR calibration by an airborne integrated navigation system."""

__version__ = "0.1.0"
