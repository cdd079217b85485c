"""Where the compiled core spends its time: a sampling profile with the compiled functions named.

``perf`` samples numba's machine code as anonymous ``[JIT]`` addresses. This script names
them: it keeps the object code numba loads from its cache (or compiles), reads its symbol
table with ``nm`` and writes ``/tmp/perf-<pid>.map``, the file ``perf report`` reads for
JIT code; numba's reference counting (``NRT_incref`` / ``NRT_decref``, compiled at start-up)
is named too. It then solves the case set over and over for ``--seconds``, under
``perf record`` when ``perf`` is installed (Debian: linux-perf), and prints the functions
that took the most samples: compiled functions by their module and name, LAPACK/BLAS
routines, the interpreter and ``malloc``.

    python examples/profile_core.py [--cases 'c_mixnp_n20_*'] [--warm] [--seconds 10]
        [--top 30] [--json out/profile_core.json] [--no-perf] [--refcounts N]

``--warm``: every solve warm-started from the previous solve of its case (the refinement's
active-set rounds, as in a control loop); else cold solves. ``--no-perf``: run the
workload and write the map only (no profile), e.g. to profile with other tools.

``--refcounts N``: instead of sampling, count exactly what numba's reference counting and
allocation cost (issue 11, seventh session: on a Panda tick's compiled call they were 41 %
and 18 % of the samples): ``gdb`` attaches to a child that solves each case ``N`` times,
stops at every ``NRT_incref`` / ``NRT_decref`` (and ``NRT_MemInfo_alloc_aligned``), notes
the compiled function it was called from and continues; prints the counts per solve by
function. Needs Debian's gdb and permission to attach (ptrace); slow (tens of seconds).
The case set is ``tests/data`` (copied from the project's cases).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from common import json_path, parser, write_json  # noqa: E402

DATA = HERE.parent / "tests" / "data"

#: object code of every library numba loaded or compiled in this process, by library
_OBJECTS: dict = {}


def keep_object_code() -> None:
    """Make numba's code libraries keep their object code (for the symbol table)."""
    from numba.core import codegen

    set_object = codegen.CodeLibrary._set_compiled_object

    def set_and_keep(self, value):
        set_object(self, value)
        _OBJECTS[id(self)] = (self, value)
    codegen.CodeLibrary._set_compiled_object = set_and_keep
    hook = codegen.CPUCodeLibrary._object_compiled_hook.__func__

    def hook_and_keep(cls, ll_module, buf):
        hook(cls, ll_module, buf)
        lib = getattr(ll_module, "_CPUCodeLibrary__library", None)
        if lib is not None:
            _OBJECTS[id(lib)] = (lib, buf)
    codegen.CPUCodeLibrary._object_compiled_hook = classmethod(hook_and_keep)


def short_name(symbol: str) -> str:
    """``solver.jit_polish._polish_rounds`` from numba's mangled name (else the symbol)."""
    if not symbol.startswith("_ZN"):
        return symbol
    rest, names = symbol[3:], []
    while rest[:1].isdigit():
        m = re.match(r"\d+", rest)
        k, s = int(m.group()), m.end()
        names.append(rest[s: s + k])
        rest = rest[s + k:]
    return ".".join(names) or symbol


