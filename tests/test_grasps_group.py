"""GraspGroup: layout, transform, sort/slice, NMS with the 180-degree symmetry, files, TCP pose."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gpdap.errors import ConfigError
from gpdap.kinematics.model import TCP_OFFSET, finger_boxes
from gpdap.perception.grasps import (FLIP_APPROACH, GraspDetector, GraspGroup, grasp_group_tcp_poses, grasp_to_tcp_pose,
                                     rotation_angle, tcp_to_flange)


def _group(n=20, seed=0):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    return GraspGroup.from_parts(rng.random(n), rng.uniform(0.01, 0.07, n), R, rng.normal(size=(n, 3)),
                                 heights=0.02, depths=rng.uniform(0.01, 0.04, n), object_ids=np.arange(n))


def test_layout_and_accessors():
    g = _group()
    assert g.array.shape == (20, 17) and len(g) == 20
    np.testing.assert_array_equal(g.rotations[3], g.array[3, 4:13].reshape(3, 3))
    np.testing.assert_array_equal(g.translations, g.array[:, 13:16])
    np.testing.assert_array_equal(g.object_ids, np.arange(20))
    assert len(g[2]) == 1 and len(g[5:9]) == 4 and len(g[g.scores > 0.5]) == int(np.sum(g.scores > 0.5))
    assert len(GraspGroup()) == 0
    with pytest.raises(ConfigError):
        GraspGroup(np.zeros((2, 3)))


def test_transform_matches_pose_composition():
    g = _group()
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.1, 0.7, -1.2]).as_matrix()
    T[:3, 3] = [0.3, -0.1, 0.5]
    out = g.transform(T)
    for i in range(len(g)):
        P = np.eye(4)
        P[:3, :3], P[:3, 3] = g.rotations[i], g.translations[i]
        Q = T @ P
        np.testing.assert_allclose(out.rotations[i], Q[:3, :3], atol=1e-12)
        np.testing.assert_allclose(out.translations[i], Q[:3, 3], atol=1e-12)
    np.testing.assert_array_equal(out.array[:, :4], g.array[:, :4])
    np.testing.assert_allclose(out.transform(np.linalg.inv(T)).array, g.array, atol=1e-12)


def test_sort_top_and_files(tmp_path):
    g = _group()
    s = g.sort()
    assert np.all(np.diff(s.scores) <= 0) and len(g.top(5)) == 5 and g.top(1).scores[0] == g.scores.max()
    g.save(tmp_path / "g.npy")
    np.testing.assert_array_equal(GraspGroup.load(tmp_path / "g.npy").array, g.array)
    np.save(tmp_path / "bad.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError):
        GraspGroup.load(tmp_path / "bad.npy")


def test_nms_symmetry_and_thresholds():
    R = np.eye(3)
    R40 = Rotation.from_euler("x", 40, degrees=True).as_matrix()
    rots = np.stack([R, R @ FLIP_APPROACH, R40, R, R])
    t = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0.1, 0, 0], [0.0, 0.0, 0.02]])
    g = GraspGroup.from_parts([0.9, 0.8, 0.7, 0.6, 0.5], 0.04, rots, t)
    kept = g.nms(translation_thresh=0.03, rotation_thresh=np.deg2rad(30))
    # the flipped twin (0.8) and the near copy (0.5) go; 40 deg apart (0.7) and 10 cm away (0.6) stay
    np.testing.assert_allclose(sorted(kept.scores), [0.6, 0.7, 0.9])
    assert rotation_angle(R, R @ FLIP_APPROACH) == pytest.approx(0.0, abs=1e-7)
    assert rotation_angle(R, R @ FLIP_APPROACH, symmetric=False) == pytest.approx(np.pi)


def test_tcp_pose_puts_finger_pads_around_the_grasp_centre():
    R = Rotation.from_euler("xyz", [0.3, -0.4, 0.9]).as_matrix()
    t = np.array([0.3, 0.05, 0.04])
    T = grasp_to_tcp_pose(R, t, depth=0.03)
    np.testing.assert_allclose(T[:3, 2], R[:, 0], atol=1e-12)  # z = approach
    np.testing.assert_allclose(T[:3, 1], R[:, 1], atol=1e-12)  # y = closing
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    # the fingertips (end of the finger boxes along flange z) sit depth past t along approach
    F = tcp_to_flange(T)
    box = finger_boxes(0.04)[0]
    tip_flange = np.array([0.0, 0.0, box.center[2] + box.half[2], 1.0])
    np.testing.assert_allclose((F @ tip_flange)[:3], t + 0.03 * R[:, 0], atol=1e-9)
    np.testing.assert_allclose(F[:3, 3], T[:3, 3] - TCP_OFFSET * R[:, 0], atol=1e-12)
    pre = grasp_to_tcp_pose(R, t, depth=0.03, standoff=0.05)
    np.testing.assert_allclose(pre[:3, 3], T[:3, 3] - 0.05 * R[:, 0], atol=1e-12)
    assert grasp_group_tcp_poses(_group(4)).shape == (4, 4, 4)


def test_protocol_is_structural():
    class Dummy:
        def detect(self, points_cam, colors=None):
            return GraspGroup()

    assert isinstance(Dummy(), GraspDetector)
    assert not isinstance(object(), GraspDetector)
