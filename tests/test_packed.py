"""The packed form of a linearised hierarchy (``solver.packed``) and the real-time tick
that keeps it packed down to the compiled core.

Everything packed is held to its list-of-``Level`` counterpart: the levels
(``CompiledHierarchy.linearize_packed`` against ``linearize``), the objectives at zero
and at a step (against ``solver.level_model``), the trust-region level (against
``with_trust_region`` on lists), the solve (against ``solver.solve``) and a whole
controller run (against the same controller fed lists). Where numba compiles, the
compiled helpers (``solver.jit_packed``) and their numpy versions are both checked.
"""

import casadi as ca
import numpy as np
import pytest

import hlsp_model as hm
import solver.packed as packed_mod
from solver import Level, Options, solve
from solver.level_model import level_objectives_at, level_objectives_at_zero
from solver.packed import PackedLevels, PackedResult, PackedWarmStart, pack_levels, solve_packed_levels
from solver.sequential import Controller, TrustRegion, with_trust_region

INF = np.inf


@pytest.fixture(params=["compiled", "numpy"])
def glue(request, monkeypatch):
    """Run a test with the compiled helpers (where numba compiles) and with numpy."""
    if request.param == "compiled":
        if not packed_mod.compiled_glue():
            pytest.skip("numba does not compile here (or HLSP_COMPILED=0)")
    else:
        monkeypatch.setattr(packed_mod, "_GLUE", False)
    return request.param


def _arm():
    """A planar 3-link arm: every row kind, a parameter, an empty level."""
    h = hm.Hierarchy()
    q = h.variable("q", 3)
    target = h.parameter("target", 2)
    h.add_level(hm.bounded([-1.0, -2.0, -0.5], q, [1.0, 2.0, 0.5]), name="limits")
    x = ca.cos(q[0]) + ca.cos(q[0] + q[1]) + 0.5 * ca.cos(q[0] + q[1] + q[2])
    y = ca.sin(q[0]) + ca.sin(q[0] + q[1]) + 0.5 * ca.sin(q[0] + q[1] + q[2])
    h.add_level([hm.bounded(-0.3, y, 0.3), q[0] + q[1] <= 0.8], name="band")
    h.add_level([x == target[0], y == target[1]], name="hand")
    h.add_level([q[2] >= -0.2, q == 0], name="posture")
    return h.compile(codegen=False)


ARM = None


def arm():
    global ARM
    if ARM is None:
        ARM = _arm()
    return ARM


POINTS = [np.array([0.1, 0.2, 0.3]), np.array([0.9, -1.5, 0.45]), np.array([-1.2, 2.5, -0.9])]
TARGETS = [np.array([1.5, 0.2]), np.array([3.0, 1.0])]


def _same_level(a, b):
    for name in ("A_eq", "b_eq", "A_in", "lb", "ub", "x_lb", "x_ub"):
        va, vb = getattr(a, name), getattr(b, name)
        assert (va is None) == (vb is None), name
        if va is not None:
            assert np.array_equal(np.asarray(va), np.asarray(vb)), name
    assert a.name == b.name


@pytest.mark.parametrize("u", POINTS)
def test_linearize_packed_holds_the_levels_of_linearize(glue, u):
    prob = arm()
    params = {"target": TARGETS[0]}
    lists = prob.linearize(u, params)
    pk = prob.linearize_packed(u, params)
    assert isinstance(pk, PackedLevels) and len(pk) == len(lists)
    for a, b in zip(pk, lists):
        _same_level(a, b)


@pytest.mark.parametrize("u", POINTS)
def test_objectives_match_the_level_model(glue, u):
    prob = arm()
    params = {"target": TARGETS[1]}
    pk = prob.linearize_packed(u, params)
    lists = prob.linearize(u, params)
    assert np.allclose(pk.objectives_at_zero(), level_objectives_at_zero(lists),
                       rtol=1e-13, atol=0)
    rng = np.random.default_rng(3)
    for _ in range(5):
        dx = rng.normal(size=prob.nx)
        assert np.allclose(pk.objectives_at(dx), level_objectives_at(lists, dx), rtol=1e-12,
                           atol=1e-14)


