"""One trial, backend-agnostic: reset -> perceive -> act -> stream -> judge -> log.

Per policy step k (``spec.max_steps`` = T of them at most):

1. read the joint state and a wrist RGB-D frame; ``T_base_cam = FK(q) . T_flange_cam``;
2. the target locator updates the ROI; every ``spec.detect_every`` steps (and at step 0) the
   cloud goes through the grasp detector, the grasps into the base frame and into the fusion;
3. the observation (``gpdap.policy.observation``) goes to the policy; its action is clipped by
   the spec (a NaN or huge action stops the trial);
4. the TCP delta becomes a TCP goal, IK seeded from the current joints, a ruckig trajectory that
   the safety gate checks sample by sample (joint limits, per-cycle step, workspace, collision
   with the table and the layout's obstacles), streamed through ``PiperArm`` at 200 Hz, padded
   with holds to the policy period;
5. metrics (ground truth in the mock only) and the step go to the trial log.

On a grasp trigger (or at step T) the best fused grasp inside the ROI that IK and the collision
check accept is executed: joint move to a pre-grasp 8 cm back along its approach, straight-line
approach, close, 5 cm straight lift. Success as in the paper: visibility >= 80 % reached, TCP
within 10 cm of the target, no collision. A trial also ends on a collision, a safety rejection, a
driver error, a policy error or Ctrl-C; the arm is always left stopped (the backend's close).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from gpdap.errors import ConfigError, DriverError, GpdapError, PolicyError, SafetyError
from gpdap.kinematics import forward_kinematics
from gpdap.kinematics.ik import POS_TOL, ROT_TOL, IKResult, KinematicsError, solve_ik
from gpdap.kinematics.model import DH_A, DH_D, DH_THETA_OFFSET, GRIPPER_STROKE, JOINT_LOWER, JOINT_UPPER, TCP_OFFSET
from gpdap.policy.base import Action, SceneInfo, clip_action
from gpdap.policy.observation import build_observation
from gpdap.policy.spec import PolicySpec
from gpdap.triallog import TrialLogWriter

BACKENDS = ("mock", "real")
LEVELS = ("none", "simple", "medium", "hard")


@dataclass(frozen=True, kw_only=True)
class TrialConfig:
    backend: str = "mock"
    policy: str = "gpdap-default"  # the shipped learned policy (gpdap.policy.baselines.DEFAULT_POLICY)
    level: str = "medium"
    seed: int = 0
    placement: str = "reset"
    target_from: str = "layout"
    spec: PolicySpec = field(default_factory=PolicySpec)
    can_channel: str = "can0"
    calib: str | None = None  # hand-eye YAML; the mock uses its true mount when None
    out_dir: str = "trials"
    pregrasp: float = 0.08  # [m] back along the approach
    lift: float = 0.05  # [m]
    grasp_candidates: int = 8  # best ROI grasp families tried in turn at the trigger (grasp_choices)
    # [m] the grasp's straight approach (gripper at its approach opening) and its lift keep this clear of the
    # layout's exact boxes: the arm lags a planned line by a millimetre or two, the gate's own check has none
    sweep_clearance: float = 0.004
    approach_speed: float = 0.1  # [m/s] straight-line approach and lift
    success_visibility: float = 0.8
    success_distance: float = 0.10  # [m]
    log_images: bool = True
    noise: bool = True

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ConfigError(f"unknown backend {self.backend!r}; choose one of {', '.join(BACKENDS)}")
        if self.level not in LEVELS:
            raise ConfigError(f"unknown level {self.level!r}; choose one of {', '.join(LEVELS)}")
        if self.target_from not in ("layout", "color"):
            raise ConfigError(f"unknown target locator {self.target_from!r}; choose one of layout, color")
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed}")
        if not 0.0 <= self.sweep_clearance < 0.05:
            raise ConfigError(f"sweep_clearance must be in [0, 0.05) m, got {self.sweep_clearance}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["spec"] = self.spec.to_dict()
        return d


@dataclass
class TrialResult:
    success: bool = False
    max_visibility: float = 0.0  # target visibility over the frames of the policy's steps (not the final approach)
    min_distance: float | None = None  # [m] TCP to target (ground truth; None on the real arm)
    collision: bool = False
    lifted: bool = False
    steps: int = 0
    sim_time: float = 0.0  # [s] trial clock
    wall_time: float = 0.0  # [s]
    log: str = ""
    reason: str = ""
    message: str = ""
    policy: str = ""
    level: str = ""
    seed: int = 0
    final_roi_score: float = 0.0
    grasp_attempted: bool = False
    grasp_rejections: int = 0  # grasp triggers refused before the step limit (no executable grasp yet)

    def to_dict(self) -> dict:
        return asdict(self)


def apply_delta(T_base_tcp: np.ndarray, action: Action) -> np.ndarray:
    """The TCP goal: translation added in base, rotation vector applied in base about the TCP."""
    T = np.array(T_base_tcp, dtype=float)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(action.rotation, float)).as_matrix() @ T[:3, :3]
    T[:3, 3] = T[:3, 3] + action.translation
    return T


class Perception:
    """Camera frame -> ROI, detection every N steps, fusion, ROI score, observed occupancy."""

    def __init__(self, *, T_flange_cam, detector, fusion, locator, occupancy_voxel: float = 0.01,
                 max_range: float = 0.6, table_clearance: float = 0.004):
        self.table_clearance = float(table_clearance)  # [m] points lower than this above z = 0 are the table
        self.T_flange_cam = np.asarray(T_flange_cam, float)
        self.detector, self.fusion, self.locator = detector, fusion, locator
        self.voxel, self.max_range = occupancy_voxel, max_range
        self.occ_keys = np.zeros(0, np.int64)
        self.last_detections = 0

    def perceive(self, frame, q, detect: bool) -> dict:
        from gpdap.perception.fusion import roi_score
        from gpdap.perception.pointcloud import transform_points
        from gpdap.policy.baselines import voxel_codes

        T_base_cam = forward_kinematics(q, "flange") @ self.T_flange_cam
        roi = self.locator.update(frame, T_base_cam)
        n_new = 0
        if detect:
            pts = cloud_from_frame(frame, self.max_range)  # (N, 3) cam
            R, t = T_base_cam[:3, :3], T_base_cam[:3, 3]
            z = pts[:, 0] * R[2, 0] + pts[:, 1] * R[2, 1] + pts[:, 2] * R[2, 2] + t[2]  # (N,) height in base
            keep = np.flatnonzero(z > self.table_clearance)  # the table is cropped: objects only
            pts = np.take(pts, keep, axis=0)
            pb = transform_points(T_base_cam, pts)  # (M, 3) base (only the points above the table)
            if len(pts):
                grasps = self._detect(pts, T_base_cam)
                n_new = len(grasps)
                if n_new:
                    self.fusion.add(grasps.transform(T_base_cam))
                self.occ_keys = np.union1d(self.occ_keys, voxel_codes(pb, self.voxel))
        fused = self.fusion.grasps
        score, n_roi = 0.0, 0
        if roi is not None and len(fused):
            score = roi_score(self.fusion, roi)
            n_roi = int(roi.contains(fused.translations).sum())
        self.last_detections = n_new
        return {"T_base_cam": T_base_cam, "roi": roi, "fused": fused, "roi_score": score, "roi_grasps": n_roi,
                "detected": detect, "new_grasps": n_new,
                "occupancy": {"voxel": self.voxel, "keys": self.occ_keys}}


    def _detect(self, pts, T_base_cam):
        """Detection on the cloud cropped above the table; the antipodal detector is told the table plane."""
        try:
            from gpdap.perception.antipodal import AntipodalDetector, plane_in_camera
        except ImportError:  # pragma: no cover
            return self.detector.detect(pts)
        if isinstance(self.detector, AntipodalDetector):
            return self.detector.detect(pts, support=plane_in_camera(T_base_cam))
        return self.detector.detect(pts)


def cloud_from_frame(frame, max_range: float) -> np.ndarray:
    """(N, 3) camera-frame points [m] of the valid depth pixels within ``max_range``."""
    try:
        from gpdap.perception import pointcloud as pc

        pts = pc.depth_to_points(frame.depth, frame.intrinsics)
    except (ImportError, AttributeError):  # the documented operation, locally (see gpdap.perception.pointcloud)
        K = frame.intrinsics
        v, u = np.nonzero(frame.depth > 0)
        z = frame.depth[v, u].astype(np.float64)
        pts = np.c_[(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z]
    pts = np.asarray(pts).reshape(-1, 3)
    z = pts[:, 2]
    keep = np.flatnonzero((z > 0) & (z < np.float64(max_range)))  # compared in float64 whatever the dtype
    return np.take(pts, keep, axis=0).astype(np.float64, copy=False)


_SHOULDER_Z = float(DH_D[0])  # [m] the J2 axis crosses the base z axis this high
_WRIST_BACK = float(DH_D[5])  # [m] flange origin -> wrist centre, back along the flange z axis
_L_FOREARM = math.hypot(float(DH_A[3]), float(DH_D[3]))  # [m] elbow -> wrist centre
_REACH = (abs(float(DH_A[2]) - _L_FOREARM), float(DH_A[2]) + _L_FOREARM)  # [m] wrist centre from the shoulder
# a pose IK could still call a success has its wrist centre within POS_TOL + (d6 + tcp) * ROT_TOL (~0.5 mm)
# of the target's: beyond the reach by more than this margin, no joint vector succeeds
REACH_MARGIN = max(0.002, 2.0 * (POS_TOL + (_WRIST_BACK + TCP_OFFSET) * ROT_TOL))  # [m]


def reach_excess(T_base_tcp: np.ndarray, tcp_offset: float = TCP_OFFSET) -> float:
    """How far [m] the wrist centre of a TCP pose lies outside the PiPER's reach from the shoulder
    (negative inside), ignoring the joint limits: a few float operations, no IK."""
    T = np.asarray(T_base_tcp, float)
    w = T[:3, 3] - (tcp_offset + _WRIST_BACK) * T[:3, 2]  # (3,) wrist centre [m] base
    rho = math.sqrt(w[0] * w[0] + w[1] * w[1] + (w[2] - _SHOULDER_Z) ** 2)
    return max(rho - _REACH[1], _REACH[0] - rho)


_A2, _A3, _D4 = float(DH_A[2]), float(DH_A[3]), float(DH_D[3])
_PHI34 = math.atan2(_D4, _A3)
_OFF2, _OFF3 = float(DH_THETA_OFFSET[1]), float(DH_THETA_OFFSET[2])
_LO, _HI = JOINT_LOWER.tolist(), JOINT_UPPER.tolist()
# a pose IK could call a success lies within ~0.1 mm / 0.1 deg of an exact solution: away from the singular
# configurations excluded below, that is within a few mrad in every joint; this margin is ~10x that
LIMIT_MARGIN = 0.05  # [rad]


def _limit_excess(v: float, j: int) -> float:
    """How far [rad] angle ``v`` (or any 2 pi multiple of it) lies outside joint j's range, at best."""
    v = math.atan2(math.sin(v), math.cos(v))
    return min(max(_LO[j] - c, c - _HI[j], 0.0) for c in (v, v - 2.0 * math.pi, v + 2.0 * math.pi))


