"""Task helpers of hlsp_model.robot: constraint form, values, finite Jacobians, a pose Gauss-Newton."""

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from hlsp_model.robot import (
    Robot,
    com_box_task,
    com_polygon_task,
    com_task,
    frame_orientation_task,
    frame_pose_task,
    frame_position_task,
    joint_position_limits,
    joint_step_limits,
    joint_velocity_limits,
    orientation_error,
    posture_task,
    regularisation_task,
    sample_humanoid,
    support_polygon,
)

HAND = "rarm_wrist2_body"


def sides(constraint):
    """(operator, lhs, rhs) of an element-wise CasADi comparison (one operator for all rows)."""
    ops = {constraint[k].op() for k in range(constraint.numel())}
    assert len(ops) == 1, "mixed comparison operators in one constraint"
    lhs = ca.vertcat(*[constraint[k].dep(0) for k in range(constraint.numel())])
    rhs = ca.vertcat(*[constraint[k].dep(1) for k in range(constraint.numel())])
    return ops.pop(), lhs, rhs


def residual_function(constraint, inputs):
    """casadi.Function of ``lhs - rhs`` of an equality constraint."""
    op, lhs, rhs = sides(constraint)
    assert op == ca.OP_EQ
    return ca.Function("residual", inputs, [lhs - rhs])


def rotation_about(axis, angle):
    axis = np.asarray(axis, dtype=float)
    return pin.exp3(angle * axis / np.linalg.norm(axis))


@pytest.fixture(scope="module")
def humanoid():
    robot = sample_humanoid()
    pin.seed(3)
    model = robot.model.copy()
    model.lowerPositionLimit[:3], model.upperPositionLimit[:3] = -1.0, 1.0
    q0 = pin.randomConfiguration(model)
    return robot, q0


# ---------------------------------------------------------------------- orientation error
def test_orientation_error_is_quaternion_vector():
    for angle in (1e-6, 0.3, np.pi / 2, 3.0):
        axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
        target = rotation_about([1, 2, 3], 0.7)
        rotation = target @ pin.exp3(angle * axis)
        error = np.array(ca.evalf(orientation_error(ca.DM(rotation), ca.DM(target)))).ravel()
        np.testing.assert_allclose(error, 2 * np.sin(angle / 2) * axis, atol=1e-14)


@pytest.mark.parametrize("angle_deg", [0.0, 1e-7, 90.0, 179.0])
def test_orientation_task_jacobian_finite(humanoid, angle_deg):
    """Finite Jacobian wrt the tangent step and the target at zero error (the target) and beyond."""
    robot, q0 = humanoid
    q = ca.SX.sym("q", robot.nq)
    dv = ca.SX.sym("dv", robot.nv)
    target = ca.SX.sym("R_target", 3, 3)
    constraint = frame_orientation_task(robot, robot.integrate(q, dv), HAND, target)
    _, lhs, _ = sides(constraint)
    f = ca.Function("f", [q, dv, target], [lhs, ca.jacobian(lhs, dv), ca.jacobian(lhs, ca.vec(target))])
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q0)
    rotation = data.oMf[robot.frame_id(HAND)].rotation
    target_value = rotation @ rotation_about([0.2, 1.0, -0.4], np.deg2rad(angle_deg)).T
    error, jac_dv, jac_target = (np.array(x) for x in f(q0, np.zeros(robot.nv), target_value))
    assert np.all(np.isfinite(jac_dv)) and np.all(np.isfinite(jac_target))
    assert np.linalg.matrix_rank(jac_dv) == 3
    if angle_deg == 0.0:
        np.testing.assert_allclose(error.ravel(), 0.0, atol=1e-14)
        # at zero error the orientation rows are the frame's angular Jacobian in the frame (LOCAL)
        local = pin.computeFrameJacobian(robot.model, data, q0, robot.frame_id(HAND), pin.LOCAL)[3:]
        np.testing.assert_allclose(jac_dv, local, atol=1e-10)


