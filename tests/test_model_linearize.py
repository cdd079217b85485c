"""hlsp_model linearisations: hand-derived Jacobians and central finite differences.

Every row kind (equality, one-sided, two-sided, variable bound), parameters on either
side, weights, several stacked variables and manifold variables (a planar rotation stored
as (cos, sin) and a unit quaternion) on the SX path. The compiled path is compared with
this one in test_model_codegen.py.
"""

import casadi as ca
import numpy as np
import pytest

import hlsp_model as hm
from solver import solve

INF = np.inf


def fk2(q):
    """End effector of a planar 2-link arm with link lengths 1 and 0.5."""
    return ca.vertcat(ca.cos(q[0]) + 0.5 * ca.cos(q[0] + q[1]),
                      ca.sin(q[0]) + 0.5 * ca.sin(q[0] + q[1]))


def fk2_np(q):
    return np.array([np.cos(q[0]) + 0.5 * np.cos(q[0] + q[1]),
                     np.sin(q[0]) + 0.5 * np.sin(q[0] + q[1])])


def jac2_np(q):
    s1, c1 = np.sin(q[0]), np.cos(q[0])
    s12, c12 = np.sin(q[0] + q[1]), np.cos(q[0] + q[1])
    return np.array([[-s1 - 0.5 * s12, -0.5 * s12], [c1 + 0.5 * c12, 0.5 * c12]])


def fd_check(prob, u, params, h=1e-6, tol=1e-6):
    """Compare every level's Jacobian with central differences along the retraction.

    For each block the right-hand side r(u) is target - f(u) (scaled), so d r / d dx = -A.
    Blocks with an infinite side use the finite one.
    """
    levels = prob.linearize(u, params)
    plus, minus = [], []
    for j in range(prob.nx):
        e = np.zeros(prob.nx)
        e[j] = h
        plus.append(prob.linearize(prob.integrate(u, e), params))
        minus.append(prob.linearize(prob.integrate(u, -e), params))
    checked = 0
    for k, lvl in enumerate(levels):
        blocks = []
        if lvl.A_eq is not None:
            blocks.append(("A_eq", lambda L: L.b_eq, None))
        if lvl.A_in is not None:
            rhs = np.where(np.isfinite(lvl.lb), 0, 1)
            blocks.append(("A_in", lambda L, rhs=rhs: np.where(rhs == 0, L.lb, L.ub), None))
        for name, value, _ in blocks:
            A = getattr(lvl, name)
            fd = np.column_stack([-(value(plus[j][k]) - value(minus[j][k])) / (2 * h)
                                  for j in range(prob.nx)])
            np.testing.assert_allclose(A, fd, atol=tol, rtol=tol, err_msg=f"level {k} {name}")
            checked += A.size
        if lvl.x_lb is not None:
            use_lb = np.isfinite(lvl.x_lb)
            finite = use_lb | np.isfinite(lvl.x_ub)
            for j in range(prob.nx):
                side = np.where(use_lb, plus[j][k].x_lb, plus[j][k].x_ub)[finite]
                side_m = np.where(use_lb, minus[j][k].x_lb, minus[j][k].x_ub)[finite]
                expect = np.zeros(prob.nx)
                expect[j] = 1.0
                np.testing.assert_allclose(-(side - side_m) / (2 * h), expect[finite], atol=tol)
            checked += int(finite.sum())
    assert checked > 0
    return levels


# --------------------------------------------------------------------------- row kinds

@pytest.fixture(scope="module")
def arm():
    h = hm.Hierarchy()
    q = h.variable("q", 2)
    target = h.parameter("target", 2)
    hmax = h.parameter("hmax")
    lo, hi = h.parameter("lo"), h.parameter("hi")
    h.add_level(hm.bounded(-2.0, q, 2.0), name="limits")                      # bounds
    h.add_level(q[1] >= lo, name="param bound")                               # one-sided bound
    h.add_level(fk2(q) == target, name="reach")                               # equality
    h.add_level(target == fk2(q), name="reach flipped")                       # param on the left
    h.add_level([fk2(q)[1] <= hmax, hmax >= fk2(q)[1]], name="height")        # one-sided, both ways
    h.add_level(hm.bounded(lo, q[0] * q[1], hi), name="product")              # two-sided, params
    h.add_level(q[0] == q[1], name="both sides")                              # variables, both sides
    h.add_level(q == 0, name="rest", weights=[4.0, 9.0])                      # weighted equality
    return h, h.compile()


