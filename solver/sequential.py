"""Sequential hierarchical least squares (S-HLSP) with a trust region on level 0.

The nonlinear hierarchy is given numerically, by callbacks:

* ``linearize(u) -> list[Level]``: the HLSP in the tangent step ``dx`` at ``u``
  (an equality row with value ``f(u)`` and target ``t`` reads ``J dx = t - f(u)``,
  so at ``dx = 0`` every level's objective is the nonlinear residual at ``u``);
* ``retract(u, dx) -> u'``: the step on the manifold of the unknown
  (``u + dx`` for Euclidean unknowns);
* ``nx``: the size of the tangent step.

Level 0 is the trust region ``-rho <= dx_i <= rho``. Bounds of the first level
on the same coordinates are merged into it (the tighter bound wins) where they
are compatible, so no constraint appears twice; incompatible ones (a bound that
cannot be met within the radius) stay on their level, whose violation the HLSP
then minimises.

Two modes (Pfeiffer et al. 2018, 2023; paper section 5):

* :class:`Controller` (real time): one HLSP per call, every step accepted; the
  radius is adapted at the next call from the ratio of actual to predicted
  reduction of the highest-priority level whose residual changed.
* :func:`solve_sequential` (converge): steps accepted or rejected by that ratio,
  the radius shrunk on rejection, until a lexicographic stationary point (every
  level's step and predicted reduction ~0) or ``max_iter``.

Radii bound the infinity norm of the tangent step (rad for revolute joints, m
for prismatic ones). A plain number ``r`` means, in real time, the largest step
per tick (:func:`as_trust_region`: the radius only shrinks and regrows up to
``r``), and in converge mode the initial radius of the optimiser, which may grow
up to ``max(1, r)`` (:func:`converge_trust_region`). A :class:`TrustRegion` sets
the whole rule in either mode.

Both run with one BLAS thread (see :mod:`solver.threads`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .level import Level
from .nipm import solve
from .options import Options
from .threads import limit_blas_threads

__all__ = ["TrustRegion", "Controller", "StepInfo", "SequentialResult", "LevelResidual",
           "solve_sequential",
           "adapt_radius", "as_trust_region", "converge_trust_region", "level_objectives_at_zero",
           "reduction_ratio"]

log = logging.getLogger(__name__)

Linearize = Callable[[np.ndarray], Sequence[Level]]
Retract = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class TrustRegion:
    """Trust-region level 0 of S-HLSP: ``-radius <= dx_i <= radius``, and its adaptation.

    Radii are bounds on the infinity norm of the tangent step ``dx`` (every
    coordinate): rad for revolute joints, m for prismatic joints and the
    translation of a free-flyer base, rad for its rotation (the tangent of the
    quaternion); for a plain vector unknown, the units of the unknown itself.
    Real time, a radius is the most any coordinate moves in one tick.

    The radius adapts from the ratio of the actual to the predicted reduction of
    the highest-priority level whose residual changed: it grows by ``grow`` after a
    good step (ratio above ``good``) that reached it, shrinks by ``shrink`` after a
    poor one (ratio below ``poor``), and always stays within
    ``[min_radius, max_radius]``.

    A plain number given as ``trust_radius`` / ``trust_region`` (see
    :func:`as_trust_region`) is a bound: ``TrustRegion(radius=r, max_radius=r)``,
    which only shrinks and regrows up to ``r``. For a radius that grows beyond its
    start, pass ``TrustRegion(radius=r, max_radius=R)`` with ``R > r``.

    Parameters
    ----------
    radius : float
        Initial radius (infinity norm of the tangent step; rad for revolute
        joints, m for prismatic ones).
    min_radius : float
        Smallest radius the adaptation may reach. Converge mode stops with
        ``status="radius_collapsed"`` when a step is rejected at this radius.
    max_radius : float
        Largest radius the adaptation may reach: the bound on every coordinate
        of every step.
    good : float
        Ratio above which a step that reached the radius enlarges it.
    poor : float
        Ratio below which the radius shrinks.
    grow : float
        Factor (> 1) applied to the radius after a good step that reached it.
    shrink : float
        Factor (in (0, 1)) applied to the radius after a poor step.
    accept : float
        Converge mode only: a step is accepted when its ratio exceeds this
        (real time accepts every step).

    Raises
    ------
    ValueError
        Unless ``0 < min_radius <= radius <= max_radius``,
        ``0 <= accept <= poor < good``, ``grow > 1`` and ``0 < shrink < 1``.
    """

    radius: float = 0.1
    min_radius: float = 1e-8
    max_radius: float = 1.0
    good: float = 0.75
    poor: float = 0.25
    grow: float = 2.0
    shrink: float = 0.25
    accept: float = 0.1

    def __post_init__(self) -> None:
        if not (0 < self.min_radius <= self.radius <= self.max_radius):
            raise ValueError("TrustRegion needs 0 < min_radius <= radius <= max_radius, got "
                             f"{self.min_radius}, {self.radius}, {self.max_radius}")
        if not (0 <= self.accept <= self.poor < self.good):
            raise ValueError("TrustRegion needs 0 <= accept <= poor < good")
        if not (self.grow > 1 and 0 < self.shrink < 1):
            raise ValueError("TrustRegion needs grow > 1 and 0 < shrink < 1")


def as_trust_region(trust_region: "TrustRegion | float") -> "TrustRegion":
    """A :class:`TrustRegion`, or the rule bounded by a given radius.

    Parameters
    ----------
    trust_region : TrustRegion or float
        A rule, returned as it is, or a radius ``r`` (infinity norm of the
        tangent step): ``TrustRegion(radius=r, max_radius=r)`` with the default
        adaptation, i.e. ``r`` is the upper bound on every step, the radius only
        shrinks and regrows up to ``r`` (``min_radius`` is lowered to ``r`` if
        ``r`` is below the default ``1e-8``).

    Returns
    -------
    TrustRegion
    """
    if isinstance(trust_region, TrustRegion):
        return trust_region
    radius = float(trust_region)
    if not (radius > 0 and np.isfinite(radius)):
        raise ValueError(f"trust radius must be a positive finite number, got {trust_region!r}")
    return TrustRegion(radius=radius, max_radius=radius,
                       min_radius=min(TrustRegion.min_radius, radius))


def converge_trust_region(trust_region: "TrustRegion | float") -> "TrustRegion":
    """The radius rule of converge mode: a float is the *initial* radius.

    Converge mode's steps are iterations of an optimiser, not motions of a robot,
    so a plain radius ``r`` may grow: ``TrustRegion(radius=r, max_radius=max(1, r))``
    (a bound at ``r`` makes it crawl along curved optimal sets of higher levels).
    A :class:`TrustRegion` is returned as it is (give ``max_radius=r`` for a bound).

    Parameters
    ----------
    trust_region : TrustRegion or float

    Returns
    -------
    TrustRegion
    """
    if isinstance(trust_region, TrustRegion):
        return trust_region
    tr = as_trust_region(trust_region)
    return TrustRegion(radius=tr.radius, min_radius=tr.min_radius,
                       max_radius=max(TrustRegion.max_radius, tr.radius))


def adapt_radius(radius: float, ratio: float | None, hit_radius: bool, tr: TrustRegion) -> float:
    """The radius rule: grow after a good step that hit the radius, shrink after a poor one.

    Parameters
    ----------
    radius : float
        Current radius.
    ratio : float or None
        Actual / predicted reduction of the highest-priority level whose residual
        changed (None when nothing changed: radius kept).
    hit_radius : bool
        Whether the step reached the radius on some coordinate.
    tr : TrustRegion

    Returns
    -------
    float
        The new radius, within ``[tr.min_radius, tr.max_radius]``.
    """
    if ratio is None:
        return radius
    if ratio < tr.poor:
        radius *= tr.shrink
    elif ratio > tr.good and hit_radius:
        radius *= tr.grow
    return float(min(max(radius, tr.min_radius), tr.max_radius))


def level_objectives_at_zero(levels: Sequence[Level]) -> np.ndarray:
    """Objectives ``f_k`` of linearised levels at ``dx = 0`` (the nonlinear residuals)."""
    out = np.zeros(len(levels))
    for k, lvl in enumerate(levels):
        f = 0.0
        if lvl.b_eq is not None:
            b = np.asarray(lvl.b_eq, dtype=float)
            f += float(b @ b)
        if lvl.A_in is not None:
            lo = -np.inf if lvl.lb is None else np.asarray(lvl.lb, dtype=float)
            up = np.inf if lvl.ub is None else np.asarray(lvl.ub, dtype=float)
            d = np.maximum(lo, 0.0) + np.minimum(up, 0.0)  # dist(0, [lo, up]) signed
            f += float(d @ d) if np.ndim(d) else float(d * d)
        if lvl.x_lb is not None or lvl.x_ub is not None:
            lo = -np.inf if lvl.x_lb is None else np.asarray(lvl.x_lb, dtype=float)
            up = np.inf if lvl.x_ub is None else np.asarray(lvl.x_ub, dtype=float)
            d = np.atleast_1d(np.maximum(lo, 0.0) + np.minimum(up, 0.0))
            f += float(d @ d)
        out[k] = f
    return out


def reduction_ratio(f_before: np.ndarray, f_predicted: np.ndarray, f_actual: np.ndarray,
                    rtol: float = 1e-9, drift: float = 0.1) -> tuple[float | None, int | None]:
    """Ratio of actual to predicted reduction at the highest-priority level that changed.

    The deciding level is the highest one whose *predicted* residual changes. Levels
    above it are predicted unchanged; a step along the curved optimal set of those
    levels still moves them by second-order terms, which the next linearisation
    repairs. Such drift is tolerated while it stays below ``drift`` times the
    deciding level's predicted gain; larger drift decides itself (ratio ``-inf``).

    Returns ``(ratio, level)``; ``(None, None)`` when no level is predicted to change
    and none moved.
    """
    pred = f_before - f_predicted
    act = f_before - f_actual
    scale = rtol * (1.0 + np.abs(f_before))
    significant = np.flatnonzero(np.abs(pred) > scale)
    if significant.size == 0:
        moved = np.flatnonzero(np.abs(act) > scale)
        if moved.size == 0:
            return None, None
        k = int(moved[0])
        return (1.0 if act[k] >= 0 else -np.inf), k
    k = int(significant[0])
    worse = np.flatnonzero(-act[:k] > np.maximum(scale[:k], drift * abs(pred[k])))
    if worse.size:
        return -np.inf, int(worse[0])
    return float(act[k] / pred[k]), k


def with_trust_region(levels: Sequence[Level], nx: int, radius: float) -> list[Level]:
    """Prepend the trust-region level 0, merging compatible bounds of the first level."""
    lo = np.full(nx, -radius)
    up = np.full(nx, radius)
    levels = list(levels)
    if levels and (levels[0].x_lb is not None or levels[0].x_ub is not None):
        first = levels[0]
        blo = np.full(nx, -np.inf) if first.x_lb is None else np.asarray(first.x_lb, dtype=float)
        bup = np.full(nx, np.inf) if first.x_ub is None else np.asarray(first.x_ub, dtype=float)
        ok = (blo <= up) & (bup >= lo)  # the bound can be met within the radius
        lo = np.where(ok, np.maximum(lo, blo), lo)
        up = np.where(ok, np.minimum(up, bup), up)
        rest_lo = np.where(ok, -np.inf, blo)
        rest_up = np.where(ok, np.inf, bup)
        keep = np.isfinite(rest_lo) | np.isfinite(rest_up)
        levels[0] = Level(A_eq=first.A_eq, b_eq=first.b_eq, A_in=first.A_in, lb=first.lb,
                          ub=first.ub, x_lb=rest_lo if keep.any() else None,
                          x_ub=rest_up if keep.any() else None, name=first.name)
    return [Level(x_lb=lo, x_ub=up, name="trust region")] + levels


@dataclass
class StepInfo:
    """Diagnostics of one S-HLSP step (for logging and plots).

    Attributes
    ----------
    f : numpy.ndarray
        Nonlinear residuals ``f_k`` of every level at the point the step starts from.
    f_predicted : numpy.ndarray
        Their values predicted by the HLSP (linear model) after the step.
    radius : float
        Trust radius used for the step.
    step_norm : float
        Infinity norm of the tangent step.
    hit_radius : bool
        Whether the step reached the radius.
    hlsp_iterations : int
        Newton iterations of the HLSP solve.
    hlsp_status : str
        Status of the HLSP solve.
    eval_time, solve_time : float
        Seconds spent linearising and solving.
    ratio : float or None
        Reduction ratio that decided the radius (real time: of the previous step).
    accepted : bool
        Converge mode: whether the step was taken.
    corrected : bool
        Converge mode: the step was taken after a second-order correction.
    hlsp : Result or None
        The HLSP result itself (per-level iterations, KKT norms, n_r, ...).
    warm_start : WarmStart or None
        Real time: the record the HLSP was warm-started from (None: a cold start).
    """

    f: np.ndarray
    f_predicted: np.ndarray
    radius: float
    step_norm: float
    hit_radius: bool
    hlsp_iterations: int
    hlsp_status: str
    eval_time: float
    solve_time: float
    ratio: float | None = None
    accepted: bool = True
    corrected: bool = False
    hlsp: object = None
    warm_start: object = None


def _solve_step(levels, nx, radius, method, options, warm_start=None):
    t0 = time.perf_counter()
    res = solve(with_trust_region(levels, nx, radius), method=method, options=options, n=nx,
                warm_start=warm_start)
    dt = time.perf_counter() - t0
    dx = res.x
    f_pred = res.f[1:]
    step = float(np.max(np.abs(dx), initial=0.0))
    return dx, f_pred, step, step >= radius * (1 - 1e-6), res, dt


class Controller:
    """Real-time S-HLSP: one HLSP per control tick, every step accepted.

    Parameters
    ----------
    linearize, retract, nx
        See the module docstring.
    trust_region : TrustRegion or float
        The radius rule. A float ``r`` is the largest step per tick: no
        coordinate of a tangent step ever exceeds ``r`` (the radius starts at
        ``r``, shrinks after poor steps and regrows up to ``r``; see
        :func:`as_trust_region`). Pass a :class:`TrustRegion` with
        ``max_radius > radius`` for a radius that grows beyond its start.
    method : str
        HLSP method (``"auto"``, ``"nf"``, ``"ls"``, ``"snf"``).
    options : Options, optional
        HLSP options.
    warm_start : bool
        Start every HLSP from the previous tick's active sets (see
        :mod:`solver.warm_start`); the answer is the same, the work usually less.
        It works through the refinement: with ``Options(polish=False)`` every HLSP
        starts cold.

    Notes
    -----
    The ratio of the previous step is known at the next call, because the new
    linearisation at dx = 0 holds the actual residuals: no extra evaluation.
    :meth:`step` runs with one BLAS thread (see :mod:`solver.threads`).
    """

    def __init__(self, linearize: Linearize, retract: Retract, nx: int,
                 trust_region: TrustRegion | float = 0.1, method: str = "auto",
                 options: Options | None = None, warm_start: bool = True):
        self.linearize = linearize
        self.retract = retract
        self.nx = int(nx)
        self.trust_region = as_trust_region(trust_region)
        self.radius = self.trust_region.radius
        self.method = method
        self.options = options or Options()
        self.warm_start = bool(warm_start)
        self.last: StepInfo | None = None
        self._pending: tuple[np.ndarray, np.ndarray, bool] | None = None

    def reset(self) -> None:
        """Forget the previous step (the next call neither adapts the radius nor
        warm-starts)."""
        self.radius = self.trust_region.radius
        self.last = None
        self._pending = None

    @limit_blas_threads
    def step(self, u: np.ndarray) -> np.ndarray:
        """One control tick: linearise at ``u``, solve the HLSP, return the retracted point.

        Parameters
        ----------
        u : numpy.ndarray
            The current point.

        Returns
        -------
        numpy.ndarray
            ``retract(u, dx)`` with ``max |dx_i| <= radius <= trust_region.max_radius``.
        """
        t0 = time.perf_counter()
        levels = self.linearize(u)
        t_eval = time.perf_counter() - t0
        f = level_objectives_at_zero(levels)
        ratio = None
        if self._pending is not None:
            f_before, f_pred, hit = self._pending
            if f_before.shape == f.shape:
                ratio, _ = reduction_ratio(f_before, f_pred, f)
                self.radius = adapt_radius(self.radius, ratio, hit, self.trust_region)
        guess = self.last.hlsp.warm_start if self.warm_start and self.last is not None else None
        dx, f_pred, step, hit, res, t_solve = _solve_step(levels, self.nx, self.radius,
                                                          self.method, self.options, guess)
        self._pending = (f, f_pred, hit)
        self.last = StepInfo(f=f, f_predicted=f_pred, radius=self.radius, step_norm=step,
                             hit_radius=hit, hlsp_iterations=res.iterations,
                             hlsp_status=res.status, eval_time=t_eval, solve_time=t_solve,
                             ratio=ratio, accepted=True, hlsp=res, warm_start=guess)
        if not np.all(np.isfinite(dx)):  # pragma: no cover - the solver never returns NaN
            raise FloatingPointError("HLSP step is not finite")
        return self.retract(u, dx)


@dataclass
class LevelResidual:
    """One level's residual at the end of :func:`solve_sequential`."""

    name: str
    f: float
    residual_norm: float


