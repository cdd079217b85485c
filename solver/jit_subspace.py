"""Compiled twin of :class:`solver.subspace.NullspaceSubspace` (variable elimination,
paper eqs. (20), (22)): projection with noise zeroing, rule (28), implied rows, the
nullspace update ``N <- N Z``, the multipliers of the active rows (recursion (A4))."""

from __future__ import annotations

import numpy as np

from .jit import njit
from .jit_nullspace import nullspace_basis, row_norms, solve_transposed

NOISE = 1e-11
SPARSE_FRACTION = 0.25
DEPENDENCY_TOL = 1e-7


@njit
def choose_method(n_r, m_inactive, m_eq, m_in):
    """Rule (28): 1 (least-squares form) when ``n_r > 3/5 (...)``, else 0 (normal form)."""
    return 1 if n_r > 0.6 * (m_inactive + m_eq + m_in) else 0


@njit
def times_basis(M, N, out):
    """``out = M N`` (see :func:`solver.subspace.times_basis`, the same order of
    operations): rows with at most ``SPARSE_FRACTION n`` entries add scaled rows of ``N``,
    a square ``N`` is the identity, the rest is one matrix product."""
    m, n = M.shape
    if m == 0:
        return
    if n == N.shape[1]:
        out[:, :] = M
        return
    cols, count = sparsity(M)
    times_basis_with(M, cols, count, N, out)


@njit
def sparsity(M):
    """The rows' entries for :func:`times_basis_with`: ``(cols, count)``, row ``i``'s
    nonzero columns ``cols[i, :count[i]]`` in increasing order when it has at most
    ``SPARSE_FRACTION n`` of them, else ``count[i] = -1`` (a dense row)."""
    m, n = M.shape
    limit = int(SPARSE_FRACTION * n)
    cols = np.empty((m, max(limit, 1)), np.int64)
    count = np.empty(m, np.int64)
    for i in range(m):
        count[i] = row_sparsity(M[i], limit, cols[i])
    return cols, count


@njit(inline="always")   # once per row joining the inactive set
def row_sparsity(row, limit, cols):
    """Row ``row``'s nonzero columns into ``cols``, in increasing order; returns their
    number, or -1 when there are more than ``limit``."""
    k = 0
    for j in range(row.size):
        if row[j] != 0.0:
            if k == limit:
                return -1
            cols[k] = j
            k += 1
    return k


@njit
def times_basis_with(M, cols, count, N, out):
    """:func:`times_basis` with the rows' entries known (:func:`sparsity`): the inactive
    set keeps them with its rows, which every level projects again. ``N`` not square."""
    m, n = M.shape
    r = N.shape[1]
    n_sparse = 0
    for i in range(m):
        if count[i] >= 0:
            n_sparse += 1
    if n_sparse == 0:
        out[:, :] = np.ascontiguousarray(M) @ N
        return
    dense = np.empty(m - n_sparse, np.int64)
    nd = 0
    for i in range(m):
        k = count[i]
        if k < 0:
            dense[nd] = i
            nd += 1
        elif k == 0:
            out[i, :] = 0.0
        else:
            j = cols[i, 0]
            a = M[i, j]
            for c in range(r):
                out[i, c] = a * N[j, c]
            for t in range(1, k):
                j = cols[i, t]
                a = M[i, j]
                for c in range(r):
                    out[i, c] += a * N[j, c]
    if nd:
        D = np.empty((nd, n))
        for t in range(nd):
            D[t, :] = M[dense[t]]
        PD = D @ N
        for t in range(nd):
            out[dense[t], :] = PD[t]


@njit
def project(M, norms, N, n_scale, n_cols, out):
    """``out = M N`` with rows / columns at rounding noise set to zero."""
    if M.shape[0] == 0:
        return
    times_basis(M, N, out)
    zero_noise(out, norms, N, n_scale, n_cols)


