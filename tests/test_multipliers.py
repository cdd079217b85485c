"""Lagrange multipliers (paper appendix A): the full KKT conditions of every level.

Level ``k`` minimises the convex ``f_k`` over ``S_{k-1}``, the optimal set of the levels
above. A level's residual and violation vectors are unique over its optimal set, so
``S_{k-1}`` is the polyhedron given, for every level ``j < k``, by

* ``A_eq_j x = b_eq_j + r_j*`` (equality rows, and rows with ``lb == ub``),
* ``a x = ub + s*`` (``a x = lb - s*``) for the rows and bounds violated at the optimum,
* ``lb <= a x <= ub`` for the rows and bounds met at the optimum.

``S_{k-1}`` is polyhedral, so ``x*`` is optimal iff KKT multipliers exist (no constraint
qualification needed): stationarity ``grad f_k = sum_{j<k} (A_eq_j^T eq[j] + A_in_j^T
inequality[j] + bounds[j])`` (README, ``Result.multipliers``), with

* equality rows and violated rows: any sign (they are equalities of ``S_{k-1}``);
* met rows strictly inside their interval at ``x*``: zero (complementarity);
* met rows on their lower side: ``>= 0``, on their upper side: ``<= 0`` (dual
  feasibility) -- unless the row is an *implicit equality* of ``S_{k-1}`` (no point of
  ``S_{k-1}`` leaves that bound). Then ``S_{k-1}`` is the same set with the row written as
  an equality, and its multiplier is free as well. The solver makes such rows active
  (the virtual level, eq. (23): a row with a positive multiplier at level ``l`` is tight
  on all of ``S_l``), and the recursion (A4) may give them either sign: a bound pushed
  on by level 2 and pulled away by level 3 gets a negative lower-side multiplier
  (``test_pushed_bound_is_an_implicit_equality``).

Whether a row can leave its bound is decided by a linear program over ``S_{k-1}`` (HiGHS
through scipy), ``S_{k-1}`` built from the exact, KKT-certified cascade's point (``certificate.exact_cascade``), not
from the solver's answer. The stationarity test alone would pass for any least-squares
fit of ``grad f_k`` on the rows the solver happens to hold active; the signs and the
zeros are what certify that those rows are the right ones.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

from certificate import exact_cascade
from solver import Level, Options, solve
from solver.io import read_case
from solver.level import validate_levels
from test_structure import push_problem

DATA = Path(__file__).parent / "data"
METHODS = ["auto", "nf", "ls", "snf"]

#: a row counts as on its bound (at the solver's x) within this, relative to ``|a| + |b|``
ON_BOUND = 1e-7
#: a row violated by more than this (relative, at the reference point) is violated
VIOLATED = 1e-8
#: a row that can move this far (relative, row normalised) inside S_{k-1} is no implicit equality
MOVABLE = 1e-6
#: multipliers are compared with this times ``1 + max |grad f_k|``
MULT_TOL = 1e-6


def objective_gradient(lvl: Level, x: np.ndarray) -> np.ndarray:
    """``grad f_k / 2``: residuals and signed violations times their rows (validated level)."""
    g = np.zeros(x.size)
    if lvl.A_eq is not None:
        g += lvl.A_eq.T @ (lvl.A_eq @ x - lvl.b_eq)
    if lvl.A_in is not None:
        v = lvl.A_in @ x
        g += lvl.A_in.T @ np.where(v > lvl.ub, v - lvl.ub, np.where(v < lvl.lb, v - lvl.lb, 0.0))
    if lvl.x_lb is not None:
        g += np.where(x > lvl.x_ub, x - lvl.x_ub, np.where(x < lvl.x_lb, x - lvl.x_lb, 0.0))
    return g


def violated(A, lo, up, v):
    """Rows of ``lo <= A x <= up`` violated at ``v = A x`` by more than ``VIOLATED``
    relative to ``1 + |a| + |bound|``."""
    size = 1 + np.linalg.norm(A, axis=1)
    with np.errstate(invalid="ignore"):
        return ((v > up + VIOLATED * (size + np.abs(up)))
                | (v < lo - VIOLATED * (size + np.abs(lo))))


def _blocks(lvl: Level, n: int):
    """The level's two-sided blocks as ``(name, A, lb, ub)`` (bounds: the identity)."""
    out = []
    if lvl.A_in is not None:
        out.append(("inequality", lvl.A_in, lvl.lb, lvl.ub))
    if lvl.x_lb is not None:
        out.append(("bounds", np.eye(n), lvl.x_lb, lvl.x_ub))
    return out


