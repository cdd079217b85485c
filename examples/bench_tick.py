"""Benchmark: a Franka Panda control tick, strict priorities (hlsp) against pink + DAQP (weights).

The Panda of example-robot-data with its fingers locked (7 joints, started at the SRDF's
``default`` posture) tracks a hand target on a circle (radius 0.15 m at 0.5 Hz in the y-z
plane, starting 0.15 m off the hand; a tick is 10 ms) with the same four tasks in both tools:

* joint position limits: hlsp level 1 (bounds); pink ``ConfigurationLimit`` (hard);
* a step bound of 0.05 rad per tick: hlsp's trust region (level 0; fixed radius, see below);
  pink ``VelocityLimit`` at 0.05 rad / dt;
* hand position (``panda_hand_tcp``, 3 rows): hlsp level 2; pink ``FrameTask``, position
  cost 1;
* hand orientation (3 rows, the start's rotation): hlsp level 3; the same ``FrameTask``,
  orientation cost 1;
* posture (7 rows, the ``default`` posture): hlsp level 4; pink ``PostureTask``, cost 1e-3.

hlsp runs the real-time controller (``prob.controller``, warm-started, compiled Jacobians
``codegen=True``) with a fixed radius, ``TrustRegion(radius=0.05, min_radius=0.05,
max_radius=0.05)``, the counterpart of pink's velocity limit; pink runs its documented loop
(``configuration.update``, ``solve_ik(..., solver="daqp")``, ``configuration.integrate``).
Two more rows, for the record: ``pink-cfg``, pink with the configuration limit only (no step
bound), and ``hlsp-adapt``, ``prob.controller(trust_radius=0.05)`` with the default radius
rule: watch its tracking error (a ratio test that compares residuals across a change of the
target parameter shrinks the radius to its 1e-8 floor within the first second, and the hand
stops following; issue 13, item 3).

The tools alternate tick by tick on the same trajectory of targets in one process (so that
load from other processes hits them alike), with one BLAS thread (``OPENBLAS_NUM_THREADS=1``
before numpy is imported, and :func:`solver.single_blas_thread` around the loop); the whole
trajectory runs ``--rounds`` times from the start.

Prints, per tool: median, p90 and max wall time per tick, the median thread CPU time
(``time.thread_time``: blind to preemption by other processes), the ratio to pink of the
same run, and the hand's tracking error (position error to the tick's target after the
tick, orientation error to the start's rotation; by pinocchio, after the first second, which
both spend converging from 0.15 m off). Then splits the hlsp tick into

* linearise (``ctrl.last.eval_time``: CasADi evaluation cut into packed levels,
  ``solver.packed.PackedLevels``, with their objectives at ``dx = 0``),
* solve (``ctrl.last.solve_time``: one compiled call, ``solver.core.solve_packed_tick``:
  the trust-region level, the solve and the objectives at the step),
* glue (the rest of ``ctrl.step``: radius rule, ``StepInfo``, retraction, BLAS thread
  limit),

and times the pieces of each once more on recorded ticks (``replay``), so that a port knows
where the time goes. Writes JSON and a PNG (per-tick times, hlsp's parts, tracking error).

    python examples/bench_tick.py [--ticks 600] [--warmup 20] [--rounds 3] [--replay 20]
        [--no-codegen] [--no-pink-cfg] [--no-hlsp-adapt]
        [--json out/bench_tick.json] [--out out] [--no-plot]

Needs example-robot-data (``pip install -e ".[robots]"``) and pink (``pip install -e
".[bench]"``); without either the script says so and exits with status 0.
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # before numpy is imported: pink has no limit of its own

import importlib.util  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from common import (SOLVER_COLORS, legend_outside, parser, pyplot, save,  # noqa: E402
                    version, write_outputs)

HAND = "panda_hand_tcp"
DT = 0.01                 # s per tick
RADIUS = 0.05             # rad: the largest joint step per tick, both tools
CIRCLE = 0.15             # m
FREQ = 0.5                # Hz
SETTLE = 1.0              # s: tracking errors are taken after this
POSITION_COST = 1.0       # pink's weights (cost / m, cost / rad, cost / rad)
ORIENTATION_COST = 1.0
POSTURE_COST = 1e-3
LABELS = {"hlsp": "hlsp controller (strict levels)",
          "pink": "pink + DAQP (weights, step bound)",
          "pink-cfg": "pink + DAQP (weights, config limit only)",
          "hlsp-adapt": "hlsp controller, default radius rule"}
COLORS = {"hlsp": SOLVER_COLORS["nipm"], "pink": SOLVER_COLORS["daqp"], "pink-cfg": "#ff9896",
          "hlsp-adapt": SOLVER_COLORS["nipm_step"]}


def targets(ticks: int, p0: np.ndarray) -> np.ndarray:
    """The hand target of every tick: a circle in the y-z plane, starting 0.15 m off ``p0``."""
    t = DT * np.arange(ticks)
    w = 2 * np.pi * FREQ
    return p0 + CIRCLE * np.stack([np.zeros_like(t), np.cos(w * t), np.sin(w * t)], axis=1)


# ---------------------------------------------------------------------- the two tools
def build_hlsp(robot, q_ready: np.ndarray, rotation: np.ndarray, codegen: bool):
    """limits > hand position > hand orientation > posture, the target a parameter."""
    import hlsp_model as hm
    from hlsp_model.robot import (frame_orientation_task, frame_position_task,
                                  joint_position_limits, posture_task)

    h = hm.Hierarchy()
    q = h.variable("q", robot.nq)
    target = h.parameter("target", 3)
    h.add_level(joint_position_limits(robot, q), name="joint limits")
    h.add_level(frame_position_task(robot, q, HAND, target), name="hand position")
    h.add_level(frame_orientation_task(robot, q, HAND, rotation), name="hand orientation")
    h.add_level(posture_task(robot, q, q_ready), name="posture")
    return h.compile(codegen=codegen)


class HlspTool:
    """``prob.controller`` ticks; records the parts of every tick."""

    def __init__(self, prob, q0: np.ndarray, adapt: bool = False):
        import hlsp_model as hm

        self.prob, self.q0 = prob, q0
        if adapt:   # the default rule: shrinks after poor ratios, regrows up to RADIUS
            self.ctrl = prob.controller(trust_radius=RADIUS)
        else:       # a fixed step bound, as pink's VelocityLimit
            self.ctrl = prob.controller(trust_region=hm.TrustRegion(
                radius=RADIUS, min_radius=RADIUS, max_radius=RADIUS))
        self.reset()

    def reset(self) -> None:
        self.ctrl.reset()
        self.q = self.q0.copy()

    def tick(self, target: np.ndarray) -> dict:
        params = {"target": target}
        c0 = time.thread_time()
        t0 = time.perf_counter()
        self.q = self.ctrl.step(self.q, params)
        wall = time.perf_counter() - t0
        cpu = time.thread_time() - c0
        last = self.ctrl.last
        return {"wall": wall, "cpu": cpu, "linearise": last.eval_time, "solve": last.solve_time,
                "glue": wall - last.eval_time - last.solve_time,
                "iterations": last.hlsp_iterations}


class PinkTool:
    """pink's documented differential-IK loop with DAQP."""

    def __init__(self, model, q0: np.ndarray, rotation: np.ndarray, step_bound: bool):
        import pink
        import pinocchio as pin
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask, PostureTask

        self.pin, self.pink = pin, pink
        self.model, self.q0, self.rotation = model, q0, rotation
        self.configuration = pink.Configuration(model, model.createData(), q0)
        self.frame_task = FrameTask(HAND, position_cost=POSITION_COST,
                                    orientation_cost=ORIENTATION_COST)
        self.posture_task = PostureTask(cost=POSTURE_COST)
        self.posture_task.set_target(q0)
        self.tasks = [self.frame_task, self.posture_task]
        self.limits = [ConfigurationLimit(model)]
        if step_bound:
            self.limits.append(VelocityLimit(model, np.full(model.nv, RADIUS / DT)))
        self.reset()

    def reset(self) -> None:
        self.q = self.q0.copy()

    def tick(self, target: np.ndarray) -> dict:
        pin, cfg = self.pin, self.configuration
        c0 = time.thread_time()
        t0 = time.perf_counter()
        self.frame_task.set_target(pin.SE3(self.rotation, target))
        cfg.update(self.q)                                  # FK + joint Jacobians
        t1 = time.perf_counter()
        v = self.pink.solve_ik(cfg, self.tasks, DT, solver="daqp", limits=self.limits)
        t2 = time.perf_counter()
        self.q = cfg.integrate(v, DT)
        wall = time.perf_counter() - t0
        cpu = time.thread_time() - c0
        return {"wall": wall, "cpu": cpu, "linearise": t1 - t0, "solve": t2 - t1,
                "glue": wall - (t2 - t0), "iterations": 0}


