"""LAPACK for the compiled core: scipy's own LAPACK, callable from numba, cache-safe.

The routines are the ones ``scipy.linalg.cython_lapack`` exports (the LAPACK that scipy
ships, with 32-bit integers and Fortran pointer arguments). Each is declared to numba as
an *external function with a name* (``hlsp_lapack_dpotrf``, ...), and that name is bound to
scipy's address with ``llvmlite.binding.add_symbol`` when this module is imported. The
compiled code therefore holds a symbol, not an address: numba's on-disk cache stays valid
across processes (a ctypes or cffi function pointer would be a "dynamic global", and numba
would silently refuse to cache every function that calls it), and the symbol is bound again
at every import, before any cached function is loaded.

Without compiling (numba missing or ``NUMBA_DISABLE_JIT=1``, see :mod:`solver.jit`) the same
wrappers run as plain Python and the raw routines go through ``scipy.linalg.lapack``'s f2py
wrappers, with the same arguments and results.

Wrappers (numpy-like; every one returns LAPACK's ``info`` last instead of raising, so that
compiled callers decide: 0 is success, ``k > 0`` the routine's own failure report):

* :func:`cholesky` (``dpotrf``), :func:`cho_solve` (``dpotrs``),
  :func:`solve_triangular` (``dtrtrs``);
* :func:`qr_pivoted` (``dgeqp3`` + ``dorgqr``), :func:`geqp3` and :func:`ormqr`
  (``dormqr``: apply the orthogonal factor without forming it);
* :func:`eigh` (``dsyevd``), :func:`svd` (``dgesdd``).

Inputs may have any memory layout and are never modified; results are new arrays, C
order unless said otherwise. The layout tricks (a C-order array is the transpose of the
Fortran-order matrix LAPACK reads) are chosen so that no wrapper transposes more than it
must: see each docstring.
"""

from __future__ import annotations

import ctypes

import numpy as np
import scipy.linalg.cython_lapack as _cython_lapack
import scipy.linalg.lapack as _f2py

from .jit import JIT_ENABLED, njit

__all__ = ["cholesky", "cho_solve", "solve_triangular", "qr_pivoted", "geqp3", "ormqr",
           "eigh", "svd", "lstsq_gelsy", "ROUTINES", "symbol"]

#: the raw routines and their arguments before ``info`` (always last, returned):
#: ``c`` a character by value, ``i`` an int by value, ``A`` a float64 array, ``I`` an int32 array
ROUTINES = {
    "dpotrf": "ciAi",            # uplo, n, a, lda
    "dpotrs": "ciiAiAi",         # uplo, n, nrhs, a, lda, b, ldb
    "dtrtrs": "ccciiAiAi",       # uplo, trans, diag, n, nrhs, a, lda, b, ldb
    "dgeqp3": "iiAiIAAi",        # m, n, a, lda, jpvt, tau, work, lwork
    "dorgqr": "iiiAiAAi",        # m, n, k, a, lda, tau, work, lwork
    "dormqr": "cciiiAiAAiAi",    # side, trans, m, n, k, a, lda, tau, c, ldc, work, lwork
    "dsyevd": "cciAiAAiIi",      # jobz, uplo, n, a, lda, w, work, lwork, iwork, liwork
    "dgesdd": "ciiAiAAiAiAiI",   # jobz, m, n, a, lda, s, u, ldu, vt, ldvt, work, lwork, iwork
    # m, n, nrhs, a, lda, b, ldb, jpvt, rcond (1-array), rank (1-array out), work, lwork
    "dgelsy": "iiiAiAiIAIAi",
}
_C_TYPES = {"c": "char *", "i": "int *", "A": "d *", "I": "int *"}

# characters, as the integers the compiled code passes
_L, _U, _N, _T, _V, _S, _R = (ord(c) for c in "LUNTVSR")


def symbol(name: str) -> str:
    """The name under which LAPACK routine ``name`` is bound for compiled code."""
    return f"hlsp_lapack_{name}"


