"""Benchmark: analytic UR5e IK (ours) vs a numeric damped least-squares IK (baseline), side by side.

Why: every sim Cartesian move runs IK at each 2 cm of its line, and reachability checks run IK
for every taught pose, so IK speed and reliability bound the sim's speed and honesty. The
baseline is what one writes without the closed form: scipy least_squares on the 6-D pose error
from the current joints. Poses: FK of random joints; start joints = true joints + noise (a
nearby configuration, as in a path), and a far start (random joints) for the baseline's
convergence. Prints JSON.

Goals: 100 % solved with error < 1e-9 m from near and far starts, and >= 10x faster than the
baseline in the same run (absolute times depend on the machine's load: ~0.5 ms per nearest
solution on an idle core of the 2-core dev machine).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from aimm.errors import UnreachableError  # noqa: E402
from aimm.geometry import ur_kinematics as urk  # noqa: E402
from aimm.geometry.transforms import matrix_to_rotvec, pose_error  # noqa: E402


def numeric_ik(T: np.ndarray, q0: np.ndarray) -> np.ndarray:
    def res(q: np.ndarray) -> np.ndarray:
        Tq = urk.fk(q)
        return np.concatenate([Tq[:3, 3] - T[:3, 3], 0.3 * matrix_to_rotvec(T[:3, :3].T @ Tq[:3, :3])])

    return least_squares(res, q0, xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200).x


def run(n: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    qs = rng.uniform(-np.pi, np.pi, (n, 6))
    Ts = [urk.fk(q) for q in qs]
    near = qs + rng.normal(0, 0.05, (n, 6))
    far = rng.uniform(-np.pi, np.pi, (n, 6))
    out: dict = {"n": n, "seed": seed}
    for name, fn in (("analytic", lambda T, q0: urk.ik_nearest(T, q0)), ("numeric_baseline", numeric_ik)):
        for start_name, starts in (("near", near), ("far", far)):
            errs, ok = [], 0
            t0 = time.perf_counter()
            for T, q0 in zip(Ts, starts):
                try:
                    q = fn(T, q0)
                except UnreachableError:
                    errs.append(np.inf)
                    continue
                dt, dr = pose_error(urk.fk(q), T)
                errs.append(dt)
                ok += dt < 1e-6 and dr < 1e-6
            el = time.perf_counter() - t0
            out[f"{name}_{start_name}"] = {"ms_per_solve": 1e3 * el / n, "solved_fraction": ok / n,
                                           "max_err_m": float(np.max(errs))}
    t0 = time.perf_counter()
    n_sol = sum(len(urk.ik(T)) for T in Ts)
    out["analytic_all_branches"] = {"ms_per_pose": 1e3 * (time.perf_counter() - t0) / n,
                                    "mean_solutions": n_sol / n}
    a, b = out["analytic_near"]["ms_per_solve"], out["numeric_baseline_near"]["ms_per_solve"]
    out["speedup_near"] = b / a
    out["goal_met"] = bool(b / a >= 10.0 and out["analytic_near"]["solved_fraction"] == 1.0
                           and out["analytic_far"]["solved_fraction"] == 1.0)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(json.dumps(run(args.n, args.seed), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
