"""Exception types. Every message names what was wrong and what to do about it."""


class BiomechEkfError(Exception):
    """Base class of every error this package raises on purpose."""


class ModelError(BiomechEkfError):
    """A model file (YAML, URDF, marker set, IMU set) cannot be used as given."""


class ConfigError(BiomechEkfError):
    """A parameter or parameter file is invalid."""


class CalibrationError(BiomechEkfError):
    """A calibration cannot be computed or does not match the model."""


class BagError(BiomechEkfError):
    """A rosbag2 recording lacks what is needed or holds data that cannot be right."""


class MeasurementError(BiomechEkfError):
    """A single measurement is invalid (rejected and counted, never fatal for a stream)."""