def _capsule_signature(name: str) -> str:
    """The C signature scipy states in the capsule of ``name`` (``"void (char *, ...)"``)."""
    get_name = ctypes.pythonapi.PyCapsule_GetName
    get_name.restype = ctypes.c_char_p
    get_name.argtypes = [ctypes.py_object]
    return get_name(_cython_lapack.__pyx_capi__[name]).decode()


def _check_signature(name: str, kinds: str) -> None:
    """Compare ``ROUTINES[name]`` with scipy's own signature: a mismatch would crash."""
    args = _capsule_signature(name).split("(", 1)[1].rstrip(")").split(",")
    args = ["d *" if a.strip().endswith("_d *") else a.strip() for a in args]
    expected = [_C_TYPES[k] for k in kinds] + ["int *"]
    if args != expected:
        raise ImportError(f"scipy.linalg.cython_lapack.{name} has arguments {args}, "
                          f"solver.lapack expects {expected}")


# ---------------------------------------------------------------------- compiled raw routines
if JIT_ENABLED:
    import llvmlite.binding as _llvm
    from llvmlite import ir as _ir
    from numba import types as _types
    from numba.core import cgutils as _cgutils
    from numba.core.errors import TypingError as _TypingError
    from numba.extending import get_cython_function_address as _address
    from numba.extending import intrinsic as _intrinsic

    for _name, _kinds in ROUTINES.items():
        _check_signature(_name, _kinds)
        _llvm.add_symbol(symbol(_name), _address("scipy.linalg.cython_lapack", _name))

    def _typing(name: str, args: tuple):
        """The intrinsic's signature ``int32(*args)``, after checking every argument."""
        kinds = ROUTINES[name]
        if len(args) != len(kinds):
            raise _TypingError(f"{name}: {len(kinds)} arguments expected, got {len(args)}")
        for pos, (kind, ty) in enumerate(zip(kinds, args)):
            if kind in "ci":
                ok = isinstance(ty, (_types.Integer, _types.Boolean))
            else:
                dtype = _types.float64 if kind == "A" else _types.int32
                ok = isinstance(ty, _types.Array) and ty.dtype == dtype and ty.layout in "CF"
            if not ok:
                raise _TypingError(f"{name}: argument {pos} ({kind!r}) cannot be {ty}")
        return _types.int32(*args)

    def _codegen(name: str):
        """Code calling ``hlsp_lapack_<name>``: scalars through stack slots, arrays by their
        data pointer, ``info`` read back and returned."""
        kinds = ROUTINES[name]
        i8, i32, f64 = _ir.IntType(8), _ir.IntType(32), _ir.DoubleType()
        pointee = {"c": i8, "i": i32, "A": f64, "I": i32}
        fnty = _ir.FunctionType(_ir.VoidType(), [pointee[k].as_pointer() for k in kinds]
                                + [i32.as_pointer()])

        def codegen(context, builder, sig, args):
            fn = _cgutils.get_or_insert_function(builder.module, fnty, symbol(name))
            ptrs = []
            for kind, ty, val in zip(kinds, sig.args, args):
                if kind in "ci":
                    target = _types.int8 if kind == "c" else _types.int32
                    ptrs.append(_cgutils.alloca_once_value(
                        builder, context.cast(builder, val, ty, target)))
                else:
                    data = context.make_array(ty)(context, builder, val).data
                    ptrs.append(builder.bitcast(data, pointee[kind].as_pointer()))
            info = _cgutils.alloca_once_value(builder, _ir.Constant(i32, 0))
            builder.call(fn, ptrs + [info])
            return builder.load(info)

        return codegen

    @_intrinsic
    def _dpotrf(typingctx, uplo, n, a, lda):
        return _typing("dpotrf", (uplo, n, a, lda)), _codegen("dpotrf")

    @_intrinsic
    def _dpotrs(typingctx, uplo, n, nrhs, a, lda, b, ldb):
        return _typing("dpotrs", (uplo, n, nrhs, a, lda, b, ldb)), _codegen("dpotrs")

    @_intrinsic
    def _dtrtrs(typingctx, uplo, trans, diag, n, nrhs, a, lda, b, ldb):
        return (_typing("dtrtrs", (uplo, trans, diag, n, nrhs, a, lda, b, ldb)),
                _codegen("dtrtrs"))

    @_intrinsic
    def _dgeqp3(typingctx, m, n, a, lda, jpvt, tau, work, lwork):
        return _typing("dgeqp3", (m, n, a, lda, jpvt, tau, work, lwork)), _codegen("dgeqp3")

    @_intrinsic
    def _dorgqr(typingctx, m, n, k, a, lda, tau, work, lwork):
        return _typing("dorgqr", (m, n, k, a, lda, tau, work, lwork)), _codegen("dorgqr")

    @_intrinsic
    def _dormqr(typingctx, side, trans, m, n, k, a, lda, tau, c, ldc, work, lwork):
        return (_typing("dormqr", (side, trans, m, n, k, a, lda, tau, c, ldc, work, lwork)),
                _codegen("dormqr"))

    @_intrinsic
    def _dsyevd(typingctx, jobz, uplo, n, a, lda, w, work, lwork, iwork, liwork):
        return (_typing("dsyevd", (jobz, uplo, n, a, lda, w, work, lwork, iwork, liwork)),
                _codegen("dsyevd"))

    @_intrinsic
    def _dgesdd(typingctx, jobz, m, n, a, lda, s, u, ldu, vt, ldvt, work, lwork, iwork):
        return (_typing("dgesdd", (jobz, m, n, a, lda, s, u, ldu, vt, ldvt, work, lwork, iwork)),
                _codegen("dgesdd"))

    @_intrinsic
    def _dgelsy(typingctx, m, n, nrhs, a, lda, b, ldb, jpvt, rcond, rank, work, lwork):
        return (_typing("dgelsy", (m, n, nrhs, a, lda, b, ldb, jpvt, rcond, rank, work, lwork)),
                _codegen("dgelsy"))

