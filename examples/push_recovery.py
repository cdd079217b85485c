"""Section 5.4: a push from behind while the humanoid lowers its CoM; NIPM-HLSP vs an active set.

Hierarchy B of ``humanoid_dynamics.py`` (Talos, or pinocchio's sample humanoid when
example-robot-data is missing) with the changes of the paper's section 5.4: no right-hand
task, and the CoM fully controlled (3 equalities) along a reference that lowers it by
``--drop`` m. Five levels below the trust region:

1. free-flyer rows of the equations of motion, torque limits, joint limits (velocity
   dampers), unilateral contact forces in friction pyramids,
2. both feet and the left hand keep their placement (18 eq),
3. CoM at its reference (3 eq),
4. joint velocity regularisation (38 eq),
5. contact force regularisation (36 eq).

At tick ``--push-tick`` (400) a force of ``--push-force`` N (400, as in the caption of the
paper's Fig. 8) pushes the torso forward (from behind) for ``--push-ticks`` ticks: it
enters the equations of motion as ``tau_ext = J_torso^T F``.

The robot follows NIPM-HLSP as a user runs it: active-set refinement on, every tick
warm-started from the previous tick's active sets (``--cold``, ``--no-polish`` change that).
At every tick the HLSP it solved (trust region included) is also solved, only watching,

* by NIPM-HLSP in the paper's configuration: no refinement, cold start
  (``Options(polish=False)``), whose Newton iterations the paper shows barely change
  during the push (skip with ``--no-paper``);
* by an active-set peer when it is installed: DAQP's hierarchical mode
  (``examples/peers.py``), on a row-normalised copy, cold-started (skip with ``--no-peer``).

Prints per-tick statistics (max over median of iterations and time, the push window, the
contact residuals), writes JSON and a PNG like the paper's Fig. 8.

    python examples/push_recovery.py [--steps 600] [--push-tick 400] [--push-force 400]
        [--push-ticks 10] [--no-peer] [--no-paper] [--cold] [--json out/push_recovery.json]
        [--out out] [--no-plot] [--robot talos|sample] [--no-codegen]

The scenario is set up for Talos (example-robot-data): on pinocchio's sample humanoid
the same push makes the feet slip, and the script says so and exits with status 1.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import peers  # noqa: E402
from common import (SOLVER_COLORS, daqp_label, json_path, legend_outside, parser,  # noqa: E402
                    peer_versions, pyplot, save, write_json)
from humanoid_common import (TickLog, best_of, kkt_sentence, level_objectives,  # noqa: E402
                             load_humanoid, plot_levels, print_levels)
from humanoid_dynamics import BUDGET_MS, DynamicsConfig, WholeBodyController, contact_errors  # noqa: E402
from solver import Options, single_blas_thread, solve  # noqa: E402


def smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def main(argv=None) -> int:
    ap = parser(__doc__, "push_recovery", steps=600)
    ap.add_argument("--push-tick", type=int, default=400)
    ap.add_argument("--push-ticks", type=int, default=10, help="duration of the push (ticks)")
    ap.add_argument("--push-force", type=float, default=400.0, help="N, forward (from behind)")
    ap.add_argument("--drop", type=float, default=0.08, help="CoM lowering (m)")
    ap.add_argument("--lower-ticks", type=int, nargs=2, default=(50, 550), metavar=("FROM", "TO"),
                    help="ticks over which the CoM reference is lowered")
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--trust-radius", type=float, default=0.5)
    ap.add_argument("--no-peer", action="store_true", help="skip DAQP's hierarchical mode")
    ap.add_argument("--no-paper", action="store_true",
                    help="skip re-solving every HLSP with the paper's configuration")
    ap.add_argument("--no-polish", action="store_true",
                    help="the paper's IPM without the active-set refinement")
    ap.add_argument("--tol", type=float, default=1e-10,
                    help="NIPM's KKT tolerance (complementarity: 1e-3 of it); default as solver.Options")
    ap.add_argument("--robot", default="talos", choices=["talos", "sample"])
    ap.add_argument("--no-codegen", action="store_true", help="CasADi SX virtual machine, no C")
    args = ap.parse_args(argv)

    hum = load_humanoid(args.robot)
    print(f"robot: {hum.note}; nq = {hum.robot.nq}, nv = {hum.robot.nv}, mass "
          f"{hum.robot.mass:.1f} kg")
    cfg = DynamicsConfig(dt=args.dt, trust_radius=args.trust_radius, com="track",
                         right_hand=False)
    t0 = time.perf_counter()
    tols = dict(tol=args.tol, tol_complementarity=1e-3 * args.tol)
    wb = WholeBodyController(hum, cfg, codegen=False if args.no_codegen else True,
                             options=Options(polish=not args.no_polish, **tols),
                             warm_start=not args.cold)
    # the paper's configuration (no refinement, cold start) on the same HLSPs, watching
    paper = None if args.no_paper else Options(polish=False, **tols)
    prob, cg = wb.prob, wb.prob.codegen
    print(f"hierarchy B without the right hand, CoM tracked: {prob}; built in "
          f"{time.perf_counter() - t0:.2f} s "
          + (f"(C code {'from the cache' if cg.cache_hit else f'compiled in {cg.compile_time:.1f} s'})"
             if cg is not None else "(SX virtual machine)"))
    with_peer = not args.no_peer and peers.available("daqp")
    if not args.no_peer and not with_peer:
        print("DAQP is not installed (pip install daqp): no active-set peer")

    n, nv, dt = prob.nx, wb.nv, cfg.dt
    q = hum.q0.copy()
    v = np.zeros(nv)
    c0 = hum.com(q)
    u = wb.initial_unknowns(q, com_ref=c0)
    push = np.array([args.push_force, 0.0, 0.0])
    log = TickLog()
    steps = args.steps
    contact_err = np.zeros((steps, 2))
    com_err = np.zeros(steps)
    force = np.zeros(steps)
    saturated = np.zeros(steps, dtype=int)
    peer_it = np.full(steps, np.nan)
    peer_wall = np.full(steps, np.nan)
    peer_solve = np.full(steps, np.nan)
    peer_f2 = np.full(steps, np.nan)
    peer_fail = 0
    paper_it = np.full(steps, np.nan)
    paper_wall = np.full(steps, np.nan)
    paper_f2 = np.full(steps, np.nan)
    paper_capped = 0
    kept = {}   # HLSPs to re-time after the run: the push window and every 20th tick
    window = range(args.push_tick, min(steps, args.push_tick + args.push_ticks + 20))
    finite = True
    with single_blas_thread():
        wb.warm_up(u, wb.parameters(q, v, com_ref=c0))  # not a tick: forgotten
        for k in range(steps):
            s = smoothstep((k - args.lower_ticks[0]) / max(args.lower_ticks[1] - args.lower_ticks[0], 1))
            c_ref = c0 + np.array([0.0, 0.0, -args.drop * s])
            pushing = args.push_tick <= k < args.push_tick + args.push_ticks
            t_start = time.perf_counter()
            params = wb.parameters(q, v, com_ref=c_ref)
            if pushing:
                params["tau_ext"] = wb.push_torque(push)
            t_pin = time.perf_counter() - t_start
            u_next = wb.step(u, params)
            t_step = time.perf_counter() - t_start
            last = wb.ctrl.last
            hlsp = wb.solved_hlsp()
            log.add(t_step, t_pin + last.eval_time, last.solve_time, last.hlsp, hlsp)
            if k in window or k % 20 == 10:
                kept[k] = (hlsp, last.warm_start)
            force[k] = args.push_force if pushing else 0.0
            if paper is not None:
                t1 = time.perf_counter()
                res_p = solve(hlsp, options=paper, n=n)
                paper_wall[k] = time.perf_counter() - t1
                paper_it[k] = res_p.iterations
                paper_f2[k] = res_p.levels[2].f
                paper_capped += not res_p.success
            if with_peer:
                lvn = peers.row_normalised(hlsp, n)
                t1 = time.perf_counter()
                x_peer, info = peers.daqp_hierarchical(lvn, n, return_info=True)
                peer_wall[k] = time.perf_counter() - t1
                peer_solve[k] = info["solve_time"]
                peer_it[k] = info["iterations"]
                if x_peer is None:
                    peer_fail += 1
                else:
                    peer_f2[k] = level_objectives(hlsp, x_peer)[2]
            if not np.all(np.isfinite(u_next)):
                print(f"tick {k}: the solution is not finite")
                finite = False
                break
            saturated[k] = wb.torque_saturation(params, u_next)[0]
            u = u_next
            v = u[:nv].copy()
            q = pin.integrate(hum.model, q, v * dt)
            contact_err[k] = contact_errors(hum, q, wb.targets)
            com_err[k] = np.linalg.norm(hum.com(q) - c_ref)

        retimed = retime(kept, window, n, wb.ctrl.options, with_peer)

    names = wb.level_names
    s = log.summary(names)
    it = np.asarray(log.iterations, float)
    solve_t = np.asarray(log.solve)
    window = slice(window.start, window.stop)
    # a warm-started tick often takes no Newton iteration: the median counts as at least 1
    nipm_it_ratio = float(it.max() / max(np.median(it), 1.0))
    nipm_t_ratio = float(solve_t.max() / np.median(solve_t))
    lvl_f = np.sqrt(np.asarray(log.level_f))
    print(f"\n{steps} ticks of {dt * 1e3:g} ms, {n} unknowns; CoM lowered by {args.drop} m over "
          f"ticks {args.lower_ticks[0]}-{args.lower_ticks[1]}; push {args.push_force:g} N forward on "
          f"{hum.torso} at ticks {args.push_tick}-{args.push_tick + args.push_ticks - 1}")
    print(f"step (pinocchio + evaluation + solve): median {s['median_step_ms']:.3f} ms, max "
          f"{s['max_step_ms']:.3f} ms (budget {BUDGET_MS:g} ms: "
          f"{'met' if s['median_step_ms'] <= BUDGET_MS else 'NOT met'}); evaluation median "
          f"{s['median_eval_ms']:.3f} ms, NIPM solve median {s['median_solve_ms']:.3f} ms")
    print(f"NIPM (the robot's: refinement {'off' if args.no_polish else 'on'}, "
          f"{'cold' if args.cold or args.no_polish else 'warm'} start): Newton iterations per tick median "
          f"{np.median(it):.0f}, max {it.max():.0f} (max/median {nipm_it_ratio:.2f}); during and "
          f"after the push (ticks {window.start}-{window.stop - 1}): max {it[window].max():.0f}; "
          f"solve time max/median {nipm_t_ratio:.2f}")
    print(f"re-timed offline, best of {RETIME_REPEAT} (the single-shot times above include "
          f"the machine's noise): NIPM solve median {retimed['nipm_median_ms']:.2f} ms over "
          f"{retimed['n_ordinary']} ordinary ticks, max {retimed['nipm_push_max_ms']:.2f} ms in "
          f"the push window: ratio {retimed['nipm_push_over_median']:.2f}")
    print(f"  {kkt_sentence(s, names, wb.ctrl.options.max_iter)}")
    print_levels(names, s, list(lvl_f.max(axis=0)), "max residual")
    print(f"feet and left hand (pinocchio, every tick): worst position error "
          f"{1e3 * contact_err[:, 0].max():.3e} mm, orientation {contact_err[:, 1].max():.2e} rad; "
          f"level-2 residual of the solved HLSP: max {lvl_f[:, 2].max():.2e}")
    print(f"CoM distance to its reference: median {1e3 * np.median(com_err):.2f} mm, max "
          f"{1e3 * com_err.max():.1f} mm (tick {int(np.argmax(com_err))}); a torque at its limit "
          f"in {int(np.sum(saturated > 0))} ticks")
    data = {
        "robot": hum.name, "robot_note": hum.note, "nv": nv, "n_variables": n,
        "levels": list(prob.level_names), "steps": steps, "dt": dt, "backend": prob.backend,
        "push": {"tick": args.push_tick, "ticks": args.push_ticks, "force_N": args.push_force,
                 "frame": hum.torso},
        **{k: s[k] for k in ("median_step_ms", "max_step_ms", "p95_step_ms", "median_eval_ms",
                             "median_solve_ms", "max_solve_ms", "median_iterations",
                             "max_iterations", "median_ms_per_iteration", "max_kkt_norm",
                             "max_kkt_norm_tick", "max_kkt_norm_level", "ticks_at_iteration_cap",
                             "capped_levels", "capped_max_kkt_norm")},
        "peer_versions": peer_versions(),
        "budget_ms": BUDGET_MS, "budget_met": s["median_step_ms"] <= BUDGET_MS,
        "nipm_max_over_median_iterations": nipm_it_ratio,
        "nipm_max_over_median_time": nipm_t_ratio,
        "nipm_max_iterations_push_window": int(it[window].max()),
        "final_level_residuals": dict(zip(names[1:], lvl_f[-1, 1:].tolist())),
        "max_level_residuals": dict(zip(names[1:], lvl_f.max(axis=0)[1:].tolist())),
        "max_level2_residual": float(lvl_f[:, 2].max()),
        "max_contact_position_error_m": float(contact_err[:, 0].max()),
        "max_contact_orientation_error_rad": float(contact_err[:, 1].max()),
        "max_com_error_m": float(com_err.max()),
        "median_level_ms": dict(zip(names, s["median_level_ms"])),
        "retimed_best_of": RETIME_REPEAT,
        "nipm_retimed_median_ms": retimed["nipm_median_ms"],
        "nipm_retimed_push_max_ms": retimed["nipm_push_max_ms"],
        "nipm_retimed_push_over_median_time": retimed["nipm_push_over_median"],
        "per_tick": {"nipm_iterations": log.iterations, "nipm_solve_ms": 1e3 * solve_t,
                     "step_ms": 1e3 * np.asarray(log.step),
                     "contact_position_error_m": contact_err[:, 0], "com_error_m": com_err},
    }
    paper_it_ratio = None
    if paper is not None:
        w = watcher_stats(paper_it, paper_wall, window)
        paper_it_ratio = w["it_ratio"]
        print(f"NIPM in the paper's configuration (no refinement, cold start; same HLSPs, "
              f"watching): Newton iterations per tick median {w['median_it']:.0f}, max "
              f"{w['max_it']} (max/median {w['it_ratio']:.2f}; push window max "
              f"{w['window_max_it']}); solve time median {w['median_ms']:.3f} ms, "
              f"max {w['max_ms']:.3f} ms (max/median {w['t_ratio']:.2f}); ticks with a level "
              f"at the iteration cap {paper_capped}; its level-2 residual max "
              f"{np.sqrt(np.nanmax(paper_f2)):.2e}")
        data.update({
            "paper_nipm": "NIPM-HLSP with Options(polish=False), cold start, on the same HLSPs",
            "paper_nipm_max_over_median_iterations": w["it_ratio"],
            "paper_nipm_max_over_median_time": w["t_ratio"],
            "paper_nipm_median_iterations": w["median_it"],
            "paper_nipm_max_iterations": w["max_it"],
            "paper_nipm_max_iterations_push_window": w["window_max_it"],
            "paper_nipm_median_ms": w["median_ms"],
            "paper_nipm_max_ms": w["max_ms"],
            "paper_nipm_ticks_at_cap": paper_capped,
            "paper_nipm_max_level2_residual": float(np.sqrt(np.nanmax(paper_f2))),
        })
        data["per_tick"].update({"paper_nipm_iterations": paper_it, "paper_nipm_ms": 1e3 * paper_wall})
    if with_peer:
        w = watcher_stats(peer_it, peer_wall, window)
        print(f"{daqp_label()} (same HLSPs, row-normalised, watching): active-set iterations "
              f"median {w['median_it']:.0f}, max {w['max_it']} (max/median {w['it_ratio']:.2f}; "
              f"push window max {w['window_max_it']}); time per call median "
              f"{w['median_ms']:.3f} ms, max {w['max_ms']:.3f} ms (max/median "
              f"{w['t_ratio']:.2f}); DAQP's own solve time median "
              f"{1e3 * np.nanmedian(peer_solve):.3f} ms; failures {peer_fail}; its level-2 "
              f"residual max {np.sqrt(np.nanmax(peer_f2)):.2e}")
        print(f"  re-timed, best of {RETIME_REPEAT}: median {retimed['peer_median_ms']:.3f} ms over the "
              f"ordinary ticks, max {retimed['peer_push_max_ms']:.3f} ms in the push window: ratio "
              f"{retimed['peer_push_over_median']:.2f}")
        data.update({
            "peer": f"{daqp_label()} (row-normalised copy, cold start)",
            "daqp_version": peer_versions()["daqp"],
            "peer_max_over_median_iterations": w["it_ratio"],
            "peer_max_over_median_time": w["t_ratio"],
            "peer_median_iterations": w["median_it"], "peer_max_iterations": w["max_it"],
            "peer_max_iterations_push_window": w["window_max_it"],
            "peer_median_ms": w["median_ms"], "peer_max_ms": w["max_ms"],
            "peer_median_internal_ms": 1e3 * float(np.nanmedian(peer_solve)),
            "peer_failures": peer_fail,
            "peer_max_level2_residual": float(np.sqrt(np.nanmax(peer_f2))),
            "peer_retimed_median_ms": retimed["peer_median_ms"],
            "peer_retimed_push_max_ms": retimed["peer_push_max_ms"],
            "peer_retimed_push_over_median_time": retimed["peer_push_over_median"],
        })
        data["per_tick"].update({"peer_iterations": peer_it, "peer_ms": 1e3 * peer_wall})
    print(f"wrote {write_json(json_path(args), data)}")
    if not args.no_plot:
        out = Path(args.out)
        for p in (plot_push(out / "push_recovery.png", log, peer_it, peer_wall, paper_it,
                            paper_wall, contact_err, com_err, force, args, hum.name),
                  plot_levels(out / "push_recovery_levels.png", log, names,
                              f"push recovery on {hum.name}: NIPM per level")):
            if p is not None:
                print(f"wrote {p}")
    if paper_it_ratio is not None:
        print(f"max/median Newton iterations per tick (target <= 2): NIPM in the paper's "
              f"configuration {paper_it_ratio:.2f} ({'met' if paper_it_ratio <= 2.0 else 'NOT met'}); "
              f"the robot's NIPM {nipm_it_ratio:.2f} (time {nipm_t_ratio:.2f})")
    else:
        print(f"NIPM's max/median iterations per tick {nipm_it_ratio:.2f}: "
              + ("<= 2" if nipm_it_ratio <= 2.0 else "ABOVE the target of 2"))
    ok = finite and contact_err[:, 0].max() < CONTACT_TOLERANCE
    if not ok:
        print(failure_reason(hum, contact_err, finite, args))
    return 0 if ok else 1


CONTACT_TOLERANCE = 1e-3   # m: the feet and the left hand may move this much at most


def failure_reason(hum, contact_err: np.ndarray, finite: bool, args) -> str:
    """Why the run exits with status 1, in a sentence a reader can act on."""
    lost = np.flatnonzero(contact_err[:, 0] >= CONTACT_TOLERANCE)
    what = ("the solution became non-finite" if not finite else
            f"the feet and the left hand left their placement at tick {int(lost[0])} "
            f"(the push: ticks {args.push_tick}-{args.push_tick + args.push_ticks - 1}; worst "
            f"error {1e3 * contact_err[:, 0].max():.3g} mm, this script accepts "
            f"{1e3 * CONTACT_TOLERANCE:g} mm)")
    why = (f"level 1 (equations of motion, torque and joint limits, friction pyramids) comes "
           f"first, so when it cannot be met with the contacts held, the contacts of level 2 "
           f"give way and the feet slip")
    if hum.fallback:
        return (f"exit status 1: {what}. The push scenario is tuned for Talos (90 kg); "
                f"pinocchio's sample humanoid ({hum.robot.mass:.1f} kg, a synthetic model) cannot "
                f"take a {args.push_force:g} N push: {why}. Install example-robot-data "
                f"(pip install -e '.[robots]') to run it on Talos; --push-force 0 runs the "
                f"sample humanoid without the push.")
    return (f"exit status 1: {what}: {why}. Push less (--push-force) or for fewer ticks "
            f"(--push-ticks).")


RETIME_REPEAT = 5


def watcher_stats(iterations: np.ndarray, wall: np.ndarray, window: slice) -> dict:
    """Per-tick statistics of a solver that watched the run (NaN: tick not solved):
    medians and maxima of iterations and time (ms), their max/median ratios (the
    median counted as at least one iteration) and the push window's worst count."""
    it, t = iterations[np.isfinite(iterations)], wall[np.isfinite(wall)]
    return {"median_it": float(np.median(it)), "max_it": int(it.max()),
            "it_ratio": float(it.max() / max(np.median(it), 1.0)),
            "t_ratio": float(t.max() / np.median(t)),
            "window_max_it": int(np.nanmax(iterations[window])),
            "median_ms": 1e3 * float(np.median(t)), "max_ms": 1e3 * float(t.max())}


