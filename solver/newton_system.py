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
from scipy.linalg import lapack

from .nullspace import upper_solve

__all__ = ["NormalForm", "LeastSquaresForm"]


class NormalForm:
    """Projected normal equations (NIPM-nf) solved by regularised Cholesky."""

    name = "nf"

    def __init__(self, regularization: float):
        self.reg = regularization

    def begin(self, E: np.ndarray, A: np.ndarray) -> None:
        """Set the level's rows; ``E^T E`` and the work arrays are made once per level."""
        self.E, self.A = E, A
        nr = E.shape[1]
        self.EtE = E.T @ E if E.shape[0] else np.zeros((nr, nr))
        self.B = np.empty(A.shape)
        self.M = np.empty((nr, nr))
        self.diag = np.arange(nr)

    def _assemble(self, inv: np.ndarray | None = None) -> np.ndarray:
        """``E^T E + B^T B`` in ``self.M``, scaled by ``inv`` on both sides when given."""
        M = self.M
        np.matmul(self.B.T, self.B, out=M)
        M += self.EtE
        if inv is not None:
            M *= np.outer(inv, inv)
        return M

    def factor(self, d: np.ndarray) -> None:
        """Factor ``E^T E + A^T diag(d) A`` (rows scaled by ``sqrt(d)``, then one product)."""
        np.multiply(self.A, np.sqrt(d)[:, None], out=self.B)
        M = self._assemble()
        s = np.sqrt(M.diagonal())
        s[s == 0.0] = 1.0
        inv = 1.0 / s
        M *= np.outer(inv, inv)
        reg = self.reg
        for _ in range(8):
            M.reshape(-1)[:: M.shape[0] + 1] += reg
            # M is symmetric: hand LAPACK the Fortran-ordered transpose, no copy
            c, info = lapack.dpotrf(M.T, lower=0, clean=0, overwrite_a=1)
            if info == 0:
                break
            # rebuild the destroyed matrix and retry with more regularisation
            M = self._assemble(inv)
            reg = max(reg * 1e3, 1e-14)
        else:  # pragma: no cover - equilibrated PSD matrix with reg ~1e10 always factors
            raise np.linalg.LinAlgError("normal equations could not be factorised")
        self.chol, self.inv = c, inv

    def solve(self, r_eq: np.ndarray, q: np.ndarray, d: np.ndarray) -> np.ndarray:
        rhs = self.A.T @ q
        if r_eq.size:
            rhs += self.E.T @ r_eq
        y, info = lapack.dpotrs(self.chol, rhs * self.inv, lower=0)
        return -(y * self.inv)

    def solve_many(self, rhs: np.ndarray) -> np.ndarray:
        """``M^{-1} rhs`` for a matrix of right-hand sides."""
        y, info = lapack.dpotrs(self.chol, rhs * self.inv[:, None], lower=0)
        return y * self.inv[:, None]


class LeastSquaresForm:
    """Least-squares form (NIPM-ls) solved by column-pivoted QR."""

    name = "ls"

    def __init__(self, rank_tol: float):
        self.rank_tol = rank_tol

    def begin(self, E: np.ndarray, A: np.ndarray) -> None:
        self.E, self.A = E, A
        self.me = E.shape[0]
        nr = E.shape[1]
        self.B = np.empty((self.me + A.shape[0], nr), order="F")
        self.lwork = max(1, 2 * nr + (nr + 1) * 32)

    def factor(self, d: np.ndarray) -> None:
        """Column-pivoted QR of ``[E; sqrt(d) A]``."""
        self.sd = np.sqrt(d)
        B = self.B
        B[: self.me] = self.E
        np.multiply(self.A, self.sd[:, None], out=B[self.me:])
        qr, jpvt, tau, _, info = lapack.dgeqp3(B, lwork=self.lwork, overwrite_a=1)
        k = tau.size
        diag = np.abs(np.diag(qr[:k, :k]))
        self.rank = int(np.sum(diag > self.rank_tol * diag[0])) if k and diag[0] > 0 else 0
        self.qr, self.tau, self.perm = qr, tau, jpvt - 1
        self.R = qr[: self.rank, : self.rank]

    def solve(self, r_eq: np.ndarray, q: np.ndarray, d: np.ndarray) -> np.ndarray:
        nr = self.qr.shape[1]
        dz = np.zeros(nr)
        r = self.rank
        if r == 0:
            return dz
        c = np.concatenate((r_eq, q / self.sd))
        k = self.tau.size
        qtc, _, info = lapack.dormqr("L", "T", self.qr[:, :k], self.tau, c[:, None], 64,
                                     overwrite_c=1)
        dz[self.perm[:r]] = upper_solve(self.R, qtc[:r, 0])
        return -dz


