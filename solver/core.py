"""The entry point :func:`solve`: the compiled core, else the numpy solver.

Same signature and :class:`~solver.result.Result` as :func:`solver.nipm.solve` (the
numpy solver, the reference). A solve with method auto / nf / ls, cold or
warm-started, with or without multipliers, runs as ONE compiled call
(:func:`solver.jit_nipm.solve_packed_ipm`: standard form, the level loop, the interior
point of each level (Mehrotra's predictor-corrector in the Newton form of rule (28), the
refinement, the crossover at the cap, the retry), the warm-started refinement, virtual
level, nullspace updates, inactive set, the result's residuals and multipliers). What it
does not take goes to the numpy solver: snf and invalid arguments (``"cold"``), invalid
values (``"invalid"``: the numpy solver gives the message), and the rare solve where
NNLS reaches its iteration cap (scipy raises there) or the normal equations do not
factorise (``"nnls"``, ``"factorization"``). :data:`FALLBACKS` counts why. The compiled
twins of the numpy modules are ``solver/jit_*.py``, one per module, with the same names.

Which path runs: the compiled one when numba is installed and not disabled
(``NUMBA_DISABLE_JIT=1``), unless ``HLSP_COMPILED=0``; ``HLSP_COMPILED=1`` runs the
twins even as plain Python (for debugging them). The first call compiles them (about
three minutes on a 2-core machine, once per machine and source version:
numba's cache, see :mod:`solver.jit`); if that fails, one warning is logged and the
numpy solver serves every call.
"""

from __future__ import annotations

import logging
import os
import time

import numpy as np

from . import nipm
from .jit import JIT_ENABLED
from .jit_nipm import solve_packed_ipm as solve_packed   # the whole solve
from .level import Level, validate_levels
from .options import Options
from .result import Result
from .threads import limit_blas_threads
from .packed import PackedLevels, PackedResult, PackedWarmStart
from .warm_start import WarmStart

__all__ = ["solve", "FALLBACKS", "compiled_path_enabled", "solve_packed_tick"]

log = logging.getLogger(__name__)

#: why solves went to the numpy solver (counts since import)
FALLBACKS = {"cold": 0, "nnls": 0, "factorization": 0, "invalid": 0, "disabled": 0}
_BROKEN = []  # the exception of a failed compile, if any


def compiled_path_enabled() -> bool:
    """Whether warm-started solves try the compiled path (see the module docstring)."""
    flag = os.environ.get("HLSP_COMPILED", "").strip()
    if flag == "0" or _BROKEN:
        return False
    return flag == "1" or JIT_ENABLED


_REASON = {2: "nnls", 4: "invalid", 5: "factorization"}
_METHOD = {"auto": 0, "nf": 1, "ls": 2}
_DEFAULT = Options()


def _ok(a, shape):
    return type(a) is np.ndarray and a.dtype == np.float64 and a.shape == shape


def _plain(levels, n) -> bool:
    """Every level a Level of float64 arrays with the right shapes (then the values are
    checked inside the compiled call, status 4): no conversion, no copy needed."""
    for lv in levels:
        if type(lv) is not Level:
            return False
        A = lv.A_eq
        if A is not None:
            if not (type(A) is np.ndarray and A.ndim == 2 and _ok(A, (A.shape[0], n))
                    and _ok(lv.b_eq, (A.shape[0],))):
                return False
        elif lv.b_eq is not None:
            return False
        A = lv.A_in
        if A is not None:
            if not (type(A) is np.ndarray and A.ndim == 2 and _ok(A, (A.shape[0], n))
                    and _ok(lv.lb, (A.shape[0],)) and _ok(lv.ub, (A.shape[0],))):
                return False
        elif lv.lb is not None or lv.ub is not None:
            return False
        if lv.x_lb is not None or lv.x_ub is not None:
            if not (_ok(lv.x_lb, (n,)) and _ok(lv.x_ub, (n,))):
                return False
    return True


