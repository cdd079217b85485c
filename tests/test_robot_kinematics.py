"""Symbolic kinematics of hlsp_model.robot against pinocchio's numerics.

For every model and at 10 random configurations: all frame placements
(forwardKinematics + updateFramePlacements), the centre of mass
(centerOfMass), the tangent-space Jacobian of every frame position
(computeFrameJacobian, LOCAL_WORLD_ALIGNED) and integrate
(pinocchio.integrate). Expressions are evaluated with casadi.Function.
"""

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from hlsp_model.robot import (
    Robot,
    RobotModelNotFoundError,
    UnsupportedJointError,
    talos_urdf_path,
)

N_CONFIGURATIONS = 10
TOL = 1e-10


def _with_finite_bounds(model: pin.Model) -> pin.Model:
    """Copy of the model whose +-DBL_MAX position limits are +-1, for randomConfiguration."""
    model = model.copy()
    lower, upper = model.lowerPositionLimit.copy(), model.upperPositionLimit.copy()
    lower[np.abs(lower) > 1e300] = -1.0
    upper[np.abs(upper) > 1e300] = 1.0
    model.lowerPositionLimit, model.upperPositionLimit = lower, upper
    return model


def every_joint_type_model() -> pin.Model:
    """A tree with one joint of every supported type, bodies with mass, extra frames and a mimic joint."""
    rng = np.random.default_rng(7)
    model = pin.Model()
    model.name = "every_joint_type"

    def placement():
        return pin.SE3(pin.exp3(rng.normal(size=3)), 0.3 * rng.normal(size=3))

    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    composite = pin.JointModelComposite()
    composite.addJoint(pin.JointModelSpherical(), placement())
    composite.addJoint(pin.JointModelPY(), placement())
    composite.addJoint(pin.JointModelRUBZ(), placement())
    joint_models = [
        pin.JointModelFreeFlyer(),
        pin.JointModelRX(),
        pin.JointModelRY(),
        pin.JointModelRZ(),
        pin.JointModelRevoluteUnaligned(axis),
        pin.JointModelRUBX(),
        pin.JointModelRUBY(),
        pin.JointModelRUBZ(),
        pin.JointModelRevoluteUnboundedUnaligned(),
        pin.JointModelPX(),
        pin.JointModelPY(),
        pin.JointModelPZ(),
        pin.JointModelPrismaticUnaligned(axis),
        pin.JointModelSpherical(),
        pin.JointModelPlanar(),
        pin.JointModelTranslation(),
        pin.JointModelHX(0.1),
        pin.JointModelHY(-0.2),
        pin.JointModelHZ(0.3),
        pin.JointModelHelicalUnaligned(axis, 0.05),
        pin.JointModelSphericalZYX(),
        pin.JointModelUniversal(axis, np.array([0.0, 0.6, 0.8])),
        composite,
        pin.JointModelRY(),  # becomes a mimic of joint 2 below
        pin.JointModelPZ(),  # becomes a mimic of joint 10 below
    ]
    parent = 0
    for k, joint_model in enumerate(joint_models):
        name = f"j{k}_{joint_model.shortname().removeprefix('JointModel')}"
        joint_id = model.addJoint(parent, joint_model, placement(), name)
        inertia = pin.Inertia(rng.uniform(0.5, 2.0), 0.1 * rng.normal(size=3), np.diag(rng.uniform(0.1, 0.3, 3)))
        model.appendBodyToJoint(joint_id, inertia, pin.SE3.Identity())
        frame_id = model.addJointFrame(joint_id)
        model.addBodyFrame(f"body{k}", joint_id, placement(), frame_id)
        parent = joint_id if k % 3 else parent  # a tree, not only a chain
    model.addFrame(pin.Frame("tool", parent, placement(), pin.FrameType.OP_FRAME))
    model = pin.transformJointIntoMimic(model, 2, model.njoints - 2, -1.5, 0.3)
    model = pin.transformJointIntoMimic(model, 10, model.njoints - 1, 0.7, -0.1)
    return model


def _talos_model() -> pin.Model:
    try:
        path = talos_urdf_path()
    except RobotModelNotFoundError as error:
        pytest.skip(f"Talos needs the optional example-robot-data wheel: {error}")
    return pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())


MODELS = {
    "sample_humanoid": pin.buildSampleModelHumanoid,
    # without free-flyer, the root is a Composite of Translation and SphericalZYX
    "sample_humanoid_fixed_base": lambda: pin.buildSampleModelHumanoid(False),
    "sample_manipulator": pin.buildSampleModelManipulator,
    "every_joint_type": every_joint_type_model,
    "talos": _talos_model,
}


