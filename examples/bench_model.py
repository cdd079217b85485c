"""Benchmark of the hlsp_model evaluation paths on a robot-sized stack.

Two stacks on 38 joints built from CasADi sin/cos products: a serial chain
(rotations about x, y, z in turn; deep, so its Jacobian is dense and
expensive) and a humanoid-like tree (free-flyer root, torso, two legs of 6, two
arms of 7, grippers, head), each with

1. joint limits (38 variable bounds),
2. a CoM box (3 two-sided inequalities),
3. 8 frame orientations (24 equalities),
4. 20 frame positions (60 equalities),
5. a posture on 30 joints (30 equalities),

i.e. a 117 x 38 stacked Jacobian, like the paper's humanoid. Measured per call
(median of repeated batches, one BLAS thread):

* the plain CasADi call path ``f(u, p)`` (DM in/out, converted to numpy),
* the SX virtual machine through ``Function.buffer()``,
* the compiled C library through ``Function.buffer()``,
* ``CompiledHierarchy.linearize`` end to end on both backends (parameters,
  NaN check, ``solver.Level`` objects), and a ``solver.solve`` of the result,

plus the C compile time (fresh cache) and the cache-hit time of a second
``compile``. ``--sweep`` also compiles with -O0..-O3 to show the compile-time /
evaluation-time trade-off behind the default flags (slow: about a minute).

Usage::

    python examples/bench_model.py [--json out/bench_model.json] [--out out]
                                   [--stack chain|tree|both] [--sweep] [--cache-dir DIR]

It draws no figure (``--no-plot`` is accepted, as by every example).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import hlsp_model as hm  # noqa: E402
from common import json_path, parser, write_json  # noqa: E402
from solver import single_blas_thread, solve  # noqa: E402

N_JOINTS = 38

#: A humanoid-like tree with 38 joints: (parent joint or -1, type, axis, offset).
#: Root: 3 prismatic + 3 revolute (a free flyer), torso 2, legs 2 x 6, arms 2 x 7,
#: head 2, grippers 2.
def _tree_joints() -> list[tuple[int, str, int, tuple[float, float, float]]]:
    joints: list[tuple[int, str, int, tuple[float, float, float]]] = []

    def add(parent: int, kind: str, axis: int, offset=(0.0, 0.0, 0.0)) -> int:
        joints.append((parent, kind, axis, offset))
        return len(joints) - 1

    root = -1
    for axis in range(3):
        root = add(root, "P", axis)
    for axis in (2, 1, 0):
        root = add(root, "R", axis)
    torso = add(add(root, "R", 2, (0.0, 0.0, 0.1)), "R", 1, (0.0, 0.0, 0.1))
    for side in (1.0, -1.0):
        j = root
        for axis, off in zip((2, 0, 1, 1, 1, 0), ((0, 0.1 * side, -0.1), (0, 0, 0), (0, 0, -0.05),
                                                  (0, 0, -0.3), (0, 0, -0.3), (0, 0, -0.05))):
            j = add(j, "R", axis, off)
    for side in (1.0, -1.0):
        j = torso
        for axis, off in zip((1, 0, 2, 1, 2, 1, 0), ((0, 0.2 * side, 0.3), (0, 0, 0), (0, 0, -0.1),
                                                     (0, 0, -0.2), (0, 0, -0.1), (0, 0, -0.1),
                                                     (0, 0, -0.05))):
            j = add(j, "R", axis, off)
        add(j, "R", 0, (0, 0, -0.05))           # gripper
    add(add(torso, "R", 2, (0, 0, 0.4)), "R", 1, (0, 0, 0.05))   # head
    return joints


def _chain_joints() -> list[tuple[int, str, int, tuple[float, float, float]]]:
    return [(i - 1, "R", i % 3, (0.1, 0.02 * (i % 3), 0.05)) for i in range(N_JOINTS)]


def _rotation(axis: int, c: ca.SX, s: ca.SX) -> ca.SX:
    if axis == 0:
        rows = [[1, 0, 0], [0, c, -s], [0, s, c]]
    elif axis == 1:
        rows = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    else:
        rows = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    return ca.vertcat(*(ca.horzcat(*r) for r in rows))


def joint_frames(q: ca.SX, joints) -> list[tuple[ca.SX, ca.SX]]:
    """Rotation and position of every joint frame (products of sin/cos rotations)."""
    frames: list[tuple[ca.SX, ca.SX]] = []
    for i, (parent, kind, axis, offset) in enumerate(joints):
        rot, pos = frames[parent] if parent >= 0 else (ca.SX.eye(3), ca.SX.zeros(3))
        pos = pos + ca.mtimes(rot, ca.DM(offset))
        if kind == "R":
            rot = ca.mtimes(rot, _rotation(axis, ca.cos(q[i]), ca.sin(q[i])))
        else:
            pos = pos + rot[:, axis] * q[i]
        frames.append((rot, pos))
    return frames


STACKS = {
    # name: (joints, 20 position frames, 8 orientation frames)
    "chain": (_chain_joints, [(k * (N_JOINTS - 3)) // 20 + 3 for k in range(20)],
              [N_JOINTS - 1 - 4 * k for k in range(8)]),
    "tree": (_tree_joints, [6, 7, 8, 10, 11, 12, 13, 14, 16, 17, 18, 19, 20, 24, 25, 26, 29, 32,
                            33, 37],
             [7, 13, 19, 27, 28, 35, 36, 37]),
}


def build_hierarchy(stack: str = "chain") -> hm.Hierarchy:
    """The 117 x 38 benchmark hierarchy (5 levels, 38 bounds) on a chain or a tree."""
    make_joints, pos_frames, rot_frames = STACKS[stack]
    joints = make_joints()
    assert len(joints) == N_JOINTS
    h = hm.Hierarchy()
    q = h.variable("q", N_JOINTS)
    com_lo, com_hi = h.parameter("com_lo", 3), h.parameter("com_hi", 3)
    orient = h.parameter("orientation", (3, 8))
    points = h.parameter("positions", (3, 20))
    q_ref = h.parameter("q_ref", 30)
    frames = joint_frames(q, joints)
    com = sum((p for _, p in frames), ca.SX.zeros(3)) / N_JOINTS
    h.add_level(hm.bounded(-2.5, q, 2.5), name="joint limits")
    h.add_level(hm.bounded(com_lo, com, com_hi), name="com box")
    errs = []
    for k, f in enumerate(rot_frames):
        r, _ = frames[f]
        errs.append(ca.vertcat(r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1])
                    == orient[:, k])
    h.add_level(errs, name="orientations")
    h.add_level([frames[f][1] == points[:, k] for k, f in enumerate(pos_frames)],
                name="positions")
    h.add_level(q[:30] == q_ref, name="posture")
    return h


def parameters(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {"com_lo": np.array([-0.2, -0.2, 0.3]), "com_hi": np.array([0.6, 0.2, 1.5]),
            "orientation": rng.uniform(-0.3, 0.3, (3, 8)),
            "positions": rng.uniform(-1.0, 1.0, (3, 20)),
            "q_ref": np.zeros(30)}


def per_call(fn, min_time: float = 0.05, repeats: int = 7) -> float:
    """Median seconds per call of ``fn`` over ``repeats`` batches of ~min_time each."""
    fn()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        if time.perf_counter() - t0 >= min_time / 4:
            break
        n *= 4
    n = max(1, int(n * min_time / max(time.perf_counter() - t0, 1e-9)))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        samples.append((time.perf_counter() - t0) / n)
    return statistics.median(samples)


def buffer_call(function: ca.Function, inputs: list[np.ndarray]):
    """A zero-argument callable evaluating ``function`` through Function.buffer().

    The FunctionBuffer must outlive the callable (which holds only a raw
    pointer to it), so it is kept in the callable's closure.
    """
    out = np.zeros(function.nnz_out(0))
    fb, evaluate = function.buffer()
    for i, arr in enumerate(inputs):
        fb.set_arg(i, memoryview(arr))
    fb.set_res(0, memoryview(out))

    def call() -> None:
        evaluate()
        _ = fb

    return call, out


def stacked_params(prob: hm.CompiledHierarchy, params: dict[str, np.ndarray]) -> np.ndarray:
    return np.concatenate([np.asarray(params[name], dtype=float).ravel(order="F")
                           for name in prob.parameters])


def machine() -> dict:
    return {"python": platform.python_version(), "casadi": ca.__version__,
            "numpy": np.__version__, "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(), "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")}


def run(stack: str, cache_dir: Path, sweep: bool) -> dict:
    """Measure every path on one stack ("chain" or "tree")."""
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    h = build_hierarchy(stack)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    prob_sx = h.compile(codegen=False)
    t_sx = time.perf_counter() - t0
    params = parameters(rng)
    u = rng.uniform(-1.0, 1.0, prob_sx.nu)
    p = stacked_params(prob_sx, params)
    f_sx = prob_sx.sx_function
    levels = prob_sx.linearize(u, params)
    rows = sum(lv.n_eq + lv.n_in for lv in levels)
    n_bounds = sum(int(np.isfinite(lv.x_lb).sum()) for lv in levels if lv.x_lb is not None)

    result: dict = {
        "stack": {"name": stack, "jacobian_rows": rows, "columns": prob_sx.nx, "bounds": n_bounds,
                  "levels": len(levels), "sx_instructions": f_sx.n_instructions(),
                  "outputs": f_sx.nnz_out(0)},
        "build_s": t_build, "compile_sx_s": t_sx,
    }

    plain = per_call(lambda: np.asarray(f_sx(u, p)).ravel())
    call_sx, out_sx = buffer_call(f_sx, [u, p])
    t_sx_buf = per_call(call_sx)
    t_lin_sx = per_call(lambda: prob_sx.linearize(u, params))

    t0 = time.perf_counter()
    prob_c = h.compile(codegen=True, cache_dir=cache_dir)
    t_compile = time.perf_counter() - t0
    if prob_c.backend != "compiled":
        raise SystemExit("no working C compiler: the compiled path cannot be measured")
    t0 = time.perf_counter()
    prob_hit = build_hierarchy(stack).compile(codegen=True, cache_dir=cache_dir)
    t_hit = time.perf_counter() - t0
    assert prob_hit.codegen is not None and prob_hit.codegen.cache_hit
    call_c, out_c = buffer_call(prob_c.function, [u, p])
    t_c_buf = per_call(call_c)
    t_lin_c = per_call(lambda: prob_c.linearize(u, params))
    call_sx()
    call_c()
    diff = float(np.max(np.abs(out_sx - out_c)))
    with single_blas_thread():
        t_solve = per_call(lambda: solve(prob_c.linearize(u, params)), min_time=0.2, repeats=5)

    result["eval_us"] = {"plain_call": plain * 1e6, "sx_buffer": t_sx_buf * 1e6,
                         "compiled_buffer": t_c_buf * 1e6}
    result["linearize_us"] = {"sx": t_lin_sx * 1e6, "compiled": t_lin_c * 1e6}
    result["linearize_and_solve_ms"] = t_solve * 1e3
    result["compile"] = {"flags": list(prob_c.codegen.flags), "compiler": prob_c.codegen.compiler,
                         "compile_s": prob_c.codegen.compile_time, "compile_call_s": t_compile,
                         "cache_hit_s": t_hit, "cache_hit_load_s": prob_hit.codegen.load_time,
                         "library_bytes": prob_c.codegen.path.stat().st_size}
    result["max_abs_diff_compiled_vs_sx"] = diff

    if sweep:
        sweep_rows = []
        for flags in (["-O0"], ["-O1"], ["-O2"], ["-O3"]):
            with tempfile.TemporaryDirectory(prefix="hlsp_sweep_") as tmp:
                pc = h.compile(codegen=True, cache_dir=tmp, flags=flags)
                call, _ = buffer_call(pc.function, [u, p])
                sweep_rows.append({"flags": flags, "compile_s": pc.codegen.compile_time,
                                   "eval_us": per_call(call) * 1e6})
        result["flag_sweep"] = sweep_rows
    return result


def print_table(r: dict) -> None:
    s = r["stack"]
    print(f"stack {s['name']!r}: {s['jacobian_rows']} x {s['columns']} Jacobian, "
          f"{s['bounds']} bounds, "
          f"{s['levels']} levels, {s['sx_instructions']} SX instructions, "
          f"{s['outputs']} outputs")
    print(f"build expressions + levels: {r['build_s'] * 1e3:.0f} ms; "
          f"compile(codegen=False): {r['compile_sx_s'] * 1e3:.0f} ms")
    print()
    print(f"{'path':34s} {'per call':>12s}")
    e, lin = r["eval_us"], r["linearize_us"]
    for name, val in (("plain CasADi call f(u, p)", e["plain_call"]),
                      ("SX VM, Function.buffer()", e["sx_buffer"]),
                      ("compiled C, Function.buffer()", e["compiled_buffer"]),
                      ("linearize() -> Levels, SX", lin["sx"]),
                      ("linearize() -> Levels, compiled", lin["compiled"])):
        print(f"{name:34s} {val:9.1f} us")
    print(f"{'linearize + solver.solve':34s} {r['linearize_and_solve_ms']:9.2f} ms")
    c = r["compile"]
    print()
    print(f"compile ({c['compiler']} {' '.join(c['flags'])}): {c['compile_s']:.2f} s "
          f"(compile() call {c['compile_call_s']:.2f} s); cache hit: compile() "
          f"{c['cache_hit_s'] * 1e3:.0f} ms, of which hash + load + check "
          f"{c['cache_hit_load_s'] * 1e3:.0f} ms")
    print(f"max |compiled - SX| over the output: {r['max_abs_diff_compiled_vs_sx']:.1e}")
    if "flag_sweep" in r:
        print()
        print(f"{'flags':8s} {'compile':>10s} {'eval':>10s}")
        for row in r["flag_sweep"]:
            print(f"{' '.join(row['flags']):8s} {row['compile_s']:8.2f} s "
                  f"{row['eval_us']:7.2f} us")


def main(argv=None) -> None:
    ap = parser(__doc__, "bench_model",
                plot_help="accepted for a common command line (this script draws no figure)")
    ap.add_argument("--stack", choices=["chain", "tree", "both"], default="both",
                    help="38-joint serial chain (deep: the expensive case), humanoid-like tree, "
                         "or both")
    ap.add_argument("--sweep", action="store_true", help="also compile with -O0..-O3")
    ap.add_argument("--cache-dir", default=None,
                    help="compile cache (default: a fresh temporary directory, so the compile "
                         "time is measured)")
    args = ap.parse_args(argv)
    stacks = ["chain", "tree"] if args.stack == "both" else [args.stack]
    result = {"machine": machine(), "stacks": {}}
    with tempfile.TemporaryDirectory(prefix="hlsp_bench_") as tmp:
        cache = Path(args.cache_dir) if args.cache_dir else Path(tmp)
        for k, stack in enumerate(stacks):
            if k:
                print()
            result["stacks"][stack] = run(stack, cache, args.sweep)
            print_table(result["stacks"][stack])
    print(f"\nwrote {write_json(json_path(args), result)}")


if __name__ == "__main__":
    main()
