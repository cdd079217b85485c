"""One BLAS thread for real-time use.

At the sizes of robot control problems (tens of variables, hundreds of rows) a
multi-threaded BLAS gains nothing and, on a loaded machine, stalls for
milliseconds per product. Use one thread around solves::

    from solver import single_blas_thread
    with single_blas_thread():
        res = solve(levels)

or set ``OPENBLAS_NUM_THREADS=1`` (``OMP_NUM_THREADS=1``, ``MKL_NUM_THREADS=1``)
before numpy is imported.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

from threadpoolctl import threadpool_limits

__all__ = ["single_blas_thread"]


@contextmanager
def single_blas_thread() -> Iterator[None]:
    """Limit the BLAS/LAPACK libraries loaded by numpy and scipy to one thread."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield
