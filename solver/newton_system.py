"""The two ways of solving one Newton step of a level (paper sections 3.2, 3.5).

Both solve, for the remaining variables ``dz``,

    ``min || [E; sqrt(d) A] dz + [r_eq; q / sqrt(d)] ||^2``

whose normal equations are NIPM-nf:
``(E^T E + A^T diag(d) A) dz = -(E^T r_eq + A^T q)``.
One factorisation per Newton iteration serves the predictor and the corrector.

* :class:`NormalForm` (NIPM-nf): the Gram matrix of the row-scaled stack,
  Jacobi-equilibrated, with a small diagonal regularisation, by Cholesky
  (``dpotrf``/``dpotrs``).
* :class:`LeastSquaresForm` (NIPM-ls): column-pivoted QR of the row-scaled
  stack (``dgeqp3``), rank-revealing, basic solution.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack, solve_triangular

__all__ = ["NormalForm", "LeastSquaresForm"]


class NormalForm:
    """Projected normal equations (NIPM-nf) solved by regularised Cholesky."""

    name = "nf"

    def __init__(self, regularization: float):
        self.reg = regularization

    def factor(self, E: np.ndarray, A: np.ndarray, d: np.ndarray) -> None:
        """Factor ``E^T E + A^T diag(d) A`` (rows scaled by ``sqrt(d)``)."""
        self.E, self.A = E, A
        B = A * np.sqrt(d)[:, None]
        M = B.T @ B
        if E.shape[0]:
            M += E.T @ E
        s = np.sqrt(np.diag(M))
        s[s == 0.0] = 1.0
        M /= s[:, None]
        M /= s[None, :]
        reg = self.reg
        nr = M.shape[0]
        idx = np.arange(nr)
        for _ in range(8):
            Mr = M.copy()
            Mr[idx, idx] += reg
            c, info = lapack.dpotrf(Mr, lower=0, clean=0, overwrite_a=1)
            if info == 0:
                break
            reg = max(reg * 1e3, 1e-14)
        else:  # pragma: no cover - equilibrated PSD matrix with reg ~1e10 always factors
            raise np.linalg.LinAlgError("normal equations could not be factorised")
        self.chol, self.s = c, s

    def solve(self, r_eq: np.ndarray, q: np.ndarray, d: np.ndarray) -> np.ndarray:
        rhs = -(self.A.T @ q)
        if r_eq.size:
            rhs -= self.E.T @ r_eq
        y, info = lapack.dpotrs(self.chol, rhs / self.s, lower=0)
        return y / self.s


class LeastSquaresForm:
    """Least-squares form (NIPM-ls) solved by column-pivoted QR."""

    name = "ls"

    def __init__(self, rank_tol: float):
        self.rank_tol = rank_tol

    def factor(self, E: np.ndarray, A: np.ndarray, d: np.ndarray) -> None:
        """Column-pivoted QR of ``[E; sqrt(d) A]``."""
        self.sd = np.sqrt(d)
        B = np.vstack((E, A * self.sd[:, None]))
        qr, jpvt, tau, _, info = lapack.dgeqp3(B)
        k = tau.size
        diag = np.abs(np.diag(qr[:k, :k]))
        self.rank = int(np.sum(diag > self.rank_tol * diag[0])) if k and diag[0] > 0 else 0
        self.qr, self.tau, self.perm = qr, tau, jpvt - 1
        self.me = E.shape[0]

    def solve(self, r_eq: np.ndarray, q: np.ndarray, d: np.ndarray) -> np.ndarray:
        nr = self.qr.shape[1]
        dz = np.zeros(nr)
        r = self.rank
        if r == 0:
            return dz
        c = np.concatenate((r_eq, q / self.sd))[:, None]
        k = self.tau.size
        qtc, _, info = lapack.dormqr("L", "T", self.qr[:, :k], self.tau, -c, 64)
        dz[self.perm[:r]] = solve_triangular(self.qr[:r, :r], qtc[:r, 0], lower=False)
        return dz


class SchurForm:
    """Schur normal form (IPM-snf): two factorisations, no nullspace.

    Solves ``C dx - A_act^T dlam = r1``, ``A_act dx = 0`` with
    ``C = E^T E + A^T diag(d) A`` by ``dx = C^{-1}(r1 + A_act^T dlam)`` and
    ``(A_act C^{-1} A_act^T) dlam = -A_act C^{-1} r1`` (paper eq. (19), IPM-snf).
    """

    name = "snf"

    def __init__(self, A_act: np.ndarray, regularization: float):
        self.A_act = A_act
        self.C = NormalForm(regularization)
        self.reg = regularization

    def factor(self, E: np.ndarray, A: np.ndarray, d: np.ndarray) -> None:
        self.C.factor(E, A, d)
        ma = self.A_act.shape[0]
        if ma:
            Y = self._cinv(self.A_act.T)
            S = self.A_act @ Y
            s = np.sqrt(np.diag(S))
            s[s == 0.0] = 1.0
            S /= s[:, None]
            S /= s[None, :]
            S[np.arange(ma), np.arange(ma)] += self.reg
            c, info = lapack.dpotrf(S, lower=0, clean=0, overwrite_a=1)
            if info != 0:
                raise np.linalg.LinAlgError("Schur complement could not be factorised")
            self.Y, self.S, self.ss = Y, c, s

    def _cinv(self, rhs: np.ndarray) -> np.ndarray:
        s = self.C.s
        scaled = rhs / (s[:, None] if rhs.ndim == 2 else s)
        y, info = lapack.dpotrs(self.C.chol, scaled, lower=0)
        return y / (s[:, None] if rhs.ndim == 2 else s)

    def solve(self, r_eq: np.ndarray, q: np.ndarray, d: np.ndarray) -> np.ndarray:
        r1 = -(self.C.A.T @ q)
        if r_eq.size:
            r1 -= self.C.E.T @ r_eq
        u = self._cinv(r1)
        if self.A_act.shape[0] == 0:
            return u
        rhs = -(self.A_act @ u) / self.ss
        dl, info = lapack.dpotrs(self.S, rhs, lower=0)
        return u + self.Y @ (dl / self.ss)