def write_perf_map() -> int:
    """Write ``/tmp/perf-<pid>.map`` for the compiled code kept so far; returns the count
    of named functions."""
    from numba.core.runtime import nrt

    lines = []
    nm = shutil.which("nm")
    for lib, obj in list(_OBJECTS.values()):
        if nm is None:
            break
        with tempfile.NamedTemporaryFile(suffix=".o") as fh:
            fh.write(obj)
            fh.flush()
            out = subprocess.run([nm, "-S", "--defined-only", fh.name], capture_output=True,
                                 text=True).stdout
        syms = []
        for line in out.splitlines():
            p = line.split()
            if len(p) == 4 and p[2] in "tTW":
                syms.append((int(p[0], 16), int(p[1], 16), p[3]))
        base = None
        for off, _, name in syms:   # one symbol the loader resolves gives the section's base
            if base is None and name.startswith("_ZN"):
                try:
                    addr = lib.get_pointer_to_function(name)
                except Exception:  # noqa: BLE001 - not every symbol is exported
                    addr = 0
                if addr:
                    base = addr - off
        if base is not None:
            lines += [f"{base + off:x} {size:x} {short_name(name)}\n" for off, size, name in syms]
    funcs = [(name, nrt.rtsys.library.get_pointer_to_function(name))
             for name in ("nrt_atomic_add", "nrt_atomic_sub", "nrt_atomic_cas",
                              "NRT_MemInfo_data_fast", "NRT_incref", "NRT_decref")]
    funcs = sorted((a, n) for n, a in funcs if a)
    for i, (addr, name) in enumerate(funcs):  # sizes: up to the next one (16 bytes each)
        end = funcs[i + 1][0] if i + 1 < len(funcs) else addr + 16
        lines.append(f"{addr:x} {max(end - addr, 1):x} numba.{name}\n")
    with open(f"/tmp/perf-{os.getpid()}.map", "w") as fh:
        fh.writelines(lines)
    return len(lines)


def workload(pattern: str, warm: bool, seconds: float) -> dict:
    """Solve the cases matching ``pattern`` for ``seconds``; returns counts and times."""
    from solver import solve
    from solver.io import read_case

    cases = [read_case(p) for p in sorted(DATA.glob(f"{pattern}.hlsp.txt"))]
    if not cases:
        raise SystemExit(f"no case matches {pattern!r} in {DATA}")
    starts = [None] * len(cases)
    for i, c in enumerate(cases):  # compile or load, and the warm starts
        starts[i] = solve(c.levels, n=c.n).warm_start
    named = write_perf_map()
    ctl = os.environ.get("PROFILE_CORE_CTL")
    if ctl:  # under perf record started disabled: sample the loop only
        with open(ctl, "w") as fh:
            fh.write("enable\n")
        with open(os.environ["PROFILE_CORE_ACK"]) as fh:
            fh.readline()
    t0, solves = time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        for i, c in enumerate(cases):
            res = solve(c.levels, n=c.n, warm_start=starts[i] if warm else None)
            if warm:
                starts[i] = res.warm_start
            solves += 1
    wall = time.perf_counter() - t0
    return {"cases": len(cases), "solves": solves, "ms_per_solve": 1e3 * wall / solves,
            "named_functions": named}


#: gdb's side of --refcounts: a breakpoint per address that records its caller and goes on
_GDB_SCRIPT = """
import collections, gdb, os
counts = collections.Counter()
class Count(gdb.Breakpoint):
    def __init__(self, where, tag):
        super().__init__(where, internal=True)
        self.tag = tag
    def stop(self):
        counts[(self.tag, int(gdb.parse_and_eval("*(unsigned long *)$rsp")))] += 1
        return False
for tag, where in enumerate(os.environ["PROFILE_CORE_BREAK"].split(",")):
    Count(where, tag)
open(os.environ["PROFILE_CORE_GO"], "w").close()
gdb.execute("continue")
with open(os.environ["PROFILE_CORE_COUNTS"], "w") as fh:
    for (tag, ra), c in counts.items():
        fh.write(f"{tag} {ra:x} {c}\\n")
"""

_COUNTED = ("reference increments", "reference decrements", "allocations")


def count_by_function(lines, symbols) -> dict:
    """``{kind: {function: count}}`` from gdb's ``tag return-address count`` lines and the
    perf map's ``(start, size, name)`` entries (callers outside them: ``other``)."""
    import bisect
    symbols = sorted(symbols)
    starts = [a for a, _, _ in symbols]
    out: dict = {kind: defaultdict(int) for kind in _COUNTED}
    for line in lines:
        tag, ra, c = line.split()
        ra = int(ra, 16)
        i = bisect.bisect_right(starts, ra) - 1
        name = symbols[i][2] if i >= 0 and ra < starts[i] + symbols[i][1] else "other"
        out[_COUNTED[int(tag)]][name] += int(c)
    return out


