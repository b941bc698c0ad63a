"""Writes tests/data/d405_synthetic_rs2.56.bag: run it with pyrealsense2 < 2.59 (which records ROS1 .bag).

    python -m venv /tmp/oldrs && /tmp/oldrs/bin/pip install "pyrealsense2<2.57" numpy
    /tmp/oldrs/bin/python tests/data/make_d405_bag.py tests/data/d405_synthetic_rs2.56.bag

4 frames of 32x24: depth 0.25 + 0.01 n + 0.002 u [m] (0 in the top-left 3x3), colour (40 n, u, 9).
"""
import numpy as np, sys
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
from gpdap.drivers.camera import Intrinsics, RGBDFrame
from gpdap.drivers.d405_io import write_recording, record_extension
W, H = 32, 24
intr = Intrinsics(fx=30.0, fy=31.0, cx=15.5, cy=11.5, width=W, height=H, distortion=(0.05, 0.0, 0.0, 0.0, 0.0))
frames = []
for n in range(4):
    d = (0.25 + 0.01 * n + 0.002 * np.arange(W, dtype=np.float32)[None, :]).repeat(H, 0)
    d[:3, :3] = 0
    c = np.zeros((H, W, 3), np.uint8); c[..., 0] = 40 * n; c[..., 1] = np.arange(W)[None]; c[..., 2] = 9
    frames.append(RGBDFrame(c, d, intr, 0.0))
print(record_extension())
write_recording(sys.argv[1], frames)
