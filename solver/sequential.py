"""Sequential hierarchical least squares (S-HLSP) with a trust region on level 0.

The nonlinear hierarchy is given numerically, by callbacks:

* ``linearize(u) -> list[Level]``: the HLSP in the tangent step ``dx`` at ``u``
  (an equality row with value ``f(u)`` and target ``t`` reads ``J dx = t - f(u)``,
  so at ``dx = 0`` every level's objective is the nonlinear residual at ``u``);
* ``retract(u, dx) -> u'``: the step on the manifold of the unknown
  (``u + dx`` for Euclidean unknowns);
* ``nx``: the size of the tangent step;
* optionally ``curvature(u, weights) -> (nx, nx)``: second derivatives of the
  rows (see :class:`CurvatureWeights`), for the second-order mode.

Level 0 is the trust region ``-rho s_i <= dx_i <= rho s_i`` (``s`` the optional
per-coordinate scale of :class:`TrustRegion`, 1 by default). Bounds of the first
level on the same coordinates are merged into it (the tighter bound wins) where
they are compatible, so no constraint appears twice; incompatible ones (a bound
that cannot be met within the radius) stay on their level, whose violation the
HLSP then minimises.

Two modes (Pfeiffer et al. 2018, 2023; paper section 5):

* :class:`Controller` (real time): one HLSP per call, every step accepted; the
  radius is adapted at the next call from the ratio of actual to predicted
  reduction of the highest-priority level whose residual changed, both measured
  with the same model (parameters): see :meth:`Controller.step`.
* :func:`solve_sequential` (converge): steps accepted or rejected by that ratio,
  the radius shrunk on rejection, until a lexicographic first-order stationary
  point (every level's step and predicted reduction below the tolerance) or
  ``max_iter``.

Second order (:class:`HierarchicalNewton`, the hierarchical Newton's method of
Pfeiffer et al. 2023): first-order (Gauss-Newton) S-HLSP cannot converge where a
level's residual stays nonzero, because that level's optimal set is curved and
its linearisation does not see the curvature. Such a level is given, in the
subspace the levels above leave free, the Newton model of its Lagrangian
(residual-weighted row Hessians, and the curvature of the levels above through
its multipliers), in least-squares form: a factor of the projected Hessian
replaces its equality rows. Levels that can still be met keep their first-order
rows. See :class:`HierarchicalNewton` for the form and the regularisation.

Radii bound the (scaled) infinity norm of the tangent step (rad for revolute
joints, m for prismatic ones). A plain number ``r`` means, in real time, the
largest step per tick (:func:`as_trust_region`: the radius only shrinks and
regrows up to ``r``), and in converge mode the initial radius of the optimiser,
which may grow up to ``max(1, r)`` (:func:`converge_trust_region`). A
:class:`TrustRegion` sets the whole rule in either mode.

Both run with one BLAS thread (see :mod:`solver.threads`).
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .hierarchical_newton import Curvature, CurvatureWeights, HierarchicalNewton
from .level import Level
from .level_model import level_objectives_at, level_objectives_at_zero, predicted_objectives
from .core import solve, solve_packed_tick
from .jit_packed import scaled_max_abs
from .packed import PackedLevels, compiled_glue, solve_packed_levels
from .options import Options
from .threads import limit_blas_threads

__all__ = ["TrustRegion", "Controller", "StepInfo", "SequentialResult", "LevelResidual",
           "CurvatureWeights", "HierarchicalNewton", "UnmetLevelWarning", "solve_sequential",
           "adapt_radius", "as_trust_region", "converge_trust_region", "level_objectives_at",
           "level_objectives_at_zero", "predicted_objectives", "reduction_ratio",
           "with_trust_region"]

log = logging.getLogger(__name__)

Linearize = Callable[[np.ndarray], Sequence[Level]]
Retract = Callable[[np.ndarray, np.ndarray], np.ndarray]

#: relative change of a level's objective below which it counts as unchanged
#: (rounding and the HLSP's own tolerance)
CHANGE_RTOL = 1e-9
#: second-order corrections tried on a poor step before it is rejected
SOC_STEPS = 2
#: minimum-norm corrections of the levels above the last tried when converge mode stops
#: without convergence
RESTORE_STEPS = 3


class UnmetLevelWarning(UserWarning):
    """Converge mode stopped at a point that leaves a level unmet that its model could meet."""


# ----------------------------------------------------------------------------- trust region

@dataclass(frozen=True)
class TrustRegion:
    """Trust-region level 0 of S-HLSP: ``-radius s_i <= dx_i <= radius s_i``, and its adaptation.

    Radii are bounds on the infinity norm of the tangent step ``dx`` (every
    coordinate), divided by the coordinate's ``scale`` when one is given: rad for
    revolute joints, m for prismatic joints and the translation of a free-flyer
    base, rad for its rotation (the tangent of the quaternion); for a plain
    vector unknown, the units of the unknown itself. Real time, a radius is the
    most any (unscaled) coordinate moves in one tick.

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
    scale : sequence of float, optional
        Per tangent coordinate, the size of one unit of radius: coordinate ``i``
        moves at most ``radius * scale[i]`` (e.g. newtons against metres and
        rad/s in an optimal-control problem). Default: 1 for every coordinate.

    Raises
    ------
    ValueError
        Unless ``0 < min_radius <= radius <= max_radius``,
        ``0 <= accept <= poor < good``, ``grow > 1``, ``0 < shrink < 1`` and
        every scale is positive and finite.
    """

    radius: float = 0.1
    min_radius: float = 1e-8
    max_radius: float = 1.0
    good: float = 0.75
    poor: float = 0.25
    grow: float = 2.0
    shrink: float = 0.25
    accept: float = 0.1
    scale: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not (0 < self.min_radius <= self.radius <= self.max_radius):
            raise ValueError("TrustRegion needs 0 < min_radius <= radius <= max_radius, got "
                             f"{self.min_radius}, {self.radius}, {self.max_radius}")
        if not (0 <= self.accept <= self.poor < self.good):
            raise ValueError("TrustRegion needs 0 <= accept <= poor < good")
        if not (self.grow > 1 and 0 < self.shrink < 1):
            raise ValueError("TrustRegion needs grow > 1 and 0 < shrink < 1")
        if self.scale is not None:
            scale = np.asarray(self.scale, dtype=float).ravel()
            if scale.size == 0 or not np.all(np.isfinite(scale) & (scale > 0)):
                raise ValueError("TrustRegion.scale must be positive and finite, got "
                                 f"{self.scale!r}")
            object.__setattr__(self, "scale", tuple(float(s) for s in scale))

    def scale_vector(self, nx: int) -> np.ndarray:
        """The per-coordinate scale as an array of size ``nx`` (ones when unset).

        Raises
        ------
        ValueError
            When a scale was given with another size.
        """
        if self.scale is None:
            return np.ones(nx)
        if len(self.scale) != nx:
            raise ValueError(f"TrustRegion.scale has {len(self.scale)} entries, the tangent "
                             f"step has {nx}")
        return np.array(self.scale)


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


def adapt_radius(radius: float, ratio: float | None, hit_radius: bool, tr: TrustRegion,
                 step_norm: float | None = None) -> float:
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
    step_norm : float, optional
        Converge mode: the (scaled) norm of the poor step; the radius shrinks from
        it when it is shorter than the radius (the next step must differ).

    Returns
    -------
    float
        The new radius, within ``[tr.min_radius, tr.max_radius]``.
    """
    if ratio is None:
        return radius
    if ratio < tr.poor:
        if step_norm is not None and 0 < step_norm < radius:
            radius = step_norm
        radius *= tr.shrink
    elif ratio > tr.good and hit_radius:
        radius *= tr.grow
    return float(min(max(radius, tr.min_radius), tr.max_radius))