def limits_exclude(T_base_tcp: np.ndarray, tcp_offset: float = TCP_OFFSET) -> bool:
    """True when every exact joint solution of a TCP pose lies well outside the joint limits (by more than
    ``LIMIT_MARGIN`` in some joint), so that no in-limit joint vector reaches it within IK's tolerance.

    The PiPER's closed form (spherical wrist, as in :mod:`gpdap.kinematics.ik`) has at most 8 solutions:
    two shoulder and two elbow branches for the wrist centre, two wrist flips. Near a singular
    configuration (wrist centre near the J1 axis, elbow stretched, J5 near 0) the solutions are not
    isolated and this returns False: IK decides. Also False for poses beyond the reach (see
    :func:`reach_excess`)."""
    T = np.asarray(T_base_tcp, float)
    (r00, r01, r02, px), (r10, r11, r12, py), (r20, r21, r22, pz) = T[:3].tolist()
    k = tcp_offset + _WRIST_BACK
    wx, wy, wz = px - k * r02, py - k * r12, pz - k * r22  # wrist centre [m] base
    rxy = math.hypot(wx, wy)
    Y = _SHOULDER_Z - wz
    K = (rxy * rxy + Y * Y - _A2 * _A2 - _L_FOREARM * _L_FOREARM) / (2.0 * _A2)
    if not (rxy > 0.05 and abs(K) < 0.98 * _L_FOREARM):
        return False
    acos = math.acos(K / _L_FOREARM)
    cols = ((r00, r10, r20), (r01, r11, r21), (r02, r12, r22))  # R columns (the flange's = the TCP's)

    def dot(u, v):
        return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]

    q1a = math.atan2(wy, wx)
    for q1, X in ((q1a, rxy), (q1a + math.pi, -rxy)):
        if _limit_excess(q1, 0) > LIMIT_MARGIN:
            continue
        c1, s1 = math.cos(q1), math.sin(q1)
        for th3 in (_PHI34 + acos, _PHI34 - acos):
            c3, s3 = math.cos(th3), math.sin(th3)
            x, y = _A2 + _A3 * c3 + _D4 * s3, _A3 * s3 - _D4 * c3
            th2 = math.atan2(Y, X) - math.atan2(y, x)
            if _limit_excess(th2 - _OFF2, 1) > LIMIT_MARGIN or _limit_excess(th3 - _OFF3, 2) > LIMIT_MARGIN:
                continue
            c23, s23 = math.cos(th2 + th3), math.sin(th2 + th3)
            a, b, c = (c1 * c23, s1 * c23, -s23), (-c1 * s23, -s1 * s23, -c23), (-s1, c1, 0.0)
            m02, m12, m22 = dot(a, cols[2]), dot(c, cols[2]), -dot(b, cols[2])
            m20, m21 = -dot(b, cols[0]), -dot(b, cols[1])
            s5 = math.hypot(m02, m12)
            if s5 < 0.2:  # J5 near 0: J4 and J6 are not isolated
                return False
            for g in (1.0, -1.0):
                q4, q5, q6 = math.atan2(g * m12, g * m02), math.atan2(g * s5, m22), math.atan2(g * m21, -g * m20)
                if max(_limit_excess(q4, 3), _limit_excess(q5, 4), _limit_excess(q6, 5)) <= LIMIT_MARGIN:
                    return False  # a solution in (or just outside) the limits: IK decides
    return True


