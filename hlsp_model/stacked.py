"""The stacked evaluation of all levels: one SX Function and its output layout.

For the unknown ``u`` and the stacked parameters ``p`` the function returns one
vector holding, for every level, the linearised HLSP in the tangent step ``dx``:

* the dense Jacobian ``J = d f(integrate(u, dx)) / d dx`` at ``dx = 0`` of the
  level's equality and inequality rows (row-major, rows scaled by the square
  root of their weight),
* ``b_eq = sqrt(w) (target - f(u))`` for equality rows,
* ``lb = sqrt(w) (lo - f(u))`` and ``ub = sqrt(w) (hi - f(u))`` for
  inequality rows,
* ``lo - u_i`` and ``hi - u_i`` for inequality rows on a coordinate ``u_i`` of
  a variable that the retraction moves as ``u_i + dx_j`` (variable bounds:
  they need no Jacobian row).

Layout of the output vector: ``[J | b_eq | lb | ub | bound lo | bound hi]``,
each block concatenated over the levels in priority order. Entries before
``n_finite`` (``J`` and ``b_eq``) must be finite; the others may be infinite.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import casadi as ca
import numpy as np

from .constraints import Row
from .hierarchy import LevelSpec, Parameter, Variable

__all__ = ["LevelLayout", "Stack", "build_stack"]


@dataclass(frozen=True)
class LevelLayout:
    """Where one level's blocks sit in the stacked output.

    ``eq_rows``/``in_rows`` index the rows of the Jacobian block; the other
    slices index the output vector. ``bound_index`` lists the tangent
    coordinates bounded by the level. ``*_origins`` describe each row for
    error messages.
    """

    name: str
    label: str
    eq_rows: slice
    in_rows: slice
    b_eq: slice
    lb: slice
    ub: slice
    bound_lo: slice
    bound_hi: slice
    bound_index: np.ndarray
    eq_origins: tuple[str, ...]
    in_origins: tuple[str, ...]
    bound_origins: tuple[str, ...]

    @property
    def n_eq(self) -> int:
        """Number of equality rows."""
        return self.eq_rows.stop - self.eq_rows.start

    @property
    def n_in(self) -> int:
        """Number of inequality rows with a Jacobian row."""
        return self.in_rows.stop - self.in_rows.start

    @property
    def n_bounds(self) -> int:
        """Number of variable bounds."""
        return int(self.bound_index.size)


@dataclass(frozen=True)
class Stack:
    """The stacked function of a hierarchy and the layout of its output.

    Attributes
    ----------
    function : casadi.Function
        ``(u, p) -> out`` (SX).
    integrate : casadi.Function
        ``(u, dx) -> u'``, every variable's retraction stacked (SX).
    levels : tuple of LevelLayout
    nu, nx, n_params : int
        Sizes of ``u``, ``dx`` and ``p``.
    n_rows : int
        Rows of the Jacobian block.
    n_out : int
        Size of the output vector.
    n_finite : int
        Entries ``[0, n_finite)`` must be finite.
    """

    function: ca.Function
    integrate: ca.Function
    levels: tuple[LevelLayout, ...]
    nu: int
    nx: int
    n_params: int
    n_rows: int
    n_out: int
    n_finite: int


@dataclass
class _Split:
    eq: list[tuple[Row, float]]
    ineq: list[tuple[Row, float]]
    bounds: list[tuple[Row, int, ca.SX]]   # row, tangent index, the coordinate u_i


def _constant(x: ca.SX) -> float | None:
    return float(ca.evalf(x)) if x.is_constant() else None


def _merged(first: Row, second: Row) -> Row | None:
    """One bound for two one-sided bounds on a coordinate, when that is exact.

    ``dist(x, (-inf, hi])^2 + dist(x, [lo, inf))^2 == dist(x, [lo, hi])^2``
    holds whenever ``lo <= hi``; it is checked on constants only.
    """
    lo1, hi1, lo2, hi2 = (_constant(x) for x in (first.lo, first.hi, second.lo, second.hi))
    if lo1 == -np.inf and hi2 == np.inf:
        lo, hi = second.lo, first.hi
    elif hi1 == np.inf and lo2 == -np.inf:
        lo, hi = first.lo, second.hi
    else:
        return None
    lv, hv = _constant(lo), _constant(hi)
    if lv is None or hv is None or lv > hv:
        return None
    return Row("in", first.body, lo, hi, f"{first.origin} and {second.origin}")


def _split_level(level: LevelSpec, owner: dict[int, tuple[Variable, int]]) -> _Split:
    """Sort a level's rows into equalities, inequalities and variable bounds.

    An inequality row becomes a bound when its body is a coordinate ``u_i`` of
    a variable that the retraction moves as ``u_i + dx_j``, its weight is 1,
    and the level has no bound on ``dx_j`` yet (or the two merge exactly).
    """
    out = _Split([], [], [])
    bound_at: dict[int, int] = {}      # tangent coordinate -> index in out.bounds
    for row, w in zip(level.rows, level.weights):
        if row.kind == "eq":
            out.eq.append((row, float(w)))
            continue
        coord = owner.get(row.body.element_hash()) if row.body.is_symbolic() else None
        if coord is not None and w == 1.0:
            var, i = coord
            j = int(var.tangent_of[i])
            if j >= 0:
                col = var.v_offset + j
                if col not in bound_at:
                    bound_at[col] = len(out.bounds)
                    out.bounds.append((row, col, row.body))
                    continue
                merged = _merged(out.bounds[bound_at[col]][0], row)
                if merged is not None:
                    out.bounds[bound_at[col]] = (merged, col, row.body)
                    continue
        out.ineq.append((row, float(w)))
    return out


def _scaled(values: Sequence[ca.SX], sqrt_w: Sequence[float]) -> list[ca.SX]:
    return [v if s == 1.0 else s * v for v, s in zip(values, sqrt_w)]


def _jacobian(bodies: ca.SX, variables: Sequence[Variable]) -> ca.SX:
    blocks = []
    for var in variables:
        block = ca.jacobian(bodies, var.symbol)
        if not var.euclidean:
            step_map = ca.substitute(ca.jacobian(var.retraction, var.step), var.step,
                                     ca.SX.zeros(var.nv))
            block = ca.mtimes(block, step_map)
        blocks.append(block)
    return ca.horzcat(*blocks)


def build_stack(variables: Sequence[Variable], parameters: Sequence[Parameter],
                levels: Sequence[LevelSpec], name: str = "hlsp_stack") -> Stack:
    """Build the stacked SX function of a hierarchy.

    Parameters
    ----------
    variables, parameters, levels
        As declared on a :class:`~hlsp_model.Hierarchy`.
    name : str
        Name of the CasADi function.

    Returns
    -------
    Stack
    """
    u = ca.vertcat(*(v.symbol for v in variables))
    dx = ca.vertcat(*(v.step for v in variables))
    p = ca.vertcat(*(ca.vec(par.symbol) for par in parameters)) if parameters else ca.SX(0, 1)
    nu, nx = u.numel(), dx.numel()
    owner = {v.symbol[i].element_hash(): (v, i) for v in variables for i in range(v.nq)}

    splits = [_split_level(lvl, owner) for lvl in levels]
    bodies, row_w = [], []
    b_eq, lb, ub, bound_lo, bound_hi = [], [], [], [], []
    for sp in splits:
        for row, w in sp.eq + sp.ineq:
            bodies.append(row.body)
            row_w.append(np.sqrt(w))
        for row, w in sp.eq:
            b_eq.extend(_scaled([row.lo - row.body], [np.sqrt(w)]))
        for row, w in sp.ineq:
            lb.extend(_scaled([row.lo - row.body], [np.sqrt(w)]))
            ub.extend(_scaled([row.hi - row.body], [np.sqrt(w)]))
        for row, _, coord in sp.bounds:
            bound_lo.append(row.lo - coord)
            bound_hi.append(row.hi - coord)

    n_rows = len(bodies)
    if n_rows:
        jac = _jacobian(ca.vertcat(*bodies), variables)
        if any(s != 1.0 for s in row_w):
            jac = ca.mtimes(ca.diag(ca.DM(row_w)), jac)
        jac_flat = ca.vec(ca.densify(jac).T)          # row-major
    else:
        jac_flat = ca.SX(0, 1)
    blocks = [jac_flat] + [ca.vertcat(*b) if b else ca.SX(0, 1)
                           for b in (b_eq, lb, ub, bound_lo, bound_hi)]
    out = ca.vertcat(*blocks)
    function = ca.Function(name, [u, p], [out], ["u", "p"], ["hlsp"])
    integrate = ca.Function(f"{name}_integrate", [u, dx],
                            [ca.vertcat(*(v.retraction for v in variables))],
                            ["u", "dx"], ["u_next"])

    offsets = np.cumsum([0] + [b.numel() for b in blocks])
    starts = {"beq": offsets[1], "lb": offsets[2], "ub": offsets[3], "blo": offsets[4],
              "bhi": offsets[5]}
    layouts = []
    row = 0
    for lvl, sp in zip(levels, splits):
        m_eq, m_in, m_b = len(sp.eq), len(sp.ineq), len(sp.bounds)
        layouts.append(LevelLayout(
            name=lvl.name, label=lvl.label,
            eq_rows=slice(row, row + m_eq), in_rows=slice(row + m_eq, row + m_eq + m_in),
            b_eq=slice(starts["beq"], starts["beq"] + m_eq),
            lb=slice(starts["lb"], starts["lb"] + m_in),
            ub=slice(starts["ub"], starts["ub"] + m_in),
            bound_lo=slice(starts["blo"], starts["blo"] + m_b),
            bound_hi=slice(starts["bhi"], starts["bhi"] + m_b),
            bound_index=np.array([j for _, j, _ in sp.bounds], dtype=int),
            eq_origins=tuple(r.origin for r, _ in sp.eq),
            in_origins=tuple(r.origin for r, _ in sp.ineq),
            bound_origins=tuple(r.origin for r, _, _ in sp.bounds)))
        row += m_eq + m_in
        starts["beq"] += m_eq
        starts["lb"] += m_in
        starts["ub"] += m_in
        starts["blo"] += m_b
        starts["bhi"] += m_b
    return Stack(function=function, integrate=integrate, levels=tuple(layouts), nu=nu, nx=nx,
                 n_params=p.numel(), n_rows=n_rows, n_out=int(offsets[-1]),
                 n_finite=int(offsets[2]))