class OptimalSets:
    """``S_0 ⊇ S_1 ⊇ ...`` as polyhedra, from an independent reference point ``x_ref``.

    ``movable(k, a, b, side)``: can the row ``a x >= b`` (side +1) or ``a x <= b`` (side -1)
    leave its bound by more than ``MOVABLE`` somewhere in ``S_{k-1}``? (one LP, cached)
    """

    def __init__(self, levels, n, x_ref):
        self.n = n
        self.x_ref = x_ref
        # per level: equality-type rows (A, value) and met rows (A, lo, up), normalised
        self.eq_rows, self.met_rows = [], []
        for lvl in levels:
            E, e, M, lo, up = [], [], [], [], []
            if lvl.A_eq is not None:
                E.append(lvl.A_eq)
                e.append(lvl.A_eq @ x_ref)
            for _, A, l_, u_ in _blocks(lvl, n):
                v = A @ x_ref
                fixed = (l_ == u_) | violated(A, l_, u_, v)
                E.append(A[fixed]); e.append(v[fixed])
                M.append(A[~fixed]); lo.append(l_[~fixed]); up.append(u_[~fixed])
            E = np.vstack(E) if E else np.zeros((0, n))
            e = np.concatenate(e) if e else np.zeros(0)
            M = np.vstack(M) if M else np.zeros((0, n))
            lo = np.concatenate(lo) if lo else np.zeros(0)
            up = np.concatenate(up) if up else np.zeros(0)
            ne = np.linalg.norm(E, axis=1)
            keep = ne > 0
            self.eq_rows.append((E[keep] / ne[keep, None], e[keep] / ne[keep]))
            nm = np.linalg.norm(M, axis=1)
            keep = nm > 0
            self.met_rows.append((M[keep] / nm[keep, None], lo[keep] / nm[keep], up[keep] / nm[keep]))
        self._cache = {}

    def _constraints(self, k):
        """``S_{k-1}`` as ``A_ub x <= b_ub`` (equalities as narrow bands: rounding of x_ref)."""
        rows, rhs = [], []
        for j in range(k):
            E, e = self.eq_rows[j]
            t = 1e-9 * (1 + np.abs(e))
            rows += [E, -E]
            rhs += [e + t, -(e - t)]
            M, lo, up = self.met_rows[j]
            for A, b, sign in ((M, up, 1.0), (M, lo, -1.0)):
                fin = np.isfinite(b)
                rows.append(sign * A[fin])
                rhs.append(sign * b[fin] + 1e-9 * (1 + np.abs(b[fin])))
        return np.vstack(rows), np.concatenate(rhs)

    def movable(self, k, a, b, side) -> bool:
        key = (k, a.tobytes(), float(b), side)
        if key not in self._cache:
            if k not in self._cache:
                self._cache[k] = self._constraints(k)
            A_ub, b_ub = self._cache[k]
            na = np.linalg.norm(a)
            a, b = a / na, b / na
            # side +1: max a x (min -a x); side -1: min a x
            lp = linprog(-side * a, A_ub=A_ub, b_ub=b_ub, bounds=(None, None), method="highs",
                         options={"primal_feasibility_tolerance": 1e-10,
                                  "dual_feasibility_tolerance": 1e-10})
            if lp.status == 3:  # unbounded: the row leaves its bound
                moves = True
            else:
                assert lp.status == 0, f"LP over S_{k - 1} failed: {lp.message}"
                moves = side * (a @ lp.x - b) > MOVABLE * (1 + abs(b))
            self._cache[key] = moves
        return self._cache[key]