@pytest.fixture(scope="module", params=list(MODELS))
def case(request):
    """(model with finite bounds, Robot, casadi.Function of all frames, CoM, Jacobians, integrate)."""
    model = _with_finite_bounds(MODELS[request.param]())
    robot = Robot(model)
    q = ca.SX.sym("q", robot.nq)
    dv = ca.SX.sym("dv", robot.nv)
    q_next = robot.integrate(q, dv)
    outputs = []
    for frame in range(model.nframes):
        rotation, position = robot.frame_placement(q, frame)
        outputs += [rotation, position]
    positions = ca.vertcat(*[robot.frame_position(q_next, frame) for frame in range(model.nframes)])
    outputs += [robot.com(q), ca.jacobian(positions, dv), q_next]
    function = ca.Function("kinematics", [q, dv], outputs)
    rng = np.random.default_rng(1)
    pin.seed(1)
    configurations = [pin.randomConfiguration(model) for _ in range(N_CONFIGURATIONS)]
    return model, robot, function, configurations, rng


def test_frame_placements_match_pinocchio(case):
    model, robot, function, configurations, _ = case
    data = model.createData()
    worst = 0.0
    for q in configurations:
        values = function(q, np.zeros(model.nv))
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        for frame in range(model.nframes):
            rotation, position = np.array(values[2 * frame]), np.array(values[2 * frame + 1]).ravel()
            worst = max(
                worst,
                np.abs(rotation - data.oMf[frame].rotation).max(),
                np.abs(position - data.oMf[frame].translation).max(),
            )
    assert worst < TOL, f"{model.name}: max placement error {worst:.2e}"


def test_center_of_mass_matches_pinocchio(case):
    model, robot, function, configurations, _ = case
    data = model.createData()
    for q in configurations:
        com = np.array(function(q, np.zeros(model.nv))[2 * model.nframes]).ravel()
        np.testing.assert_allclose(com, pin.centerOfMass(model, data, q), atol=TOL, rtol=0)


def test_frame_position_jacobians_match_pinocchio(case):
    """d p(integrate(q, dv)) / d dv at dv = 0 is pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian."""
    model, robot, function, configurations, _ = case
    data = model.createData()
    worst = 0.0
    for q in configurations:
        jacobian = np.array(function(q, np.zeros(model.nv))[2 * model.nframes + 1])
        for frame in range(model.nframes):
            expected = pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)[:3]
            worst = max(worst, np.abs(jacobian[3 * frame : 3 * frame + 3] - expected).max())
    assert worst < TOL, f"{model.name}: max Jacobian error {worst:.2e}"


@pytest.mark.parametrize("step_scale", [1e-9, 0.3, 3.0])
def test_integrate_matches_pinocchio(case, step_scale):
    """Tiny steps (Taylor branches), ordinary ones and rotations beyond pi (quaternion hemisphere)."""
    model, robot, function, configurations, rng = case
    for q in configurations:
        dv = step_scale * rng.normal(size=model.nv)
        q_next = np.array(function(q, dv)[-1]).ravel()
        np.testing.assert_allclose(q_next, pin.integrate(model, q, dv), atol=1e-12, rtol=0)


def test_attributes_follow_the_model():
    model = pin.buildSampleModelHumanoid()
    robot = Robot(model)
    assert (robot.nq, robot.nv) == (35, 34)
    np.testing.assert_array_equal(robot.neutral, pin.neutral(model))
    # free-flyer: position has no limit in the sample model, quaternion never has one
    assert np.all(np.isinf(robot.lower_position_limit[:7])) and np.all(np.isinf(robot.upper_position_limit[:7]))
    np.testing.assert_array_equal(robot.lower_position_limit[7:], model.lowerPositionLimit[7:])
    np.testing.assert_array_equal(robot.upper_velocity_limit[6:], model.upperVelocityLimit[6:])
    assert np.all(np.isinf(robot.upper_velocity_limit[:6]))
    assert robot.mass == pytest.approx(sum(inertia.mass for inertia in model.inertias[1:]))