# ---------------------------------------------------------------------- plain-Python raw routines
else:
    def _fortran(buf: np.ndarray, ld: int, cols: int, rows: int) -> np.ndarray:
        """The ``rows x cols`` Fortran matrix with leading dimension ``ld`` held in ``buf``
        (a writable view)."""
        flat = buf.ravel(order="K")   # memory order: a view of a C- or Fortran-order buffer
        if not np.may_share_memory(flat, buf):  # pragma: no cover - wrappers pass contiguous buffers
            raise ValueError("LAPACK buffers must be contiguous")
        return flat[: ld * cols].reshape(cols, ld).T[:rows, :]

    def _query(work: np.ndarray, lwork: int, iwork: np.ndarray | None = None,
               liwork: int = 0) -> bool:
        """A workspace query (``lwork == -1``): scipy sizes its own workspace, so 1 is enough."""
        if lwork == -1 or liwork == -1:
            work[0] = 1.0
            if iwork is not None:
                iwork[0] = 1
            return True
        return False

    def _dpotrf(uplo, n, a, lda):
        m = _fortran(a, lda, n, n)
        c, info = _f2py.dpotrf(m, lower=int(uplo == _L), clean=0, overwrite_a=1)
        m[...] = c
        return info

    def _dpotrs(uplo, n, nrhs, a, lda, b, ldb):
        x, info = _f2py.dpotrs(_fortran(a, lda, n, n), _fortran(b, ldb, nrhs, n),
                               lower=int(uplo == _L))
        _fortran(b, ldb, nrhs, n)[...] = x
        return info

    def _dtrtrs(uplo, trans, diag, n, nrhs, a, lda, b, ldb):
        x, info = _f2py.dtrtrs(_fortran(a, lda, n, n), _fortran(b, ldb, nrhs, n),
                               lower=int(uplo == _L), trans=int(trans == _T),
                               unitdiag=int(diag == _U))
        _fortran(b, ldb, nrhs, n)[...] = x
        return info

    def _dgeqp3(m, n, a, lda, jpvt, tau, work, lwork):
        if _query(work, lwork):
            return 0
        mat = _fortran(a, lda, n, m)
        qr, p, t, _, info = _f2py.dgeqp3(mat, overwrite_a=1)
        mat[...] = qr
        jpvt[:n] = p
        tau[: min(m, n)] = t
        return info

    def _dorgqr(m, n, k, a, lda, tau, work, lwork):
        if _query(work, lwork):
            return 0
        mat = _fortran(a, lda, n, m)
        q, _, info = _f2py.dorgqr(mat, tau[:k], overwrite_a=1)
        mat[...] = q
        return info

    def _dormqr(side, trans, m, n, k, a, lda, tau, c, ldc, work, lwork):
        if _query(work, lwork):
            return 0
        rows = m if side == _L else n
        cmat = _fortran(c, ldc, n, m)
        cq, _, info = _f2py.dormqr(chr(side), chr(trans), _fortran(a, lda, k, rows), tau[:k],
                                   cmat, lwork=64 * max(1, n if side == _L else m))
        cmat[...] = cq
        return info

    def _dsyevd(jobz, uplo, n, a, lda, w, work, lwork, iwork, liwork):
        if _query(work, lwork, iwork, liwork):
            return 0
        mat = _fortran(a, lda, n, n)
        vals, vecs, info = _f2py.dsyevd(mat, compute_v=int(jobz == _V), lower=int(uplo == _L))
        w[:n] = vals
        if jobz == _V:
            mat[...] = vecs
        return info

    def _dgesdd(jobz, m, n, a, lda, s, u, ldu, vt, ldvt, work, lwork, iwork):
        if _query(work, lwork):
            return 0
        k = min(m, n)
        mat = _fortran(a, lda, n, m)
        if jobz == _N:
            _, vals, _, info = _f2py.dgesdd(mat, compute_uv=0)
        else:
            uu, vals, vvt, info = _f2py.dgesdd(mat, compute_uv=1, full_matrices=0)
            _fortran(u, ldu, k, m)[...] = uu
            _fortran(vt, ldvt, n, k)[...] = vvt
        s[:k] = vals
        return info

    def _dgelsy(m, n, nrhs, a, lda, b, ldb, jpvt, rcond, rank, work, lwork):
        if _query(work, lwork):
            return 0
        mat = _fortran(a, lda, n, m)
        bm = _fortran(b, ldb, nrhs, max(m, n))
        _, x, j, rk, info = _f2py.dgelsy(mat, bm, jpvt[:n].copy(), rcond[0],
                                         max(1, 2 * min(m, n) + 3 * n + 1) + 64 * n)
        bm[...] = x
        jpvt[:n] = j
        rank[0] = rk
        return info


