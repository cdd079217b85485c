"""S-HLSP (solver.sequential) on a nonlinear planar arm, checked against an IPOPT cascade.

The arm has three links of length 1, joint limits, an end-effector height limit, an
end-effector target that conflicts with it and a posture task. The Jacobians are written
by hand here (numpy); the reference is the best of several cascades of NLPs through
casadi.nlpsol (IPOPT), level k minimised with the levels above kept at their optimum
(tests/ipopt_reference.py).
"""

from functools import lru_cache

import casadi as ca
import numpy as np
import pytest

from ipopt_reference import ipopt_cascade, lex_compare, starts_around
from solver import Level, solve
from solver.sequential import (Controller, TrustRegion, adapt_radius, reduction_ratio,
                               solve_sequential, with_trust_region)

Q_LO = np.array([-2.5, -2.5, -2.5])
Q_HI = np.array([2.5, 2.5, 2.5])
H_MAX = 1.5
TARGET = np.array([1.0, 2.5])       # above the height limit: level 2 conflicts with level 3
Q_REST = np.array([0.3, 0.3, 0.3])


def fk(q):
    a = np.cumsum(q)
    return np.array([np.cos(a).sum(), np.sin(a).sum()])


def jac(q):
    a = np.cumsum(q)
    J = np.zeros((2, 3))
    for j in range(3):
        J[0, j] = -np.sin(a[j:]).sum()
        J[1, j] = np.cos(a[j:]).sum()
    return J


def arm_levels(target=TARGET, h_max=H_MAX, extra_level1=None):
    def linearize(q):
        p, J = fk(q), jac(q)
        levels = [Level(x_lb=Q_LO - q, x_ub=Q_HI - q, name="joint limits")]
        if extra_level1 is not None:
            levels[0] = extra_level1(q, p, J, levels[0])
        levels += [Level(A_in=J[1:2], ub=[h_max - p[1]], name="height"),
                   Level(A_eq=J, b_eq=target - p, name="target"),
                   Level(A_eq=np.eye(3), b_eq=Q_REST - q, name="posture")]
        return levels
    return linearize


def retract(q, dq):
    return q + dq


@lru_cache(maxsize=None)
def _arm_reference(q0: tuple, target: tuple, h_max: float, keep: str):
    q = ca.SX.sym("q", 3)
    a = ca.cumsum(q)
    p = ca.vertcat(ca.sum1(ca.cos(a)), ca.sum1(ca.sin(a)))
    levels = [[(p[1], -np.inf, h_max)],
              [(p[0], target[0], target[0]), (p[1], target[1], target[1])],
              [(q[i], Q_REST[i], Q_REST[i]) for i in range(3)]]
    return ipopt_cascade(q, levels, Q_LO, Q_HI, starts_around(np.array(q0), Q_LO, Q_HI), keep=keep)


def arm_reference(q0, target=TARGET, h_max=H_MAX, keep="residual"):
    """Lexicographic optimum (height, target, posture) by IPOPT cascades from q0, three
    fixed-seed perturbations of it and q = 0, the best kept (tests/ipopt_reference.py);
    cached: both S-HLSP test modules ask for the same starts."""
    return _arm_reference(tuple(np.asarray(q0, float)), tuple(np.asarray(target, float)),
                          float(h_max), keep)


def assert_reaches_reference(u, q0):
    """The objectives (height, target, posture) at ``u`` equal the best IPOPT cascade's
    (residuals kept: exact to ~1e-9 here) and no cascade keeping the levels' values (the
    general definition of the optimal sets, accurate to ~1e-6 at this tangency) is
    lexicographically better."""
    f = arm_objectives(u)
    exact = arm_reference(q0)
    assert lex_compare(f, exact.f, 1e-6) == 0, (
        f"S-HLSP from {q0}: f = {f.tolist()}, the IPOPT cascades' best {exact.f.tolist()}")
    general = arm_reference(q0, keep="value")
    assert lex_compare(f, general.f, 1e-5) <= 0, (
        f"S-HLSP from {q0}: f = {f.tolist()}, IPOPT (values kept) {general.f.tolist()}")


def arm_objectives(q, target=TARGET, h_max=H_MAX):
    p = fk(q)
    return np.array([max(p[1] - h_max, 0.0) ** 2, float(np.sum((p - target) ** 2)),
                     float(np.sum((q - Q_REST) ** 2))])


STARTS = [np.array([0.1, 0.2, 0.3]), np.array([1.0, -0.5, 0.8]), np.array([-0.5, 1.5, -1.0])]


