"""Benchmark: a Franka Panda control tick with the library's BLAS thread limit.

The Panda (example-robot-data, fingers locked: 7 joints) tracks a hand target on a
circle with the hierarchy

1. joint position limits,
2. hand position (``panda_hand_tcp``, 3 rows),
3. hand orientation (3 rows),
4. posture (7 rows),

through ``prob.controller(trust_radius=0.05)`` with compiled Jacobians
(``codegen=True``); then, in the same process, ``solver.solve`` on the eight
38-variable cases ``tests/data/c_mixnp_n38_*`` (sizes where OpenBLAS does start
threads). Each configuration runs in its own subprocess, so that its
environment applies before numpy is imported:

* ``library``: the default threading (no ``OPENBLAS_NUM_THREADS``); the library
  limits BLAS to one thread inside ``ctrl.step`` and restores it after;
* ``env``: ``OPENBLAS_NUM_THREADS=1`` set before numpy is imported (the best case);
* ``keep``: the default threading with ``HLSP_BLAS_THREADS=keep``, i.e. the
  library's limit switched off (what users got before it).

The configurations run in turn, ``--rounds`` times (the machine is shared and
noisy); the table gives the median tick time over all rounds and the best
round's median, and the ratios of each to ``env``, and the median CPU time of
the calling thread per tick (``time.thread_time``: blind to preemption by other
processes, which makes the wall times bimodal on a loaded machine). Goal:
``library / env`` within 1.25.

Usage::

    python examples/bench_threads.py [--ticks 300] [--rounds 6] [--case-repeats 5]
                                     [--no-codegen] [--json PATH] [--out DIR] [--no-plot]

Needs example-robot-data (``pip install -e ".[robots]"``); without it the script says so
and exits with status 0.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

from common import json_path, legend_outside, parser, pyplot, save, write_json  # noqa: E402

MODES = {
    "library": {"HLSP_BLAS_THREADS": None},
    "env": {"OPENBLAS_NUM_THREADS": "1", "HLSP_BLAS_THREADS": None},
    "keep": {"HLSP_BLAS_THREADS": "keep"},
}
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
               "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
FINGERS = ("panda_finger_joint1", "panda_finger_joint2")
READY = [0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398]
HAND = "panda_hand_tcp"
DT = 0.01


# ---------------------------------------------------------------------- worker
def build_panda(codegen: bool):
    """The Panda hierarchy (limits > hand position > hand orientation > posture)."""
    import casadi as ca
    import numpy as np
    import pinocchio as pin

    import hlsp_model as hm
    from hlsp_model.robot import (Robot, example_robot_data_path, frame_orientation_task,
                                  frame_position_task, joint_position_limits, posture_task)

    urdf = example_robot_data_path(Path("panda_description") / "urdf" / "panda.urdf")
    full = pin.buildModelFromUrdf(str(urdf))
    locked = [full.getJointId(name) for name in FINGERS]
    model = pin.buildReducedModel(full, locked, pin.neutral(full))
    robot = Robot(model)
    q_ready = np.array(READY)

    data = model.createData()
    pin.framesForwardKinematics(model, data, q_ready)
    hand = data.oMf[model.getFrameId(HAND)]

    h = hm.Hierarchy()
    q = h.variable("q", robot.nq)
    target = h.parameter("target", 3)
    h.add_level(joint_position_limits(robot, q), name="joint limits")
    h.add_level(frame_position_task(robot, q, HAND, target), name="hand position")
    h.add_level(frame_orientation_task(robot, q, HAND, ca.DM(hand.rotation)),
                name="hand orientation")
    h.add_level(posture_task(robot, q, q_ready), name="posture")
    t0 = time.perf_counter()
    prob = h.compile(codegen=codegen)
    return prob, q_ready, np.array(hand.translation), time.perf_counter() - t0


def worker(args: argparse.Namespace) -> None:
    """Run the ticks in this process and write their times as JSON."""
    import numpy as np  # after the environment is set by the parent
    import scipy.linalg  # noqa: F401  (scipy's own BLAS loaded, as in the solver)
    from threadpoolctl import threadpool_info

    import solver

    prob, q, p0, t_compile = build_panda(codegen=not args.no_codegen)
    ctrl = prob.controller(trust_radius=0.05)
    threads_outside = [lib["num_threads"] for lib in threadpool_info()
                       if lib["user_api"] == "blas"]
    ticks, cpu, solve_t, eval_t, iters = [], [], [], [], []
    n = args.warmup + args.ticks
    for k in range(n):
        t = k * DT
        # a circle of radius 0.15 m at 0.5 Hz in the y-z plane, starting 0.15 m off
        target = p0 + 0.15 * np.array([0.0, np.cos(np.pi * t), np.sin(np.pi * t)])
        c0 = time.thread_time()
        t0 = time.perf_counter()
        q = ctrl.step(q, {"target": target})
        dt = time.perf_counter() - t0
        dc = time.thread_time() - c0
        if k >= args.warmup:
            ticks.append(dt)
            cpu.append(dc)
            solve_t.append(ctrl.last.solve_time)
            eval_t.append(ctrl.last.eval_time)
            iters.append(ctrl.last.hlsp_iterations)
    cases_s = []
    case_files = sorted((ROOT / "tests" / "data").glob("c_mixnp_n38_*.hlsp.txt"))
    if case_files and args.case_repeats > 0:
        from solver.io import read_case
        problems = [read_case(path).levels for path in case_files]
        for problem in problems:  # warm-up
            solver.solve(problem)
        for _ in range(args.case_repeats):
            t0 = time.perf_counter()
            for problem in problems:
                solver.solve(problem)
            cases_s.append((time.perf_counter() - t0) / len(problems))
    threads_after = [lib["num_threads"] for lib in threadpool_info()
                     if lib["user_api"] == "blas"]
    out = {"tick_s": ticks, "tick_cpu_s": cpu, "solve_s": solve_t, "case_solve_s": cases_s, "eval_s": eval_t, "iterations": iters,
           "blas_threads_outside": threads_outside, "blas_threads_after": threads_after,
           "library_setting": solver.get_blas_threads(), "backend": prob.backend,
           "compile_s": t_compile,
           "final_level_residuals": [float(f) for f in np.sqrt(ctrl.last.f)]}
    Path(args.worker_json).write_text(json.dumps(out))


# ---------------------------------------------------------------------- parent
def run_mode(mode: str, args: argparse.Namespace, tmp: Path, index: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    for key, value in MODES[mode].items():
        env.pop(key, None)
        if value is not None:
            env[key] = value
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    path = tmp / f"{mode}-{index}.json"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", mode,
           "--worker-json", str(path), "--ticks", str(args.ticks), "--warmup", str(args.warmup),
           "--case-repeats", str(args.case_repeats)]
    if args.no_codegen:
        cmd.append("--no-codegen")
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{mode} run failed:\n{proc.stdout}\n{proc.stderr}")
    return json.loads(path.read_text())


def ms(values) -> float:
    return 1e3 * statistics.median(values)


def main(argv=None) -> None:
    ap = parser(__doc__, "bench_threads", plot_help="save no figure (per-tick times)")
    ap.add_argument("--ticks", type=int, default=300, help="timed ticks per run (default 300)")
    ap.add_argument("--warmup", type=int, default=30, help="untimed ticks first (default 30)")
    ap.add_argument("--rounds", type=int, default=6, help="runs of every configuration (default 6)")
    ap.add_argument("--case-repeats", type=int, default=5,
                    help="solves of each 38-variable case per run (default 5; 0: none)")
    ap.add_argument("--modes", default="library,env,keep",
                    help="configurations, comma-separated (default library,env,keep)")
    ap.add_argument("--no-codegen", action="store_true",
                    help="CasADi's SX virtual machine instead of compiled C")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--worker-json", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(args)
        return
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise SystemExit(f"unknown mode(s) {unknown}; choose from {', '.join(MODES)}")

    from hlsp_model.robot import RobotModelNotFoundError, example_robot_data_path
    try:
        example_robot_data_path(Path("panda_description") / "urdf" / "panda.urdf")
    except RobotModelNotFoundError as exc:
        print(f"no Panda, nothing measured: {exc}")
        return

    runs: dict[str, list[dict]] = {m: [] for m in modes}
    with tempfile.TemporaryDirectory() as tmp:
        if not args.no_codegen:  # compile once, so that no run pays the C compile
            run_mode(modes[0], argparse.Namespace(**{**vars(args), "ticks": 1, "warmup": 0,
                                                     "case_repeats": 0}),
                     Path(tmp), -1)
        for r in range(args.rounds):
            for m in modes:
                runs[m].append(run_mode(m, args, Path(tmp), r))
                print(f"round {r + 1}/{args.rounds} {m:8s} median tick "
                      f"{ms(runs[m][-1]['tick_s']):.3f} ms", flush=True)

    summary: dict[str, dict] = {}
    for m in modes:
        ticks = [t for run in runs[m] for t in run["tick_s"]]
        summary[m] = {
            "median_tick_ms": ms(ticks),
            "p90_tick_ms": 1e3 * sorted(ticks)[int(0.9 * (len(ticks) - 1))],
            "max_tick_ms": 1e3 * max(ticks),
            "median_solve_ms": ms([t for run in runs[m] for t in run["solve_s"]]),
            "median_tick_cpu_ms": ms([t for run in runs[m] for t in run["tick_cpu_s"]]),
            "median_case_solve_ms": (ms([t for run in runs[m] for t in run["case_solve_s"]])
                                     if runs[m][0]["case_solve_s"] else None),
            "median_eval_ms": ms([t for run in runs[m] for t in run["eval_s"]]),
            "median_tick_ms_per_round": [ms(run["tick_s"]) for run in runs[m]],
            "best_round_median_tick_ms": min(ms(run["tick_s"]) for run in runs[m]),
            "median_iterations": statistics.median(i for run in runs[m] for i in run["iterations"]),
            "blas_threads_outside": runs[m][0]["blas_threads_outside"],
            "blas_threads_after": runs[m][-1]["blas_threads_after"],
            "library_setting": runs[m][0]["library_setting"],
        }
    ref = summary.get("env")
    print(f"\nFranka Panda, 4 levels, {args.ticks} ticks x {args.rounds} rounds, "
          f"backend {runs[modes[0]][0]['backend']}, {os.cpu_count()} cores")
    print(f"{'configuration':42s} {'BLAS threads':>12s} {'median ms':>10s} {'p90 ms':>8s} "
          f"{'solve ms':>9s} {'/ env':>7s} {'best round ms':>14s} {'/ env':>7s} {'CPU ms':>7s}")
    labels = {"library": "default threading, library limit",
              "env": "OPENBLAS_NUM_THREADS=1",
              "keep": "default threading, HLSP_BLAS_THREADS=keep"}
    for m in modes:
        s = summary[m]
        ratio = s["median_tick_ms"] / ref["median_tick_ms"] if ref else float("nan")
        best = (s["best_round_median_tick_ms"] / ref["best_round_median_tick_ms"]
                if ref else float("nan"))
        s["ratio_to_env"] = ratio
        s["best_round_ratio_to_env"] = best
        s["cpu_ratio_to_env"] = (s["median_tick_cpu_ms"] / ref["median_tick_cpu_ms"]
                                 if ref else float("nan"))
        print(f"{labels[m]:42s} {str(s['blas_threads_outside']):>12s} {s['median_tick_ms']:10.3f} "
              f"{s['p90_tick_ms']:8.3f} {s['median_solve_ms']:9.3f} {ratio:7.2f} "
              f"{s['best_round_median_tick_ms']:14.3f} {best:7.2f} {s['median_tick_cpu_ms']:7.3f}")
    if all(summary[m]["median_case_solve_ms"] for m in modes):
        print("\nsolver.solve on the 38-variable cases tests/data/c_mixnp_n38_* "
              "(median ms per solve)")
        for m in modes:
            s = summary[m]
            ratio = (s["median_case_solve_ms"] / ref["median_case_solve_ms"] if ref
                     else float("nan"))
            s["case_ratio_to_env"] = ratio
            print(f"{labels[m]:42s} {s['median_case_solve_ms']:10.3f} {ratio:7.2f}")
    result = {"script": "bench_threads", "robot": "panda", "nv": 7,
              "levels": ["joint limits", "hand position", "hand orientation", "posture"],
              "ticks": args.ticks, "rounds": args.rounds, "trust_radius": 0.05,
              "backend": runs[modes[0]][0]["backend"], "cpu_count": os.cpu_count(),
              "python": platform.python_version(), "modes": summary}
    if ref and "library" in summary:
        result["ratio_library_to_env"] = summary["library"]["ratio_to_env"]
        result["best_round_ratio_library_to_env"] = summary["library"]["best_round_ratio_to_env"]
        result["cpu_ratio_library_to_env"] = summary["library"]["cpu_ratio_to_env"]
        print(f"\nlibrary limit / OPENBLAS_NUM_THREADS=1 (goal <= 1.25): "
              f"{result['ratio_library_to_env']:.2f} (median over all ticks), "
              f"{result['best_round_ratio_library_to_env']:.2f} (best rounds), "
              f"{result['cpu_ratio_library_to_env']:.2f} (thread CPU time)")
    print(f"wrote {write_json(json_path(args), result)}")
    if not args.no_plot:
        plot(runs, modes, labels, Path(args.out))


def plot(runs: dict, modes: list, labels: dict, out: Path) -> None:
    """Per-tick times of the first round of every configuration."""
    plt = pyplot()
    if plt is None:
        return
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for m in modes:
        ticks = [1e3 * t for t in runs[m][0]["tick_s"]]
        ax.plot(ticks, lw=0.8, label=labels[m])
    ax.set_yscale("log")
    ax.set_xlabel("tick")
    ax.set_ylabel("tick time (ms)")
    ax.set_title("Franka Panda tick, first round")
    legend_outside(ax)
    print(f"wrote {save(fig, out / 'bench_threads.png', plt)}")


if __name__ == "__main__":
    main()
