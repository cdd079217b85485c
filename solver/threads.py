"""BLAS threads: one thread while the library solves, the user's own setting outside.

At the sizes of robot control problems (tens of variables, hundreds of rows) a
multi-threaded BLAS gains nothing and, on a loaded machine, stalls for
milliseconds per product (on a loaded 2-core machine, 38-variable HLSPs took
1.6-1.8 times as long with two OpenBLAS threads as with one, and tick times
had longer tails). The library's entry points therefore limit the
BLAS libraries loaded by numpy and scipy (they are separate libraries, each with
its own thread pool) to one thread while they run and restore the previous
thread counts when they return:

* :func:`solver.solve`,
* :func:`solver.sequential.solve_sequential` and
  :meth:`solver.sequential.Controller.step`,
* and through them ``prob.solve`` and ``ctrl.step`` of :mod:`hlsp_model`.

Only the outermost of nested calls (a solve inside a controller step) touches
the thread pools, so the limit costs a few microseconds per call (about 5 us:
read, limit and restore the thread count of numpy's and scipy's OpenBLAS, six
ctypes calls; a nested call, under 1 us), and numpy work outside the
library's calls keeps the user's threading. The loaded BLAS libraries are found
once, at the first call (with :mod:`threadpoolctl`).

The way out
-----------
* the environment variable ``HLSP_BLAS_THREADS``, read at the first call:
  unset or empty: one thread (the default); a positive integer ``n``: at most
  ``n`` threads; ``0`` or ``keep``: leave the threading alone;
* :func:`set_blas_threads` at run time (``set_blas_threads(None)``: leave the
  threading alone; ``set_blas_threads(1)``: the default), which overrides the
  environment variable and finds the loaded BLAS libraries again;
* :func:`blas_thread_limit`: the same limit around a block of your own (a
  whole control loop, so that it is applied once);
* :func:`single_blas_thread`: exactly one thread around a block, whatever the
  setting.

Notes
-----
OpenBLAS built with pthreads (the numpy and scipy wheels) has one thread pool per
library and process: while any Python thread is inside the library, numpy work of
other Python threads runs with the limit too. The limit is applied when the
first thread enters and lifted when the last one leaves.
"""

from __future__ import annotations

import functools
import itertools
import logging
import os
import threading
from contextlib import contextmanager
from typing import Any, Callable, Iterator, TypeVar

__all__ = ["single_blas_thread", "blas_thread_limit", "set_blas_threads", "get_blas_threads",
           "limit_blas_threads", "ENV_VAR"]

log = logging.getLogger(__name__)

#: the environment variable holding the thread limit (see the module docstring)
ENV_VAR = "HLSP_BLAS_THREADS"
_KEEP_WORDS = ("0", "keep")

_F = TypeVar("_F", bound=Callable[..., Any])
_Getter = Callable[[], Any]
_Setter = Callable[[int], Any]

_UNSET = object()
_setting: Any = _UNSET      # int >= 1, None (leave alone) or _UNSET (not read yet)
_pools: tuple[tuple[_Getter, _Setter], ...] | None = None
_lock = threading.Lock()
_active = 0                 # library calls running (nested ones and other threads included)
_saved: list[tuple[_Setter, int]] = []


def _parse(value: str | None) -> int | None:
    """The limit written in ``HLSP_BLAS_THREADS`` (None: leave the threading alone)."""
    if value is None or not value.strip():
        return 1
    text = value.strip().lower()
    if text in _KEEP_WORDS:
        return None
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 1:
        raise ValueError(f"{ENV_VAR} must be a positive integer (the most BLAS threads inside "
                         f"the library), 0 or 'keep' (leave the threading alone); got {value!r}")
    return n


def _raw_openblas(lib: Any) -> tuple[_Getter, _Setter] | None:
    """ctypes functions ``openblas_get/set_num_threads`` of a pthreads OpenBLAS, or None."""
    if getattr(lib, "internal_api", None) != "openblas" or \
            getattr(lib, "threading_layer", None) != "pthreads":
        return None
    dynlib = getattr(lib, "dynlib", None)
    if dynlib is None:
        return None
    for prefix, suffix in itertools.product(("", "scipy_"), ("", "64_", "_64")):
        try:
            get = dynlib[f"{prefix}openblas_get_num_threads{suffix}"]
            put = dynlib[f"{prefix}openblas_set_num_threads{suffix}"]
        except AttributeError:
            continue
        return get, put
    return None