def reduction_ratio(f_before: np.ndarray, f_predicted: np.ndarray, f_actual: np.ndarray,
                    rtol: float = CHANGE_RTOL,
                    drift: float = 0.1) -> tuple[float | None, int | None]:
    """Ratio of actual to predicted reduction at the highest-priority level that changed.

    Levels are read in priority order. A level whose predicted and actual changes
    are both at its rounding level (below ``rtol (1 + f)``; a prediction up to ten
    times that counts too when the actual change is below it) is passed over: it
    neither decides nor counts as drift, so steps at an optimum are never rejected
    over rounding or the HLSP's own tolerance. The deciding level is the first one
    whose *predicted* change is significant. Levels above it that were predicted
    unchanged but moved worse (a step along the curved optimal set of those levels
    moves them by higher-order terms, which the next linearisation repairs) are
    tolerated while their loss stays below ``drift`` times the deciding level's
    predicted gain; a larger loss decides itself (ratio ``-inf``).

    Returns ``(ratio, level)``, ``level`` the deciding one (the levels up to it are
    those a second-order correction restores); ``(None, None)`` when no level changed
    beyond rounding.
    """
    pred = np.asarray(f_before, float) - np.asarray(f_predicted, float)
    act = np.asarray(f_before, float) - np.asarray(f_actual, float)
    scale = rtol * (1.0 + np.abs(f_before))
    losses: list[int] = []       # moved worse without a significant prediction
    improved = None
    for k in range(pred.size):
        sig_act = abs(act[k]) > scale[k]
        sig_pred = abs(pred[k]) > scale[k] and (sig_act or abs(pred[k]) > 10 * scale[k])
        if not sig_pred:
            if sig_act and act[k] < 0:
                losses.append(k)
            elif sig_act and improved is None:
                improved = k
            continue
        if any(-act[j] > max(scale[j], drift * abs(pred[k])) for j in losses):
            return -np.inf, k
        return float(act[k] / pred[k]), k
    if losses:
        return -np.inf, losses[0]
    if improved is not None:
        return 1.0, improved
    return None, None


