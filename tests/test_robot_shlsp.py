"""Robot tasks through the whole chain: Hierarchy -> linearisation -> S-HLSP -> NIPM-HLSP."""

import numpy as np
import pinocchio as pin
import pytest

import hlsp_model as hm
from hlsp_model.robot import frame_pose_task, posture_task, sample_humanoid

HAND = "rarm_wrist2_body"


def test_pose_task_converges_in_shlsp_from_90_degrees():
    robot = sample_humanoid()
    pin.seed(3)
    model = robot.model.copy()
    model.lowerPositionLimit[:3], model.upperPositionLimit[:3] = -1.0, 1.0
    q0 = pin.randomConfiguration(model)

    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q0)
    start = data.oMf[robot.frame_id(HAND)]
    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    goal_rotation = pin.exp3(np.pi / 2 * axis) @ start.rotation      # 90 degrees away
    goal_position = start.translation + np.array([0.1, 0.0, -0.05])

    h = hm.Hierarchy()
    q = h.variable("q", robot.nq, tangent=robot.nv, integrate=robot.integrate)
    R_t = h.parameter("R_target", (3, 3))
    p_t = h.parameter("p_target", 3)
    h.add_level(frame_pose_task(robot, q, HAND, (R_t, p_t)), name="hand pose")
    h.add_level(posture_task(robot, q, q0), name="posture")
    prob = h.compile(codegen=False)
    res = prob.solve(q0, {"R_target": goal_rotation, "p_target": goal_position},
                     max_iter=100, tol=1e-10, trust_radius=0.2)
    assert res.success, res.status
    assert res.history[0].f[0] > 1.9   # |2 sin(45 deg) axis|^2 = 2 at the start
    assert res.levels[0].residual_norm < 1e-8
    pin.framesForwardKinematics(robot.model, data, res.u)
    reached = data.oMf[robot.frame_id(HAND)]
    assert np.linalg.norm(pin.log3(goal_rotation.T @ reached.rotation)) < 1e-8
    np.testing.assert_allclose(reached.translation, goal_position, atol=1e-8)
    assert np.linalg.norm(res.u[3:7]) == pytest.approx(1.0, abs=1e-12)  # still a unit quaternion
    assert all(h.step_norm <= h.radius * (1 + 1e-9) for h in res.history)
