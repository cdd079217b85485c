"""A compiled hierarchy: one stacked evaluation per step, the HLSP as ``solver.Level``.

:class:`CompiledHierarchy` evaluates the stacked function of
:mod:`hlsp_model.stacked` (CasADi's SX virtual machine, or a compiled shared
library from :mod:`hlsp_model.codegen`) through ``casadi.Function.buffer()``
on preallocated numpy arrays, and turns the output into one
:class:`solver.Level` per priority level.
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import casadi as ca
import numpy as np

from solver import Level
from solver.jit_packed import pack_stacked
from solver.packed import PackedLevels, compiled_glue

from .codegen import CompiledFunction, compile_function
from .stacked import Curvature, LevelLayout, Stack, build_curvature, build_stack

if TYPE_CHECKING:  # pragma: no cover
    from solver.sequential import CurvatureWeights, SequentialResult

    from .hierarchy import Hierarchy, Parameter
    from .sequential import HierarchyController

__all__ = ["CompiledHierarchy", "VariableInfo", "CURVATURE_CODEGEN_LIMIT"]

log = logging.getLogger(__name__)

#: the second-order function is compiled to C (with code generation on) only up to this
#: many instructions; above, its C takes minutes to compile (third derivatives: 230 000
#: instructions, 6 MB of C and 150-210 s of gcc -O1 for the 204-unknown cart-pole and
#: for Talos) while CasADi's SX virtual machine evaluates it in about 2 ms
CURVATURE_CODEGEN_LIMIT = 50_000


@dataclass(frozen=True)
class VariableInfo:
    """Where a variable sits in the stacked unknown and tangent step.

    Attributes
    ----------
    name : str
    q : slice
        Its coordinates in ``u``.
    v : slice
        Its coordinates in the tangent step ``dx``.
    euclidean : bool
        True when its retraction is ``q + dv``.
    """

    name: str
    q: slice
    v: slice
    euclidean: bool


class _Evaluator:
    """One casadi.Function bound to preallocated input and output arrays."""

    def __init__(self, function: ca.Function, inputs: Sequence[np.ndarray], n_out: int) -> None:
        self.function = function
        self.out = np.zeros(n_out)
        self._buffer, self._call = function.buffer()
        for i, arr in enumerate(inputs):
            self._buffer.set_arg(i, memoryview(arr))
        self._buffer.set_res(0, memoryview(self.out))

    def __call__(self) -> np.ndarray:
        self._call()
        if self._buffer.ret() != 0:
            raise RuntimeError(f"evaluation of {self.function.name()!r} failed "
                               f"(return code {self._buffer.ret()})")
        return self.out


class CompiledHierarchy:
    """The evaluable form of a :class:`~hlsp_model.Hierarchy`.

    Build it with :meth:`Hierarchy.compile`. Not thread-safe: each instance
    owns its evaluation buffers.

    Attributes
    ----------
    nu : int
        Size of the stacked unknown ``u``.
    nx : int
        Size of the tangent step ``dx`` (the number of columns of every level).
    variables : dict of str to VariableInfo
    parameters : dict of str to tuple
        Expected numpy shape of every parameter.
    level_names : tuple of str
    backend : str
        ``"compiled"`` (C code) or ``"sx"`` (CasADi's SX virtual machine).
    codegen : CompiledFunction or None
        Details of the compiled library (path, cache hit, compile time).
    function : casadi.Function
        The function evaluated, ``(u, p) -> stacked output``.
    sx_function : casadi.Function
        Its SX form.
    """

    def __init__(self, hierarchy: "Hierarchy", codegen: bool | str = False,
                 cache_dir: str | os.PathLike | None = None, flags: Sequence[str] | None = None,
                 compiler: str | None = None) -> None:
        variables = hierarchy.variables
        self._params: tuple["Parameter", ...] = hierarchy.parameters
        self._stack: Stack = build_stack(variables, self._params, hierarchy.levels)
        st = self._stack
        self.nu, self.nx = st.nu, st.nx
        self.variables = {v.name: VariableInfo(v.name, v.q_slice, v.v_slice, v.euclidean)
                          for v in variables}
        self.parameters = {p.name: p.shape for p in self._params}
        self.level_names = tuple(lay.name for lay in st.levels)
        self._column_names = [f"{v.name}[{j}]" if v.nv > 1 else v.name
                              for v in variables for j in range(v.nv)]
        self._coordinate_names = [f"{v.name}[{i}]" if v.nq > 1 else v.name
                                  for v in variables for i in range(v.nq)]

        self.sx_function = st.function
        self.codegen: CompiledFunction | None = None
        self._codegen_args = (codegen, cache_dir, flags, compiler)
        if codegen:
            self.codegen = compile_function(st.function, cache_dir=cache_dir, flags=flags,
                                            compiler=compiler, warn=codegen is True)
        self.function = self.codegen.function if self.codegen is not None else st.function
        self.backend = "compiled" if self.codegen is not None else "sx"

        self._u = np.zeros(self.nu)
        self._p = np.zeros(st.n_params)
        self._param_slots = [(p, p.shape, p.slice) for p in self._params]
        self._dx = np.zeros(self.nx)
        self._eval = _Evaluator(self.function, (self._u, self._p), st.n_out)
        self._integrate = _Evaluator(st.integrate, (self._u, self._dx), self.nu)
        self._euclidean = all(v.euclidean for v in self.variables.values())
        self._bound_templates = [
            (np.full(self.nx, -np.inf), np.full(self.nx, np.inf)) if lay.n_bounds else None
            for lay in st.levels]
        self._packing = _Packing(st, self.nx)
        self._curvature: Curvature | None = None
        self._curvature_eval: _Evaluator | None = None
        self.curvature_codegen: CompiledFunction | None = None
        self.curvature_build_time = 0.0

    # ------------------------------------------------------------------ inputs

    def _set_u(self, u: Any, what: str = "u") -> None:
        arr = np.asarray(u, dtype=float)
        if arr.shape != (self.nu,):
            raise ValueError(f"{what}: expected shape ({self.nu},), got {arr.shape}")
        if math.isnan(arr.dot(arr)):   # NaN exactly when an entry is (a third of isnan's cost)
            i = int(np.argmax(np.isnan(arr)))
            raise ValueError(f"{what}: NaN at index {i} ({self._coordinate_names[i]})")
        self._u[:] = arr

    def _set_params(self, params: Mapping[str, Any] | None) -> None:
        if params is None:
            params = {}
        elif not isinstance(params, dict) and not isinstance(params, Mapping):
            raise TypeError(f"params must be a dict mapping parameter names to arrays, got "
                            f"{type(params).__name__}")
        if len(params) != len(self._params):
            self._raise_param_names(params)
        p = self._p
        for par, shape, sl in self._param_slots:
            try:
                value = params[par.name]
            except KeyError:
                self._raise_param_names(params)
            try:
                arr = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise TypeError(f"parameter {par.name!r}: expected numbers, got "
                                f"{type(value).__name__}") from None
            if arr.shape != shape:
                arr = self._reshape_param(par, arr)
            p[sl] = arr.ravel(order="F")
        if math.isnan(p.dot(p)):
            k = int(np.argmax(np.isnan(p)))
            par = next(par for par, _, sl in self._param_slots if sl.start <= k < sl.stop)
            raise ValueError(f"parameter {par.name!r}: contains NaN")

    def _raise_param_names(self, params: Mapping[str, Any]) -> None:
        unknown = sorted(str(k) for k in params if k not in self.parameters)
        if unknown:
            raise ValueError(f"unknown parameter {unknown[0]!r}; this hierarchy's parameters "
                             f"are {sorted(self.parameters)}")
        missing = [p.name for p in self._params if p.name not in params]
        raise ValueError(f"missing parameter {missing[0]!r} (expected shape "
                         f"{self.parameters[missing[0]]})")

    @staticmethod
    def _reshape_param(par: "Parameter", arr: np.ndarray) -> np.ndarray:
        shape = par.shape
        ok = (len(shape) == 1 and arr.shape in ((shape[0], 1),)) \
            or (len(shape) == 2 and shape[1] == 1 and arr.shape == (shape[0],)) \
            or (par.size == 1 and arr.size == 1 and arr.ndim <= 2)
        if not ok:
            raise ValueError(f"parameter {par.name!r}: expected shape {shape}, got {arr.shape}")
        return arr.reshape(shape, order="F")

    # ------------------------------------------------------------------ evaluation

    def evaluate(self, u: Any, params: Mapping[str, Any] | None = None) -> np.ndarray:
        """Evaluate the stacked function once.

        Parameters
        ----------
        u : array_like, shape (nu,)
            The stacked unknown.
        params : dict, optional
            A value for every parameter, by name.

        Returns
        -------
        numpy.ndarray
            A fresh copy of the stacked output (layout: :mod:`hlsp_model.stacked`).

        Raises
        ------
        ValueError
            Naming the level and row when a value or bound is NaN, or a Jacobian
            entry or equality right-hand side is infinite; and for bad inputs
            (see :meth:`linearize`).
        """
        self._set_u(u)
        self._set_params(params)
        out = self._eval().copy()
        st = self._stack
        if not np.isfinite(out[:st.n_finite]).all() or np.isnan(out[st.n_finite:]).any():
            self._raise_non_finite(out)
        return out

    def linearize(self, u: Any, params: Mapping[str, Any] | None = None) -> list[Level]:
        """The HLSP in the tangent step ``dx`` at ``u``: one :class:`solver.Level` per level.

        A row with value ``f(u)`` becomes ``J dx = target - f(u)`` (equality)
        or ``lo - f(u) <= J dx <= hi - f(u)`` (inequality), with
        ``J = d f(integrate(u, dx)) / d dx`` at ``dx = 0``; rows are scaled by
        the square root of their weight. Inequalities on a single coordinate of
        a variable become the level's ``x_lb`` / ``x_ub``.

        Parameters
        ----------
        u : array_like, shape (nu,)
            The current unknown (variables stacked in declaration order).
        params : dict, optional
            A numpy array (or number) for every parameter, by name.

        Returns
        -------
        list of solver.Level
            Highest priority first; the arrays belong to the caller (a new set
            per call).

        Raises
        ------
        ValueError, TypeError
            Wrong ``u`` shape; unknown, missing or wrong-shape parameters;
            NaN produced by the evaluation (naming the level and row).
        """
        return self._levels(self.evaluate(u, params))

    def linearize_packed(self, u: Any, params: Mapping[str, Any] | None = None) -> PackedLevels:
        """:meth:`linearize` as :class:`solver.packed.PackedLevels` (the compiled
        core's layout, a sequence of the same levels): what the real-time controller
        uses."""
        self._set_params(params)
        return self._linearize_stacked(u)

    def _linearize_stacked(self, u: Any, stacked: np.ndarray | None = None) -> PackedLevels:
        """:meth:`linearize_packed` with the parameters already set (or given stacked)."""
        self._set_u(u)
        if stacked is not None:
            self._p[:] = stacked
        out = self._eval()
        packed = self._packing(out)
        if packed is None:
            self._raise_non_finite(out)
        return packed

    def _levels(self, out: np.ndarray) -> list[Level]:
        st = self._stack
        jac = out[: st.n_rows * self.nx].reshape(st.n_rows, self.nx)
        levels = []
        for lay, template in zip(st.levels, self._bound_templates):
            lvl = Level(name=lay.name)
            if lay.n_eq:
                lvl.A_eq, lvl.b_eq = jac[lay.eq_rows], out[lay.b_eq]
            if lay.n_in:
                lvl.A_in, lvl.lb, lvl.ub = jac[lay.in_rows], out[lay.lb], out[lay.ub]
            if template is not None:
                x_lb, x_ub = template[0].copy(), template[1].copy()
                x_lb[lay.bound_index] = out[lay.bound_lo]
                x_ub[lay.bound_index] = out[lay.bound_hi]
                lvl.x_lb, lvl.x_ub = x_lb, x_ub
            levels.append(lvl)
        return levels

    def _raise_non_finite(self, out: np.ndarray) -> None:
        st = self._stack
        bad = ~np.isfinite(out[:st.n_finite])
        if bad.any():
            k = int(np.argmax(bad))
            value = out[k]
            if k < st.n_rows * self.nx:
                row, col = divmod(k, self.nx)
                lay, kind, r, origin = self._row_of(row)
                where = f"Jacobian entry d/d {self._column_names[col]}"
            else:
                lay, kind, r, origin = self._entry_of(k, ("b_eq",))
                where = "value"
        else:
            k = st.n_finite + int(np.argmax(np.isnan(out[st.n_finite:])))
            value = out[k]
            lay, kind, r, origin = self._entry_of(k, ("lb", "ub", "bound_lo", "bound_hi"))
            where = "bound" if kind.startswith("variable") else "value"
        source = origin.replace(f"{lay.label}, ", "").replace(lay.label, "").strip()
        source = f" ({source})" if source else ""
        raise ValueError(f"evaluation produced {value} in {lay.label}: {kind} row {r}{source}, "
                         f"{where}; check u and the parameters")

    def _row_of(self, row: int) -> tuple[LevelLayout, str, int, str]:
        for lay in self._stack.levels:
            if lay.eq_rows.start <= row < lay.eq_rows.stop:
                r = row - lay.eq_rows.start
                return lay, "equality", r, lay.eq_origins[r]
            if lay.in_rows.start <= row < lay.in_rows.stop:
                r = row - lay.in_rows.start
                return lay, "inequality", r, lay.in_origins[r]
        raise AssertionError("row outside the layout")  # pragma: no cover

    def _entry_of(self, k: int, blocks: Sequence[str]) -> tuple[LevelLayout, str, int, str]:
        kinds = {"b_eq": ("equality", "eq_origins"), "lb": ("inequality", "in_origins"),
                 "ub": ("inequality", "in_origins"),
                 "bound_lo": ("variable-bound", "bound_origins"),
                 "bound_hi": ("variable-bound", "bound_origins")}
        for lay in self._stack.levels:
            for block in blocks:
                sl: slice = getattr(lay, block)
                if sl.start <= k < sl.stop:
                    kind, origins = kinds[block]
                    r = k - sl.start
                    return lay, kind, r, getattr(lay, origins)[r]
        raise AssertionError("entry outside the layout")  # pragma: no cover

    # ------------------------------------------------------------------ second order

    @property
    def curvature_function(self) -> ca.Function:
        """The second-order function (see :func:`hlsp_model.stacked.build_curvature`).

        Built on first use, and compiled like the stacked function when the
        hierarchy was compiled with code generation and the function has at most
        :data:`CURVATURE_CODEGEN_LIMIT` instructions (else the SX virtual machine
        evaluates it); ``curvature_codegen`` then holds the library's details and
        ``curvature_build_time`` the seconds spent.
        """
        self._ensure_curvature()
        return self._curvature_eval.function

    def _ensure_curvature(self) -> None:
        if self._curvature_eval is not None:
            return
        t0 = time.perf_counter()
        cv = build_curvature(self._stack)
        function = cv.function
        codegen, cache_dir, flags, compiler = self._codegen_args
        if codegen and cv.function.n_instructions() > CURVATURE_CODEGEN_LIMIT:
            log.info("second-order function of %d instructions: evaluated by the SX virtual "
                     "machine (its C would take minutes to compile)",
                     cv.function.n_instructions())
        elif codegen:
            self.curvature_codegen = compile_function(cv.function, cache_dir=cache_dir,
                                                      flags=flags, compiler=compiler,
                                                      warn=codegen is True)
            if self.curvature_codegen is not None:
                function = self.curvature_codegen.function
        st = self._stack
        m, L = st.n_rows, len(st.levels)
        self._cv_a = np.zeros(m)
        self._cv_lo = np.zeros(m)
        self._cv_hi = np.zeros(m)
        self._cv_V = np.zeros(self.nx * L)      # column-major (nx, L)
        self._cv_u = np.zeros(self.nu)
        self._cv_p = np.zeros(st.n_params)
        self._curvature = cv
        self._curvature_eval = _Evaluator(function, (self._cv_u, self._cv_p, self._cv_a,
                                                     self._cv_lo, self._cv_hi, self._cv_V),
                                          cv.rows.size)
        self.curvature_build_time = time.perf_counter() - t0
        log.info("second-order function of %d rows built in %.2f s (%s)", m,
                 self.curvature_build_time,
                 "compiled" if self.curvature_codegen is not None else "SX")

    def curvature(self, u: Any, params: Mapping[str, Any] | None,
                  weights: "CurvatureWeights") -> np.ndarray:
        """Second derivatives of the rows at ``u``, weighted (the S-HLSP second-order callback).

        Parameters
        ----------
        u : array_like, shape (nu,)
        params : dict, optional
            Parameter values.
        weights : solver.sequential.CurvatureWeights
            Per level: weights of the row Hessians, selectors of the residuals and
            the direction of the optimal-set curvature term.

        Returns
        -------
        numpy.ndarray, shape (nx, nx)
            The symmetric tangent Hessian (``d^2 / d dx^2`` at ``dx = 0`` of the
            weighted sum, through ``integrate``).
        """
        self._ensure_curvature()
        st = self._stack
        self._set_u(u)
        self._set_params(params)
        self._cv_u[:] = self._u
        self._cv_p[:] = self._p
        a, lo, hi = self._cv_a, self._cv_lo, self._cv_hi
        a[:] = 0.0
        lo[:] = 0.0
        hi[:] = 0.0
        V = self._cv_V.reshape(len(st.levels), self.nx)   # row l: column l of (nx, L)
        V[:] = 0.0
        for k, lay in enumerate(st.levels[:len(weights.eq)]):   # the first levels (or all)
            for block, rows in ((weights.eq[k], lay.eq_rows), (weights.ineq[k], lay.in_rows)):
                if block is not None:
                    a[rows] = block
            if weights.eq_select[k] is not None:
                lo[lay.eq_rows] = weights.eq_select[k]
            if weights.ineq_lo[k] is not None:
                lo[lay.in_rows] = weights.ineq_lo[k]
            if weights.ineq_hi[k] is not None:
                hi[lay.in_rows] = weights.ineq_hi[k]
            if weights.direction[k] is not None:
                V[k] = weights.direction[k]
        out = self._curvature_eval()
        cv = self._curvature
        H = np.zeros((self.nx, self.nx))
        H[cv.rows, cv.cols] = out
        H[cv.cols, cv.rows] = out
        return H

    def objectives(self, u: Any, params: Mapping[str, Any] | None = None) -> np.ndarray:
        """Every level's objective at ``u``: squared residuals and violations.

        Returns
        -------
        numpy.ndarray, shape (levels,)
        """
        from solver.sequential import level_objectives_at_zero

        return level_objectives_at_zero(self.linearize(u, params))

    def _stacked_params(self, params: Mapping[str, Any] | None) -> np.ndarray:
        """The parameters as the stacked vector the functions take (a copy)."""
        self._set_params(params)
        return self._p.copy()

    def _objectives_stacked(self, u: Any, stacked: np.ndarray) -> np.ndarray:
        """:meth:`objectives` with the parameters given as a stacked vector."""
        return self._linearize_stacked(u, stacked).objectives_at_zero()

    # ------------------------------------------------------------------ S-HLSP

    def solve(self, u0: Any, params: Mapping[str, Any] | None = None,
              **kwargs: Any) -> "SequentialResult":
        """Iterate S-HLSP from ``u0`` to a lexicographic stationary point.

        Delegates to :func:`hlsp_model.sequential.solve_hierarchy` (keywords
        ``max_iter``, ``tol``, ``trust_radius``, ``trust_region``, ``trust_scale``,
        ``method``, ``options``, ``warm_start``, ``second_order``). ``trust_radius``
        (default 0.1) is the initial radius, which may grow up to
        ``max(1, trust_radius)``; pass ``trust_region=hm.TrustRegion(radius=r,
        max_radius=r)`` to bound every step. Levels whose residual stays nonzero
        get their second-order model unless ``second_order=False``.

        Returns
        -------
        solver.sequential.SequentialResult
            ``u``, ``status``, ``iterations``, ``levels[k].residual_norm``,
            ``history``.
        """
        from .sequential import solve_hierarchy

        return solve_hierarchy(self, u0, params, **kwargs)

    def controller(self, trust_radius: float = 0.1, **kwargs: Any) -> "HierarchyController":
        """A real-time S-HLSP controller: ``ctrl.step(u, params)`` makes one step.

        Delegates to :class:`hlsp_model.sequential.HierarchyController`
        (keywords ``trust_region``, ``trust_scale``, ``method``, ``options``,
        ``warm_start``, ``second_order``, ``ratio_check``).

        Parameters
        ----------
        trust_radius : float
            The largest step per tick (infinity norm of the tangent step: rad
            for revolute joints, m for prismatic ones): the radius starts there,
            shrinks after poor steps and regrows up to it, never beyond. For a
            radius that may grow, pass ``trust_region=hm.TrustRegion(radius=r,
            max_radius=R)``.

        Returns
        -------
        HierarchyController
        """
        from .sequential import HierarchyController

        return HierarchyController(self, trust_radius=trust_radius, **kwargs)

    # ------------------------------------------------------------------ manifold helpers

    def integrate(self, u: Any, dx: Any) -> np.ndarray:
        """Retract a tangent step: every variable's ``integrate(q, dv)``, stacked.

        Parameters
        ----------
        u : array_like, shape (nu,)
        dx : array_like, shape (nx,)

        Returns
        -------
        numpy.ndarray, shape (nu,)
            A new array.
        """
        self._set_u(u)
        step = np.asarray(dx, dtype=float)
        if step.shape != (self.nx,):
            raise ValueError(f"dx: expected shape ({self.nx},), got {step.shape}")
        if self._euclidean:   # every retraction is u + dx: the same sums without CasADi
            return self._u + step
        self._dx[:] = step
        return self._integrate().copy()

    def split(self, u: Any) -> dict[str, np.ndarray]:
        """The stacked unknown ``u`` as a dict of per-variable arrays (copies)."""
        arr = np.asarray(u, dtype=float)
        if arr.shape != (self.nu,):
            raise ValueError(f"u: expected shape ({self.nu},), got {arr.shape}")
        return {name: arr[info.q].copy() for name, info in self.variables.items()}

    def stack(self, values: Mapping[str, Any]) -> np.ndarray:
        """Build ``u`` from per-variable values (every variable by name)."""
        unknown = sorted(set(values) - set(self.variables))
        if unknown:
            raise ValueError(f"unknown variable {unknown[0]!r}; variables are "
                             f"{list(self.variables)}")
        u = np.empty(self.nu)
        for name, info in self.variables.items():
            if name not in values:
                raise ValueError(f"missing variable {name!r}")
            arr = np.asarray(values[name], dtype=float).ravel()
            n = info.q.stop - info.q.start
            if arr.size != n:
                raise ValueError(f"variable {name!r}: expected {n} values, got {arr.size}")
            u[info.q] = arr
        return u

    def __repr__(self) -> str:
        st = self._stack
        return (f"CompiledHierarchy(levels={len(st.levels)}, nu={self.nu}, nx={self.nx}, "
                f"rows={st.n_rows}, backend={self.backend!r})")


class _Packing:
    """Index arrays that cut the stacked output into :class:`solver.packed.PackedLevels`
    (the same rows, in the same order, as :meth:`CompiledHierarchy.linearize`)."""

    def __init__(self, st, nx: int) -> None:
        lays = st.levels
        L = len(lays)
        self.nx, self.n_rows, self.n_finite = nx, st.n_rows, st.n_finite
        self.names = tuple(lay.name for lay in lays)
        self.eq_rows = np.concatenate([np.arange(lay.eq_rows.start, lay.eq_rows.stop)
                                       for lay in lays] + [np.zeros(0, int)]).astype(np.int64)
        self.in_rows = np.concatenate([np.arange(lay.in_rows.start, lay.in_rows.stop)
                                       for lay in lays] + [np.zeros(0, int)]).astype(np.int64)
        self.eq_off = np.cumsum([0] + [lay.n_eq for lay in lays]).astype(np.int64)
        self.in_off = np.cumsum([0] + [lay.n_in for lay in lays]).astype(np.int64)
        first = lambda name: getattr(lays[0], name).start if L else 0  # noqa: E731
        self.b_eq = slice(first("b_eq"), first("b_eq") + int(self.eq_off[-1]))
        self.lb = slice(first("lb"), first("lb") + int(self.in_off[-1]))
        self.ub = slice(first("ub"), first("ub") + int(self.in_off[-1]))
        n_b = sum(lay.n_bounds for lay in lays)
        self.bound_lo = slice(first("bound_lo"), first("bound_lo") + n_b)
        self.bound_hi = slice(first("bound_hi"), first("bound_hi") + n_b)
        self.bound_flat = np.concatenate([k * nx + lay.bound_index for k, lay in enumerate(lays)]
                                         + [np.zeros(0, int)]).astype(np.int64)
        self.has_x = np.array([lay.n_bounds > 0 for lay in lays], dtype=bool)
        self.L = L
        for k, lay in enumerate(lays):   # the blocks are contiguous in level order
            assert lay.b_eq.start == self.b_eq.start + self.eq_off[k]
            assert lay.lb.start == self.lb.start + self.in_off[k]

    def __call__(self, out: np.ndarray) -> PackedLevels | None:
        """The packed levels of ``out`` (copied out of it), None if a value is not
        finite where it must be."""
        if compiled_glue():
            ok, A_eq, b_eq, A_in, lb, ub, x_lb, x_ub, f0 = pack_stacked(
                out, self.n_rows, self.nx, self.eq_rows, self.in_rows, self.b_eq.start,
                self.lb.start, self.ub.start, self.bound_lo.start, self.bound_hi.start,
                self.bound_flat, self.L, self.n_finite, self.eq_off, self.in_off, self.has_x)
            if not ok:
                return None
            packed = PackedLevels(self.nx, A_eq, b_eq, self.eq_off, A_in, lb, ub, self.in_off,
                                  x_lb, x_ub, self.has_x, self.names)
            packed._f0 = f0    # its objectives at dx = 0, made by the same call
            return packed
        if not np.isfinite(out[:self.n_finite]).all() or np.isnan(out[self.n_finite:]).any():
            return None
        out = out.copy()
        nx = self.nx
        jac = out[: self.n_rows * nx].reshape(self.n_rows, nx)
        x_lb = np.full((self.L, nx), -np.inf)
        x_ub = np.full((self.L, nx), np.inf)
        if self.bound_flat.size:
            x_lb.flat[self.bound_flat] = out[self.bound_lo]
            x_ub.flat[self.bound_flat] = out[self.bound_hi]
        return PackedLevels(nx, jac[self.eq_rows], out[self.b_eq], self.eq_off,
                            jac[self.in_rows], out[self.lb], out[self.ub], self.in_off,
                            x_lb, x_ub, self.has_x, self.names)