def pack(levels, n):
    """The levels as the compiled call's packed arrays (one pass, few numpy calls)."""
    L = len(levels)
    Aeq, beq, Ain, lb, ub = [], [], [], [], []
    eq_off, in_off = [0], [0]
    x_lb = np.full((L, n), -np.inf)
    x_ub = np.full((L, n), np.inf)
    has_x = np.zeros(L, np.bool_)
    for k, lv in enumerate(levels):
        if lv.A_eq is not None:
            Aeq.append(lv.A_eq); beq.append(lv.b_eq)
            eq_off.append(eq_off[-1] + lv.A_eq.shape[0])
        else:
            eq_off.append(eq_off[-1])
        if lv.A_in is not None:
            Ain.append(lv.A_in); lb.append(lv.lb); ub.append(lv.ub)
            in_off.append(in_off[-1] + lv.A_in.shape[0])
        else:
            in_off.append(in_off[-1])
        if lv.x_lb is not None:
            x_lb[k] = lv.x_lb
            x_ub[k] = lv.x_ub
            has_x[k] = True
    z2, z1 = _Z2.get(n), _Z1
    if z2 is None:
        z2 = _Z2[n] = np.zeros((0, n))
    return ((np.concatenate(Aeq) if Aeq else z2), (np.concatenate(beq) if beq else z1),
            np.array(eq_off, np.int64), (np.concatenate(Ain) if Ain else z2),
            (np.concatenate(lb) if lb else z1), (np.concatenate(ub) if ub else z1),
            np.array(in_off, np.int64), x_lb, x_ub, has_x)


_Z2: dict = {}
_Z1 = np.zeros(0)
_ZI = np.zeros(0, np.int64)


_NO_WARM = (0, np.zeros(0, np.int64), np.zeros(1, np.int64), np.zeros(0, np.int64),
            np.zeros(1, np.int64))


def pack_warm(ws: WarmStart | None):
    if ws is None:
        return _NO_WARM
    def flat(parts):
        off = [0]
        keep = []
        for q in parts:
            if q.size:
                keep.append(q)
            off.append(off[-1] + q.size)
        return (np.concatenate(keep) if keep else _ZI), np.array(off, np.int64)
    s, so = flat(ws.saturated)
    v, vo = flat(ws.violated)
    return len(ws.saturated), s, so, v, vo


@limit_blas_threads
def solve(levels, method="auto", options=None, n=None, warm_start=None) -> Result:
    """Solve a hierarchical least-squares program.

    Parameters, returns and errors are those of :func:`solver.nipm.solve` (the numpy
    solver, the reference); a warm-started solve takes the compiled path first (see the
    module docstring).

    Parameters
    ----------
    levels : list of Level
    method : {"auto", "nf", "ls", "snf"}
    options : Options, optional
    n : int, optional
    warm_start : WarmStart, optional

    Returns
    -------
    Result
    """
    options = _DEFAULT if options is None else options
    if (method not in _METHOD or not isinstance(options, Options)
            or not (warm_start is None or isinstance(warm_start, WarmStart))):
        FALLBACKS["cold"] += 1   # snf, invalid arguments: the numpy solver
        return nipm.solve.__wrapped__(levels, method, options, n, warm_start)
    if not compiled_path_enabled():
        FALLBACKS["disabled"] += 1
        return nipm.solve.__wrapped__(levels, method, options, n, warm_start)
    t0 = time.perf_counter()
    levels_v = levels if (n is not None and _plain(levels, n)) else None
    if levels_v is None:       # the full validation (conversions, messages)
        levels_v, n = validate_levels(levels, n)
    packed = PackedLevels(n, *pack(levels_v, n), names=[lv.name for lv in levels_v],
                          has_eq=[lv.A_eq is not None for lv in levels_v],
                          has_in=[lv.A_in is not None for lv in levels_v])
    return _solve_compiled(packed, method, options, warm_start, levels, t0)


@limit_blas_threads
def solve_packed_levels(packed: PackedLevels, method: str = "auto",
                        options: Options | None = None,
                        warm_start: WarmStart | None = None) -> Result:
    """:func:`solve` of levels already packed (:class:`solver.packed.PackedLevels`,
    float64 arrays of the right shapes): no ``Level`` objects, no validation or packing
    on the compiled path (its call checks the values; invalid ones, and whatever the
    compiled path does not take, go to the numpy solver with the levels as ``Level``
    views, which names the problem)."""
    options = _DEFAULT if options is None else options
    if (method not in _METHOD or not isinstance(options, Options)
            or not (warm_start is None or isinstance(warm_start, WarmStart))
            or not compiled_path_enabled()):
        return solve(packed.levels(), method, options, packed.n, warm_start)
    return _solve_compiled(packed, method, options, warm_start, None, time.perf_counter())


