"""The shipped policy (policies/gpdap-default): loads in both formats on the default contract, and
runs one mock trial through the trial loop."""
from pathlib import Path

import numpy as np

from gpdap.policy.exported import contract_mismatch, load_policy
from gpdap.policy.spec import PolicySpec

SHIPPED = Path(__file__).resolve().parents[1] / "policies" / "gpdap-default"


def test_shipped_policy_loads_on_the_default_contract():
    pt, ox = load_policy(SHIPPED / "policy.pt"), load_policy(SHIPPED / "policy.onnx")
    assert contract_mismatch(pt.spec, PolicySpec()) is None  # run-trial's default spec fits it
    X = np.random.default_rng(0).standard_normal((20, pt.dim)).astype(np.float32)
    assert max(np.abs(pt.raw(x) - ox.raw(x)).max() for x in X) <= 1e-5
    assert (SHIPPED / "README.md").read_text().startswith("# Model card")


def test_one_mock_trial_with_the_shipped_policy(tmp_path):
    from gpdap.trial import TrialConfig, run_trial

    pol = load_policy(SHIPPED)
    r = run_trial(TrialConfig(level="none", seed=0, out_dir=str(tmp_path), log_images=False), policy=pol)
    assert r.policy == "gpdap-default"
    # a safety refusal is a legitimate, safe end (the gate stopped the arm); a broken policy or driver is not
    assert r.reason not in ("policy_error", "driver", "kinematics", "interrupted"), r.message
    assert 1 <= r.steps <= pol.spec.max_steps
    assert Path(r.log).is_file()
