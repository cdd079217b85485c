"""How the active constraints of higher levels are kept while solving a level.

* :class:`NullspaceSubspace` (NIPM-HLSP): variable elimination. The accumulated
  basis ``N`` spans the steps that leave every active row unchanged; each level
  is solved for ``z`` in ``x = x0 + N z`` (paper eqs. (20), (22)).
* :class:`SchurSubspace` (IPM-snf, the paper's baseline): no elimination. The
  active rows stay explicit constraints ``A_A dx = 0`` of every Newton step,
  solved through the Schur complement ``A_A C^{-1} A_A^T`` (two factorisations).

When multipliers are wanted, both record per active row its origin ``(level, block,
index, sign)`` (one row of a float array) so that they can be reported on the user's
rows.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from .newton_system import LeastSquaresForm, NormalForm, SchurForm
from .nullspace import NullspaceStage, lstsq_basic, nullspace_basis

__all__ = ["NullspaceSubspace", "SchurSubspace", "choose_method", "times_basis"]

#: relative size below which a projected row counts as rounding noise
NOISE = 1e-11

#: rows with at most this fraction of nonzero entries are projected entry by entry
#: (:func:`times_basis`)
SPARSE_FRACTION = 0.25

#: relative residual below which a converged level's stationarity counts as a linear
#: dependency among the rows it activates (see :func:`implied_row`)
DEPENDENCY_TOL = 1e-7


def implied_row(P: np.ndarray, c: np.ndarray, own: int) -> int:
    """The row that a level's stationarity makes redundant, or -1.

    A converged level whose objective stays positive is stationary on the remaining
    variables: its gradient, ``sum_i c_i P_i`` over the rows it activates (virtual
    rows with ``-lambda``, its own equalities with their residuals, its violated
    inequalities with their violations), vanishes. These rows are therefore linearly
    dependent, and holding all of them fixes one freedom too many unless the
    factorisation sees the dependency. Found by the IPM to its accuracy only, the
    dependency is exact only up to that accuracy; a rank test at rounding level then
    counts it as rank and takes from the lower levels a freedom that costs the level
    nothing (``cartpole_oc_n204``: 3 variables left to the last level instead of 4).

    Returns the index (among the level's own rows, which come after the first
    ``len(P) - own`` rows) with the largest ``|c_i| |P_i|`` when the dependency holds
    to :data:`DEPENDENCY_TOL` relative to ``sum_i |c_i| |P_i|``: holding the others
    keeps it fixed to first order, and the level's objective moves by at most that
    residual times the step.
    """
    if own == 0 or P.shape[0] < 2:
        return -1
    weight = np.abs(c) * np.sqrt(np.einsum("ij,ij->i", P, P))
    total = float(weight.sum())
    if not total > 0.0:
        return -1
    start = P.shape[0] - own
    p = start + int(np.argmax(weight[start:]))
    if weight[p] < 1e-2 * weight.max():
        return -1
    if np.linalg.norm(P.T @ c) > DEPENDENCY_TOL * total:
        return -1
    return p


def times_basis(M: np.ndarray, N: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The product ``M N`` of rows and a nullspace basis, cheap where the rows are sparse.

    Most inequality rows of a robot's HLSP are bounds (a trust region, joint limits) or
    rows with a few entries (friction pyramids, contact forces): a row with entries
    ``a_1 .. a_k`` in columns ``j_1 < .. < j_k`` gives ``a_1 N_j1 + .. + a_k N_jk``
    (rows of ``N``, added in column order), ``k`` instead of ``n`` products per entry; a
    row with one entry gives exactly what the matrix product gives. Rows with at most
    :data:`SPARSE_FRACTION` of ``n`` entries go that way, the others through one matrix
    product. A square ``N`` is the identity (no row is active yet:
    :meth:`NullspaceSubspace.add_active` only ever shrinks it), and the product is ``M``
    itself. :func:`solver.jit_subspace.times_basis` is the compiled twin, with the same
    order of operations.
    """
    m, n = M.shape
    if out is None:
        out = np.empty((m, N.shape[1]))
    if N.shape[0] == N.shape[1]:
        out[...] = M
        return out
    nz = M != 0.0
    count = nz.sum(axis=1)
    sparse = count <= SPARSE_FRACTION * n
    if not sparse.any():
        return np.matmul(M, N, out=out)
    rows = sparse.nonzero()[0]
    k = int(count[rows].max())
    if k == 0:
        out[rows] = 0.0
    else:
        # the columns of each row's entries in increasing order, padded with zero entries
        cols = np.argsort(~nz[rows], axis=1, kind="stable")[:, :k]
        vals = M[rows[:, None], cols]
        acc = vals[:, :1] * N[cols[:, 0]]
        for t in range(1, k):
            acc += vals[:, t:t + 1] * N[cols[:, t]]
        out[rows] = acc
    rest = (~sparse).nonzero()[0]
    if rest.size:
        out[rest] = M[rest] @ N
    return out


