"""IK: round trips from near and far seeds, limits respected, honest failure on unreachable poses."""
import numpy as np
import pytest

from gpdap.errors import ConfigError
from gpdap.kinematics import HOME_Q, JOINT_LIMITS, READY_Q, forward_kinematics, solve_ik
from gpdap.kinematics.ik import POS_TOL, ROT_TOL, analytic_candidates
from gpdap.kinematics.model import default_model

LO, HI = JOINT_LIMITS


def _pose_error(T_a, T_b):
    pe = np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])
    c = np.clip(0.5 * (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0), -1.0, 1.0)
    return pe, np.arccos(c)


@pytest.mark.parametrize("seed_mode", ["near", "home"])
def test_round_trip_reachable_poses(seed_mode):
    rng = np.random.default_rng(7 if seed_mode == "near" else 8)
    ok = 0
    n = 150
    for _ in range(n):
        q = rng.uniform(LO, HI)
        T = forward_kinematics(q)
        seed = np.clip(q + rng.uniform(-0.3, 0.3, 6), LO, HI) if seed_mode == "near" else HOME_Q
        r = solve_ik(T, seed)
        assert np.all(r.q >= LO) and np.all(r.q <= HI)
        # the reported errors are the true errors of the returned q (checked by independent FK)
        pe, re = _pose_error(forward_kinematics(r.q), T)
        assert abs(pe - r.position_error) < 1e-9 and abs(re - r.rotation_error) < 1e-6
        if r.success:
            assert pe < POS_TOL and re < ROT_TOL
            ok += 1
            if seed_mode == "near":  # the nearest solution, not another branch
                assert np.abs(r.q - q).max() < 0.35 or np.abs(r.q - seed).max() <= np.abs(q - seed).max() + 1e-6
    assert ok / n >= (0.995 if seed_mode == "near" else 0.98)


def test_flange_frame_target():
    T = forward_kinematics(READY_Q, "flange")
    r = solve_ik(T, HOME_Q, frame="flange")
    assert r.success
    np.testing.assert_allclose(forward_kinematics(r.q, "flange"), T, atol=1e-6)


def test_closed_form_candidates_are_exact_and_in_limits():
    pm = default_model()
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(LO, HI)
        T = forward_kinematics(q, "flange")
        cands = analytic_candidates(T, pm, q)
        assert any(np.abs(c - q).max() < 1e-6 for c in cands)  # the generating q is among them
        for c in cands:
            assert np.all(c >= LO) and np.all(c <= HI)
            pe, re = _pose_error(forward_kinematics(c, "flange"), T)
            assert pe < 1e-9 and re < 1e-7


@pytest.mark.parametrize("shift", [np.array([1.5, 0.0, 0.0]), np.array([0.0, 0.0, 2.0]), np.array([0.0, -1.2, -0.5])])
def test_unreachable_pose_reports_failure_in_limits(shift):
    T = forward_kinematics(READY_Q)
    T[:3, 3] += shift
    r = solve_ik(T, READY_Q, restarts=2)
    assert not r.success
    assert np.all(r.q >= LO) and np.all(r.q <= HI)
    assert r.position_error > 0.1
    assert r.iterations > 0


def test_reachable_position_impossible_orientation_fails():
    # TCP pointing straight up 2 cm above the table, in front of the base: no joint vector does it
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, 0.02]
    r = solve_ik(T, READY_Q, restarts=2)
    assert not r.success and (r.position_error >= POS_TOL or r.rotation_error >= ROT_TOL)
    assert np.all(r.q >= LO) and np.all(r.q <= HI)


def test_bad_targets_raise():
    with pytest.raises(ConfigError, match="4x4"):
        solve_ik(np.eye(3), READY_Q)
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(ConfigError, match="rotation"):
        solve_ik(T, READY_Q)
    with pytest.raises(ConfigError, match="q_seed"):
        solve_ik(np.eye(4), [0.0] * 5)
    with pytest.raises(ConfigError, match="flange, tcp"):
        solve_ik(np.eye(4), READY_Q, frame="cam")