class SchurForm:
    """Schur normal form (IPM-snf): two factorisations, no nullspace.

    Solves ``C dx - A_act^T dlam = r1``, ``A_act dx = -drift`` with
    ``C = E^T E + A^T diag(d) A`` by ``dx = C^{-1}(r1 + A_act^T dlam)`` and
    ``(A_act C^{-1} A_act^T) dlam = -drift - A_act C^{-1} r1`` (paper eq. (19),
    IPM-snf; ``drift`` is the paper's ``r_l,2``, the rounding drift of the active
    rows, set by the caller).

    ``C`` is singular whenever the level does not constrain every direction. As the
    steps keep ``A_act dx = -drift``, ``C`` is replaced by ``C + rho A_act^T A_act``
    (and the right-hand side by ``r1 - rho A_act^T drift``), which leaves the step
    unchanged but makes the first factorisation regular wherever the active rows
    act; a tiny diagonal regularisation (at least ``1e-10``) covers directions
    nobody constrains. With only the diagonal term the two factorisations amplify
    rounding by its inverse and the active rows drift (found by the property tests).

    As the weights of the saturated hard rows grow (``lam / w`` up to ``1e9``), ``C``
    and the Schur complement become ill-conditioned and the step keeps
    ``A_act dx = -drift`` only to ``cond * eps |dx|`` (``3e-8`` on the LIPM walking
    MPC, where the drift term then no longer catches up): every step is therefore
    finished by the minimum-norm correction of that residual through an orthonormal
    basis of the active rows (one QR per level; those rows are independent and
    normalised, so it is well conditioned).
    """

    name = "snf"

    def __init__(self, A_act: np.ndarray, regularization: float):
        self.A_act = A_act
        self.C = NormalForm(max(regularization, 1e-10))
        self.reg = regularization
        self.drift = np.zeros(A_act.shape[0])

    def begin(self, E: np.ndarray, A: np.ndarray) -> None:
        self.C.begin(E, A)
        if self.A_act.shape[0]:
            AtA = self.A_act.T @ self.A_act
            self.rho = max(1.0, float(np.max(np.diag(self.C.EtE), initial=0.0)))
            self.C.EtE = self.C.EtE + self.rho * AtA
            # A_act^T = Q R: the correction of a residual c of A_act dx is Q R^{-T} c
            self.Qa, self.Ra = np.linalg.qr(self.A_act.T)

    def factor(self, d: np.ndarray) -> None:
        self.C.factor(d)
        ma = self.A_act.shape[0]
        if ma:
            Y = self.C.solve_many(self.A_act.T)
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

    def solve(self, r_eq: np.ndarray, q: np.ndarray, d: np.ndarray) -> np.ndarray:
        if self.A_act.shape[0] == 0:
            return self.C.solve(r_eq, q, d)
        r1 = -(self.C.A.T @ q) - self.rho * (self.A_act.T @ self.drift)
        if r_eq.size:
            r1 -= self.C.E.T @ r_eq
        u = self.C.solve_many(r1[:, None])[:, 0]  # C^{-1} r1
        rhs = -(self.A_act @ u + self.drift) / self.ss
        dl, info = lapack.dpotrs(self.S, rhs, lower=0)
        dx = u + self.Y @ (dl / self.ss)
        # what the two factorisations left of A_act dx = -drift, removed exactly
        c = -self.drift - self.A_act @ dx
        dx += self.Qa @ upper_solve(self.Ra, c, trans=True)
        return dx
