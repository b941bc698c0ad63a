"""Export/load round trip of both formats, and the refusals (mismatched contract, pickles)."""
import json
import pickle
import shutil
import zipfile

import numpy as np
import pytest
import torch

from gpdap.errors import PolicyError
from gpdap.policy.base import SceneInfo, clip_action
from gpdap.policy.exported import (SIDECAR_NAME, contract_mismatch, export_policy, load_policy, normalizer_module,
                                   sha256)
from gpdap.policy.observation import build_observation
from gpdap.policy.spec import ObservationSpec, PolicySpec


def _actor(D, seed=0):
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(D, 32), torch.nn.Tanh(), torch.nn.Linear(32, 7))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    spec = PolicySpec()
    D = spec.observation.dim
    rng = np.random.default_rng(1)
    mean, var = rng.standard_normal(D), rng.uniform(0.1, 2.0, D)
    actor, norm = _actor(D), normalizer_module(mean, var, clip=5.0)
    out = tmp_path_factory.mktemp("pol") / "p"
    paths = export_policy(actor, norm, spec, out, training={"seed": 3})
    return spec, actor, norm, mean, var, out, paths


def test_both_formats_agree_with_the_torch_module(exported):
    spec, actor, norm, mean, var, out, paths = exported
    pt, ox = load_policy(paths["pt"]), load_policy(paths["onnx"])
    assert pt.format == "torchscript" and ox.format == "onnx"
    X = np.random.default_rng(2).standard_normal((50, spec.observation.dim)).astype(np.float32) * 3
    for x in X:
        with torch.no_grad():
            ref = actor(torch.clamp((torch.from_numpy(x) - torch.from_numpy(mean.astype(np.float32)))
                                    / torch.sqrt(torch.from_numpy(var.astype(np.float32)) + 1e-8), -5, 5)[None])[0].numpy()
        a, b = pt.raw(x), ox.raw(x)
        assert np.abs(a - b).max() <= 1e-5
        assert np.abs(a - ref).max() <= 1e-5
    side = json.loads(paths["sidecar"].read_text())
    assert side["input"] == {"name": "obs", "shape": [1, spec.observation.dim], "dtype": "float32"}
    assert side["output"]["name"] == "actions" and side["training"] == {"seed": 3}
    assert side["spec"]["observation_layout"][0] == ["grasps", 7 * spec.observation.k_grasps]


def test_directory_load_acts_through_the_policy_interface(exported):
    spec, *_, out, paths = exported
    pol = load_policy(out)
    assert pol.format == "onnx"  # a directory prefers ONNX
    pol.reset(SceneInfo(spec=spec, level="hard", seed=0, roi=None))
    obs = build_observation(spec, step=3, q=np.zeros(6), gripper=0.07, T_base_tcp=np.eye(4),
                            fused_array=np.zeros((0, 17)), roi=None)
    act = pol.act(obs)
    clipped, _ = clip_action(act, spec.action)  # within the per-step limits by construction
    assert np.linalg.norm(act.translation) <= np.sqrt(3) * spec.action.max_translation + 1e-9
    assert np.allclose(clipped.translation, act.translation) or np.linalg.norm(act.translation) > spec.action.max_translation
    with pytest.raises(PolicyError, match="expects"):
        pol.raw(np.zeros(spec.observation.dim + 1, np.float32))
    with pytest.raises(PolicyError, match="floating point"):
        pol.raw(np.zeros(spec.observation.dim, np.int64))


def test_contract_mismatch_names_the_block_or_setting(exported):
    spec, *_, out, paths = exported
    pol = load_policy(paths["pt"])
    other = PolicySpec(observation=ObservationSpec(k_grasps=16))
    with pytest.raises(PolicyError, match="'grasps'"):
        pol.reset(SceneInfo(spec=other, level="none", seed=0, roi=None))
    assert "detect_every" in contract_mismatch(spec, PolicySpec(detect_every=5))
    assert "camera_width" in contract_mismatch(spec, PolicySpec(camera_width=640, camera_height=480))
    assert "'image'" in contract_mismatch(spec, PolicySpec(observation=ObservationSpec(image_features=8)))
    assert contract_mismatch(spec, PolicySpec()) is None


def test_model_disagreeing_with_its_sidecar_is_refused(exported, tmp_path):
    spec, *_, out, paths = exported
    # a model trained on a different layout, under the sidecar of this one
    small = PolicySpec(observation=ObservationSpec(k_grasps=8))
    other = export_policy(_actor(small.observation.dim), None, small, tmp_path / "small")
    d = tmp_path / "mixed"
    shutil.copytree(out, d)
    side = json.loads((d / SIDECAR_NAME).read_text())
    side["files"] = {}
    (d / SIDECAR_NAME).write_text(json.dumps(side))
    shutil.copy(other["onnx"], d / "policy.onnx")
    shutil.copy(other["pt"], d / "policy.pt")
    with pytest.raises(PolicyError, match="shape"):
        load_policy(d / "policy.onnx")
    with pytest.raises(PolicyError, match="inference failed"):
        load_policy(d / "policy.pt")
    # with the checksums kept, swapping files is caught first
    shutil.copy(other["onnx"], out / "swapped.onnx")
    shutil.copy(paths["sidecar"], tmp_path / "x.json")
    d2 = tmp_path / "swapped"
    shutil.copytree(out, d2)
    shutil.copy(other["onnx"], d2 / "policy.onnx")
    with pytest.raises(PolicyError, match="sha256"):
        load_policy(d2)


class _Evil:
    def __reduce__(self):
        import os
        return (os.system, ("touch EVIL_MARKER",))


def test_pickled_policies_are_refused_without_unpickling(exported, tmp_path, monkeypatch):
    spec, actor, *_ , out, paths = exported
    monkeypatch.chdir(tmp_path)
    d = tmp_path / "bad"
    shutil.copytree(out, d)
    side = json.loads((d / SIDECAR_NAME).read_text())
    side["files"] = {}
    (d / SIDECAR_NAME).write_text(json.dumps(side))
    torch.save(actor.state_dict(), d / "policy.pt")  # a zip with data.pkl, no code/
    with pytest.raises(PolicyError, match="pickled torch.save"):
        load_policy(d / "policy.pt")
    torch.save(actor, d / "policy.pt")  # a pickled module
    with pytest.raises(PolicyError, match="pickled torch.save"):
        load_policy(d / "policy.pt")
    torch.save({"x": _Evil()}, d / "policy.pt")
    with pytest.raises(PolicyError):
        load_policy(d / "policy.pt")
    (d / "policy.pt").write_bytes(pickle.dumps(_Evil()))  # a raw pickle
    with pytest.raises(PolicyError, match="not a TorchScript archive"):
        load_policy(d / "policy.pt")
    assert not (tmp_path / "EVIL_MARKER").exists()
    assert zipfile.is_zipfile(paths["pt"]) and sha256(paths["pt"]) == json.loads(paths["sidecar"].read_text())["files"]["policy.pt"]


def test_missing_or_foreign_sidecar_is_refused(exported, tmp_path):
    spec, *_, out, paths = exported
    d = tmp_path / "nosidecar"
    d.mkdir()
    shutil.copy(paths["onnx"], d / "policy.onnx")
    with pytest.raises(PolicyError, match="no sidecar"):
        load_policy(d)
    (d / SIDECAR_NAME).write_text(json.dumps({"format": "something-else/1"}))
    with pytest.raises(PolicyError, match="format"):
        load_policy(d)
    with pytest.raises(PolicyError, match="no policy"):
        load_policy(tmp_path / "nothing")
