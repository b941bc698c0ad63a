"""FK against the vendor SDK's firmware FK (an independent implementation of the same DH table)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gpdap.kinematics import JOINT_LIMITS, forward_kinematics
from gpdap.errors import ConfigError

from piper_sdk.kinematics import C_PiperForwardKinematics  # noqa: E402


def test_flange_fk_matches_vendor_sdk():
    sdk = C_PiperForwardKinematics(dh_is_offset=1)
    rng = np.random.default_rng(0)
    for _ in range(500):
        q = rng.uniform(*JOINT_LIMITS)
        T = forward_kinematics(q, frame="flange")
        x, y, z, r, p, yw = sdk.CalFK(list(q))[-1]
        np.testing.assert_allclose(T[:3, 3] * 1000.0, [x, y, z], atol=1e-5)  # 0.01 um
        R_sdk = Rotation.from_euler("xyz", [r, p, yw], degrees=True).as_matrix()
        ang = np.rad2deg(np.linalg.norm(Rotation.from_matrix(T[:3, :3].T @ R_sdk).as_rotvec()))
        assert ang < 1e-3


def test_tcp_is_offset_along_flange_z():
    q = np.array([0.3, 1.0, -1.0, 0.2, 0.5, -0.4])
    Tf = forward_kinematics(q, "flange")
    Tt = forward_kinematics(q, "tcp")
    np.testing.assert_allclose(Tt[:3, 3], Tf[:3, 3] + 0.145 * Tf[:3, 2], atol=1e-12)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ConfigError, match="6 entries"):
        forward_kinematics(np.zeros(5))
    with pytest.raises(ConfigError, match="flange, tcp"):
        forward_kinematics(np.zeros(6), frame="camera")
