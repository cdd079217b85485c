"""A linearised hierarchy as packed arrays: the form the compiled core takes.

:class:`PackedLevels` holds every level's rows stacked (``A_eq``, ``b_eq`` with level
offsets ``eq_off``; ``A_in``, ``lb``, ``ub`` with ``in_off``; per-level bounds ``x_lb``,
``x_ub`` of shape ``(L, n)`` and ``has_x``), the layout of
:func:`solver.jit_nipm.solve_packed_ipm`. It is a sequence of :class:`~solver.level.Level`
(views into the arrays, built on first access), so that it goes wherever a list of
levels goes; the real-time controller (:class:`solver.sequential.Controller`) keeps it
packed from the linearisation to the compiled solve: the trust-region level is prepended
on the arrays (:meth:`PackedLevels.with_trust_region`), the objectives at ``dx = 0`` and
at the step are computed for all levels at once (:meth:`PackedLevels.objectives_at_zero`,
:meth:`PackedLevels.objectives_at`), and :func:`solve_packed_levels` hands the arrays
to the compiled core without building or validating ``Level`` objects.
"""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np

from . import core
from .jit_packed import objectives_packed, trust_region_packed
from .level import Level
from .options import Options
from .result import LevelMultipliers, LevelResult, Result
from .warm_start import WarmStart

__all__ = ["PackedLevels", "PackedResult", "PackedWarmStart", "compiled_glue", "pack_levels",
           "solve_packed_levels"]