# ---------------------------------------------------------------------- wrappers
@njit
def cholesky(a):
    """Cholesky factor: ``a = L L^T`` (``dpotrf``), like ``numpy.linalg.cholesky``.

    Parameters
    ----------
    a : (n, n) float64 array
        Symmetric positive definite; only its lower triangle is read.

    Returns
    -------
    L : (n, n) float64 array, C order
        Lower triangular, zeros above the diagonal.
    info : int
        0: done; ``k > 0``: the leading minor of order ``k`` is not positive definite
        (``L`` is then incomplete).

    Notes
    -----
    The C-order copy of ``a`` is, for LAPACK, the Fortran-order ``a^T``; its upper factor
    ``U`` with ``a^T = U^T U`` reads, in C order, as ``L = U^T``: no transpose.
    """
    n = a.shape[0]
    c = a.copy()
    info = 0
    if n > 0:
        info = _dpotrf(_U, n, c, n)
    for i in range(n):
        for j in range(i + 1, n):
            c[i, j] = 0.0
    return c, info


@njit
def cho_solve(l, b):
    """Solve ``L L^T x = b`` from the factor of :func:`cholesky` (``dpotrs``).

    Parameters
    ----------
    l : (n, n) float64 array
        Lower triangular Cholesky factor.
    b : (n,) or (n, k) float64 array

    Returns
    -------
    x : float64 array, the shape of ``b``, C order
    info : int
        0 (``dpotrs`` reports only illegal arguments).
    """
    n = l.shape[0]
    lc = np.ascontiguousarray(l)     # LAPACK reads L^T: the upper factor of U^T U
    bc = np.ascontiguousarray(b)
    nrhs = bc.size // n if n > 0 else 0
    buf = np.empty((nrhs, n))        # Fortran n x nrhs
    buf[:, :] = bc.reshape((n, nrhs)).T
    info = 0
    if n > 0 and nrhs > 0:
        info = _dpotrs(_U, n, nrhs, lc, n, buf, n)
    x = np.empty(bc.shape)
    x.reshape((n, nrhs))[:, :] = buf.T
    return x, info


