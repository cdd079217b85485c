"""S-HLSP through the front end: the planar arm written as CasADi expressions.

Same hierarchy as tests/test_sequential.py (there with hand-written numpy Jacobians),
here declared with hlsp_model and solved with ``prob.solve`` / ``prob.controller``,
checked against the IPOPT reference of that module (the best of several cascades).
"""

import casadi as ca
import numpy as np
import pytest

import hlsp_model as hm
from test_sequential import (H_MAX, Q_HI, Q_LO, Q_REST, STARTS, TARGET, arm_objectives,
                             assert_reaches_reference)


def planar_arm(contradictory_level1: bool = False):
    h = hm.Hierarchy()
    q = h.variable("q", 3)
    target = h.parameter("target", 2)
    h_max = h.parameter("h_max", 1)
    a = ca.cumsum(q)
    tip = ca.vertcat(ca.sum1(ca.cos(a)), ca.sum1(ca.sin(a)))
    limits = [hm.bounded(Q_LO, q, Q_HI)]
    if contradictory_level1:
        limits += [tip[1] >= 1.4, tip[1] <= 1.0]
    h.add_level(limits, name="joint limits")
    h.add_level(tip[1] <= h_max, name="height")
    h.add_level(tip == target, name="target")
    h.add_level(q == Q_REST, name="posture")
    return h.compile(codegen=False)


PARAMS = {"target": TARGET, "h_max": H_MAX}


def test_joint_limits_become_bounds():
    levels = planar_arm().linearize(STARTS[0], PARAMS)
    assert levels[0].x_lb is not None and levels[0].A_in is None
    np.testing.assert_allclose(levels[0].x_lb, Q_LO - STARTS[0])


@pytest.mark.parametrize("second_order", [True, False], ids=["second order", "first order"])
@pytest.mark.parametrize("q0", STARTS)
def test_prob_solve_reaches_the_ipopt_cascade(q0, second_order):
    """The target above the height limit cannot be met: second order (the default) gives
    it its Newton model; first order (Gauss-Newton) converges here too."""
    prob = planar_arm()
    res = prob.solve(q0, PARAMS, max_iter=200, tol=1e-10, trust_radius=0.3,
                     second_order=second_order)
    assert res.success, res.status
    assert res.second_order == second_order
    assert [lv.name for lv in res.levels] == ["joint limits", "height", "target", "posture"]
    f = arm_objectives(res.u)
    np.testing.assert_allclose([lv.residual_norm ** 2 for lv in res.levels], [0.0, *f], atol=1e-9)
    # the best of IPOPT cascades from several starts (cached: test_sequential asks the same)
    assert_reaches_reference(res.u, q0)


def test_controller_steps_and_keeps_diagnostics():
    prob = planar_arm()
    ctrl = prob.controller(trust_radius=0.05)
    q = STARTS[0].copy()
    for _ in range(300):
        q_next = ctrl.step(q, PARAMS)
        assert np.max(np.abs(q_next - q)) <= ctrl.last.radius * (1 + 1e-9)
        q = q_next
    ref = prob.solve(STARTS[0], PARAMS, max_iter=300, tol=1e-10, trust_radius=0.3)
    np.testing.assert_allclose(arm_objectives(q), arm_objectives(ref.u), rtol=1e-6, atol=1e-9)
    last = ctrl.last
    assert last.f.shape == (4,) and last.hlsp_iterations >= 0 and last.solve_time > 0
    # the same run without the warm start ends at the same posture
    cold = prob.controller(trust_radius=0.05, warm_start=False)
    q_cold = STARTS[0].copy()
    for _ in range(300):
        q_cold = cold.step(q_cold, PARAMS)
    np.testing.assert_allclose(arm_objectives(q_cold), arm_objectives(q), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("second_order", [False, True])
def test_warm_up_leaves_the_controller_as_it_was(second_order):
    """A warm-up tick (before the loop, or in the middle of it at another point and
    with other parameters) changes nothing the next ticks see: the same steps, radii and
    warm starts as a controller that never warmed up."""
    prob = planar_arm()
    tr = hm.TrustRegion(radius=0.05, max_radius=0.5)   # an adapting radius: state matters
    a = prob.controller(trust_region=tr, second_order=second_order)
    b = prob.controller(trust_region=tr, second_order=second_order)
    t = a.warm_up(STARTS[1], {"target": [0.3, 1.2], "h_max": 2.0})
    assert t > 0 and a.last is None and a.radius == b.radius
    qa = qb = STARTS[0].copy()
    for k in range(12):
        if k == 5:
            a.warm_up(STARTS[1], {"target": [0.3, 1.2], "h_max": 2.0})
        qa, qb = a.step(qa, PARAMS), b.step(qb, PARAMS)
        assert np.array_equal(qa, qb), k
        assert a.last.radius == b.last.radius and a.last.ratio == b.last.ratio, k
        assert a.last.hlsp_iterations == b.last.hlsp_iterations, k
    assert a.last.radius != 0.05   # the radius did adapt in this run


def test_infeasible_level1_inequalities_front_end():
    prob = planar_arm(contradictory_level1=True)
    res = prob.solve(STARTS[0], {"target": TARGET, "h_max": 10.0}, max_iter=300, tol=1e-10,
                     trust_radius=0.3)
    assert res.success
    assert res.levels[0].residual_norm ** 2 == pytest.approx(0.08, rel=1e-6)
    a = np.cumsum(res.u)
    assert np.sin(a).sum() == pytest.approx(1.2, abs=1e-6)
    assert np.cos(a).sum() == pytest.approx(TARGET[0], abs=1e-6)


def test_unreachable_target_stretched_arm():
    prob = planar_arm()
    params = {"target": [10.0, 0.0], "h_max": 10.0}
    ctrl = prob.controller(trust_radius=0.1)
    q = np.array([0.2, -0.1, 0.1])
    for _ in range(200):
        q_next = ctrl.step(q, params)
        assert np.all(np.isfinite(q_next)) and np.max(np.abs(q_next - q)) <= 1.0
        q = q_next
    a = np.cumsum(q)
    np.testing.assert_allclose([np.cos(a).sum(), np.sin(a).sum()], [3.0, 0.0], atol=1e-3)
