"""Compiling the numeric core: :func:`njit`, numba's ``@njit(cache=True)`` or plain Python.

The solver's compiled functions are written once, in Python syntax, and decorated with
:func:`njit`:

* when numba can be imported and ``NUMBA_DISABLE_JIT`` is not set, ``njit`` is
  ``numba.njit(cache=True)``: the first call compiles machine code for the argument types
  and writes it to a cache on disk; later processes load it from there (tens of
  milliseconds instead of seconds);
* otherwise (numba not installed, or ``NUMBA_DISABLE_JIT=1`` for debugging with pdb,
  coverage or prints) the functions stay plain Python and run as they read; the LAPACK
  routines of :mod:`solver.lapack` then go through scipy.

The first compile
-----------------
The first compile of the process (a real one, not a load from the cache) logs one line on
the logger ``solver.jit`` at WARNING level, so that it shows without any logging set up:
what is compiled, roughly how long it takes (the functions with no valid cache entry:
the whole core on a new machine or after an edit, a second or so for one new signature),
and where the result goes. Its end is logged at
INFO level with the time it took. ``logging.getLogger("solver.jit").setLevel(logging.ERROR)``
silences both.

Where the cache lives
---------------------
* ``NUMBA_CACHE_DIR`` set: ``$NUMBA_CACHE_DIR/hlsp-solver``. The directory does not depend on
  where the source is, so a CI machine that keeps ``NUMBA_CACHE_DIR`` between runs reuses
  the cache across fresh clones of the same source;
* otherwise, ``solver/__pycache__`` beside the source (an editable install or a clone,
  where ``__pycache__`` is git-ignored), or, where that is not writable (a read-only
  site-packages), ``$XDG_CACHE_HOME/hlsp/numba`` (``~/.cache/hlsp/numba``).

Cache entries are keyed by a hash of every file of the package that compiled code can
depend on (:func:`compiled_sources`: the modules that take ``njit`` from this one, this
one, and the package modules they import, transitively), not by the one file that defines the function
as numba's own locators do: a compiled function contains the code of the jitted functions
it calls and the values of the module constants it reads, so an edit in any of them must
recompile it (numba does not track those dependencies). The compiled core is one call per
solve (everything inlined), so such an edit recompiles all of it anyway; an edit of a
module outside that set (``core.py``, the numpy solver, ``sequential.py``) recompiles
nothing. Entries are also keyed
by numba's version, the Python version and the CPU (numba's own keys); two checkouts of
different sources sharing one ``NUMBA_CACHE_DIR`` overwrite each other's entries (correct,
but each recompiles). ``NUMBA_DEBUG_CACHE=1`` makes numba print every cache lookup, save and
load.

What the first compile costs
----------------------------
About half of it is numba typing and lowering the Python code, the other half LLVM. numba
links the code of every compiled callee into each caller's module and optimises and emits
that module again, so a function's compile includes its whole call tree, once for every
compiled function above it in the chain. A compiled wrapper around the solve, or around
the level's interior point, costs its whole tree once more: ``solve_packed_ipm`` calling
a ``_solve_packed`` that did the work cost 18 s on a 2-core machine. Functions of the
core's call chain with one caller, or with a short body, are therefore declared
``@njit(inline="always")`` (numba inlines their code into the caller before typing;
``solver.jit_ipm.retry_level``, ``solver.jit_polish.polish_level``), which took the first
compile from about 215 s to 168 s. Inlining more (``solve_level``, ``crossover_level``)
saved nothing: one huge function optimises more slowly. Each call site of an inlined
function types and compiles its body again.

This module only prepares compilation; it compiles nothing itself.
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import logging
import os
import re
import tempfile
import textwrap
import threading
import time
from pathlib import Path
from typing import Any, Callable, TypeVar

__all__ = ["njit", "JIT_ENABLED", "NUMBA_AVAILABLE", "cache_dir", "compiled_functions",
           "compiled_sources", "package_stamp"]

log = logging.getLogger(__name__)

_F = TypeVar("_F", bound=Callable[..., Any])

#: the folder of the package whose functions this module compiles (``solver/``)
PACKAGE_DIR = Path(__file__).resolve().parent
#: subfolder of ``NUMBA_CACHE_DIR`` holding this package's cache
CACHE_SUBDIR = "hlsp-solver"
#: seconds of compile per line of jitted code (docstrings not counted), for the one-line
#: message's estimate: the whole core (about 1900 lines with solver.lapack's wrappers)
#: compiles in 145-170 s on a 2-core machine (numba 0.68, 2026-12-17, fresh cache); the
#: wrappers alone (118 lines) in 12-14 s (examples/bench_jit_lapack.py)
SECONDS_PER_LINE = 0.085
#: fixed cost of numba's first compile in a process (its own initialisation), seconds
FIRST_COMPILE_OVERHEAD_S = 1.0


try:  # numba is optional: without it the core runs as plain Python
    import numba as _numba
except ImportError:  # pragma: no cover - depends on the environment
    _numba = None

#: numba can be imported
NUMBA_AVAILABLE: bool = _numba is not None
#: functions decorated with :func:`njit` are compiled (numba present, ``NUMBA_DISABLE_JIT`` unset)
JIT_ENABLED: bool = NUMBA_AVAILABLE and not bool(_numba.config.DISABLE_JIT)

_registry: list[tuple[Any, Callable]] = []   # (dispatcher, function) of every njit function


# ---------------------------------------------------------------------- cache location
def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
        return True
    except OSError:
        return False


def _user_cache() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hlsp" / "numba"


def cache_dir() -> Path:
    """The folder holding the compiled functions of the ``solver`` package (see the module
    docstring)."""
    env = os.environ.get("NUMBA_CACHE_DIR", "").strip()
    if env:
        return Path(env).expanduser().resolve() / CACHE_SUBDIR
    in_tree = PACKAGE_DIR / "__pycache__"
    if _writable(in_tree):
        return in_tree
    return _user_cache()


_stamp_lock = threading.Lock()
_stamp_memo: dict[tuple, str] = {}
#: a module that takes ``njit`` from this one (it defines compiled functions)
_JIT_IMPORT = re.compile(r"^\s*from\s+(?:\.|solver\.)jit\s+import\s+[^\n]*\bnjit\b"
                         r"|^\s*import\s+solver\.jit", re.MULTILINE)
_RELATIVE_IMPORT = re.compile(r"^\s*from\s+\.(\w*)\s+import\s+\(?([\w\s,]*)", re.MULTILINE)


def compiled_sources() -> list[Path]:
    """The package's files that compiled code can depend on, sorted.

    The modules that import ``njit`` from :mod:`solver.jit` (they define compiled
    functions), this module, and every package module they import, transitively (``from
    .x import ...``, ``from . import x``): compiled code freezes the constants it reads
    from them. A module that only calls compiled code (``solver.core``, the numpy solver)
    is not among them: editing it does not recompile the core.
    """
    files = {f.stem: f for f in PACKAGE_DIR.glob("*.py")}
    texts = {name: f.read_text(encoding="utf-8", errors="replace") for name, f in files.items()}
    todo = [name for name, text in texts.items() if _JIT_IMPORT.search(text)] + ["jit"]
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen or name not in files:
            continue
        seen.add(name)
        for module, names in _RELATIVE_IMPORT.findall(texts[name]):
            todo.extend([module] if module else
                        [n.strip() for n in names.replace("\n", ",").split(",") if n.strip()])
    return sorted(files[name] for name in seen)


def package_stamp() -> str:
    """SHA-256 over the names and contents of :func:`compiled_sources`.

    Recomputed only when a file of the package changed size or modification time.
    """
    files = sorted(PACKAGE_DIR.glob("*.py"))
    key = tuple((f.name, f.stat().st_mtime_ns, f.stat().st_size) for f in files)
    with _stamp_lock:
        stamp = _stamp_memo.get(key)
        if stamp is None:
            digest = hashlib.sha256()
            for f in compiled_sources():
                digest.update(f.name.encode())
                digest.update(b"\0")
                digest.update(f.read_bytes())
                digest.update(b"\0")
            stamp = digest.hexdigest()
            _stamp_memo.clear()
            _stamp_memo[key] = stamp
    return stamp


def _install_locator() -> bool:
    """Put :class:`_PackageLocator` first in numba's list of cache locators.

    Returns whether it was installed (numba's internal layout may change: if it does, the
    functions are still cached, by numba's own per-file rule).
    """
    try:
        from numba.core import caching
    except ImportError:  # pragma: no cover
        return False
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    base = getattr(caching, "_CacheLocator", None)
    classes = getattr(impl, "_locator_classes", None)
    if impl is None or base is None or not isinstance(classes, list):  # pragma: no cover
        log.debug("numba's cache locators not found; using numba's per-file cache keys")
        return False

    class _PackageLocator(base):
        """Cache locator for the functions defined in ``solver/`` (see :func:`cache_dir`)."""

        def __init__(self, py_func, py_file):
            self._lineno = py_func.__code__.co_firstlineno
            self._py_file = py_file   # numba's CacheImpl.check_cachable warns with it
            self._path = str(cache_dir())

        def ensure_cache_path(self):
            os.makedirs(self._path, exist_ok=True)
            tempfile.TemporaryFile(dir=self._path).close()

        def get_cache_path(self):
            return self._path

        def get_source_stamp(self):
            return package_stamp()

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            try:
                inside = Path(py_file).resolve().parent == PACKAGE_DIR
            except (OSError, ValueError):
                return None
            if not inside:
                return None
            self = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError:
                return None  # numba's own locators try next
            return self

    if not any(getattr(c, "__name__", "") == "_PackageLocator" for c in classes):
        classes.insert(0, _PackageLocator)
    return True


# ---------------------------------------------------------------------- first-compile message
def code_lines(func: Callable) -> int:
    """Lines of ``func``'s body, its docstring left out (0 if the source is unavailable)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(func)))
    except (OSError, TypeError, SyntaxError):
        return 0
    body = tree.body[0].body if tree.body and hasattr(tree.body[0], "body") else []
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None),
                                                             ast.Constant):
        body = body[1:]
    return sum(stmt.end_lineno - stmt.lineno + 1 for stmt in body)


