"""Ready-made robots (sample models, Talos from example-robot-data) and how a Talos hierarchy is built."""

import sys

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

import hlsp_model.robot.models as models
from hlsp_model.robot import (
    Robot,
    RobotModelNotFoundError,
    com_box_task,
    frame_pose_task,
    joint_position_limits,
    posture_task,
    regularisation_task,
    sample_humanoid,
    sample_manipulator,
    talos,
    talos_urdf_path,
)


@pytest.fixture(scope="module")
def talos_robot():
    try:
        return talos()
    except RobotModelNotFoundError as error:
        pytest.skip(f"Talos needs the optional example-robot-data wheel: {error}")


def test_sample_models():
    assert (sample_humanoid().nq, sample_humanoid().nv) == (35, 34)
    # without free-flyer pinocchio roots the humanoid on a Composite (Translation + SphericalZYX) joint
    assert (sample_humanoid(floating_base=False).nq, sample_humanoid(floating_base=False).nv) == (34, 34)
    assert (sample_manipulator().nq, sample_manipulator().nv) == (6, 6)


def test_talos_has_a_free_flyer_and_half_sitting(talos_robot):
    assert (talos_robot.nq, talos_robot.nv) == (39, 38)
    assert talos_robot.model.joints[1].shortname() == "JointModelFreeFlyer"
    path = talos_urdf_path()
    assert path.name == "talos_reduced.urdf" and path.is_file()
    assert "share/example-robot-data/robots/talos_data/robots" in path.as_posix()
    assert "half_sitting" in talos_robot.reference_configurations
    assert Robot.talos().nq == 39


def test_missing_example_robot_data_says_how_to_install(monkeypatch, tmp_path):
    monkeypatch.setattr(sys, "path", [str(tmp_path)])
    for variable in ("EXAMPLE_ROBOT_DATA_MODEL_DIR", "CMAKE_PREFIX_PATH", "AMENT_PREFIX_PATH"):
        monkeypatch.delenv(variable, raising=False)
    with pytest.raises(RobotModelNotFoundError, match=r"pip install example-robot-data") as info:
        models.talos_urdf_path()
    assert "hlsp[robots]" in str(info.value)
    assert isinstance(info.value, FileNotFoundError)


def test_model_dir_environment_variable(monkeypatch, tmp_path):
    urdf = tmp_path / "talos_data" / "robots" / "talos_reduced.urdf"
    urdf.parent.mkdir(parents=True)
    urdf.write_text("<robot name='x'/>")
    monkeypatch.setenv("EXAMPLE_ROBOT_DATA_MODEL_DIR", str(tmp_path))
    assert models.talos_urdf_path() == urdf


def build_talos_hierarchy(robot: Robot):
    """Every level a Talos whole-body controller would declare, on q_next = integrate(q, dv).

    Joint limits, the pose of every frame that moves (the soles and grippers
    among them), CoM in a box, posture, regularisation; returns
    ``(q, dv, levels)``.
    """
    q = ca.SX.sym("q", robot.nq)
    dv = ca.SX.sym("dv", robot.nv)
    q_next = robot.integrate(q, dv)
    levels = [joint_position_limits(robot, q_next)]
    identity = (np.eye(3), np.zeros(3))
    moving = [f for f, frame in enumerate(robot.model.frames) if frame.parentJoint > 0]  # universe frames are fixed
    levels.append([frame_pose_task(robot, q_next, f, identity) for f in moving])
    levels.append(com_box_task(robot, q_next, [-0.05, -0.1], [0.05, 0.1]))
    levels.append(posture_task(robot, q_next, robot.neutral))
    levels.append(regularisation_task(dv))
    return q, dv, levels


def test_talos_hierarchy_shares_one_kinematic_chain(talos_robot, monkeypatch):
    """All 100+ frame poses and the CoM of one configuration share one forward pass: every
    joint's motion is built exactly once (not once per frame below it), so the expression
    graph, and the time to build it, grows with the number of joints."""
    robot = talos_robot
    calls = {}
    for i, joint in enumerate(robot.joints):
        if joint is None:
            continue

        def counted(q, _i=i, _real=joint.motion):
            calls[_i] = calls.get(_i, 0) + 1
            return _real(q)

        monkeypatch.setattr(joint, "motion", counted)
    q, dv, levels = build_talos_hierarchy(robot)
    rows = sum(c.numel() for level in levels for c in (level if isinstance(level, list) else [level]))
    moving_frames = sum(frame.parentJoint > 0 for frame in robot.model.frames)
    assert rows == 6 * moving_frames + 2 * 32 + 4 + 32 + 38
    assert calls == {i: 1 for i in range(1, robot.model.njoints)}
    # and a second configuration gets its own chain
    robot.frame_position(robot.integrate(q, 2 * dv), "left_sole_link")
    assert sum(calls.values()) > robot.model.njoints - 1


def test_talos_frame_jacobians_spot_check(talos_robot):
    """Both soles and grippers against pinocchio at the half-sitting configuration."""
    robot = talos_robot
    q0 = robot.reference_configurations.get("half_sitting", robot.neutral)
    dv = ca.SX.sym("dv", robot.nv)
    q_next = robot.integrate(ca.DM(q0), dv)
    frames = ["left_sole_link", "right_sole_link", "gripper_left_joint", "gripper_right_joint"]
    positions = ca.vertcat(*[robot.frame_position(q_next, f) for f in frames])
    jac = np.array(ca.Function("J", [dv], [ca.jacobian(positions, dv)])(np.zeros(robot.nv)))
    data = robot.model.createData()
    expected = np.vstack(
        [pin.computeFrameJacobian(robot.model, data, q0, robot.frame_id(f), pin.LOCAL_WORLD_ALIGNED)[:3] for f in frames]
    )
    np.testing.assert_allclose(jac, expected, atol=1e-10)


def test_velocity_limits_bracket_zero():
    """Regression: pinocchio 4 stores the URDF's velocity magnitude as the lower limit too."""
    from hlsp_model.robot import sample_humanoid
    robots = [sample_humanoid()]
    try:
        from hlsp_model.robot import talos
        robots.append(talos())
    except FileNotFoundError:
        pass
    for robot in robots:
        assert np.all(robot.lower_velocity_limit <= 0) and np.all(robot.upper_velocity_limit >= 0)
        assert np.any(np.isfinite(robot.lower_velocity_limit))
