"""``trust_radius`` is a bound: no controller step moves any coordinate more than it.

Real time (``prob.controller(trust_radius=r)``, ``Controller(..., trust_region=r)``)
a plain radius is the largest step per tick: the radius only shrinks and regrows up
to ``r``. A :class:`hm.TrustRegion` with ``max_radius > radius`` still grows. Converge
mode (``prob.solve``) keeps a plain radius as the initial one of an optimiser.
"""

import re

import casadi as ca
import numpy as np
import pytest

import hlsp_model as hm
import solver.sequential as seq
from solver import Level
from solver.sequential import Controller, TrustRegion, as_trust_region, converge_trust_region

FAR = {"target": [1.0, 2.5]}            # beyond the arm's reach above the height limit
START = np.array([0.1, 0.2, 0.3])
BOUND_TOL = 1e-12


def planar_arm():
    """The README quickstart's arm."""
    h = hm.Hierarchy()
    q = h.variable("q", 3)
    target = h.parameter("target", 2)
    a = ca.cumsum(q)
    tip = ca.vertcat(ca.sum1(ca.cos(a)), ca.sum1(ca.sin(a)))
    h.add_level(hm.bounded(-2.5, q, 2.5), name="joint limits")
    h.add_level(tip[1] <= 1.5, name="height limit")
    h.add_level(tip == target, name="reach target")
    h.add_level(q == 0.3, name="rest posture")
    return h.compile(codegen=False)


def run(ctrl, u, params, ticks):
    steps, radii = [], []
    for _ in range(ticks):
        u_next = ctrl.step(u, params)
        steps.append(float(np.max(np.abs(u_next - u))))
        radii.append(ctrl.last.radius)
        u = u_next
    return np.array(steps), np.array(radii), u


@pytest.mark.parametrize("r", [0.01, 0.05, 0.2])
def test_controller_trust_radius_bounds_every_step(r):
    prob = planar_arm()
    ctrl = prob.controller(trust_radius=r)
    assert ctrl.trust_region.max_radius == r and ctrl.trust_region.radius == r
    steps, radii, _ = run(ctrl, START.copy(), FAR, 80)
    assert np.all(steps <= r + BOUND_TOL), steps.max()
    assert np.all(radii <= r)
    assert steps.max() >= 0.9 * r            # the bound is reached: the target is far


def test_far_target_from_other_starts_with_warm_and_cold_starts():
    prob = planar_arm()
    rng = np.random.default_rng(5)
    for warm in (True, False):
        for _ in range(3):
            u0 = rng.uniform(-2.0, 2.0, 3)
            target = {"target": rng.uniform(-3.5, 3.5, 2)}
            ctrl = prob.controller(trust_radius=0.05, warm_start=warm)
            steps, _, _ = run(ctrl, u0, target, 60)
            assert np.all(steps <= 0.05 + BOUND_TOL), steps.max()


def test_a_growing_trust_region_does_grow():
    """Growth is opt-in: max_radius > radius lets the radius (and the steps) exceed it."""
    prob = planar_arm()
    ctrl = prob.controller(trust_region=hm.TrustRegion(radius=0.05, max_radius=0.8))
    steps, radii, _ = run(ctrl, START.copy(), FAR, 30)
    assert radii.max() > 0.05 and steps.max() > 0.05 + 1e-6
    assert np.all(steps <= radii * (1 + 1e-9)) and radii.max() <= 0.8


def test_radius_shrinks_and_regrows_up_to_the_bound():
    """A poor step shrinks the radius; good steps that hit it regrow it, to r and no more.

    Level 1, ``q^2 + 1 == 0``, cannot be met: its Gauss-Newton steps overshoot the
    minimum at ``q = 0`` (poor steps); level 2 pulls ``x`` linearly towards 100.
    """
    def linearize(u):
        q, x = u
        return [Level(A_eq=np.array([[2 * q, 0.0]]), b_eq=[-(q * q + 1)]),
                Level(A_eq=np.array([[0.0, 1.0]]), b_eq=[100 - x])]

    r = 0.4
    ctrl = Controller(linearize, lambda u, d: u + d, 2, trust_region=r)
    u = np.array([0.1, 0.0])
    radii, steps = [], []
    for _ in range(60):
        u_next = ctrl.step(u)
        steps.append(float(np.max(np.abs(u_next - u))))
        radii.append(ctrl.last.radius)
        u = u_next
    radii = np.array(radii)
    assert max(steps) <= r + BOUND_TOL
    assert radii.max() == r                  # never beyond the bound
    k = int(np.flatnonzero(radii < r)[0])    # shrunk after the poor step ...
    assert np.any(radii[k + 1:] == r)        # ... and regrown to the bound


