"""Second-order S-HLSP (issue 13): curvature, convergence where a level cannot be met,
the stopping test, and real-time adaptation across changing parameters.

Every answer is checked against an independent one: finite differences for the
generated Hessians, cascades of IPOPT NLPs (tests/ipopt_reference.py, started at our
answer: a local lexicographic optimum admits no improvement) for converge mode, and a
simulated plant for the MPC loop.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import cartpole_family as cp
import hlsp_model as hm
from ipopt_reference import ipopt_cascade, lex_compare
from solver import Level
from solver.sequential import (Controller, CurvatureWeights, TrustRegion, UnmetLevelWarning,
                               reduction_ratio, solve_sequential)

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- curvature

def rotate2(c, dtheta):
    cd, sd = ca.cos(dtheta), ca.sin(dtheta)
    return ca.vertcat(cd * c[0] - sd * c[1], sd * c[0] + cd * c[1])


def _curvy(manifold: bool):
    h = hm.Hierarchy()
    q = h.variable("q", 3)
    target = h.parameter("target", 2)
    a = ca.cumsum(q)
    tip = ca.vertcat(ca.sum1(ca.cos(a)), ca.sum1(ca.sin(a)))
    h.add_level([tip[1] <= 1.2, hm.bounded(-0.5, q[0] * q[1], target[0])], name="height")
    rows = [tip == target]
    if manifold:
        hd = h.variable("heading", 2, tangent=1, integrate=rotate2)
        rows.append(hd == ca.vertcat(ca.cos(a[2]), ca.sin(a[2])))
    h.add_level(rows, name="reach", weights=[1.0, 4.0] + ([2.0, 2.0] if manifold else []))
    h.add_level(q == 0, name="rest")
    return h.compile(codegen=False)


def _row_values(prob, u, params):
    """phi (weighted row values) up to constants, per level: -b_eq and -lb (finite lo)."""
    out = []
    for lvl in prob.linearize(u, params):
        eq = None if lvl.b_eq is None else -np.asarray(lvl.b_eq)
        ineq = None if lvl.A_in is None else -np.where(np.isfinite(lvl.lb), lvl.lb, lvl.ub)
        out.append((eq, ineq))
    return out


def _fd_hessian(fun, n, eps=1e-4):
    H = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            ei, ej = np.eye(n)[i] * eps, np.eye(n)[j] * eps
            H[i, j] = (fun(ei + ej) - fun(ei - ej) - fun(ej - ei) + fun(-ei - ej)) / (4 * eps ** 2)
    return H


def test_weighted_row_hessians_match_finite_differences_through_the_retraction():
    """``sum_i a_i grad^2 phi_i`` in the tangent step, a manifold variable included."""
    prob = _curvy(manifold=True)
    params = {"target": [1.5, 1.0]}
    u = np.array([0.3, -0.2, 0.5, np.cos(0.4), np.sin(0.4)])
    rng = np.random.default_rng(1)
    levels = prob.linearize(u, params)
    w = CurvatureWeights.zeros(levels)
    for k, lvl in enumerate(levels):
        if lvl.A_eq is not None:
            w.eq[k] = rng.standard_normal(lvl.A_eq.shape[0])
        if lvl.A_in is not None:
            w.ineq[k] = rng.standard_normal(lvl.A_in.shape[0])

    def value(dx):
        rows = _row_values(prob, prob.integrate(u, dx), params)
        return sum(float(a @ v) for k, (ev, iv) in enumerate(rows)
                   for a, v in ((w.eq[k], ev), (w.ineq[k], iv)) if a is not None)

    H = prob.curvature(u, params, w)
    np.testing.assert_allclose(H, H.T)
    np.testing.assert_allclose(H, _fd_hessian(value, prob.nx), atol=2e-6)


def test_optimal_set_curvature_matches_finite_differences():
    """The Hessian of ``sum_i r_i (J_i v)`` (third derivatives of the rows)."""
    prob = _curvy(manifold=False)
    params = {"target": [2.5, 1.0]}
    u = np.array([0.3, -0.2, 0.5])
    v = np.array([0.7, -1.1, 0.4])
    levels = prob.linearize(u, params)
    w = CurvatureWeights.zeros(levels)
    w.eq_select[1] = np.array([1.0, -0.5])       # the reach rows, weighted
    w.direction[1] = v

    def value(dx):
        lvl = prob.linearize(u + dx, params)[1]
        r = -np.asarray(lvl.b_eq)                 # sqrt(w) (f - target)
        return float((w.eq_select[1] * r) @ (lvl.A_eq @ v))

    np.testing.assert_allclose(prob.curvature(u, params, w), _fd_hessian(value, 3), atol=2e-6)


# ----------------------------------------------------------------------------- the Panda

PANDA = None


def _panda():
    global PANDA
    if PANDA is None:
        import sys
        sys.path.insert(0, str(ROOT / "examples"))
        pc = pytest.importorskip("panda_converge")
        from hlsp_model.robot import RobotModelNotFoundError
        try:
            robot, q_ready = pc.load_panda()
        except RobotModelNotFoundError:
            pytest.skip("example-robot-data not installed (the Panda)")
        PANDA = (pc, robot, q_ready, pc.build(robot, q_ready, codegen=False),
                 pc.residual_function(robot, q_ready))
    return PANDA


#: half-width (rad) of the box around our answer in which IPOPT looks for a better point
LOCAL = 0.05


def _panda_reference(pc, robot, residuals, q_start, target):
    """An IPOPT cascade (residual vectors kept) started at ``q_start`` and confined to a
    box of half-width LOCAL around it (a local lexicographic optimum admits no better
    point nearby; unconfined, the orientation NLP, which keeps the position residual
    *vector*, may move to another basin where that vector is reached at a point where
    the position is not optimal, and report an orientation no local method can reach)."""
    q = ca.SX.sym("q", robot.nq)
    r = residuals(q, ca.DM(target))
    levels = [[(r[k][i], 0.0, 0.0) for i in range(r[k].numel())] for k in range(3)]
    lo = np.maximum(robot.lower_position_limit, q_start - LOCAL)
    hi = np.minimum(robot.upper_position_limit, q_start + LOCAL)
    return ipopt_cascade(q, levels, lo, hi, [q_start])


def _norms(residuals, q, target):
    return np.array([float(np.linalg.norm(np.array(v))) for v in residuals(q, target)])


def test_panda_out_of_reach_converges_to_a_lexicographic_optimum():
    """Issue 13: joint limits > hand position (1.2 m away) > hand pointing down > posture.

    Converge mode stops with status "converged" within 30 iterations, and an IPOPT
    cascade started at the answer improves neither the position (1e-6 m) nor the
    orientation (1e-4 rad) nearby; a point where the first-order stopping test passes
    but the orientation could still improve fails this.
    """
    pc, robot, _, prob, residuals = _panda()
    res = prob.solve(pc.Q_START, {"target": pc.OUT_OF_REACH}, max_iter=100)
    assert res.status == "converged" and res.iterations <= 30, (res.status, res.iterations)
    assert res.second_order
    assert np.all(res.u >= robot.lower_position_limit - 1e-12)
    assert np.all(res.u <= robot.upper_position_limit + 1e-12)
    ours = _norms(residuals, res.u, pc.OUT_OF_REACH)
    ref = _panda_reference(pc, robot, residuals, res.u, pc.OUT_OF_REACH)
    theirs = np.sqrt(ref.f)
    assert theirs[0] >= ours[0] - 1e-6, (ours, theirs)          # m
    assert theirs[1] >= ours[1] - 1e-4, (ours, theirs)          # rad
    # the hand stops short by at least the distance beyond the arm's reach
    assert ours[0] > 0.2


def test_panda_first_order_reproduces_todays_behaviour():
    """second_order=False is Gauss-Newton throughout: it does not converge there."""
    pc, _, _, prob, _ = _panda()
    res = prob.solve(pc.Q_START, {"target": pc.OUT_OF_REACH}, max_iter=100, second_order=False)
    assert res.status == "max_iter"
    assert not res.second_order and all(h.newton_levels == () for h in res.history)


def test_panda_reachable_stays_fast_and_first_order_where_levels_are_met():
    """A reachable target: converged in about as few iterations as first order, equal to
    IPOPT, and the levels that are met never get a second-order model."""
    pc, robot, _, prob, residuals = _panda()
    first = prob.solve(pc.Q_START, {"target": pc.REACHABLE}, max_iter=100, second_order=False)
    res = prob.solve(pc.Q_START, {"target": pc.REACHABLE}, max_iter=100)
    assert first.status == res.status == "converged"
    assert res.iterations <= first.iterations + 2
    assert all(not {1, 2} & set(h.newton_levels) for h in res.history)
    ours = _norms(residuals, res.u, pc.REACHABLE)
    assert ours[0] < 1e-9 and ours[1] < 1e-9
    ref = _panda_reference(pc, robot, residuals, res.u, pc.REACHABLE)
    assert np.sqrt(ref.f[2]) >= ours[2] - 1e-6


def test_restarting_at_an_optimum_stops_at_once_without_shrinking_the_radius():
    """The stopping test rounding cannot defeat: started at the answer, converge mode stops
    within two iterations, rejects no step and keeps its radius."""
    pc, _, _, prob, _ = _panda()
    params = {"target": pc.OUT_OF_REACH}
    first = prob.solve(pc.Q_START, params, max_iter=100)
    res = prob.solve(first.u, params, max_iter=100, trust_radius=0.3)
    assert res.status == "converged" and res.iterations <= 2
    assert all(h.accepted for h in res.history)
    assert all(h.radius == 0.3 for h in res.history)
    np.testing.assert_allclose(res.u, first.u, atol=1e-7)


# ----------------------------------------------------------------------------- floating base

@pytest.fixture(scope="module")
def floating_base():
    """Pinocchio's sample humanoid (free flyer): joint limits > both feet fixed > CoM in
    the feet's area > right hand at an out-of-reach target > posture."""
    import sys
    sys.path.insert(0, str(ROOT / "examples"))
    from humanoid_common import load_humanoid, support_box
    from hlsp_model.robot import frame_pose_task, frame_position_task

    hum = load_humanoid("sample")           # the humanoid scenarios' setup, soles at z = 0
    robot, q0 = hum.robot, hum.q0
    placement = hum.placement
    feet = (hum.left_foot, hum.right_foot)
    com_lo, com_hi = support_box(hum, q0)
    hand = hum.right_hand
    # 1.5 times the stretch scenario's target offset: out of reach with the feet fixed
    goal = placement(q0, hand).translation + hum.size * 1.5 * np.array([0.25, -0.55, 0.55])
    h = hm.Hierarchy()
    q = h.variable("q", robot.nq, tangent=robot.nv, integrate=robot.integrate)
    lo, hi = robot.lower_position_limit, robot.upper_position_limit
    limited = [i for i in range(robot.nq) if np.isfinite(lo[i]) or np.isfinite(hi[i])]
    h.add_level(hm.bounded(lo[limited], q[limited], hi[limited]), name="joint limits")
    h.add_level([frame_pose_task(robot, q, f, placement(q0, f)) for f in feet], name="feet")
    h.add_level(hm.bounded(com_lo, robot.com(q)[:2], com_hi), name="CoM")
    h.add_level(frame_position_task(robot, q, hand, goal), name="right hand")
    h.add_level(robot.configuration_error(q, q0) == 0, name="posture")
    return hum, h.compile(codegen=False), goal, (com_lo, com_hi)


