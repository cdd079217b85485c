"""Hierarchy A (paper Table 2, section 5.2): a humanoid stretches towards an out-of-reach target.

Kinematic control of Talos (38 velocity dimensions; pinocchio's sample humanoid when
example-robot-data is missing) with the configuration ``q`` (free flyer + 32 joints,
nq = 39, tangent nv = 38) as the unknown, five priority levels:

1. joint position limits (bounds on the joint coordinates: they become bounds on the
   tangent step, merged with the trust region of level 0),
2. both feet and the left hand keep their placement (3 x 6 = 18 equalities),
3. centre of mass, medial and lateral, inside the area of the feet (2 inequalities),
4. right hand at a target up and to the right, out of reach (3 equalities),
5. joint velocity regularisation: the step itself, ``q (-) q_now = 0`` (38 equalities).

Real-time mode: one S-HLSP step (linearise, trust region, NIPM-HLSP, retract, adapt the
radius) per control tick; the robot stretches into the singular posture. Every tick is
timed (evaluation of the compiled CasADi function + NIPM solve, one BLAS thread).
Prints a summary, writes JSON and two PNGs (paper Figs. 3 and 2): per-tick times,
iterations, time per iteration and KKT norm; stick figures of the start and final
postures.

    python examples/humanoid_stretch.py [--steps 300] [--trust-radius 0.05]
        [--cold] [--json out/humanoid_stretch.json] [--out out] [--no-plot]
        [--robot talos|sample] [--no-codegen]

The first run compiles the C code of the hierarchy (a few seconds, cached in
~/.cache/hlsp_model); later runs load it.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import hlsp_model as hm  # noqa: E402
from hlsp_model.robot import frame_pose_task, frame_position_task  # noqa: E402
from common import json_path, parser, write_json  # noqa: E402
from humanoid_common import (TickLog, kkt_sentence, load_humanoid, plot_postures,  # noqa: E402
                             plot_solver_ticks, pose_error, print_levels, right_hand_goal,
                             support_box)
from solver import Options, single_blas_thread  # noqa: E402
from solver.sequential import TrustRegion, level_objectives_at_zero, with_trust_region  # noqa: E402

BUDGET_MS = 2.0


def build(hum, codegen: bool | str = True) -> tuple[hm.CompiledHierarchy, dict]:
    """Hierarchy A for ``hum`` with its targets taken at ``hum.q0``."""
    robot, q0 = hum.robot, hum.q0
    h = hm.Hierarchy()
    q = h.variable("q", robot.nq, tangent=robot.nv, integrate=robot.integrate)
    q_now = h.parameter("q_now", robot.nq)
    lo, hi = robot.lower_position_limit, robot.upper_position_limit
    limited = [i for i in range(robot.nq) if np.isfinite(lo[i]) or np.isfinite(hi[i])]
    h.add_level(hm.bounded(lo[limited], q[limited], hi[limited]), name="joint limits")
    h.add_level([frame_pose_task(robot, q, f, hum.placement(q0, f)) for f in hum.contact_frames],
                name="feet and left hand")
    com_lo, com_hi = support_box(hum, q0)
    h.add_level(hm.bounded(com_lo, robot.com(q)[:2], com_hi), name="CoM in support area")
    goal = right_hand_goal(hum, q0)
    h.add_level(frame_position_task(robot, q, hum.right_hand, goal), name="right hand")
    h.add_level(robot.configuration_error(q, q_now) == 0, name="velocity regularisation")
    prob = h.compile(codegen=codegen)
    return prob, {"goal": goal, "com_box": (com_lo, com_hi), "n_joint_limits": 2 * len(limited)}


def main(argv=None) -> int:
    ap = parser(__doc__, "humanoid_stretch", steps=300)
    ap.add_argument("--trust-radius", type=float, default=0.02,
                    help="largest trust radius (rad, m per tick); S-HLSP adapts the radius "
                         "below it (default 0.02: the feet drift by O(radius^2) per tick)")
    ap.add_argument("--method", default="auto", choices=["auto", "nf", "ls"])
    ap.add_argument("--no-polish", action="store_true",
                    help="the paper's IPM without the active-set refinement")
    ap.add_argument("--no-retime", action="store_true",
                    help="skip re-timing every tick's HLSP offline (best of 5)")
    ap.add_argument("--robot", default="talos", choices=["talos", "sample"])
    ap.add_argument("--no-codegen", action="store_true", help="CasADi SX virtual machine, no C")
    args = ap.parse_args(argv)

    hum = load_humanoid(args.robot)
    print(f"robot: {hum.note}; nq = {hum.robot.nq}, nv = {hum.robot.nv}")
    t0 = time.perf_counter()
    prob, info = build(hum, codegen=False if args.no_codegen else True)
    cg = prob.codegen
    print(f"hierarchy A: {prob}; built in {time.perf_counter() - t0:.2f} s "
          + (f"(C code {'from the cache' if cg.cache_hit else f'compiled in {cg.compile_time:.1f} s'})"
             if cg is not None else "(SX virtual machine)"))
    options = Options(polish=not args.no_polish)
    ctrl = prob.controller(trust_region=TrustRegion(radius=args.trust_radius,
                                                    max_radius=args.trust_radius),
                           method=args.method, options=options, warm_start=not args.cold)
    names = ["trust region"] + list(prob.level_names)

    u = hum.q0.copy()
    targets = {f: hum.placement(u, f) for f in hum.contact_frames}
    goal = info["goal"]
    log = TickLog()
    contact_err = np.zeros((args.steps, 2))
    hand_dist = np.zeros(args.steps + 1)
    hand_dist[0] = np.linalg.norm(hum.placement(u, hum.right_hand).translation - goal)
    radius = np.zeros(args.steps)
    with single_blas_thread():
        # one tick the controller forgets: the compiled core's load from its cache and
        # the first calls into LAPACK and CasADi are paid before the loop, not in tick 0
        ctrl.warm_up(u, {"q_now": u})
        for k in range(args.steps):
            t_start = time.perf_counter()
            u_next = ctrl.step(u, {"q_now": u})
            t_step = time.perf_counter() - t_start
            last = ctrl.last
            log.add(t_step, last.eval_time, last.solve_time, last.hlsp)
            if not args.no_retime:
                log.keep(with_trust_region(prob.linearize(u, {"q_now": u}), prob.nx, last.radius),
                         last.warm_start)
            radius[k] = last.radius
            if not np.all(np.isfinite(u_next)):
                print(f"tick {k}: non-finite configuration")
                return 1
            u = u_next
            errs = [pose_error(hum, u, f, targets[f]) for f in hum.contact_frames]
            contact_err[k] = [max(e[0] for e in errs), max(e[1] for e in errs)]
            hand_dist[k + 1] = np.linalg.norm(hum.placement(u, hum.right_hand).translation - goal)

        if not args.no_retime:
            log.retime(prob.nx, options, args.method)

    final_f = level_objectives_at_zero(prob.linearize(u, {"q_now": u}))
    final_res = {name: float(np.sqrt(f)) for name, f in zip(prob.level_names, final_f)}
    # how close can the hand get? converge mode (lexicographic optimum) from the final posture
    conv = prob.solve(u, {"q_now": u}, max_iter=200, trust_radius=args.trust_radius)
    conv_dist = np.linalg.norm(hum.placement(conv.u, hum.right_hand).translation - goal)

    s = log.summary(names)
    print(f"\n{args.steps} ticks, trust radius <= {args.trust_radius} ({radius[-1]:.3g} at the end); "
          f"one S-HLSP step per tick, NIPM method {args.method!r}, refinement "
          f"{'off' if args.no_polish else 'on'}, "
          f"{'cold start' if args.cold or args.no_polish else 'warm start'}")
    print(f"step (evaluation + solve): median {s['median_step_ms']:.3f} ms, max "
          f"{s['max_step_ms']:.3f} ms, 95th percentile {s['p95_step_ms']:.3f} ms "
          f"(budget {BUDGET_MS:g} ms: {'met' if s['median_step_ms'] <= BUDGET_MS else 'NOT met'})")
    print(f"  evaluation median {s['median_eval_ms']:.3f} ms; NIPM solve median "
          f"{s['median_solve_ms']:.3f} ms (max {s['max_solve_ms']:.2f} ms)")
    if "retimed_median_step_ms" in s:
        print(f"  re-timed offline, best of 5 per tick (the same HLSPs and warm starts, the "
              f"machine's noise removed): step median {s['retimed_median_step_ms']:.3f} ms "
              f"(solve {s['retimed_median_solve_ms']:.3f} ms), max {s['retimed_max_step_ms']:.3f} "
              f"ms (budget {BUDGET_MS:g} ms: "
              f"{'met' if s['retimed_median_step_ms'] <= BUDGET_MS else 'NOT met'})")
    print(f"  NIPM iterations per tick: median {s['median_iterations']:.0f}, max "
          f"{s['max_iterations']}; {s['ticks_without_iterations']} ticks solved without a Newton "
          f"iteration; {s['median_ms_per_iteration']:.3f} ms per iteration where it iterated")
    print(f"  {kkt_sentence(s, names, options.max_iter)}")
    print("per level (solve time includes the active-set update after the level):")
    print_levels(names, s, [0.0] + list(final_res.values()), "final residual")
    print(f"feet and left hand (pinocchio, after every tick): position error median "
          f"{1e3 * np.median(contact_err[:, 0]):.2e} mm, worst {1e3 * contact_err[:, 0].max():.2e} mm "
          f"(tick {int(np.argmax(contact_err[:, 0]))}); orientation worst "
          f"{contact_err[:, 1].max():.2e} rad")
    print(f"right hand to the target: {hand_dist[0]:.3f} m at the start, {hand_dist[-1]:.4f} m "
          f"at the end; converge mode from there ({conv.status}, {conv.iterations} steps): "
          f"{conv_dist:.4f} m")

    data = {
        "robot": hum.name, "robot_note": hum.note, "nv": hum.robot.nv, "nq": hum.robot.nq,
        "levels": list(prob.level_names), "steps": args.steps, "backend": prob.backend,
        **{k: s[k] for k in ("median_step_ms", "max_step_ms", "p95_step_ms", "median_eval_ms",
                             "max_eval_ms", "median_solve_ms", "max_solve_ms",
                             "median_iterations", "max_iterations", "median_ms_per_iteration",
                             "max_kkt_norm", "max_kkt_norm_tick", "max_kkt_norm_level",
                             "ticks_at_iteration_cap", "ticks_without_iterations",
                             "capped_levels", "capped_max_kkt_norm", "capped_ticks")},
        "budget_ms": BUDGET_MS, "budget_met": s["median_step_ms"] <= BUDGET_MS,
        **{k: s[k] for k in ("retimed_ticks", "retimed_median_solve_ms", "retimed_median_step_ms",
                             "retimed_max_step_ms") if k in s},
        "median_level_ms": dict(zip(names, s["median_level_ms"])),
        "median_level_iterations": dict(zip(names, s["median_level_iterations"])),
        "final_level_residuals": final_res,
        "max_contact_position_error_m": float(contact_err[:, 0].max()),
        "median_contact_position_error_m": float(np.median(contact_err[:, 0])),
        "max_contact_orientation_error_rad": float(contact_err[:, 1].max()),
        "right_hand_distance_start_m": float(hand_dist[0]),
        "right_hand_distance_final_m": float(hand_dist[-1]),
        "right_hand_distance_converged_m": float(conv_dist),
        "trust_radius_initial": args.trust_radius, "trust_radius_final": float(radius[-1]),
        "method": args.method, "polish": not args.no_polish, "warm_start": not (args.cold or args.no_polish),
        "per_tick": {"step_ms": 1e3 * np.asarray(log.step), "iterations": log.iterations,
                     "eval_ms": 1e3 * np.asarray(log.eval), "solve_ms": 1e3 * np.asarray(log.solve)},
    }
    print(f"wrote {write_json(json_path(args), data)}")
    if not args.no_plot:
        out = Path(args.out)
        for p in (plot_solver_ticks(out / "humanoid_stretch_ticks.png", log,
                                    f"hierarchy A on {hum.name} (nv = {hum.robot.nv}), real time",
                                    budget_ms=BUDGET_MS),
                  plot_postures(out / "humanoid_stretch_posture.png", hum, hum.q0, u,
                                f"hierarchy A: final posture after {args.steps} ticks "
                                f"(right hand {hand_dist[-1]:.3f} m from the target)", goal=goal)):
            if p is not None:
                print(f"wrote {p}")
    ok = np.all(np.isfinite(u)) and contact_err[:, 0].max() < 1e-3
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