def retime(kept: dict, window: range, n: int, options: Options, with_peer: bool) -> dict:
    """Best-of-``RETIME_REPEAT`` solve times (ms) of kept HLSPs (with the warm start each
    had in the run): push window vs the other ticks."""
    def best(fn) -> float:
        return 1e3 * best_of(fn, RETIME_REPEAT)

    nipm = {k: best(lambda: solve(hl, options=options, n=n, warm_start=ws))
            for k, (hl, ws) in kept.items()}
    peer = {}
    if with_peer:
        for k, (hl, _) in kept.items():
            lvn = peers.row_normalised(hl, n)
            peer[k] = best(lambda: peers.daqp_hierarchical(lvn, n))
    out = {"n_ordinary": sum(k not in window for k in kept)}
    for name, times in (("nipm", nipm), ("peer", peer)):
        if not times:
            continue
        ordinary = [t for k, t in times.items() if k not in window] or list(times.values())
        push = [t for k, t in times.items() if k in window] or [np.nan]
        out[f"{name}_median_ms"] = float(np.median(ordinary))
        out[f"{name}_push_max_ms"] = float(np.max(push))
        out[f"{name}_push_over_median"] = float(np.max(push) / np.median(ordinary))
    return out


def plot_push(path: Path, log: TickLog, peer_it, peer_wall, paper_it, paper_wall, contact_err,
              com_err, force, args, robot: str) -> Path | None:
    """Paper Fig. 8: per tick, solve time and iterations of NIPM and the peer; the residuals."""
    plt = pyplot()
    if plt is None:
        return None
    c = SOLVER_COLORS
    t = np.arange(len(log.step))
    start = "cold" if args.cold or args.no_polish else "warm"
    fig, ax = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    ax[0].semilogy(t, 1e3 * np.asarray(log.step), lw=0.8, color=c["nipm_step"],
                   label="the robot's NIPM: step (evaluation + solve)")
    ax[0].semilogy(t, 1e3 * np.asarray(log.solve), lw=0.8, color=c["nipm"],
                   label=f"the robot's NIPM: solve ({start} start)")
    if np.isfinite(paper_wall).any():
        ax[0].semilogy(t, 1e3 * paper_wall, lw=0.8, color=c["paper"],
                       label="NIPM, paper's configuration (cold, no refinement)")
    if np.isfinite(peer_wall).any():
        ax[0].semilogy(t, 1e3 * peer_wall, lw=0.8, color=c["daqp"], label=daqp_label())
    ax[0].set_ylabel("solve time (ms)")
    legend_outside(ax[0])
    ax[1].plot(t, log.iterations, lw=0.8, color=c["nipm"],
               label=f"the robot's NIPM: Newton iterations ({start} start)")
    if np.isfinite(paper_it).any():
        ax[1].plot(t, paper_it, lw=0.8, color=c["paper"],
                   label="NIPM, paper's configuration: Newton iterations")
    if np.isfinite(peer_it).any():
        ax[1].plot(t, peer_it, lw=0.8, color=c["daqp"],
                   label=f"{daqp_label()}: active-set iterations")
    ax[1].set_ylabel("iterations per tick")
    legend_outside(ax[1])
    ax[2].semilogy(t, np.maximum(contact_err[:, 0], 1e-16), lw=0.8, color="#8c564b",
                   label="feet and left hand: position error")
    ax[2].semilogy(t, np.maximum(com_err, 1e-16), lw=0.8, color="#e377c2",
                   label="CoM: distance to its reference")
    ax[2].set_ylabel("error (m)")
    legend_outside(ax[2])
    ax[3].plot(t, force, lw=0.8, color="k", label="push on the torso, forward")
    ax[3].set_ylabel("push (N)")
    ax[3].set_xlabel("control tick")
    legend_outside(ax[3])
    for a in ax:
        a.grid(alpha=0.3)
        a.axvspan(args.push_tick, args.push_tick + args.push_ticks, color="0.5", alpha=0.15,
                  lw=0)
    ax[0].set_title(f"push recovery on {robot}: {args.push_force:g} N from behind at ticks "
                    f"{args.push_tick}-{args.push_tick + args.push_ticks - 1} (shaded)",
                    fontsize=9)
    fig.tight_layout()
    return save(fig, path, plt)


if __name__ == "__main__":
    sys.exit(main())