# ---------------------------------------------------------------------- measuring
def hand_errors(model, data, q: np.ndarray, target: np.ndarray, rotation: np.ndarray, fid: int):
    """Position error (m) to ``target`` and orientation error (deg) to ``rotation``
    (pinocchio's forward kinematics)."""
    import pinocchio as pin

    pin.framesForwardKinematics(model, data, q)
    pose = data.oMf[fid]
    angle = np.linalg.norm(pin.log3(rotation.T @ pose.rotation))
    return float(np.linalg.norm(pose.translation - target)), float(np.degrees(angle))


def percentile(values, p: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=float), p))


def time_median(fn, repeat: int = 5) -> float:
    """Median seconds of ``fn()`` over ``repeat`` calls (after one untimed call)."""
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def replay(prob, samples: list) -> dict:
    """Median time of each piece of the hlsp tick, on recorded ``(u, target, radius, guess)``
    ticks (``guess``: the warm start the tick used; the radius is the one before adaptation).
    The tick keeps the linearisation packed (``solver.packed``); the list-of-``Level``
    pieces are timed too, for comparison."""
    from solver import solve
    from solver.core import solve_packed_tick
    from solver.packed import solve_packed_levels
    from solver.sequential import with_trust_region
    from solver.threads import blas_thread_limit

    pieces: dict[str, list[float]] = {k: [] for k in (
        "casadi_eval", "linearize_packed", "linearize", "objectives_at_zero", "tick_solve",
        "trust_region_level", "hlsp_solve_warm_packed", "hlsp_solve_warm", "hlsp_solve_cold",
        "objectives_at_step", "retract", "thread_limit")}
    dx = np.zeros(prob.nx)
    for u, target, radius, guess in samples:
        params = {"target": target}
        packed = prob.linearize_packed(u, params)
        with_tr = packed.with_trust_region(radius)
        levels = list(with_tr)
        pieces["casadi_eval"].append(time_median(lambda: prob.evaluate(u, params)))
        pieces["linearize_packed"].append(time_median(lambda: prob.linearize_packed(u, params)))
        pieces["linearize"].append(time_median(lambda: prob.linearize(u, params)))
        pieces["objectives_at_zero"].append(time_median(packed.objectives_at_zero))
        pieces["tick_solve"].append(
            time_median(lambda: solve_packed_tick(packed, radius, warm_start=guess)))
        pieces["trust_region_level"].append(time_median(lambda: packed.with_trust_region(radius)))
        pieces["hlsp_solve_warm_packed"].append(
            time_median(lambda: solve_packed_levels(with_tr, warm_start=guess)))
        pieces["hlsp_solve_warm"].append(
            time_median(lambda: solve(levels, n=prob.nx, warm_start=guess)))
        pieces["hlsp_solve_cold"].append(time_median(lambda: solve(levels, n=prob.nx)))
        pieces["objectives_at_step"].append(time_median(lambda: packed.objectives_at(dx)))
        pieces["retract"].append(time_median(lambda: prob.integrate(u, dx)))

        def limit():
            with blas_thread_limit():
                pass
        pieces["thread_limit"].append(time_median(limit))
    return {k: 1e3 * statistics.median(v) for k, v in pieces.items()}