def multiplier_sum(levels, mult, k: int, n: int) -> np.ndarray:
    """``sum_{j<k} (A_eq_j^T eq[j] + A_in_j^T inequality[j] + bounds[j])`` of level ``k``'s
    multipliers (validated levels), every block's shape checked."""
    rhs = np.zeros(n)
    for j in range(k):
        hj = levels[j]
        assert mult.eq[j].shape == (hj.n_eq,)
        assert mult.inequality[j].shape == (hj.n_in,)
        assert mult.bounds[j].shape == ((n,) if hj.x_lb is not None else (0,))
        if hj.A_eq is not None:
            rhs += hj.A_eq.T @ mult.eq[j]
        for name, A, lo, up in _blocks(hj, n):
            rhs += A.T @ getattr(mult, name)[j]
    return rhs


def check_kkt(levels, res, n, sets: OptimalSets, atol=1e-7):
    """Stationarity, signs and complementarity of every level's multipliers.

    Returns counts of multipliers that passed a sign check while clearly nonzero, by
    ``(block, side)``, of on-bound rows exempted as implicit equalities (``"implicit"``),
    and the number of levels checked.
    """
    levels, _ = validate_levels(levels, n)
    assert res.multipliers is not None and len(res.multipliers) == len(levels)
    x = res.x
    # the violations are unique over the optimal set: the solver's match the oracle's
    for lvl, lr in zip(levels, res.levels):
        for name, A, lo, up in _blocks(lvl, n):
            viol = lambda y: np.where(A @ y > up, A @ y - up, np.where(A @ y < lo, A @ y - lo, 0.0))
            np.testing.assert_allclose(viol(x), viol(sets.x_ref),
                                       atol=1e-6 * (1 + np.abs(A).max(initial=0.0)),
                                       err_msg=f"{name} of {lr.name!r}")
    counts = {(b, s): 0 for b in ("inequality", "bounds") for s in ("lower", "upper")}
    counts["implicit"] = 0
    checked = 0
    for k, (lvl, mult, lr) in enumerate(zip(levels, res.multipliers, res.levels)):
        if mult is None:
            assert lr.method == "skipped"
            continue
        assert len(mult.eq) == len(mult.inequality) == len(mult.bounds) == k
        g = objective_gradient(lvl, x)
        scale = 1 + np.abs(g).max()
        rhs = multiplier_sum(levels, mult, k, n)
        for j in range(k):
            for name, A, lo, up in _blocks(levels[j], n):
                mu = getattr(mult, name)[j]
                v = A @ x
                fixed = (lo == up) | violated(A, lo, up, A @ sets.x_ref)
                for i in np.flatnonzero(~fixed):   # equalities and violated rows: any sign
                    size = np.linalg.norm(A[i])
                    at_lo = np.isfinite(lo[i]) and abs(v[i] - lo[i]) <= ON_BOUND * (size + abs(lo[i]))
                    at_up = np.isfinite(up[i]) and abs(v[i] - up[i]) <= ON_BOUND * (size + abs(up[i]))
                    where = f"level {k + 1}: {name}[{j}][{i}] = {mu[i]!r}"
                    if not (at_lo or at_up):
                        assert abs(mu[i]) <= MULT_TOL * scale, f"{where}, off its bound"
                        continue
                    if at_lo and at_up:
                        continue  # an interval narrower than the tolerance: either side acts
                    side = 1 if at_lo else -1
                    if not sets.movable(k, A[i], lo[i] if at_lo else up[i], side):
                        # an implicit equality of S_{k-1}: either sign
                        counts["implicit"] += 1
                        continue
                    assert side * mu[i] >= -MULT_TOL * scale, (
                        f"{where}, on its {'lower' if at_lo else 'upper'} side: wrong sign")
                    if abs(mu[i]) > 1e-3 * scale:
                        counts[(name, "lower" if at_lo else "upper")] += 1
        np.testing.assert_allclose(g, rhs, atol=atol * scale, err_msg=f"level {k + 1}")
        checked += 1
    return counts, checked


_SETS = {}


def reference_sets(key, levels, n) -> OptimalSets:
    """The optimal sets of a problem (one QP cascade per problem, shared by the methods)."""
    if key not in _SETS:
        x_ref, _ = exact_cascade(levels, n)[:2]
        _SETS[key] = OptimalSets(validate_levels(levels, n)[0], n, x_ref)
    return _SETS[key]