def ik_in_reach(T_base_tcp, q_seed, **kwargs) -> IKResult:
    """:func:`~gpdap.kinematics.ik.solve_ik`, with cheap tests first: a TCP pose whose wrist centre lies
    farther from the shoulder than the arm reaches (by more than ``REACH_MARGIN``), or whose every exact
    solution lies well outside the joint limits (:func:`limits_exclude`), fails at once, where
    ``solve_ik`` would spend its DLS iterations and random restarts to fail (the feasibility searches
    below try many such poses). Same ``success`` as ``solve_ik``; on that early failure ``q`` is the seed
    (clipped to the limits), ``position_error`` a lower bound of the true one and ``iterations`` 0."""
    excess = reach_excess(T_base_tcp)
    if excess > REACH_MARGIN or (excess < -REACH_MARGIN and limits_exclude(T_base_tcp)):
        q = np.clip(np.asarray(q_seed, float).reshape(-1), JOINT_LOWER, JOINT_UPPER)
        return IKResult(q=q, success=False, position_error=float(max(0.0, excess - REACH_MARGIN / 2)),
                        rotation_error=float("nan"), iterations=0)
    return solve_ik(T_base_tcp, q_seed, **kwargs)


# [rad] about the grasp's closing axis, smallest first: 5 deg steps to +-30 (at the edge of the reach the feasible
# window of a target's grasps is 5-15 deg wide), then 40/50/60
TILTS = np.deg2rad([0.0] + [v for a in (5, 10, 15, 20, 25, 30, 40, 50, 60) for v in (a, -a)])


APPROACH_EXTRA_OPENING = 0.02  # [m] the gripper approaches open this much wider than the grasp width


def approach_opening(width: float) -> float:
    """The gripper opening [m] for the approach to a grasp of ``width`` [m]: 2 cm wider, within the stroke
    (what :meth:`_Runner._grasp` and ``sim_mock.metrics.grasp_and_lift`` open to)."""
    return min(GRIPPER_STROKE, float(width) + APPROACH_EXTRA_OPENING)


def _about_closing(R: np.ndarray, a: float) -> np.ndarray:
    """R turned by ``a`` about its own closing axis (column y): the fingers keep their contact faces."""
    c, s = np.cos(a), np.sin(a)
    return R @ np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


SHALLOWER_STEP = 0.01  # [m] a grasp that collides is tried again this much shallower, step by step,
MIN_GRASP_DEPTH = 0.02  # [m] down to fingertips this far past the contact surface (or the detected depth if less)


def _depths(d: float):
    """The detected depth ``d`` [m], then shallower ones in SHALLOWER_STEP steps down to MIN_GRASP_DEPTH."""
    yield d
    k = 1
    while d - k * SHALLOWER_STEP >= MIN_GRASP_DEPTH - 1e-9:
        yield d - k * SHALLOWER_STEP
        k += 1


FAMILY_TRANSLATION = 0.01  # [m] fused grasps this close, with closing axes within FAMILY_ANGLE, are one family
FAMILY_ANGLE = np.deg2rad(8.0)  # (the detector's own family NMS, AntipodalConfig.nms_*)


def grasp_choices(fused, roi, q, collision, n: int, pregrasp: float, restarts: int = 2, grasp_collision=None):
    """The best ``n`` grasp families inside the ROI, in score order, and for each the variants a parallel gripper
    executes the same way: turned 180 deg about the approach, and tilted about the closing axis (the
    fingers still close on the same two faces; needed at the edge of the reach, where the detected
    approach may be out of reach). The first whose pre-grasp and grasp poses IK reaches, collision-free
    (table, layout obstacles; at the grasp with the gripper at the approach's opening), with the approach
    pointing down at least a little, wins. A variant that reaches but collides is tried shallower
    (:func:`_depths`: fingertips 1 cm less far past the contacts, at least 2 cm): among neighbours the
    wrist is what hits them, and the detector's family keeps only its best-scoring, usually deepest,
    depth. A fused grasp within FAMILY_TRANSLATION of a better one, closing along the same axis (its turn
    about that axis, as the detector emits them), is not tried again and does not count in ``n``.
    Yields (T_grasp, T_pre, q_pre, width, score), best first."""
    from gpdap.perception.grasps import grasp_to_tcp_pose

    if roi is None or fused is None or len(fused) == 0:
        return
    gc = grasp_collision if grasp_collision is not None else collision
    inside = np.flatnonzero(roi.contains(fused.translations))
    order = inside[np.argsort(-fused.scores[inside], kind="stable")]
    tried_t, tried_c = np.zeros((0, 3)), np.zeros((0, 3))
    for i in order:
        if len(tried_t) >= n:
            return
        R, t, d0, w = fused.rotations[i], fused.translations[i], float(fused.depths[i]), float(fused.widths[i])
        # one family per centre and closing axis: its other turns about that axis are the TILTS below
        if len(tried_t) and np.any((np.sum((tried_t - t) ** 2, axis=1) <= FAMILY_TRANSLATION ** 2)
                                   & (np.abs(tried_c @ R[:, 1]) >= np.cos(FAMILY_ANGLE))):
            continue
        tried_t, tried_c = np.vstack([tried_t, t]), np.vstack([tried_c, R[:, 1]])
        for tilt in TILTS:
            for flip in (False, True):  # a parallel gripper is symmetric about its approach axis
                Ri = _about_closing(R @ np.diag([1.0, -1.0, -1.0]) if flip else R, tilt)
                if Ri[2, 0] > -0.2:  # approach (column x) must point down: fingers never sweep the table
                    continue
                for d in _depths(d0):
                    T_g = grasp_to_tcp_pose(Ri, t, d)
                    T_pre = grasp_to_tcp_pose(Ri, t, d, standoff=pregrasp)
                    r_pre = ik_in_reach(T_pre, q, restarts=restarts)
                    if not r_pre.success:
                        break  # shallower is no nearer the reach to speak of
                    if collision is not None and collision.check(r_pre.q).colliding:
                        continue
                    r_g = ik_in_reach(T_g, r_pre.q, restarts=0)
                    if not r_g.success:
                        break
                    # the fingers stand at the approach's opening there, until they close
                    if gc is not None and gc.check(r_g.q, approach_opening(w)).colliding:
                        continue
                    yield T_g, T_pre, r_pre.q, w, float(fused.scores[i])
                    break