class PackedLevels(Sequence):
    """Levels as stacked arrays (see the module docstring).

    Parameters
    ----------
    n : int
        Number of variables.
    A_eq, b_eq, eq_off : numpy.ndarray
        Equality rows of all levels, ``(m_eq, n)`` and ``(m_eq,)``, level ``k``'s in
        ``eq_off[k]:eq_off[k + 1]``.
    A_in, lb, ub, in_off : numpy.ndarray
        Inequality rows, the same way.
    x_lb, x_ub : numpy.ndarray
        ``(L, n)`` bounds per level (``-inf`` / ``inf`` where none).
    has_x : numpy.ndarray
        ``(L,)`` bool: the level has bounds.
    names : sequence of str or None
        Level names.

    The arrays must be float64 (``eq_off``, ``in_off`` int64), C-contiguous, finite
    where :class:`~solver.level.Level` requires it; nothing is copied or checked here
    (the compiled call checks the values, and the numpy solver, which any invalid
    problem falls back to, names the level and field). The packing of
    :mod:`hlsp_model` hands over the objectives at ``dx = 0`` it computed with the arrays
    (:meth:`objectives_at_zero` returns them): change the arrays of such an object and
    its objectives at zero are not recomputed.
    """

    __slots__ = ("n", "A_eq", "b_eq", "eq_off", "A_in", "lb", "ub", "in_off", "x_lb", "x_ub",
                 "has_x", "names", "has_eq", "has_in", "_levels", "_f0")

    def __init__(self, n, A_eq, b_eq, eq_off, A_in, lb, ub, in_off, x_lb, x_ub, has_x,
                 names=None, has_eq=None, has_in=None) -> None:
        self.n = int(n)
        self.A_eq, self.b_eq, self.eq_off = A_eq, b_eq, eq_off
        self.A_in, self.lb, self.ub, self.in_off = A_in, lb, ub, in_off
        self.x_lb, self.x_ub, self.has_x = x_lb, x_ub, has_x
        L = len(eq_off) - 1
        self.names = tuple(names) if names is not None else (None,) * L
        # whether a level has an A_eq (A_in) block at all, rows or none (default: rows)
        self.has_eq = has_eq
        self.has_in = has_in
        self._levels: list[Level] | None = None
        # the objectives at dx = 0 when the maker computed them (hlsp_model's packing)
        self._f0: np.ndarray | None = None

    def _blocks(self) -> tuple[list, list]:
        e, i = self.eq_off.tolist(), self.in_off.tolist()
        L = len(e) - 1
        he = [e[k + 1] > e[k] for k in range(L)] if self.has_eq is None else list(self.has_eq)
        hi = [i[k + 1] > i[k] for k in range(L)] if self.has_in is None else list(self.has_in)
        return he, hi

    # ------------------------------------------------------------------ sequence of Level

    def __len__(self) -> int:
        return len(self.eq_off) - 1

    def __getitem__(self, k):
        return self.levels()[k]

    def __iter__(self):
        return iter(self.levels())

    def levels(self) -> list[Level]:
        """The levels as :class:`~solver.level.Level` objects (views into the arrays)."""
        if self._levels is None:
            out = []
            e, i = self.eq_off.tolist(), self.in_off.tolist()
            he, hi = self._blocks()
            for k, name in enumerate(self.names):
                lvl = Level(name=name)
                if he[k]:
                    lvl.A_eq, lvl.b_eq = self.A_eq[e[k]:e[k + 1]], self.b_eq[e[k]:e[k + 1]]
                if hi[k]:
                    lvl.A_in = self.A_in[i[k]:i[k + 1]]
                    lvl.lb, lvl.ub = self.lb[i[k]:i[k + 1]], self.ub[i[k]:i[k + 1]]
                if self.has_x[k]:
                    lvl.x_lb, lvl.x_ub = self.x_lb[k], self.x_ub[k]
                out.append(lvl)
            self._levels = out
        return self._levels

    def arrays(self) -> tuple:
        """The arguments of :func:`solver.jit_nipm.solve_packed_ipm` after ``n``."""
        return (self.A_eq, self.b_eq, self.eq_off, self.A_in, self.lb, self.ub, self.in_off,
                self.x_lb, self.x_ub, self.has_x)

    # ------------------------------------------------------------------ objectives

    def _sums(self, sq: np.ndarray, off: np.ndarray) -> np.ndarray:
        """Per-level sums of ``sq`` over the segments ``off`` (each summed on its own)."""
        L = len(off) - 1
        if sq.size == 0:
            return np.zeros(L)
        s = np.add.reduceat(np.append(sq, 0.0), off[:-1])
        s[off[1:] == off[:-1]] = 0.0
        return s

    def objectives_at_zero(self) -> np.ndarray:
        """Every level's objective at ``dx = 0`` (see :mod:`solver.level_model`)."""
        if self._f0 is not None:
            return self._f0.copy()
        if compiled_glue():
            return objectives_packed(*self.arrays(), _Z1, True)
        f = self._sums(self.b_eq * self.b_eq, self.eq_off)
        if self.lb.size:
            d = np.maximum(self.lb, 0.0) + np.minimum(self.ub, 0.0)
            f += self._sums(d * d, self.in_off)
        if self.has_x.any():
            d = np.maximum(self.x_lb, 0.0) + np.minimum(self.x_ub, 0.0)
            f += np.einsum("ij,ij->i", d, d)
        return f

    def objectives_at(self, dx: np.ndarray) -> np.ndarray:
        """Every level's objective at the step ``dx`` (its first-order model)."""
        if compiled_glue() and dx.dtype == np.float64 and dx.shape == (self.n,):
            return objectives_packed(*self.arrays(), dx, False)
        e = self.A_eq @ dx - self.b_eq
        f = self._sums(e * e, self.eq_off)
        if self.lb.size:
            a = self.A_in @ dx
            d = np.maximum(self.lb - a, 0.0) + np.maximum(a - self.ub, 0.0)
            f += self._sums(d * d, self.in_off)
        if self.has_x.any():
            d = np.maximum(self.x_lb - dx, 0.0) + np.maximum(dx - self.x_ub, 0.0)
            f += np.einsum("ij,ij->i", d, d)
        return f

    # ------------------------------------------------------------------ trust region

    def with_trust_region(self, radius: float, scale: np.ndarray | None = None) -> "PackedLevels":
        """:func:`solver.sequential.with_trust_region` on the arrays: level 0 the box
        ``|dx_i| <= radius scale_i``, the first level's bounds that can be met within it
        merged into it (the tighter wins)."""
        n = self.n
        half = np.full(n, float(radius)) if scale is None else radius * scale
        if compiled_glue():
            e, g, x_lb, x_ub, has_x = trust_region_packed(self.eq_off, self.in_off, self.x_lb,
                                                          self.x_ub, self.has_x, half)
            return PackedLevels(n, self.A_eq, self.b_eq, e, self.A_in, self.lb, self.ub, g,
                                x_lb, x_ub, has_x, ("trust region",) + self.names,
                                *self._prepend_blocks())
        lo, up = -half, half
        x_lb = np.empty((len(self) + 1, n))
        x_ub = np.empty_like(x_lb)
        x_lb[1:], x_ub[1:] = self.x_lb, self.x_ub
        has_x = np.concatenate(([True], self.has_x))
        if len(self) and self.has_x[0]:
            blo, bup = self.x_lb[0], self.x_ub[0]
            ok = (blo <= up) & (bup >= lo)
            lo = np.where(ok, np.maximum(lo, blo), lo)
            up = np.where(ok, np.minimum(up, bup), up)
            x_lb[1] = np.where(ok, -np.inf, blo)
            x_ub[1] = np.where(ok, np.inf, bup)
            has_x[1] = bool(np.isfinite(x_lb[1]).any() or np.isfinite(x_ub[1]).any())
            if not has_x[1]:
                x_lb[1], x_ub[1] = -np.inf, np.inf
        x_lb[0], x_ub[0] = lo, up
        return PackedLevels(n, self.A_eq, self.b_eq, np.concatenate(([0], self.eq_off)),
                            self.A_in, self.lb, self.ub, np.concatenate(([0], self.in_off)),
                            x_lb, x_ub, has_x, ("trust region",) + self.names,
                            *self._prepend_blocks())

    def _prepend_blocks(self) -> tuple:
        """``has_eq``, ``has_in`` with the trust-region level (no rows) in front."""
        if self.has_eq is None and self.has_in is None:
            return None, None
        he, hi = self._blocks()
        return (False, *he), (False, *hi)