@pytest.mark.parametrize("max_iter", [6, 15])
def test_floating_base_stopped_early_keeps_the_higher_levels(floating_base, max_iter):
    """Stopped by max_iter far from convergence (the last step drifted off the feet's
    curved constraint set, by up to 1e-2 at the CoM before the repair at exit): the
    returned point still holds the feet and the CoM, and no level is reported unmet."""
    hum, prob, goal, _ = floating_base
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnmetLevelWarning)
        res = prob.solve(hum.q0, None, max_iter=max_iter)
    assert res.status == "max_iter" and res.unmet == []
    assert res.levels[1].residual_norm < 1e-8 and res.levels[2].residual_norm < 1e-8


def test_floating_base_out_of_reach_converges_to_a_lexicographic_optimum(floating_base):
    """Converged, and an IPOPT cascade (unit quaternion and feet as hard constraints)
    started at the answer, within 0.05 of it, improves neither the hand (1e-6 m) nor
    the levels above."""
    from hlsp_model.robot import orientation_error

    hum, prob, goal, (com_lo, com_hi) = floating_base
    robot, q0, placement = hum.robot, hum.q0, hum.placement
    feet, hand = (hum.left_foot, hum.right_foot), hum.right_hand
    lo, hi = robot.lower_position_limit, robot.upper_position_limit
    # 96 iterations with the numpy solver and with the compiled core (which passes
    # transposes as views, so that BLAS rounds as in numpy); the HLSPs on the way are
    # ill-conditioned (Newton curvatures down to 1e-4): answers that agree to 1e-9 in f
    # but 2 % in x (a copied transpose: another gemv kernel) sent the iteration along
    # another path to the same optimum, in 159 to 308 iterations
    res = prob.solve(q0, None, max_iter=300)
    assert res.status == "converged", res.message
    assert res.levels[1].residual_norm < 1e-8 and res.levels[2].residual_norm < 1e-8
    ours = res.levels[3].residual_norm
    assert ours > 0.1                                      # out of reach
    assert np.linalg.norm(res.u[3:7]) == pytest.approx(1.0, abs=1e-12)
    # the independent check
    x = ca.SX.sym("q", robot.nq)
    rows = [[(ca.sumsqr(x[3:7]), 1.0, 1.0)]]
    for f in feet:
        R, p = robot.frame_placement(x, f)
        M = placement(q0, f)
        e = orientation_error(R, ca.DM(M.rotation))
        rows[0] += [(p[i], M.translation[i], M.translation[i]) for i in range(3)]
        rows[0] += [(e[i], 0.0, 0.0) for i in range(3)]
    c = robot.com(x)
    rows.append([(c[i], com_lo[i], com_hi[i]) for i in range(2)])
    p_hand = robot.frame_placement(x, hand)[1]
    rows.append([(p_hand[i], goal[i], goal[i]) for i in range(3)])
    box = np.where(np.isfinite(lo), lo, -np.inf), np.where(np.isfinite(hi), hi, np.inf)
    ref = ipopt_cascade(x, rows, np.maximum(box[0], res.u - 0.05),
                        np.minimum(box[1], res.u + 0.05), [res.u])
    assert ref.f[0] < 1e-16 and ref.f[1] < 1e-16
    assert np.sqrt(ref.f[2]) >= ours - 1e-6, (ours, np.sqrt(ref.f[2]))