def roi_face_poses(roi, standoff: float, tilts_deg=range(-70, 71, 10)) -> list[np.ndarray]:
    """TCP poses (4x4) of an ROI box's face grasps backed off ``standoff`` [m] along their approach: closing
    along either horizontal face normal (both signs), the approach turned about the closing axis by each tilt
    from straight down, the TCP over the top face's centre. Not grasps (nothing is detected): where
    :meth:`_Runner._approach_only` tries to bring the TCP when no fused grasp is executable."""
    c, size, yaw = np.asarray(roi.center, float), np.asarray(roi.size, float), float(roi.yaw)
    top = c + [0.0, 0.0, 0.5 * size[2]]
    out = []
    for tilt in np.deg2rad(np.asarray(sorted(tilts_deg, key=abs), float)):
        for k in range(2):
            ang = yaw + k * np.pi / 2
            for sign in (1.0, -1.0):
                y = np.array([sign * np.cos(ang), sign * np.sin(ang), 0.0])  # closing
                z = np.cos(tilt) * np.array([0.0, 0.0, -1.0]) + np.sin(tilt) * np.cross([0.0, 0.0, -1.0], y)
                T = np.eye(4)
                T[:3, :3] = np.column_stack([np.cross(y, z), y, z])
                T[:3, 3] = top - standoff * z
                out.append(T)
    return out


def roi_lookat_poses(roi, dists=(0.05, 0.065), elevations_deg=(30, 45, 15, 60, 75),
                     azimuths_deg=(0, 15, -15, 30, -30, 45, -45, 60, -60, 75, -75)) -> list[np.ndarray]:
    """TCP poses (4x4) ``dists`` [m] from the centre of the ROI's top face on the robot's side of it, the approach
    axis (z) pointing at that point: at each elevation above the horizontal and each azimuth off the line from
    the target back to the robot's base, the closing axis horizontal (both rolls). At the far edge of the
    reach, behind tall obstacles, where no pose over the target is reachable, these still bring the TCP
    within the paper's 10 cm of the target's centre."""
    c = np.asarray(roi.center, float) + [0.0, 0.0, 0.5 * float(roi.size[2])]
    back = -np.array([c[0], c[1], 0.0]) / max(np.hypot(c[0], c[1]), 1e-9)  # horizontal, target -> base
    up = np.array([0.0, 0.0, 1.0])
    out = []
    for d in dists:
        for el in np.deg2rad(np.asarray(elevations_deg, float)):
            for az in np.deg2rad(np.asarray(azimuths_deg, float)):
                ca, sa = np.cos(az), np.sin(az)
                h = np.array([ca * back[0] - sa * back[1], sa * back[0] + ca * back[1], 0.0])
                u = np.cos(el) * h + np.sin(el) * up  # centre -> TCP
                z = -u
                y0 = np.cross(z, up)
                y0 /= np.linalg.norm(y0)
                for y in (y0, -y0):  # either roll of the symmetric gripper (J6 reaches only one of them)
                    T = np.eye(4)
                    T[:3, :3] = np.column_stack([np.cross(y, z), y, z])
                    T[:3, 3] = c + d * u
                    out.append(T)
    return out


def choose_grasp(*args, **kwargs):
    """The first of :func:`grasp_choices` (see there), or None."""
    return next(grasp_choices(*args, **kwargs), None)


