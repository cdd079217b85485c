"""Compiled twin of :mod:`solver.newton_system`: the Newton forms nf and ls of one level.

No classes: a form is a code (:data:`NF` = 0, :data:`LS` = 1, as
:func:`solver.jit_subspace.choose_method` returns them) and the tuple of its factors,
``fac = (F, v, tau, perm, rank, info)``, the same types for both forms:

* nf (:class:`solver.newton_system.NormalForm`): ``F`` the equilibrated, regularised Gram
  matrix ``E^T E + A^T diag(d) A`` after ``dpotrf`` (upper factor of LAPACK's Fortran view,
  as the numpy form hands ``M.T`` to scipy's ``dpotrf``), ``v`` the Jacobi scaling ``inv``;
* ls (:class:`solver.newton_system.LeastSquaresForm`): ``F`` the pivoted QR of
  ``[E; sqrt(d) A]`` in LAPACK's layout (``F[j, i]`` = ``qr[i, j]``), ``v = sqrt(d)``,
  ``tau``, ``perm`` (0-based), ``rank``.

``info != 0``: the normal equations did not factorise (the numpy form raises
``LinAlgError``; the caller falls back to it). The LAPACK calls are the ones the numpy
forms make (same routines, same triangle, same workspace sizes).
"""

from __future__ import annotations

import numpy as np

from .jit import njit
from .blas import gram, mv
from .jit_nullspace import apply_q_inplace, qr_rank, upper_solve_inplace
from . import lapack

NF, LS = 0, 1


@njit
def begin(form, E):
    """``E^T E`` (nf; made once per level), an empty matrix for ls."""
    nr = E.shape[1]
    if form == NF and E.shape[0]:
        Ec = np.ascontiguousarray(E)
        return np.ascontiguousarray(Ec.T) @ Ec
    if form == NF:
        return np.zeros((nr, nr))
    return np.zeros((0, 0))


@njit
def _assemble(A, sq, EtE, inv, scaled):
    """``(E^T E + B^T B)`` (scaled by ``inv`` on both sides when ``scaled``), ``B = sqrt(d) A``."""
    mi, nr = A.shape
    B = np.empty((mi, nr))
    for i in range(mi):
        for j in range(nr):
            B[i, j] = A[i, j] * sq[i]
    M = gram(B) if mi and nr else np.zeros((nr, nr))   # dsyrk (solver.blas)
    M += EtE
    if scaled:
        for i in range(nr):
            for j in range(nr):
                M[i, j] *= inv[i] * inv[j]
    return M


@njit
def factor(form, E, A, EtE, d, reg, rank_tol):
    """Factor the Newton system of the weights ``d``; returns ``fac`` (see the module)."""
    mi, nr = A.shape
    me = E.shape[0]
    sq = np.sqrt(d)
    if form == NF:
        M = _assemble(A, sq, EtE, sq, False)
        s = np.empty(nr)
        for i in range(nr):
            s[i] = np.sqrt(M[i, i])
            if s[i] == 0.0:
                s[i] = 1.0
        inv = 1.0 / s
        for i in range(nr):
            for j in range(nr):
                M[i, j] *= inv[i] * inv[j]
        rg = reg
        info = 1
        for _ in range(8):
            for i in range(nr):
                M[i, i] += rg
            info = int(lapack.potrf_upper(M))
            if info == 0:
                break
            M = _assemble(A, sq, EtE, inv, True)
            rg = max(rg * 1e3, 1e-14)
        return M, inv, np.zeros(0), np.zeros(0, np.int64), 0, info
    m = me + mi
    buf = np.empty((nr, m))              # Fortran m x nr: [E; sqrt(d) A]
    for j in range(nr):
        for i in range(me):
            buf[j, i] = E[i, j]
        for i in range(mi):
            buf[j, me + i] = A[i, j] * sq[i]
    k = min(m, nr)
    tau = np.zeros(max(k, 1))
    jpvt = np.zeros(max(nr, 1), np.int32)
    lwork = max(1, 2 * nr + (nr + 1) * 32)
    lapack.geqp3_inplace(buf, m, nr, jpvt, tau, lwork)
    rank = qr_rank(buf, k, rank_tol)
    perm = jpvt[:nr].astype(np.int64) - 1
    return buf, sq, tau[:k].copy(), perm, rank, 0


@njit(inline="always")   # twice per Newton iteration: its arrays taken once
def solve(form, E, A, At, Et, fac, r_eq, q):
    """The Newton step ``dz`` for the residuals ``r_eq`` and the row terms ``q``
    (``At``, ``Et``: ``A.T``, ``E.T`` in C order, made once per level)."""
    F, v, tau, perm, rank, info = fac
    mi, nr = A.shape
    me = E.shape[0]
    if form == NF:
        rhs = np.zeros(nr)
        if mi:
            rhs += mv(At, q)
        if r_eq.size:
            rhs += mv(Et, r_eq)
        for i in range(nr):
            rhs[i] *= v[i]
        # dpotrs's two triangular solves with U = F^T (potrf_upper's factor of the
        # C-order F), as loops (see upper_solve_inplace)
        upper_solve_inplace(F.T, nr, rhs, True)
        upper_solve_inplace(F.T, nr, rhs, False)
        for i in range(nr):
            rhs[i] = -(rhs[i] * v[i])
        return rhs
    dz = np.zeros(nr)
    r = rank
    if r == 0:
        return dz
    m = me + mi
    c = np.empty(m)
    c[:me] = r_eq
    for i in range(mi):
        c[me + i] = q[i] / v[i]
    apply_q_inplace(F, m, tau, c, True)
    upper_solve_inplace(F.T, r, c, False)        # R = qr[:r, :r], read in place
    for i in range(r):
        dz[perm[i]] = c[i]
    return -dz
