"""Benchmark NIPM-HLSP on the case set against the peers a user would pick instead.

For every case: median solve time (one BLAS thread), also with every level's
multipliers (``Options(multipliers=True)``, auto), Newton iterations (per level),
right/wrong against the independent ``.exact.txt`` answer, and in the same run the peers
when installed:

* a cascade of DAQP QPs through qpsolvers (``cascade``), on the original problem;
* DAQP's hierarchical mode (``daqp-h``), which minimises row-normalised
  violations: it is timed on a row-normalised copy, against NIPM solving that
  same copy (``nipm-n``).

The C++ reference's recorded median time is shown from the ``.ref.txt`` files
(another run, so only an order of magnitude). Prints a table, writes JSON (with the
peers' versions: DAQP's iteration counts and times change between its versions) and a
PNG of the times per case.

    python examples/bench_solver.py [--cases 'c_*'] [--repeat 15] [--no-peers]
        [--json out/bench_solver.json] [--out out] [--no-plot]
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import peers  # noqa: E402
from common import (SOLVER_COLORS, daqp_label, legend_outside, parser,  # noqa: E402
                    pyplot, save, versions_line, write_outputs)
from solver import Options, single_blas_thread, solve  # noqa: E402
from solver.io import read_case, read_solution  # noqa: E402

DATA = HERE.parent / "tests" / "data"
#: the auto method with every level's Lagrange multipliers (the recursion (A4))
WITH_MULTIPLIERS = Options(multipliers=True)


def lex_error(f, f_ref):
    """First level whose objective differs by more than 1e-6 (1 + f), or 0."""
    err = np.abs(np.asarray(f) - f_ref) / (1 + np.abs(f_ref))
    bad = np.flatnonzero(err > 1e-6)
    return int(bad[0]) + 1 if bad.size else 0


def median_time(fn, repeat):
    fn()  # warm-up
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), out


def objectives(levels, x):
    """Per-level objectives ``f_k`` of a peer's point (case files have no bounds)."""
    out = []
    for lvl in levels:
        f = 0.0
        if lvl.A_eq is not None and len(lvl.A_eq):
            r = np.asarray(lvl.A_eq) @ x - lvl.b_eq
            f += r @ r
        if lvl.A_in is not None and len(lvl.A_in):
            v = np.asarray(lvl.A_in) @ x
            d = np.where(v > lvl.ub, v - lvl.ub, np.where(v < lvl.lb, v - lvl.lb, 0.0))
            f += d @ d
        out.append(f)
    return np.array(out)