class _Runner:
    """The state of one running trial (see the module docstring for the loop)."""

    def __init__(self, config: TrialConfig, backend, policy, log: TrialLogWriter, progress=None):
        from gpdap.perception.antipodal import AntipodalConfig, AntipodalDetector
        from gpdap.perception.fusion import GraspFusion
        from gpdap.perception.target import make_locator

        self.cfg, self.backend, self.policy, self.log, self.progress = config, backend, policy, log, progress
        self.spec = config.spec
        self.arm = backend.arm
        self.gripper_cmd = GRIPPER_STROKE
        self.perception = Perception(T_flange_cam=backend.T_flange_cam,
                                     detector=AntipodalDetector(AntipodalConfig(seed=config.seed)),
                                     fusion=GraspFusion(), locator=make_locator(config.target_from, backend.scene))
        self.max_vis, self.min_dist, self.collision = 0.0, math.inf, False
        self._q_home = None  # the trial's start pose, set by run()
        from gpdap.kinematics.collision import CollisionChecker
        from gpdap.trial_backends import layout_obstacles

        self._sweep = CollisionChecker(obstacles=tuple(layout_obstacles(backend.scene or {})),
                                       margin=config.sweep_clearance)

    # --- arm -----------------------------------------------------------------------------------
    def _stream(self, traj, phase: str, gripper=None):
        """Stream a trajectory through the driver (its gate checks every sample); log what was sent."""
        try:
            res = self.arm.stream(traj, gripper=gripper)
        except (SafetyError, DriverError) as e:
            if getattr(e, "result", None) is not None:
                self._log_stream(e.result, phase)
            raise
        self._log_stream(res, phase)
        return res

    def _log_stream(self, res, phase: str) -> None:
        n = int(res.n_sent)
        if n == 0:
            return
        g_fb = float(self.arm.state.gripper_width)
        g = np.full(n, float(self.gripper_cmd))  # the gripper command in force at each sample
        g_cmd = None if res.gripper_cmd is None else np.asarray(res.gripper_cmd, float)[:n]
        if g_cmd is not None and np.isfinite(g_cmd).any():
            set_at = np.flatnonzero(np.isfinite(g_cmd))
            idx = np.maximum.accumulate(np.where(np.isfinite(g_cmd), np.arange(n), -1))  # last set sample
            g = np.where(idx >= 0, g_cmd[np.maximum(idx, 0)], g)
            self.gripper_cmd = float(g_cmd[set_at[-1]])
        self.log.stream(np.asarray(res.t, float)[:n], np.asarray(res.q_cmd)[:n], g, np.asarray(res.q_fb)[:n], g_fb, phase)

    def _hold(self, duration: float, phase: str, gripper=None):
        n = max(1, int(round(duration / 0.005)))
        q = np.asarray(self.arm.state.q, float)
        Q = np.tile(self._last_cmd(q), (n, 1))
        G = None if gripper is None else np.full(n, float(gripper))
        return self._stream(Q, phase, G)

    def _last_cmd(self, q_meas):
        return getattr(self, "_q_cmd", None) if getattr(self, "_q_cmd", None) is not None else q_meas

    # --- judging -------------------------------------------------------------------------------
    def _metrics(self, perceiving: bool = False) -> dict:
        """The judge's figures now. Visibility counts only while ``perceiving`` (the frames of the policy's
        steps): the paper's visibility criterion is the policy's, so a view the executor's final approach
        happens to give (a camera brought next to the target by the grasp or the ROI approach) does not
        count; proximity and collision count throughout."""
        m = self.backend.metrics()
        if perceiving and m.get("visibility") is not None:
            self.max_vis = max(self.max_vis, float(m["visibility"]))
        if m.get("distance") is not None:
            self.min_dist = min(self.min_dist, float(m["distance"]))
        self.collision = self.collision or bool(m.get("collision"))
        return m

    # --- the loop ------------------------------------------------------------------------------
    def run(self, result: TrialResult) -> None:
        spec, arm = self.spec, self.arm
        T = spec.max_steps
        q0 = np.asarray(arm.state.q, float)
        self._q_cmd = None
        self._q_home = q0.copy()  # the start pose: clear of every scene the reset module builds
        info = SceneInfo(spec=spec, level=self.cfg.level, seed=self.cfg.seed, roi=None,
                         obstacles=tuple(self.backend.scene.get("obstacles", ())), collision=self.backend.planner_collision,
                         grasp_collision=self.arm.safety.collision,
                         initial_q=q0, T_flange_cam=self.backend.T_flange_cam, intrinsics=self.backend.camera.intrinsics)
        if self.cfg.target_from == "layout":
            info = SceneInfo(**{**info.__dict__, "roi": self.perception.locator.roi})
        self.policy.reset(info)
        self._hold(0.1, "settle", gripper=GRIPPER_STROKE)  # open the gripper, settle at the start pose
        for step in range(T):
            t_step = arm.clock.now()
            q = np.asarray(arm.state.q, float)
            frame = self.backend.camera.read()
            detect = step % spec.detect_every == 0
            pinfo = self.perception.perceive(frame, q, detect)
            m = self._metrics(perceiving=True)
            T_tcp = forward_kinematics(q)
            if detect and self.cfg.log_images:
                self.log.rgbd(t_step, frame, pinfo["T_base_cam"], T_tcp)
                self.log.grasps(t_step, step, pinfo["fused"].array)
            obs = build_observation(spec, step=step, q=q, gripper=float(arm.state.gripper_width), T_base_tcp=T_tcp,
                                    fused_array=pinfo["fused"].array, roi=pinfo["roi"], image=frame.color, info=pinfo)
            result.final_roi_score = float(pinfo["roi_score"])
            metrics = {k: v for k, v in m.items() if k != "collision_pairs"}
            metrics.update(roi_score=pinfo["roi_score"], roi_grasps=pinfo["roi_grasps"], fused=len(pinfo["fused"]),
                           new_grasps=pinfo["new_grasps"])
            if self.progress:
                self.progress(step, T, metrics)
            if m.get("collision"):
                self.log.step(t_step, step, observation=_obs_log(obs), action={}, metrics=metrics)
                result.steps = step + 1
                raise _TrialEnd("collision", f"arm touched {m.get('collision_pairs')}")
            try:
                action, clipped = clip_action(self.policy.act(obs), spec.action)
            except PolicyError as e:
                self.log.step(t_step, step, observation=_obs_log(obs), action={"error": str(e)}, metrics=metrics)
                result.steps = step + 1
                raise
            forced = step == T - 1 and not action.grasp
            adict = {**action.to_dict(), "clipped": clipped, "forced_grasp": forced,
                     "why": getattr(self.policy, "why", None)}
            self.log.step(t_step, step, observation=_obs_log(obs), action=adict, metrics=metrics)
            result.steps = step + 1
            if action.grasp or forced:
                final = forced or step == T - 1 or not hasattr(self.policy, "grasp_rejected")
                if self._grasp(pinfo, result, final=final):
                    return
                self._act(action, q, T_tcp, step)  # refused: the rest of the action (none: a hold); the policy goes on
                continue
            self._act(action, q, T_tcp, step)
        raise _TrialEnd("step_limit", "step limit reached")

    def _act(self, action: Action, q, T_tcp, step: int) -> None:
        T_goal = apply_delta(T_tcp, action)
        if np.linalg.norm(action.translation) < 1e-6 and np.linalg.norm(action.rotation) < 1e-6:
            self._hold(self.spec.action.period, "hold")
            return
        seed = self._last_cmd(q)
        r = solve_ik(T_goal, seed, restarts=0)
        if not r.success:
            self.log.event(self.arm.clock.now(), "ik_failed", f"step {step}: TCP goal unreachable "
                           f"({r.position_error * 1e3:.1f} mm); holding", level="warning")
            self._hold(self.spec.action.period, "hold")
            return
        traj = self._joint_plan(r.q)
        if traj is None:  # the gate would refuse it on the way: do not send it, hold (as for an unreachable goal)
            self.log.event(self.arm.clock.now(), "move_blocked", f"step {step}: the joint path to the TCP goal "
                           "passes through an obstacle (grown 1.5 cm) or the table; holding", level="warning")
            self._hold(self.spec.action.period, "hold")
            return
        Q = traj.q
        n_min = int(math.ceil(self.spec.action.period / traj.dt))
        if len(Q) < n_min:
            Q = np.vstack([Q, np.tile(Q[-1], (n_min - len(Q), 1))])
        self._stream(Q, "move")
        self._q_cmd = Q[-1].copy()

    def _gate_ok(self, Q, q_start) -> bool:
        """Whether the driver's gate would pass every sample of ``Q`` after ``q_start``: the very check
        ``PiperArm.stream`` runs (limits and margins, steps, workspace, collision at full opening), so that
        nothing planned here is refused half-way on the arm."""
        try:
            self.arm.safety.check_trajectory(Q, q_start)
        except SafetyError:
            return False
        return True

    def _sweep_clear(self, Q, width: float) -> bool:
        """Whether every sample of ``Q`` (a grasp's approach or lift) keeps ``cfg.sweep_clearance`` from the
        layout's exact boxes with the gripper open ``width`` [m]."""
        return not any(self._sweep.check(q, width).colliding for q in np.asarray(Q, float).reshape(-1, 6))

    def _joint_plan(self, q_goal, checker=None, q_from=None):
        """A ruckig plan from ``q_from`` (default: the last command) to ``q_goal``; None when the planning checker
        (``checker``, default: obstacles grown 1.5 cm) finds a sample colliding or the gate would refuse a sample."""
        from gpdap.kinematics.trajectory import plan_joint_trajectory

        q0 = self._last_cmd(np.asarray(self.arm.state.q, float)) if q_from is None else q_from
        traj = plan_joint_trajectory(q0, q_goal, gate=None)
        if not self.arm.safety.limits_ok(traj.q, q0):  # into a joint's safety margin: the gate would refuse it
            return None
        if np.abs(traj.q[-1] - np.asarray(q_goal, float)).max() > 1e-6:  # the target was clamped into the limits:
            return None  # the next leg (planned from q_goal) would start off where this one ends
        checker = checker or self.backend.planner_collision
        if any(checker.check(traj.q[k]).colliding for k in range(0, len(traj.q), 5)) \
                or checker.check(traj.q[-1]).colliding:
            return None
        return traj if self._gate_ok(traj.q, q0) else None  # every sample, as the driver will check them

    VIA_RISE = (0.06, 0.10, 0.14)  # [m] the via pose above a goal, tried in this order

    def _plan_legs(self, q_goal, checker=None, q_from=None, via_home: bool = True):
        """Collision-free joint legs from ``q_from`` (default: the last command) to ``q_goal``: direct, else via
        the goal's TCP pose raised by :attr:`VIA_RISE` (over the obstacles in front), else up from the current
        pose to that height first, over, and down; else (``via_home``) back to the trial's start pose first
        (where every trial begins, clear of the scene) and from there by the same rules. None when none is
        clear."""
        q0 = self._last_cmd(np.asarray(self.arm.state.q, float)) if q_from is None else np.asarray(q_from, float)
        direct = self._joint_plan(q_goal, checker, q_from=q0)
        if direct is not None:
            return [direct]
        chk = checker or self.backend.planner_collision
        T_goal = forward_kinematics(q_goal)
        for rise in self.VIA_RISE:
            T_via = T_goal.copy()
            T_via[2, 3] += rise
            rv = ik_in_reach(T_via, q_goal, restarts=0)
            if not rv.success or chk.check(rv.q).colliding:
                continue
            first = self._joint_plan(rv.q, checker, q_from=q0)
            second = None if first is None else self._joint_plan(q_goal, checker, q_from=first.q[-1])
            if second is not None:
                return [first, second]
            # up from where the arm is first, then over to the raised goal, then down
            T_up = forward_kinematics(q0)
            T_up[2, 3] = max(T_up[2, 3], T_via[2, 3])
            ru = ik_in_reach(T_up, q0, restarts=0)
            if not ru.success or chk.check(ru.q).colliding:
                continue
            legs = [self._joint_plan(ru.q, checker, q_from=q0)]
            for b in (rv.q, q_goal):  # each leg from where the previous one ends (targets are clamped)
                legs.append(None if legs[-1] is None else self._joint_plan(b, checker, q_from=legs[-1].q[-1]))
            if all(leg is not None for leg in legs):
                return legs
        home = self._q_home
        if via_home and home is not None and np.abs(q0 - home).max() > 1e-3:
            back = self._joint_plan(home, checker, q_from=q0)
            rest = None if back is None else self._plan_legs(q_goal, checker, q_from=back.q[-1], via_home=False)
            if rest is not None:
                return [back, *rest]
        return None

    def _plan_lift(self, q_grasp):
        """The lift from the grasp configuration: ``cfg.lift`` up, straight (a Cartesian line), else in joint
        space to the raised pose; where neither passes the gate, the same pulled back towards the base
        (:func:`gpdap.perception.grasps.lift_poses`: at the far edge of the reach straight up leaves it).
        None when none exists."""
        from gpdap.kinematics.trajectory import cartesian_approach, plan_joint_trajectory
        from gpdap.perception.grasps import lift_poses

        for T_up in lift_poses(forward_kinematics(q_grasp), self.cfg.lift):
            try:
                traj = cartesian_approach(q_grasp, T_up, self.cfg.approach_speed, gate=None)
            except (KinematicsError, GpdapError):
                r = ik_in_reach(T_up, q_grasp, restarts=0)
                traj = plan_joint_trajectory(q_grasp, r.q, gate=None) if r.success else None
            if traj is not None and self._gate_ok(traj.q, q_grasp) and self._sweep_clear(traj.q, 0.0):
                return traj
        return None

    def _replan_lift(self, lift):
        """The lift planned with the grasp, re-planned from where the driver will step the next stream's first
        target from (``PiperArm.stream_start``: the last target while the closed fingers left the arm within
        its resume tolerance of it, else the measured joints); the planned one when that fails."""
        return self._plan_lift(self.arm.stream_start()) or lift

    def _stream_legs(self, legs, phase: str) -> None:
        for leg in legs:
            self._stream(leg.q, phase)
            self._q_cmd = leg.q[-1].copy()

    def _grasp(self, pinfo: dict, result: TrialResult, final: bool = True) -> bool:
        """Execute the best executable grasp (ends the trial). With no executable grasp: before the step limit
        (``final`` False: only for policies with a ``grasp_rejected()`` hook, such as ``nbv``) the trigger is
        refused -- logged, the policy told -- and False returned, so the trial goes on; at the step limit the TCP approaches the ROI instead
        and the trial ends. A trigger on the same fused grasps as a refused one is refused without a search."""
        from gpdap.kinematics.trajectory import cartesian_approach

        cfg = self.cfg
        result.grasp_attempted = True
        q = self._last_cmd(np.asarray(self.arm.state.q, float))
        fused = pinfo["fused"]
        key = (len(fused), round(float(pinfo.get("roi_score", 0.0)), 6), tuple(np.round(q, 3)))
        plan = None
        choices = grasp_choices(fused, pinfo["roi"], q, self.backend.planner_collision, cfg.grasp_candidates,
                                cfg.pregrasp, grasp_collision=self.arm.safety.collision)
        if not final and key == getattr(self, "_rejected_key", None):
            choices = iter(())
        for T_g, T_pre, q_pre, width, score in choices:
            to_pre = self._plan_legs(q_pre)
            if to_pre is None:
                continue
            try:  # the straight approach must be feasible before the arm moves at all
                approach = cartesian_approach(q_pre, T_g, cfg.approach_speed, gate=None)
            except (KinematicsError, GpdapError):
                continue
            if not self._gate_ok(approach.q, q_pre):  # the fingers' sweep, open, against the obstacles
                continue
            if not self._sweep_clear(approach.q, approach_opening(width)):  # with room for tracking errors
                continue
            lift = self._plan_lift(approach.q[-1])
            if lift is None:  # closed on it, the arm could not lift it (edge of the reach, J3 at its margin)
                continue
            plan = (T_g, width, score, to_pre, approach, lift)
            break
        if plan is None and not final:
            self._rejected_key = key
            result.grasp_rejections += 1
            self.log.event(self.arm.clock.now(), "grasp_rejected", "grasp trigger refused: no reachable, "
                           "collision-free fused grasp inside the target ROI yet; the policy goes on", level="warning")
            self.policy.grasp_rejected()
            return False
        if plan is None:
            approached = pinfo["roi"] is not None and self._approach_only(pinfo["roi"])
            raise _TrialEnd("no_target_grasp", "no reachable, collision-free fused grasp inside the target ROI"
                            + ("; approached the ROI instead" if approached else ""))
        T_g, width, score, to_pre, approach, lift = plan
        self.log.event(self.arm.clock.now(), "grasp", f"grasp score {score:.3f} width {width * 1e3:.1f} mm at "
                       f"{np.round(T_g[:3, 3], 3).tolist()}" + (" (via a raised pose)" if len(to_pre) > 1 else ""))
        open_w = approach_opening(width)
        self._stream_legs(to_pre, "pregrasp")
        self._hold(0.1, "open", gripper=open_w)
        self._check_collision("pregrasp")
        self._stream(approach.q, "approach")
        self._q_cmd = approach.q[-1].copy()
        self._metrics()
        self._check_collision("approach")
        self._hold(0.6, "close", gripper=0.0)
        self.backend.before_lift()
        lift = self._replan_lift(lift)
        self._stream(lift.q, "lift")
        self._q_cmd = lift.q[-1].copy()
        self._hold(0.3, "hold", gripper=0.0)
        self._metrics()
        self._check_collision("lift")
        result.lifted = bool(self.backend.lifted(0.6 * cfg.lift))
        raise _TrialEnd("grasped", "lifted the target" if result.lifted else "grasp executed, target not held")

    def _approach_only(self, roi, stop: float = 0.07) -> bool:
        """No grasp to execute: bring the TCP close to the ROI anyway (the paper's proximity criterion), to the
        first reachable, collision-free pose of: the ROI box's face-grasp family backed off 5, 3.5 or 6.5 cm
        along the approach (:func:`roi_face_poses`); 5 or 6.5 cm from the top face's centre on the robot's side,
        looking at it (:func:`roi_lookat_poses`: what is left at the far edge of the reach);
        3, 5 or 7 cm above the ROI top looking down, tilted 30-75 deg towards the robot or to either side; else
        as far along the straight line to the ROI centre as IK and the collision check allow (``stop`` [m]
        short). The joint path (direct, or via a raised pose) is collision-checked, the target's box included,
        before it is sent. A pose clear of the exact obstacles but not of the grown ones (in clutter, at the edge
        of the reach: where a grasp would go) is reached as a grasp is: to a pose ``cfg.pregrasp`` back, then in
        along a straight line (:meth:`_lookat_plan`). Returns whether it moved."""
        from gpdap.trial_backends import planning_checker

        q = self._last_cmd(np.asarray(self.arm.state.q, float))
        c = np.asarray(roi.center, float)
        top = c[2] + 0.5 * float(roi.size[2])
        # this is not a grasp: the target itself must not be touched either
        roi_box = {"name": "target_roi", "center": list(c), "size": list(map(float, roi.size)), "yaw": float(roi.yaw)}
        checker = planning_checker({"obstacles": [*self.backend.scene.get("obstacles", ()), roi_box]},
                                   T_flange_cam=self.backend.T_flange_cam)
        radial = np.array([c[0], c[1], 0.0]) / max(np.hypot(c[0], c[1]), 1e-9)
        side = np.cross([0.0, 0.0, 1.0], radial)  # (3,) horizontal, perpendicular to the radial
        goals = [T for back in (0.05, 0.035, 0.065) for T in roi_face_poses(roi, back)]
        goals += roi_lookat_poses(roi)  # at the edge of the reach: short of the target, looking at it
        r2 = np.sqrt(0.5)
        for up in (0.03, 0.05, 0.07):
            for tilt_dir in (radial, r2 * (radial + side), r2 * (radial - side), side, -side):
                for pitch in np.deg2rad([45.0, 60.0, 30.0, 75.0]):
                    z = np.cos(pitch) * np.array([0.0, 0.0, -1.0]) + np.sin(pitch) * tilt_dir
                    y = np.cross(z, tilt_dir)
                    y /= np.linalg.norm(y)
                    T = np.eye(4)
                    T[:3, :3] = np.column_stack([np.cross(y, z), y, z])
                    T[:3, 3] = [c[0], c[1], top + up]
                    goals.append(T)
        T0 = forward_kinematics(q)
        d = c - T0[:3, 3]
        L = float(np.linalg.norm(d))
        qq, best = q, None
        for s in np.arange(0.02, max(0.0, L - stop) + 1e-9, 0.02):
            T = T0.copy()
            T[:3, 3] += d / L * s
            r = ik_in_reach(T, qq, restarts=0)
            if not r.success or checker.check(r.q).colliding:
                break
            qq, best = r.q, T
        if best is not None:
            goals.append(best)
        # close to the target, as close to the obstacles as a grasp gets (the gate's exact check, the target too)
        exact = planning_checker({"obstacles": [*self.backend.scene.get("obstacles", ()), roi_box]}, inflate=0.0,
                                 T_flange_cam=self.backend.T_flange_cam)
        home = self._q_home
        seeds = [q] if home is None or np.abs(home - q).max() < 1e-3 else [q, home]
        # each goal from the pose the arm is in, then from the start pose (another IK branch; legs go via it)
        for seed, T in ((s, T) for s in seeds for T in goals):
            r = ik_in_reach(T, seed, restarts=1)
            if not r.success:
                continue
            if not checker.check(r.q).colliding:
                legs = self._plan_legs(r.q, checker)  # direct, else over the obstacles via a raised pose
                if legs is not None:
                    self._stream_legs(legs, "approach")
                    self._metrics()
                    self._check_collision("approach")
                    return True
            if exact.check(r.q).colliding:
                continue
            plan = self._lookat_plan(T, r.q, checker, exact)
            if plan is None:
                continue
            legs, line = plan
            self._stream_legs(legs, "approach")
            self._stream(line.q, "approach")
            self._q_cmd = line.q[-1].copy()
            self._metrics()
            self._check_collision("approach")
            return True
        return False

    def _lookat_plan(self, T, q_goal, checker, exact):
        """As a grasp is executed: joint legs (``checker``: obstacles grown) to ``cfg.pregrasp`` back along the
        pose's approach axis, then the straight Cartesian line in to ``T``, whose every sample passes the gate
        and ``exact`` (the obstacles and the target's box as they are). None when any part is blocked."""
        from gpdap.kinematics.trajectory import cartesian_approach

        T_pre = T.copy()
        T_pre[:3, 3] -= self.cfg.pregrasp * T[:3, 2]
        r_pre = ik_in_reach(T_pre, q_goal, restarts=0)
        if not r_pre.success or checker.check(r_pre.q).colliding:
            return None
        try:
            line = cartesian_approach(r_pre.q, T, self.cfg.approach_speed, gate=None)
        except (KinematicsError, GpdapError):
            return None
        if not self._gate_ok(line.q, r_pre.q) or any(exact.check(x).colliding for x in line.q[::2]):
            return None
        legs = self._plan_legs(r_pre.q, checker)
        return None if legs is None else (legs, line)

    def _check_collision(self, phase: str) -> None:
        if self.backend.collided():
            self.collision = True
            pairs = self.backend.metrics().get("collision_pairs", [])
            raise _TrialEnd("collision", f"collision during {phase}: {pairs}")