def test_numeric_and_expression_configurations():
    """q may be a number vector, an SX symbol or an SX expression of another symbol."""
    model = pin.buildSampleModelManipulator()
    robot = Robot(model)
    data = model.createData()
    q0 = pin.randomConfiguration(model)
    pin.framesForwardKinematics(model, data, q0)
    frame = model.nframes - 1
    numeric = np.array(ca.evalf(robot.frame_position(q0, frame))).ravel()
    np.testing.assert_allclose(numeric, data.oMf[frame].translation, atol=TOL)
    s = ca.SX.sym("s")
    expression = robot.frame_position(s * ca.DM(q0), frame)  # q = s * q0, evaluated at s = 1
    value = ca.Function("f", [s], [expression])(1.0)
    np.testing.assert_allclose(np.array(value).ravel(), data.oMf[frame].translation, atol=TOL)
    with pytest.raises(ValueError, match="shape"):
        robot.frame_position(ca.SX.sym("q", robot.nq + 1), frame)


def test_joint_placements_match_pinocchio():
    model = every_joint_type_model()
    robot = Robot(model)
    q = ca.SX.sym("q", robot.nq)
    outputs = [m for j in range(model.njoints) for m in robot.joint_placement(q, j)]
    f = ca.Function("oMi", [q], outputs)
    data = model.createData()
    q0 = pin.randomConfiguration(_with_finite_bounds(model))
    pin.forwardKinematics(model, data, q0)
    values = f(q0)
    for j in range(model.njoints):
        np.testing.assert_allclose(np.array(values[2 * j]), data.oMi[j].rotation, atol=TOL)
        np.testing.assert_allclose(np.array(values[2 * j + 1]).ravel(), data.oMi[j].translation, atol=TOL)


def test_mx_configurations_give_the_same_numbers():
    robot = Robot(pin.buildSampleModelHumanoid())
    outputs = {}
    for kind in (ca.SX, ca.MX):
        q, dv = kind.sym("q", robot.nq), kind.sym("dv", robot.nv)
        q_next = robot.integrate(q, dv)
        position = robot.frame_position(q_next, "larm_wrist2_body")
        f = ca.Function("f", [q, dv], [position, robot.com(q_next), ca.jacobian(position, dv)])
        outputs[kind] = f(robot.neutral, 0.1 * np.ones(robot.nv))
    for sx_value, mx_value in zip(outputs[ca.SX], outputs[ca.MX]):
        np.testing.assert_allclose(np.array(mx_value), np.array(sx_value), atol=1e-14)


def test_unknown_frame_names_close_matches():
    robot = Robot(pin.buildSampleModelHumanoid())
    with pytest.raises(KeyError, match="rarm_wrist2_body"):
        robot.frame_placement(ca.SX.sym("q", robot.nq), "rarm_wrist2_bdy")


def test_unsupported_joint_type_names_the_joint():
    model = pin.Model()
    model.addJoint(0, pin.JointModelRX(), pin.SE3.Identity(), "shoulder")
    model.addJoint(1, pin.JointModelEllipsoid(0.1, 0.2, 0.3), pin.SE3.Identity(), "odd_wrist")
    with pytest.raises(UnsupportedJointError, match=r"joint 2 'odd_wrist' has type JointModelEllipsoid"):
        Robot(model)
    composite = pin.JointModelComposite()
    composite.addJoint(pin.JointModelRX(), pin.SE3.Identity())
    composite.addJoint(pin.JointModelEllipsoid(), pin.SE3.Identity())
    model = pin.Model()
    model.addJoint(0, composite, pin.SE3.Identity(), "odd_hip")
    with pytest.raises(UnsupportedJointError, match=r"'odd_hip\[1\]' has type JointModelEllipsoid"):
        Robot(model)


def test_floating_base_from_urdf(tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(
        """<robot name="arm">
  <link name="base"><inertial><mass value="1"/><origin xyz="0 0 0.05"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="upper"><inertial><mass value="0.5"/><origin xyz="0 0 0.2"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="wheel"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.1" rpy="0.1 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" velocity="2" effort="10"/></joint>
  <joint name="spin" type="continuous"><parent link="upper"/><child link="wheel"/>
    <origin xyz="0 0 0.4"/><axis xyz="0 0 1"/><limit velocity="5" effort="1"/></joint>
</robot>"""
    )
    fixed = Robot.from_urdf(urdf)
    floating = Robot.from_urdf(urdf, floating_base=True)
    assert (fixed.nq, fixed.nv) == (3, 2)  # revolute + continuous (cos, sin)
    assert (floating.nq, floating.nv) == (10, 8)
    assert floating.model.joints[1].shortname() == "JointModelFreeFlyer"
    np.testing.assert_allclose(fixed.lower_position_limit, [-1.5, -np.inf, -np.inf])
    np.testing.assert_allclose(fixed.upper_velocity_limit, [2.0, 5.0])
    with pytest.raises(FileNotFoundError):
        Robot.from_urdf(tmp_path / "missing.urdf")