def test_sine_error_would_lose_rank_at_90_degrees(humanoid):
    """Why the quaternion-vector error: the sine error vee(E - E^T)/2 has a singular Jacobian at 90 deg."""
    robot, q0 = humanoid
    dv = ca.SX.sym("dv", robot.nv)
    rotation = robot.frame_rotation(robot.integrate(ca.DM(q0), dv), HAND)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q0)
    target = ca.DM(data.oMf[robot.frame_id(HAND)].rotation @ rotation_about([0, 0, 1], np.pi / 2).T)
    e = ca.mtimes(target.T, rotation)
    sine_error = 0.5 * ca.vertcat(e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1])
    ours = orientation_error(rotation, target)
    f = ca.Function("f", [dv], [ca.jacobian(sine_error, dv), ca.jacobian(ours, dv)])
    sine_jac, our_jac = (np.array(x) for x in f(np.zeros(robot.nv)))
    assert np.linalg.matrix_rank(sine_jac, tol=1e-9) == 2
    assert np.linalg.matrix_rank(our_jac, tol=1e-9) == 3


# ---------------------------------------------------------------------- pose task, Gauss-Newton
def test_pose_task_converges_from_90_degrees(humanoid):
    """Stand-in for the S-HLSP check (not built yet): Gauss-Newton on the pose error.

    Linearise the pose residual with casadi.jacobian wrt the tangent step at
    dv = 0, take the least-squares step with numpy, retract with
    Robot.integrate; start 90 degrees (and 0.1 m) away from the target.
    """
    robot, q0 = humanoid
    q = ca.SX.sym("q", robot.nq)
    dv = ca.SX.sym("dv", robot.nv)
    target_rotation = ca.SX.sym("R_target", 3, 3)
    target_position = ca.SX.sym("p_target", 3)
    constraint = frame_pose_task(robot, robot.integrate(q, dv), HAND, (target_rotation, target_position))
    residual = sides(constraint)[1] - sides(constraint)[2]
    linearise = ca.Function(
        "linearise", [q, dv, target_rotation, target_position], [residual, ca.jacobian(residual, dv)]
    )
    retract = ca.Function("retract", [q, dv], [robot.integrate(q, dv)])

    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q0)
    start = data.oMf[robot.frame_id(HAND)]
    goal_rotation = rotation_about([1.0, 1.0, 0.0], np.pi / 2) @ start.rotation
    goal_position = start.translation + np.array([0.1, 0.0, -0.05])
    u = q0.copy()
    norms = []
    for _ in range(30):
        r, J = (np.array(x) for x in linearise(u, np.zeros(robot.nv), goal_rotation, goal_position))
        norms.append(np.linalg.norm(r))
        if norms[-1] < 1e-12:
            break
        step = np.linalg.lstsq(J, -r.ravel(), rcond=None)[0]
        u = np.array(retract(u, step)).ravel()
    assert norms[0] > 1.4  # 2 sin(45 deg) = 1.414 rad of orientation error at the start
    assert norms[-1] < 1e-12, norms
    assert len(norms) <= 15
    pin.framesForwardKinematics(robot.model, data, u)
    reached = data.oMf[robot.frame_id(HAND)]
    assert np.linalg.norm(pin.log3(goal_rotation.T @ reached.rotation)) < 1e-10
    np.testing.assert_allclose(reached.translation, goal_position, atol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(u[3:7]), 1.0, atol=1e-12)


# ---------------------------------------------------------------------- constraint form and values
def test_frame_position_task(humanoid):
    robot, q0 = humanoid
    q = ca.SX.sym("q", robot.nq)
    target = ca.SX.sym("target", 2)
    constraint = frame_position_task(robot, q, HAND, target, axes="xz")
    f = residual_function(constraint, [q, target])
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q0)
    p = data.oMf[robot.frame_id(HAND)].translation
    np.testing.assert_allclose(np.array(f(q0, [0.5, 0.25])).ravel(), [p[0] - 0.5, p[2] - 0.25], atol=1e-12)
    numeric = frame_position_task(robot, q, HAND, [0.1, 0.2, 0.3])
    assert sides(numeric)[0] == ca.OP_EQ and numeric.shape == (3, 1)
    with pytest.raises(ValueError, match="target position"):
        frame_position_task(robot, q, HAND, [0.1, 0.2])
    with pytest.raises(ValueError, match="axes"):
        frame_position_task(robot, q, HAND, [0.1], axes="w")


