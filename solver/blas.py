"""The matrix-vector product of the compiled core, without numba's wrappers around it.

``A @ x`` in numba code goes through three compiled layers (``np.dot(a, b)`` ->
``np.dot(a, b, out)`` -> the BLAS call), each taking its arrays' references again: on a
Panda tick (n = 7, five levels) the products made 15 % of the compiled call's reference
count operations, which were 40 % of its time. :func:`mv` makes the
same BLAS call (numba's own ``numba_xxgemv`` helper, so scipy's ``dgemv`` with the same
arguments: the same result to the bit) from one compiled function.

:func:`gram` is ``B^T B`` by ``dsyrk`` (one triangle, then mirrored: half the flops of the
general product numba's ``B.T @ B`` makes, and the routine numpy's ``matmul`` picks for
it): the normal form's Gram matrix of every Newton step, a third of a cold solve's time at
n = 74. ``dsyrk`` comes from ``scipy.linalg.cython_blas`` under a symbol name, as the
LAPACK routines of :mod:`solver.lapack` (cache-safe).

Without compiling (see :mod:`solver.jit`) they are ``numpy.dot`` and ``B.T @ B``.
"""

from __future__ import annotations

import numpy as np

from .jit import JIT_ENABLED, njit

__all__ = ["gram", "mv"]

_DSYRK = "hlsp_blas_dsyrk"

if JIT_ENABLED:
    from numba import types as _types
    from numba.core import cgutils as _cgutils
    from numba.core.errors import TypingError as _TypingError
    from numba.extending import intrinsic as _intrinsic
    try:   # numba's own helpers (internal API): if a numba release moves them, np.dot below
        from numba.np.linalg import call_xxgemv as _call_xxgemv
        from numba.np.linalg import ensure_blas as _ensure_blas
    except ImportError:  # pragma: no cover - numba 0.68 has them
        _call_xxgemv = None
    import llvmlite.binding as _llvm
    from llvmlite import ir as _ir
    from numba.extending import get_cython_function_address as _address

    _llvm.add_symbol(_DSYRK, _address("scipy.linalg.cython_blas", "dsyrk"))

    def _gemv_intrinsic(typingctx, a, x, out):
        """``out = a @ x`` as numba's ``np.dot(a, x, out)`` computes it (matrix * vector)."""
        for name, ty, ndim, layouts in (("a", a, 2, "CF"), ("x", x, 1, "C"), ("out", out, 1, "C")):
            if not (isinstance(ty, _types.Array) and ty.dtype == _types.float64
                    and ty.ndim == ndim and ty.layout in layouts):
                raise _TypingError(f"solver.blas.mv: {name} must be a {ndim}-d float64 array "
                                   f"of layout {' or '.join(layouts)}, not {ty}")

        def codegen(context, builder, sig, args):
            _ensure_blas()
            aty, xty, oty = sig.args
            am = context.make_array(aty)(context, builder, args[0])
            xm = context.make_array(xty)(context, builder, args[1])
            om = context.make_array(oty)(context, builder, args[2])
            m_shapes = _cgutils.unpack_tuple(builder, am.shape)
            v_shape = _cgutils.unpack_tuple(builder, xm.shape)[0]
            zero = context.get_constant(_types.intp, 0)
            empty = builder.or_(builder.icmp_signed("==", v_shape, zero),
                                builder.icmp_signed("==", m_shapes[0], zero))
            with builder.if_else(empty, likely=False) as (is_empty, nonempty):
                with is_empty:
                    _cgutils.memset(builder, om.data, builder.mul(om.itemsize, om.nitems), 0)
                with nonempty:
                    _call_xxgemv(context, builder, aty.layout == "C", aty, m_shapes, am.data,
                                 xm.data, om.data)
            return context.get_dummy_value()

        return _types.void(a, x, out), codegen

    if _call_xxgemv is not None:
        _gemv = _intrinsic(_gemv_intrinsic)
    else:  # pragma: no cover - see the import
        @njit
        def _gemv(a, x, out):
            np.dot(a, x, out)

    @_intrinsic
    def _syrk(typingctx, b, c):
        """The lower triangle (C order) of ``c = b^T b``: ``dsyrk('U', 'N')`` on the
        Fortran views (``b^T``, ``c^T``) of the C-order ``b`` (k, n) and ``c`` (n, n)."""
        for name, ty in (("b", b), ("c", c)):
            if not (isinstance(ty, _types.Array) and ty.dtype == _types.float64
                    and ty.ndim == 2 and ty.layout == "C"):
                raise _TypingError(f"solver.blas.gram: {name} must be a C-order 2-d "
                                   f"float64 array, not {ty}")

        def codegen(context, builder, sig, args):
            i8, i32, f64 = _ir.IntType(8), _ir.IntType(32), _ir.DoubleType()
            p8, p32, pf = i8.as_pointer(), i32.as_pointer(), f64.as_pointer()
            fnty = _ir.FunctionType(_ir.VoidType(), [p8, p8, p32, p32, pf, pf, p32, pf, pf, p32])
            fn = _cgutils.get_or_insert_function(builder.module, fnty, _DSYRK)
            bm = context.make_array(sig.args[0])(context, builder, args[0])
            cm = context.make_array(sig.args[1])(context, builder, args[1])
            k, n = _cgutils.unpack_tuple(builder, bm.shape)
            n32 = builder.trunc(n, i32)
            k32 = builder.trunc(k, i32)

            def slot(ty, value):
                return _cgutils.alloca_once_value(builder, _ir.Constant(ty, value))
            builder.call(fn, [slot(i8, ord("U")), slot(i8, ord("N")),
                              _cgutils.alloca_once_value(builder, n32),
                              _cgutils.alloca_once_value(builder, k32), slot(f64, 1.0),
                              builder.bitcast(bm.data, pf),
                              _cgutils.alloca_once_value(builder, n32), slot(f64, 0.0),
                              builder.bitcast(cm.data, pf),
                              _cgutils.alloca_once_value(builder, n32)])
            return context.get_dummy_value()

        return _types.void(b, c), codegen
else:
    def _gemv(a, x, out):
        np.dot(a, x, out=out)

    def _syrk(b, c):
        c[:, :] = b.T @ b


@njit(inline="always")   # a product's arrays not taken once more
def mv(a, x):
    """``a @ x`` as a new array (``a`` C or Fortran order, ``x`` contiguous; shapes are not
    checked)."""
    out = np.empty(a.shape[0])
    _gemv(a, x, out)
    return out


@njit
def gram(b):
    """``b^T b`` of a C-order ``b`` (k, n) with k, n > 0, symmetric to the bit (``dsyrk``, see
    the module)."""
    n = b.shape[1]
    c = np.empty((n, n))
    _syrk(b, c)
    for i in range(n):
        for j in range(i + 1, n):
            c[i, j] = c[j, i]
    return c