def profile_solve(prob, samples: list, repeat: int = 5) -> dict:
    """Share of ``solver.solve``'s time spent in each module (own time, cProfile)."""
    import cProfile
    import pstats

    from solver import solve
    from solver.sequential import with_trust_region

    problems = [(with_trust_region(prob.linearize(u, {"target": t}), prob.nx, radius), guess)
                for u, t, radius, guess in samples]
    profiler = cProfile.Profile()
    profiler.enable()
    for _ in range(repeat):
        for levels, guess in problems:
            solve(levels, n=prob.nx, warm_start=guess)
    profiler.disable()
    shares: dict[str, float] = {}
    for (filename, _line, _name), (_cc, _nc, tottime, _ct, _callers) in \
            pstats.Stats(profiler).stats.items():
        path = Path(filename)
        if path.parent.name == "solver":
            key = f"solver/{path.name}"
        elif "numpy" in path.parts:
            key = "numpy (Python)"
        elif "scipy" in path.parts:
            key = "scipy (Python)"
        elif filename == "~":
            key = "C functions (numpy, LAPACK, builtins)"
        else:
            key = "other"
        shares[key] = shares.get(key, 0.0) + tottime
    total = sum(shares.values()) or 1.0
    return {k: v / total for k, v in sorted(shares.items(), key=lambda kv: -kv[1])}