@njit
def solve_triangular(t, b, lower=True, trans=False):
    """Solve ``t x = b`` (or ``t^T x = b`` with ``trans``) for triangular ``t`` (``dtrtrs``).

    Parameters
    ----------
    t : (n, n) float64 array
        Lower (``lower=True``) or upper triangular; the other triangle is not read.
    b : (n,) or (n, k) float64 array
    lower, trans : bool

    Returns
    -------
    x : float64 array, the shape of ``b``, C order
    info : int
        0: done; ``k > 0``: ``t[k-1, k-1]`` is exactly zero (no solution computed).

    Notes
    -----
    ``t`` in C order is ``t^T`` for LAPACK, so ``t x = b`` is passed as ``(t^T)^T x = b``
    with the other triangle named: ``t`` is not copied.
    """
    n = t.shape[0]
    tc = np.ascontiguousarray(t)
    bc = np.ascontiguousarray(b)
    nrhs = bc.size // n if n > 0 else 0
    buf = np.empty((nrhs, n))
    buf[:, :] = bc.reshape((n, nrhs)).T
    info = 0
    if n > 0 and nrhs > 0:
        info = _dtrtrs(_U if lower else _L, _N if trans else _T, _N, n, nrhs, tc, n, buf, n)
    x = np.empty(bc.shape)
    x.reshape((n, nrhs))[:, :] = buf.T
    return x, info


@njit
def geqp3(a):
    """QR with column pivoting in LAPACK's compact form (``dgeqp3``): ``a[:, perm] = Q R``.

    Parameters
    ----------
    a : (m, n) float64 array

    Returns
    -------
    qr : (m, n) float64 array, Fortran order
        ``R`` on and above the diagonal, the Householder vectors of ``Q`` below it
        (for :func:`ormqr`).
    tau : (min(m, n),) float64 array
        The Householder scalars.
    perm : (n,) int64 array
        Column permutation, 0-based; ``|R[i, i]|`` does not increase with ``i``.
    info : int
        0 (``dgeqp3`` reports only illegal arguments).
    """
    m, n = a.shape
    k = min(m, n)
    buf = np.empty((n, m))           # Fortran m x n
    buf[:, :] = a.T
    jpvt = np.zeros(n, np.int32)     # zero: every column free to move
    tau = np.zeros(max(k, 1))
    info = 0
    if k > 0:
        work = np.empty(1)
        _dgeqp3(m, n, buf, m, jpvt, tau, work, -1)
        lwork = max(int(work[0]), 1)
        work = np.empty(lwork)
        info = _dgeqp3(m, n, buf, m, jpvt, tau, work, lwork)
    else:
        for j in range(n):
            jpvt[j] = j + 1
    return buf.T, tau[:k], jpvt.astype(np.int64) - 1, info


