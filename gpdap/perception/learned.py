"""Learned grasp networks (TorchScript or ONNX) behind the :class:`GraspDetector` protocol.

I/O contract, so a network exported from EconomicGrasp or GraspNet-baseline (wrapped to emit
the 17-column layout) can be used, on CPU here or on a GPU machine:

- input ``points``: (1, N, 3) float32, the cloud in the camera's optical frame (x right, y down,
  z forward) in metres. N is fixed (the sidecar's ``num_points``; clouds are randomly subsampled,
  or resampled with repetition when smaller, seeded) or dynamic (``num_points: null``, every
  point is passed, up to ``max_points``);
- output ``grasps``: (M, 17) or (1, M, 17) float32/float64 in GraspNet-1Billion's layout
  ``[score, width, height, depth, R(9, row-major), t(3), object_id]``, camera frame, metres;
  rows that are not finite, score below ``score_threshold`` or width outside (0, ``max_width``]
  are dropped.

Sidecar JSON (``<model stem>.json`` beside the model, ``format`` = ``gpdap-grasp-net/1``)::

    {"format": "gpdap-grasp-net/1", "model": "net.onnx", "num_points": 20000 | null,
     "max_points": 50000, "input": {"name": "points", "frame": "camera_optical", "units": "m",
     "dtype": "float32"}, "output": {"name": "grasps", "layout": "graspnet17"},
     "score_threshold": 0.0, "max_width": 0.07, "sha256": "<hex of the model file>"}

Loading never unpickles: a ``.pt`` must be a TorchScript archive (a zip holding ``code/``), which
``torch.jit.load`` reads; a pickled ``torch.save`` file, or anything else, is refused.
"""
from __future__ import annotations

import hashlib
import json
import warnings
import zipfile
from pathlib import Path

import numpy as np

from gpdap.errors import ConfigError
from gpdap.kinematics.model import GRIPPER_STROKE
from gpdap.perception.grasps import GRASP_COLUMNS, GraspGroup

SIDECAR_FORMAT = "gpdap-grasp-net/1"
FORMATS = (".pt", ".onnx")


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def write_sidecar(model_path: str | Path, *, num_points: int | None, max_points: int = 50000,
                  score_threshold: float = 0.0, max_width: float = GRIPPER_STROKE,
                  input_name: str = "points", output_name: str = "grasps") -> Path:
    """Write the JSON sidecar for an exported grasp network; returns its path."""
    model_path = Path(model_path)
    if model_path.suffix not in FORMATS:
        raise ConfigError(f"grasp network must be one of {FORMATS}, got {model_path.name}")
    side = {"format": SIDECAR_FORMAT, "model": model_path.name, "num_points": num_points, "max_points": max_points,
            "input": {"name": input_name, "frame": "camera_optical", "units": "m", "dtype": "float32"},
            "output": {"name": output_name, "layout": "graspnet17"},
            "score_threshold": score_threshold, "max_width": max_width, "sha256": _sha256(model_path)}
    path = model_path.with_suffix(".json")
    path.write_text(json.dumps(side, indent=2))
    return path


def _check_torchscript(path: Path) -> None:
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except zipfile.BadZipFile as e:
        raise ConfigError(f"{path.name} is not a TorchScript archive (refusing to unpickle it)") from e
    if not any("/code/" in n or n.startswith("code/") for n in names):
        raise ConfigError(f"{path.name} is a zip without TorchScript code/ (a torch.save pickle?); "
                          "export with torch.jit.script or torch.jit.trace")


class LearnedDetector:
    """A TorchScript or ONNX grasp network, loaded from its sidecar; CPU unless ``device`` says otherwise."""

    def __init__(self, path: str | Path, *, seed: int = 0, device: str = "cpu"):
        path = Path(path)
        side_path = path if path.suffix == ".json" else path.with_suffix(".json")
        if not side_path.is_file():
            raise ConfigError(f"grasp network sidecar {side_path} not found (write one with write_sidecar)")
        try:
            side = json.loads(side_path.read_text())
        except json.JSONDecodeError as e:
            raise ConfigError(f"{side_path.name} is not valid JSON: {e}") from e
        if side.get("format") != SIDECAR_FORMAT:
            raise ConfigError(f"{side_path.name}: format must be {SIDECAR_FORMAT!r}, got {side.get('format')!r}")
        self.model_path = side_path.parent / side["model"]
        if self.model_path.suffix not in FORMATS or not self.model_path.is_file():
            raise ConfigError(f"grasp network {self.model_path} missing or not one of {FORMATS}")
        if side.get("sha256") and side["sha256"] != _sha256(self.model_path):
            raise ConfigError(f"{self.model_path.name} does not match the sha256 in {side_path.name}")
        n = side.get("num_points")
        if n is not None and (not isinstance(n, int) or n < 1):
            raise ConfigError(f"num_points must be a positive integer or null, got {n!r}")
        self.num_points, self.max_points = n, int(side.get("max_points", 50000))
        self.score_threshold = float(side.get("score_threshold", 0.0))
        self.max_width = float(side.get("max_width", GRIPPER_STROKE))
        self.input_name = side.get("input", {}).get("name", "points")
        self.sidecar = side
        self._rng = np.random.default_rng(seed)
        self.device = device
        if self.model_path.suffix == ".pt":
            import torch

            _check_torchscript(self.model_path)
            self._torch = torch
            with warnings.catch_warnings():  # TorchScript is deprecated upstream but still the portable format
                warnings.simplefilter("ignore", DeprecationWarning)
                self._model = torch.jit.load(str(self.model_path), map_location=device).eval()
            self._run = self._run_torch
        else:
            import onnxruntime as ort

            self._session = ort.InferenceSession(str(self.model_path), providers=["CPUExecutionProvider"])
            self.input_name = self._session.get_inputs()[0].name if self.input_name not in \
                [i.name for i in self._session.get_inputs()] else self.input_name
            self._run = self._run_onnx

    def _run_torch(self, x: np.ndarray) -> np.ndarray:
        with self._torch.no_grad():
            return self._model(self._torch.from_numpy(x).to(self.device)).cpu().numpy()

    def _run_onnx(self, x: np.ndarray) -> np.ndarray:
        return self._session.run(None, {self.input_name: x})[0]

    def _prepare(self, pts: np.ndarray) -> np.ndarray:
        n = self.num_points
        if n is None:
            if pts.shape[0] > self.max_points:
                pts = pts[self._rng.choice(pts.shape[0], self.max_points, replace=False)]
        elif pts.shape[0] != n:
            pts = pts[self._rng.choice(pts.shape[0], n, replace=pts.shape[0] < n)]
        return np.ascontiguousarray(pts, dtype=np.float32)[None]  # (1, N, 3)

    def detect(self, points_cam: np.ndarray, colors: np.ndarray | None = None) -> GraspGroup:
        pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if pts.shape[0] == 0:
            return GraspGroup()
        out = np.asarray(self._run(self._prepare(pts)), dtype=np.float64)
        if out.ndim == 3 and out.shape[0] == 1:
            out = out[0]
        if out.ndim != 2 or out.shape[1] != GRASP_COLUMNS:
            raise ConfigError(f"grasp network must output (M, 17) GraspNet rows, got shape {out.shape}")
        ok = (np.isfinite(out).all(axis=1) & (out[:, 0] >= self.score_threshold)
              & (out[:, 1] > 0) & (out[:, 1] <= self.max_width))
        return GraspGroup(out[ok]).sort()
