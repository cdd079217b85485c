"""Constraints of a priority level: CasADi comparisons and :func:`bounded`.

A constraint is written with CasADi's comparison operators, element-wise on
vectors and matrices::

    fk(q) == target          # equality rows
    q[2] <= 0.5              # one-sided inequality rows (also >=, <, >)
    bounded(-1.0, q, 1.0)    # two-sided inequality rows

CasADi stores a comparison as an expression node (``OP_EQ``, ``OP_LE``,
``OP_LT``; ``a >= b`` is stored as ``b <= a``) with its two operands. This
module takes such expressions apart element by element and classifies every
element as a :class:`Row`: the side that depends on the unknowns becomes the
row's *body*, the other side its target or bound. Strict comparisons are
treated like non-strict ones (as in CasADi's Opti).

Python evaluates a chained comparison ``a <= x <= b`` as ``(a <= x) and
(x <= b)``, which asks CasADi for the truth value of a symbolic expression.
CasADi refuses with a generic message; importing :mod:`hlsp_model` makes that
refusal, for comparison expressions only, a :class:`ChainedComparisonError`
that points to :func:`bounded` (it still is a ``RuntimeError``, as before).
The explicit form ``(a <= x) <= b`` is detected when the level is added.

MX expressions are converted to SX by ``casadi.Function.expand`` when their
free symbols are MX symbols named like the hierarchy's variables and
parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Mapping, Sequence

import casadi as ca
import numpy as np

__all__ = ["Bounded", "bounded", "Row", "ChainedComparisonError", "rows_from_constraints",
           "to_sx"]

_COMPARISONS = (ca.OP_EQ, ca.OP_LE, ca.OP_LT)
_LOGIC = {ca.OP_NE: "!=", ca.OP_AND: "logic_and", ca.OP_OR: "logic_or", ca.OP_NOT: "logic_not"}
_BOUNDED_HINT = "write a two-sided constraint as hlsp_model.bounded(lo, expr, hi)"


class ChainedComparisonError(TypeError, RuntimeError):
    """A chained comparison such as ``a <= x <= b``; use :func:`bounded` instead."""


@dataclass(frozen=True)
class Bounded:
    """A two-sided constraint ``lo <= expr <= hi``, element-wise.

    Build it with :func:`bounded`. ``lo`` and ``hi`` are numbers, arrays or
    expressions of parameters (not of the unknowns); scalars broadcast.
    """

    lo: Any
    expr: Any
    hi: Any


def bounded(lo: Any, expr: Any, hi: Any) -> Bounded:
    """Two-sided constraint ``lo <= expr <= hi`` (element-wise).

    Parameters
    ----------
    lo, hi : float, array_like or casadi.SX
        Lower and upper bounds: numbers (``-inf`` / ``+inf`` allowed), arrays
        with one entry per element of ``expr``, or expressions of parameters.
        Scalars broadcast to every element.
    expr : casadi.SX or casadi.MX
        Expression of the hierarchy's variables (and parameters).

    Returns
    -------
    Bounded
        Pass it to :meth:`Hierarchy.add_level`, alone or in a list.

    Examples
    --------
    >>> h.add_level(bounded(-2.0, q, 2.0), name="joint limits")  # doctest: +SKIP
    """
    return Bounded(lo, expr, hi)


@dataclass(frozen=True)
class Row:
    """One scalar row of a level, after classification.

    ``kind == "eq"``: ``body == lo`` (``lo`` and ``hi`` are the same target);
    ``kind == "in"``: ``lo <= body <= hi``. ``body`` depends on the
    unknowns; ``lo`` and ``hi`` depend on parameters at most. ``origin``
    says where the row came from, for error messages.
    """

    kind: str
    body: ca.SX
    lo: ca.SX
    hi: ca.SX
    origin: str


# --------------------------------------------------------------------------- chained comparisons

def _is_comparison_expr(value: Any) -> bool:
    try:
        if isinstance(value, ca.MX):
            return any(value.is_op(op) for op in _COMPARISONS)
        if isinstance(value, ca.SX) and value.nnz() > 0:
            first = value.nz[0]
            return any(first.is_op(op) for op in _COMPARISONS)
    except RuntimeError:
        return False
    return False


def _hinting_bool(original: Callable[[Any], bool]) -> Callable[[Any], bool]:
    def __bool__(self) -> bool:
        try:
            return original(self)
        except RuntimeError as exc:
            if _is_comparison_expr(self):
                raise ChainedComparisonError(
                    "the truth value of a symbolic comparison was asked for, as Python does in a "
                    "chained comparison like `a <= x <= b` (and in `if`, `and`, `or`); "
                    f"{_BOUNDED_HINT}") from exc
            raise

    __bool__._hlsp_chained_hint = True  # type: ignore[attr-defined]
    __bool__.__doc__ = original.__doc__
    return __bool__


def _install_chained_comparison_hint() -> None:
    for cls in (ca.SX, ca.MX):
        current = cls.__bool__
        if not getattr(current, "_hlsp_chained_hint", False):
            cls.__bool__ = _hinting_bool(current)


_install_chained_comparison_hint()


# --------------------------------------------------------------------------- MX / numbers -> SX

def _numeric_to_sx(value: Any, what: str) -> ca.SX:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{what}: expected a CasADi expression or numbers, got "
                        f"{type(value).__name__}") from None
    if arr.ndim > 2:
        raise ValueError(f"{what}: numeric data must be at most 2-d, got shape {arr.shape}")
    if np.any(np.isnan(arr)):
        raise ValueError(f"{what}: contains NaN")
    return ca.SX(ca.DM(arr))


def to_sx(value: Any, symbols_by_name: Mapping[str, ca.SX], what: str) -> ca.SX:
    """Convert a constraint operand (SX, MX, DM or numbers) to SX.

    Parameters
    ----------
    value : casadi.SX, casadi.MX, casadi.DM, float or array_like
        The operand.
    symbols_by_name : mapping
        The hierarchy's variable and parameter symbols by name; MX symbols are
        matched to them by name and shape.
    what : str
        Names the culprit in error messages (level and constraint).

    Returns
    -------
    casadi.SX

    Raises
    ------
    TypeError
        For MX that uses symbols the hierarchy does not know, or that cannot be
        expanded to SX, and for unsupported types.
    """
    if isinstance(value, ca.SX):
        return value
    if isinstance(value, ca.DM):
        return ca.SX(value)
    if isinstance(value, ca.MX):
        return _mx_to_sx(value, symbols_by_name, what)
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{what}: got the Python bool {value!r}, not a CasADi comparison; the "
                        "comparison was evaluated numerically (does it use a variable?)")
    return _numeric_to_sx(value, what)


def _mx_to_sx(value: ca.MX, symbols_by_name: Mapping[str, ca.SX], what: str) -> ca.SX:
    mx_symbols = ca.symvar(value)
    sx_symbols = []
    for sym in mx_symbols:
        target = symbols_by_name.get(sym.name())
        if target is None:
            raise TypeError(
                f"{what}: MX expression uses the symbol {sym.name()!r}, which is not a variable "
                "or parameter of this hierarchy; build constraints from the SX symbols returned "
                "by Hierarchy.variable / Hierarchy.parameter (or name MX symbols like them)")
        if target.shape != sym.shape:
            raise TypeError(f"{what}: MX symbol {sym.name()!r} has shape {sym.shape}, but the "
                            f"hierarchy's {sym.name()!r} has shape {target.shape}")
        sx_symbols.append(target)
    try:
        expanded = ca.Function("hlsp_mx_to_sx", mx_symbols, [value]).expand()
    except RuntimeError as exc:
        raise TypeError(f"{what}: this MX expression cannot be converted to SX "
                        f"(casadi.Function.expand failed: {_first_line(exc)}); "
                        "build it from SX operations") from None
    return expanded(*sx_symbols)


def _first_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__


# --------------------------------------------------------------------------- parsing

@dataclass(frozen=True)
class _Relation:
    """One scalar relation before classification: ``a == b``, ``a <= b`` or ``a <= b <= c``."""

    op: str          # "eq" | "le" | "bounded"
    operands: tuple  # (a, b) or (lo, expr, hi), SX scalars
    origin: str


def _flatten(constraints: Any) -> Iterator[Any]:
    if isinstance(constraints, (list, tuple)):
        for item in constraints:
            yield from _flatten(item)
    else:
        yield constraints


def _elements(expr: ca.SX) -> list[ca.SX]:
    """Scalar elements in column-major order (structural zeros included)."""
    dense = ca.densify(expr)
    return [dense.nz[k] for k in range(dense.nnz())]


def _comparison_relations(expr: ca.SX, origin: str) -> list[_Relation]:
    out = []
    elements = _elements(expr)
    for k, el in enumerate(elements):
        where = origin if len(elements) == 1 else f"{origin}, element {k}"
        if el.is_op(ca.OP_EQ) or el.is_op(ca.OP_LE) or el.is_op(ca.OP_LT):
            a, b = el.dep(0), el.dep(1)
            if _is_comparison_expr(a) or _is_comparison_expr(b):
                raise ChainedComparisonError(
                    f"{where}: chained comparison {_short(el)}; {_BOUNDED_HINT}")
            out.append(_Relation("eq" if el.is_op(ca.OP_EQ) else "le", (a, b), where))
        elif el.is_constant():
            raise ValueError(f"{where}: the constraint does not depend on any variable (it is "
                             f"the constant {float(ca.evalf(el)):g})")
        else:
            logic = next((name for op, name in _LOGIC.items() if el.is_op(op)), None)
            if logic is not None:
                raise TypeError(f"{where}: {logic} is not supported; use ==, <=, >= or "
                                "hlsp_model.bounded")
            raise TypeError(f"{where}: {_short(el)} is not a comparison; write a constraint "
                            "with ==, <=, >= or hlsp_model.bounded(lo, expr, hi)")
    return out


def _short(el: ca.SX, limit: int = 60) -> str:
    text = str(el)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _broadcast(side: ca.SX, n: int, what: str) -> list[ca.SX]:
    elements = _elements(side)
    if len(elements) == 1:
        return elements * n
    if len(elements) != n:
        raise ValueError(f"{what}: has {len(elements)} elements, the expression has {n}")
    return elements


def _bounded_relations(c: Bounded, symbols_by_name: Mapping[str, ca.SX],
                       origin: str) -> list[_Relation]:
    expr = to_sx(c.expr, symbols_by_name, f"{origin} (bounded expression)")
    body = _elements(expr)
    lo = _broadcast(to_sx(c.lo, symbols_by_name, f"{origin} (lower bound)"), len(body),
                    f"{origin}: lower bound")
    hi = _broadcast(to_sx(c.hi, symbols_by_name, f"{origin} (upper bound)"), len(body),
                    f"{origin}: upper bound")
    out = []
    for k, (l, e, h) in enumerate(zip(lo, body, hi)):
        where = origin if len(body) == 1 else f"{origin}, element {k}"
        if _is_comparison_expr(e):
            raise ChainedComparisonError(f"{where}: the expression of bounded(lo, expr, hi) is "
                                         "itself a comparison; pass the expression alone")
        if l.is_constant() and h.is_constant():
            lv, hv = float(ca.evalf(l)), float(ca.evalf(h))
            if lv > hv:
                raise ValueError(f"{where}: lower bound {lv:g} > upper bound {hv:g}")
            if lv == math.inf or hv == -math.inf:
                raise ValueError(f"{where}: bounds [{lv:g}, {hv:g}] cannot be satisfied")
        out.append(_Relation("bounded", (l, e, h), where))
    return out


def _relations(constraint: Any, symbols_by_name: Mapping[str, ca.SX],
               origin: str) -> list[_Relation]:
    if isinstance(constraint, Bounded):
        return _bounded_relations(constraint, symbols_by_name, origin)
    if isinstance(constraint, (ca.SX, ca.MX)):
        return _comparison_relations(to_sx(constraint, symbols_by_name, origin), origin)
    if isinstance(constraint, (bool, np.bool_)):
        raise TypeError(f"{origin}: got the Python bool {constraint!r}, not a CasADi comparison; "
                        "both sides were numbers (does the constraint use a variable?)")
    if isinstance(constraint, ca.DM):
        raise ValueError(f"{origin}: a numeric (DM) value does not depend on any variable; "
                         "a constraint is a comparison of expressions of the variables")
    raise TypeError(f"{origin}: expected a CasADi comparison (==, <=, >=) or "
                    f"hlsp_model.bounded(...), got {type(constraint).__name__}")


def _zero() -> ca.SX:
    return ca.SX(0.0)


def _inf(sign: float) -> ca.SX:
    return ca.SX(sign * math.inf)


def rows_from_constraints(constraints: Any, unknowns: ca.SX, known_symbols: set[int],
                          symbols_by_name: Mapping[str, ca.SX], label: str) -> list[Row]:
    """Parse the constraints of one level into classified scalar rows.

    Parameters
    ----------
    constraints : comparison, Bounded or (nested) list of them
        What the user passed to :meth:`Hierarchy.add_level`.
    unknowns : casadi.SX
        Column of all variable symbols declared so far.
    known_symbols : set of int
        ``element_hash`` of every variable and parameter symbol.
    symbols_by_name : mapping
        Variable and parameter symbols by name (for MX conversion).
    label : str
        The level, as named in error messages.

    Returns
    -------
    list of Row
        In the order given, element-wise in column-major order.

    Raises
    ------
    TypeError, ValueError, ChainedComparisonError
        Messages name the level, the constraint and the element.
    """
    items = list(_flatten(constraints))
    if not items:
        raise ValueError(f"{label}: no constraints given")
    rows: list[Row] = []
    for c_idx, constraint in enumerate(items, start=1):
        origin = f"{label}, constraint {c_idx}" if len(items) > 1 else label
        relations = _relations(constraint, symbols_by_name, origin)
        _check_symbols(relations, known_symbols, origin)
        rows.extend(_classify(relations, unknowns))
    return rows


def _check_symbols(relations: Sequence[_Relation], known: set[int], origin: str) -> None:
    if not relations:
        return
    everything = ca.vertcat(*(x for r in relations for x in r.operands))
    for sym in ca.symvar(everything):
        if sym.element_hash() not in known:
            raise ValueError(f"{origin}: uses the symbol {sym.name()!r}, which is neither a "
                             "variable nor a parameter of this hierarchy")


def _classify(relations: Sequence[_Relation], unknowns: ca.SX) -> list[Row]:
    flat = [x for r in relations for x in r.operands]
    depends = ca.which_depends(ca.vertcat(*flat), unknowns, 1, True)
    rows = []
    pos = 0
    for rel in relations:
        dep = depends[pos:pos + len(rel.operands)]
        pos += len(rel.operands)
        if rel.op == "bounded":
            lo, body, hi = rel.operands
            if dep[0] or dep[2]:
                raise ValueError(f"{rel.origin}: the bounds of bounded(lo, expr, hi) must not "
                                 "depend on the variables (only on parameters)")
            if not dep[1]:
                raise ValueError(f"{rel.origin}: the constraint does not depend on any variable")
            rows.append(Row("in", body, lo, hi, rel.origin))
            continue
        a, b = rel.operands
        if not (dep[0] or dep[1]):
            raise ValueError(f"{rel.origin}: the constraint does not depend on any variable")
        if dep[0] and dep[1]:
            body, other, body_left = a - b, _zero(), True
        elif dep[0]:
            body, other, body_left = a, b, True
        else:
            body, other, body_left = b, a, False
        if rel.op == "eq":
            if other.is_constant() and not math.isfinite(float(ca.evalf(other))):
                raise ValueError(f"{rel.origin}: the target of an equality must be finite")
            rows.append(Row("eq", body, other, other, rel.origin))
        elif body_left:          # body <= other
            rows.append(Row("in", body, _inf(-1.0), other, rel.origin))
        else:                    # other <= body
            rows.append(Row("in", body, other, _inf(1.0), rel.origin))
    return rows
