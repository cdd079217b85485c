"""Compiled twin of :mod:`solver.nullspace` (paper eq. 22): nullspace basis of the
projected active rows, triangular solves, minimum-norm least squares.

Prototype for issue 11 (warm-start path). Same names and rules as the numpy module.
"""

from __future__ import annotations

import numpy as np

from .jit import njit
from . import lapack


@njit(fastmath={"reassoc"})   # the sums vectorised (4x faster at 221 x 74)
def row_norms(M):
    """``sqrt(einsum('ij,ij->i', M, M))`` (summed in another order than einsum's: the last
    bits may differ; the norms decide scalings and rounding-noise tests only)."""
    m = M.shape[0]
    out = np.empty(m)
    for i in range(m):
        s = 0.0
        for j in range(M.shape[1]):
            s += M[i, j] * M[i, j]
        out[i] = np.sqrt(s)
    return out


@njit(fastmath={"reassoc"})   # the sums vectorised
def upper_solve_inplace(R, r, b, trans):
    """``b[:r] = R^{-1} b[:r]`` (``R^{-T}`` with ``trans``) in place, ``R`` the leading
    ``r x r`` upper triangle of a matrix of any layout (read by columns: Fortran order
    is the fast one), its diagonal nonzero.

    Loops, not ``dtrtrs`` / ``dpotrs``: for one vector at these sizes (n <= 74) the
    LAPACK call costs more than the arithmetic (2-4x at n = 3..40, a scratch
    micro-benchmark), and the factor is read in place (no C-order copy of the block).
    """
    if trans:
        for i in range(r):
            s = b[i]
            for j in range(i):
                s -= R[j, i] * b[j]
            b[i] = s / R[i, i]
    else:
        for i in range(r - 1, -1, -1):
            b[i] /= R[i, i]
            bi = b[i]
            for k in range(i):
                b[k] -= R[k, i] * bi


@njit
def upper_solve_vec(R, r, b, trans):
    """:func:`upper_solve_inplace` on a copy of ``b[:r]``."""
    y = np.empty(r)
    for i in range(r):
        y[i] = b[i]
    upper_solve_inplace(R, r, y, trans)
    return y


@njit
def upper_solve(R, b, trans):
    """``R y = b`` (``R^T y = b`` with ``trans``), ``R`` upper triangular (dtrtrs)."""
    y, info = lapack.solve_triangular(R, b, False, trans)
    return y


@njit(fastmath={"reassoc"})   # the dot products vectorised
def apply_q_inplace(cols, m, tau, c, transpose):
    """``c = Q^T c`` (``transpose``) or ``c = Q c`` in place for one vector ``c`` (m,), ``Q``
    the product of the Householder reflectors of a QR in LAPACK's compact form: ``cols``
    (k, m) in C order holds column ``i`` of the Fortran factor in ``cols[i]`` (the vector
    of reflector ``i`` below the diagonal, its first entry 1 implied), ``tau`` its k
    scalars.

    The reflectors are applied one by one as loops (``dorm2r``'s arithmetic). For one
    vector this is about 3x faster than ``dormqr``, which makes two BLAS calls of one
    column per reflector (measured at 38 x 8 to 120 x 74; for a matrix ``c`` LAPACK's
    calls win, and :func:`solver.lapack.ormqr` stays). The sums run in another order than
    ``dgemv``'s: results differ from LAPACK's in the last bits.
    """
    k = tau.shape[0]
    for step in range(k):
        i = step if transpose else k - 1 - step
        t_i = tau[i]
        if t_i == 0.0:
            continue
        v = cols[i]
        s = c[i]
        for t in range(i + 1, m):
            s += v[t] * c[t]
        s *= t_i
        c[i] -= s
        for t in range(i + 1, m):
            c[t] -= s * v[t]


@njit
def apply_q(qr, tau, c, transpose):
    """``Q^T c`` (``transpose``) or ``Q c`` as a new array, for one vector ``c``, with the
    factor ``qr`` (m, n), Fortran order, of :func:`solver.lapack.geqp3` (see
    :func:`apply_q_inplace`)."""
    out = c.copy()
    apply_q_inplace(qr.T, qr.shape[0], tau, out, transpose)
    return out


@njit
def lstsq_min_norm(M, b, rank_tol):
    """Minimum-norm least squares ``M y ~ b`` (see :func:`solver.nullspace.lstsq_min_norm`)."""
    m, k = M.shape
    if m == 0 or k == 0:
        return np.zeros(k)
    if m <= k and m * k >= 300:
        norms = row_norms(M)
        if norms.min() > rank_tol * norms.max():
            Mn = np.empty((m, k))
            for i in range(m):
                Mn[i] = M[i] / norms[i]
            qr, tau, perm, info = lapack.geqp3(Mn.T)
            d0, dl = abs(qr[0, 0]), abs(qr[m - 1, m - 1])
            if d0 > 0 and dl > rank_tol * d0 and info == 0:
                u = np.zeros(k)
                rhs = np.empty(m)
                for i in range(m):
                    rhs[i] = b[perm[i]] / norms[perm[i]]
                u[:m] = upper_solve_vec(qr, m, rhs, True)
                return apply_q(qr, tau, u, False)
    x, rank, info = lapack.lstsq_gelsy(M, b, rank_tol)
    return x


