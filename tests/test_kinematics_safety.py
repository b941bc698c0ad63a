"""The safety gate rejects each kind of bad command, naming the check and the joint."""
import numpy as np
import pytest

from gpdap.errors import ConfigError, SafetyError
from gpdap.kinematics import HOME_Q, JOINT_LIMITS, READY_Q, forward_kinematics
from gpdap.kinematics.collision import Obstacle
from gpdap.kinematics.safety import SafetyGate, SafetyLimits

LO, HI = JOINT_LIMITS
GATE = SafetyGate()


def _raises(check, fn, *args, joint=None):
    with pytest.raises(SafetyError) as ei:
        fn(*args)
    assert ei.value.check == check, str(ei.value)
    if joint is not None:
        assert ei.value.joint == joint
        assert f"J{joint + 1}" in str(ei.value)
    return ei.value


def test_accepts_and_copies_a_good_command():
    q = READY_Q.copy()
    out = GATE.check(q, q_prev=READY_Q)
    assert out.dtype == np.float64 and out.shape == (6,)
    out[0] = 1.0
    assert q[0] == READY_Q[0]  # a copy, not the caller's array


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("j", range(6))
def test_rejects_non_finite(bad, j):
    q = READY_Q.copy()
    q[j] = bad
    _raises("finite", GATE.check, q, joint=j)
    _raises("finite", GATE.check, READY_Q, q)  # a bad previous command too


@pytest.mark.parametrize("q", [np.zeros(5), np.zeros(7), np.zeros((2, 6)), "abc", None])
def test_rejects_bad_shape(q):
    _raises("shape", GATE.check, q)


@pytest.mark.parametrize("j", range(6))
@pytest.mark.parametrize("side", [-1, 1])
def test_rejects_each_joint_beyond_its_limit(j, side):
    q = READY_Q.copy()
    q[j] = (LO[j] - 0.05) if side < 0 else (HI[j] + 0.05)
    e = _raises("joint_limit", GATE.check, q, joint=j)
    assert "deg" in str(e)
    # and inside the margin band without a previous command to move inward from
    q[j] = (LO[j] + 0.004) if side < 0 else (HI[j] - 0.004)
    _raises("joint_limit", GATE.check, q, joint=j)


def test_margin_band_allows_moving_inward_only():
    # HOME_Q sits on the J2 / J3 limits; leaving it is allowed, going back out is not
    q = HOME_Q + np.array([0, 0.003, -0.003, 0, 0, 0])
    GATE.check(q, q_prev=HOME_Q)
    GATE.check(HOME_Q, q_prev=HOME_Q)  # holding the rest pose
    _raises("joint_limit", GATE.check, HOME_Q, q, joint=1)


@pytest.mark.parametrize("j", range(6))
def test_rejects_a_step_beyond_one_cycle(j):
    q = READY_Q.copy()
    q[j] += 1.01 * GATE.limits.max_step[j]
    _raises("step", GATE.check, q, READY_Q, joint=j)
    q[j] = READY_Q[j] + 0.99 * GATE.limits.max_step[j]
    GATE.check(q, READY_Q)


def test_rejects_tcp_outside_the_workspace():
    q = np.array([0.0, 1.2, -0.2, 0.0, 0.0, 0.0])  # reaching up
    p = forward_kinematics(q)[:3, 3]
    gate = SafetyGate(SafetyLimits(workspace_hi=(0.7, 0.6, p[2] - 0.01)))
    e = _raises("workspace", gate.check, q)
    assert "z" in str(e)
    q = np.array([0.0, 2.0, -0.3, 0.0, 1.0, 0.0])  # TCP under the table
    assert forward_kinematics(q)[2, 3] < 0
    _raises("workspace", GATE.check, q)


def test_rejects_collision_only_with_a_checker():
    T = forward_kinematics(READY_Q)
    box = Obstacle.from_box(T[:3, 3], (0.08, 0.08, 0.08), name="crate")
    GATE.check(READY_Q)  # no checker: not checked
    gate = GATE.with_obstacles([box])
    e = _raises("collision", gate.check, READY_Q)
    assert "crate" in str(e)
    GATE.with_obstacles([]).check(READY_Q)


def test_gripper():
    assert GATE.check_gripper(0.03) == 0.03
    _raises("joint_limit", GATE.check_gripper, 0.08)
    _raises("joint_limit", GATE.check_gripper, -0.001)
    _raises("finite", GATE.check_gripper, float("nan"))
    _raises("shape", GATE.check_gripper, "wide")


def test_trajectory_checks_every_sample_and_step():
    Q = np.linspace(READY_Q, READY_Q + 0.05, 20)  # 2.6 mrad steps
    out = GATE.check_trajectory(Q, READY_Q)
    assert out.shape == (20, 6)
    bad = Q.copy()
    bad[7, 3] = np.nan
    e = _raises("finite", GATE.check_trajectory, bad, READY_Q, joint=3)
    assert "sample 7" in str(e)
    _raises("step", GATE.check_trajectory, Q, READY_Q - 0.05, joint=0)  # first step from the start
    jump = Q.copy()
    jump[12:, 5] += 0.1
    assert "sample 12" in str(_raises("step", GATE.check_trajectory, jump, READY_Q, joint=5))
    _raises("shape", GATE.check_trajectory, Q[:, :5], READY_Q)


def test_limits_validate():
    with pytest.raises(ConfigError):
        SafetyLimits(max_step=(0.1,) * 5)
    with pytest.raises(ConfigError):
        SafetyLimits(workspace_lo=(0, 0, 1), workspace_hi=(1, 1, 0.5))
    with pytest.raises(ConfigError):
        SafetyLimits(joint_margin=-0.1)
    with pytest.raises(ConfigError):
        SafetyLimits(gripper_max=0.2)


def test_limits_ok_agrees_with_the_gate_on_trajectories():
    """limits_ok is the gate's limit/margin/step rule over a trajectory, without workspace or collision."""
    from gpdap.errors import SafetyError
    from gpdap.kinematics.model import JOINT_UPPER
    from gpdap.kinematics.safety import SafetyGate

    gate = SafetyGate()
    rng = np.random.default_rng(5)
    q0 = np.array([0.0, 1.2, -1.1, 0.0, 0.9, 0.0])
    agree = {True: 0, False: 0}
    for _ in range(40):
        goal = q0.copy()
        j = int(rng.integers(6))
        goal[j] = JOINT_UPPER[j] - rng.uniform(-0.002, 0.03)  # near, inside the margin, or past the limit
        Q = np.linspace(q0, goal, 400)
        ok = gate.limits_ok(Q, q0)
        try:
            for a, b in zip(Q, np.vstack([q0, Q[:-1]])):
                gate._check_limits(a, b)
                gate._check_step(a, b)
            ref = True
        except SafetyError:
            ref = False
        assert ok == ref
        agree[ok] += 1
    assert agree[True] and agree[False]  # both outcomes exercised
    assert not gate.limits_ok(np.array([[np.nan] * 6]), q0)