class _TrialEnd(Exception):
    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason, self.message = reason, message


def _obs_log(obs) -> dict:
    return {"vector": obs.vector.tolist(), "step": obs.step, "q": obs.q.tolist(), "gripper": obs.gripper,
            "tcp": obs.T_base_tcp[:3, 3].tolist(), "roi": None if obs.info.get("roi") is None else obs.info["roi"].to_dict()}


def trial_log_path(config: TrialConfig, policy_name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = Path(policy_name).stem if ("/" in policy_name or policy_name.endswith((".pt", ".onnx"))) else policy_name
    base = Path(config.out_dir) / f"{stamp}_{name}_{config.level}_s{config.seed}"
    path, i = base.with_suffix(".mcap"), 1
    while path.exists():
        path, i = Path(f"{base}_{i}.mcap"), i + 1
    return path


def adopt_observation_layout(config: TrialConfig, policy) -> TrialConfig:
    """The observation's block layout (top-K grasps, image features) is the policy's own: an exported policy
    brings it in its sidecar (``policy.spec``), and the trial builds that observation (a policy trained
    without the grasp block gets none). Deployment settings -- rate, T, N, resolution, action limits -- stay
    the trial's, and a policy trained with others is refused (``gpdap.policy.exported.contract_mismatch``)."""
    from dataclasses import replace

    spec = getattr(policy, "spec", None)
    obs = getattr(spec, "observation", None)
    if obs is None or obs == config.spec.observation:
        return config
    return replace(config, spec=replace(config.spec, observation=obs))


def run_trial(config: TrialConfig, *, policy=None, progress=None, scene: dict | None = None,
              backend=None, confirm=None) -> TrialResult:
    """Run one trial; always leaves the arm stopped and the log closed. Ctrl-C re-raises after that."""
    from gpdap.policy.baselines import make_policy
    from gpdap.trial_backends import open_backend

    wall0 = time.monotonic()
    policy = policy if policy is not None else make_policy(config.policy)
    pname = getattr(policy, "name", config.policy)
    config = adopt_observation_layout(config, policy)
    backend = backend or open_backend(config, scene)
    try:
        backend.start(confirm)
    except BaseException:
        backend.close()
        raise
    result = TrialResult(policy=pname, level=config.level, seed=config.seed)
    t0 = backend.clock.now()
    path = trial_log_path(config, pname)
    result.log = str(path)
    log = TrialLogWriter(path)
    runner = None
    interrupted = False
    try:
        log.header(config={**config.to_dict(), "policy": pname}, scene=backend.scene, calibration=backend.calibration,
                   t=t0)
        runner = _Runner(config, backend, policy, log, progress)
        runner.run(result)
    except _TrialEnd as e:
        result.reason, result.message = e.reason, e.message
    except SafetyError as e:
        result.reason, result.message = "safety", f"safety gate refused a command ({e.check}): {e}"
    except (KinematicsError,) as e:
        result.reason, result.message = "kinematics", str(e)
    except PolicyError as e:
        result.reason, result.message = "policy_error", str(e)
    except DriverError as e:
        result.reason, result.message = "driver", str(e)
        if "collision" in str(e):
            result.collision = True
    except KeyboardInterrupt:
        interrupted = True
        result.reason, result.message = "interrupted", "Ctrl-C: the trial was stopped and the arm e-stopped"
    finally:
        t_end = backend.clock.now()
        try:
            backend.close()  # the arm is always left stopped
        finally:
            if runner is not None:
                result.max_visibility = runner.max_vis
                result.min_distance = None if not math.isfinite(runner.min_dist) else runner.min_dist
                result.collision = result.collision or runner.collision
            result.sim_time = float(t_end - t0)
            result.wall_time = time.monotonic() - wall0
            result.success = bool(result.max_visibility >= config.success_visibility and result.min_distance is not None
                                  and result.min_distance <= config.success_distance and not result.collision)
            if result.reason not in ("grasped", "step_limit", "no_target_grasp", "collision", ""):
                log.event(t_end, result.reason, result.message, level="error")
            log.outcome(t_end, result.to_dict())
            log.close()
    if interrupted:
        raise KeyboardInterrupt
    return result