def run_round(tools: dict, goal: np.ndarray, args, r: int, rows: dict, errors: dict,
              samples: list, error_args) -> None:
    """One pass over the trajectory from the start, the tools alternating tick by tick."""
    names = list(tools)
    for tool in tools.values():
        tool.reset()
    for name in names:
        rows[name].append([])
    for k in range(len(goal)):
        timed = k >= args.warmup
        for name in (names if (k + r) % 2 == 0 else names[::-1]):
            tool = tools[name]
            if name == "hlsp" and r == 0 and timed and len(samples) < args.replay \
                    and (k - args.warmup) % 25 == 0:
                last = tool.ctrl.last
                samples.append((tool.q.copy(), goal[k].copy(), tool.ctrl.radius,
                                last.hlsp.warm_start if last is not None else None))
            rec = tool.tick(goal[k])
            if not timed:
                continue
            rows[name][r].append(rec)
            if r == 0:
                model, data, q, rotation, fid = error_args(tool.q)
                errors[name].append(hand_errors(model, data, q, goal[k], rotation, fid))


def summarise(rows: list[dict], errors: list[tuple[float, float]], settle: int) -> dict:
    wall = [r["wall"] for r in rows]
    out = {"median_tick_ms": 1e3 * statistics.median(wall),
           "p90_tick_ms": 1e3 * percentile(wall, 90),
           "max_tick_ms": 1e3 * max(wall),
           "median_tick_cpu_ms": 1e3 * statistics.median(r["cpu"] for r in rows),
           "median_iterations": statistics.median(r["iterations"] for r in rows),
           "max_iterations": max(r["iterations"] for r in rows)}
    for part in ("linearise", "solve", "glue"):
        out[f"median_{part}_ms"] = 1e3 * statistics.median(r[part] for r in rows)
    pos = [e[0] for e in errors[settle:]]
    ang = [e[1] for e in errors[settle:]]
    out.update({"median_position_error_mm": 1e3 * statistics.median(pos),
                "p90_position_error_mm": 1e3 * percentile(pos, 90),
                "max_position_error_mm": 1e3 * max(pos),
                "median_orientation_error_deg": statistics.median(ang),
                "max_orientation_error_deg": max(ang)})
    return out


