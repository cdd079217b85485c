"""Second-order S-HLSP: the hierarchical Newton's method in least-squares form.

Pfeiffer et al. 2023 (the paper's reference for S-HLSP): first-order (Gauss-Newton)
S-HLSP cannot converge where a level's residual stays nonzero, because that level's
optimal set is curved and its linearisation does not see the curvature. Such a level
is given, in the subspace the levels above leave free, the Newton model of its
Lagrangian (residual-weighted row Hessians, and the curvature of the levels above
through its multipliers), in least-squares form: a factor of the projected Hessian
replaces its equality rows (:class:`HierarchicalNewton`). Levels that can still be met
keep their first-order rows. The row Hessians come from a callback
``curvature(u, weights) -> (nx, nx)`` (:class:`CurvatureWeights`); the CasADi front end
generates it (``CompiledHierarchy.curvature``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .level import Level
from .level_model import _active_rows, _violation_at_zero

__all__ = ["CurvatureWeights", "Curvature", "HierarchicalNewton"]


@dataclass
class CurvatureWeights:
    """What a ``curvature(u, weights)`` callback differentiates twice.

    Per level ``l`` of the hierarchy (highest priority first), with ``phi_i`` the
    rows of its ``A_eq`` and ``A_in`` as functions of the tangent step (weighted
    like the rows, ``J = d phi / d dx``), the callback returns the tangent Hessian
    at ``dx = 0`` (shape ``(nx, nx)``, symmetric) of

        ``sum_l [ eq[l] . phi_eq + ineq[l] . phi_in
                + (eq_select[l] * r_eq + ineq_lo[l] * r_lo + ineq_hi[l] * r_hi) . (J_l v_l) ]``

    where ``r_eq = phi_eq - target``, ``r_lo = phi_in - lo``, ``r_hi = phi_in - hi``
    (the residuals of the rows) and ``v_l = direction[l]``. Entries are ``None``
    where a level contributes nothing; the lists may cover the first levels only.

    The first two terms are row Hessians weighted by residuals (a level's own
    curvature) or by multipliers (the curvature of the constraints the levels
    above impose); the third is the Hessian of ``v^T grad(1/2 ||r_l||^2)``, the
    curvature of the optimal set of a level whose residual stays nonzero.
    """

    eq: list[np.ndarray | None]
    ineq: list[np.ndarray | None]
    eq_select: list[np.ndarray | None]
    ineq_lo: list[np.ndarray | None]
    ineq_hi: list[np.ndarray | None]
    direction: list[np.ndarray | None]

    @classmethod
    def zeros(cls, levels: Sequence[Level]) -> "CurvatureWeights":
        """All-``None`` weights for a linearised hierarchy."""
        p = len(levels)
        return cls([None] * p, [None] * p, [None] * p, [None] * p, [None] * p, [None] * p)


Curvature = Callable[[np.ndarray, CurvatureWeights], np.ndarray]


def _orthonormal_nullspace(B: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
    """Orthonormal basis (columns) of the nullspace of ``B`` (rank by singular values)."""
    n = B.shape[1]
    if B.shape[0] == 0 or not B.any():
        return np.eye(n)
    _, s, vt = np.linalg.svd(B, full_matrices=True)
    rank = int(np.count_nonzero(s > rtol * s[0])) if s.size and s[0] > 0 else 0
    return vt[rank:].T.copy()


class HierarchicalNewton:
    """Second-order models of the levels whose residual stays nonzero (hierarchical Newton).

    Why: a level that cannot be met (a target out of reach) keeps a residual ``r``
    at its optimum; its optimal set is then curved (the tangent of
    ``{grad f = 0}`` is the nullspace of ``J^T J + sum_i r_i grad^2 f_i``, not of
    ``J``), and the Gauss-Newton linearisation lets the levels below move in
    directions that actually degrade it, so they cannot converge (Pfeiffer et al.
    2023). Levels that can be met keep ``{r = 0}``, whose tangent is the
    nullspace of ``J``: first order is exact there and converges fast.

    Which levels ("only those whose residual stays nonzero"): a level is
    *irreducible* when its own Newton model, in the subspace the levels above
    leave free, keeps more than :attr:`IRREDUCIBLE` of its squared residual (less
    than :attr:`REDUCIBLE` returns it to Gauss-Newton). Its row Hessians are only
    evaluated when a cheap screening finds more than :attr:`SCREEN` of the
    residual out of the linearisation's reach (components ``u_i^T r`` along the
    singular vectors of ``J Z`` that would need a step longer than the trust
    region's box, ``|u_i^T r| > sigma_i reach sqrt(dim Z)``): a reachable target
    costs no Hessian.

    The free subspace ``Z`` (orthonormal, scaled coordinates) is the nullspace of
    the rows the levels above hold: their (model) equality rows, their violated
    inequalities, and their inequalities and bounds at a limit that this level
    pushes against (least-squares multipliers of its gradient ``J^T r`` on those
    rows with the right sign; a limit it would leave does not hold it).

    The model (least-squares form): level ``k``'s projected Lagrangian Hessian is

        ``H = Z^T (J_k^T J_k + C_k) Z``,  ``C_k = sum_i r_i grad^2 f_i
        - sum_{j < k} (sum_i lambda_i grad^2 f_j,i  or  grad^2 (v_j^T grad 1/2 ||r_j||^2))``

    with those least-squares multipliers ``lambda`` (the curvature of the
    constraints the levels above impose; for an irreducible level above, the
    curvature of its optimal set ``{grad f_j = 0}``, through ``v_j`` with
    ``H_j v_j = A_j^T lambda_j``). ``H = W diag(h) W^T`` is regularised per
    eigenvector ``w``: positive curvature is kept (Newton); non-positive curvature
    falls back to the Gauss-Newton curvature ``||J Z w||^2``, so that the model is
    convex, its step a descent step and no gradient component is lost; every
    curvature is at least ``|g_w| / (reach sqrt(dim Z))`` (no model step beyond the
    box along one direction); a direction with neither curvature nor gradient
    stays free for the levels below (the tangent of the optimal set). The level's
    equality rows become ``F = diag(sqrt(h)) W^T Z^T`` with right-hand side
    ``-diag(1/sqrt(h)) W^T Z^T J^T r`` (its objective is the Newton model up to a
    constant; the levels below see the nullspace of ``F``), plus its Gauss-Newton
    rows outside ``Z`` with zero right-hand side (no gain there, but curvature, so
    that the model is not blind to a limit the HLSP releases). A level with
    inequality rows only keeps them and gains rows for the positive part of
    ``Z^T C_k Z``. The change a step makes to every level is predicted by its own
    Taylor model (:func:`predicted_objectives`).

    Why this form: the HLSP solver takes least-squares levels, and a factor of the
    projected Hessian is the one least-squares form whose minimisers (and so the
    freedom the levels below get) are those of the Newton model; keeping ``J`` and
    adding rows for ``C`` alone cannot represent a Hessian whose ``C`` part is
    indefinite while ``J^T J + C`` is not (the orientation level of the Panda
    example), and clipping ``C`` there gives a model several times too stiff.

    Parameters
    ----------
    curvature : callable
        ``curvature(u, weights) -> (nx, nx)``, see :class:`CurvatureWeights`.
    nx : int
        Size of the tangent step.
    scale : numpy.ndarray, optional
        Per-coordinate scale (the trust region's).
    reach : float
        The (scaled) trust region's largest radius: with the dimension, the step
        within which a residual counts as removable and that bounds model steps.
    """

    #: share of the squared residual out of the linearisation's reach above which a
    #: level's Newton model is looked at
    SCREEN = 0.05
    #: share of the squared residual its Newton model keeps above which a level gets it
    IRREDUCIBLE = 0.5
    #: ... and below which it returns to Gauss-Newton
    REDUCIBLE = 0.1
    #: eigenvalues of the projected Hessian below this (relative) count as non-positive
    CURVATURE_RTOL = 1e-10
    #: gradient components below this (relative) count as zero
    GRADIENT_RTOL = 1e-9
    #: residuals below this (absolute, squared) count as met
    MET = 1e-24
    #: an inequality (bound) within this of its limit (relative to its row norm) holds
    AT_LIMIT = 1e-9

    def __init__(self, curvature: Curvature, nx: int, scale: np.ndarray | None = None,
                 reach: float = 1.0) -> None:
        self.curvature = curvature
        self.nx = int(nx)
        self.scale = np.ones(self.nx) if scale is None else np.asarray(scale, dtype=float)
        self.reach = float(reach)
        self.reset()

    def reset(self) -> None:
        """Forget which levels are irreducible and the cached model (a new problem)."""
        self.newton: list[bool] = []
        self._built: tuple[int, list[Level], dict] | None = None

    def state(self) -> tuple:
        """What :meth:`model` changes, for :meth:`restore` (a tick to be forgotten)."""
        return list(self.newton), self._built

    def restore(self, state: tuple) -> None:
        """Back to a :meth:`state`."""
        self.newton, self._built = list(state[0]), state[1]

    def model(self, levels: Sequence[Level], u: np.ndarray,
              key: int | None = None) -> tuple[list[Level], dict[int, np.ndarray]]:
        """The HLSP levels with second-order models where a residual stays nonzero.

        Parameters
        ----------
        levels : sequence of Level
            The first-order linearisation at ``u`` (hierarchy order, no trust region).
        u : numpy.ndarray
            The point.
        key : int, optional
            Identifies the point: a second call with the same key (a step rejected,
            solved again with a smaller radius) reuses the model.

        Returns
        -------
        (list of Level, dict)
            The model levels, and for every level given Newton's model (by index) the
            Hessian of its own objective ``1/2 f_k`` beyond Gauss-Newton,
            ``sum_i r_i grad^2 f_i`` (``(nx, nx)``), with which its actual change is
            predicted (:func:`predicted_objectives`).
        """
        if key is not None and self._built is not None and self._built[0] == key:
            return self._built[1], self._built[2]
        levels = list(levels)
        p = len(levels)
        if len(self.newton) != p:
            self.newton = [False] * p
        s = self.scale
        n = self.nx
        out: list[Level] = []
        used: dict[int, np.ndarray] = {}
        held: list[_Held] = []
        for k, lvl in enumerate(levels):
            J, r = _active_rows(lvl, n)
            new, was = lvl, self.newton[k]
            self.newton[k] = False
            if float(r @ r) > self.MET:
                Z, acting = self._free_subspace(held, J, r)
                if Z.shape[1] and self._out_of_reach((J * s) @ Z, r, was):
                    own = self._own_curvature(levels, k, u)
                    self.newton[k] = self._irreducible(J, r, own, Z, was)
                if self.newton[k]:
                    new = self._newton_level(levels, k, u, Z, acting, J, r, own)
                    if new is not lvl:
                        used[k] = own
            out.append(new)
            block = self._held_rows(k, new)
            if block.rows.shape[0]:
                held.append(block)
        if key is not None:
            self._built = (key, out, used)
        return out, used

    def prefix_model(self, levels: Sequence[Level], u: np.ndarray) -> list[Level]:
        """:meth:`model` of the first levels only, keeping their classification."""
        saved = list(self.newton)
        p = len(levels)
        self.newton = saved[:p]
        try:
            model, _ = self.model(levels, u)
        finally:
            self.newton = saved
        return model

    def _held_rows(self, k: int, lvl: Level) -> "_Held":
        """Rows of a level that hold the levels below: equalities, violated inequalities,
        and inequalities (bounds) at their limit (one-sided, see :class:`_Held`)."""
        n = self.nx
        tol = self.AT_LIMIT
        rows, sides = [], []
        eq = 0
        if lvl.A_eq is not None and np.asarray(lvl.A_eq).shape[0]:
            rows.append(np.asarray(lvl.A_eq, float))
            eq = rows[0].shape[0]
            sides.append(np.zeros(eq))
        in_idx = np.zeros(0, dtype=int)
        if lvl.A_in is not None:
            A = np.asarray(lvl.A_in, float)
            v = _violation_at_zero(lvl)
            m = A.shape[0]
            lo = np.full(m, -np.inf) if lvl.lb is None else np.broadcast_to(
                np.asarray(lvl.lb, float), (m,))
            up = np.full(m, np.inf) if lvl.ub is None else np.broadcast_to(
                np.asarray(lvl.ub, float), (m,))
            norm = np.linalg.norm(A * self.scale, axis=1) + 1e-300
            side = np.where(np.abs(lo) <= tol * norm, 1.0,
                            np.where(np.abs(up) <= tol * norm, -1.0, np.nan))
            side[v != 0] = 0.0
            in_idx = np.flatnonzero(~np.isnan(side))
            if in_idx.size:
                rows.append(A[in_idx])
                sides.append(side[in_idx])
        if lvl.x_lb is not None or lvl.x_ub is not None:
            lo = np.full(n, -np.inf) if lvl.x_lb is None else np.asarray(lvl.x_lb, float)
            up = np.full(n, np.inf) if lvl.x_ub is None else np.asarray(lvl.x_ub, float)
            t = tol * self.scale
            side = np.where(np.abs(lo) <= t, 1.0, np.where(np.abs(up) <= t, -1.0, np.nan))
            side[(lo > t) | (up < -t)] = 0.0
            coords = np.flatnonzero(~np.isnan(side))
            if coords.size:
                rows.append(np.eye(n)[coords])
                sides.append(side[coords])
        stacked = np.vstack(rows) if rows else np.zeros((0, n))
        return _Held(k, stacked, eq, in_idx, np.concatenate(sides) if sides else np.zeros(0))

    def _free_subspace(self, held: list["_Held"], J: np.ndarray,
                       r: np.ndarray) -> tuple[np.ndarray, list]:
        """The subspace the levels above leave a level, and the multipliers holding it.

        The level's gradient ``J^T r`` is split (least squares, scaled coordinates) onto
        the rows the levels above hold; a one-sided row whose multiplier has the wrong
        sign does not hold this level (it would move off that limit) and is dropped.

        Returns an orthonormal basis ``Z`` (scaled coordinates) and, per block, the
        multipliers of the rows kept (``(block, multipliers, kept)`` triples).
        """
        n = self.nx
        if not held:
            return np.eye(n), []
        s = self.scale
        A = np.vstack([b.rows for b in held]) * s
        side = np.concatenate([b.side for b in held])
        g = (J.T @ r) * s
        keep = np.ones(A.shape[0], dtype=bool)
        lam = np.zeros(A.shape[0])
        for _ in range(3):
            lam[:] = 0.0
            if keep.any():
                lam[keep] = np.linalg.lstsq(A[keep].T, g, rcond=1e-12)[0]
            wrong = keep & (side * lam < 0)
            if not wrong.any():
                break
            keep &= ~wrong
        Z = _orthonormal_nullspace(A[keep]) if keep.any() else np.eye(n)
        acting, at = [], 0
        for b in held:
            m = b.rows.shape[0]
            acting.append((b, lam[at:at + m], keep[at:at + m]))
            at += m
        return Z, acting

    def _out_of_reach(self, JZ: np.ndarray, r: np.ndarray, was: bool) -> bool:
        """Screening (no Hessian): some of the residual is out of the linearisation's reach.

        The components ``u_i^T r`` of the residual along the left singular vectors of
        ``J Z`` that need a step longer than a trust-region box (``|u_i^T r| >
        sigma_i reach sqrt(dim)``) are out of reach; more than :attr:`SCREEN` of the
        squared residual out of reach, or a level already irreducible, asks for its
        Newton model.
        """
        f = float(r @ r)
        if f <= self.MET or r.size == 0:
            return False
        if was or JZ.shape[1] == 0:
            return True
        U, sv, _ = np.linalg.svd(JZ, full_matrices=False)
        g = U.T @ r
        reach = self.reach * np.sqrt(JZ.shape[1])
        removable = float(np.sum(g[np.abs(g) <= sv * reach] ** 2))
        return (f - removable) > self.SCREEN * f

    def _irreducible(self, J: np.ndarray, r: np.ndarray, own: np.ndarray, Z: np.ndarray,
                     was: bool) -> bool:
        """Whether the level's own Newton model, in the free subspace, keeps its residual.

        Irreducible: the model's minimum (regularised as in :meth:`_factor`) keeps more
        than :attr:`IRREDUCIBLE` of the squared residual (:attr:`REDUCIBLE` once
        irreducible).
        """
        f = float(r @ r)
        if Z.shape[1] == 0:
            return True
        s = self.scale
        JZ = (J * s) @ Z
        H = JZ.T @ JZ + Z.T @ (own * s[:, None] * s[None, :]) @ Z
        h, _, gamma = self._factor(H, JZ, r, Z.shape[1])
        kept = f - float(np.sum(np.divide(gamma ** 2, h, out=np.zeros_like(h), where=h > 0)))
        return kept > (self.REDUCIBLE if was else self.IRREDUCIBLE) * f

    def _factor(self, H: np.ndarray, JZ: np.ndarray, r: np.ndarray,
                dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Regularised eigen-decomposition of a projected Hessian (see the class docstring).

        Returns the curvatures ``h`` (0: a free direction), the eigenvectors ``W`` and
        the gradient components ``gamma = W^T (J Z)^T r``.
        """
        h, W = np.linalg.eigh(0.5 * (H + H.T))
        top = max(float(np.max(np.abs(h), initial=0.0)), 1e-300)
        gamma = W.T @ (JZ.T @ r)
        gauss_newton = np.sum((JZ @ W) ** 2, axis=0)
        low = h <= self.CURVATURE_RTOL * top
        h = np.where(low, gauss_newton, h)
        h = np.maximum(h, np.abs(gamma) / (self.reach * np.sqrt(dim)))
        flat = np.abs(gamma) <= self.GRADIENT_RTOL * max(float(np.linalg.norm(gamma)), 1e-300)
        h[low & flat & (gauss_newton <= self.CURVATURE_RTOL * top)] = 0.0
        h[h <= self.CURVATURE_RTOL * top] = 0.0
        return h, W, gamma

    def _own_curvature(self, levels: Sequence[Level], k: int, u: np.ndarray) -> np.ndarray:
        """``sum_i r_i grad^2 f_i`` of level ``k``'s active rows (unscaled, ``(nx, nx)``)."""
        lvl = levels[k]
        own = CurvatureWeights.zeros(levels)
        if lvl.b_eq is not None:
            own.eq[k] = -np.asarray(lvl.b_eq, dtype=float)
        if lvl.A_in is not None:
            own.ineq[k] = _violation_at_zero(lvl).copy()
        C = np.asarray(self.curvature(u, own), dtype=float)
        return 0.5 * (C + C.T)

    def _weights(self, levels: Sequence[Level], k: int, acting: list) -> CurvatureWeights:
        """Weights of the curvature the levels above impose on level ``k``.

        The multipliers are least-squares estimates at the point (see
        :meth:`_free_subspace`). A level above with a Newton model enters through its
        optimal-set curvature, with ``v_j = H_j^+ A_j^T lambda_j``.
        """
        w = CurvatureWeights.zeros(levels)
        s = self.scale
        for b, lam, kept in acting:
            j = b.level
            lam = np.where(kept, lam, 0.0)
            if not np.any(lam):
                continue
            cur = levels[j]
            n_rows = b.eq + b.in_idx.size
            if self.newton[j]:
                if n_rows and np.any(lam[:n_rows]):
                    rows_j = b.rows[:n_rows] * s
                    w.direction[j] = np.linalg.lstsq(rows_j, lam[:n_rows], rcond=1e-10)[0] * s
                    if cur.b_eq is not None:
                        w.eq_select[j] = -np.ones(np.asarray(cur.b_eq).size)
                    if cur.A_in is not None:
                        viol = _violation_at_zero(cur)
                        w.ineq_lo[j] = -(viol < 0).astype(float)
                        w.ineq_hi[j] = -(viol > 0).astype(float)
                continue
            if b.eq:
                w.eq[j] = -lam[: b.eq]
            if b.in_idx.size:
                a_in = np.zeros(np.asarray(cur.A_in).shape[0])
                a_in[b.in_idx] = -lam[b.eq: n_rows]
                w.ineq[j] = a_in
        return w

    def _newton_level(self, levels: Sequence[Level], k: int, u: np.ndarray, Z: np.ndarray,
                      acting: list, J: np.ndarray, r: np.ndarray, own: np.ndarray) -> Level:
        """Level ``k`` with its second-order model (see the class docstring)."""
        lvl = levels[k]
        s = self.scale
        weights = self._weights(levels, k, acting)
        C = own
        if any(x is not None for x in (*weights.eq, *weights.ineq, *weights.direction)):
            C_con = np.asarray(self.curvature(u, weights), dtype=float)
            C = own + 0.5 * (C_con + C_con.T)
        CZ = Z.T @ (C * s[:, None] * s[None, :]) @ Z
        if lvl.A_eq is None or np.asarray(lvl.A_eq).shape[0] == 0:
            # inequality rows only: keep them, add the positive part of the curvature
            # (significant against the Gauss-Newton curvature of the violated rows)
            h, W = np.linalg.eigh(0.5 * (CZ + CZ.T))
            JZ = (J * s) @ Z
            top = max(float(np.max(np.abs(h), initial=0.0)),
                      float(np.linalg.norm(JZ, 2) ** 2) if JZ.size else 0.0, 1e-300)
            keep = h > self.CURVATURE_RTOL * top
            if not keep.any():
                return lvl
            L = (np.sqrt(h[keep])[:, None] * W[:, keep].T) @ Z.T / s
            return Level(A_eq=L, b_eq=np.zeros(L.shape[0]), A_in=lvl.A_in, lb=lvl.lb,
                         ub=lvl.ub, x_lb=lvl.x_lb, x_ub=lvl.x_ub, name=lvl.name)
        JZ = (np.asarray(lvl.A_eq, float) * s) @ Z
        r_eq = -np.asarray(lvl.b_eq, dtype=float)
        h, W, gamma = self._factor(JZ.T @ JZ + CZ, JZ, r_eq, Z.shape[1])
        keep = h > 0
        root = np.sqrt(h[keep])
        F = (root[:, None] * W[:, keep].T) @ Z.T / s
        b = -gamma[keep] / root
        if Z.shape[1] < self.nx:
            # outside the free subspace (directions the levels above hold, e.g. a bound
            # at its limit that the HLSP may still release): Gauss-Newton curvature, no
            # gain, so that the model is not blind there
            Js = np.asarray(lvl.A_eq, float) * s
            JY = Js - (Js @ Z) @ Z.T
            if np.any(JY):
                F = np.vstack([F, JY / s])
                b = np.concatenate([b, np.zeros(JY.shape[0])])
        return Level(A_eq=F, b_eq=b, A_in=lvl.A_in, lb=lvl.lb, ub=lvl.ub,
                     x_lb=lvl.x_lb, x_ub=lvl.x_ub, name=lvl.name)


@dataclass
class _Held:
    """The rows a level holds for the levels below (equalities first, then inequalities
    by index, then bound coordinates), unscaled.

    ``side`` per row: 0 where the row holds whatever pushes on it (equalities, violated
    inequalities), +1 (-1) for a row at its lower (upper) limit, which holds only a
    level pushing it down (up).
    """

    level: int
    rows: np.ndarray
    eq: int
    in_idx: np.ndarray
    side: np.ndarray
