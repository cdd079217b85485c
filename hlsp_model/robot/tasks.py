"""Task library: robot objectives and limits as CasADi constraints for a hierarchy level.

Every helper returns what ``Hierarchy.add_level`` takes: one CasADi comparison
(``expr == target``, ``expr <= upper``, ``expr >= lower``; element-wise for
vectors) or a list of them. Two-sided limits are returned as two one-sided
comparisons ``[expr >= lower, expr <= upper]``, never as a chained comparison.
Targets and bounds may be numbers, numpy arrays or CasADi parameters.

Units: positions in m, angles in rad, velocities in rad/s or m/s.
"""

from __future__ import annotations

from typing import List, Optional, Sequence, Tuple, Union

import casadi as ca
import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.spatial import ConvexHull

from .joints import FreeFlyerJoint
from .model import FrameRef, Robot, as_column
from .spatial import Expr, orientation_error

Target = Union[Expr, npt.ArrayLike]
Constraint = Expr

_AXES = {"x": 0, "y": 1, "z": 2}


def _as_expr(value: Target, shape: Tuple[int, int], what: str) -> Expr:
    """A numeric value as a ``casadi.DM`` of ``shape``, or a CasADi expression checked against it."""
    if isinstance(value, (ca.SX, ca.MX)):
        if value.shape != shape:
            if shape[1] == 1 and value.shape == (1, shape[0]):
                return value.T
            raise ValueError(f"{what} must have shape {shape}, got {value.shape}")
        return value
    arr = np.asarray(value, dtype=float)
    if arr.size == 1 and shape != (1, 1):
        arr = np.full(shape, float(arr))
    if arr.size != shape[0] * shape[1]:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr}")
    return ca.DM(arr.reshape(shape))


def _axis_indices(axes: str) -> List[int]:
    if not axes or any(a not in _AXES for a in axes) or len(set(axes)) != len(axes):
        raise ValueError(f"axes must be distinct letters among 'x', 'y', 'z', got {axes!r}")
    return [_AXES[a] for a in axes]


def _rotation_target(value: Union[Target, pin.SE3], what: str) -> Expr:
    if isinstance(value, pin.SE3):
        return ca.DM(np.array(value.rotation))
    if isinstance(value, (ca.SX, ca.MX)) and value.shape == (9, 1):
        return ca.reshape(value, 3, 3)
    return _as_expr(value, (3, 3), what)


# ---------------------------------------------------------------------- frames
def frame_position_task(
    robot: Robot, q: Expr, frame: FrameRef, target: Target, axes: str = "xyz"
) -> Constraint:
    """Frame origin at a target position: ``p_frame(q)[axes] == target``.

    Parameters
    ----------
    robot : Robot
    q : casadi SX, shape (nq, 1)
        Configuration variable (or expression).
    frame : str or int
        Frame name or index.
    target : array or casadi parameter, shape (len(axes),)
        Target position in the world frame (m).
    axes : str
        World axes to constrain, e.g. ``"xyz"`` or ``"z"`` (keep a foot's height).
    """
    idx = _axis_indices(axes)
    position = robot.frame_position(q, frame)[idx]
    return position == _as_expr(target, (len(idx), 1), "target position")


def frame_orientation_task(robot: Robot, q: Expr, frame: FrameRef, target_rotation: Target) -> Constraint:
    """Frame orientation equal to a target: ``orientation_error(R_frame(q), R_target) == 0``.

    The error (3 rows, rad) is twice the vector part of the quaternion of
    ``R_target^T R_frame`` (see :func:`~hlsp_model.robot.spatial.orientation_error`):
    ``2 sin(t / 2) a`` for a rotation by ``t`` about the unit axis ``a``. Its
    Jacobian is finite at zero error and full-rank for errors below 180 degrees.

    Parameters
    ----------
    target_rotation : array (3, 3), pinocchio.SE3, or casadi parameter (3, 3) or (9, 1)
        Target rotation matrix in the world frame; a (9, 1) parameter is read
        column by column (``casadi.reshape``).
    """
    rotation = robot.frame_rotation(q, frame)
    target = _rotation_target(target_rotation, "target rotation")
    return orientation_error(rotation, target) == 0


def frame_pose_task(
    robot: Robot,
    q: Expr,
    frame: FrameRef,
    target: Union[pin.SE3, Tuple[Target, Target]],
    orientation_weight: float = 1.0,
) -> Constraint:
    """Frame placement equal to a target: position (3 rows, m) then orientation (3 rows, rad).

    Parameters
    ----------
    target : pinocchio.SE3 or tuple (rotation, position)
        Target placement in the world frame; the parts may be casadi parameters.
    orientation_weight : float
        Factor (m/rad) on the orientation rows, to trade 1 rad of orientation
        error against metres of position error inside the level.
    """
    if isinstance(target, pin.SE3):
        target_rotation, target_position = target.rotation, target.translation
    else:
        target_rotation, target_position = target
    rotation, position = robot.frame_placement(q, frame)
    error = ca.vertcat(
        position - _as_expr(target_position, (3, 1), "target position"),
        orientation_weight * orientation_error(rotation, _rotation_target(target_rotation, "target rotation")),
    )
    return error == 0


