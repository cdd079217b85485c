"""The matrix-vector product of the compiled core, without numba's wrappers around it.

``A @ x`` in numba code goes through three compiled layers (``np.dot(a, b)`` ->
``np.dot(a, b, out)`` -> the BLAS call), each taking its arrays' references again: on a
Panda tick (n = 7, five levels) the products made 15 % of the compiled call's reference
count operations, which were 40 % of its time. :func:`mv` and :func:`mv_into` make the
same BLAS call (numba's own ``numba_xxgemv`` helper, so scipy's ``dgemv`` with the same
arguments: the same result to the bit) from one compiled function.

Without compiling (see :mod:`solver.jit`) they are ``numpy.dot``.
"""

from __future__ import annotations

import numpy as np

from .jit import JIT_ENABLED, njit

__all__ = ["mv", "mv_into"]

if JIT_ENABLED:
    from numba import types as _types
    from numba.core import cgutils as _cgutils
    from numba.core.errors import TypingError as _TypingError
    from numba.extending import intrinsic as _intrinsic
    from numba.np.linalg import call_xxgemv as _call_xxgemv
    from numba.np.linalg import ensure_blas as _ensure_blas

    @_intrinsic
    def _gemv(typingctx, a, x, out):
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
else:
    def _gemv(a, x, out):
        np.dot(a, x, out=out)


@njit(inline="always")
def mv_into(a, x, out):
    """``out[:] = a @ x`` (``a`` C or Fortran order, ``x`` and ``out`` contiguous; shapes
    are not checked)."""
    _gemv(a, x, out)


@njit(inline="always")   # a product's arrays not taken once more
def mv(a, x):
    """``a @ x`` as a new array (see :func:`mv_into`)."""
    out = np.empty(a.shape[0])
    _gemv(a, x, out)
    return out