def _needs_compile(dispatcher: Any) -> bool:
    """Whether ``dispatcher`` has neither a loaded overload nor a valid cache entry (an
    index that a stale source left counts as none; a function always inlined compiles
    with its callers and is not counted)."""
    if dispatcher.overloads or dispatcher.targetoptions.get("inline") == "always":
        return False
    try:   # numba's cache index: empty when missing, stale or of another numba
        return not dispatcher._cache._cache_file._load_index()
    except Exception:  # noqa: BLE001 - numba's internals moved: count the function
        return True


def _estimate_seconds() -> float:
    """The compile time of every registered function neither loaded nor in the cache
    (a process whose cache lacks one signature of one function compiles that one, in a
    second or so, not the whole core)."""
    lines = sum(code_lines(f) for disp, f in _registry if _needs_compile(disp))
    return FIRST_COMPILE_OVERHEAD_S + SECONDS_PER_LINE * lines


def _ours(dispatcher: Any) -> bool:
    func = getattr(dispatcher, "py_func", None)
    module = getattr(func, "__module__", "") or ""
    return module == __package__ or module.startswith(f"{__package__}.")


class _FirstCompileLog:
    """Logs the first real compile of the process and its duration.

    Fed by numba's ``numba:compile`` event, which fires on cache misses only (a load from
    the cache is silent); nested compiles (a callee compiled while its caller is typed)
    count as one.
    """

    def __init__(self) -> None:
        self.depth = 0
        self.t0 = 0.0
        self.announced = False
        self.first_name = ""

    def start(self, dispatcher: Any) -> None:
        if self.depth == 0:
            if not _ours(dispatcher):
                return
            self.t0 = time.perf_counter()
            self.first_name = dispatcher.py_func.__qualname__
            if not self.announced:
                self.announced = True
                log.warning("solver: compiling the numeric core to machine code with numba, "
                            "once per machine and source version (roughly %.0f s; cached in %s)",
                            _estimate_seconds(), cache_dir())
        self.depth += 1

    def end(self) -> None:
        if self.depth == 0:
            return
        self.depth -= 1
        if self.depth == 0:
            log.info("solver: numba compiled %s and what it calls in %.1f s",
                     self.first_name, time.perf_counter() - self.t0)