# ---------------------------------------------------------------------- centre of mass
def com_task(robot: Robot, q: Expr, target: Target, axes: str = "xyz") -> Constraint:
    """Centre of mass at a target position: ``com(q)[axes] == target`` (m)."""
    idx = _axis_indices(axes)
    return robot.com(q)[idx] == _as_expr(target, (len(idx), 1), "target CoM position")


def com_box_task(robot: Robot, q: Expr, lower: Target, upper: Target) -> List[Constraint]:
    """Ground projection of the centre of mass inside a box: ``lower <= com_xy(q) <= upper`` (m).

    Returns ``[com_xy >= lower, com_xy <= upper]``.
    """
    com_xy = robot.com(q)[0:2]
    return [com_xy >= _as_expr(lower, (2, 1), "lower"), com_xy <= _as_expr(upper, (2, 1), "upper")]


def com_polygon_task(robot: Robot, q: Expr, A: Target, b: Target) -> Constraint:
    """Ground projection of the centre of mass inside a convex polygon: ``A com_xy(q) <= b``.

    Parameters
    ----------
    A : array or casadi parameter, shape (m, 2)
        Outward normals of the polygon edges.
    b : array or casadi parameter, shape (m,)
        Offsets (m), e.g. from :func:`support_polygon`.
    """
    if isinstance(A, (ca.SX, ca.MX)):
        rows = A.shape[0]
    else:
        rows = np.asarray(A, dtype=float).reshape(-1, 2).shape[0]
    A = _as_expr(A, (rows, 2), "A")
    return ca.mtimes(A, robot.com(q)[0:2]) <= _as_expr(b, (rows, 1), "b")