def pack_levels(levels: Sequence[Level], n: int) -> PackedLevels:
    """Pack validated levels (float64 arrays of the right shapes, see
    :func:`solver.level.validate_levels`)."""
    return PackedLevels(n, *core.pack(levels, n), names=[lv.name for lv in levels],
                        has_eq=[lv.A_eq is not None for lv in levels],
                        has_in=[lv.A_in is not None for lv in levels])


def solve_packed_levels(packed: PackedLevels, method: str = "auto",
                        options: Options | None = None,
                        warm_start: WarmStart | None = None) -> Result:
    """:func:`solver.solve` of packed levels: the same answer and
    :class:`~solver.result.Result`, without ``Level`` objects on the compiled path
    (see :func:`solver.core.solve_packed_levels`)."""
    return core.solve_packed_levels(packed, method, options, warm_start)


class PackedResult(Result):
    """A :class:`~solver.result.Result` decoded from the compiled call's two arrays
    (layout: :mod:`solver.jit_nipm`): ``x``, the status, the iteration count and the
    warm-start record at once, ``levels`` (and a capped solve's message) on first
    access."""

    def __init__(self, packed: PackedLevels, fout: np.ndarray, iout: np.ndarray,
                 elapsed: float, max_iter: int = 20, multipliers: bool = False,
                 trust_region: tuple | None = None) -> None:
        # trust_region = (radius, scale): the call prepended that level to ``packed``
        # (solver.core.solve_packed_tick); the levels it solved are made on first need
        n = packed.n
        L = len(packed) + (trust_region is not None)
        r = int(iout[-1])    # the warm-start record after the level lists (jit_nipm)
        m, its, capped, n_s, n_v = iout[r:r + 5].tolist()
        a = r + 5
        s, so = iout[a:a + n_s], iout[a + n_s:a + n_s + m + 1]
        a += n_s + m + 1
        v, vo = iout[a:a + n_v], iout[a + n_v:a + n_v + m + 1]
        self.x = fout[:n]
        self.success = capped == 0
        self.status = "solved" if capped == 0 else "max_iter"
        self.iterations, self.time = its, elapsed
        self._packed, self._fout, self._iout, self._max_iter = packed, fout, iout, max_iter
        self._trust_region = trust_region
        self.multipliers = _multipliers(self._solved(), fout) if multipliers else None
        self.warm_start = PackedWarmStart((m, s, so, v, vo))
        if capped == 0:
            self.message = f"solved {L} levels in {its} Newton iterations"

    def _solved(self) -> PackedLevels:
        """The levels the call solved (the trust-region level prepended, if it was)."""
        if self._trust_region is not None:
            self._packed = self._packed.with_trust_region(*self._trust_region)
            self._trust_region = None
        return self._packed

    def __getattr__(self, name):
        if name == "levels":
            self.levels = self._decode_levels()
            return self.levels
        if name == "message":   # nipm._make_result's wording
            capped = [k + 1 for k, lr in enumerate(self.levels) if lr.status == "max_iter"]
            self.message = (f"levels {capped} stopped at the iteration cap ({self._max_iter}); "
                            "their optimality is not certified")
            return self.message
        raise AttributeError(name)

    def _decode_levels(self) -> list[LevelResult]:
        packed, fout, iout = self._solved(), self._fout, self._iout
        L, n = len(packed), packed.n
        ints = iout.tolist()
        eq_off, in_off, has_x = packed.eq_off.tolist(), packed.in_off.tolist(), packed.has_x
        he, hi = packed._blocks()
        out = []
        p, q = 2, n + 2 * L
        for k in range(L):
            lr = LevelResult(name=packed.names[k])
            st, form, nr, nv, its = ints[p:p + 5]
            p += 5
            lr.n_remaining, lr.n_virtual, lr.iterations = nr, nv, its
            lr.kkt_norm = float(fout[n + k])
            lr.f = float(fout[n + L + k])
            if st:
                lr.status, lr.method = _STATUS[st], _NAMES[form]
            arrs = []
            for _ in range(5):
                c = ints[p]
                arrs.append(iout[p + 1:p + 1 + c] if c >= 0 else None)
                p += 1 + max(c, 0)
            lr.active_eq, lr.active_in, lr.active_bounds = arrs[0], arrs[1], arrs[2]
            me, mi = eq_off[k + 1] - eq_off[k], in_off[k + 1] - in_off[k]
            if he[k]:
                lr.eq_residual = fout[q:q + me]
            q += me
            if hi[k]:
                lr.in_violation = fout[q:q + mi]
            q += mi
            if has_x[k]:
                lr.bound_violation = fout[q:q + n]
                q += n
            out.append(lr)
        return out