def main(argv=None):
    ap = parser(__doc__, "bench_solver")
    ap.add_argument("--cases", default="*", help="glob over the case names (default: all)")
    ap.add_argument("--repeat", type=int, default=15, help="timed solves per case (default 15)")
    ap.add_argument("--no-peers", action="store_true", help="NIPM-HLSP only")
    args = ap.parse_args(argv)

    files = sorted(DATA.glob(f"{args.cases}.hlsp.txt"))
    rows = []
    have_cascade = not args.no_peers and peers.available("qpsolvers") and peers.available("daqp")
    have_daqp = not args.no_peers and peers.available("daqp")
    hdr = (f"{'case':22s} {'n':>3s} {'p':>2s} {'auto ms':>8s} {'nf':>6s} {'ls':>6s} {'snf':>6s} "
           f"{'it':>3s} {'ok':>3s} {'casc ms':>8s} {'ok':>3s} {'ratio':>6s} {'nipm-n':>7s} "
           f"{'daqp-h':>7s} {'ratio':>6s} {'C++ ms':>7s}  iterations per level")
    print(hdr)
    print("-" * len(hdr))
    with single_blas_thread():
        for f in files:
            name = f.name[: -len(".hlsp.txt")]
            case = read_case(f)
            exact = read_solution(DATA / f"{name}.exact.txt")
            ref_path = DATA / f"{name}.ref.txt"
            ref = read_solution(ref_path) if ref_path.exists() else None
            n, lv = case.n, case.levels
            row = {"case": name, "n": n, "p": len(lv)}
            for m in ("auto", "nf", "ls", "snf"):
                t, res = median_time(lambda: solve(lv, method=m, n=n), args.repeat)
                row[f"time_{m}_ms"] = 1e3 * t
                row[f"wrong_level_{m}"] = lex_error(res.f, exact.f)
                if m == "auto":
                    row["iterations"] = res.iterations
                    row["iterations_per_level"] = [lr.iterations for lr in res.levels]
                    row["cap_reached"] = any(lr.status == "max_iter" for lr in res.levels)
            t, _ = median_time(lambda: solve(lv, options=WITH_MULTIPLIERS, n=n), args.repeat)
            row["time_auto_multipliers_ms"] = 1e3 * t
            if have_cascade:
                t, x = median_time(lambda: peers.daqp_cascade(lv, n), max(3, args.repeat // 3))
                row["time_cascade_ms"] = 1e3 * t
                row["wrong_level_cascade"] = -1 if x is None else lex_error(objectives(lv, x), exact.f)
            if have_daqp:
                lvn = peers.row_normalised(lv, n)
                t_n, res_n = median_time(lambda: solve(lvn, n=n), args.repeat)
                t_d, x_d = median_time(lambda: peers.daqp_hierarchical(lvn, n), args.repeat)
                row["time_nipm_normalised_ms"] = 1e3 * t_n
                row["time_daqp_hierarchical_ms"] = 1e3 * t_d
                row["daqp_hierarchical_agrees"] = (
                    x_d is not None and lex_error(objectives(lvn, x_d), res_n.f) == 0)
            if ref is not None and "time_solve_median_s" in ref.fields:
                row["time_cpp_reference_ms"] = 1e3 * float(ref.fields["time_solve_median_s"])
            rows.append(row)
            ok = "yes" if row["wrong_level_auto"] == 0 else f"L{row['wrong_level_auto']}"
            casc = row.get("time_cascade_ms")
            casc_ok = {None: "-", 0: "yes", -1: "err"}.get(row.get("wrong_level_cascade"),
                                                        f"L{row.get('wrong_level_cascade')}")
            ratio = f"{row['time_auto_ms'] / casc:6.2f}" if casc else "     -"
            dh = row.get("time_daqp_hierarchical_ms")
            dratio = f"{row['time_nipm_normalised_ms'] / dh:6.2f}" if dh else "     -"
            print(f"{name:22s} {n:3d} {len(lv):2d} {row['time_auto_ms']:8.2f} {row['time_nf_ms']:6.2f} "
                  f"{row['time_ls_ms']:6.2f} {row['time_snf_ms']:6.2f} {row['iterations']:3d} {ok:>3s} "
                  f"{casc if casc else float('nan'):8.2f} {casc_ok:>3s} {ratio} "
                  f"{row.get('time_nipm_normalised_ms', float('nan')):7.2f} "
                  f"{dh if dh else float('nan'):7.2f} {dratio} "
                  f"{row.get('time_cpp_reference_ms', float('nan')):7.2f}  "
                  f"{row['iterations_per_level']}")
    wrong = {m: sum(r[f"wrong_level_{m}"] != 0 for r in rows) for m in ("auto", "nf", "ls", "snf")}
    print(f"\nwrong (first level off by > 1e-6 (1 + f)): {wrong} of {len(rows)}")
    for size in sorted({r["n"] for r in rows if r["case"].startswith("c_")}):
        rs = [r for r in rows if r["n"] == size and r["case"].startswith("c_")]
        line = (f"c_* cases, n = {size} ({len(rs)}): NIPM auto median "
                f"{np.median([r['time_auto_ms'] for r in rs]):.2f} ms")
        if have_cascade:
            line += (", median time ratio NIPM / cascade "
                     f"{np.median([r['time_auto_ms'] / r['time_cascade_ms'] for r in rs]):.2f}")
        slower = np.median([r["time_auto_multipliers_ms"] / r["time_auto_ms"] for r in rs])
        line += f", with multipliers {slower:.2f} x that"
        print(line)
    n74 = [r for r in rows if r["n"] == 74]
    if n74:
        print("n = 74: NIPM auto median %.2f ms, max %.2f ms; C++ reference (recorded) median %.2f ms"
              % (np.median([r["time_auto_ms"] for r in n74]), max(r["time_auto_ms"] for r in n74),
                 np.median([r.get("time_cpp_reference_ms", np.nan) for r in n74])))
    print("levels that reached the iteration cap:", sum(r["cap_reached"] for r in rows))
    if have_cascade or have_daqp:
        print(versions_line())
    write_outputs(args, {"machine": os.uname().machine, "rows": rows}, "bench_solver.png",
                  lambda path, r: plot(path, r) if r else None, rows)


def plot(path: Path, rows: list[dict]) -> Path | None:
    """Median solve time per case: NIPM-HLSP and the peers of the same run (log scale)."""
    plt = pyplot()
    if plt is None:
        return None
    c = SOLVER_COLORS
    rows = sorted(rows, key=lambda r: (r["n"], r["case"]))
    x = np.arange(len(rows))
    series = [("time_auto_ms", "NIPM-HLSP (auto)", c["nipm"], "o"),
              ("time_cascade_ms", f"{daqp_label('cascade')} (qpsolvers)", c["cascade"], "s"),
              ("time_nipm_normalised_ms", "NIPM-HLSP, row-normalised copy", c["nipm"], "o"),
              ("time_daqp_hierarchical_ms", f"{daqp_label()}, row-normalised copy", c["daqp"], "^"),
              ("time_cpp_reference_ms", "C++ reference (recorded, another run)", c["cpp"], "x")]
    fig, ax = plt.subplots(figsize=(10, 4.2))
    for key, label, color, marker in series:
        y = np.array([r.get(key, np.nan) for r in rows], dtype=float)
        if np.isfinite(y).any():
            hollow = key == "time_nipm_normalised_ms"
            ax.semilogy(x, y, marker, ms=6 if hollow else 4, color=color,
                        mfc="none" if hollow else color, ls="none", label=label)
    wrong = [i for i, r in enumerate(rows) if r["wrong_level_auto"]]
    if wrong:
        ax.plot(wrong, [rows[i]["time_auto_ms"] for i in wrong], "o", ms=9, mfc="none",
                color="k", label="NIPM-HLSP wrong")
    ax.set_xticks(x)
    ax.set_xticklabels([r["case"] for r in rows], rotation=90, fontsize=6)
    ax.set_ylabel("median solve time (ms)")
    ax.set_title("the case set: median of repeated solves, one BLAS thread", fontsize=9)
    ax.grid(alpha=0.3)
    legend_outside(ax)
    fig.tight_layout()
    return save(fig, path, plt)


if __name__ == "__main__":
    main()