def support_polygon(points: npt.ArrayLike, margin: float = 0.0) -> Tuple[np.ndarray, np.ndarray]:
    """Half-spaces ``A x <= b`` of the convex hull of ground contact points.

    Parameters
    ----------
    points : array, shape (k, 2) or (k, 3)
        Contact points in the world frame (m), e.g. the corners of the soles;
        a z coordinate is ignored. At least 3 points not on a line.
    margin : float
        Distance (m) by which every edge is moved inwards (a stability margin).

    Returns
    -------
    A : numpy.ndarray, shape (m, 2)
        Unit outward normals of the hull edges.
    b : numpy.ndarray, shape (m,)
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3) or pts.shape[0] < 3:
        raise ValueError(f"points must have shape (k, 2) or (k, 3) with k >= 3, got {pts.shape}")
    hull = ConvexHull(pts[:, :2])
    A = hull.equations[:, :2]
    b = -hull.equations[:, 2] - margin
    return A, b


# ---------------------------------------------------------------------- joint limits
def joint_position_limits(robot: Robot, q: Expr, margin: float = 0.0) -> List[Constraint]:
    """Joint position limits for a configuration unknown: ``lower + margin <= q <= upper - margin``.

    Only entries with a finite limit are constrained (quaternions, ``(cos, sin)``
    pairs and limits stored as ``DBL_MAX`` are skipped).

    Parameters
    ----------
    q : casadi SX, shape (nq, 1)
        Configuration variable.
    margin : float
        Distance (rad or m) kept from each limit.

    Returns
    -------
    list of comparisons, ``[q[i] >= lower[i], q[j] <= upper[j]]`` (empty if no limit).
    """
    lower = robot.lower_position_limit + margin
    upper = robot.upper_position_limit - margin
    _check_interval(lower, upper, "joint position limits")
    return _one_sided(q, lower, upper)


def joint_step_limits(
    robot: Robot, q: Target, dq: Expr, margin: float = 0.0, dt: Optional[float] = None
) -> List[Constraint]:
    """Joint limits on a tangent step ``dq`` taken from the current configuration ``q``.

    For 1-DoF joints (revolute, prismatic, helical) the step keeps the joint
    within its limits: ``lower + margin - q <= dq <= upper - margin - q``.
    With ``dt`` (s), the step is also bounded by the velocity limits,
    ``dt * lower_velocity <= dq <= dt * upper_velocity``, on every tangent
    entry; where both apply, the tighter bound wins.

    Parameters
    ----------
    q : array or casadi parameter, shape (nq,)
        Current configuration.
    dq : casadi SX, shape (nv, 1)
        Tangent step unknown (rad, m).
    """
    q = as_column(q, robot.nq, "configuration q")
    lower: List[Optional[Expr]] = [None] * robot.nv
    upper: List[Optional[Expr]] = [None] * robot.nv
    for joint in robot.joints[1:]:
        if not joint.is_scalar:
            continue
        lo = robot.lower_position_limit[joint.idx_q] + margin
        hi = robot.upper_position_limit[joint.idx_q] - margin
        if lo > hi:
            raise ValueError(f"joint '{joint.name}': margin {margin} leaves an empty position range")
        if np.isfinite(lo):
            lower[joint.idx_v] = lo - q[joint.idx_q]
        if np.isfinite(hi):
            upper[joint.idx_v] = hi - q[joint.idx_q]
    if dt is not None:
        if dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        for i in range(robot.nv):
            vlo, vhi = robot.lower_velocity_limit[i], robot.upper_velocity_limit[i]
            if np.isfinite(vlo):
                lower[i] = dt * vlo if lower[i] is None else ca.fmax(lower[i], dt * vlo)
            if np.isfinite(vhi):
                upper[i] = dt * vhi if upper[i] is None else ca.fmin(upper[i], dt * vhi)
    constraints = []
    lo_idx = [i for i in range(robot.nv) if lower[i] is not None]
    hi_idx = [i for i in range(robot.nv) if upper[i] is not None]
    if lo_idx:
        constraints.append(dq[lo_idx] >= ca.vertcat(*[lower[i] for i in lo_idx]))
    if hi_idx:
        constraints.append(dq[hi_idx] <= ca.vertcat(*[upper[i] for i in hi_idx]))
    return constraints


def joint_velocity_limits(robot: Robot, v: Expr, scale: float = 1.0) -> List[Constraint]:
    """Joint velocity limits for a velocity unknown: ``scale * lower <= v <= scale * upper`` (rad/s, m/s).

    Entries without a finite limit (e.g. the free-flyer) are skipped.

    Parameters
    ----------
    v : casadi SX, shape (nv, 1)
        Velocity variable.
    scale : float
        Fraction of the limits to allow, in (0, 1] typically.
    """
    if scale <= 0:
        raise ValueError(f"scale must be positive, got {scale}")
    return _one_sided(v, scale * robot.lower_velocity_limit, scale * robot.upper_velocity_limit)


def _check_interval(lower: np.ndarray, upper: np.ndarray, what: str) -> None:
    bad = np.flatnonzero(lower > upper)
    if bad.size:
        raise ValueError(f"{what}: lower > upper at entries {bad.tolist()} (margin too large?)")


def _one_sided(x: Expr, lower: np.ndarray, upper: np.ndarray) -> List[Constraint]:
    constraints = []
    lo_idx = np.flatnonzero(np.isfinite(lower)).tolist()
    hi_idx = np.flatnonzero(np.isfinite(upper)).tolist()
    if lo_idx:
        constraints.append(x[lo_idx] >= ca.DM(lower[lo_idx]))
    if hi_idx:
        constraints.append(x[hi_idx] <= ca.DM(upper[hi_idx]))
    return constraints


# ---------------------------------------------------------------------- posture, regularisation
def posture_task(
    robot: Robot, q: Expr, q_ref: Target, joints: Optional[Sequence[Union[str, int]]] = None
) -> Constraint:
    """Joints at a reference posture: ``configuration_error(q, q_ref)[joints] == 0``.

    The error is in the tangent space (rad, m; see
    :meth:`Robot.configuration_error`), one row per degree of freedom of the
    selected joints.

    Parameters
    ----------
    q_ref : array or casadi parameter, shape (nq,)
        Reference configuration, e.g. ``robot.neutral`` or a named
        configuration such as ``robot.reference_configurations["half_sitting"]``.
    joints : sequence of str or int, optional
        Joints to hold; by default all joints except free-flyer (base) joints.
    """
    if joints is None:
        selected = [j for j in robot.joints[1:] if not isinstance(j, FreeFlyerJoint)]
    else:
        selected = [robot.joints[robot.joint_id(j)] for j in joints]
        if any(j is None for j in selected):
            raise ValueError("the universe (joint 0) has no degree of freedom")
    rows = [i for j in selected for i in range(j.idx_v, j.idx_v + j.nv)]
    if not rows:
        raise ValueError("posture task without any degree of freedom")
    error = robot.configuration_error(q, q_ref)
    return error[rows] == 0


def regularisation_task(x: Expr, weight: Union[float, npt.ArrayLike] = 1.0) -> Constraint:
    """Small unknowns: ``weight * x == 0``, the lowest level of a hierarchy.

    Typical use: joint velocities or a tangent step, so that the remaining
    freedom is resolved by the minimum-norm solution.

    Parameters
    ----------
    x : casadi SX
        Unknown (or any expression) to keep small.
    weight : float or array of x's size
        Per-entry weights.
    """
    w = np.asarray(weight, dtype=float)
    if w.size == 1:
        scaled = x if float(w) == 1.0 else float(w) * x
    else:
        scaled = ca.DM(w.reshape(x.shape, order="F")) * x
    return scaled == 0