def choose_method(n_r: int, m_inactive: int, m_eq: int, m_in: int) -> str:
    """The paper's rule (28): least-squares form when ``n_r > 3/5 (m_I + m_E + m_I_l)``."""
    return "ls" if n_r > 0.6 * (m_inactive + m_eq + m_in) else "nf"


class _Stage:
    """A nullspace update with what the multiplier recursion (A4) needs."""

    def __init__(self, ns: NullspaceStage, rows: np.ndarray, owner: np.ndarray, N_before: np.ndarray):
        self.ns = ns
        self.A = rows[ns.rows]
        self.owner = owner[ns.rows]
        self.N_before = N_before


class NullspaceSubspace:
    """Accumulated nullspace basis ``N`` of the active rows (NIPM-HLSP)."""

    def __init__(self, n: int, options, method: str, keep_stages: bool):
        self.N = np.eye(n)
        self.options = options
        self.method = method
        self.keep_stages = keep_stages
        self.stages: list[_Stage] = []
        self._n_scale = 1.0  # max(1, max |N_ij|), for the projection noise level
        self._n_cols = np.ones(n)  # column norms of N, for the projection noise level
        self._nf = NormalForm(options.regularization)
        self._ls = LeastSquaresForm(options.rank_tol)

    @property
    def n_free(self) -> int:
        """Remaining variables (``n_r``)."""
        return self.N.shape[1]

    @property
    def n_cols(self) -> int:
        """Columns of projected rows."""
        return self.N.shape[1]

    def project(self, M: np.ndarray, norms: np.ndarray | float | None = None,
                out: np.ndarray | None = None) -> np.ndarray:
        """Rows ``M N``; rows the active set already determines become exactly zero.

        A row in the span of the active rows projects to rounding noise; left in,
        the equilibrated Newton system would amplify that noise into huge steps.
        The same holds for a column: a remaining direction ``N e_j`` that no row sees
        (orthogonal to all of them, e.g. the last input of an MPC horizon for rows on
        the states before it) projects to rounding noise, not to zero; the Jacobi
        equilibration of NIPM-nf would scale that noise column up to a unit one and
        the step along it to ``1/noise``, and ``x += N dz`` would carry the rounding
        of ``A_active N`` (``eps |dz|``) into the higher levels. Such columns become
        exactly zero, so the regularisation keeps the step along them at zero.
        ``norms`` are the rows' norms (computed when not given); ``out`` receives
        the result.
        """
        P = times_basis(M, self.N, out=out)
        if P.shape[0] and P.shape[1] and self.N.shape[1] < self.N.shape[0]:
            if norms is None:
                norms = np.sqrt(np.einsum("ij,ij->i", M, M))
            norms = np.asarray(norms)
            noise = NOISE * self._n_scale * norms
            P[np.sqrt(np.einsum("ij,ij->i", P, P)) <= noise] = 0.0
            # entries of column j are bounded by |M_i| |N e_j|: rounding noise below that
            col_noise = NOISE * float(norms.max(initial=0.0)) * self._n_cols
            P[:, np.sqrt(np.einsum("ij,ij->j", P, P)) <= col_noise] = 0.0
        return P

    def lift(self, z: np.ndarray) -> np.ndarray:
        return self.N @ z

    def fixed_rows(self) -> np.ndarray:
        """Rows the Newton steps must keep unchanged, in the projected space (none)."""
        return np.zeros((0, self.n_free))

    def linear_solver(self, m_inactive: int, m_eq: int, m_in: int):
        form = self.method
        if form == "auto":
            form = choose_method(self.n_free, m_inactive, m_eq, m_in)
        return self._nf if form == "nf" else self._ls

    def fallback_solver(self, linear):
        """The form that takes over when ``linear`` stalls: the least-squares form
        for the normal equations, none for itself."""
        return self._ls if linear is self._nf else None

    def add_active(self, rows: np.ndarray, norms: np.ndarray, owner: np.ndarray | None,
                   dependency: np.ndarray | None = None, own: int = 0) -> None:
        """Nullspace update ``N <- N Z`` for newly active ``rows`` (``owner``: their
        origins, needed only when the stages are kept for the multipliers).

        ``dependency``: the level's stationarity coefficients of ``rows`` (see
        :func:`implied_row`), whose last ``own`` rows are the level's own.
        """
        if rows.shape[0] == 0 or self.n_free == 0:
            return
        AN = times_basis(rows, self.N)
        if dependency is not None:
            p = implied_row(AN, dependency, own)
            if p >= 0:
                keep = np.arange(rows.shape[0]) != p
                rows, AN, norms = rows[keep], AN[keep], norms[keep]
                owner = None if owner is None else owner[keep]
        ns = nullspace_basis(AN, norms, self.options.rank_tol)
        if ns is None:
            return
        if self.keep_stages:
            self.stages.append(_Stage(ns, rows, owner, self.N))
        self.N = times_basis(self.N, ns.Z)
        self._n_scale = max(1.0, float(np.abs(self.N).max(initial=0.0)))
        self._n_cols = np.sqrt(np.einsum("ij,ij->j", self.N, self.N))  # |N e_j|

    def active_multipliers(self, y: np.ndarray):
        """Multipliers of the active rows for the gradient share ``y`` (recursion (A4)).

        Yields ``(owner, value)`` pairs, last stage first.
        """
        for st in reversed(self.stages):
            mu = st.ns.solve_transposed(st.N_before.T @ y)
            y = y - st.A.T @ mu
            yield from zip(st.owner, mu)