_first_compile = _FirstCompileLog()


def _install_listener() -> None:
    from numba.core import event

    class Listener(event.Listener):
        def on_start(self, ev):
            _first_compile.start((ev.data or {}).get("dispatcher"))

        def on_end(self, ev):
            _first_compile.end()

    event.register("numba:compile", Listener())


if JIT_ENABLED:
    _install_locator()
    _install_listener()


# ---------------------------------------------------------------------- the decorator
def njit(func: _F | None = None, **options: Any) -> Any:
    """``numba.njit(cache=True, **options)`` when compiling is enabled, else ``func`` itself.

    Use as ``@njit`` or ``@njit(fastmath=False, ...)``. ``cache`` defaults to True; other
    keywords go to numba unchanged (and are ignored without it).

    Parameters
    ----------
    func : callable, optional
        The function to compile.
    **options
        numba's options (``cache``, ``nogil``, ``boundscheck``, ...).

    Returns
    -------
    numba dispatcher or callable
        The dispatcher (callable from Python and from other jitted functions), or the
        plain function when :data:`JIT_ENABLED` is false.
    """
    def decorate(f: _F) -> Any:
        if not JIT_ENABLED:
            return f
        opts = {"cache": True, **options}
        dispatcher = _numba.njit(**opts)(f)
        _unliteral_calls(dispatcher)
        _registry.append((dispatcher, f))
        return dispatcher

    if func is not None and callable(func):
        return decorate(func)
    return decorate


def _unliteral_calls(dispatcher: Any) -> None:
    """Compile calls from other compiled functions for the arguments' plain types.

    numba types a constant argument of a call between compiled functions as a literal
    (``Literal[int](0)``, ``Literal[bool](True)``) and compiles the callee once more for
    it, with all it calls: ``f(x, 0)`` and ``f(x, m)`` are two compiles of ``f``. The
    callee is compiled for ``int64`` / ``bool`` instead (the call converts the constant).
    """
    from numba.core import types as _types
    get = getattr(dispatcher, "get_call_template", None)
    if get is None:  # pragma: no cover - another numba: its own (slower) compile
        return

    def get_call_template(args, kws):
        return get(tuple(_types.unliteral(a) for a in args),
                   {k: _types.unliteral(v) for k, v in kws.items()})

    dispatcher.get_call_template = get_call_template


def compiled_functions() -> list[Any]:
    """The dispatchers made by :func:`njit` so far (empty without compiling)."""
    return [d for d, _ in _registry]

