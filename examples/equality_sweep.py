"""Equality-only HLSPs (paper section 5.1, Fig. 1): NIPM-nf, NIPM-ls and IPM-snf.

Two levels, n = 60 variables, m1 in {0, 15, 30, 45, 60} rows on level 1 and m2 from
0 to 240 on level 2, dense random rows. For every (m1, m2): the median solve time of
each method with one BLAS thread (and of a cascade of DAQP QPs and DAQP's hierarchical
mode when installed), checked against an SVD nullspace solution. Prints a table, writes
JSON (``rows``: one object per (m1, m2)) and a PNG like the paper's Fig. 1.

    python examples/equality_sweep.py [--repeat 7] [--json out/equality_sweep.json] [--out out] [--no-plot]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import peers  # noqa: E402
from common import (daqp_label, legend_outside, parser,  # noqa: E402
                    pyplot, save, versions_line, write_outputs)
from solver import Level, single_blas_thread, solve  # noqa: E402

N = 60
M1 = (0, 15, 30, 45, 60)
M2 = (0, 30, 60, 90, 120, 150, 180, 210, 240)


def problem(m1: int, m2: int, seed: int = 0) -> list[Level]:
    rng = np.random.default_rng(seed + 1000 * m1 + m2)
    return [Level(A_eq=rng.standard_normal((m1, N)), b_eq=rng.standard_normal(m1), name="level 1"),
            Level(A_eq=rng.standard_normal((m2, N)), b_eq=rng.standard_normal(m2), name="level 2")]


def svd_objectives(levels: list[Level]) -> np.ndarray:
    """Independent answer: least squares level by level in SVD nullspaces."""
    x = np.zeros(N)
    Z = np.eye(N)
    f = []
    for lvl in levels:
        A, b = lvl.A_eq, lvl.b_eq
        if A.shape[0] and Z.shape[1]:
            AZ = A @ Z
            x = x + Z @ np.linalg.lstsq(AZ, b - A @ x, rcond=None)[0]
            _, s, vt = np.linalg.svd(AZ)
            rank = int(np.sum(s > 1e-10 * s[0])) if s.size else 0
            Z = Z @ vt[rank:].T
        r = A @ x - b
        f.append(float(r @ r))
    return np.array(f)


def median_ms(fn, repeat: int) -> tuple[float, object]:
    out = fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts)), out


def main(argv=None) -> None:
    ap = parser(__doc__, "equality_sweep")
    ap.add_argument("--repeat", type=int, default=7, help="timed solves per method (default 7)")
    args = ap.parse_args(argv)
    methods = ["nf", "ls", "snf"]
    with_cascade = peers.available("qpsolvers") and peers.available("daqp")
    with_daqp = peers.available("daqp")
    rows = []
    print(f"{'m1':>3s} {'m2':>4s} " + " ".join(f"{m + ' ms':>8s}" for m in methods)
          + (f" {'cascade':>8s}" if with_cascade else "") + (f" {'daqp-h':>8s}" if with_daqp else "")
          + "  right")
    with single_blas_thread():
        for m1 in M1:
            for m2 in M2:
                levels = problem(m1, m2)
                f_ref = svd_objectives(levels)
                row = {"m1": m1, "m2": m2}
                ok = True
                for m in methods:
                    t, res = median_ms(lambda: solve(levels, method=m, n=N), args.repeat)
                    row[f"time_{m}_ms"] = t
                    row[f"iterations_{m}"] = res.iterations
                    ok &= bool(np.all(np.abs(res.f - f_ref) <= 1e-6 * (1 + f_ref)))
                if with_cascade:
                    row["time_cascade_ms"] = median_ms(lambda: peers.daqp_cascade(levels, N),
                                                       max(1, args.repeat // 2))[0]
                if with_daqp:
                    lvn = peers.row_normalised(levels, N)
                    row["time_daqp_hierarchical_ms"] = median_ms(
                        lambda: peers.daqp_hierarchical(lvn, N), args.repeat)[0]
                row["right"] = ok
                rows.append(row)
                print(f"{m1:3d} {m2:4d} " + " ".join(f"{row[f'time_{m}_ms']:8.3f}" for m in methods)
                      + (f" {row['time_cascade_ms']:8.3f}" if with_cascade else "")
                      + (f" {row['time_daqp_hierarchical_ms']:8.3f}" if with_daqp else "")
                      + f"  {'yes' if ok else 'NO'}")
    nf_vs_snf = [r["time_nf_ms"] / r["time_snf_ms"] for r in rows if r["m1"] > 0]
    print(f"\nall right: {all(r['right'] for r in rows)}; NIPM-nf / IPM-snf time ratio for m1 > 0: "
          f"median {np.median(nf_vs_snf):.2f}, max {max(nf_vs_snf):.2f}")
    if with_cascade or with_daqp:
        print(versions_line())
    write_outputs(args, {"n": N, "rows": rows}, "equality_sweep.png", plot, rows)


def plot(path: Path, rows: list[dict]) -> Path | None:
    """Paper Fig. 1: median time per method against m2, one panel per m1."""
    plt = pyplot()
    if plt is None:
        return None
    series = [("time_nf_ms", "NIPM-nf", "#1f77b4"), ("time_ls_ms", "NIPM-ls", "#ff7f0e"),
              ("time_snf_ms", "IPM-snf", "#2ca02c"),
              ("time_cascade_ms", f"{daqp_label('cascade')} (qpsolvers)", "#9467bd"),
              ("time_daqp_hierarchical_ms", daqp_label(), "#d62728")]
    fig, axes = plt.subplots(len(M1), 1, figsize=(8, 2.0 * len(M1)), sharex=True)
    for ax, m1 in zip(axes, M1):
        sel = [r for r in rows if r["m1"] == m1]
        for key, label, color in series:
            if key in sel[0]:
                ax.plot([r["m2"] for r in sel], [r[key] for r in sel], marker=".", color=color,
                        label=label)
        ax.set_ylabel("ms")
        ax.set_title(f"m1 = {m1} rows on level 1", fontsize=9)
        ax.grid(alpha=0.3)
    legend_outside(axes[0])
    axes[-1].set_xlabel("m2 (rows on level 2), n = 60 variables")
    fig.tight_layout()
    return save(fig, path, plt)


if __name__ == "__main__":
    main()