class SchurSubspace:
    """Explicit active rows for the Schur normal form (IPM-snf)."""

    def __init__(self, n: int, options):
        self.n = n
        self.options = options
        self.A_act = np.zeros((0, n))
        self.owner = np.zeros((0, 4))
        self.rank = 0

    @property
    def n_free(self) -> int:
        return self.n - self.rank

    @property
    def n_cols(self) -> int:
        return self.n

    def project(self, M: np.ndarray, norms=None, out: np.ndarray | None = None) -> np.ndarray:
        if out is None:
            return M
        out[...] = M
        return out

    def lift(self, z: np.ndarray) -> np.ndarray:
        return z

    def fixed_rows(self) -> np.ndarray:
        return self.A_act

    def linear_solver(self, m_inactive: int, m_eq: int, m_in: int):
        return SchurForm(self.A_act, self.options.regularization)

    def fallback_solver(self, linear):
        """None: the baseline has no other form."""
        return None

    def add_active(self, rows: np.ndarray, norms: np.ndarray, owner: np.ndarray | None,
                   dependency: np.ndarray | None = None, own: int = 0) -> None:
        """Append the rows that are independent of the active ones (pivoted QR);
        ``owner``: their origins, for the multipliers (None: not kept).

        ``dependency``: as for :meth:`NullspaceSubspace.add_active`; the rows are
        taken relative to the active ones (their components orthogonal to them).
        """
        if rows.shape[0] == 0 or self.n_free == 0:
            return
        if dependency is not None:
            P = rows
            if self.A_act.shape[0]:
                # components orthogonal to the active rows: the Schur form's "projection"
                Q, _ = np.linalg.qr(self.A_act.T)
                P = rows - (rows @ Q) @ Q.T
            p = implied_row(P, dependency, own)
            if p >= 0:
                keep = np.arange(rows.shape[0]) != p
                rows, norms = rows[keep], norms[keep]
                owner = None if owner is None else owner[keep]
        nz = norms > 0
        cand = np.vstack((self.A_act, rows[nz] / norms[nz, None]))
        if owner is None:
            owner = np.full((rows.shape[0], 4), np.nan)
        new_owner = owner[nz].copy()
        # a normalised row's multiplier acts on the original row divided by its norm
        new_owner[:, 3] /= norms[nz]
        cand_owner = np.vstack((self.owner, new_owner))
        # rows already kept come first; pivoting keeps an independent subset
        qr, jpvt, tau, _, info = lapack.dgeqp3(cand.T.copy())
        k = tau.size
        diag = np.abs(np.diag(qr[:k, :k]))
        rank = int(np.sum(diag > self.options.rank_tol * diag[0])) if k and diag[0] > 0 else 0
        sel = np.sort(jpvt[:rank] - 1)
        self.A_act = cand[sel]
        self.owner = cand_owner[sel]
        self.rank = rank

    def active_multipliers(self, y: np.ndarray):
        if not self.owner.shape[0]:
            return iter(())
        mu = lstsq_basic(self.A_act.T, y, self.options.rank_tol)
        return zip(self.owner, mu)