def test_solver_controller_float_is_a_bound():
    target = np.array([2.9, 0.2])

    def linearize(q):
        a = np.cumsum(q)
        p = np.array([np.cos(a).sum(), np.sin(a).sum()])
        J = np.array([[-np.sin(a[j:]).sum() for j in range(3)],
                      [np.cos(a[j:]).sum() for j in range(3)]])
        return [Level(A_eq=J, b_eq=target - p), Level(A_eq=np.eye(3), b_eq=-q)]

    ctrl = Controller(linearize, lambda q, d: q + d, 3, trust_region=0.03)
    q = np.array([1.5, -1.0, 1.2])
    for _ in range(100):
        q_next = ctrl.step(q)
        assert np.max(np.abs(q_next - q)) <= 0.03 + BOUND_TOL
        q = q_next


def test_manipulator_steps_are_bounded():
    """A 6-DoF arm (pinocchio's sample manipulator) reaching for a point out of reach."""
    robot = hm.robot.sample_manipulator()
    h = hm.Hierarchy()
    q = h.variable("q", robot.nq)
    h.add_level(hm.robot.joint_position_limits(robot, q), name="limits")
    frame = robot.frame_names[-1]
    h.add_level(hm.robot.frame_position_task(robot, q, frame, [3.0, 2.0, -1.0]), name="reach")
    h.add_level(hm.robot.posture_task(robot, q, robot.neutral), name="posture")
    prob = h.compile(codegen=False)
    r = 0.02
    ctrl = prob.controller(trust_radius=r)
    steps, _, _ = run(ctrl, robot.neutral.copy(), None, 60)
    assert np.all(steps <= r + BOUND_TOL) and steps.max() >= 0.9 * r


def test_trust_region_exported_and_documented():
    assert hm.TrustRegion is TrustRegion
    assert "TrustRegion" in hm.__all__
    doc = TrustRegion.__doc__
    params = doc[doc.index("Parameters"):]
    for name in TrustRegion.__dataclass_fields__:
        assert re.search(rf"^\s*{name} : ", params, re.M), f"field {name} undocumented"
    assert "infinity norm" in doc and "rad" in doc


def test_as_trust_region():
    tr = as_trust_region(0.05)
    assert (tr.radius, tr.max_radius) == (0.05, 0.05)
    assert as_trust_region(1e-9).min_radius == 1e-9
    custom = TrustRegion(radius=0.1, max_radius=0.5)
    assert as_trust_region(custom) is custom and converge_trust_region(custom) is custom
    for bad in (0.0, -0.1, np.nan, np.inf):
        with pytest.raises(ValueError):
            as_trust_region(bad)


def test_converge_mode_float_is_an_initial_radius():
    """prob.solve: a plain radius starts the optimiser and may grow to max(1, r);
    a TrustRegion with max_radius=r bounds its steps."""
    assert converge_trust_region(0.1).max_radius == 1.0
    assert converge_trust_region(2.0).max_radius == 2.0
    prob = planar_arm()
    res = prob.solve(START, FAR, max_iter=200, tol=1e-10, trust_radius=0.3)
    assert res.success
    assert max(h.radius for h in res.history) > 0.3
    bounded = prob.solve(START, FAR, max_iter=200, tol=1e-10,
                         trust_region=hm.TrustRegion(radius=0.3, max_radius=0.3))
    assert all(h.step_norm <= 0.3 + BOUND_TOL for h in bounded.history)


def test_module_exports():
    assert "converge_trust_region" in seq.__all__