@njit
def ormqr(qr, tau, c, transpose=False):
    """``Q c`` (or ``Q^T c``) with the orthogonal ``Q`` (m x m) of :func:`geqp3` (``dormqr``).

    Parameters
    ----------
    qr, tau : the compact form returned by :func:`geqp3` (``qr``: (m, n), any order)
    c : (m,) or (m, p) float64 array
    transpose : bool
        Apply ``Q^T`` instead of ``Q``.

    Returns
    -------
    out : float64 array, the shape of ``c``, C order
    info : int
        0 (``dormqr`` reports only illegal arguments).

    Notes
    -----
    ``c`` in C order is ``c^T`` (p x m) for LAPACK, and ``(Q c)^T = c^T Q^T``: the routine
    is called from the right with the transpose flag flipped, so ``c`` is copied once and
    never transposed.
    """
    m = qr.shape[0]
    k = tau.shape[0]
    a = np.asfortranarray(qr)
    out = c.copy()
    p = out.size // m if m > 0 else 0
    info = 0
    if k > 0 and p > 0:
        tr = _N if transpose else _T
        # the workspace the numpy solver gives (64 per column): below 130 columns LAPACK
        # then applies the reflectors one by one, 2-3 times faster than its blocked code
        # on these sizes (which the optimal size of a workspace query selects)
        lwork = 64 * p
        work = np.empty(lwork)
        info = _dormqr(_R, tr, p, m, k, a, m, tau, out, p, work, lwork)
    return out, info


@njit
def qr_pivoted(a, full=False):
    """QR with column pivoting, ``a[:, perm] = q @ r``, like
    ``scipy.linalg.qr(a, pivoting=True, mode="economic")`` (``dgeqp3`` + ``dorgqr``).

    Parameters
    ----------
    a : (m, n) float64 array
    full : bool
        ``q`` square (m x m) and ``r`` (m x n), as ``mode="full"``: the last
        ``m - rank`` columns of ``q`` then span the orthogonal complement of the range.

    Returns
    -------
    q : (m, k) float64 array, Fortran order; ``k = m`` if ``full`` else ``min(m, n)``
    r : (k, n) float64 array, upper triangular
    perm : (n,) int64 array, 0-based
    info : int
        0 (both routines report only illegal arguments).
    """
    m, n = a.shape
    k = min(m, n)
    qr, tau, perm, info = geqp3(a)
    cols = m if full else k
    r = np.zeros((cols, n))
    for i in range(min(cols, k)):
        for j in range(i, n):
            r[i, j] = qr[i, j]
    qbuf = np.zeros((cols, m))       # Fortran m x cols; the first k columns hold the reflectors
    for j in range(k):
        for i in range(m):
            qbuf[j, i] = qr[i, j]
    if cols > 0 and m > 0:
        if k == 0:
            for j in range(cols):
                qbuf[j, j] = 1.0
        else:
            work = np.empty(1)
            _dorgqr(m, cols, k, qbuf, m, tau, work, -1)
            lwork = max(int(work[0]), 1)
            work = np.empty(lwork)
            info2 = _dorgqr(m, cols, k, qbuf, m, tau, work, lwork)
            if info == 0:
                info = info2
    return qbuf.T, r, perm, info


@njit
def eigh(a):
    """Eigenvalues and eigenvectors of a symmetric matrix (``dsyevd``), like
    ``numpy.linalg.eigh`` (lower triangle read).

    Returns
    -------
    w : (n,) float64 array, ascending
    v : (n, n) float64 array, Fortran order; column ``v[:, i]`` belongs to ``w[i]``
    info : int
        0: done; ``k > 0``: the divide-and-conquer iteration failed.
    """
    n = a.shape[0]
    buf = a.copy()                    # LAPACK reads a^T = a; C lower = Fortran upper
    w = np.zeros(max(n, 1))
    info = 0
    if n > 0:
        work = np.empty(1)
        iwork = np.empty(1, np.int32)
        _dsyevd(_V, _U, n, buf, n, w, work, -1, iwork, -1)
        lwork = max(int(work[0]), 1)
        liwork = max(int(iwork[0]), 1)
        work = np.empty(lwork)
        iwork = np.empty(liwork, np.int32)
        info = _dsyevd(_V, _U, n, buf, n, w, work, lwork, iwork, liwork)
    return w[:n], buf.T, info