def with_trust_region(levels: Sequence[Level], nx: int, radius: float,
                      scale: np.ndarray | None = None) -> list[Level]:
    """Prepend the trust-region level 0, merging compatible bounds of the first level.

    Parameters
    ----------
    levels : sequence of Level
        The linearised hierarchy.
    nx : int
        Size of the tangent step.
    radius : float
        Trust radius.
    scale : numpy.ndarray, optional
        Per-coordinate scale: coordinate ``i`` is bounded by ``radius * scale[i]``.

    Returns
    -------
    list of Level
        ``[trust region] + levels``, the first level's mergeable bounds moved into it.
    """
    if type(levels) is PackedLevels:
        return levels.with_trust_region(radius, None if scale is None
                                        else np.asarray(scale, float)).levels()
    half = np.full(nx, float(radius)) if scale is None else radius * np.asarray(scale, float)
    lo, up = -half, half.copy()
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


# ----------------------------------------------------------------------------- second order


@dataclass
class StepInfo:
    """Diagnostics of one S-HLSP step (for logging and plots).

    Attributes
    ----------
    f : numpy.ndarray
        Nonlinear residuals ``f_k`` of every level at the point the step starts from.
    f_predicted : numpy.ndarray
        Their values predicted by the HLSP model after the step (first or second order).
    radius : float
        Trust radius used for the step.
    step_norm : float
        Infinity norm of the tangent step (divided by the trust region's scale).
    hit_radius : bool
        Whether the step reached the radius.
    hlsp_iterations : int
        Newton iterations of the HLSP solve.
    hlsp_status : str
        Status of the HLSP solve.
    eval_time, solve_time : float
        Seconds spent linearising (with the curvature, when evaluated) and solving.
    ratio : float or None
        Reduction ratio that decided the radius (real time: of the previous step;
        None with a fixed radius, ``min_radius == max_radius``, which needs none).
    accepted : bool
        Converge mode: whether the step was taken.
    corrected : bool
        Converge mode: the step was taken after a second-order correction.
    hlsp : Result or None
        The HLSP result itself (per-level iterations, KKT norms, n_r, ...).
    warm_start : WarmStart or None
        Real time: the record the HLSP was warm-started from (None: a cold start).
    newton_levels : tuple of int
        Levels (0-based, hierarchy order) solved with their second-order model.
    curvature_time : float
        Seconds spent on second-order models (Hessian evaluation and factors).
    ratio_skipped : bool
        Real time: the model changed since the previous step (new parameters) and
        no same-model objectives were given, so the radius was kept.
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
    newton_levels: tuple[int, ...] = ()
    curvature_time: float = 0.0
    ratio_skipped: bool = False


@dataclass
class _Step:
    dx: np.ndarray
    f_pred: np.ndarray       # predicted objectives (the model's change applied to f)
    predicted: np.ndarray    # predicted reductions
    step: float
    hit: bool
    res: object
    time: float
    finite: bool = True


_ONE = np.ones(1)


def _solve_step(model, levels, own_curvature, nx, radius, method, options, f, warm_start=None,
                scale=None) -> _Step:
    """Solve the HLSP of ``model`` (with the trust region); predict by the Taylor model."""
    t0 = time.perf_counter()
    f_pred = None
    if type(model) is PackedLevels:    # kept packed down to the compiled core
        if model is levels and compiled_glue():
            # the trust region, the solve and the prediction in one compiled call
            res, f_pred = solve_packed_tick(model, radius, scale, method, options,
                                            warm_start)
        else:
            res = solve_packed_levels(model.with_trust_region(radius, scale), method,
                                      options, warm_start)
    else:
        res = solve(with_trust_region(model, nx, radius, scale), method=method,
                    options=options, n=nx, warm_start=warm_start)
    dt = time.perf_counter() - t0
    dx = res.x
    if f_pred is None:   # (the one-call tick made it already)
        if type(levels) is PackedLevels and not own_curvature:
            f_pred = levels.objectives_at(dx)
        else:
            f_pred = predicted_objectives(levels, dx, own_curvature)
    if compiled_glue() and dx.dtype == np.float64 and dx.ndim == 1:
        step, finite = scaled_max_abs(dx, _ONE if scale is None else scale, scale is not None)
    else:
        scaled = dx if scale is None else dx / scale
        step = float(np.max(np.abs(scaled), initial=0.0))
        finite = bool(np.all(np.isfinite(dx)))
    return _Step(dx, f_pred, f - f_pred, step, step >= radius * (1 - 1e-6), res, dt, finite)


# ----------------------------------------------------------------------------- real time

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
        ``max_radius > radius`` for a radius that grows beyond its start, and
        with ``scale`` for per-coordinate radii.
    method : str
        HLSP method (``"auto"``, ``"nf"``, ``"ls"``, ``"snf"``).
    options : Options, optional
        HLSP options.
    warm_start : bool
        Start every HLSP from the previous tick's active sets (see
        :mod:`solver.warm_start`); the answer is the same, the work usually less.
        It works through the refinement: with ``Options(polish=False)`` every HLSP
        starts cold.
    curvature : callable, optional
        Second derivatives of the rows (see :class:`CurvatureWeights`).
    second_order : bool
        Give levels whose residual stays nonzero their second-order model
        (:class:`HierarchicalNewton`, using the previous tick's multipliers);
        needs ``curvature``.

    Notes
    -----
    The ratio of the previous step is known at the next call, because the new
    linearisation at dx = 0 holds the actual residuals: no extra evaluation, as
    long as the model (the parameters) did not change; see :meth:`step`.
    :meth:`step` runs with one BLAS thread (see :mod:`solver.threads`).
    """

    def __init__(self, linearize: Linearize, retract: Retract, nx: int,
                 trust_region: TrustRegion | float = 0.1, method: str = "auto",
                 options: Options | None = None, warm_start: bool = True,
                 curvature: Curvature | None = None, second_order: bool = False):
        self.linearize = linearize
        self.retract = retract
        self.nx = int(nx)
        self.trust_region = as_trust_region(trust_region)
        self.scale = None if self.trust_region.scale is None else \
            self.trust_region.scale_vector(self.nx)
        self.radius = self.trust_region.radius
        self.method = method
        self.options = options or Options()
        self.warm_start = bool(warm_start)
        if second_order and curvature is None:
            raise ValueError("second_order=True needs a curvature callback")
        self.newton = HierarchicalNewton(curvature, self.nx, self.scale,
                                         reach=self.trust_region.max_radius) \
            if second_order else None
        self.last: StepInfo | None = None
        self._pending: tuple[np.ndarray, np.ndarray, bool] | None = None

    def reset(self) -> None:
        """Forget the previous step (the next call neither adapts the radius nor
        warm-starts)."""
        self.radius = self.trust_region.radius
        self.last = None
        self._pending = None
        if self.newton is not None:
            self.newton.reset()

    def warm_up(self, u: np.ndarray) -> float:
        """Run one tick at ``u`` and forget it: the first step's one-off costs paid now.

        The first tick of a process pays for loading the compiled core from its cache
        (about 0.2-0.3 s, once per process; the first compile, once per machine, takes
        minutes) and for the first calls into LAPACK and the model's functions; call this
        before the control loop starts. The controller's state (radius, last step,
        warm start) is left as it was: the next :meth:`step` is the one it would have
        been without this call.

        Parameters
        ----------
        u : numpy.ndarray
            A point to linearise at (e.g. the initial one).

        Returns
        -------
        float
            The wall time of that tick (s).
        """
        state = (self.radius, self.last, self._pending,
                 None if self.newton is None else self.newton.state())
        t0 = time.perf_counter()
        try:
            self.step(u)
        finally:
            self.radius, self.last, self._pending, newton = state
            if newton is not None:
                self.newton.restore(newton)
        return time.perf_counter() - t0

    @limit_blas_threads
    def step(self, u: np.ndarray, previous_model_objectives: np.ndarray | None = None,
             model_changed: bool = False) -> np.ndarray:
        """One control tick: linearise at ``u``, solve the HLSP, return the retracted point.

        Parameters
        ----------
        u : numpy.ndarray
            The current point.
        previous_model_objectives : numpy.ndarray, optional
            Every level's objective at ``u`` under the model of the previous step
            (its parameters), when that model changed since: the previous step's
            ratio compares it with that step's prediction, so that a change of
            parameters (a new measurement, a moved target) does not look like a
            model error.
        model_changed : bool
            The model changed since the previous step; without
            ``previous_model_objectives`` the ratio is skipped (radius kept).

        Returns
        -------
        numpy.ndarray
            ``retract(u, dx)`` with ``max |dx_i| / scale_i <= radius <= trust_region.max_radius``.
        """
        t0 = time.perf_counter()
        levels = self.linearize(u)
        t_eval = time.perf_counter() - t0
        f = level_objectives_at_zero(levels)
        ratio = None
        skipped = False
        tr = self.trust_region
        if self._pending is not None and tr.min_radius < tr.max_radius:
            # (a fixed radius needs no ratio)
            f_before, f_pred, hit = self._pending
            actual = f
            if previous_model_objectives is not None:
                actual = np.asarray(previous_model_objectives, dtype=float)
            elif model_changed:
                actual = None
                skipped = True
            if actual is not None and f_before.shape == actual.shape:
                ratio, _ = reduction_ratio(f_before, f_pred, actual)
                self.radius = adapt_radius(self.radius, ratio, hit, self.trust_region)
        guess = self.last.hlsp.warm_start if self.warm_start and self.last is not None else None
        model, used, t_curv = levels, {}, 0.0
        if self.newton is not None:
            t1 = time.perf_counter()
            model, used = self.newton.model(levels, u)
            t_curv = time.perf_counter() - t1
        st = _solve_step(model, levels, used, self.nx, self.radius, self.method, self.options,
                         f, guess, self.scale)
        self._pending = (f, st.f_pred, st.hit)
        self.last = StepInfo(f=f, f_predicted=st.f_pred, radius=self.radius,
                             step_norm=st.step, hit_radius=st.hit,
                             hlsp_iterations=st.res.iterations, hlsp_status=st.res.status,
                             eval_time=t_eval + t_curv, solve_time=st.time, ratio=ratio,
                             accepted=True, hlsp=st.res, warm_start=guess,
                             newton_levels=tuple(sorted(used)) if used else (),
                             curvature_time=t_curv,
                             ratio_skipped=skipped)
        if not st.finite:  # pragma: no cover - the solver never returns NaN
            raise FloatingPointError("HLSP step is not finite")
        return self.retract(u, st.dx)


