"""One calibration run, backend-agnostic: survey -> plan -> move/capture -> detect -> solve -> result.

A :class:`Rig` is whatever moves the arm and takes pictures (the mock or the real hardware, see
``gpdap.calibration.rigs``); this module never knows which. The run:

1. **survey** (pose 1): look at the nominal board spot, detect the board and place it in the base
   frame through the prior mount (the bracket's design mount or the last calibration);
2. **explore** (poses 2-6): small wrist motions around the survey pose, which keep the board in
   view for any plausible mount; a first hand-eye solve from them re-places the board;
3. **plan** the remaining, diverse board-facing poses with that estimate
   (:mod:`gpdap.calibration.poses`) and visit them;
4. at every pose read the measured joints and a frame and detect the board;
5. **solve** with all five methods and the held-out validation (:mod:`gpdap.calibration.handeye`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np


from gpdap.calibration.board import BoardConfig
from gpdap.calibration.detect import BoardDetector, BoardView, DetectionConfig
from gpdap.calibration.handeye import HandEyeReport, calibrate_hand_eye, mean_pose, solve_hand_eye
from gpdap.calibration.io import Calibration, now_timestamp
from gpdap.calibration.poses import PosePlanConfig, plan_poses
from gpdap.calibration.synthetic import look_at
from gpdap.drivers.camera import Intrinsics, RGBDFrame
from gpdap.errors import CalibrationError, ConfigError
from gpdap.kinematics import JOINT_LOWER, JOINT_UPPER, READY_Q, forward_kinematics, solve_ik
from gpdap.kinematics.model import NOMINAL_T_FLANGE_CAM  # the wrist bracket's design mount


NOMINAL_BOARD_CENTRE = (0.38, 0.0)  # [m] in base, on the table; the board's long side across (along y)


class Rig(Protocol):
    """What a calibration run needs from the hardware (or the mock)."""

    intrinsics: Intrinsics

    def joints(self) -> np.ndarray: ...  # measured (6,) [rad]

    def move_to(self, q: np.ndarray) -> None: ...  # blocks until there and settled

    def frame(self) -> RGBDFrame: ...


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    n_poses: int = 20
    seed: int = 0
    test_fraction: float = 0.25
    explore: int = 5  # small wrist motions after the survey pose (skipped below explore + 4 poses)
    survey_distance: float = 0.27  # [m]
    survey_tilt_deg: float = 25.0
    board_centre: tuple[float, float] = NOMINAL_BOARD_CENTRE  # where the board is expected [m]
    detection: DetectionConfig = DetectionConfig()
    plan: PosePlanConfig = PosePlanConfig()

    def __post_init__(self):
        if self.n_poses < 4:
            raise ConfigError(f"--poses must be >= 4 (3 to solve, 1 to validate), got {self.n_poses}")
        if not 0 < self.test_fraction < 1:
            raise ConfigError(f"test_fraction must be in (0, 1), got {self.test_fraction}")


@dataclass(frozen=True)
class Sample:
    index: int  # 1-based pose number
    q_commanded: np.ndarray  # (6,) [rad]
    q: np.ndarray  # (6,) [rad], measured when the frame was taken
    view: BoardView


@dataclass
class RunResult:
    samples: list[Sample]
    report: HandEyeReport
    calibration: Calibration
    T_base_board: np.ndarray  # (4, 4) estimated
    refined: bool = False  # the wide poses were planned with a first estimate from the explore poses

    @property
    def accepted(self) -> list[Sample]:
        return [s for s in self.samples if s.view.accepted]


Progress = Callable[[str, int, int, str], None]  # (phase, done, total, message)


def _survey_q(cfg: RunConfig, prior: np.ndarray, collision) -> np.ndarray:
    """A pose whose camera (through ``prior``) looks down at the nominal board centre from the base side."""
    c = np.array([*cfg.board_centre, 0.0])
    away = np.array([c[0], c[1], 0.0]) / max(np.linalg.norm(c[:2]), 1e-9)
    t = np.deg2rad(cfg.survey_tilt_deg)
    eye = c + cfg.survey_distance * (np.cos(t) * np.array([0, 0, 1.0]) - np.sin(t) * away)
    ik = solve_ik(look_at(eye, c, up=away) @ np.linalg.inv(prior), READY_Q, frame="flange", restarts=4)
    if not ik.success or (collision is not None and collision.check(ik.q).colliding):
        raise CalibrationError(f"no reachable survey pose looks at the board spot ({c[0]:.2f}, {c[1]:.2f}) m; "
                               f"put the board about 0.38 m in front of the base")
    return ik.q


# Small wrist motions around the survey pose (J4, J5, J6 [deg]): they keep the board in view for
# any plausible mount and turn the camera about three axes, so a first hand-eye solve from them
# places the board well enough to plan the wide poses with the estimated mount.
EXPLORE_DEG = np.array([[0, 0, 20], [0, 0, -20], [14, 8, 0], [-14, -8, 0], [10, -8, -14], [-10, 8, 14]], float)


def _explore_qs(q0: np.ndarray, k: int, collision) -> list[np.ndarray]:
    out = []
    for d in EXPLORE_DEG:
        q = q0.copy()
        q[3:] += np.deg2rad(d)
        if np.all(q > JOINT_LOWER) and np.all(q < JOINT_UPPER) and (collision is None or not collision.check(q).colliding):
            out.append(q)
    return out[:k]


def _capture(rig: Rig, detector: BoardDetector, i: int, q_cmd, say: Progress, n: int) -> Sample:
    q_meas = np.asarray(rig.joints(), dtype=float)
    view = detector.detect(rig.frame().color)
    note = (f"pose {i}: {view.n_corners} corners, {view.reprojection_px:.2f} px" if view.accepted
            else f"pose {i}: rejected ({view.reason})")
    say("capture", i, n, note)
    return Sample(i, q_meas if q_cmd is None else np.asarray(q_cmd, float), q_meas, view)


def _estimate(samples: list[Sample]) -> tuple[np.ndarray, np.ndarray] | None:
    """(T_flange_cam, T_base_board) from the accepted views so far (Park), or None with < 4."""
    ok = [s for s in samples if s.view.accepted]
    if len(ok) < 4:
        return None
    A = np.array([forward_kinematics(s.q, "flange") for s in ok])
    B = np.array([s.view.T_cam_board for s in ok])
    X = solve_hand_eye(A, B, "park")
    return X, mean_pose(np.einsum("nij,jk,nkl->nil", A, X, B))


def run_calibration(rig: Rig, board: BoardConfig, cfg: RunConfig = RunConfig(), *,
                    prior: np.ndarray = NOMINAL_T_FLANGE_CAM, collision=None,
                    progress: Progress | None = None, manual: Callable[[int, int], bool] | None = None,
                    confirm: Callable[[str, np.ndarray], None] | None = None, source: str = "real") -> RunResult:
    """Drive ``rig`` through a calibration and solve; raises CalibrationError when it cannot.

    Pose 1 is the survey pose, the next few are small wrist motions around it (a first estimate
    of the mount and the board comes from them), the rest are planned with that estimate.
    ``manual(i, n)``: the operator poses the arm (teach mode) and returns True to capture pose i,
    False to stop; nothing is commanded then. ``confirm(what, Q)`` is called with ("survey" |
    "explore" | "plan", (N, 6) joint targets) before those moves; it raises to cancel (the real
    backend asks the operator). ``source`` ("real" | "mock") is recorded in the result."""
    say = progress or (lambda *a: None)
    n = cfg.n_poses
    K = rig.intrinsics
    detector = BoardDetector(board, K, cfg.detection)
    centre = np.array([board.size[0] / 2, board.size[1] / 2, 0.0])
    samples: list[Sample] = []
    if manual is not None:
        while len(samples) < n and manual(len(samples) + 1, n):
            samples.append(_capture(rig, detector, len(samples) + 1, None, say, n))
        return _solve(samples, centre, K, cfg, say, False, source)

    def visit(q):
        i = len(samples) + 1
        say("capture", i - 1, n, f"moving to pose {i}/{n}")
        rig.move_to(q)
        samples.append(_capture(rig, detector, i, q, say, n))

    # 1. survey: find the board through the prior mount
    q_survey = _survey_q(cfg, prior, collision)
    if confirm is not None:
        confirm("survey", q_survey[None])
    visit(q_survey)
    if not samples[0].view.accepted:
        raise CalibrationError(
            f"the board is not in view at the survey pose ({samples[0].view.reason}); place it face up with its "
            f"centre about {cfg.board_centre[0]:.2f} m in front of the base (y = {cfg.board_centre[1]:.2f} m), "
            f"long side across (a camera mounted far from the design bracket needs --manual)")
    mount = prior
    T_base_board = forward_kinematics(samples[0].q, "flange") @ prior @ samples[0].view.T_cam_board

    # 2. explore: small wrist motions, then a first estimate of the mount and the board
    refined = False
    if n >= cfg.explore + 4:
        Q = _explore_qs(samples[0].q, cfg.explore, collision)
        if confirm is not None and Q:
            confirm("explore", np.array(Q))
        for q in Q:
            visit(q)
        est = _estimate(samples)
        if est is not None:
            mount, T_base_board = est
            refined = True

    # 3. the wide, diverse poses planned with the estimate
    rest = n - len(samples)
    if rest > 0:
        plan = plan_poses(max(rest, 4), board, T_base_board, mount, K, samples[-1].q, collision=collision,
                          config=cfg.plan, seed=cfg.seed)
        if confirm is not None:
            confirm("plan", plan.q[:rest])
        for q in plan.q[:rest]:
            visit(q)
    return _solve(samples, centre, K, cfg, say, refined, source)


def _solve(samples, centre, K, cfg: RunConfig, say: Progress, refined: bool, source: str) -> RunResult:
    """5. solve with every method and the held-out validation."""
    ok = [s for s in samples if s.view.accepted]
    if len(ok) < 4:
        reasons = "; ".join(sorted({s.view.reason for s in samples if not s.view.accepted}))
        raise CalibrationError(f"only {len(ok)} of {len(samples)} views show the board well enough ({reasons}); "
                               f"check the board, its lighting and --board")
    A = np.array([forward_kinematics(s.q, "flange") for s in ok])
    B = np.array([s.view.T_cam_board for s in ok])
    say("solve", 0, 1, f"solving with {len(ok)} views")
    report = calibrate_hand_eye(A, B, centre, test_fraction=cfg.test_fraction, seed=cfg.seed)
    best = report.best_result
    residuals = {
        "validation_translation_m": best.validation_translation_m,
        "validation_rotation_deg": best.validation_rotation_deg,
        "consistency_translation_m": best.consistency_translation_m,
        "consistency_rotation_deg": best.consistency_rotation_deg,
        "method_spread_translation_m": report.spread_translation_m,
        "method_spread_rotation_deg": report.spread_rotation_deg,
        "reprojection_px": float(np.mean([s.view.reprojection_px for s in ok])),
    }
    cal = Calibration(T_flange_cam=best.T_flange_cam, intrinsics=K, method=report.best, residuals=residuals,
                      n_poses=len(ok), timestamp=now_timestamp(), source=source)
    say("solve", 1, 1, f"best method: {report.best}")
    return RunResult(samples, report, cal, report.T_base_board, refined)