@njit
def svd(a):
    """Thin singular value decomposition ``a = u @ diag(s) @ vt`` (``dgesdd``), like
    ``numpy.linalg.svd(a, full_matrices=False)``.

    Returns
    -------
    u : (m, k) float64 array, C order; ``k = min(m, n)``
    s : (k,) float64 array, descending
    vt : (k, n) float64 array, C order
    info : int
        0: done; ``k > 0``: the bidiagonal iteration did not converge.

    Notes
    -----
    LAPACK factors the C-order copy as ``a^T = U' S V'^T``; ``V'^T`` written with leading
    dimension ``k`` reads, in C order, as ``u``, and ``U'`` as ``vt``: nothing transposed.
    """
    m, n = a.shape
    k = min(m, n)
    buf = a.copy()                    # Fortran n x m: a^T
    s = np.zeros(max(k, 1))
    u = np.zeros((m, k))              # LAPACK's vt of a^T: Fortran k x m
    vt = np.zeros((k, n))             # LAPACK's u of a^T: Fortran n x k
    info = 0
    if k > 0:
        work = np.empty(1)
        iwork = np.empty(8 * k, np.int32)
        _dgesdd(_S, n, m, buf, n, s, vt, n, u, k, work, -1, iwork)
        lwork = max(int(work[0]), 1)
        work = np.empty(lwork)
        info = _dgesdd(_S, n, m, buf, n, s, vt, n, u, k, work, lwork, iwork)
    return u, s[:k], vt, info


@njit
def lstsq_gelsy(a, b, rcond):
    """Minimum-norm least squares ``a x ~ b`` by complete orthogonal factorisation
    (``dgelsy``, as ``scipy.linalg.lapack.dgelsy``), one right-hand side.

    Returns ``x`` ((n,) float64), the effective rank and ``info``.
    """
    m, n = a.shape
    buf = np.empty((n, m))           # Fortran m x n
    buf[:, :] = a.T
    ldb = max(m, n, 1)
    rhs = np.zeros(ldb)
    rhs[:m] = b
    jpvt = np.zeros(max(n, 1), np.int32)
    rc = np.empty(1)
    rc[0] = rcond
    rank = np.zeros(1, np.int32)
    info = 0
    if m > 0 and n > 0:
        work = np.empty(1)
        _dgelsy(m, n, 1, buf, m, rhs, ldb, jpvt, rc, rank, work, -1)
        lwork = max(int(work[0]), 1)
        work = np.empty(lwork)
        info = _dgelsy(m, n, 1, buf, m, rhs, ldb, jpvt, rc, rank, work, lwork)
    return rhs[:n].copy(), int(rank[0]), info


# ---------------------------------------------------------------------- in-place wrappers
# For the Newton forms (solver/jit_newton_system.py): the calls the numpy forms make
# through scipy's f2py wrappers, on buffers in LAPACK's layout (a C-order ``(cols, ld)``
# array is the Fortran ``ld x cols`` matrix), with the same routines, triangles and
# workspace sizes; nothing is copied.
@njit
def potrf_upper(a):
    """``dpotrf`` upper, in place, on the square C-order ``a`` (LAPACK reads ``a^T``; for a
    symmetric ``a`` that is ``a``, as scipy's ``dpotrf(a.T, lower=0)``). Returns ``info``."""
    n = a.shape[0]
    if n == 0:
        return 0
    return _dpotrf(_U, n, a, n)


@njit
def geqp3_inplace(buf, m, n, jpvt, tau, lwork):
    """``dgeqp3`` of the Fortran ``m x n`` matrix held in the C-order ``buf`` (n, m), with
    the workspace size ``lwork`` given (``jpvt`` int32 (n,), zero on entry; ``tau``
    (min(m, n),)). Returns ``info``."""
    if min(m, n) == 0:
        for j in range(n):
            jpvt[j] = j + 1
        return 0
    work = np.empty(max(lwork, 3 * n + 1))
    return _dgeqp3(m, n, buf, m, jpvt, tau, work, max(lwork, 3 * n + 1))
