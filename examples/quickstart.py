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

    python examples/quickstart.py [--json out/quickstart.json] [--out out] [--no-plot] [--codegen]

Needs only the base install.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import hlsp_model as hm  # noqa: E402
from common import (SOLVER_COLORS, json_path, legend_outside, level_color, parser,  # noqa: E402
                    pyplot, save, write_json)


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
    ap = parser(__doc__, "quickstart")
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
               "level_residuals": {lv.name: lv.residual_norm for lv in res.levels},
               "residuals_per_iteration": [np.sqrt(h.f).tolist() for h in res.history]
               + [res.residual_norms.tolist()]}
    print(f"wrote {write_json(json_path(args), summary)}")
    if not args.no_plot:
        png = plot(Path(args.out) / "quickstart.png", q0, res)
        if png is not None:
            print(f"wrote {png}")


def plot(path: Path, q0: np.ndarray, res) -> Path | None:
    """The arm at the start and at the optimum; every level's residual per iteration."""
    plt = pyplot()
    if plt is None:
        return None
    fig, (ax, ax_r) = plt.subplots(1, 2, figsize=(9.5, 4.3),
                                   gridspec_kw={"width_ratios": [1, 1.15]})
    for q, style, color, lw, label in ((q0, "o--", "0.6", 1.5, "start"),
                                       (res.u, "o-", SOLVER_COLORS["nipm"], 3, "optimum")):
        pts = arm_points(q)
        ax.plot(pts[:, 0], pts[:, 1], style, color=color, lw=lw, ms=6, mfc="white", mec=color,
                mew=1.5, label=f"{label} (circles: joints)")
    ax.axhline(1.5, color=level_color(2), lw=1.2, label="height limit (level 2)")
    ax.plot(1.0, 2.5, "*", color=level_color(3), ms=13, label="target (level 3)")
    ax.plot(0, 0, "ks", ms=7, label="base")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.set_title("planar arm: strict priorities", fontsize=9)
    legend_outside(ax, "below", ncol=2)
    hist = np.array([h.f for h in res.history] + [res.f])
    it = np.arange(hist.shape[0])
    # level 0 is the trust region: the hierarchy's levels are 1, 2, ...
    markers = "sodv^<>"
    for k, name in enumerate(res.levels[i].name for i in range(hist.shape[1])):
        r = np.sqrt(hist[:, k])
        ax_r.plot(it, r, marker=markers[k % len(markers)], ms=7 - 1.5 * k, mfc="none", lw=1.2,
                  color=level_color(k + 1),
                  label=f"{k + 1}: {name}" + (" (0 throughout)" if not r.any() else ""))
    ax_r.set_xlabel("S-HLSP iteration (0: the start)")
    ax_r.set_ylabel("residual norm (m, rad)")
    ax_r.grid(alpha=0.3)
    ax_r.set_title(f"residual per level: {res.status} after {res.iterations} iterations",
                   fontsize=9)
    legend_outside(ax_r, "below", ncol=2, title="level")
    fig.tight_layout()
    return save(fig, path, plt)


if __name__ == "__main__":
    main()
