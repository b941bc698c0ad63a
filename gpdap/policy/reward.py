"""The GPD-AP reward (paper section III-D, eq. 3-6) and its documented terminal terms.

Per policy step t of an episode of T steps (``PolicySpec.max_steps``)::

    w_t            = (1 + cos(pi * t / T)) / 2                                   (eq. 4)
    R_grasp_score  = sum_{i in ROI} s_i / S_total                                (eq. 5)
    R_distance     = -|| p_tcp - p_target ||                   [m]               (eq. 6)
    R_shaped       = w_t * R_grasp_score + (1 - w_t) * R_distance                (eq. 3)

``R_grasp_score`` is :func:`gpdap.perception.fusion.roi_score` of the fused grasps after this
step (the voxels' accumulated scores; S_total over all fused grasps, so the ratio is in [0, 1]).
``t`` is the index of the step the reward follows (0 for the first action), so ``w_0 = 1`` and the
last step of a full episode has ``t = T - 1``; :func:`time_weight` accepts any ``0 <= t <= T``.

Terminal and event terms, added on top of eq. 3 (they are NOT in the paper, which counts a
collision as a failed trial; the values below are this project's choice):

* ``collision_penalty``: subtracted at the step where the arm touches an obstacle or the table
  (the episode then ends, as a trial would);
* ``refusal_penalty``: subtracted when IK cannot reach the commanded TCP pose or the safety gate
  refuses the step (the arm holds; the episode goes on);
* ``success_bonus``: added at the terminal step when the grasp there lifted the target;
* ``failure_penalty``: subtracted at the terminal step when the grasp failed;
* ``hold_to_end`` (on by default): an episode that ends at step t < T - 1 (a trigger or a
  collision) also collects, at that
  step, eq. 3 of the final state for each remaining step t + 1 .. T - 1 (:func:`hold_reward`), as
  if the arm held still until T. Without it an early trigger would escape the negative distance
  term of the later steps, so ending the episode early would pay by itself; with it the return
  is that of a fixed-length episode, as in the paper's fixed-horizon training.

The ablation "without grasp pose" (paper IV-B: "excluding the observation vector and the
corresponding reward") sets ``use_grasp_score=False``: R_grasp_score is then taken as 0, so only
``(1 - w_t) * R_distance`` and the terminal terms remain.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from gpdap.errors import ConfigError
from gpdap.perception.fusion import roi_score


@dataclass(frozen=True, kw_only=True)
class RewardConfig:
    collision_penalty: float = 1.0  # once, at the colliding step
    refusal_penalty: float = 0.05  # per step IK or the safety gate refused
    success_bonus: float = 2.0  # at the terminal step, grasp lifted the target
    failure_penalty: float = 0.0  # at the terminal step, grasp failed
    use_grasp_score: bool = True  # False: the no-grasp-pose ablation (R_grasp_score = 0)
    hold_to_end: bool = True  # an early trigger collects the held final state's eq. 3 up to T

    def __post_init__(self):
        for name in ("collision_penalty", "refusal_penalty", "success_bonus", "failure_penalty"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"RewardConfig.{name} must be a finite number >= 0, got {v!r}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class RewardTerms:
    """One step's reward and its parts (for logs)."""

    total: float
    w_t: float
    grasp_score: float  # R_grasp_score in [0, 1] (0 when use_grasp_score is False)
    distance: float  # R_distance [m], <= 0
    shaped: float  # eq. 3
    terminal: float  # the sum of the event / terminal terms

    def to_dict(self) -> dict:
        return asdict(self)


def time_weight(t: float, T: float) -> float:
    """Eq. 4: 1 at t = 0, 0 at t = T, cosine in between."""
    if not T > 0:
        raise ConfigError(f"the episode length T must be > 0, got {T}")
    if not 0 <= t <= T:
        raise ConfigError(f"the step t must be in [0, T] = [0, {T}], got {t}")
    return 0.5 * (1.0 + math.cos(math.pi * float(t) / float(T)))


def grasp_score_reward(fused, roi) -> float:
    """Eq. 5 on the fused grasps (a GraspFusion or GraspGroup) and the target ROI (None -> 0)."""
    return 0.0 if roi is None else roi_score(fused, roi)


def distance_reward(p_tcp, p_target) -> float:
    """Eq. 6: minus the TCP-to-target distance [m]."""
    a, b = np.asarray(p_tcp, float).reshape(3), np.asarray(p_target, float).reshape(3)
    return -float(np.linalg.norm(a - b))


def hold_reward(t: int, T: int, grasp_score: float, distance: float) -> float:
    """Sum of eq. 3 over the steps t + 1 .. T - 1 for a state held still (``distance`` = R_distance <= 0)."""
    return sum(time_weight(k, T) * grasp_score + (1.0 - time_weight(k, T)) * distance for k in range(t + 1, T))


def step_reward(t: int, T: int, *, grasp_score: float, p_tcp, p_target, collided: bool = False,
                refused: bool = False, terminal: bool = False, success: bool = False,
                config: RewardConfig | None = None) -> RewardTerms:
    """The reward following step ``t``: eq. 3 plus the event and terminal terms of ``config``."""
    cfg = config or RewardConfig()
    w = time_weight(t, T)
    gs = float(grasp_score) if cfg.use_grasp_score else 0.0
    if not 0.0 <= gs <= 1.0:
        raise ConfigError(f"R_grasp_score is a ratio in [0, 1], got {gs}")
    d = distance_reward(p_tcp, p_target)
    shaped = w * gs + (1.0 - w) * d
    extra = 0.0
    if collided:
        extra -= cfg.collision_penalty
    if refused:
        extra -= cfg.refusal_penalty
    if terminal:
        extra += cfg.success_bonus if success else -cfg.failure_penalty
        if cfg.hold_to_end:
            extra += hold_reward(t, T, gs, d)
    return RewardTerms(total=shaped + extra, w_t=w, grasp_score=gs, distance=d, shaped=shaped, terminal=extra)