def main(argv=None) -> None:
    ap = parser(__doc__, "bench_tick", plot_help="save no figure (per-tick times, parts, errors)")
    ap.add_argument("--ticks", type=int, default=600,
                    help="timed ticks per round (default 600: 6 s, three circles)")
    ap.add_argument("--warmup", type=int, default=20,
                    help="untimed ticks before the timed ones, every round (default 20)")
    ap.add_argument("--rounds", type=int, default=3,
                    help="runs of the whole trajectory (default 3)")
    ap.add_argument("--replay", type=int, default=20,
                    help="recorded ticks on which hlsp's pieces are timed again (default 20)")
    ap.add_argument("--no-codegen", action="store_true",
                    help="CasADi's SX virtual machine instead of compiled C")
    ap.add_argument("--no-pink-cfg", action="store_true",
                    help="leave out pink with the configuration limit only")
    ap.add_argument("--no-hlsp-adapt", action="store_true",
                    help="leave out hlsp with the default radius rule (trust_radius=0.05)")
    args = ap.parse_args(argv)

    from hlsp_model.robot import RobotModelNotFoundError
    if importlib.util.find_spec("pink") is None:
        print("pink is not installed (pip install -e '.[bench]'): nothing measured")
        return
    from panda_converge import load_panda
    try:
        robot, q_ready = load_panda()
    except RobotModelNotFoundError as exc:
        print(f"example-robot-data is not installed (pip install -e '.[robots]'), "
              f"nothing measured: {exc}")
        return
    import pinocchio as pin

    from solver import single_blas_thread

    model = robot.model
    data = model.createData()
    fid = model.getFrameId(HAND)
    pin.framesForwardKinematics(model, data, q_ready)
    rotation = np.array(data.oMf[fid].rotation)
    p0 = np.array(data.oMf[fid].translation)

    t0 = time.perf_counter()
    prob = build_hlsp(robot, q_ready, rotation, codegen=not args.no_codegen)
    compile_s = time.perf_counter() - t0
    tools = {"hlsp": HlspTool(prob, q_ready), "pink": PinkTool(model, q_ready, rotation, True)}
    if not args.no_pink_cfg:
        tools["pink-cfg"] = PinkTool(model, q_ready, rotation, False)
    if not args.no_hlsp_adapt:
        tools["hlsp-adapt"] = HlspTool(prob, q_ready, adapt=True)
    names = list(tools)

    goal = targets(args.warmup + args.ticks, p0)
    settle = max(0, int(round(SETTLE / DT)) - args.warmup)
    rows = {k: [] for k in names}            # per round, the records of the timed ticks
    errors = {k: [] for k in names}          # round 1: (position m, orientation deg) per tick
    samples: list = []                       # round 1: hlsp's inputs of some ticks, for replay
    with single_blas_thread():
        for r in range(args.rounds):
            run_round(tools, goal, args, r, rows, errors, samples,
                      lambda q: (model, data, q, rotation, fid))
            print(f"round {r + 1}/{args.rounds}: median tick " + ", ".join(
                f"{k} {1e3 * statistics.median(x['wall'] for x in rows[k][r]):.3f} ms"
                for k in names), flush=True)
        pieces = replay(prob, samples) if samples else {}
        modules = profile_solve(prob, samples) if samples else {}

    summary = {k: summarise([x for run in rows[k] for x in run], errors[k], settle)
               for k in names}
    per_round = {k: [1e3 * statistics.median(x["wall"] for x in run) for run in rows[k]]
                 for k in names}
    ref = summary["pink"]
    for k in names:
        s = summary[k]
        s["median_tick_ms_per_round"] = per_round[k]
        s["ratio_to_pink"] = {   # this tool's time / pink's, same run
            "median": s["median_tick_ms"] / ref["median_tick_ms"],
            "p90": s["p90_tick_ms"] / ref["p90_tick_ms"],
            "max": s["max_tick_ms"] / ref["max_tick_ms"],
            "median_cpu": s["median_tick_cpu_ms"] / ref["median_tick_cpu_ms"],
            "per_round": [a / b for a, b in zip(per_round[k], per_round["pink"])]}

    print(f"\nFranka Panda (7 joints), {args.ticks} ticks x {args.rounds} rounds, tools "
          f"alternating tick by tick, one BLAS thread, hlsp backend {prob.backend}, "
          f"{os.cpu_count()} cores")
    hdr = (f"{'tool':42s} {'median ms':>9s} {'p90 ms':>7s} {'max ms':>7s} {'CPU ms':>7s} "
           f"{'/ pink':>6s} {'pos err mm':>16s} {'ori err deg':>13s}")
    print(hdr)
    print("-" * len(hdr))
    for k in names:
        s = summary[k]
        print(f"{LABELS[k]:42s} {s['median_tick_ms']:9.3f} {s['p90_tick_ms']:7.3f} "
              f"{s['max_tick_ms']:7.3f} {s['median_tick_cpu_ms']:7.3f} "
              f"{s['ratio_to_pink']['median']:6.2f} "
              f"{s['median_position_error_mm']:7.3f} / {s['max_position_error_mm']:6.3f} "
              f"{s['median_orientation_error_deg']:5.3f} / {s['max_orientation_error_deg']:5.3f}")
    pk = summary["hlsp"]["ratio_to_pink"]
    print(f"hlsp / pink: median {pk['median']:.2f}, p90 {pk['p90']:.2f}, max {pk['max']:.2f}, "
          f"CPU {pk['median_cpu']:.2f}; per round " + ", ".join(f"{x:.2f}" for x in pk["per_round"])
          + "  (issue 11 goal <= 1.0, stretch 0.5)")
    print(f"errors: median / max after the first {SETTLE:g} s (position to the tick's target, "
          f"orientation to the start's rotation)")

    h = summary["hlsp"]
    print(f"\nwhere the hlsp tick goes (median ms; {h['median_iterations']:g} Newton "
          f"iterations per tick, max {h['max_iterations']})")
    tick = h["median_tick_ms"]
    for part, what in (("linearise", "eval_time: CasADi + packed levels"),
                       ("solve", "solve_time: trust region, solve and prediction"),
                       ("glue", "the rest of ctrl.step")):
        ms = h[f"median_{part}_ms"]
        print(f"  {part:10s} {ms:7.3f}  {100 * ms / tick:4.0f} %   ({what})")
    pieces_text = {
        "casadi_eval": "linearise: prob.evaluate (CasADi buffer call)",
        "linearize_packed": "linearise: prob.linearize_packed (as in the tick)",
        "linearize": "  (prob.linearize: evaluate + Level objects)",
        "objectives_at_zero": "linearise: objectives at dx = 0 (kept from the packing)",
        "tick_solve": "solve: solve_packed_tick (as in the tick: one call)",
        "trust_region_level": "  (PackedLevels.with_trust_region: level 0)",
        "hlsp_solve_warm_packed": "  (solve_packed_levels warm, on those levels)",
        "hlsp_solve_warm": "  (solver.solve warm-started, on Level objects)",
        "hlsp_solve_cold": "  (solver.solve cold, no warm start)",
        "objectives_at_step": "  (objectives at the step: the prediction)",
        "retract": "glue: prob.integrate (retraction)",
        "thread_limit": "glue: BLAS thread limit enter + exit"}
    if pieces:
        print(f"  replayed pieces (median ms on {len(samples)} recorded ticks):")
        for key, text in pieces_text.items():
            print(f"    {text:55s} {pieces[key]:7.3f}")
    if modules:
        print("  solver.solve (warm-started, as in the tick) by module, share of its own time "
              "(cProfile: inflates Python calls; shares only):")
        print("    " + ", ".join(f"{m} {100 * v:.0f} %" for m, v in modules.items() if v >= 0.005))
    p = summary["pink"]
    print(f"  pink for comparison: update (FK + Jacobians) {p['median_linearise_ms']:.3f}, "
          f"solve_ik (QP build + DAQP) {p['median_solve_ms']:.3f}, integrate + targets "
          f"{p['median_glue_ms']:.3f}")

    result = {"script": "bench_tick", "robot": "panda", "nv": model.nv,
              "levels": ["joint limits", "hand position", "hand orientation", "posture"],
              "ticks": args.ticks, "warmup": args.warmup, "rounds": args.rounds, "dt_s": DT,
              "trust_radius": RADIUS, "pink_weights": {"position": POSITION_COST,
                                                       "orientation": ORIENTATION_COST,
                                                       "posture": POSTURE_COST},
              "backend": prob.backend, "compile_s": compile_s, "cpu_count": os.cpu_count(),
              "python": platform.python_version(), "pink_version": version("pin-pink"),
              "tools": summary, "hlsp_pieces_ms": pieces, "hlsp_solve_profile_shares": modules,
              "ratio_hlsp_to_pink": pk["median"], "ratio_hlsp_to_pink_cpu": pk["median_cpu"],
              "ratio_hlsp_to_pink_per_round": pk["per_round"],
              "median_step_ms": h["median_tick_ms"], "max_step_ms": h["max_tick_ms"],
              "median_eval_ms": h["median_linearise_ms"], "median_solve_ms": h["median_solve_ms"],
              "median_iterations": h["median_iterations"], "max_iterations": h["max_iterations"]}
    first = {k: [x["wall"] for x in rows[k][0]] for k in names}
    write_outputs(args, result, "bench_tick.png", plot, first, errors, summary, names)


