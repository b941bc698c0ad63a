"""Collision: known colliding and free configurations, the reported pair, obstacles, the gripper."""
import coal
import numpy as np
import pytest

from gpdap.errors import ConfigError
from gpdap.kinematics import HOME_Q, READY_Q, forward_kinematics, link_poses
from gpdap.kinematics.collision import CollisionChecker, Obstacle

CHECKER = CollisionChecker()


def test_rest_and_ready_poses_are_free():
    for q in (HOME_Q, READY_Q):
        r = CHECKER.check(q)
        assert not r.colliding and r.min_distance >= 0.0


def test_tcp_pushed_into_the_table():
    q = READY_Q.copy()
    q[1] = 1.9  # shoulder down: the TCP ends 5 mm under the table top
    assert forward_kinematics(q)[2, 3] < 0
    r = CHECKER.check(q)
    assert r.colliding and "table" in r.pair and r.min_distance < 0
    assert not CollisionChecker(table_z=None).check(q).colliding  # no table, no contact
    assert CollisionChecker(table_z=-0.05).check(q).colliding is False


def test_forearm_into_a_box():
    L = link_poses(READY_Q)
    mid = (L[2] @ np.array([-0.022, -0.12, 0.0, 1.0]))[:3]  # forearm midpoint in base
    box = Obstacle.from_box(mid + [0.0, 0.0, 0.03], (0.1, 0.1, 0.04), yaw=0.4, name="shelf")
    r = CollisionChecker(obstacles=[box]).check(READY_Q)
    assert r.colliding and r.pair == ("link3", "shelf")
    far = Obstacle.from_box(mid + [0.0, 0.5, 0.0], (0.1, 0.1, 0.04), name="far")
    r = CollisionChecker(obstacles=[far]).check(READY_Q)
    assert not r.colliding


@pytest.mark.parametrize(
    "q, pair",
    [
        ([-2.35, 0.06, -0.05, -0.27, 0.95, 1.07], ("link1", "link6")),  # folded, gripper into the shoulder
        ([-2.1, 1.8, -0.2, 0.2, 1.13, -0.76], ("base", "link6")),  # reaching down onto the base
        ([1.5, 3.11, -0.12, 1.06, 1.01, -1.1], ("base", "link4")),
    ],
)
def test_known_self_collisions(q, pair):
    r = CHECKER.check(q)
    assert r.colliding and r.pair == pair


def test_distance_matches_a_direct_coal_query():
    # the box-vs-TCP-finger clearance equals coal's own distance between the same primitives
    T = forward_kinematics(READY_Q, "flange")
    center = forward_kinematics(READY_Q)[:3, 3] + [0.0, 0.0, -0.1]
    box = Obstacle.from_box(center, (0.04, 0.04, 0.04), name="cube")
    chk = CollisionChecker(obstacles=[box], table_z=None)
    names = chk.pair_names
    d = chk.distances(READY_Q, 0.07)
    k = names.index(("finger_left", "cube"))
    from gpdap.kinematics.model import finger_boxes
    fb = finger_boxes(0.07)[0]
    T_f = T.copy()
    T_f[:3, 3] = T[:3, :3] @ np.asarray(fb.center) + T[:3, 3]
    res = coal.DistanceResult()
    ref = coal.distance(coal.Box(*(2 * np.asarray(fb.half))), coal.Transform3s(T_f[:3, :3], T_f[:3, 3]),
                        coal.Box(0.04, 0.04, 0.04), coal.Transform3s(np.eye(3), center), coal.DistanceRequest(), res)
    assert abs(d[k] - ref) < 1e-6


def test_gripper_width_moves_the_fingers():
    T = forward_kinematics(READY_Q, "flange")
    tcp = forward_kinematics(READY_Q)[:3, 3]
    # a thin plate between the fingers: free when open, hit when closed
    y = T[:3, 1]
    yaw = np.arctan2(y[1], y[0])
    plate = Obstacle.from_box(tcp, (0.01, 0.03, 0.03), yaw=yaw, name="plate")
    chk = CollisionChecker(obstacles=[plate])
    wide, closed = chk.check(READY_Q, 0.07), chk.check(READY_Q, 0.0)
    assert closed.colliding and closed.pair[1] == "plate" and "finger" in closed.pair[0]
    assert not wide.colliding
    again = chk.check(READY_Q, 0.07)  # switching back restores the placement
    assert not again.colliding and abs(again.min_distance - wide.min_distance) < 1e-9


def test_margin_and_with_obstacles():
    box = Obstacle.from_box([0.33, 0.0, 0.1], (0.05, 0.05, 0.05), name="b")
    base = CollisionChecker(margin=0.005)
    chk = base.with_obstacles([box])
    assert chk.margin == 0.005 and chk.obstacles == (box,)
    assert not base.check(HOME_Q).colliding  # the rest pose stays free whatever the margin
    d_box = min(d for (a, b), d in zip(chk.pair_names, chk.distances(READY_Q)) if b == "b")
    assert d_box > 0.005
    wide = CollisionChecker(obstacles=[box], margin=d_box + 0.002).check(READY_Q)
    assert wide.colliding and wide.pair[1] == "b"


def test_bad_inputs():
    with pytest.raises(ConfigError):
        Obstacle("x", np.eye(3), (0.1, 0.1, 0.1))
    with pytest.raises(ConfigError):
        Obstacle("x", np.eye(4), (0.1, -0.1, 0.1))
    with pytest.raises(ConfigError):
        CollisionChecker(obstacles=["box"])
    with pytest.raises(ConfigError, match="6 entries"):
        CHECKER.check(np.zeros(5))
