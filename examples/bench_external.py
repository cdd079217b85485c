"""NIPM-HLSP on the external test problems (SOTH, LexLS, Maros-Meszaros) in ../shared/external.

Per problem: right or not (every level's f_k within 1e-6 (1 + f_k) of the stored
reference) for auto / nf / ls, Newton iterations, median time (one BLAS thread), and
which peers fail it according to the folder's peers_table.txt. Prints a table, writes
JSON and a Markdown page (default docs/external_outcomes.md).

    python examples/bench_external.py [--repeat 3] [--caps 20 100] [--md docs/external_outcomes.md]
        [--json out/bench_external.json] [--out out]

It draws no figure (``--no-plot`` is accepted, as by every example).

Right/wrong is reported for every iteration cap in ``--caps`` (the real-time default 20,
and 100 for offline use); iterations and time for the first cap that solves the problem.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from common import json_path, parser, write_json  # noqa: E402
from solver import Options, single_blas_thread, solve  # noqa: E402
from solver.io import read_case, read_solution  # noqa: E402

EXTERNAL = HERE.parent.parent / "shared" / "external"


def peers_failing(table: Path) -> dict[str, list[str]]:
    """Peers whose entry in peers_table.txt marks a wrong or failed run (wK:, FK, MAXF, EXC, TO)."""
    out: dict[str, list[str]] = {}
    if not table.exists():
        return out
    lines = [ln for ln in table.read_text().splitlines() if ln.strip() and not ln.startswith("-")]
    header = lines[0].split()
    for ln in lines[1:]:
        tok = ln.split()
        out[tok[0]] = [name for name, val in zip(header[1:], tok[1:])
                       if val.startswith(("w", "F", "MAXF", "EXC", "TO"))]
    return out


def main(argv=None) -> None:
    ap = parser(__doc__, "bench_external",
                plot_help="accepted for a common command line (this script draws no figure)")
    ap.add_argument("--repeat", type=int, default=3, help="timed solves per problem (default 3)")
    ap.add_argument("--caps", type=int, nargs="+", default=[20, 100],
                    help="Newton iteration caps per level to try (default 20 100)")
    ap.add_argument("--md", default="docs/external_outcomes.md",
                    help="Markdown page of the outcomes (default docs/external_outcomes.md)")
    args = ap.parse_args(argv)
    if not EXTERNAL.is_dir():
        print(f"{EXTERNAL} is absent: nothing to run")
        return
    failing = peers_failing(EXTERNAL / "peers_table.txt")
    caps = sorted(args.caps)
    rows = []
    cols = " ".join(f"{'@' + str(c):>5s}" for c in caps)
    print(f"{'case':20s} {'n':>4s} {'p':>2s} {cols} {'iters':>6s} {'ms':>8s}  peers that fail it")
    with single_blas_thread():
        for f in sorted(EXTERNAL.glob("*.hlsp.txt")):
            name = f.name[: -len(".hlsp.txt")]
            case = read_case(f)
            ref = read_solution(EXTERNAL / f"{name}.exact.txt").f
            row = {"case": name, "n": case.n, "p": len(case.levels), "right": {}}
            for cap in caps:
                opts = Options(max_iter=cap)
                ok = True
                for m in ("auto", "nf", "ls"):
                    res = solve(case.levels, method=m, options=opts, n=case.n)
                    ok &= bool(np.all(np.abs(res.f - ref) <= 1e-6 * (1 + np.abs(ref))))
                row["right"][cap] = ok
                if ok and "iterations" not in row or cap == caps[-1] and "iterations" not in row:
                    res = solve(case.levels, options=opts, n=case.n)
                    row.update(iterations=res.iterations, status=res.status, cap=cap)
                    ts = []
                    for _ in range(args.repeat):
                        t = time.perf_counter()
                        solve(case.levels, options=opts, n=case.n)
                        ts.append(time.perf_counter() - t)
                    row["time_ms"] = 1e3 * float(np.median(ts))
            row["peers_failing"] = failing.get(name, [])
            rows.append(row)
            yes = {True: "yes", False: "NO"}
            print(f"{name:20s} {case.n:4d} {len(case.levels):2d} "
                  + " ".join(f"{yes[row['right'][c]]:>5s}" for c in caps)
                  + f" {row['iterations']:6d} {row['time_ms']:8.2f}  {', '.join(row['peers_failing'])}")
    right = {c: sum(r["right"][c] for r in rows) for c in caps}
    print("\nright with auto, nf and ls: " + ", ".join(f"{right[c]} of {len(rows)} at cap {c}" for c in caps))
    out = write_json(json_path(args), {"caps": caps, "rows": rows})
    md = ["# External test problems: outcomes\n",
          "`python examples/bench_external.py` on the problems of `../shared/external` (SOTH's "
          "stacks, LexLS's test problem, Maros-Meszaros QPs as 2-level HLSPs). Right = every "
          "level's `f_k` within `1e-6 (1 + f_k)` of the stored reference, for `auto`, `nf` and "
          "`ls`, with the given cap on Newton iterations per level (20 is the default, as in the "
          "paper's evaluation). Iterations (total over levels) and median time (one BLAS thread) "
          "are those of `auto` at the first cap that solves the problem. Peers failing a problem are "
          "those marked wrong or failed in the folder's `peers_table.txt` (NIPM / NIPM100: the C++ "
          "reference with 10 / 100 iterations per level).\n",
          "Right: " + ", ".join(f"**{right[c]} of {len(rows)}** at cap {c}" for c in caps) + ".\n",
          "| case | n | p | " + " | ".join(f"right @{c}" for c in caps) + " | iterations | ms | peers that fail it |",
          "|---|---|---|" + "---|" * len(caps) + "---|---|---|"]
    for r in rows:
        md.append(f"| {r['case']} | {r['n']} | {r['p']} | "
                  + " | ".join(yes[r["right"][c]] for c in caps)
                  + f" | {r['iterations']} | {r['time_ms']:.2f} | {', '.join(r['peers_failing'])} |")
    Path(args.md).parent.mkdir(parents=True, exist_ok=True)
    Path(args.md).write_text("\n".join(md) + "\n")
    print(f"wrote {out} and {args.md}")


if __name__ == "__main__":
    main()