def test_frame_pose_task_accepts_se3_and_weights(humanoid):
    robot, q0 = humanoid
    q = ca.SX.sym("q", robot.nq)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q0)
    goal = data.oMf[robot.frame_id(HAND)] * pin.SE3(rotation_about([0, 1, 0], 0.2), np.array([0.0, 0.0, 0.1]))
    constraint = frame_pose_task(robot, q, HAND, goal, orientation_weight=0.5)
    value = np.array(residual_function(constraint, [q])(q0)).ravel()
    assert value.shape == (6,)
    np.testing.assert_allclose(np.linalg.norm(value[:3]), 0.1, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(value[3:]), 0.5 * 2 * np.sin(0.1), atol=1e-12)


def test_com_tasks(humanoid):
    robot, q0 = humanoid
    q = ca.SX.sym("q", robot.nq)
    com = pin.centerOfMass(robot.model, robot.model.createData(), q0)
    f = residual_function(com_task(robot, q, [0.0, 0.0], axes="xy"), [q])
    np.testing.assert_allclose(np.array(f(q0)).ravel(), com[:2], atol=1e-12)
    lower_c, upper_c = com_box_task(robot, q, [-0.1, -0.05], [0.1, 0.05])
    assert sides(lower_c)[0] == ca.OP_LE and sides(upper_c)[0] == ca.OP_LE
    A, b = support_polygon([[0.1, 0.1, 0.0], [-0.1, 0.1, 0.0], [-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0, 0, 0]])
    assert A.shape == (4, 2)
    polygon = com_polygon_task(robot, q, A, b)
    op, lhs, rhs = sides(polygon)
    assert op == ca.OP_LE
    g = ca.Function("g", [q], [lhs - rhs])
    # the same numbers as A @ com_xy - b
    np.testing.assert_allclose(np.array(g(q0)).ravel(), A @ com[:2] - b, atol=1e-12)
    inside = support_polygon([[1, 1], [-1, 1], [-1, -1], [1, -1]], margin=0.2)
    assert np.all(inside[0] @ np.array([0.79, 0.0]) <= inside[1]) and not np.all(
        inside[0] @ np.array([0.81, 0.0]) <= inside[1]
    )


def test_joint_position_limits_skip_unlimited_entries():
    robot = sample_humanoid()
    q = ca.SX.sym("q", robot.nq)
    lower, upper = joint_position_limits(robot, q, margin=0.01)
    for constraint, bound in ((lower, robot.lower_position_limit + 0.01), (upper, robot.upper_position_limit - 0.01)):
        op, lhs, rhs = sides(constraint)
        assert op == ca.OP_LE
        # 28 revolute joints are limited; the free-flyer (7 entries) is not
        assert constraint.numel() == robot.nq - 7
        variable_side, bound_side = (rhs, lhs) if constraint is lower else (lhs, rhs)
        assert all(variable_side[k].is_symbolic() for k in range(constraint.numel()))
        np.testing.assert_allclose(np.array(ca.evalf(bound_side)).ravel(), bound[7:])


