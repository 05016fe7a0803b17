"""IMU-to-segment calibration: static pose (clusters, IMU orientation or gravity), functional
movement (Wahba + lever-arm least squares), the calibration file, and a rosbag2 front end.

Typical use::

    static = calibrate_static(model, window.marker_frames, window.imu_samples)
    calib = combine(model, static)                      # or with a functional result
    save_calibration(calib, "calibration.yaml")
    calib = load_calibration("calibration.yaml", model)
    calibrated_model, gyro_bias, warnings = calib.apply(model)   # what the node and replay run

or all at once from a recording: :func:`calibrate_bag`.
"""

from biomech_ekf.calibration.calibration_file import (
    Calibration,
    ImuCalibration,
    MarkerPlacement,
    load_calibration,
    save_calibration,
)
from biomech_ekf.calibration.from_bag import calibrate_bag
from biomech_ekf.calibration.functional import FunctionalConfig, FunctionalResult, calibrate_functional
from biomech_ekf.calibration.static import StaticConfig, StaticResult, calibrate_static, combine, fit_rigid
from biomech_ekf.calibration.windows import CalibrationWindow, WindowCollector, collect_window

__all__ = [
    "Calibration",
    "CalibrationWindow",
    "FunctionalConfig",
    "FunctionalResult",
    "ImuCalibration",
    "MarkerPlacement",
    "StaticConfig",
    "StaticResult",
    "WindowCollector",
    "calibrate_bag",
    "calibrate_functional",
    "calibrate_static",
    "collect_window",
    "combine",
    "fit_rigid",
    "load_calibration",
    "save_calibration",
]