# ----------------------------------------------------------------------------- converge mode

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
        ``"converged"`` (lexicographic first-order stationary point), ``"max_iter"``
        or ``"radius_collapsed"`` (no acceptable step even at the minimal radius).
    success : bool
        ``status == "converged"``.
    iterations : int
        HLSP solves performed (second-order corrections not counted).
    f : numpy.ndarray
        Per-level objectives (squared residual norms) at ``u``.
    residual_norms : numpy.ndarray
        ``sqrt(f)``.
    levels : list of LevelResidual
        Per level: name, ``f`` and ``residual_norm``.
    history : list of StepInfo
        One entry per iteration.
    message : str
        What the status means here.
    unmet : list of str
        Without convergence: levels whose residual at ``u`` is significant although
        the last HLSP predicted it could be met (e.g. dynamics left violated);
        a :class:`UnmetLevelWarning` names them.
    second_order : bool
        Whether any level was solved with its second-order model.
    hlsp_solves : int
        HLSP solves in all, second-order corrections included.
    """

    u: np.ndarray
    status: str
    success: bool
    iterations: int
    f: np.ndarray
    residual_norms: np.ndarray
    levels: list[LevelResidual] = field(default_factory=list)
    history: list[StepInfo] = field(default_factory=list)
    message: str = ""
    unmet: list[str] = field(default_factory=list)
    second_order: bool = False
    hlsp_solves: int = 0


def _stationary(st: _Step, f: np.ndarray, tol: float) -> bool:
    """The stopping test: the step and every level's predicted reduction below ``tol``."""
    return (not st.hit and st.step <= tol
            and bool(np.all(np.abs(st.predicted) <= tol * (1.0 + np.abs(f)))))