def refcount_child(pattern: str, warm: bool, solves: int) -> None:
    """The child of --refcounts: prepare, tell the parent its pid, wait, solve, say done."""
    from solver import solve
    from solver.io import read_case

    cases = [read_case(p) for p in sorted(DATA.glob(f"{pattern}.hlsp.txt"))]
    starts = [solve(c.levels, n=c.n).warm_start for c in cases]   # compile or load
    for i, c in enumerate(cases):
        solve(c.levels, n=c.n, warm_start=starts[i] if warm else None)
    write_perf_map()
    go = Path(os.environ["PROFILE_CORE_GO"])
    Path(os.environ["PROFILE_CORE_PID"]).write_text(str(os.getpid()))
    while not go.exists():
        time.sleep(0.05)
    for _ in range(solves):
        for i, c in enumerate(cases):
            solve(c.levels, n=c.n, warm_start=starts[i] if warm else None)
    Path(os.environ["PROFILE_CORE_DONE"]).write_text("done")
    time.sleep(60)   # the parent interrupts


def count_refcounts(args) -> int:
    """--refcounts: the child under gdb; returns the exit status."""
    import signal
    if shutil.which("gdb") is None:
        print("gdb is not installed (Debian: apt install gdb): nothing counted")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, **{f"PROFILE_CORE_{k}": str(Path(tmp) / k.lower())
                                for k in ("GO", "PID", "DONE", "COUNTS")}}
        child = subprocess.Popen([sys.executable, __file__, "--child", "--cases", args.cases,
                                  "--refcounts", str(args.refcounts)]
                                 + (["--warm"] if args.warm else []), env=env)
        pid_file = Path(env["PROFILE_CORE_PID"])
        while not pid_file.exists() and child.poll() is None:
            time.sleep(0.1)
        if child.poll() is not None:
            print(f"the child failed (status {child.returncode})")
            return 1
        pid = int(pid_file.read_text())
        symbols, where = [], {}
        for line in Path(f"/tmp/perf-{pid}.map").read_text().splitlines():
            a, size, name = line.split(" ", 2)
            symbols.append((int(a, 16), int(size, 16), name))
            where[name] = f"*0x{a}"
        env["PROFILE_CORE_BREAK"] = ",".join((where["numba.NRT_incref"],
                                              where["numba.NRT_decref"],
                                              "NRT_MemInfo_alloc_aligned"))
        script = Path(tmp) / "count.py"
        script.write_text(_GDB_SCRIPT)
        gdb = subprocess.Popen(["gdb", "-q", "-batch", "-p", str(pid), "-x", str(script)],
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
        done = Path(env["PROFILE_CORE_DONE"])
        while not done.exists() and child.poll() is None and gdb.poll() is None:
            time.sleep(0.2)
        child.send_signal(signal.SIGINT)   # gdb's continue returns; it writes and detaches
        log, _ = gdb.communicate(timeout=120)
        child.kill()
        child.wait()
        counts_file = Path(env["PROFILE_CORE_COUNTS"])
        if not counts_file.exists():
            print(f"gdb counted nothing (attach refused? ptrace_scope):\n{log[-2000:]}")
            return 1
        counts = count_by_function(counts_file.read_text().splitlines(), symbols)
    n_cases = len(list(DATA.glob(f"{args.cases}.hlsp.txt")))
    per = max(1, args.refcounts * n_cases)
    print(f"{'warm' if args.warm else 'cold'} solves of {n_cases} cases ({args.cases}), "
          f"{args.refcounts} each, per solve:")
    for kind in _COUNTED:
        print(f"  {kind:22s} {sum(counts[kind].values()) / per:8.0f}")
    total = defaultdict(int)
    for kind in _COUNTED[:2]:
        for name, c in counts[kind].items():
            total[name] += c
    print(f"\nreference count operations per solve by the function that made them (top {args.top}):")
    for name, c in sorted(total.items(), key=lambda kv: -kv[1])[:args.top]:
        print(f"  {c / per:8.0f}  {name}")
    path = write_json(json_path(args), {"cases": args.cases, "warm": args.warm,
                                        "solves_per_case": args.refcounts,
                                        "per_solve": {k: {n: c / per for n, c in v.items()}
                                                      for k, v in counts.items()}})
    print(f"wrote {path}")
    return 0


def category(dso: str, sym: str) -> str:
    if sym.startswith("numba.NRT") or sym.startswith("numba.nrt"):
        return "numba reference counting"
    if dso.startswith("[JIT]"):
        return "compiled core" if sym.startswith("solver.") else "other compiled code"
    if "openblas" in dso:
        return "LAPACK / BLAS"
    if "libpython" in dso or "python3" in dso:
        return "Python interpreter"
    if dso.startswith("libc") or "nrt_python" in dso:
        return "malloc / libc"
    return "other"


def report(data_file: Path, top: int) -> dict:
    """Top symbols and categories of a ``perf record`` file."""
    out = subprocess.run(["perf", "report", "-i", str(data_file), "--sort", "dso,sym",
                          "--stdio", "--percentage", "relative"], capture_output=True,
                         text=True).stdout
    rows = []
    for line in out.splitlines():
        m = re.match(r"\s*([\d.]+)%\s+(\S.*?)\s+\[\.\]\s+(.*)$", line)
        if m:
            rows.append((float(m.group(1)), m.group(2).strip(), m.group(3).strip()))
    cats = defaultdict(float)
    for pct, dso, sym in rows:
        cats[category(dso, sym)] += pct
    return {"top": [{"percent": p, "where": d, "symbol": s} for p, d, s in rows[:top]],
            "categories": dict(sorted(cats.items(), key=lambda kv: -kv[1]))}


def main(argv=None) -> int:
    ap = parser(__doc__, "profile_core", plot_help="no figure is made (accepted for uniformity)")
    ap.add_argument("--cases", default="c_mixnp_n20_*", help="glob over tests/data's case names")
    ap.add_argument("--warm", action="store_true", help="warm-start every solve")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--no-perf", action="store_true", help="no profile: workload and map only")
    ap.add_argument("--refcounts", type=int, default=0, metavar="N",
                    help="count reference-count operations and allocations under gdb instead "
                         "(N solves of each case)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.refcounts:
        if args.child:
            keep_object_code()
            refcount_child(args.cases, args.warm, args.refcounts)
            return 0
        return count_refcounts(args)
    if args.child or args.no_perf or shutil.which("perf") is None:
        if not (args.child or args.no_perf):
            print("perf is not installed (Debian: apt install linux-perf): workload only")
        keep_object_code()
        stats = workload(args.cases, args.warm, args.seconds)
        print(f"{stats['solves']} {'warm' if args.warm else 'cold'} solves of {stats['cases']} "
              f"cases ({args.cases}): {stats['ms_per_solve']:.3f} ms per solve; "
              f"{stats['named_functions']} compiled functions named in /tmp/perf-{os.getpid()}.map")
        if not args.child:
            write_json(json_path(args), {"workload": stats, "profile": None})
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        data_file = Path(tmp) / "perf.data"
        cmd = [sys.executable, __file__, "--child", "--cases", args.cases,
               "--seconds", str(args.seconds)] + (["--warm"] if args.warm else [])
        ctl, ack = Path(tmp) / "ctl", Path(tmp) / "ack"
        os.mkfifo(ctl)
        os.mkfifo(ack)
        rec = subprocess.run(["perf", "record", "-F", "2000", "-D", "-1", "--control",
                              f"fifo:{ctl},{ack}", "-o", str(data_file), "--", *cmd],
                             capture_output=True, text=True,
                             env={**os.environ, "PROFILE_CORE_CTL": str(ctl),
                                  "PROFILE_CORE_ACK": str(ack)})
        print(rec.stdout.strip())
        if rec.returncode != 0 or not data_file.exists():
            print(f"perf record failed:\n{rec.stderr[-2000:]}")
            return 1
        prof = report(data_file, args.top)
    print(f"\nshare of the samples (the solve loop only; loading and compiling left out):")
    for name, pct in prof["categories"].items():
        print(f"  {name:28s} {pct:6.2f} %")
    print(f"\ntop {args.top} functions:")
    for row in prof["top"]:
        print(f"  {row['percent']:6.2f} %  {row['symbol'][:70]:70s} {row['where'][:30]}")
    path = write_json(json_path(args), {"cases": args.cases, "warm": args.warm,
                                        "seconds": args.seconds, "profile": prof})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