def plot(path: Path, first: dict, errors: dict, summary: dict, names: list):
    """Per-tick times (round 1), the parts of a median tick, and the hand's position error."""
    plt = pyplot()
    if plt is None:
        return None
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8),
                             gridspec_kw={"width_ratios": [3, 1.6, 3], "wspace": 0.35})
    ax = axes[0]
    for k in names[::-1]:   # hlsp drawn last, on top
        ax.plot(np.asarray(first[k]) * 1e3, lw=0.7, color=COLORS[k], label=LABELS[k])
    ax.set_yscale("log")
    ax.set_xlabel("timed tick (round 1)")
    ax.set_ylabel("wall time per tick (ms)")
    ax.set_title("tick time")
    ax = axes[1]
    parts = ("linearise", "solve", "glue")
    shades = ("#ff7f0e", "#1f77b4", "#7f7f7f")
    for i, k in enumerate(names):
        bottom = 0.0
        for part, colour in zip(parts, shades):
            val = summary[k][f"median_{part}_ms"]
            ax.bar(i, val, bottom=bottom, color=colour, label=part if i == 0 else None)
            bottom += val
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, fontsize=8, rotation=30, ha="right")
    ax.set_ylabel("median ms per tick")
    ax.set_title("parts of a tick")
    ax.legend(fontsize=7, frameon=False, loc="upper right")
    ax.set_ylim(0, 1.25 * max(summary[k]["median_tick_ms"] for k in names))
    ax = axes[2]
    for k in names:
        ax.plot(np.asarray([e[0] for e in errors[k]]) * 1e3, lw=0.8, color=COLORS[k],
                label=LABELS[k])
    ax.set_yscale("log")
    ax.set_xlabel("timed tick (round 1)")
    ax.set_ylabel("hand position error (mm)")
    ax.set_title("tracking error")
    legend_outside(ax)
    return save(fig, path, plt)


if __name__ == "__main__":
    main()
