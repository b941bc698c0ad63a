"""Point clouds against known geometry rendered analytically with numpy."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from gpdap.drivers.camera import Intrinsics, RGBDFrame
from gpdap.errors import ConfigError
from gpdap.perception import pointcloud as pc

INTR = Intrinsics(fx=426.0, fy=425.0, cx=423.7, cy=239.2, width=848, height=480)


def _rays(intr):
    u, v = np.meshgrid(np.arange(intr.width, dtype=float), np.arange(intr.height, dtype=float))
    return np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)  # (H, W, 3)


def _plane_depth(intr, n, d):
    """Depth of the plane n.p = d (camera frame) along each pixel ray (z of the hit point)."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    return (d / (_rays(intr) @ n)).astype(np.float32), n


def _fit_plane(p):
    c = p.mean(0)
    n = np.linalg.svd(p - c, full_matrices=False)[2][-1]
    n = n if n[2] > 0 else -n
    return n, float(n @ c)


def test_fronto_parallel_plane():
    depth = np.full((INTR.height, INTR.width), 0.4, np.float32)
    pts = pc.depth_to_points(depth, INTR)
    assert pts.shape == (INTR.height * INTR.width, 3) and pts.dtype == np.float32
    np.testing.assert_allclose(pts[:, 2], 0.4)
    # the corner pixels land where the pinhole model puts them
    np.testing.assert_allclose(pts[0], [(0 - INTR.cx) / INTR.fx * 0.4, (0 - INTR.cy) / INTR.fy * 0.4, 0.4], rtol=1e-6)
    n, d = _fit_plane(pts.astype(np.float64))
    np.testing.assert_allclose(n, [0, 0, 1], atol=1e-6)
    assert d == pytest.approx(0.4, abs=1e-6)


@pytest.mark.parametrize("tilt_deg", [20.0, 45.0])
def test_tilted_plane(tilt_deg):
    a = np.radians(tilt_deg)
    depth, n_true = _plane_depth(INTR, [0.0, -np.sin(a), np.cos(a)], 0.3)
    pts = pc.depth_to_points(depth, INTR).astype(np.float64)
    np.testing.assert_allclose(pts @ n_true, 0.3, atol=2e-6)  # every point on the plane
    n, d = _fit_plane(pts)
    np.testing.assert_allclose(n, n_true, atol=1e-5)
    assert d == pytest.approx(0.3, abs=1e-5)