def solve_and_check(key, levels, n, method):
    res = solve(levels, method=method, options=Options(multipliers=True), n=n)
    assert res.success, res.message
    return check_kkt(levels, res, n, reference_sets(key, levels, n))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", ["c_mixnp_n20_p4_s1", "c_mixnp_n38_p5_s2", "c_mixnp_n20_p6_s2",
                                  "c_mixnp_n38_p6_s1",
                                  "t_infeasible_pair", "t_sign_lower", "t_sign_upper",
                                  "a_eq_m1_30_m2_120"])
def test_full_kkt_on_cases(case, method):
    c = read_case(DATA / f"{case}.hlsp.txt")
    _, checked = solve_and_check(case, c.levels, c.n, method)
    assert checked >= 1


#: the case set but seven of its eight n = 74 problems (3-4 s each here, most of it the
#: linear programs of the reference sets; test_compiled_core.py solves all of them)
ALL_CASES = sorted(p.name[: -len(".hlsp.txt")] for p in DATA.glob("*.hlsp.txt")
                   if "_n74_" not in p.name or p.name.startswith("c_mixnp_n74_p4_s1."))


@pytest.mark.parametrize("case", ALL_CASES)
def test_full_kkt_on_the_case_set_cold_and_warm(case):
    """Every case, method auto, cold and warm-started from the cold solve's record: the
    path a controller takes (the compiled core, multipliers included, when numba is
    installed: no solve may go to the numpy solver)."""
    from solver import core
    c = read_case(DATA / f"{case}.hlsp.txt")
    before = dict(core.FALLBACKS)
    sets = reference_sets(case, c.levels, c.n)
    cold = solve(c.levels, options=Options(multipliers=True), n=c.n)
    warm = solve(c.levels, options=Options(multipliers=True), n=c.n,
                 warm_start=cold.warm_start)
    for res in (cold, warm):
        assert res.success, res.message
        check_kkt(c.levels, res, c.n, sets)
    if core.compiled_path_enabled():
        assert core.FALLBACKS == before, core.FALLBACKS


@pytest.mark.parametrize("case, side", [("t_sign_lower", 1.0), ("t_sign_upper", -1.0)])
def test_one_row_sign_cases_by_hand(case, side):
    """Level 1 ``x >= 1`` (``x <= -1``), level 2 ``x = 0``: ``x = side``, and the row's
    multiplier is ``grad (x^2 / 2) = side``: positive on a lower side, negative on an upper one."""
    c = read_case(DATA / f"{case}.hlsp.txt")
    for method in METHODS:
        res = solve(c.levels, method=method, options=Options(multipliers=True), n=c.n)
        np.testing.assert_allclose(res.x, [side], atol=1e-12)
        np.testing.assert_allclose(res.multipliers[1].inequality[0], [side], atol=1e-9)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(3))
def test_full_kkt_with_pushed_bounds(seed, method):
    n = 16
    levels = push_problem(n, 5, seed)
    counts, _ = solve_and_check(("push", seed), levels, n, method)
    # pushed level-1 bounds carry multipliers on both sides
    assert counts[("bounds", "lower")] > 0 and counts[("bounds", "upper")] > 0, counts


def pushed_up_problem(n: int, seed: int):
    """Upper sides that act: level 1 caps every variable from above (one-sided), level 2
    holds rows with only an upper side, only a lower side, or both; level 3 pulls every
    variable far above the caps."""
    rng = np.random.default_rng(seed)
    m = n // 2
    lo = np.where(np.arange(m) % 3 == 0, -np.inf, -rng.uniform(0.5, 1.5, m))
    up = np.where(np.arange(m) % 3 == 1, np.inf, rng.uniform(0.5, 1.5, m))
    # rows with an upper side grow with x, the others shrink: the pull reaches both sides
    A = np.abs(rng.standard_normal((m, n))) * np.where(np.isfinite(up), 1.0, -1.0)[:, None]
    return [Level(x_ub=rng.uniform(0.2, 1.0, n), name="caps"),
            Level(A_in=A, lb=lo, ub=up, name="rows"),
            Level(A_eq=np.eye(n), b_eq=rng.uniform(3.0, 10.0, n), name="far above")]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(3))
