"""S-HLSP on a compiled hierarchy: converge mode and the real-time controller.

Thin bindings of :mod:`solver.sequential` (the numeric loop, which knows nothing
of CasADi) to a :class:`~hlsp_model.compiled.CompiledHierarchy`: its
``linearize(u, params)``, ``integrate(u, dx)`` and ``curvature(u, params, w)``
become the loop's callbacks.

Trust radius (the infinity norm of the tangent step: rad for revolute joints, m
for prismatic ones; see :class:`solver.sequential.TrustRegion`):

* real time (``prob.controller(trust_radius=r)``): ``r`` is the largest step per
  tick; no coordinate ever moves more than ``r`` in one call (the radius shrinks
  after poor steps and regrows up to ``r``). A ``TrustRegion(radius=r,
  max_radius=R)`` lets it grow up to ``R``;
* converge mode (``prob.solve(..., trust_radius=r)``): ``r`` is the initial radius
  of an optimiser, which may grow up to ``max(1, r)``; ``trust_region=
  TrustRegion(radius=r, max_radius=r)`` bounds every iteration's step by ``r``.

``trust_scale`` gives per-variable radii: ``{"u": 10.0}`` lets every coordinate
of the variable ``u`` move 10 times the radius (newtons against metres), an array
of size ``nx`` sets every tangent coordinate.

Second order (:class:`solver.sequential.HierarchicalNewton`): on by default in
converge mode, an option in real time. The row Hessians are generated on first
use, in one more CasADi function compiled like the stacked one.

Both run with one BLAS thread (see :mod:`solver.threads`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from solver import Options
from solver.sequential import (Controller, SequentialResult, StepInfo, TrustRegion,
                               as_trust_region, converge_trust_region, solve_sequential)

__all__ = ["HierarchyController", "solve_hierarchy", "trust_scale_vector", "TrustRegion"]

#: ways the real-time controller judges a step across a change of parameters
RATIO_CHECKS = ("evaluate", "skip")


def trust_scale_vector(problem, trust_scale: Any) -> np.ndarray:
    """Per-coordinate trust-region scale from a dict by variable name or an array.

    Parameters
    ----------
    problem : CompiledHierarchy
    trust_scale : dict or array_like
        ``{variable name: scale}`` (a number, or one per tangent coordinate of the
        variable; variables not named keep 1), or an array of size ``problem.nx``.

    Returns
    -------
    numpy.ndarray, shape (nx,)

    Raises
    ------
    ValueError
        For an unknown variable, a wrong size or a non-positive scale.
    """
    if isinstance(trust_scale, Mapping):
        out = np.ones(problem.nx)
        for name, value in trust_scale.items():
            if name not in problem.variables:
                raise ValueError(f"trust_scale: unknown variable {name!r}; variables are "
                                 f"{list(problem.variables)}")
            sl = problem.variables[name].v
            val = np.asarray(value, dtype=float).ravel()
            if val.size not in (1, sl.stop - sl.start):
                raise ValueError(f"trust_scale[{name!r}]: expected 1 or {sl.stop - sl.start} "
                                 f"values, got {val.size}")
            out[sl] = val
    else:
        out = np.asarray(trust_scale, dtype=float).ravel()
        if out.shape != (problem.nx,):
            raise ValueError(f"trust_scale: expected {problem.nx} values (one per tangent "
                             f"coordinate), got {out.size}")
    if not np.all(np.isfinite(out) & (out > 0)):
        raise ValueError(f"trust_scale must be positive and finite, got {out}")
    return out


def _with_scale(problem, tr: TrustRegion, trust_scale: Any) -> TrustRegion:
    if trust_scale is None:
        return tr
    return dataclasses.replace(tr, scale=tuple(trust_scale_vector(problem, trust_scale)))


def solve_hierarchy(problem, u0: Any, params: Mapping[str, Any] | None = None,
                    max_iter: int = 100, tol: float = 1e-8, trust_radius: float = 0.1,
                    trust_region: TrustRegion | None = None, method: str = "auto",
                    options: Options | None = None, warm_start: bool = True,
                    second_order: bool = True, trust_scale: Any = None) -> SequentialResult:
    """Iterate S-HLSP on ``problem`` from ``u0`` to a lexicographic stationary point.

    Parameters
    ----------
    problem : CompiledHierarchy
    u0 : array_like
        Starting value of the stacked unknown (size ``problem.nu``).
    params : dict, optional
        Parameter values, fixed during the solve.
    max_iter, tol
        See :func:`solver.sequential.solve_sequential`.
    trust_radius : float
        Initial radius of the level-0 trust region (infinity norm of the tangent
        step: rad for revolute joints, m for prismatic ones); it may grow up to
        ``max(1, trust_radius)`` (converge mode is an optimiser: its iterates are
        not robot motions).
    trust_region : TrustRegion, optional
        Full radius rule (overrides ``trust_radius``);
        ``TrustRegion(radius=r, max_radius=r)`` bounds every step by ``r``.
    method, options
        HLSP method and options.
    warm_start : bool
        Start every HLSP from the previous one's active sets (same answer, usually
        less work).
    second_order : bool
        Levels whose residual stays nonzero get their second-order model (their
        row Hessians are built and, with code generation, compiled on first use).
        ``False``: first order (Gauss-Newton) throughout.
    trust_scale : dict or array_like, optional
        Per-variable radii (see :func:`trust_scale_vector`).

    Returns
    -------
    SequentialResult
        ``u``, ``status``, ``iterations``, ``levels[k].residual_norm``, ``history``.
    """
    u0 = np.asarray(u0, dtype=float).reshape(-1)
    tr = _with_scale(problem, converge_trust_region(trust_region or trust_radius), trust_scale)
    curvature = (lambda u, w: problem.curvature(u, params, w)) if second_order else None
    return solve_sequential(lambda u: problem.linearize(u, params), problem.integrate, u0,
                            problem.nx, max_iter=max_iter, tol=tol, trust_region=tr,
                            method=method, options=options, warm_start=warm_start,
                            curvature=curvature, second_order=bool(second_order))


class HierarchyController:
    """Real-time S-HLSP on a compiled hierarchy: one HLSP per control tick.

    Parameters
    ----------
    problem : CompiledHierarchy
    trust_radius : float
        The largest step per tick: no coordinate of the tangent step (rad for
        revolute joints, m for prismatic ones) ever exceeds it. The radius
        starts there, shrinks after a poor step and regrows up to it
        (``TrustRegion(radius=trust_radius, max_radius=trust_radius)``).
    trust_region : TrustRegion, optional
        Full radius rule (overrides ``trust_radius``), e.g.
        ``TrustRegion(radius=0.05, max_radius=0.5)`` for a radius that starts
        at 0.05 and may grow to 0.5.
    method, options
        HLSP method and options.
    warm_start : bool
        Start every HLSP from the previous tick's active sets (same answer, usually
        less work; see :mod:`solver.warm_start`).
    second_order : bool
        Give levels whose residual stays nonzero their second-order model (the
        previous tick's multipliers weight the curvature of the levels above).
    trust_scale : dict or array_like, optional
        Per-variable radii (see :func:`trust_scale_vector`): coordinate ``i``
        moves at most ``radius * scale_i`` per tick.
    ratio_check : {"evaluate", "skip"}
        When the parameters changed since the previous tick (a new measurement) or
        ``u`` is not the point the previous tick returned (a shifted horizon), the
        previous step's ratio compares its prediction with the objectives at the
        point it returned *under its parameters*: ``"evaluate"`` computes them (one
        more evaluation of the stacked function), ``"skip"`` keeps the radius
        instead.

    Attributes
    ----------
    last : StepInfo or None
        Diagnostics of the last step: per-level residuals, HLSP iterations, radius,
        evaluation and solve time.
    """

    def __init__(self, problem, trust_radius: float = 0.1, trust_region: TrustRegion | None = None,
                 method: str = "auto", options: Options | None = None, warm_start: bool = True,
                 second_order: bool = False, trust_scale: Any = None,
                 ratio_check: str = "evaluate"):
        if ratio_check not in RATIO_CHECKS:
            raise ValueError(f"ratio_check must be one of {RATIO_CHECKS}, got {ratio_check!r}")
        self.problem = problem
        self.ratio_check = ratio_check
        self._params: Mapping[str, Any] | None = None
        self._stacked: np.ndarray | None = None
        # stacked parameters of the last step and the point it returned
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        tr = _with_scale(problem, as_trust_region(trust_region or trust_radius), trust_scale)
        curvature = (lambda u, w: problem.curvature(u, self._params, w)) if second_order \
            else None
        self._inner = Controller(lambda u: problem._linearize_stacked(u, self._stacked),
                                 problem.integrate,
                                 problem.nx, tr, method=method, options=options,
                                 warm_start=warm_start, curvature=curvature,
                                 second_order=second_order)

    @property
    def last(self) -> StepInfo | None:
        """Diagnostics of the last step (None before the first one)."""
        return self._inner.last

    @property
    def trust_region(self) -> TrustRegion:
        """The radius rule in use (``max_radius``: the bound on every step)."""
        return self._inner.trust_region

    @property
    def radius(self) -> float:
        """The trust radius the next step will use (before its adaptation)."""
        return self._inner.radius

    def reset(self) -> None:
        """Forget the previous step (radius back to its initial value)."""
        self._inner.reset()
        self._previous = None

    def warm_up(self, u: Any, params: Mapping[str, Any] | None = None) -> float:
        """Run one tick at ``u`` with ``params`` and forget it (see
        :meth:`solver.sequential.Controller.warm_up`): the compiled core's load from its
        cache (0.2-0.3 s once per process) and the first evaluations happen now, not in
        the first control tick. The controller's state is left as it was.

        Parameters
        ----------
        u : array_like
            A stacked unknown (size ``problem.nu``), e.g. the initial one.
        params : dict, optional
            Parameter values, as for :meth:`step`.

        Returns
        -------
        float
            The wall time of that tick (s).
        """
        saved = (self._params, self._stacked)
        self._params, self._stacked = params, self.problem._stacked_params(params)
        try:
            return self._inner.warm_up(np.asarray(u, dtype=float).reshape(-1))
        finally:
            self._params, self._stacked = saved

    def step(self, u: Any, params: Mapping[str, Any] | None = None) -> np.ndarray:
        """Linearise at ``u`` with ``params``, solve one HLSP, return the next ``u``.

        Parameters
        ----------
        u : array_like
            The current stacked unknown (size ``problem.nu``).
        params : dict, optional
            Parameter values for this tick.

        Returns
        -------
        numpy.ndarray
            ``problem.integrate(u, dx)`` with ``max |dx_i| / scale_i <= radius``;
            runs with one BLAS thread (see :mod:`solver.threads`).
        """
        u = np.asarray(u, dtype=float).reshape(-1)
        prob = self.problem
        stacked = prob._stacked_params(params)
        changed, before = False, None
        tr = self._inner.trust_region
        if tr.min_radius < tr.max_radius and self._previous is not None \
                and self._inner.last is not None:
            # (a fixed radius needs no ratio: nothing to compare)
            old_stacked, returned = self._previous
            if not np.array_equal(old_stacked, stacked) or not np.array_equal(u, returned):
                # new parameters (a measurement), or the caller moved the point (a shifted
                # horizon): the previous step is judged where it ended, with its parameters
                changed = True
                if self.ratio_check == "evaluate":
                    before = prob._objectives_stacked(returned, old_stacked)
        self._params, self._stacked = params, stacked
        u_next = self._inner.step(u, previous_model_objectives=before, model_changed=changed)
        self._previous = (stacked, u_next.copy())
        return u_next
