"""The safety gate knows the wrist camera: an obstacle touching only the D405 housing is refused."""
import numpy as np
import pytest

from gpdap.errors import SafetyError
from gpdap.kinematics import READY_Q, forward_kinematics
from gpdap.kinematics.collision import CollisionChecker, Obstacle
from gpdap.kinematics.model import NOMINAL_T_FLANGE_CAM, camera_housing_box
from gpdap.kinematics.safety import SafetyGate


def _box_at_camera(q):
    hb = camera_housing_box(NOMINAL_T_FLANGE_CAM, pad=0.0)
    p = forward_kinematics(q, "flange") @ np.r_[hb.center, 1.0]
    return Obstacle.from_box(p[:3], (0.01, 0.01, 0.01), 0.0, "bolt")


def test_obstacle_touching_only_the_camera_is_a_collision():
    obstacle = _box_at_camera(READY_Q)
    res = CollisionChecker(obstacles=(obstacle,)).check(READY_Q)
    assert res.colliding and set(res.pair) == {"camera", "bolt"}
    with pytest.raises(SafetyError) as e:
        SafetyGate().with_obstacles((obstacle,)).check(READY_Q)
    assert e.value.check == "collision" and "camera" in str(e.value)


def test_housing_box_follows_the_mount():
    T = np.eye(4)
    T[:3, 3] = [0.05, 0.0, 0.04]
    hb = camera_housing_box(T, pad=0.0)
    np.testing.assert_allclose(hb.center, [0.05, 0.0, 0.04 - 0.0125], atol=1e-9)
    np.testing.assert_allclose(hb.half, [0.021, 0.021, 0.0115], atol=1e-9)