def test_full_kkt_with_upper_sides_acting(seed, method):
    n = 12
    levels = pushed_up_problem(n, seed)
    counts, _ = solve_and_check(("up", seed), levels, n, method)
    assert counts[("bounds", "upper")] > 0 and counts[("inequality", "upper")] > 0, counts



def push_pull_problem(n: int, seed: int):
    """Level 2 pushes variables onto level 1's box (a virtual level forms), level 3 pulls
    them back: on ``S_2`` the pushed bounds are implicit equalities, and level 3's
    multipliers on them may take either sign."""
    rng = np.random.default_rng(seed)
    m = n // 3
    A = np.zeros((m, n))
    for i in range(m):  # each row couples two variables and asks for more than the box gives
        A[i, rng.choice(n, 2, replace=False)] = rng.choice([-1.0, 1.0], 2)
    return [Level(x_lb=-np.ones(n), x_ub=np.ones(n), name="box"),
            Level(A_eq=A, b_eq=rng.uniform(3.0, 5.0, m), name="push"),
            Level(A_eq=np.eye(n), b_eq=-2.0 * (A.T @ np.ones(m)) + rng.standard_normal(n),
                  name="pull back")]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(3))
def test_full_kkt_push_then_pull(seed, method):
    n = 12
    levels = push_pull_problem(n, seed)
    counts, checked = solve_and_check(("push-pull", seed), levels, n, method)
    assert checked == 3
    # the exemption is exercised: pushed bounds on their value throughout S_2
    assert counts["implicit"] > 0 and counts[("bounds", "lower")] + counts[("bounds", "upper")] > 0


def dependent_saturated_problem(seed: int, n: int = 3, m: int = 7):
    """``m > n`` rows of level 1 all on their upper bound at ``x0 = 1`` (dependent), level 2
    pulls to ``x0 + A^T c`` with ``c >= 0``: ``x0`` is optimal (the multipliers ``-c`` prove
    it) and so is any other non-positive combination; a basic least-squares solution on
    ``n`` of the rows is often positive somewhere."""
    rng = np.random.default_rng(seed)
    A = rng.uniform(0.05, 1.0, (m, n)) * (rng.random((m, n)) < 0.75)
    A[np.arange(m), rng.integers(0, n, m)] += 0.5
    x0 = np.ones(n)
    c = rng.uniform(0.5, 2.0, m) * (rng.random(m) < 0.5)
    c[0] = 1.0
    return [Level(A_in=A, ub=A @ x0, name="dependent rows"),
            Level(A_eq=np.eye(n), b_eq=x0 + A.T @ c, name="pull")], x0


@pytest.mark.parametrize("seed", range(12))
def test_full_kkt_with_dependent_saturated_rows(seed):
    levels, x0 = dependent_saturated_problem(seed)
    sets = reference_sets(("dependent", seed), levels, x0.size)
    np.testing.assert_allclose(sets.x_ref, x0, atol=1e-7)
    for method in METHODS:
        res = solve(levels, method=method, options=Options(multipliers=True))
        np.testing.assert_allclose(res.x, x0, atol=1e-9)
        counts, _ = check_kkt(levels, res, x0.size, sets)
        assert counts[("inequality", "upper")] > 0


