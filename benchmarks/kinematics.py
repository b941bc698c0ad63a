"""Kinematics figures: FK (vs the vendor SDK's FK), IK from both seeds, collision, planning.

Run: ``.venv/bin/python benchmarks/kinematics.py [--poses 1000]``. Prints one line per figure.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from gpdap.kinematics import HOME_Q, JOINT_LIMITS, READY_Q, forward_kinematics, solve_ik
from gpdap.kinematics.collision import CollisionChecker, Obstacle
from gpdap.kinematics.safety import SafetyGate
from gpdap.kinematics.trajectory import cartesian_approach, plan_joint_trajectory, plan_path

LO, HI = JOINT_LIMITS


def per_call(fn, args_list) -> np.ndarray:
    """Seconds per call, one entry per argument tuple."""
    out = np.empty(len(args_list))
    for i, args in enumerate(args_list):
        t = time.perf_counter()
        fn(*args)
        out[i] = time.perf_counter() - t
    return out


def us(x) -> str:
    return f"{x * 1e6:8.1f} us"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--poses", type=int, default=1000, help="random reachable poses for the IK figures")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    Q = rng.uniform(LO, HI, size=(args.poses, 6))

    # --- FK, side by side with piper-sdk's firmware FK -------------------------------------------
    t_fk = per_call(lambda q: forward_kinematics(q, "flange"), [(q,) for q in Q])
    try:
        from piper_sdk.kinematics import C_PiperForwardKinematics

        sdk = C_PiperForwardKinematics(dh_is_offset=1)
        t_sdk = per_call(lambda q: sdk.CalFK(q), [(list(q),) for q in Q])
        ratio = f"  (piper-sdk CalFK {us(np.median(t_sdk)).strip()}, {np.median(t_sdk) / np.median(t_fk):.1f}x slower)"
    except ImportError:
        ratio = "  (piper-sdk not installed: no side-by-side)"
    print(f"FK (flange)                 median {us(np.median(t_fk))}{ratio}")

    # --- IK ------------------------------------------------------------------------------------
    targets = [forward_kinematics(q) for q in Q]
    for name, seeds in (
        ("seed within 0.3 rad", [np.clip(q + rng.uniform(-0.3, 0.3, 6), LO, HI) for q in Q]),
        ("seed HOME_Q", [HOME_Q] * len(Q)),
    ):
        res, times = [], np.empty(len(Q))
        for i, (T, s) in enumerate(zip(targets, seeds)):
            t = time.perf_counter()
            res.append(solve_ik(T, s))
            times[i] = time.perf_counter() - t
        ok = np.array([r.success for r in res])
        assert all(np.all((r.q >= LO) & (r.q <= HI)) for r in res)
        print(
            f"IK {name:<22}   success {100 * ok.mean():6.2f} %  median {1e3 * np.median(times):6.3f} ms"
            f"  p95 {1e3 * np.percentile(times, 95):6.3f} ms  max {1e3 * times.max():6.2f} ms  (n={len(Q)})"
        )
    far = forward_kinematics(READY_Q)
    far[0, 3] += 1.0
    t_fail = per_call(lambda: solve_ik(far, READY_Q), [()] * 20)
    print(f"IK unreachable pose          median {1e3 * np.median(t_fail):6.2f} ms (reports success=False)")

    # --- collision -----------------------------------------------------------------------------
    Qc = Q[:500]
    boxes = [Obstacle.from_box([0.35, -0.15 + 0.1 * k, 0.04], (0.08, 0.08, 0.08), 0.3 * k, f"box{k}") for k in range(4)]
    for label, chk in (("self + table", CollisionChecker()), ("self + table + 4 boxes", CollisionChecker(obstacles=boxes))):
        chk.check(READY_Q)  # warm (per-thread data)
        t = per_call(chk.check, [(q,) for q in Qc])
        print(f"collision {label:<22} median {us(np.median(t))}  p95 {us(np.percentile(t, 95))}  ({len(chk.pair_names)} pairs)")

    gate = SafetyGate()
    t = per_call(gate.check, [(READY_Q, READY_Q)] * 500)
    print(f"safety gate check (no collision)  median {us(np.median(t))}")

    # --- trajectories --------------------------------------------------------------------------
    t = per_call(plan_joint_trajectory, [(HOME_Q, READY_Q)] * 20)
    tr = plan_joint_trajectory(HOME_Q, READY_Q)
    print(f"plan HOME->READY (ruckig + gate)  median {1e3 * np.median(t):6.2f} ms  for {tr.duration:.2f} s, {len(tr)} samples")
    t = per_call(lambda a, b: plan_joint_trajectory(a, b, gate=None), [(HOME_Q, READY_Q)] * 20)
    print(f"plan HOME->READY (ruckig only)    median {1e3 * np.median(t):6.2f} ms")
    pts = [HOME_Q, READY_Q, READY_Q + [0.4, 0.1, -0.2, 0.3, 0.2, 0.5], READY_Q]
    t = per_call(plan_path, [(pts,)] * 5)
    print(f"plan 3-segment path               median {1e3 * np.median(t):6.2f} ms  for {plan_path(pts).duration:.2f} s")
    goal = forward_kinematics(READY_Q)
    goal[2, 3] -= 0.10
    t = per_call(cartesian_approach, [(READY_Q, goal)] * 3)
    n = len(cartesian_approach(READY_Q, goal))
    print(f"Cartesian 10 cm at 5 cm/s         median {1e3 * np.median(t):6.1f} ms  ({n} samples, IK per sample)")


if __name__ == "__main__":
    main()
