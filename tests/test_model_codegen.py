"""Code generation: compiled = SX path, the compile cache, and the fallbacks.

One small hierarchy (every row kind, parameters, weights, a manifold variable) is compiled
once per module into a temporary cache; the other tests reuse or copy that library so that
only a few C compilations run.
"""

import json
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import hlsp_model as hm
from hlsp_model import codegen

ROOT = Path(__file__).resolve().parents[1]


def rotate2(c, dtheta):
    cd, sd = ca.cos(dtheta), ca.sin(dtheta)
    return ca.vertcat(cd * c[0] - sd * c[1], sd * c[0] + cd * c[1])


def make_hierarchy(extra_level: bool = False) -> hm.Hierarchy:
    h = hm.Hierarchy()
    q = h.variable("q", 3)
    heading = h.variable("heading", 2, tangent=1, integrate=rotate2)
    target = h.parameter("target", 2)
    hmax = h.parameter("hmax")
    a = ca.cumsum(q)
    tip = ca.vertcat(ca.sum1(ca.cos(a)), ca.sum1(ca.sin(a)))
    h.add_level(hm.bounded(-2.0, q, 2.0), name="joint limits")
    h.add_level([tip[1] <= hmax, hm.bounded(-0.5, q[0] * q[1], target[0])], name="height")
    h.add_level([tip == target, heading == ca.vertcat(ca.cos(a[2]), ca.sin(a[2]))],
                name="reach", weights=[1.0, 4.0, 2.0, 2.0])
    h.add_level(q == 0, name="rest")
    if extra_level:
        h.add_level(heading[0] >= 0.0, name="extra")
    return h


PARAMS = {"target": np.array([1.5, 1.0]), "hmax": 1.2}


def random_u(rng):
    th = rng.uniform(-np.pi, np.pi)
    return np.r_[rng.uniform(-1.5, 1.5, 3), np.cos(th), np.sin(th)]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("hlsp_cache")


@pytest.fixture(scope="module")
def compiled(cache):
    h = make_hierarchy()
    prob = h.compile(codegen=True, cache_dir=cache)
    assert prob.backend == "compiled", "a C compiler is needed for these tests"
    return prob


@pytest.fixture(scope="module")
def sx():
    return make_hierarchy().compile(codegen=False)


def assert_levels_equal(a, b, tol=1e-12):
    assert [x.name for x in a] == [y.name for y in b]
    for x, y in zip(a, b):
        for field in ("A_eq", "b_eq", "A_in", "lb", "ub", "x_lb", "x_ub"):
            u, v = getattr(x, field), getattr(y, field)
            assert (u is None) == (v is None), field
            if u is not None:
                np.testing.assert_allclose(u, v, rtol=tol, atol=tol, err_msg=f"{x.name} {field}")


def test_compiled_matches_sx(compiled, sx):
    assert compiled.codegen is not None and compiled.codegen.path.exists()
    assert compiled.codegen.flags == codegen.DEFAULT_FLAGS
    rng = np.random.default_rng(0)
    for _ in range(5):
        u = random_u(rng)
        assert_levels_equal(compiled.linearize(u, PARAMS), sx.linearize(u, PARAMS))
        dx = rng.standard_normal(compiled.nx)
        np.testing.assert_allclose(compiled.integrate(u, dx), sx.integrate(u, dx), rtol=1e-14)