def _look_down(height):
    """T_base_cam for a camera ``height`` m above the base origin looking straight down (z_cam = -z_base)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # x_cam = x_base, y_cam = -y_base
    T[:3, 3] = [0.0, 0.0, height]
    return T


def _render_box_on_table(intr, T_base_cam, center, size):
    """Depth of an axis-aligned box standing on the table z=0 (base frame), by ray casting (slabs)."""
    R, o = T_base_cam[:3, :3], T_base_cam[:3, 3]
    dirs = _rays(intr) @ R.T  # (H, W, 3) base-frame direction per unit z_cam
    lo = np.array([center[0] - size[0] / 2, center[1] - size[1] / 2, 0.0])
    hi = np.array([center[0] + size[0] / 2, center[1] + size[1] / 2, size[2]])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / dirs, (hi - o) / dirs
        t_near = np.minimum(t1, t2).max(-1)
        t_far = np.maximum(t1, t2).min(-1)
        t_table = -o[2] / dirs[..., 2]
    hit_box = (t_near <= t_far) & (t_near > 0)
    return np.where(hit_box, t_near, t_table).astype(np.float32)  # t is z_cam, since dirs scale z_cam to 1


def test_box_of_known_size_in_the_base_frame():
    T = _look_down(0.45)
    center, size = (0.03, -0.02), (0.08, 0.05, 0.12)
    depth = _render_box_on_table(INTR, T, center, size)
    frame = RGBDFrame(np.zeros((INTR.height, INTR.width, 3), np.uint8), depth, INTR, 0.0)
    table = pc.frame_to_cloud(frame, T, (-1, -1, -0.001), (1, 1, 0.001))
    assert table[:, 2] == pytest.approx(0.0, abs=1e-6) and len(table) > 100_000
    box = pc.frame_to_cloud(frame, T, (-1, -1, 0.005), (1, 1, 1))  # everything above the table
    top = box[box[:, 2] > size[2] - 1e-5]
    assert len(top) == len(box)  # looking straight down at a box, only its top is visible
    px = 0.45 / INTR.fx  # the footprint of a pixel on the top face is ~ (0.45 - h) / f; bound generously
    extent = top[:, :2].max(0) - top[:, :2].min(0)
    np.testing.assert_allclose(extent, size[:2], atol=2 * px)
    np.testing.assert_allclose(top[:, :2].mean(0), center, atol=px)
    # a tilted view sees a side: the cloud spans the box's full height
    from scipy.spatial.transform import Rotation

    T2 = _look_down(0.45)
    T2[:3, :3] = Rotation.from_euler("x", 30, degrees=True).as_matrix() @ T2[:3, :3]
    T2[:3, 3] = [0.0, -0.25, 0.45]
    depth2 = _render_box_on_table(INTR, T2, center, size)
    box2 = pc.frame_to_cloud(RGBDFrame(frame.color, depth2, INTR, 0.0), T2, (-1, -1, 0.002), (1, 1, 1))
    assert box2[:, 2].max() == pytest.approx(size[2], abs=1e-5) and box2[:, 2].min() < 0.01
    lo_xy, hi_xy = np.array(center) - np.array(size[:2]) / 2, np.array(center) + np.array(size[:2]) / 2
    assert (box2[:, :2] >= lo_xy - 1e-5).all() and (box2[:, :2] <= hi_xy + 1e-5).all()


def _uv_grid(intr, stride=1):
    u, v = np.meshgrid(np.arange(0, intr.width, stride), np.arange(0, intr.height, stride))
    return u.ravel(), v.ravel()


def test_points_project_back_onto_their_pixels():
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.07, 0.5, (INTR.height, INTR.width)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = 0.0
    pts = pc.depth_to_points(depth, INTR).astype(np.float64)
    u, v = _uv_grid(INTR)
    keep = depth.ravel() > 0
    proj = (INTR.K @ pts.T).T
    np.testing.assert_allclose(proj[:, 0] / proj[:, 2], u[keep], atol=1e-3)
    np.testing.assert_allclose(proj[:, 1] / proj[:, 2], v[keep], atol=1e-3)
    np.testing.assert_allclose(pts[:, 2], depth.ravel()[keep], rtol=1e-6)


def test_distorted_intrinsics_project_back_through_the_same_model():
    intr = Intrinsics(fx=300.0, fy=300.0, cx=160.0, cy=120.0, width=320, height=240,
                      distortion=(-0.05, 0.02, 0.001, -0.0005, 0.0))
    depth = np.full((240, 320), 0.3, np.float32)
    pts = pc.depth_to_points(depth, intr, stride=4)
    img, _ = cv2.projectPoints(pts.astype(np.float64), np.zeros(3), np.zeros(3), intr.K, np.array(intr.distortion))
    u, v = _uv_grid(intr, 4)
    np.testing.assert_allclose(img[:, 0, 0], u, atol=1e-3)
    np.testing.assert_allclose(img[:, 0, 1], v, atol=1e-3)


def test_stride_colour_and_invalid_pixels():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.1, 0.4, (INTR.height, INTR.width)).astype(np.float32)
    depth[5, 7], depth[6, 8], depth[10, 10], depth[12, 12] = 0.0, np.nan, np.inf, -1.0
    color = rng.integers(0, 256, (INTR.height, INTR.width, 3), dtype=np.uint8)
    pts, cols = pc.depth_to_points(depth, INTR, color=color)
    assert len(pts) == depth.size - 4 and np.isfinite(pts).all() and cols.dtype == np.uint8
    valid = np.isfinite(depth) & (depth > 0)
    np.testing.assert_array_equal(cols, color[valid])
    pts3, cols3 = pc.depth_to_points(depth, INTR, stride=3, color=color)
    sub = depth[::3, ::3]
    assert len(pts3) == np.count_nonzero(np.isfinite(sub) & (sub > 0))
    np.testing.assert_array_equal(cols3, color[::3, ::3][np.isfinite(sub) & (sub > 0)])
    assert pc.pixel_rays(INTR, 3) is pc.pixel_rays(INTR, 3)  # the ray grid is cached
    with pytest.raises(ConfigError, match="intrinsics expect"):
        pc.depth_to_points(depth[:10], INTR)
    with pytest.raises(ConfigError, match="stride"):
        pc.depth_to_points(depth, INTR, stride=0)


def test_transform_points_matches_numpy():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.random(random_state=2).as_matrix(), [0.1, -0.2, 0.3]
    for dt in (np.float32, np.float64):
        p = rng.normal(size=(1000, 3)).astype(dt)
        out = pc.transform_points(T, p)
        assert out.dtype == dt and out.shape == (1000, 3)
        np.testing.assert_allclose(out, p.astype(np.float64) @ T[:3, :3].T + T[:3, 3], atol=1e-5)
    assert pc.transform_points(T, np.zeros((0, 3), np.float32)).shape == (0, 3)
    with pytest.raises(ConfigError, match="4x4"):
        pc.transform_points(np.eye(3), p)


def test_crop_box_is_inclusive_and_keeps_order_and_colours():
    rng = np.random.default_rng(4)
    p = rng.uniform(-1, 1, (5000, 3)).astype(np.float32)
    p[0] = [0.5, 0.5, 0.5]  # on the boundary: kept
    c = rng.integers(0, 256, (5000, 3), dtype=np.uint8)
    lo, hi = (-0.2, -0.3, -0.4), (0.5, 0.5, 0.5)
    kept, kc = pc.crop_box(p, lo, hi, c)
    m = np.all((p >= np.float32(lo)) & (p <= np.float32(hi)), axis=1)
    np.testing.assert_array_equal(kept, p[m])
    np.testing.assert_array_equal(kc, c[m])
    assert m[0]
    with pytest.raises(ConfigError, match="lo <= hi"):
        pc.crop_box(p, (1, 0, 0), (0, 1, 1))


def _voxel_reference(p, voxel):
    keys, inv = np.unique(np.floor(p / voxel).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.ravel()
    out = np.zeros((len(keys), 3))
    np.add.at(out, inv, p.astype(np.float64))
    return keys, out / np.bincount(inv)[:, None]


@pytest.mark.parametrize("dense", [True, False])
def test_voxel_downsample_matches_a_plain_reference(monkeypatch, dense):
    if not dense:
        monkeypatch.setattr(pc, "_DENSE_CELLS", 0)  # force the sort path
    rng = np.random.default_rng(5)
    p = rng.uniform(-0.2, 0.3, (20000, 3)).astype(np.float32)
    c = np.repeat(rng.integers(0, 256, (20000, 1), dtype=np.uint8), 3, axis=1)
    out, oc = pc.voxel_downsample(p, 0.02, c)
    keys, ref = _voxel_reference(p, 0.02)
    order = np.lexsort((keys[:, 0], keys[:, 1], keys[:, 2]))  # our order: x fastest, then y, then z
    np.testing.assert_allclose(out, ref[order], atol=1e-6)
    assert oc.shape == (len(out), 3) and oc.dtype == np.uint8
    # each voxel's colour is the mean of its points' colours
    first = np.floor(p / 0.02).astype(np.int64)
    sel = np.all(first == keys[order][0], axis=1)
    assert oc[0, 0] == np.clip(np.rint(c[sel, 0].mean()), 0, 255)
    assert pc.voxel_downsample(p[:0], 0.02).shape == (0, 3)
    with pytest.raises(ConfigError, match="voxel size"):
        pc.voxel_downsample(p, 0.0)


def test_frame_to_cloud_with_colour_and_voxel():
    T = _look_down(0.4)
    depth = np.full((INTR.height, INTR.width), 0.4, np.float32)  # the table plane z = 0
    color = np.zeros((INTR.height, INTR.width, 3), np.uint8)
    color[:, INTR.width // 2:] = (200, 10, 10)
    frame = RGBDFrame(color, depth, INTR, 0.0)
    pts, cols = pc.frame_to_cloud(frame, T, (-0.1, -0.1, -0.01), (0.1, 0.1, 0.01), voxel=0.01, with_color=True)
    assert np.abs(pts[:, 2]).max() < 1e-6
    assert (pts[:, :2] >= -0.1).all() and (pts[:, :2] <= 0.1).all()
    assert 350 <= len(pts) <= 450  # a 20 cm square at 1 cm voxels
    red = cols[:, 0] == 200
    assert (pts[red, 0] > -0.005).all() and (pts[~red & (cols[:, 0] == 0), 0] < 0.005).all()