# ----------------------------------------------------------------------------- cart-pole

STEPS = 20                  # shooting intervals in the tests (n = 104); the example uses 40


@pytest.fixture(scope="module")
def cartpole():
    return cp.build(STEPS)


def test_cartpole_converges_with_dynamics_met_and_matches_ipopt(cartpole):
    """Prioritised optimal control: converged, the dynamics met to 1e-9, and IPOPT
    cascades from our answer and from the linear guess find nothing better."""
    guess = cp.linear_guess(STEPS)
    res = cartpole.solve(guess, {"x0": np.zeros(4)}, max_iter=100, trust_radius=0.3,
                         trust_scale=cp.trust_scale(STEPS))
    assert res.status == "converged", res.message
    f = cp.level_objectives(res.u)                    # by numpy, independently
    assert np.sqrt(f[0]) < 1e-9 and np.sqrt(f[1]) < 1e-9
    for start in (res.u, guess):
        ref = cp.reference([start])
        assert lex_compare(f, ref.f, 1e-6) <= 0, (f, ref.f)


def test_unmet_level_is_reported():
    """max_iter at a point whose first level the last HLSP could meet: a warning and
    ``res.unmet`` name it."""
    def linearize(u):
        x = u[0]
        return [Level(A_eq=np.array([[2 * x]]), b_eq=[4.0 - x * x], name="x^2 = 4"),
                Level(A_eq=np.eye(1), b_eq=[-x], name="small")]

    with pytest.warns(UnmetLevelWarning, match="x\\^2 = 4"):
        res = solve_sequential(linearize, lambda u, d: u + d, np.array([1.0]), 1, max_iter=1,
                               trust_region=TrustRegion(radius=2.0, max_radius=2.0))
    assert res.status == "max_iter" and res.unmet == ["x^2 = 4"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ok = solve_sequential(linearize, lambda u, d: u + d, np.array([1.0]), 1, max_iter=50)
    assert ok.success and ok.unmet == []


def _mpc(ctrl_step, prob, ticks=60, push_tick=30, push=2.0):
    """Swing up (plan by converge mode), then one real-time step per tick with the
    measured state as parameter; the pole's rate jumps by ``push`` rad/s at a tick."""
    dt = cp.T / STEPS
    plan = prob.solve(cp.linear_guess(STEPS), {"x0": np.zeros(4)}, max_iter=100,
                      trust_radius=0.3, trust_scale=cp.trust_scale(STEPS))
    z, state, radii = plan.u, np.zeros(4), []
    for tick in range(ticks):
        z_next, radius = ctrl_step(z, state)
        _, inputs = cp.split(z_next)
        state = cp.simulate(state, inputs[0], dt)
        if tick == push_tick:
            state = state + np.array([0.0, 0.0, 0.0, push])
        z = cp.shift(z_next, state)
        radii.append(radius)
    return np.array(radii), state


def test_mpc_survives_a_push_with_the_radius_above_its_floor(cartpole):
    """Issue 13: the ratio compares the previous step's prediction with the objectives at
    the point it returned under its own parameters, so a new measurement (or the shifted
    horizon) does not look like model error; one radius covers N, m and rad/s through
    per-variable scales."""
    ctrl = cartpole.controller(trust_region=TrustRegion(radius=0.3, max_radius=1.0),
                               trust_scale=cp.trust_scale(STEPS))

    def step(z, state):
        z_next = ctrl.step(z, {"x0": state})
        return z_next, ctrl.last.radius

    radii, state = _mpc(step, cartpole)
    assert radii.min() >= 0.3 and radii.max() <= 1.0
    assert abs(state[1] - np.pi) < 0.1 and abs(state[3]) < 0.5, state    # upright again


def test_mpc_with_the_old_ratio_rule_lets_the_radius_collapse(cartpole):
    """The same loop when the ratio compares residuals across changed parameters (the
    numeric Controller told nothing): the radius falls to its floor and the pole falls."""
    params = {"x0": np.zeros(4)}
    scale = tuple(hm.sequential.trust_scale_vector(cartpole, cp.trust_scale(STEPS)))
    ctrl = Controller(lambda u: cartpole.linearize(u, params), cartpole.integrate, cartpole.nx,
                      TrustRegion(radius=0.3, max_radius=1.0, scale=scale))

    def step(z, state):
        params["x0"] = state
        return ctrl.step(z), ctrl.last.radius

    radii, state = _mpc(step, cartpole)
    assert radii.min() <= 1e-6
    assert abs(state[1] - np.pi) > 0.5


# ----------------------------------------------------------------------------- options

def _arm():
    """The README quickstart's arm (tests/test_trust_region.py)."""
    from test_trust_region import planar_arm
    return planar_arm()


def test_trust_scale_bounds_every_coordinate():
    prob = _arm()
    scale = np.array([1.0, 0.5, 0.1])
    ctrl = prob.controller(trust_radius=0.2, trust_scale=scale)
    q = np.array([0.1, 0.2, 0.3])
    steps = []
    for _ in range(40):
        q_next = ctrl.step(q, {"target": [1.0, 2.5]})
        steps.append(np.abs(q_next - q))
        q = q_next
    steps = np.array(steps)
    assert np.all(steps <= 0.2 * scale + 1e-12)
    assert np.any(steps[:, 2] > 0.9 * 0.2 * 0.1)     # the tight coordinate is the limit
    by_name = prob.controller(trust_radius=0.2, trust_scale={"q": scale})
    assert by_name.trust_region.scale == tuple(scale)
    with pytest.raises(ValueError, match="unknown variable"):
        prob.controller(trust_scale={"nope": 1.0})
    with pytest.raises(ValueError, match="positive"):
        prob.controller(trust_scale={"q": [1.0, 0.0, 1.0]})


def test_warm_start_option_of_prob_solve():
    prob = _arm()
    params = {"target": [1.0, 2.5]}
    warm = prob.solve([0.1, 0.2, 0.3], params, max_iter=200, tol=1e-10, trust_radius=0.3)
    cold = prob.solve([0.1, 0.2, 0.3], params, max_iter=200, tol=1e-10, trust_radius=0.3,
                      warm_start=False)
    assert warm.success and cold.success
    np.testing.assert_allclose(warm.f, cold.f, rtol=1e-8, atol=1e-12)
    assert all(h.hlsp.warm_start is not None for h in cold.history)


def test_real_time_second_order_option():
    """prob.controller(second_order=True): the unreachable target gets its Newton model
    (multiplier-weighted curvature of the height limit), steps stay within the bound,
    and the arm ends at the converge-mode optimum."""
    prob = _arm()
    params = {"target": [1.0, 2.5]}
    ctrl = prob.controller(trust_region=TrustRegion(radius=0.05, max_radius=0.5),
                           second_order=True)
    q = np.array([0.1, 0.2, 0.3])
    used = set()
    for _ in range(200):
        q_next = ctrl.step(q, params)
        assert np.max(np.abs(q_next - q)) <= ctrl.last.radius * (1 + 1e-9)
        used |= set(ctrl.last.newton_levels)
        q = q_next
    assert 2 in used
    ref = prob.solve([0.1, 0.2, 0.3], params, max_iter=200, tol=1e-10, trust_radius=0.3)
    np.testing.assert_allclose(prob.objectives(q, params), ref.f, rtol=1e-6, atol=1e-9)


def test_changed_parameters_are_judged_or_skipped():
    prob = _arm()
    q = np.array([0.1, 0.2, 0.3])
    for check in ("evaluate", "skip"):
        ctrl = prob.controller(trust_radius=0.05, ratio_check=check)
        u = q.copy()
        for k in range(6):
            u = ctrl.step(u, {"target": [1.0, 2.5 + 0.01 * k]})
            if k:
                assert ctrl.last.ratio_skipped == (check == "skip")
                assert (ctrl.last.ratio is None) == (check == "skip")
    with pytest.raises(ValueError, match="ratio_check"):
        prob.controller(ratio_check="never")


def test_reduction_ratio_at_rounding_level():
    """Changes of the rounding level of a level neither decide nor reject."""
    f = np.array([1e-3, 2.0, 5.0])
    # the top level moves by 1e-16 (rounding) while the next one is predicted to gain
    ratio, k = reduction_ratio(f, f - [0.0, 0.5, 0.1], f - [-1e-16, 0.45, 0.2])
    assert k == 1 and ratio == pytest.approx(0.9)
    # everything at rounding level: no ratio (the radius is kept)
    assert reduction_ratio(f, f - 1e-13, f + 1e-13) == (None, None)
    # a prediction barely above rounding with a rounding-level outcome passes the
    # decision on to the next level
    ratio, k = reduction_ratio(f, f - [2e-12, 0.5, 0.0], f - [-1e-13, 0.5, 0.0])
    assert k == 1 and ratio == pytest.approx(1.0)
    # a real loss above the deciding level still rejects
    ratio, _ = reduction_ratio(f, f - [0.0, 0.5, 0.0], f - [-0.1, 0.5, 0.0])
    assert ratio == -np.inf