def _multipliers(packed: PackedLevels, fout: np.ndarray) -> list:
    """The per-level :class:`~solver.result.LevelMultipliers` at the end of ``fout``
    (layout: :mod:`solver.jit_nipm`); None for a skipped level."""
    L, n = len(packed), packed.n
    sizes = [(int(packed.eq_off[j + 1] - packed.eq_off[j]),
              int(packed.in_off[j + 1] - packed.in_off[j]), n if packed.has_x[j] else 0)
             for j in range(L)]
    per_level = [sum(sz) for sz in sizes]
    start = fout.size - L - sum(sum(per_level[:k]) for k in range(L))
    flags, p = fout[start:start + L], start + L
    out = []
    for k in range(L):
        if not flags[k]:
            out.append(None)
            continue
        lm = LevelMultipliers(eq=[], inequality=[], bounds=[])
        for j in range(k):
            me, mi, mb = sizes[j]
            lm.eq.append(fout[p:p + me].copy())
            lm.inequality.append(fout[p + me:p + me + mi].copy())
            lm.bounds.append(fout[p + me + mi:p + me + mi + mb].copy())
            p += me + mi + mb
        out.append(lm)
    return out


class PackedWarmStart(WarmStart):
    """A :class:`~solver.warm_start.WarmStart` kept in the compiled call's layout
    ``(levels, s, so, v, vo)``; the per-level lists on first access."""

    def __init__(self, packed: tuple) -> None:
        self._packed = packed

    def __getattr__(self, name):
        if name in ("saturated", "violated"):
            m, s, so, v, vo = self._packed
            self.saturated = [s[so[k]:so[k + 1]] for k in range(m)]
            self.violated = [v[vo[k]:vo[k + 1]] for k in range(m)]
            return getattr(self, name)
        raise AttributeError(name)


def compiled_glue() -> bool:
    """Whether the packed helpers run compiled (:mod:`solver.jit_packed`): numba
    compiles (not ``NUMBA_DISABLE_JIT``), ``HLSP_COMPILED`` was not ``0`` when this
    module was imported, and no compile failed (see
    :func:`solver.core.compiled_path_enabled`); otherwise their numpy versions run."""
    return _GLUE and not core._BROKEN


_GLUE = core.JIT_ENABLED and os.environ.get("HLSP_COMPILED", "").strip() != "0"





_Z1 = np.zeros(0)
_NAMES = ("nf", "ls")
_STATUS = (None, "converged", "max_iter")
