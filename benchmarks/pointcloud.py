"""Point-cloud stage timings for one 848x480 D405 frame: median and p95 over 100 frames [ms].

    .venv/bin/python benchmarks/pointcloud.py [--frames 100] [--voxel 0.005]

The scene is rendered analytically (a table plane seen from a wrist pose, three boxes, a few
percent of invalid pixels), so the point counts are those of a real tabletop view.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np


def _scene(intr, rng):
    """Depth (H, W) [m] of a table seen from above at an angle, with boxes; and T_base_cam."""
    from scipy.spatial.transform import Rotation

    # camera 0.35 m above the table, looking forward-down 55 deg (x_cam right, y_cam down)
    R_base_cam = Rotation.from_euler("x", -(90 + 55), degrees=True).as_matrix()
    R_base_cam = Rotation.from_euler("z", -90, degrees=True).as_matrix() @ R_base_cam
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_base_cam, [0.2, 0.0, 0.35]
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], -1)
    d_base = rays @ R_base_cam.T  # (H, W, 3) ray directions in base per unit z_cam
    o = T[:3, 3]
    depth = np.full(u.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d_base[..., 2]  # table z = 0
    depth = np.where(t > 0, t, np.inf)
    for cx, cy, sx, sy, h in ((0.45, 0.05, 0.06, 0.08, 0.10), (0.40, -0.10, 0.05, 0.05, 0.15), (0.55, 0.0, 0.1, 0.04, 0.06)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t_top = (h - o[2]) / d_base[..., 2]
        p = o + t_top[..., None] * d_base
        hit = (t_top > 0) & (np.abs(p[..., 0] - cx) < sx / 2) & (np.abs(p[..., 1] - cy) < sy / 2)
        depth = np.where(hit & (t_top < depth), t_top, depth)
    depth[(depth > 0.5) | ~np.isfinite(depth)] = 0.0  # D405 range
    depth[rng.random(depth.shape) < 0.03] = 0.0
    return depth.astype(np.float32), T


def _time(fn, n):
    """(wall median, wall p95, CPU median) [ms]; CPU time shows the cost on a shared, busy machine."""
    ts, cs = [], []
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
        cs.append((time.thread_time() - c0) * 1e3)
    return np.median(ts), np.percentile(ts, 95), np.median(cs)


def _open3d_voxel(points, voxel):
    import open3d as o3d

    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor.from_numpy(points))
    return cloud.voxel_down_sample(voxel).point.positions.numpy()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--voxel", type=float, default=0.005)
    args = ap.parse_args()
    from gpdap.drivers.camera import Intrinsics, RGBDFrame
    from gpdap.perception import pointcloud as pc

    intr = Intrinsics(fx=426.0, fy=426.0, cx=424.0, cy=240.0, width=848, height=480)
    depth, T_base_cam = _scene(intr, np.random.default_rng(0))
    frame = RGBDFrame(color=np.zeros((480, 848, 3), np.uint8), depth=depth, intrinsics=intr, timestamp=0.0)
    lo, hi = (0.1, -0.3, -0.01), (0.8, 0.3, 0.4)
    pc.pixel_rays(intr, 1)  # the cached ray grid is built once per intrinsics
    pts_cam = pc.depth_to_points(depth, intr)
    pts_base = pc.transform_points(T_base_cam, pts_cam)
    cropped = pc.crop_box(pts_base, lo, hi)
    n = args.frames
    rows = [
        ("depth -> points", lambda: pc.depth_to_points(depth, intr), len(pts_cam)),
        ("transform to base", lambda: pc.transform_points(T_base_cam, pts_cam), len(pts_cam)),
        ("crop workspace", lambda: pc.crop_box(pts_base, lo, hi), len(cropped)),
        (f"voxel {args.voxel * 1e3:.0f} mm", lambda: pc.voxel_downsample(cropped, args.voxel),
         len(pc.voxel_downsample(cropped, args.voxel))),
        ("frame_to_cloud, no voxel", lambda: pc.frame_to_cloud(frame, T_base_cam, lo, hi), len(cropped)),
        ("frame_to_cloud + voxel", lambda: pc.frame_to_cloud(frame, T_base_cam, lo, hi, args.voxel), None),
        ("frame_to_cloud stride 2", lambda: pc.frame_to_cloud(frame, T_base_cam, lo, hi, stride=2), None),
        ("peer: open3d voxel (tensor)", lambda: _open3d_voxel(cropped, args.voxel),
         len(_open3d_voxel(cropped, args.voxel))),
    ]
    print(f"848x480 frame, {n} runs per stage, {(depth > 0).sum()} valid pixels, cpu count {os.cpu_count()}")
    print(f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'stage':28s} {'median ms':>10s} {'p95 ms':>8s} {'cpu ms':>7s} {'points out':>11s}")
    res = {}
    for name, fn, npts in rows:
        med, p95, cpu = res[name] = _time(fn, n)
        print(f"{name:28s} {med:10.2f} {p95:8.2f} {cpu:7.2f} {'' if npts is None else npts:>11}")
    ours, peer = res[f"voxel {args.voxel * 1e3:.0f} mm"], res["peer: open3d voxel (tensor)"]
    print(f"voxel: open3d / gpdap = {peer[0] / ours[0]:.1f}x wall, {peer[2] / ours[2]:.1f}x cpu")


if __name__ == "__main__":
    main()