@pytest.mark.parametrize("q0", STARTS)
def test_converge_mode_reaches_the_ipopt_cascade(q0):
    res = solve_sequential(arm_levels(), retract, q0, 3, max_iter=200, tol=1e-10,
                           trust_region=0.3)
    assert res.success, res.status
    assert np.all(res.u >= Q_LO - 1e-9) and np.all(res.u <= Q_HI + 1e-9)
    assert res.f[0] <= 1e-20                      # level 1 (bounds) is met
    np.testing.assert_allclose(res.f[1:], arm_objectives(res.u), rtol=1e-9, atol=1e-12)
    # nonconvex: the reference is the best of IPOPT cascades from several starts
    assert_reaches_reference(res.u, q0)


def test_reference_rejects_a_worse_posture_with_the_same_tip():
    """The check can fail: the mirror image of the reference optimum about the line from
    the base to the tip reaches the same tip (height and target unchanged) with a worse
    posture, and is rejected at the lowest level."""
    u = arm_reference(STARTS[0]).x
    p = fk(u)
    angles = 2 * np.arctan2(p[1], p[0]) - np.cumsum(u)
    mirror = np.angle(np.exp(1j * np.diff(np.r_[0.0, angles])))   # wrapped to (-pi, pi]
    assert np.all(np.abs(mirror) <= Q_HI)
    np.testing.assert_allclose(fk(mirror), p, atol=1e-12)
    assert arm_objectives(mirror)[2] > arm_objectives(u)[2] + 1.0
    with pytest.raises(AssertionError, match="IPOPT cascades' best"):
        assert_reaches_reference(mirror, STARTS[0])


def test_history_and_levels_reported():
    res = solve_sequential(arm_levels(), retract, STARTS[0], 3, max_iter=200, trust_region=0.2)
    assert res.iterations == len(res.history) > 1
    assert all(h.step_norm <= h.radius * (1 + 1e-9) for h in res.history)
    assert res.residual_norms.shape == (4,)
    assert np.all(np.isfinite([h.hlsp_iterations for h in res.history]))


def test_max_iter_is_honest():
    res = solve_sequential(arm_levels(), retract, STARTS[1], 3, max_iter=2, trust_region=0.01)
    assert res.status == "max_iter" and not res.success and res.iterations == 2


def test_real_time_mode_ends_at_the_same_optimum():
    q0 = STARTS[0]
    ctrl = Controller(arm_levels(), retract, 3, trust_region=TrustRegion(radius=0.05, max_radius=0.5))
    q = q0.copy()
    radii = []
    for _ in range(300):
        q_new = ctrl.step(q)
        assert np.max(np.abs(q_new - q)) <= ctrl.last.radius * (1 + 1e-9)
        assert np.all(np.isfinite(q_new))
        radii.append(ctrl.last.radius)
        q = q_new
    ref = solve_sequential(arm_levels(), retract, q0, 3, max_iter=300, tol=1e-10, trust_region=0.3)
    np.testing.assert_allclose(arm_objectives(q), arm_objectives(ref.u), rtol=1e-6, atol=1e-9)
    assert max(radii) > 0.05  # good steps that hit the radius enlarged it
    info = ctrl.last
    assert info.eval_time >= 0 and info.solve_time > 0 and info.f.shape == (4,)


def test_real_time_warm_start_solves_each_hlsp_exactly():
    """The controller's warm start (default) only saves work: at every tick its HLSP
    answer matches a cold solve of the same HLSP, level by level."""
    lin = arm_levels()
    ctrl = Controller(lin, retract, 3, trust_region=TrustRegion(radius=0.05, max_radius=0.5))
    assert ctrl.warm_start
    q = STARTS[1].copy()
    warm_it = cold_it = 0
    for _ in range(120):
        q_new = ctrl.step(q)
        info = ctrl.last
        cold = solve(with_trust_region(lin(q), 3, info.radius), n=3)
        assert info.hlsp.success and cold.success
        np.testing.assert_allclose(info.hlsp.f, cold.f, rtol=1e-7, atol=1e-12)
        warm_it += info.hlsp_iterations
        cold_it += cold.iterations
        q = q_new
    assert warm_it < cold_it
    # and without it the controller starts every HLSP cold
    off = Controller(lin, retract, 3, trust_region=0.05, warm_start=False)
    off.step(STARTS[1])
    off.step(STARTS[1])
    cold = solve(with_trust_region(lin(STARTS[1]), 3, off.last.radius), n=3)
    assert off.last.hlsp_iterations == cold.iterations


