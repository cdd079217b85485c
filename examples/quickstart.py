"""Quickstart: strict priorities on a planar arm, written as CasADi expressions.

A three-link arm (links of 1 m) with, from the highest priority down:

1. joint limits (+-2.5 rad: bounds on the unknown),
2. an end-effector height limit (y <= 1.5 m: an inequality),
3. an end-effector target at (1.0, 2.5) m, above the height limit: it cannot be met,
4. a rest posture (all joints at 0.3 rad).

The library differentiates the expressions, linearises them at every step, and S-HLSP
(trust region on level 0, NIPM-HLSP for every linearised hierarchy) iterates to the
lexicographic optimum: the height limit holds exactly, the target is approached as
closely as the limit allows (1 m short), and the posture uses the freedom left.

    python examples/quickstart.py [--json out/quickstart.json] [--out out] [--no-plot]

Needs only the base install.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import casadi as ca
import numpy as np

import hlsp_model as hm


def build(codegen: bool | str = False) -> hm.CompiledHierarchy:
    h = hm.Hierarchy()
    q = h.variable("q", 3)                       # joint angles (rad): the unknown
    target = h.parameter("target", 2)            # end-effector target (m), given per solve
    a = ca.cumsum(q)
    tip = ca.vertcat(ca.sum1(ca.cos(a)), ca.sum1(ca.sin(a)))   # forward kinematics
    h.add_level(hm.bounded(-2.5, q, 2.5), name="joint limits")
    h.add_level(tip[1] <= 1.5, name="height limit")
    h.add_level(tip == target, name="reach target")
    h.add_level(q == 0.3, name="rest posture")
    return h.compile(codegen=codegen)


def arm_points(q: np.ndarray) -> np.ndarray:
    a = np.cumsum(q)
    return np.vstack([[0.0, 0.0], np.cumsum(np.column_stack([np.cos(a), np.sin(a)]), axis=0)])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the summary as JSON here")
    ap.add_argument("--out", default="out", help="folder for the PNG")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--codegen", action="store_true", help="compile the Jacobians to C")
    args = ap.parse_args(argv)

    prob = build(codegen="auto" if args.codegen else False)
    params = {"target": [1.0, 2.5]}
    q0 = np.array([0.1, 0.2, 0.3])
    t0 = time.perf_counter()
    res = prob.solve(q0, params, max_iter=200, tol=1e-10, trust_radius=0.3)
    elapsed = time.perf_counter() - t0

    tip = arm_points(res.u)[-1]
    print(f"S-HLSP {res.status} after {res.iterations} iterations ({elapsed * 1e3:.0f} ms)")
    print(f"joint angles q = {np.array2string(res.u, precision=4)} rad")
    print(f"end effector at ({tip[0]:.4f}, {tip[1]:.4f}) m; target (1.0, 2.5) m, height limit 1.5 m\n")
    print(f"{'level':16s} {'residual norm':>14s}  what it got")
    got = {
        "joint limits": "all joints inside +-2.5 rad",
        "height limit": f"y = {tip[1]:.6f} m <= 1.5 m",
        "reach target": f"{np.linalg.norm(tip - [1.0, 2.5]):.6f} m from the target (1 m is the best the limit allows)",
        "rest posture": "the freedom left (1 dof of self-motion) moves towards 0.3 rad",
    }
    for lv in res.levels:
        print(f"{lv.name:16s} {lv.residual_norm:14.3e}  {got[lv.name]}")
    iters = [h.hlsp_iterations for h in res.history]
    print(f"\nNewton iterations per HLSP: median {np.median(iters):.0f}, max {max(iters)}")

    summary = {"status": res.status, "iterations": res.iterations, "u": res.u.tolist(),
               "tip": tip.tolist(), "time_s": elapsed,
               "level_residuals": {lv.name: lv.residual_norm for lv in res.levels}}
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(summary, indent=1))
        print(f"wrote {out}")
    if not args.no_plot:
        try:
            import matplotlib
            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            print("matplotlib not installed (pip install -e '.[plot]'): no figure")
            return
        fig, ax = plt.subplots(figsize=(5, 4.5))
        pts = arm_points(q0)
        ax.plot(pts[:, 0], pts[:, 1], "o--", color="0.6", label="start")
        pts = arm_points(res.u)
        ax.plot(pts[:, 0], pts[:, 1], "o-", lw=3, label="optimum")
        ax.axhline(1.5, color="r", lw=1, label="height limit (level 2)")
        ax.plot(1.0, 2.5, "k*", ms=12, label="target (level 3)")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=8, loc="upper right")
        ax.set_title("planar arm: strict priorities")
        png = Path(args.out) / "quickstart.png"
        png.parent.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        fig.savefig(png, dpi=90)
        print(f"wrote {png}")


if __name__ == "__main__":
    main()