@limit_blas_threads
def solve_sequential(linearize: Linearize, retract: Retract, u0: np.ndarray, nx: int,
                     max_iter: int = 100, tol: float = 1e-8,
                     trust_region: TrustRegion | float = 0.1, method: str = "auto",
                     options: Options | None = None, warm_start: bool = True,
                     curvature: Curvature | None = None,
                     second_order: bool | None = None) -> SequentialResult:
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
        Stationarity: the step's (scaled) infinity norm below ``tol`` without
        touching the radius, and every level's predicted reduction below
        ``tol (1 + f_k)``.
    trust_region : TrustRegion or float
        The radius rule. A float is the initial radius, which may grow up to
        ``max(1, radius)`` (see :func:`converge_trust_region`; unlike
        :class:`Controller`, where a float is a bound). Pass
        ``TrustRegion(radius=r, max_radius=r)`` to bound every step by ``r``.
    method, options
        Passed to :func:`solver.solve`.
    warm_start : bool
        Start every HLSP from the previous one's active sets.
    curvature : callable, optional
        Second derivatives of the rows (see :class:`CurvatureWeights`).
    second_order : bool, optional
        Give levels whose residual stays nonzero their second-order model
        (:class:`HierarchicalNewton`). Default: when ``curvature`` is given.
        ``False`` is first order (Gauss-Newton) throughout.

    Returns
    -------
    SequentialResult

    Warns
    -----
    UnmetLevelWarning
        When the iteration stops without convergence at a point where a level is
        unmet that the last HLSP could meet.

    Notes
    -----
    A step is judged by the ratio of the actual to the predicted reduction
    (:func:`reduction_ratio`; predictions by every level's Taylor model, second order
    where it has its Newton model). A poor step is retried after up to
    :data:`SOC_STEPS` second-order corrections (the levels up to the deciding one
    restored from the new point by a minimum-norm step of their model there) and
    rejected otherwise; a corrected step keeps the radius, a poor one shrinks it
    (from the step's length when that is shorter), a good one that reached it grows
    it. Steps whose changes are all at rounding level are taken without touching the
    radius, so that it cannot collapse at an optimum. A stop without convergence first
    repairs the levels above the last that the last step left off their optimal sets
    (:func:`_restore_higher_levels`). Runs with one BLAS thread (see
    :mod:`solver.threads`).
    """
    tr = converge_trust_region(trust_region)
    if max_iter < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    if second_order is None:
        second_order = curvature is not None
    if second_order and curvature is None:
        raise ValueError("second_order=True needs a curvature callback")
    options = options or Options()
    scale = None if tr.scale is None else tr.scale_vector(nx)
    newton = HierarchicalNewton(curvature, nx, scale, reach=tr.max_radius) \
        if second_order else None
    u = np.array(u0, dtype=float)
    radius = tr.radius
    t0 = time.perf_counter()
    levels = linearize(u)
    t_eval = time.perf_counter() - t0
    f = level_objectives_at_zero(levels)
    history: list[StepInfo] = []
    status = "max_iter"
    guess = None
    point = 0          # identifies u for the model cache
    used_newton = False
    last = None
    corrections = 0
    for _ in range(max_iter):
        model, used, t_curv = levels, {}, 0.0
        if newton is not None:
            t1 = time.perf_counter()
            model, used = newton.model(levels, u, key=point)
            t_curv = time.perf_counter() - t1
            used_newton |= bool(used)
        st = _solve_step(model, levels, used, nx, radius, method, options, f, guess, scale)
        last = st
        if warm_start:
            guess = st.res.warm_start
        info = StepInfo(f=f, f_predicted=st.f_pred, radius=radius, step_norm=st.step,
                        hit_radius=st.hit, hlsp_iterations=st.res.iterations,
                        hlsp_status=st.res.status, eval_time=t_eval + t_curv,
                        solve_time=st.time, hlsp=st.res, newton_levels=tuple(sorted(used)),
                        curvature_time=t_curv)
        history.append(info)
        t_eval = 0.0
        if _stationary(st, f, tol):
            status = "converged"
            break
        u_new = retract(u, st.dx)
        t0 = time.perf_counter()
        levels_new = linearize(u_new)
        t_eval = time.perf_counter() - t0
        f_new = level_objectives_at_zero(levels_new)
        ratio, k_dec = reduction_ratio(f, st.f_pred, f_new)
        if ratio is not None and ratio <= tr.accept:
            # second-order correction: restore the levels up to the deciding one from
            # the new point (a few times: it converges quadratically), judged against
            # the original prediction
            u_c, levels_c = u_new, levels_new
            for _ in range(SOC_STEPS):
                corrected = _second_order_correction(levels_c, k_dec, retract, u_c, nx, radius,
                                                     method, options, scale, linearize, newton)
                corrections += 1
                if corrected is None:
                    break
                u_c, levels_c, f_c = corrected
                ratio_c, _ = reduction_ratio(f, st.f_pred, f_c)
                if ratio_c is not None and ratio_c > tr.accept:
                    info.corrected = True
                    u_new, levels_new, f_new, ratio = u_c, levels_c, f_c, ratio_c
                    break
        info.ratio = ratio
        if ratio is None:
            # nothing changes any more (up to rounding): the point is stationary up to
            # the step; the radius is kept
            info.accepted = True
            u, levels, f = u_new, levels_new, f_new
            point += 1
            if st.step <= tol:
                status = "converged"
                break
            continue
        info.accepted = ratio > tr.accept
        if info.accepted and not info.corrected and k_dec:
            drifted = f_new[:k_dec] - f[:k_dec] > CHANGE_RTOL * (1.0 + np.abs(f[:k_dec]))
            if drifted.any():
                # a good step that drifted off the curved optimal sets of the levels above
                # the deciding one: restore them now (their model at the new point,
                # minimum norm) when that keeps the step good
                corrected = _second_order_correction(levels_new, k_dec - 1, retract, u_new,
                                                     nx, radius, method, options, scale,
                                                     linearize, newton)
                corrections += 1
                if corrected is not None:
                    u_c, levels_c, f_c = corrected
                    ratio_c, _ = reduction_ratio(f, st.f_pred, f_c)
                    if ratio_c is not None and ratio_c > tr.accept and \
                            np.all(f_c[:k_dec] <= f_new[:k_dec]):
                        u_new, levels_new, f_new = u_c, levels_c, f_c
                        info.corrected = True
        if info.accepted:
            u, levels, f = u_new, levels_new, f_new
            point += 1
        # a step that needed a second-order correction showed a model too coarse for
        # this radius: it is taken, and the radius kept rather than grown
        radius_new = radius if info.corrected else adapt_radius(radius, ratio, st.hit, tr,
                                                                st.step)
        if not info.accepted and radius <= tr.min_radius:
            status = "radius_collapsed"
            break
        radius = radius_new
    if status != "converged":
        # the last accepted step may have left the curved optimal sets of higher levels
        # (drift the next linearisation would repair): repair it before returning
        restored = _restore_higher_levels(levels, f, last, retract, u, nx, radius, method, options,
                                          scale, linearize, newton, tol)
        corrections += restored[3]
        if restored[3]:
            u, levels, f = restored[:3]
    log.debug("S-HLSP %s after %d iterations", status, len(history))
    names = [lvl.name or f"level {k + 1}" for k, lvl in enumerate(levels)]
    unmet = _unmet_levels(names, f, last, tol) if status != "converged" else []
    message = {"converged": "lexicographic first-order stationary point",
               "max_iter": f"stopped after {len(history)} iterations before the stationarity "
                           "test passed",
               "radius_collapsed": "no acceptable step at the minimal trust radius"}[status]
    if unmet:
        message += f"; levels left unmet although their model could meet them: {unmet}"
        warnings.warn(f"S-HLSP {status}: the returned point leaves level(s) {unmet} unmet "
                      "although the last linearisation could meet them", UnmetLevelWarning,
                      stacklevel=_caller_stacklevel())
    return SequentialResult(u=u, status=status, success=status == "converged",
                            iterations=len(history), f=f, residual_norms=np.sqrt(f),
                            levels=[LevelResidual(nm, float(fk), float(np.sqrt(fk)))
                                    for nm, fk in zip(names, f)],
                            history=history, message=message, unmet=unmet,
                            second_order=used_newton, hlsp_solves=len(history) + corrections)


def _caller_stacklevel() -> int:
    """``stacklevel`` of the first frame outside this library (the user's call)."""
    import os
    import sys

    roots = tuple(os.path.dirname(os.path.abspath(m.__file__)) + os.sep
                  for m in (sys.modules[__package__],
                            sys.modules.get("hlsp_model")) if m is not None and m.__file__)
    frame, level = sys._getframe(1), 1
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(roots):
        frame, level = frame.f_back, level + 1
    return level


def _second_order_correction(levels_new, k_dec, retract, u_new, nx, radius, method, options,
                             scale, linearize, newton: "HierarchicalNewton | None" = None):
    """Restore levels ``<= k_dec`` from the new point by a minimum-norm step.

    The step left the curved optimal set of the levels above (or at) the deciding
    one; their model at the new point (second order where a residual stays nonzero)
    brings it back, and the last level (``dx = 0`` in the scaled norm) picks the
    smallest such step so that the lower levels' progress is kept.
    """
    if k_dec is None:
        return None
    s = np.ones(nx) if scale is None else np.asarray(scale, dtype=float)
    prefix = list(levels_new[: k_dec + 1])
    if newton is not None and any(newton.newton[: k_dec + 1]):
        prefix = newton.prefix_model(prefix, u_new)
    restore = prefix + [Level(A_eq=np.diag(1.0 / s), b_eq=np.zeros(nx), name="minimum norm")]
    res = solve(with_trust_region(restore, nx, radius, scale), method=method, options=options,
                n=nx)
    if not np.all(np.isfinite(res.x)):  # pragma: no cover - the solver never returns NaN
        return None
    u_c = retract(u_new, res.x)
    levels_c = linearize(u_c)
    return u_c, levels_c, level_objectives_at_zero(levels_c)


def _restore_higher_levels(levels, f, last, retract, u, nx, radius, method, options, scale,
                           linearize, newton, tol, rounds: int = RESTORE_STEPS):
    """Bring the levels above the last back onto their (curved) optimal sets at exit.

    A stop without convergence returns the last accepted point, whose step may have
    drifted off the optimal sets of higher levels by higher-order terms (a loss the
    ratio test tolerates because the next linearisation repairs it). Up to ``rounds``
    minimum-norm corrections (:func:`_second_order_correction` of the levels down to
    the lowest one left unmet, see :func:`_unmet_levels`) repair it; the point returned
    is the lexicographically best of those (the levels above the last compared).

    Returns ``(u, levels, f, corrections_tried)``.
    """
    tried = 0
    p = len(f)
    best = (u, levels, f)
    for _ in range(rounds):
        unmet = _unmet_indices(f, last, tol)
        if not unmet:
            break
        k = unmet[-1]         # restore the levels down to the lowest one left unmet
        corrected = _second_order_correction(levels, k, retract, u, nx, radius, method,
                                             options, scale, linearize, newton)
        tried += 1
        if corrected is None:
            break
        u, levels, f = corrected
        if _lexicographically_better(f[:p - 1], best[2][:p - 1], atol=1e-2 * tol * tol):
            best = (u, levels, f)
    return (*best, tried)


def _lexicographically_better(f_new: np.ndarray, f_old: np.ndarray,
                              rtol: float = CHANGE_RTOL, atol: float = 0.0) -> bool:
    """``f_new`` improves on ``f_old``: better at the first level that changed by more
    than ``rtol |f_old| + atol``."""
    scale = rtol * np.abs(f_old) + atol
    for a, b, s in zip(f_new, f_old, scale):
        if abs(a - b) > s:
            return bool(a < b)
    return False


def _unmet_levels(names, f, last: _Step | None, tol: float) -> list[str]:
    """Levels above the last one whose residual is significant though predicted meetable."""
    return [names[k] for k in _unmet_indices(f, last, tol)]


def _unmet_indices(f, last: _Step | None, tol: float) -> list[int]:
    """Indices of the levels :func:`_unmet_levels` names."""
    if last is None:
        return []
    return [k for k in range(len(f) - 1) if f[k] > tol * tol and last.f_pred[k] <= 1e-3 * f[k]]