@njit
def project_with(M, cols, count, norms, N, n_scale, n_cols, out):
    """:func:`project` of rows whose entries are known (:func:`sparsity`)."""
    if M.shape[0] == 0:
        return
    if N.shape[0] == N.shape[1]:
        out[:, :] = M
    else:
        times_basis_with(M, cols, count, N, out)
    zero_noise(out, norms, N, n_scale, n_cols)


@njit
def zero_noise(out, norms, N, n_scale, n_cols):
    """Rows and columns of the projection ``out`` at rounding noise set to zero (see
    :meth:`solver.subspace.NullspaceSubspace.project`)."""
    if out.shape[1] and N.shape[1] < N.shape[0]:
        nmax = 0.0
        for i in range(norms.size):
            nmax = max(nmax, norms[i])
        pn = row_norms(out)
        for i in range(out.shape[0]):
            if pn[i] <= NOISE * n_scale * norms[i]:
                out[i, :] = 0.0
        col = np.zeros(out.shape[1])    # squared column norms, rows in order
        for i in range(out.shape[0]):
            for j in range(out.shape[1]):
                col[j] += out[i, j] * out[i, j]
        for j in range(out.shape[1]):
            if np.sqrt(col[j]) <= NOISE * nmax * n_cols[j]:
                out[:, j] = 0.0


@njit
def implied_row(P, c, own):
    if own == 0 or P.shape[0] < 2:
        return -1
    weight = np.abs(c) * row_norms(P)
    total = weight.sum()
    if not total > 0.0:
        return -1
    start = P.shape[0] - own
    p = start + int(np.argmax(weight[start:]))
    if weight[p] < 1e-2 * weight.max():
        return -1
    if np.linalg.norm(np.ascontiguousarray(P.T) @ c) > DEPENDENCY_TOL * total:
        return -1
    return p


@njit
def add_active(N, rows, norms, dependency, has_dep, own, rank_tol):
    """``(N_new, changed, implied)``: the updated ``N`` (or ``N`` itself, unchanged) and
    the row left out as implied by the level's stationarity (-1: none)."""
    AN = np.empty((rows.shape[0], N.shape[1]))
    times_basis(rows, N, AN)
    p = -1
    if has_dep:
        p = implied_row(AN, dependency, own)
        if p >= 0:
            keep = np.nonzero(np.arange(rows.shape[0]) != p)[0]
            AN, norms = AN[keep], norms[keep]
    Z, rank = nullspace_basis(AN, norms, rank_tol)
    if rank == 0:
        return N, False, p
    NZ = np.empty((N.shape[0], Z.shape[1]))
    times_basis(N, Z, NZ)
    return NZ, True, p


@njit
def active_multipliers(y, stage_N, stage_rows, stage_norms, rank_tol):
    """Multipliers of the active rows for the gradient share ``y`` (recursion (A4),
    :meth:`solver.subspace.NullspaceSubspace.active_multipliers`), over the nullspace
    updates kept as ``stage_N`` (``N`` before each), ``stage_rows`` (the rows it held,
    the implied one left out) and their norms.

    Returns ``(stage, rows, mu)`` per update, the last first: multipliers ``mu`` of the
    update's rows ``rows`` (those it factorised).
    """
    out = []
    for s in range(len(stage_N) - 1, -1, -1):
        N, rows = stage_N[s], stage_rows[s]
        AN = np.empty((rows.shape[0], N.shape[1]))
        times_basis(rows, N, AN)
        keep, mu = solve_transposed(AN, stage_norms[s], rank_tol,
                                    np.ascontiguousarray(N.T) @ y)
        for t in range(keep.size):
            y = y - mu[t] * rows[keep[t]]
        out.append((s, keep, mu))
    return out


@njit
def scale_of(N):
    s = 1.0
    for i in range(N.shape[0]):
        for j in range(N.shape[1]):
            s = max(s, abs(N[i, j]))
    cols = np.empty(N.shape[1])
    for j in range(N.shape[1]):
        t = 0.0
        for i in range(N.shape[0]):
            t += N[i, j] * N[i, j]
        cols[j] = np.sqrt(t)
    return s, cols
