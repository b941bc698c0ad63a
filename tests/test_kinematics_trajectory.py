"""Trajectories: limits respected (finite differences), targets clamped, paths chained, Cartesian
lines straight and continuous, and every returned trajectory passes the safety gate."""
import numpy as np
import pytest

from gpdap.errors import ConfigError, SafetyError
from gpdap.kinematics import HOME_Q, JOINT_LIMITS, READY_Q, forward_kinematics
from gpdap.kinematics.collision import Obstacle
from gpdap.kinematics.ik import KinematicsError
from gpdap.kinematics.safety import SafetyGate
from gpdap.kinematics.trajectory import (
    TrajectoryLimits,
    cartesian_approach,
    plan_joint_trajectory,
    plan_path,
)

LO, HI = JOINT_LIMITS
GATE = SafetyGate()
LIM = TrajectoryLimits()


def _assert_within_limits(tr, lim=LIM, tol=1e-6):
    dt = tr.dt
    np.testing.assert_allclose(np.diff(tr.t), dt, atol=1e-9)
    v = np.diff(tr.q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    j = np.diff(a, axis=0) / dt
    assert np.all(np.abs(v) <= np.asarray(lim.max_velocity) * (1 + tol) + tol)
    assert np.all(np.abs(a) <= np.asarray(lim.max_acceleration) * (1 + tol) + tol)
    assert np.all(np.abs(j) <= np.asarray(lim.max_jerk) * (1 + tol) + tol)
    assert np.all(np.abs(tr.qd) <= np.asarray(lim.max_velocity) * (1 + tol))


def test_home_to_ready_respects_limits_and_passes_the_gate():
    tr = plan_joint_trajectory(HOME_Q, READY_Q)
    np.testing.assert_array_equal(tr.q[0], HOME_Q)
    np.testing.assert_allclose(tr.q[-1], READY_Q, atol=1e-12)
    np.testing.assert_allclose(tr.qd[-1], 0.0)
    _assert_within_limits(tr)
    GATE.check_trajectory(tr.q, HOME_Q)


def test_random_motions_from_moving_states():
    rng = np.random.default_rng(0)
    lo, hi = np.maximum(LO + 0.02, READY_Q - 0.5), np.minimum(HI - 0.02, READY_Q + 0.5)
    planned = refused = 0
    while planned < 20:
        q0, q1 = rng.uniform(lo, hi), rng.uniform(lo, hi)
        qd0 = rng.uniform(-0.3, 0.3, 6)
        qdd0 = rng.uniform(-0.5, 0.5, 6)
        try:
            tr = plan_joint_trajectory(q0, q1, qd0, qdd0)
        except SafetyError as e:  # the planner refuses what the gate would refuse
            assert e.check == "workspace"
            with pytest.raises(SafetyError):
                GATE.check_trajectory(plan_joint_trajectory(q0, q1, qd0, qdd0, gate=None).q, q0)
            refused += 1
            continue
        planned += 1
        np.testing.assert_allclose(tr.qd[0], qd0, atol=1e-9)
        np.testing.assert_allclose(tr.qdd[0], qdd0, atol=1e-9)
        np.testing.assert_allclose(tr.q[-1], q1, atol=1e-9)
        _assert_within_limits(tr)
        GATE.check_trajectory(tr.q, q0)
    assert refused < planned


def test_planning_with_obstacles_refuses_a_colliding_motion():
    q1 = READY_Q + [0.8, 0.0, 0.0, 0.0, 0.0, 0.0]
    mid = forward_kinematics(READY_Q + [0.4, 0, 0, 0, 0, 0])[:3, 3]
    gate = GATE.with_obstacles([Obstacle.from_box(mid, (0.06, 0.06, 0.06), name="post")])
    with pytest.raises(SafetyError) as ei:
        plan_joint_trajectory(READY_Q, q1, gate=gate)
    assert ei.value.check == "collision" and "post" in str(ei.value)
    plan_joint_trajectory(READY_Q, q1)  # free without the post


def test_custom_limits_are_obeyed():
    lim = TrajectoryLimits(max_velocity=(0.2,) * 6, max_acceleration=(0.5,) * 6, max_jerk=(2.0,) * 6)
    tr = plan_joint_trajectory(READY_Q, READY_Q + 0.4, limits=lim)
    _assert_within_limits(tr, lim)
    assert tr.duration > plan_joint_trajectory(READY_Q, READY_Q + 0.4).duration


def test_targets_are_clamped_inside_the_margin():
    tr = plan_joint_trajectory(READY_Q, [3.0, 1.0, 0.2, -2.0, 0.0, 0.0])
    margin = GATE.limits.joint_margin
    np.testing.assert_allclose(tr.target, [HI[0] - margin, 1.0, HI[2] - margin, LO[3] + margin, 0.0, 0.0])
    np.testing.assert_allclose(tr.q[-1], tr.target)
    GATE.check_trajectory(tr.q, READY_Q)


def test_start_far_outside_the_limits_is_an_error():
    with pytest.raises(KinematicsError, match="J2"):
        plan_joint_trajectory([0.0, -0.2, -1.0, 0.0, 0.0, 0.0], READY_Q)
    # encoder noise at the rest pose is tolerated (start clamped into the limits)
    tr = plan_joint_trajectory(HOME_Q + [0, -0.0005, 0.0005, 0, 0, 0], READY_Q)
    GATE.check_trajectory(tr.q, tr.q[0])


def test_path_chains_segments_at_rest():
    pts = [HOME_Q, READY_Q, READY_Q + [0.4, 0.1, -0.2, 0.3, 0.2, 0.5], READY_Q]
    tr = plan_path(pts)
    _assert_within_limits(tr)
    GATE.check_trajectory(tr.q, HOME_Q)
    for p in pts[1:]:  # every via point is reached at rest
        k = int(np.argmin(np.abs(tr.q - p).max(axis=1)))
        assert np.abs(tr.q[k] - p).max() < 1e-9 and np.abs(tr.qd[k]).max() < 1e-9
    with pytest.raises(ConfigError):
        plan_path([READY_Q])


def test_cartesian_approach_is_a_straight_line():
    T0 = forward_kinematics(READY_Q)
    goal = T0.copy()
    goal[:3, 3] += [0.03, 0.02, -0.06]
    tr = cartesian_approach(READY_Q, goal, speed=0.05)
    P = np.array([forward_kinematics(q)[:3, 3] for q in tr.q])
    d = goal[:3, 3] - T0[:3, 3]
    u = d / np.linalg.norm(d)
    off = (P - T0[:3, 3]) - np.outer((P - T0[:3, 3]) @ u, u)
    assert np.abs(off).max() < 1e-4  # on the line to IK tolerance
    np.testing.assert_allclose(P[-1], goal[:3, 3], atol=1e-4)
    speed = np.linalg.norm(np.diff(P, axis=0), axis=1) / tr.dt
    assert speed.max() <= 0.05 * 1.01
    assert np.all(np.diff((P - T0[:3, 3]) @ u) >= -1e-6)  # monotone progress
    GATE.check_trajectory(tr.q, READY_Q)


def test_cartesian_approach_with_rotation():
    T0 = forward_kinematics(READY_Q)
    c, s = np.cos(0.3), np.sin(0.3)
    goal = T0.copy()
    goal[:3, :3] = T0[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # spin about the approach axis
    goal[2, 3] -= 0.02
    tr = cartesian_approach(READY_Q, goal)
    np.testing.assert_allclose(forward_kinematics(tr.q[-1]), goal, atol=1e-4)
    GATE.check_trajectory(tr.q, READY_Q)


def test_cartesian_line_out_of_reach_raises():
    goal = forward_kinematics(READY_Q)
    goal[0, 3] += 0.8
    with pytest.raises(KinematicsError, match="infeasible|continuous"):
        cartesian_approach(READY_Q, goal, speed=0.2)


def test_limits_validate():
    with pytest.raises(ConfigError, match="rated"):
        TrajectoryLimits(max_velocity=(10.0,) * 6)
    with pytest.raises(ConfigError):
        TrajectoryLimits(max_jerk=(0.0,) * 6)