@pytest.mark.parametrize("radius", [0.05, 0.6, 3.0])
@pytest.mark.parametrize("u", POINTS)
def test_trust_region_merges_like_the_list_version(glue, u, radius):
    """Level 0 prepended, the first level's bounds merged where they can be met within
    the radius (the point far outside the limits leaves some unmerged)."""
    prob = arm()
    pk = prob.linearize_packed(u, {"target": TARGETS[0]})
    scale = np.array([1.0, 0.5, 2.0])
    for sc in (None, scale):
        got = pk.with_trust_region(radius, sc)
        want = with_trust_region(prob.linearize(u, {"target": TARGETS[0]}), prob.nx, radius, sc)
        assert len(got) == len(want)
        for a, b in zip(got, want):
            _same_level(a, b)


def test_a_level_with_no_bounds_first_gets_only_the_box(glue):
    levels = [Level(A_eq=np.eye(2), b_eq=np.ones(2), name="eq")]
    pk = pack_levels(levels, 2)
    got = pk.with_trust_region(0.5)
    want = with_trust_region(levels, 2, 0.5)
    for a, b in zip(got, want):
        _same_level(a, b)


@pytest.mark.parametrize("u", POINTS)
def test_solve_packed_levels_gives_the_result_of_solve(glue, u):
    """Cold (numpy) and warm-started (compiled where it can): x, every level's report
    and the warm-start record equal to those of ``solver.solve`` on the lists."""
    prob = arm()
    compiled = 0
    for target in TARGETS:
        pk = prob.linearize_packed(u, {"target": target}).with_trust_region(0.4)
        lists = list(pk)
        cold = solve(lists, n=prob.nx)
        warm_ref = solve(lists, n=prob.nx, warm_start=cold.warm_start)
        warm = solve_packed_levels(pk, warm_start=cold.warm_start)
        compiled += isinstance(warm, PackedResult)
        assert warm.status == warm_ref.status and warm.success == warm_ref.success
        assert np.allclose(warm.x, warm_ref.x, rtol=0, atol=1e-12)
        assert np.allclose(warm.f, warm_ref.f, rtol=1e-10, atol=1e-14)
        for a, b in zip(warm.levels, warm_ref.levels):
            assert (a.status, a.method, a.n_remaining, a.n_virtual, a.name) == \
                (b.status, b.method, b.n_remaining, b.n_virtual, b.name)
            for name in ("active_eq", "active_in", "active_bounds"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), name
        ws, ws_ref = warm.warm_start, warm_ref.warm_start
        assert len(ws.saturated) == len(ws_ref.saturated)
        for a, b in zip(ws.saturated + ws.violated, ws_ref.saturated + ws_ref.violated):
            assert np.array_equal(np.sort(a), np.sort(b))
        # the packed record warm-starts the next solve like the list one
        again = solve_packed_levels(pk, warm_start=ws)
        assert np.allclose(again.x, warm.x, rtol=0, atol=1e-12)
        # with multipliers: those of solve on the lists, level by level and block by block
        opts = Options(multipliers=True)
        got = solve_packed_levels(pk, options=opts, warm_start=cold.warm_start).multipliers
        want = solve(lists, n=prob.nx, options=opts, warm_start=cold.warm_start).multipliers
        assert len(got) == len(want) == len(lists)
        for a, b in zip(got, want):
            assert (a is None) == (b is None)
            for part in ("eq", "inequality", "bounds") if a is not None else ():
                assert len(getattr(a, part)) == len(getattr(b, part))
                for u_, v_ in zip(getattr(a, part), getattr(b, part)):
                    assert u_.shape == v_.shape and np.allclose(u_, v_, rtol=1e-9, atol=1e-12)
    if glue == "compiled":   # the comparison is not all fallbacks
        assert compiled >= 1


