"""Write the stored reference answers of the regression problems (run once per new problem).

    python tests/make_references.py            # every regression without a reference
    python tests/make_references.py --force    # recompute all of them

For every problem under ``tests/data/regressions`` (``*.hlsp.txt`` and ``*/*.npz``) this
computes a certified lexicographic optimum with :func:`certificate.exact_cascade` (peer QP
cascades only guess the active sets; the answer is an exact SVD-nullspace cascade that
passes the KKT certificate) and writes ``<problem>.reference.json`` beside it: the
objectives ``f``, the point ``x``, how they were computed, the package versions and the
date. The tests read these files and never call a peer solver for regression references,
so they do not depend on a peer's rounding on the machine that runs them.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from importlib import metadata
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from certificate import certify, exact_cascade  # noqa: E402
from solver import Level  # noqa: E402
from solver.io import read_case  # noqa: E402

DATA = Path(__file__).parent / "data" / "regressions"
FIELDS = ("A_eq", "b_eq", "A_in", "lb", "ub", "x_lb", "x_ub")


def load_npz_levels(data, group: str = "problem") -> list[Level]:
    """Levels stored field by field (``<group>_<k>_<field>``, ``<group>_p``)."""
    return [Level(**{f: data[f"{group}_{k}_{f}"] for f in FIELDS if f"{group}_{k}_{f}" in data},
                  name=f"L{k + 1}") for k in range(int(data[f"{group}_p"]))]


def load_problem(path: Path) -> tuple[list[Level], int]:
    """The levels and ``n`` of a regression problem file."""
    if path.name.endswith(".hlsp.txt"):
        case = read_case(path)
        return case.levels, case.n
    data = np.load(path)
    return load_npz_levels(data), int(data["n"])


def reference_path(path: Path) -> Path:
    stem = path.name[: -len(".hlsp.txt")] if path.name.endswith(".hlsp.txt") else path.stem
    return path.with_name(f"{stem}.reference.json")


def load_reference(path: Path) -> dict:
    """The stored reference of a problem file (``f`` and ``x`` as arrays)."""
    ref = json.loads(reference_path(path).read_text())
    ref["f"] = np.array(ref["f"], float)
    ref["x"] = np.array(ref["x"], float)
    return ref


def problems() -> list[Path]:
    return sorted([*DATA.glob("*.hlsp.txt"), *DATA.glob("*/*.npz")])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--force", action="store_true", help="recompute existing references")
    args = ap.parse_args()
    versions = {p: metadata.version(p) for p in ("numpy", "scipy", "daqp", "qpsolvers", "clarabel")}
    for path in problems():
        out = reference_path(path)
        if out.exists() and not args.force:
            continue
        levels, n = load_problem(path)
        x, f, how = exact_cascade(levels, n)
        cert = certify(levels, x)
        out.write_text(json.dumps({
            "problem": path.name,
            "f": [float(v) for v in f],
            "x": [float(v) for v in x],
            "method": how,
            "certificate_residuals": [float(c.residual) for c in cert],
            "computed": datetime.date.today().isoformat(),
            "versions": versions,
        }, indent=1) + "\n")
        print(f"{path.relative_to(DATA)}: f = {np.array2string(f, precision=10)}")
        print(f"    {how}")


if __name__ == "__main__":
    main()
