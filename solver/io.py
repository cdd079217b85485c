"""Read and write the HLSP case text format (``shared/cases/README.md``).

Problem files::

    HLSP 1
    name <case name>
    n <number of variables>
    p <number of levels>
    level <k> <me> <mi>
    E a_1 ... a_n b            (me lines)
    I a_1 ... a_n lo up        (mi lines, inf / -inf allowed)
    end

Solution files (``HLSP_EXACT 1`` or ``NIPM_REF_RESULT 1``) hold ``level k``
lines with key/value pairs, an ``x`` line and scalar key/value lines.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .level import Level, validate_levels

__all__ = ["Case", "CaseSolution", "read_case", "write_case", "read_solution"]


@dataclass
class Case:
    """An HLSP read from a case file."""

    name: str
    n: int
    levels: list[Level]


@dataclass
class CaseSolution:
    """A stored solution: per-level key/value records, ``x`` and scalar fields."""

    case: str
    kind: str
    levels: list[dict[str, float]]
    x: np.ndarray | None
    fields: dict[str, str] = field(default_factory=dict)

    @property
    def f(self) -> np.ndarray:
        """Per-level objectives ``f_k`` (``f`` entries, or norms squared)."""
        out = []
        for rec in self.levels:
            if "f" in rec:
                out.append(rec["f"])
            else:
                out.append(rec.get("eq_res_norm", 0.0) ** 2 + rec.get("ineq_viol_norm", 0.0) ** 2)
        return np.array(out)


def _float(tok: str) -> float:
    return float(tok)  # accepts inf, -inf, nan and repr() of doubles


def read_case(path: str | Path) -> Case:
    """Read a problem file into a :class:`Case` of :class:`~solver.Level` objects.

    Raises
    ------
    ValueError
        When the file does not follow the format (with the line number).
    """
    path = Path(path)
    lines = path.read_text().splitlines()
    it = iter(enumerate(lines, start=1))

    def fail(lineno, msg):
        raise ValueError(f"{path}:{lineno}: {msg}")

    name, n, p = path.stem, None, None
    levels: list[Level] = []
    header_seen = False
    for lineno, line in it:
        tok = line.split()
        if not tok:
            continue
        key = tok[0]
        if key == "HLSP":
            header_seen = True
        elif key == "name":
            name = " ".join(tok[1:])
        elif key == "n":
            n = int(tok[1])
        elif key == "p":
            p = int(tok[1])
        elif key == "level":
            if n is None:
                fail(lineno, "'level' before 'n'")
            k, me, mi = int(tok[1]), int(tok[2]), int(tok[3])
            if k != len(levels) + 1:
                fail(lineno, f"expected level {len(levels) + 1}, got {k}")
            E = np.zeros((me, n))
            b = np.zeros(me)
            Ai = np.zeros((mi, n))
            lo = np.zeros(mi)
            up = np.zeros(mi)
            for i in range(me):
                lineno, row = next(it)
                t = row.split()
                if t[0] != "E" or len(t) != n + 2:
                    fail(lineno, f"expected an E row with {n + 1} numbers")
                vals = [_float(v) for v in t[1:]]
                E[i], b[i] = vals[:n], vals[n]
            for i in range(mi):
                lineno, row = next(it)
                t = row.split()
                if t[0] != "I" or len(t) != n + 3:
                    fail(lineno, f"expected an I row with {n + 2} numbers")
                vals = [_float(v) for v in t[1:]]
                Ai[i], lo[i], up[i] = vals[:n], vals[n], vals[n + 1]
            levels.append(Level(A_eq=E, b_eq=b, A_in=Ai, lb=lo, ub=up, name=f"level {k}"))
        elif key == "end":
            break
        else:
            fail(lineno, f"unknown record {key!r}")
    if not header_seen:
        raise ValueError(f"{path}: not an HLSP case file (no 'HLSP' header)")
    if n is None:
        raise ValueError(f"{path}: missing 'n'")
    if p is not None and p != len(levels):
        raise ValueError(f"{path}: declares p = {p} but holds {len(levels)} levels")
    levels, n = validate_levels(levels, n)
    return Case(name=name, n=n, levels=levels)


def write_case(path: str | Path, levels: list[Level], name: str = "case", n: int | None = None) -> None:
    """Write levels in the case format (variable bounds become ``I`` rows)."""
    levels, n = validate_levels(levels, n)
    out = ["HLSP 1", f"name {name}", f"n {n}", f"p {len(levels)}"]
    for k, lvl in enumerate(levels, start=1):
        E = lvl.A_eq if lvl.A_eq is not None else np.zeros((0, n))
        b = lvl.b_eq if lvl.b_eq is not None else np.zeros(0)
        rows_i = []
        if lvl.A_in is not None:
            rows_i += [(lvl.A_in[i], lvl.lb[i], lvl.ub[i]) for i in range(lvl.n_in)]
        if lvl.x_lb is not None:
            eye = np.eye(n)
            rows_i += [(eye[j], lvl.x_lb[j], lvl.x_ub[j]) for j in range(n)
                       if np.isfinite(lvl.x_lb[j]) or np.isfinite(lvl.x_ub[j])]
        out.append(f"level {k} {E.shape[0]} {len(rows_i)}")
        for i in range(E.shape[0]):
            out.append("E " + " ".join(repr(float(v)) for v in (*E[i], b[i])))
        for a, lo, up in rows_i:
            out.append("I " + " ".join(repr(float(v)) for v in (*a, lo, up)))
    out.append("end")
    Path(path).write_text("\n".join(out) + "\n")


def read_solution(path: str | Path) -> CaseSolution:
    """Read an ``.exact.txt`` or ``.ref.txt`` file."""
    path = Path(path)
    kind, case, x = "", path.stem, None
    levels: list[dict[str, float]] = []
    fields: dict[str, str] = {}
    for line in path.read_text().splitlines():
        tok = line.split()
        if not tok:
            continue
        if tok[0] in ("HLSP_EXACT", "NIPM_REF_RESULT"):
            kind = tok[0]
        elif tok[0] == "case":
            case = tok[1]
        elif tok[0] == "level":
            rec = {}
            for key, val in zip(tok[2::2], tok[3::2]):
                try:
                    rec[key] = float(val)
                except ValueError:
                    pass
            levels.append(rec)
        elif tok[0] == "x":
            x = np.array([float(v) for v in tok[1:]])
        elif tok[0] == "end":
            break
        else:
            fields[tok[0]] = " ".join(tok[1:])
    if not kind:
        raise ValueError(f"{path}: not a solution file (no HLSP_EXACT / NIPM_REF_RESULT header)")
    return CaseSolution(case=case, kind=kind, levels=levels, x=x, fields=fields)
