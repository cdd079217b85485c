"""S-HLSP on a compiled hierarchy: converge mode and the real-time controller.

Thin bindings of :mod:`solver.sequential` (the numeric loop, which knows nothing
of CasADi) to a :class:`~hlsp_model.compiled.CompiledHierarchy`: its
``linearize(u, params)`` and ``integrate(u, dx)`` become the loop's callbacks.

Trust radius (the infinity norm of the tangent step: rad for revolute joints, m
for prismatic ones; see :class:`solver.sequential.TrustRegion`):

* real time (``prob.controller(trust_radius=r)``): ``r`` is the largest step per
  tick; no coordinate ever moves more than ``r`` in one call (the radius shrinks
  after poor steps and regrows up to ``r``). A ``TrustRegion(radius=r,
  max_radius=R)`` lets it grow up to ``R``;
* converge mode (``prob.solve(..., trust_radius=r)``): ``r`` is the initial radius
  of an optimiser, which may grow up to ``max(1, r)``; ``trust_region=
  TrustRegion(radius=r, max_radius=r)`` bounds every iteration's step by ``r``.

Both run with one BLAS thread (see :mod:`solver.threads`).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from solver import Options
from solver.sequential import Controller, SequentialResult, StepInfo, TrustRegion, solve_sequential

__all__ = ["HierarchyController", "solve_hierarchy", "TrustRegion"]


def solve_hierarchy(problem, u0: Any, params: Mapping[str, Any] | None = None,
                    max_iter: int = 100, tol: float = 1e-8, trust_radius: float = 0.1,
                    trust_region: TrustRegion | None = None, method: str = "auto",
                    options: Options | None = None) -> SequentialResult:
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

    Returns
    -------
    SequentialResult
        ``u``, ``status``, ``iterations``, ``levels[k].residual_norm``, ``history``.
    """
    u0 = np.asarray(u0, dtype=float).reshape(-1)
    return solve_sequential(lambda u: problem.linearize(u, params), problem.integrate, u0,
                            problem.nx, max_iter=max_iter, tol=tol,
                            trust_region=trust_region or trust_radius,
                            method=method, options=options)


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

    Attributes
    ----------
    last : StepInfo or None
        Diagnostics of the last step: per-level residuals, HLSP iterations, radius,
        evaluation and solve time.
    """

    def __init__(self, problem, trust_radius: float = 0.1, trust_region: TrustRegion | None = None,
                 method: str = "auto", options: Options | None = None, warm_start: bool = True):
        self.problem = problem
        self._params: Mapping[str, Any] | None = None
        self._inner = Controller(lambda u: problem.linearize(u, self._params), problem.integrate,
                                 problem.nx, trust_region or trust_radius,
                                 method=method, options=options, warm_start=warm_start)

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
            ``problem.integrate(u, dx)`` with ``max |dx_i| <= radius``; runs with
            one BLAS thread (see :mod:`solver.threads`).
        """
        self._params = params
        return self._inner.step(np.asarray(u, dtype=float).reshape(-1))