def _discover() -> tuple[tuple[_Getter, _Setter], ...]:
    """Getters and setters of the thread counts of every loaded BLAS library."""
    import scipy.linalg  # noqa: F401  scipy's own OpenBLAS, separate from numpy's
    from threadpoolctl import ThreadpoolController

    pools = []
    for lib in ThreadpoolController().select(user_api="blas").lib_controllers:
        # OpenBLAS with pthreads: call it directly (recent threadpoolctl ignores its
        # setter while another Python thread controls OpenBLAS, and costs 3x more);
        # anything else (MKL, BLIS, FlexiBLAS, OpenMP OpenBLAS): threadpoolctl's
        pools.append(_raw_openblas(lib) or (lib.get_num_threads, lib.set_num_threads))
        log.debug("BLAS thread limit covers %s (%s)", getattr(lib, "filepath", "?"),
                  getattr(lib, "internal_api", "?"))
    return tuple(pools)


def _current_setting() -> int | None:
    global _setting
    if _setting is _UNSET:
        _setting = _parse(os.environ.get(ENV_VAR))
    return _setting


def set_blas_threads(n: int | None) -> None:
    """Set how many BLAS threads the library's calls may use.

    Parameters
    ----------
    n : int or None
        At most ``n`` threads (``1``, the default, is the fastest at control
        sizes); ``None`` leaves the threading alone. Overrides the environment
        variable ``HLSP_BLAS_THREADS``.

    Notes
    -----
    Also finds the loaded BLAS libraries again (about a millisecond), for a
    library loaded after the first solve. Calls already running keep the limit
    they started with.
    """
    global _setting, _pools
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"set_blas_threads needs a positive integer or None, got {n!r}")
    pools = _discover()
    with _lock:
        _setting = n
        _pools = pools


def get_blas_threads() -> int | None:
    """The most BLAS threads the library's calls use (None: the threading is left alone).

    Returns
    -------
    int or None
        The value of :func:`set_blas_threads`, else of ``HLSP_BLAS_THREADS``
        (unset: 1).

    Raises
    ------
    ValueError
        If ``HLSP_BLAS_THREADS`` holds neither a positive integer, nor ``0`` or ``keep``.
    """
    return _current_setting()


def _enter() -> None:
    """Start of a library call: apply the limit when the first one starts."""
    global _active, _saved, _pools
    limit = _setting if _setting is not _UNSET else _current_setting()  # may raise: no state yet
    if limit is not None and _pools is None:
        pools = _discover()
        with _lock:
            if _pools is None:
                _pools = pools
    _lock.acquire()
    try:
        _active += 1
        if _active == 1 and limit is not None:
            saved = []
            for get, put in _pools or ():
                n = get()
                if n is not None and n > limit:
                    put(limit)
                    saved.append((put, n))
            _saved = saved
    finally:
        _lock.release()


def _exit(*exc: object) -> None:
    """End of a library call: restore the thread counts when the last one ends."""
    global _active, _saved
    _lock.acquire()
    try:
        _active -= 1
        if _active == 0 and _saved:
            for put, n in _saved:
                put(n)
            _saved = []
    finally:
        _lock.release()


class _BlasThreadLimit:
    """Context manager form of the library's limit (re-entrant, shared)."""

    __slots__ = ()
    __enter__ = staticmethod(_enter)
    __exit__ = staticmethod(_exit)


_LIMIT = _BlasThreadLimit()


def blas_thread_limit() -> _BlasThreadLimit:
    """The library's BLAS thread limit as a context manager, for a block of your own.

    Inside, BLAS uses at most :func:`get_blas_threads` threads (default 1), as
    inside :func:`solver.solve`; the previous thread counts come back at the end.
    Wrapping a whole control loop applies the limit once instead of once per tick
    (the solves inside then skip it); numpy work inside the block is limited too.

    Returns
    -------
    context manager
        Re-entrant; nested uses and the library's calls inside cost well under a
        microsecond.

    Examples
    --------
    >>> from solver import blas_thread_limit
    >>> with blas_thread_limit():
    ...     for tick in range(1000):
    ...         u = ctrl.step(u, params)        # doctest: +SKIP
    """
    return _LIMIT


def limit_blas_threads(func: _F) -> _F:
    """Decorator: run ``func`` under :func:`blas_thread_limit` (used by the library's entry points).

    Parameters
    ----------
    func : callable

    Returns
    -------
    callable
        ``func`` with the same signature and docstring.
    """
    @functools.wraps(func)
    def limited(*args: Any, **kwargs: Any) -> Any:
        _enter()
        try:
            return func(*args, **kwargs)
        finally:
            _exit()

    return limited  # type: ignore[return-value]


@contextmanager
def single_blas_thread() -> Iterator[None]:
    """Exactly one BLAS thread for numpy's and scipy's BLAS libraries inside the block.

    Unlike :func:`blas_thread_limit`, this ignores :func:`set_blas_threads` and
    ``HLSP_BLAS_THREADS``; the previous thread counts come back at the end.
    """
    global _pools
    pools = _pools
    if pools is None:
        pools = _pools = _discover()
    saved = [(put, get()) for get, put in pools]
    for put, _ in saved:
        put(1)
    try:
        yield
    finally:
        for put, n in saved:
            if n is not None:
                put(n)
