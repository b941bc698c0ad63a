"""The learned-detector loader with a tiny network built and exported here (TorchScript and ONNX)."""
import json
import warnings

import numpy as np
import pytest
import torch

from gpdap.errors import ConfigError
from gpdap.perception.grasps import GraspDetector
from gpdap.perception.learned import LearnedDetector, write_sidecar


class TinyGraspNet(torch.nn.Module):
    """One grasp per input point: score = sigmoid(w . p + b), identity rotation, t = p."""

    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(3, 1)
        with torch.no_grad():
            self.lin.weight.copy_(torch.tensor([[0.0, 0.0, -10.0]]))
            self.lin.bias.fill_(4.0)
        self.register_buffer("rest", torch.tensor([0.04, 0.02, 0.02, 1, 0, 0, 0, 1, 0, 0, 0, 1.0]))

    def forward(self, points):
        p = points[0]
        n = p.shape[0]
        s = torch.sigmoid(self.lin(p))
        return torch.cat([s, self.rest.expand(n, 12), p, -torch.ones(n, 1)], dim=1)


def _expected(points):
    return 1.0 / (1.0 + np.exp(-(4.0 - 10.0 * points[:, 2])))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("net")
    net = TinyGraspNet().eval()
    x = torch.rand(1, 64, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.jit.trace(net, x).save(str(d / "fixed.pt"))
        torch.onnx.export(net, (x,), str(d / "dyn.onnx"), input_names=["points"], output_names=["grasps"],
                          dynamic_axes={"points": {1: "n"}, "grasps": {0: "m"}}, dynamo=False)
    write_sidecar(d / "fixed.pt", num_points=64)
    write_sidecar(d / "dyn.onnx", num_points=None)
    return d


def test_torchscript_fixed_point_count(exported):
    det = LearnedDetector(exported / "fixed.pt", seed=1)
    assert isinstance(det, GraspDetector)
    pts = np.random.default_rng(0).uniform([-0.1, -0.1, 0.2], [0.1, 0.1, 0.5], (500, 3))
    g = det.detect(pts)
    assert len(g) == 64 and np.all(np.diff(g.scores) <= 0)
    # every output grasp sits at one of the input points, with the network's score
    d = np.linalg.norm(g.translations[:, None] - pts[None], axis=2)
    assert np.all(d.min(axis=1) < 1e-6)
    np.testing.assert_allclose(g.scores, _expected(g.translations), atol=1e-5)
    assert len(det.detect(pts[:10])) == 64  # fewer points are resampled up to N


def test_onnx_dynamic_point_count_matches_torch(exported):
    det = LearnedDetector(exported / "dyn.json")
    pts = np.random.default_rng(2).uniform([-0.1, -0.1, 0.2], [0.1, 0.1, 0.5], (123, 3))
    g = det.detect(pts)
    assert len(g) == 123
    np.testing.assert_allclose(g.scores, _expected(g.translations), atol=1e-5)
    np.testing.assert_allclose(g.rotations, np.repeat(np.eye(3)[None], 123, 0))


def test_refuses_pickles_bad_sidecars_and_tampering(exported, tmp_path):
    torch.save(TinyGraspNet().state_dict(), tmp_path / "net.pt")  # a pickle-based zip, not TorchScript
    side = write_sidecar(tmp_path / "net.pt", num_points=8)
    with pytest.raises(ConfigError, match="TorchScript"):
        LearnedDetector(side)
    with pytest.raises(ConfigError, match="not found"):
        LearnedDetector(tmp_path / "absent.onnx")
    bad = json.loads((exported / "dyn.json").read_text())
    bad["format"] = "something-else"
    (tmp_path / "dyn.json").write_text(json.dumps(bad))
    (tmp_path / "dyn.onnx").write_bytes((exported / "dyn.onnx").read_bytes())
    with pytest.raises(ConfigError, match="format"):
        LearnedDetector(tmp_path / "dyn.onnx")
    bad["format"] = "gpdap-grasp-net/1"
    bad["sha256"] = "0" * 64
    (tmp_path / "dyn.json").write_text(json.dumps(bad))
    with pytest.raises(ConfigError, match="sha256"):
        LearnedDetector(tmp_path / "dyn.onnx")