PARAMS = {"target": np.array([1.2, 0.4]), "hmax": 0.3, "lo": -0.5, "hi": 0.25}


def test_row_kinds_hand_derived(arm):
    _, prob = arm
    u = np.array([0.7, -0.4])
    lv = {lvl.name: lvl for lvl in prob.linearize(u, PARAMS)}
    J, f = jac2_np(u), fk2_np(u)

    lim = lv["limits"]
    assert lim.A_eq is None and lim.A_in is None
    np.testing.assert_allclose(lim.x_lb, -2.0 - u)
    np.testing.assert_allclose(lim.x_ub, 2.0 - u)

    pb = lv["param bound"]
    np.testing.assert_allclose(pb.x_lb, [-INF, PARAMS["lo"] - u[1]])
    np.testing.assert_array_equal(pb.x_ub, [INF, INF])

    for name in ("reach", "reach flipped"):
        np.testing.assert_allclose(lv[name].A_eq, J, rtol=1e-14)
        np.testing.assert_allclose(lv[name].b_eq, PARAMS["target"] - f, rtol=1e-14)

    ht = lv["height"]
    np.testing.assert_allclose(ht.A_in, np.vstack([J[1], J[1]]), rtol=1e-14)
    np.testing.assert_array_equal(ht.lb, [-INF, -INF])
    np.testing.assert_allclose(ht.ub, [PARAMS["hmax"] - f[1]] * 2, rtol=1e-14)

    pr = lv["product"]
    np.testing.assert_allclose(pr.A_in, [[u[1], u[0]]], rtol=1e-14)
    np.testing.assert_allclose(pr.lb, [PARAMS["lo"] - u[0] * u[1]])
    np.testing.assert_allclose(pr.ub, [PARAMS["hi"] - u[0] * u[1]])

    bs = lv["both sides"]
    np.testing.assert_allclose(bs.A_eq, [[1.0, -1.0]])
    np.testing.assert_allclose(bs.b_eq, [-(u[0] - u[1])])

    rest = lv["rest"]                      # weights 4, 9 -> rows scaled by 2, 3
    np.testing.assert_allclose(rest.A_eq, np.diag([2.0, 3.0]))
    np.testing.assert_allclose(rest.b_eq, [-2.0 * u[0], -3.0 * u[1]])
    assert [lvl.name for lvl in prob.linearize(u, PARAMS)] == list(prob.level_names)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_row_kinds_finite_differences(arm, seed):
    _, prob = arm
    rng = np.random.default_rng(seed)
    fd_check(prob, rng.uniform(-1.5, 1.5, 2), PARAMS)


def test_linearize_returns_fresh_arrays(arm):
    _, prob = arm
    a = prob.linearize(np.array([0.1, 0.2]), PARAMS)
    kept = a[2].A_eq.copy()
    prob.linearize(np.array([1.0, -1.0]), PARAMS)
    np.testing.assert_array_equal(a[2].A_eq, kept)