def test_multipliers_by_hand():
    """Four variables: caps ``x1 <= 1``, floor ``x4 >= -1`` (level 1); rows ``x2 + x3 <= 1``
    and ``-0.5 <= x3 <= 5`` (level 2); level 3 asks for ``x = (3, 3, -3, -3)``.

    KKT by hand: ``x = (1, 1.5, -0.5, -1)`` (x1 and x4 at their bounds, both rows on: the
    first on its upper side, the second on its lower one) and ``x - target = (-2, -1.5,
    2.5, 2)`` = bounds ``(-2, 0, 0, 2)`` + ``(0, 1, 1, 0) * (-1.5)`` + ``(0, 0, 1, 0) * 4``.
    The four active rows are independent, so these multipliers are the only ones.
    """
    levels = [Level(x_lb=[-5.0, -5.0, -5.0, -1.0], x_ub=[1.0, 5.0, 5.0, 5.0], name="box"),
              Level(A_in=[[0.0, 1.0, 1.0, 0.0], [0.0, 0.0, 1.0, 0.0]], lb=[-np.inf, -0.5],
                    ub=[1.0, 5.0], name="rows"),
              Level(A_eq=np.eye(4), b_eq=[3.0, 3.0, -3.0, -3.0], name="target")]
    for method in METHODS:
        res = solve(levels, method=method, options=Options(multipliers=True))
        np.testing.assert_allclose(res.x, [1.0, 1.5, -0.5, -1.0], atol=1e-10, err_msg=method)
        m = res.multipliers[2]
        np.testing.assert_allclose(m.bounds[0], [-2.0, 0.0, 0.0, 2.0], atol=1e-8, err_msg=method)
        np.testing.assert_allclose(m.inequality[1], [-1.5, 4.0], atol=1e-8, err_msg=method)
        assert m.bounds[1].size == 0 and m.eq[0].size == 0 and m.eq[1].size == 0
        # level 2 is met at x = 0 of level 1's set: nothing to balance
        for block in (res.multipliers[1].eq, res.multipliers[1].inequality, res.multipliers[1].bounds):
            np.testing.assert_allclose(block[0], 0.0, atol=1e-12)


def test_merged_bounds_credit_the_tighter_level():
    """Bounds on the same variable at two levels merge (the tighter wins): the pull of
    level 3 is carried by level 2's bound ``x <= 1``; level 1's looser ``x <= 2`` is off
    its bound and carries nothing (stationarity cannot tell the two apart)."""
    levels = [Level(x_lb=[-2.0, -2.0], x_ub=[2.0, 2.0], name="limits"),
              Level(x_lb=[-1.0, -1.0], x_ub=[1.0, 1.0], name="trust region"),
              Level(A_eq=np.eye(2), b_eq=[5.0, -4.0], name="far")]
    sets = OptimalSets(validate_levels(levels)[0], 2, exact_cascade(levels, 2)[:2][0])
    for method in METHODS:
        res = solve(levels, method=method, options=Options(multipliers=True))
        np.testing.assert_allclose(res.x, [1.0, -1.0], atol=1e-10)
        m = res.multipliers[2]
        np.testing.assert_allclose(m.bounds[1], [-4.0, 3.0], atol=1e-8, err_msg=method)
        np.testing.assert_allclose(m.bounds[0], [0.0, 0.0], atol=1e-8, err_msg=method)
        check_kkt(levels, res, 2, sets)


def test_pushed_bound_is_an_implicit_equality():
    """Level 1 ``x1 >= 0``, level 2 ``x1 = -1`` (pushes: ``x1 = 0``, multiplier ``+1``),
    level 3 ``x1 = 5``. On ``S_2`` x1 is 0 everywhere (level 2's residual is fixed at 1),
    so level 3's pull may be carried by the bound with a negative lower-side multiplier
    (any split between the bound and level 2's row is a valid certificate); the
    sign rule must not flag it, but the LP must see that the bound was free to leave
    its value on ``S_0``."""
    levels = [Level(x_lb=[0.0, -np.inf], x_ub=[np.inf, np.inf]), Level(A_eq=[[1.0, 0.0]], b_eq=[-1.0]),
              Level(A_eq=[[1.0, 0.0]], b_eq=[5.0])]
    sets = OptimalSets(validate_levels(levels)[0], 2, exact_cascade(levels, 2)[:2][0])
    a = np.array([1.0, 0.0])
    assert sets.movable(1, a, 0.0, 1) and not sets.movable(2, a, 0.0, 1)
    for method in METHODS:
        res = solve(levels, method=method, options=Options(multipliers=True))
        np.testing.assert_allclose(res.multipliers[1].bounds[0], [1.0, 0.0], atol=1e-9)
        m = res.multipliers[2]
        np.testing.assert_allclose(m.bounds[0][0] + m.eq[1][0], -5.0, atol=1e-9)
        check_kkt(levels, res, 2, sets)


def test_multipliers_off_by_default():
    res = solve([Level(A_eq=np.eye(2), b_eq=[1.0, 2.0])])
    assert res.multipliers is None