@dataclass
class SequentialResult:
    """Outcome of :func:`solve_sequential`.

    Attributes
    ----------
    u : numpy.ndarray
        The final point.
    status : str
        ``"converged"`` (lexicographic stationary point), ``"max_iter"`` or
        ``"radius_collapsed"`` (no acceptable step even at the minimal radius).
    success : bool
        ``status == "converged"``.
    iterations : int
        HLSP solves performed.
    f : numpy.ndarray
        Per-level objectives (squared residual norms) at ``u``.
    residual_norms : numpy.ndarray
        ``sqrt(f)``.
    levels : list of LevelResidual
        Per level: name, ``f`` and ``residual_norm``.
    history : list of StepInfo
        One entry per iteration.
    """

    u: np.ndarray
    status: str
    success: bool
    iterations: int
    f: np.ndarray
    residual_norms: np.ndarray
    levels: list[LevelResidual] = field(default_factory=list)
    history: list[StepInfo] = field(default_factory=list)


@limit_blas_threads
def solve_sequential(linearize: Linearize, retract: Retract, u0: np.ndarray, nx: int,
                     max_iter: int = 100, tol: float = 1e-8,
                     trust_region: TrustRegion | float = 0.1, method: str = "auto",
                     options: Options | None = None, warm_start: bool = True) -> SequentialResult:
    """Iterate S-HLSP to a lexicographic stationary point (converge mode).

    Parameters
    ----------
    linearize, retract, nx
        See the module docstring.
    u0 : numpy.ndarray
        Starting point.
    max_iter : int
        HLSP solves allowed.
    tol : float
        Stationarity: the step's infinity norm below ``tol`` (without touching the
        radius) and every level's predicted reduction below ``tol (1 + f_k)``.
    trust_region : TrustRegion or float
        The radius rule. A float is the initial radius, which may grow up to
        ``max(1, radius)`` (see :func:`converge_trust_region`; unlike
        :class:`Controller`, where a float is a bound). Pass
        ``TrustRegion(radius=r, max_radius=r)`` to bound every step by ``r``.
    method, options
        Passed to :func:`solver.solve`.
    warm_start : bool
        Start every HLSP from the previous one's active sets.

    Returns
    -------
    SequentialResult

    Notes
    -----
    Runs with one BLAS thread (see :mod:`solver.threads`).
    """
    tr = converge_trust_region(trust_region)
    if max_iter < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    options = options or Options()
    u = np.array(u0, dtype=float)
    radius = tr.radius
    t0 = time.perf_counter()
    levels = linearize(u)
    t_eval = time.perf_counter() - t0
    f = level_objectives_at_zero(levels)
    history: list[StepInfo] = []
    status = "max_iter"
    guess = None
    for it in range(max_iter):
        dx, f_pred, step, hit, res, t_solve = _solve_step(levels, nx, radius, method, options,
                                                          guess)
        if warm_start:
            guess = res.warm_start
        info = StepInfo(f=f, f_predicted=f_pred, radius=radius, step_norm=step, hit_radius=hit,
                        hlsp_iterations=res.iterations, hlsp_status=res.status,
                        eval_time=t_eval, solve_time=t_solve, hlsp=res)
        history.append(info)
        predicted = f - f_pred
        if not hit and step <= tol and np.all(np.abs(predicted) <= tol * (1.0 + f)):
            status = "converged"
            break
        u_new = retract(u, dx)
        t0 = time.perf_counter()
        levels_new = linearize(u_new)
        t_eval = time.perf_counter() - t0
        f_new = level_objectives_at_zero(levels_new)
        ratio, k_dec = reduction_ratio(f, f_pred, f_new)
        if ratio is not None and ratio <= tr.accept:
            # second-order correction: the step left the curved optimal set of the
            # levels above (or at) the deciding one; restore them from the new point
            # and judge the corrected point against the original prediction
            dx_c = _solve_step(levels_new[: k_dec + 1], nx, radius, method, options)[0]
            u_c = retract(u_new, dx_c)
            levels_c = linearize(u_c)
            f_c = level_objectives_at_zero(levels_c)
            ratio_c, _ = reduction_ratio(f, f_pred, f_c)
            info.corrected = ratio_c is not None and ratio_c > tr.accept
            if info.corrected:
                u_new, levels_new, f_new, ratio = u_c, levels_c, f_c, ratio_c
        info.ratio = ratio
        if ratio is None:
            # nothing changes any more: the point is stationary up to the step
            info.accepted = True
            u, levels, f = u_new, levels_new, f_new
            if step <= tol:
                status = "converged"
                break
            continue
        info.accepted = ratio > tr.accept
        if info.accepted:
            u, levels, f = u_new, levels_new, f_new
        radius_new = adapt_radius(radius, ratio, hit, tr)
        if not info.accepted and radius <= tr.min_radius:
            status = "radius_collapsed"
            break
        radius = radius_new
    log.debug("S-HLSP %s after %d iterations", status, len(history))
    names = [lvl.name or f"level {k + 1}" for k, lvl in enumerate(levels)]
    return SequentialResult(u=u, status=status, success=status == "converged",
                            iterations=len(history), f=f, residual_norms=np.sqrt(f),
                            levels=[LevelResidual(nm, float(fk), float(np.sqrt(fk)))
                                    for nm, fk in zip(names, f)],
                            history=history)