@pytest.mark.parametrize("u", POINTS)
def test_tick_call_equals_the_trust_region_solve_and_the_prediction(u):
    """``solver.core.solve_packed_tick`` (the controller's tick: trust region, solve and
    prediction in one compiled call) gives, to the bit, the result of
    ``solve_packed_levels(pk.with_trust_region(...))`` and ``pk.objectives_at(x)``; its
    levels, warm-start record and multipliers too; and the packing's cached objectives at
    zero are those computed from the arrays."""
    from solver import core
    if not packed_mod.compiled_glue():
        pytest.skip("numba does not compile here (or HLSP_COMPILED=0)")
    prob = arm()
    scale = np.array([1.0, 0.5, 2.0])
    for target in TARGETS:
        pk = prob.linearize_packed(u, {"target": target})
        assert pk._f0 is not None
        f0 = pk.objectives_at_zero()
        pk._f0 = None
        assert np.array_equal(f0, pk.objectives_at_zero())
        for radius, sc in ((0.4, None), (0.05, scale), (3.0, None)):
            tr = pk.with_trust_region(radius, sc)
            cold = solve(list(tr), n=prob.nx)
            for ws in (None, cold.warm_start):
                for opts in (Options(), Options(multipliers=True)):
                    ref = solve_packed_levels(tr, options=opts, warm_start=ws)
                    got, f_pred = core.solve_packed_tick(pk, radius, sc, options=opts,
                                                         warm_start=ws)
                    assert isinstance(got, PackedResult)
                    assert np.array_equal(got.x, ref.x)
                    assert np.array_equal(f_pred, pk.objectives_at(ref.x))
                    assert (got.status, got.iterations) == (ref.status, ref.iterations)
                    assert len(got.levels) == len(ref.levels) == len(pk) + 1
                    for a, b in zip(got.levels, ref.levels):
                        assert (a.name, a.status, a.method, a.f, a.n_remaining) == \
                            (b.name, b.status, b.method, b.f, b.n_remaining)
                        for name in ("active_eq", "active_in", "active_bounds",
                                     "eq_residual", "in_violation", "bound_violation"):
                            assert np.array_equal(getattr(a, name), getattr(b, name)), name
                    for a, b in zip(got.warm_start._packed, ref.warm_start._packed):
                        assert np.array_equal(a, b)
                    if opts.multipliers:
                        for a, b in zip(got.multipliers, ref.multipliers):
                            assert (a is None) == (b is None)
                            for part in ("eq", "inequality", "bounds") if a is not None else ():
                                for x_, y_ in zip(getattr(a, part), getattr(b, part)):
                                    assert np.array_equal(x_, y_)
    # what the compiled call cannot take goes to the numpy solver, with the prediction
    pk = prob.linearize_packed(POINTS[0], {"target": TARGETS[0]})
    got, f_pred = core.solve_packed_tick(pk, 0.4, method="snf")
    ref = solve(list(pk.with_trust_region(0.4)), method="snf", n=prob.nx)
    assert not isinstance(got, PackedResult) and np.array_equal(got.x, ref.x)
    assert np.array_equal(f_pred, pk.objectives_at(got.x))


def test_packed_warm_start_lists_match_its_arrays():
    s = np.array([3, 5, 7, 9], np.int64)
    v = np.array([11], np.int64)
    ws = PackedWarmStart((3, s, np.array([0, 1, 1, 4]), v, np.array([0, 0, 1, 1])))
    assert [a.tolist() for a in ws.saturated] == [[3], [], [5, 7, 9]]
    assert [a.tolist() for a in ws.violated] == [[], [11], []]


def _run(prob, linearize, ticks=25, radius=0.2, fixed=False):
    tr = TrustRegion(radius=radius, min_radius=radius if fixed else 1e-8, max_radius=radius)
    ctrl = Controller(linearize, prob.integrate, prob.nx, tr)
    u = POINTS[0].copy()
    out, ratios = [], []
    for _ in range(ticks):
        u = ctrl.step(u)
        out.append(u.copy())
        ratios.append(ctrl.last.ratio)
    return np.array(out), ratios


@pytest.mark.parametrize("fixed", [False, True])
def test_controller_run_packed_equals_lists(glue, fixed):
    """The same controller fed packed levels and fed lists takes the same steps (the
    radius rule included); a fixed radius computes no ratio."""
    prob = arm()
    params = {"target": TARGETS[1]}
    a, ra = _run(prob, lambda u: prob.linearize_packed(u, params), fixed=fixed)
    b, rb = _run(prob, lambda u: prob.linearize(u, params), fixed=fixed)
    assert np.allclose(a, b, rtol=0, atol=1e-10)
    if fixed:
        assert all(r is None for r in ra) and all(r is None for r in rb)
    else:
        assert any(r is not None for r in ra[1:])
        assert np.allclose([np.nan if r is None else r for r in ra],
                           [np.nan if r is None else r for r in rb], equal_nan=True, rtol=1e-6)


def test_prob_controller_reports_non_finite_values_like_linearize():
    """A NaN from the evaluation names its level and row on the packed path too."""
    h = hm.Hierarchy()
    q = h.variable("q", 2)
    h.add_level(ca.sqrt(q[0]) == 1.0, name="root")
    h.add_level(q == 0, name="rest")
    prob = h.compile(codegen=False)
    with pytest.raises(ValueError) as want:
        prob.linearize([-1.0, 0.0])
    with pytest.raises(ValueError) as got:
        prob.controller(trust_radius=0.1).step([-1.0, 0.0])
    assert str(got.value) == str(want.value)