def solve_packed_tick(packed: PackedLevels, radius: float, scale: np.ndarray | None = None,
                      method: str = "auto", options: Options | None = None,
                      warm_start: WarmStart | None = None) -> tuple[Result, np.ndarray]:
    """:func:`solve_packed_levels` of ``packed.with_trust_region(radius, scale)`` and
    ``packed.objectives_at(result.x)``, the model's prediction, by one compiled call (a
    control tick of :class:`solver.sequential.Controller`; the same answer and
    objectives as the two calls). The caller limits the BLAS threads.

    Returns
    -------
    tuple
        The :class:`~solver.result.Result` and the objectives of ``packed``'s levels at
        its ``x``.
    """
    options = _DEFAULT if options is None else options
    if (method not in _METHOD or not isinstance(options, Options)
            or not (warm_start is None or isinstance(warm_start, WarmStart))
            or not compiled_path_enabled()):
        res = solve(packed.with_trust_region(radius, scale).levels(), method, options,
                    packed.n, warm_start)
        return res, packed.objectives_at(res.x)
    t0 = time.perf_counter()
    if scale is not None:
        half = radius * scale
    else:   # the same box as the last tick's (the call only reads it)
        half = _HALF.get((packed.n, radius))
        if half is None:
            if len(_HALF) > 8:
                _HALF.clear()
            half = _HALF[packed.n, radius] = np.full(packed.n, float(radius))
    res, f_pred = _call_compiled(packed, method, options, warm_start, None, t0, half,
                                 (radius, scale))
    if f_pred is None:   # the numpy solver took it
        f_pred = packed.objectives_at(res.x)
    return res, f_pred


_HALF: dict = {}   # (n, radius): the trust region's half widths, without a scale


def _solve_compiled(packed: PackedLevels, method, options, warm_start, levels, t0) -> Result:
    """The compiled call on packed levels, the numpy solver where it cannot finish."""
    return _call_compiled(packed, method, options, warm_start, levels, t0)[0]


def _call_compiled(packed: PackedLevels, method, options, warm_start, levels, t0,
                   tr_half=None, trust_region=None) -> tuple[Result, np.ndarray | None]:
    """:func:`_solve_compiled`, with the trust-region level when ``tr_half`` is given
    (:func:`solve_packed_tick`); returns the result and the prediction the call made
    (None without a trust region or when the numpy solver took the solve)."""
    n = packed.n
    opt = _OPT if options is _DEFAULT else _options_array(options)
    warm = warm_start._packed if type(warm_start) is PackedWarmStart else pack_warm(warm_start)
    try:
        fout, iout = solve_packed(n, *packed.arrays(), *warm, _METHOD[method], opt,
                                  _Z1 if tr_half is None else tr_half)
    except Exception as exc:  # a compile failure (numba, LAPACK symbols): numpy from now on
        _BROKEN.append(exc)
        log.warning("solver: the compiled core failed (%s: %s); the numpy solver takes "
                    "every solve from now on", type(exc).__name__, exc)
        return nipm.solve.__wrapped__(_levels_of(packed, levels, trust_region), method,
                                      options, n, warm_start), None
    if iout[0] != 0:           # 4: invalid values: the numpy solver raises the message
        FALLBACKS[_REASON[int(iout[0])]] += 1
        return nipm.solve.__wrapped__(_levels_of(packed, levels, trust_region), method,
                                      options, n, warm_start), None
    f_pred = None
    if trust_region is not None:   # the prediction closes fout (solver.jit_nipm)
        cut = fout.size - len(packed)
        fout, f_pred = fout[:cut], fout[cut:]
    return PackedResult(packed, fout, iout, time.perf_counter() - t0, options.max_iter,
                        options.multipliers, trust_region), f_pred


def _levels_of(packed: PackedLevels, levels, trust_region) -> list:
    """The ``Level`` list the numpy solver takes in place of the compiled call."""
    if levels is not None:
        return levels
    if trust_region is not None:
        return packed.with_trust_region(*trust_region).levels()
    return packed.levels()


def _options_array(options: Options) -> np.ndarray:
    """The options as the compiled call reads them (solver.jit_ipm.OPT's order)."""
    return np.array([options.tol, options.tol_complementarity, options.activation_threshold,
                     options.rank_tol, options.regularization, options.fraction_to_boundary,
                     options.polish_trigger, options.max_iter, 1.0 if options.polish else 0.0,
                     1.0 if options.multipliers else 0.0])


_OPT = _options_array(_DEFAULT)   # (writeable: a read-only array is another type to numba)
