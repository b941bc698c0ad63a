"""Hand-eye calibration of the wrist camera: ChArUco board, detection, solve, validation, file I/O.

Public API (other code reads the mount only through the loader)::

    load_calibration(path="calib/handeye.yaml") -> Calibration   # validates; CalibrationError on any problem
    save_calibration(cal, path, force=False)                      # atomic; keeps a better file unless force
    Calibration(T_flange_cam, intrinsics, method, residuals, n_poses, timestamp, source, path)
        .T_base_cam(T_base_flange) -> 4x4
        .source                                                  # "real" or "mock": refuse a mock file on the real arm

Heavy parts (OpenCV detection and solve) live in ``board``, ``detect``, ``handeye`` and ``poses``
and are imported only by code that uses them.
"""
from gpdap.calibration.io import (  # noqa: F401
    DEFAULT_CALIBRATION_PATH,
    MAX_MOUNT_TRANSLATION,
    METHODS,
    SOURCES,
    Calibration,
    load_calibration,
    now_timestamp,
    save_calibration,
)