def spy(monkeypatch, name):
    """Record the calls of ``codegen.<name>`` (still calling it)."""
    calls = []
    real = getattr(codegen, name)

    def recorded(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(codegen, name, recorded)
    return calls


def test_second_compile_is_a_cache_hit_without_compiler(compiled, sx, cache, monkeypatch):
    builds = spy(monkeypatch, "_build")              # C generation and compilation
    compiler_runs = spy(monkeypatch, "_run_compiler")
    locks = spy(monkeypatch, "_locked")              # the slow path takes the lock
    mtime = compiled.codegen.path.stat().st_mtime_ns
    again = make_hierarchy().compile(codegen=True, cache_dir=cache)
    assert builds == [] and compiler_runs == [] and locks == []
    assert again.backend == "compiled" and again.codegen.cache_hit
    assert again.codegen.compile_time == 0.0
    assert again.codegen.path == compiled.codegen.path
    assert compiled.codegen.path.stat().st_mtime_ns == mtime
    u = random_u(np.random.default_rng(1))
    assert_levels_equal(again.linearize(u, PARAMS), sx.linearize(u, PARAMS))


def test_cache_key_depends_on_flags_and_function(compiled, cache):
    f = compiled.sx_function
    base = codegen.library_path(f, cache_dir=cache)
    assert base == compiled.codegen.path
    assert codegen.library_path(f, cache_dir=cache, flags=("-O3",)) != base
    other = make_hierarchy(extra_level=True).compile().sx_function
    assert codegen.library_path(other, cache_dir=cache) != base


def test_no_compiler_warns_once_and_falls_back(sx, tmp_path, monkeypatch):
    monkeypatch.setattr(codegen, "_WARNED", set())
    monkeypatch.setenv("HLSP_CC", "no-such-compiler-hlsp")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = make_hierarchy().compile(codegen=True, cache_dir=tmp_path)
        second = make_hierarchy().compile(codegen=True, cache_dir=tmp_path)
        quiet = make_hierarchy().compile(codegen="auto", cache_dir=tmp_path)
    ours = [w for w in caught if issubclass(w.category, hm.CodegenWarning)]
    assert len(ours) == 1
    assert "no-such-compiler-hlsp" in str(ours[0].message)
    assert "SX virtual machine" in str(ours[0].message)
    assert (first.backend, second.backend, quiet.backend) == ("sx", "sx", "sx")
    assert first.codegen is None
    u = random_u(np.random.default_rng(2))
    assert_levels_equal(first.linearize(u, PARAMS), sx.linearize(u, PARAMS), tol=0.0)
    assert not list(tmp_path.iterdir())


def test_compile_failure_falls_back(tmp_path, monkeypatch):
    monkeypatch.setattr(codegen, "_WARNED", set())
    with pytest.warns(hm.CodegenWarning, match="compiling 'hlsp_stack' failed"):
        prob = make_hierarchy().compile(codegen=True, cache_dir=tmp_path,
                                        flags=("-fno-such-flag-hlsp",))
    assert prob.backend == "sx"
    assert not list(tmp_path.glob("*.so")) and not list(tmp_path.glob("*.tmp"))


def test_truncated_library_is_rebuilt(compiled, sx, tmp_path, caplog, monkeypatch):
    good = compiled.codegen.path
    broken = tmp_path / good.name
    broken.write_bytes(good.read_bytes()[:200])
    compiler_runs = spy(monkeypatch, "_run_compiler")
    with caplog.at_level("WARNING", logger="hlsp_model.codegen"):
        prob = make_hierarchy().compile(codegen=True, cache_dir=tmp_path)
    assert prob.backend == "compiled" and not prob.codegen.cache_hit
    assert len(compiler_runs) == 1                   # the spy sees a real build
    assert "does not load" in caplog.text
    assert broken.stat().st_size == good.stat().st_size
    u = random_u(np.random.default_rng(3))
    assert_levels_equal(prob.linearize(u, PARAMS), sx.linearize(u, PARAMS))
    leftovers = [p.name for p in tmp_path.iterdir() if p.suffix not in (".so", ".c", ".lock")]
    assert leftovers == []


def test_garbage_library_is_rebuilt(compiled, tmp_path):
    (tmp_path / compiled.codegen.path.name).write_bytes(b"\x7fELF not really a library")
    prob = make_hierarchy().compile(codegen=True, cache_dir=tmp_path)
    assert prob.backend == "compiled" and not prob.codegen.cache_hit


def test_library_check_detects_a_different_function(compiled):
    other = make_hierarchy(extra_level=True).compile().sx_function
    assert codegen._same_results(compiled.sx_function, compiled.function)
    assert not codegen._same_results(other, compiled.function)


_WORKER = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, {tests!r})
    import numpy as np
    from test_model_codegen import PARAMS, make_hierarchy
    prob = make_hierarchy(extra_level=True).compile(codegen=True, cache_dir=sys.argv[1])
    lv = prob.linearize(np.array([0.1, 0.2, 0.3, 1.0, 0.0]), PARAMS)
    print(json.dumps({{"backend": prob.backend, "hit": prob.codegen.cache_hit,
                      "path": str(prob.codegen.path), "A": lv[2].A_eq.tolist()}}))
""")


def test_two_processes_compiling_the_same_function(tmp_path):
    script = _WORKER.format(tests=str(ROOT / "tests"))
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    procs = [subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=120)
        assert p.returncode == 0, stderr
        outs.append(json.loads(stdout.strip().splitlines()[-1]))
    assert all(o["backend"] == "compiled" for o in outs)
    assert outs[0]["path"] == outs[1]["path"]
    assert outs[0]["A"] == outs[1]["A"]
    assert sorted(o["hit"] for o in outs) == [False, True]      # the lock: one compiles
    assert not list(tmp_path.glob("*.tmp"))


def test_default_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("HLSP_CACHE_DIR", str(tmp_path / "here"))
    assert codegen.default_cache_dir() == tmp_path / "here"
    monkeypatch.delenv("HLSP_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert codegen.default_cache_dir() == tmp_path / "hlsp_model"


def test_hoist_output_checks_only_touches_the_expected_shape():
    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [ca.vertcat(ca.sin(x), x[0] * x[1])])
    gen = ca.CodeGenerator("f_test.c", {"with_header": False})
    gen.add(f)
    source = gen.dump()
    hoisted = codegen.hoist_output_checks(source, 1, 3)
    assert "if (res[0]!=0)" not in hoisted and "if (res[0]==0) return 0;" in hoisted
    assert codegen.hoist_output_checks(source, 1, 4) == source      # unexpected: untouched
    assert codegen.hoist_output_checks(source, 2, 3) == source