def test_radius_rule():
    tr = TrustRegion(radius=0.1, min_radius=0.01, max_radius=0.4, good=0.75, poor=0.25,
                     grow=2.0, shrink=0.25)
    assert adapt_radius(0.1, 0.9, True, tr) == pytest.approx(0.2)     # good and on the radius
    assert adapt_radius(0.1, 0.9, False, tr) == pytest.approx(0.1)    # good but inside
    assert adapt_radius(0.1, 0.5, True, tr) == pytest.approx(0.1)     # fair
    assert adapt_radius(0.1, 0.1, True, tr) == pytest.approx(0.025)   # poor
    assert adapt_radius(0.1, -3.0, False, tr) == pytest.approx(0.025)  # worse than before
    assert adapt_radius(0.3, 0.9, True, tr) == pytest.approx(0.4)     # capped
    assert adapt_radius(0.02, 0.0, True, tr) == pytest.approx(0.01)   # floored
    assert adapt_radius(0.1, None, True, tr) == pytest.approx(0.1)    # nothing changed
    with pytest.raises(ValueError):
        TrustRegion(radius=2.0, max_radius=1.0)


def test_reduction_ratio_uses_highest_changed_level():
    f0 = np.array([0.0, 4.0, 9.0])
    ratio, k = reduction_ratio(f0, np.array([0.0, 2.0, 10.0]), np.array([0.0, 3.0, 1.0]))
    assert k == 1 and ratio == pytest.approx(0.5)
    assert reduction_ratio(f0, f0, f0) == (None, None)


def test_trust_region_merges_first_level_bounds():
    lv = [Level(x_lb=[-0.05, -1.0, 0.5], x_ub=[1.0, 0.02, 0.9], name="limits"),
          Level(A_eq=np.eye(3), b_eq=np.ones(3))]
    out = with_trust_region(lv, 3, 0.1)
    np.testing.assert_allclose(out[0].x_lb, [-0.05, -0.1, -0.1])
    np.testing.assert_allclose(out[0].x_ub, [0.1, 0.02, 0.1])
    # the third bound cannot be met within the radius: it stays on its level
    np.testing.assert_array_equal(out[1].x_lb, [-np.inf, -np.inf, 0.5])
    np.testing.assert_array_equal(out[1].x_ub, [np.inf, np.inf, 0.9])


def test_infeasible_first_level_inequalities_are_least_squares():
    """Level 1 asks for y >= 1.4 and y <= 1.0: the violations are balanced (y = 1.2),
    and the target and posture still act in the remaining freedom."""
    def extra(q, p, J, lv):
        return Level(A_in=np.vstack([J[1:2], J[1:2]]), lb=[1.4 - p[1], -np.inf],
                     ub=[np.inf, 1.0 - p[1]], x_lb=lv.x_lb, x_ub=lv.x_ub, name="contradiction")
    lin = arm_levels(h_max=10.0, extra_level1=extra)
    res = solve_sequential(lin, retract, STARTS[0], 3, max_iter=300, tol=1e-10, trust_region=0.3)
    assert res.success
    assert fk(res.u)[1] == pytest.approx(1.2, abs=1e-6)
    assert res.f[0] == pytest.approx(2 * 0.2 ** 2, rel=1e-6)
    # the target's x-coordinate is still reached within the remaining freedom
    assert fk(res.u)[0] == pytest.approx(TARGET[0], abs=1e-6)


def test_unreachable_target_stretched_arm_stays_bounded():
    lin = arm_levels(target=np.array([10.0, 0.0]), h_max=10.0)
    ctrl = Controller(lin, retract, 3, trust_region=0.1)
    q = np.array([0.2, -0.1, 0.1])
    for _ in range(200):
        q_new = ctrl.step(q)
        assert np.all(np.isfinite(q_new))
        assert np.max(np.abs(q_new - q)) <= ctrl.last.radius * (1 + 1e-9) <= 1.0
        q = q_new
    # stretched towards the target: the arm lies along the x axis
    np.testing.assert_allclose(fk(q), [3.0, 0.0], atol=1e-3)
    res = solve_sequential(lin, retract, np.array([0.2, -0.1, 0.1]), 3, max_iter=300)
    assert np.all(np.isfinite(res.u)) and res.f[2] == pytest.approx(49.0, rel=1e-4)