@njit
def widest_column(M):
    """:func:`solver.nullspace.widest_column`."""
    m, k = M.shape
    widest = 0.0
    for j in range(k):
        s = 0.0
        for i in range(m):
            s += M[i, j] * M[i, j]
        widest = max(widest, s)
    return np.sqrt(widest)


@njit
def lstsq_min_norm_at_scale(M, b, rank_tol, scale):
    """:func:`solver.nullspace.lstsq_min_norm_at_scale`."""
    if scale > 0.0 and M.shape[0] and M.shape[1]:
        widest = widest_column(M)
        if widest <= rank_tol * scale:
            return np.zeros(M.shape[1])
        rank_tol = max(rank_tol, rank_tol * scale / widest)
    return lstsq_min_norm(M, b, rank_tol)


@njit
def qr_rank(qr, k, rank_tol):
    """Numerical rank of a pivoted QR: diagonal entries of R above ``rank_tol |R_00|``
    among the first ``k``."""
    rank = 0
    if k and abs(qr[0, 0]) > 0:
        d0 = abs(qr[0, 0])
        for i in range(k):
            if abs(qr[i, i]) > rank_tol * d0:
                rank += 1
    return rank


@njit
def _normalised_rows(AN, row_norms_in, rank_tol):
    """The rows of ``AN`` a nullspace update factorises (not implied by the active set:
    projected norm above ``100 rank_tol`` times the original), each divided by its norm:
    ``(keep, norms, rows)``."""
    pn = row_norms(AN)
    keep = np.nonzero(pn > rank_tol * np.maximum(row_norms_in, 1e-300) * 1e2)[0]
    An = np.empty((keep.size, AN.shape[1]))
    for i in range(keep.size):
        An[i] = AN[keep[i]] / pn[keep[i]]
    return keep, pn[keep], An


@njit
def nullspace_basis(AN, row_norms_in, rank_tol):
    """Nullspace basis ``Z`` of ``AN`` (see :func:`solver.nullspace.nullspace_basis`).

    Returns ``(Z, rank)``; ``rank == 0``: no row adds to the rank (``Z`` unused).
    """
    m, nr = AN.shape
    empty = np.zeros((nr, nr))
    if m == 0 or nr == 0:
        return empty, 0
    keep, scale, An = _normalised_rows(AN, row_norms_in, rank_tol)
    if keep.size == 0:
        return empty, 0
    qr, tau, perm, info = lapack.geqp3(An)
    rank = qr_rank(qr, min(keep.size, nr), rank_tol)
    if rank == 0:
        return empty, 0
    Z = np.zeros((nr, nr - rank))
    if nr > rank:
        R1 = np.ascontiguousarray(qr[:rank, :rank])
        T = np.ascontiguousarray(qr[:rank, rank:nr])
        Y = upper_solve(R1, T, False)
        for i in range(rank):
            for j in range(nr - rank):
                Z[perm[i], j] = -Y[i, j]
        for j in range(nr - rank):
            Z[perm[rank + j], j] = 1.0
    return Z, rank


@njit
def solve_transposed(AN, row_norms_in, rank_tol, v):
    """Least-squares multipliers ``mu`` of ``(A N)^T mu = v`` for the nullspace update
    that :func:`nullspace_basis` made of ``AN = A N`` (see
    :meth:`solver.nullspace.NullspaceStage.solve_transposed`), its factorisation made
    again: the compiled core keeps the update's rows, not its factors.

    Returns ``(rows, mu)``: the rows of ``AN`` factorised and their multipliers (rows
    beyond the rank get zero).
    """
    m, nr = AN.shape
    if m == 0 or nr == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    keep, scale, An = _normalised_rows(AN, row_norms_in, rank_tol)
    mu = np.zeros(keep.size)
    if keep.size == 0:
        return keep, mu
    qr, tau, perm, info = lapack.geqp3(An)
    r = qr_rank(qr, min(keep.size, nr), rank_tol)
    if r:
        # (A N P)^T = [R T]^T Q^T  ->  R1^T (Q^T mu)[:r] = (P^T v)[:r]
        rhs = np.empty(r)
        for i in range(r):
            rhs[i] = v[perm[i]]
        mu[:r] = upper_solve_vec(qr, r, rhs, True)
        mu = apply_q(qr, tau, mu, False)
    return keep, mu / scale