def test_weighted_bound_stays_a_row_and_duplicates_merge_or_stay():
    h = hm.Hierarchy()
    q = h.variable("q", 2)
    p = h.parameter("p")
    h.add_level(hm.bounded(-1.0, q, 1.0), name="weighted", weights=4.0)
    h.add_level([q[0] >= -1.0, q[0] <= 2.0, q[0] <= 3.0, q[1] >= p, q[1] <= 1.0], name="mixed")
    prob = h.compile()
    u = np.array([0.25, -0.5])
    weighted, mixed = prob.linearize(u, {"p": -2.0})
    assert weighted.x_lb is None
    np.testing.assert_allclose(weighted.A_in, 2.0 * np.eye(2))
    np.testing.assert_allclose(weighted.lb, 2.0 * (-1.0 - u))
    np.testing.assert_allclose(weighted.ub, 2.0 * (1.0 - u))
    # q0 >= -1 and q0 <= 2 merge into one bound; q0 <= 3 stays a row; q1 >= p (a
    # parameter) does not merge with q1 <= 1, which stays a row
    np.testing.assert_allclose(mixed.x_lb, [-1.0 - u[0], -2.0 - u[1]])
    np.testing.assert_allclose(mixed.x_ub, [2.0 - u[0], INF])
    np.testing.assert_allclose(mixed.A_in, [[1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(mixed.ub, [3.0 - u[0], 1.0 - u[1]])


def test_matrix_parameters_and_stacked_variables():
    h = hm.Hierarchy()
    q = h.variable("q", 2)
    f = h.variable("force", 3)
    M = h.parameter("M", (3, 2))
    b = h.parameter("b", (3, 1))
    h.add_level(ca.mtimes(M, q) + f == b, name="balance")
    h.add_level(hm.bounded(0.0, f, 10.0), name="friction")
    prob = h.compile()
    assert (prob.nu, prob.nx) == (5, 5)
    assert prob.variables["force"].q == slice(2, 5)
    Mv = np.arange(6.0).reshape(3, 2)
    bv = np.array([1.0, -1.0, 2.0])
    u = np.array([0.5, -0.5, 1.0, 2.0, 3.0])
    eq, fr = prob.linearize(u, {"M": Mv, "b": bv})
    np.testing.assert_allclose(eq.A_eq, np.hstack([Mv, np.eye(3)]))
    np.testing.assert_allclose(eq.b_eq, bv - Mv @ u[:2] - u[2:])
    np.testing.assert_allclose(fr.x_lb, np.r_[-INF, -INF, -u[2:]])
    np.testing.assert_allclose(fr.x_ub, np.r_[INF, INF, 10.0 - u[2:]])
    assert prob.split(u)["force"].tolist() == [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(prob.stack({"q": u[:2], "force": u[2:]}), u)


# --------------------------------------------------------------------------- manifolds

def rotate2(c, dtheta):
    """Planar rotation stored as (cos, sin), rotated by dtheta."""
    cd, sd = ca.cos(dtheta), ca.sin(dtheta)
    return ca.vertcat(cd * c[0] - sd * c[1], sd * c[0] + cd * c[1])


def test_planar_rotation_variable():
    h = hm.Hierarchy()
    x = h.variable("x", 1)                                 # Euclidean, stacked first
    c = h.variable("heading", 2, tangent=1, integrate=rotate2)
    target = h.parameter("target", 2)
    h.add_level(hm.bounded(-1.0, x, 1.0), name="x limits")
    h.add_level(ca.vertcat(x + 2.0 * c[0], 2.0 * c[1]) == target, name="point")
    h.add_level(c[0] >= 0.5, name="cos")      # not a bound: c[0] is no tangent coordinate
    prob = h.compile()
    assert (prob.nu, prob.nx) == (3, 2)
    th = 0.8
    u = np.array([0.2, np.cos(th), np.sin(th)])
    params = {"target": np.array([1.0, 1.5])}
    lim, point, cos_lvl = prob.linearize(u, params)
    np.testing.assert_allclose(lim.x_lb, [-1.2, -INF])
    # d/d(dtheta) of 2 (cos, sin)(theta + dtheta) = 2 (-sin, cos)
    np.testing.assert_allclose(point.A_eq, [[1.0, -2.0 * np.sin(th)], [0.0, 2.0 * np.cos(th)]],
                               rtol=1e-14)
    np.testing.assert_allclose(point.b_eq, params["target"] - [0.2 + 2 * np.cos(th),
                                                               2 * np.sin(th)])
    assert cos_lvl.x_lb is None
    np.testing.assert_allclose(cos_lvl.A_in, [[0.0, -np.sin(th)]], rtol=1e-14)
    # integrate: stacked per variable
    np.testing.assert_allclose(prob.integrate(u, [0.5, 0.3]),
                               [0.7, np.cos(th + 0.3), np.sin(th + 0.3)], rtol=1e-14)
    fd_check(prob, u, params)


def quat_mul(a, b):
    w1, v1 = a[0], a[1:4]
    w2, v2 = b[0], b[1:4]
    return ca.vertcat(w1 * w2 - ca.dot(v1, v2), w1 * v2 + w2 * v1 + ca.cross(v1, v2))


def quat_integrate(q, w):
    """Right retraction q * normalise(1, w / 2) (finite derivatives at w = 0)."""
    d = ca.vertcat(1.0, w / 2)
    return quat_mul(q, d / ca.norm_2(d))


def quat_rotation_np(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quat_rotate(q, v):
    qv = ca.vertcat(0, v)
    conj = ca.vertcat(q[0], -q[1:4])
    return quat_mul(quat_mul(q, qv), conj)[1:4]


def skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def test_unit_quaternion_variable():
    h = hm.Hierarchy()
    q = h.variable("orientation", 4, tangent=3, integrate=quat_integrate)
    v = np.array([0.3, -0.2, 1.0])
    target = h.parameter("target", 3)
    h.add_level(quat_rotate(q, v) == target, name="pointing")
    prob = h.compile()
    rng = np.random.default_rng(4)
    qu = rng.standard_normal(4)
    qu /= np.linalg.norm(qu)
    params = {"target": np.array([0.0, 0.0, 1.0])}
    (lvl,) = prob.linearize(qu, params)
    R = quat_rotation_np(qu)
    # R(q * exp(w)) v = R (I + [w]x) v + O(w^2)  =>  J = -R [v]x
    np.testing.assert_allclose(lvl.A_eq, -R @ skew(v), atol=1e-13)
    np.testing.assert_allclose(lvl.b_eq, params["target"] - R @ v, atol=1e-13)
    moved = prob.integrate(qu, [0.1, -0.2, 0.3])
    assert np.linalg.norm(moved) == pytest.approx(1.0, abs=1e-14)
    fd_check(prob, qu, params)


def test_manifold_coordinates_moved_additively_become_bounds():
    """A free-flyer-like variable: (x, cos, sin) with integrate (x + dx, rotate): x is a bound."""
    def integrate(q, dv):
        return ca.vertcat(q[0] + dv[0], rotate2(q[1:3], dv[1]))

    h = hm.Hierarchy()
    q = h.variable("base", 3, tangent=2, integrate=integrate)
    h.add_level([hm.bounded(-1.0, q[0], 1.0), q[1] <= 0.9], name="limits")
    prob = h.compile()
    (lvl,) = prob.linearize(np.array([0.5, 1.0, 0.0]))
    np.testing.assert_allclose(lvl.x_lb, [-1.5, -INF])
    np.testing.assert_allclose(lvl.x_ub, [0.5, INF])
    np.testing.assert_allclose(lvl.A_in, [[0.0, 0.0]], atol=1e-15)   # d cos / d theta at 0


# --------------------------------------------------------------------------- with the solver

def _fk3(q):
    a = ca.cumsum(q)
    return ca.vertcat(ca.sum1(ca.cos(a)), ca.sum1(ca.sin(a)))


def _design_arm():
    """The DESIGN.md section 4 hierarchy on a 3-link arm; returns (prob, q)."""
    h = hm.Hierarchy()
    q = h.variable("q", 3)
    target = h.parameter("target", 2)
    h.add_level(hm.bounded(-2.0, q, 2.0), name="joint limits")
    h.add_level(_fk3(q) == target, name="reach")
    h.add_level(q == 0, name="rest")
    return h.compile(), q


def test_design_example_solves():
    """The DESIGN.md section 4 hierarchy on a 3-link arm: a Gauss-Newton loop reaches the target."""
    prob, q = _design_arm()
    fk3 = _fk3
    u = np.array([0.3, 0.3, 0.3])
    params = {"target": [2.5, 1.0]}
    for _ in range(30):
        res = solve(prob.linearize(u, params))
        u = prob.integrate(u, 0.5 * res.x if np.abs(res.x).max() > 0.5 else res.x)
    np.testing.assert_allclose(np.asarray(ca.evalf(ca.substitute(fk3(q), q, u))).ravel(),
                               params["target"], atol=1e-8)
    assert np.all(np.abs(u) <= 2.0 + 1e-9)


def test_solve_and_controller_delegate_to_s_hlsp():
    """prob.solve / prob.controller (DESIGN section 4) on a reachable 3-link target."""
    prob, q = _design_arm()
    fk3 = _fk3
    params = {"target": [2.0, 1.0]}
    res = prob.solve(np.array([0.3, 0.3, 0.3]), params)
    assert res.levels[1].residual_norm < 1e-8
    ctrl = prob.controller(trust_radius=0.2)
    u = np.array([0.3, 0.3, 0.3])
    for _ in range(60):
        u = ctrl.step(u, params)
    assert ctrl.last is not None
    np.testing.assert_allclose(u, res.u, atol=1e-6)