def test_joint_step_limits_keep_the_next_configuration_inside(humanoid):
    robot, q0 = humanoid
    dq = ca.SX.sym("dq", robot.nv)
    q_param = ca.SX.sym("q", robot.nq)
    dt = 0.01
    constraints = joint_step_limits(robot, q_param, dq, dt=dt)
    lower_step = ca.Function("lo", [q_param], [sides(constraints[0])[1]])(q0)
    upper_step = ca.Function("hi", [q_param], [sides(constraints[1])[2]])(q0)
    lower_step, upper_step = np.array(lower_step).ravel(), np.array(upper_step).ravel()
    # revolute joints: tangent entries 6.. ; free-flyer entries have neither limit
    assert constraints[0].numel() == robot.nv - 6
    expected_lo = np.maximum(robot.lower_position_limit[7:] - q0[7:], dt * robot.lower_velocity_limit[6:])
    expected_hi = np.minimum(robot.upper_position_limit[7:] - q0[7:], dt * robot.upper_velocity_limit[6:])
    np.testing.assert_allclose(lower_step, expected_lo)
    np.testing.assert_allclose(upper_step, expected_hi)
    # without dt: only the position limits, on a numeric current configuration
    pos_only = joint_step_limits(robot, q0, dq)
    np.testing.assert_allclose(
        np.array(ca.evalf(sides(pos_only[1])[2])).ravel(), robot.upper_position_limit[7:] - q0[7:]
    )


def test_joint_velocity_limits():
    robot = sample_humanoid()
    v = ca.SX.sym("v", robot.nv)
    lower, upper = joint_velocity_limits(robot, v, scale=0.5)
    np.testing.assert_allclose(np.array(ca.evalf(sides(lower)[1])).ravel(), 0.5 * robot.lower_velocity_limit[6:])
    np.testing.assert_allclose(np.array(ca.evalf(sides(upper)[2])).ravel(), 0.5 * robot.upper_velocity_limit[6:])


def test_posture_and_configuration_error(humanoid):
    robot, q0 = humanoid
    q = ca.SX.sym("q", robot.nq)
    dv = ca.SX.sym("dv", robot.nv)
    constraint = posture_task(robot, q, robot.neutral)
    assert constraint.numel() == robot.nv - 6
    value = np.array(residual_function(constraint, [q])(q0)).ravel()
    np.testing.assert_allclose(value, q0[7:] - robot.neutral[7:], atol=1e-14)
    arm = posture_task(robot, q, robot.neutral, joints=["rarm_shoulder1_joint", "rarm_elbow_joint"])
    assert arm.numel() == 2
    # configuration_error(integrate(q_ref, dv), q_ref) = dv to first order: identity Jacobian at dv = 0
    error = robot.configuration_error(robot.integrate(q, dv), q)
    jac = np.array(ca.Function("J", [q, dv], [ca.jacobian(error, dv)])(q0, np.zeros(robot.nv)))
    np.testing.assert_allclose(jac, np.eye(robot.nv), atol=1e-12)


def test_configuration_error_every_joint_type():
    """Zero at equal configurations, identity Jacobian there, for all supported joint types."""
    from test_robot_kinematics import every_joint_type_model

    robot = Robot(every_joint_type_model())
    q = ca.SX.sym("q", robot.nq)
    dv = ca.SX.sym("dv", robot.nv)
    error = robot.configuration_error(robot.integrate(q, dv), q)
    f = ca.Function("f", [q, dv], [error, ca.jacobian(error, dv)])
    model = robot.model.copy()
    model.lowerPositionLimit[np.abs(model.lowerPositionLimit) > 1e300] = -1
    model.upperPositionLimit[np.abs(model.upperPositionLimit) > 1e300] = 1
    q0 = pin.randomConfiguration(model)
    value, jac = (np.array(x) for x in f(q0, np.zeros(robot.nv)))
    np.testing.assert_allclose(value, 0.0, atol=1e-14)
    np.testing.assert_allclose(jac, np.eye(robot.nv), atol=1e-12)


def test_regularisation_task():
    x = ca.SX.sym("x", 3)
    op, lhs, rhs = sides(regularisation_task(x, weight=[1.0, 2.0, 3.0]))
    assert op == ca.OP_EQ
    np.testing.assert_allclose(np.array(ca.Function("f", [x], [lhs])([1, 1, 1])).ravel(), [1, 2, 3])
    assert regularisation_task(x).numel() == 3
