"""Nullspace basis of active rows by variable elimination (paper eq. 22).

For the active rows restricted to the remaining variables, ``A N``, a
column-pivoted QR ``A N P = Q [R T; 0 0]`` gives the basis

    ``Z = P [-R^{-1} T; I]``,

whose lower identity block makes projections cheap. Rows are normalised before
the factorisation so that the rank decision does not depend on row scaling.
The factors are kept (:class:`NullspaceStage`) for the recursive computation
of Lagrange multipliers (appendix A).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

__all__ = ["NullspaceStage", "nullspace_basis", "upper_solve", "lstsq_basic", "lstsq_min_norm",
           "lstsq_min_norm_at_scale", "widest_column"]


def upper_solve(R: np.ndarray, b: np.ndarray, trans: bool = False) -> np.ndarray:
    """Solve ``R y = b`` (or ``R^T y = b``) for upper-triangular ``R`` (LAPACK dtrtrs)."""
    y, info = lapack.dtrtrs(R, b, lower=0, trans=1 if trans else 0)
    if info < 0:  # pragma: no cover - argument error
        raise RuntimeError(f"dtrtrs failed with info={info}")
    return y


def lstsq_min_norm(M: np.ndarray, b: np.ndarray, rank_tol: float) -> np.ndarray:
    """The minimum-norm least-squares solution of ``M y ~ b``.

    LAPACK dgelsy (complete orthogonal factorisation). For wide matrices of some size
    with independent rows (a level's equality rows in the refinement) one pivoted QR of
    ``M^T``, ``y = Q R^{-T} P^T b``, costs about a third fewer instructions; below
    that size the extra numpy calls cost more than they save (callgrind counts).
    """
    m, k = M.shape
    if m == 0 or k == 0:
        return np.zeros(k)
    if m <= k and m * k >= 300:
        # rows scaled to unit norm for the rank decision; with full row rank the
        # system is consistent and the scaling leaves its solutions unchanged
        norms = np.sqrt(np.einsum("ij,ij->i", M, M))
        if norms.min() > rank_tol * norms.max():  # a rounding-noise row is no row
            qr, jpvt, tau, _, info = lapack.dgeqp3((M / norms[:, None]).T)
            d0, dl = abs(qr[0, 0]), abs(qr[m - 1, m - 1])
            if d0 > 0 and dl > rank_tol * d0 and info == 0:
                u = np.zeros((k, 1))
                perm = jpvt - 1
                u[:m, 0] = upper_solve(qr[:m, :m], b[perm] / norms[perm], trans=True)
                y, _, info = lapack.dormqr("L", "N", qr, tau, u, 64)
                return y[:, 0]
    rhs = np.zeros((max(m, k), 1))
    rhs[:m, 0] = b
    lwork = max(1, 2 * min(m, k) + 3 * k + 1, 2 * min(m, k) + 1) + 64 * k
    _, x, _, _, info = lapack.dgelsy(M, rhs, np.zeros(k, dtype=np.int32), rank_tol, lwork)
    if info != 0:  # pragma: no cover - argument error
        raise RuntimeError(f"dgelsy failed with info={info}")
    return x[:k, 0]


def widest_column(M: np.ndarray) -> float:
    """The largest Euclidean norm of ``M``'s columns (0 without rows)."""
    return float(np.sqrt(np.max(np.einsum("ij,ij->j", M, M), initial=0.0)))


def lstsq_min_norm_at_scale(M: np.ndarray, b: np.ndarray, rank_tol: float,
                            scale: float) -> np.ndarray:
    """:func:`lstsq_min_norm` with the rank decided against ``scale``, not ``M``'s own size.

    ``M`` is a projection of a matrix whose columns are at most ``scale`` long (the
    objective rows restricted to the nullspace of a working set): directions along
    which ``M`` is below ``rank_tol * scale`` count as zero, even where all of ``M`` is
    that small. With the relative rule alone, a projection that is rounding noise
    everywhere passes as full rank and gives steps of 1e13 (the crossover on the
    velocity level of ``examples/push_recovery.py`` at its cap, 4 working-set
    directions left in which the objective is flat to 1e-13). ``scale`` <= 0: exactly
    :func:`lstsq_min_norm`.
    """
    if scale > 0.0 and M.size:
        widest = widest_column(M)
        if widest <= rank_tol * scale:
            return np.zeros(M.shape[1])
        rank_tol = max(rank_tol, rank_tol * scale / widest)
    return lstsq_min_norm(M, b, rank_tol)


def lstsq_basic(M: np.ndarray, b: np.ndarray, rank_tol: float) -> np.ndarray:
    """A basic least-squares solution of ``M y ~ b`` by column-pivoted QR.

    Columns beyond the numerical rank get zero; cheaper than ``scipy.linalg.lstsq``
    at these sizes.
    """
    m, k = M.shape
    y = np.zeros(k)
    if m == 0 or k == 0:
        return y
    qr, jpvt, tau, _, info = lapack.dgeqp3(M)
    kk = tau.size
    diag = np.abs(qr.diagonal()[:kk])
    rank = int(np.sum(diag > rank_tol * diag[0])) if kk and diag[0] > 0 else 0
    if rank == 0:
        return y
    qtb, _, info = lapack.dormqr("L", "T", qr[:, :kk], tau, b.reshape(-1, 1).astype(float), max(64, 1))
    y[jpvt[:rank] - 1] = upper_solve(qr[:rank, :rank], qtb[:rank, 0])
    return y


@dataclass
class NullspaceStage:
    """One nullspace update ``N <- N Z`` with the factors that produced it."""

    rows: np.ndarray      # indices (into the caller's row list) of the rows factorised
    scale: np.ndarray     # norms the factorised rows were divided by
    qr: np.ndarray        # LAPACK dgeqp3 output (Householder vectors and R)
    tau: np.ndarray
    perm: np.ndarray      # column permutation (0-based)
    rank: int
    Z: np.ndarray         # (n_r, n_r - rank)

    def solve_transposed(self, y: np.ndarray) -> np.ndarray:
        """Least-squares multipliers ``mu`` of ``(A N)^T mu = y``.

        Returns multipliers of the original (unnormalised) rows listed in
        ``rows``; dependent rows get zero.
        """
        m = self.qr.shape[0]
        r = self.rank
        mu = np.zeros(m)
        if r:
            # (A N P)^T = [R T]^T Q^T  ->  R1^T (Q^T mu)[:r] = (P^T y)[:r]
            top = upper_solve(self.qr[:r, :r], y[self.perm[:r]], trans=True)
            c = np.zeros((m, 1))
            c[:r, 0] = top
            k = self.tau.size
            cq, _, info = lapack.dormqr("L", "N", self.qr[:, :k], self.tau, c, 64)
            mu = cq[:, 0]
        return mu / self.scale


def nullspace_basis(AN: np.ndarray, row_norms: np.ndarray, rank_tol: float) -> NullspaceStage | None:
    """Nullspace basis of the projected active rows ``AN`` (shape ``(m, n_r)``).

    Parameters
    ----------
    AN : numpy.ndarray
        Active rows projected on the remaining variables.
    row_norms : numpy.ndarray
        Norms of the same rows before projection; a projected row much smaller
        than its original norm is already implied by the active set (dropped).
    rank_tol : float
        Relative threshold on ``|R_ii| / |R_00|``.

    Returns
    -------
    NullspaceStage or None
        None when no row adds to the rank (``Z`` would be the identity).
    """
    m, nr = AN.shape
    if m == 0 or nr == 0:
        return None
    pn = np.sqrt(np.einsum("ij,ij->i", AN, AN))
    keep = np.flatnonzero(pn > rank_tol * np.maximum(row_norms, 1e-300) * 1e2)
    if keep.size == 0:
        return None
    scale = pn[keep]
    An = AN[keep] / scale[:, None]
    qr, jpvt, tau, _, info = lapack.dgeqp3(An)
    if info != 0:  # pragma: no cover - LAPACK argument error
        raise RuntimeError(f"dgeqp3 failed with info={info}")
    perm = jpvt - 1
    k = min(keep.size, nr)
    diag = np.abs(np.diag(qr[:k, :k]))
    rank = int(np.sum(diag > rank_tol * diag[0])) if k and diag[0] > 0 else 0
    if rank == 0:
        return None
    Z = np.zeros((nr, nr - rank))
    if nr > rank:
        R1 = qr[:rank, :rank]
        T = qr[:rank, rank:nr]
        Z[perm[:rank]] = -upper_solve(R1, T)
        Z[perm[rank:], np.arange(nr - rank)] = 1.0
    return NullspaceStage(rows=keep, scale=scale, qr=qr, tau=tau, perm=perm, rank=rank, Z=Z)
