"""Symbolic joint models: the placement a joint produces, its integrate and its configuration error.

One class per family of pinocchio joint types; :mod:`hlsp_model.robot.kinematics`
builds them from a ``pin.Model``. :meth:`JointKinematics.motion` is
pinocchio's ``jdata.M`` (the joint frame after the motion, relative to the
frame before it), :meth:`JointKinematics.integrate` the joint's part of
``pinocchio.integrate``. All methods take CasADi SX (or MX) expressions.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Iterator, List, Optional, Tuple

import casadi as ca
import numpy as np

from .spatial import (
    Expr,
    Placement,
    angle_error,
    compose,
    first_order_normalize,
    orientation_error,
    quaternion_exp,
    quaternion_product,
    quaternion_to_rotation,
    rotation_about_axis,
    se2_exp_translation,
    se3_exp_translation,
)

UNIT_AXES = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0]), "Z": np.array([0.0, 0.0, 1.0])}


class JointKinematics(ABC):
    """Symbolic model of one pinocchio joint.

    Attributes
    ----------
    name : str
        Joint name in the pinocchio model.
    index : int
        Joint index in the pinocchio model.
    idx_q, nq : int
        Slice of the configuration vector owned by the joint.
    idx_v, nv : int
        Slice of the velocity (tangent) vector owned by the joint.
    """

    def __init__(self, name: str, index: int, idx_q: int, nq: int, idx_v: int, nv: int) -> None:
        self.name = name
        self.index = index
        self.idx_q = idx_q
        self.nq = nq
        self.idx_v = idx_v
        self.nv = nv

    @abstractmethod
    def motion(self, q: Expr) -> Placement:
        """Placement ``(R, p)`` produced by the joint for the full configuration ``q``."""

    def integrate(self, q_joint: Expr, v_joint: Expr) -> Expr:
        """Joint part of ``pinocchio.integrate``; vector-space joints add."""
        return q_joint + v_joint

    def configuration_error(self, q_joint: Expr, q_ref_joint: Expr) -> Expr:
        """Tangent-space error (nv rows) of the joint configuration with respect to a reference.

        Zero only at equal configurations, with finite derivatives, and equal to
        ``v`` to first order for ``q_joint = integrate(q_ref_joint, v)``.
        Vector-space joints subtract.
        """
        return q_joint - q_ref_joint

    @property
    def is_scalar(self) -> bool:
        """True for 1-DoF joints whose coordinate is also their velocity (angle or length)."""
        return self.nq == 1 and self.nv == 1


class ScrewJoint(JointKinematics):
    """1-DoF joint moving along a fixed screw through the joint origin.

    Covers revolute (rotation ``angle`` (rad) about ``angular_axis``), prismatic
    (translation ``angle * linear_axis`` (m)) and helical joints (both). The
    coordinate is ``theta = scaling * q[idx_q] + offset`` (scaling 1 and offset
    0 except for mimic joints).
    """

    def __init__(
        self,
        name: str,
        index: int,
        idx_q: int,
        nq: int,
        idx_v: int,
        nv: int,
        angular_axis: Optional[np.ndarray],
        linear_axis: Optional[np.ndarray],
        scaling: float = 1.0,
        offset: float = 0.0,
    ) -> None:
        super().__init__(name, index, idx_q, nq, idx_v, nv)
        if angular_axis is not None:
            angular_axis = np.asarray(angular_axis, dtype=float).reshape(3)
            if abs(np.linalg.norm(angular_axis) - 1.0) > 1e-9:
                raise ValueError(f"joint '{name}': rotation axis {angular_axis} is not a unit vector")
        self.angular_axis = angular_axis
        self.linear_axis = None if linear_axis is None else np.asarray(linear_axis, dtype=float).reshape(3)
        self.scaling = float(scaling)
        self.offset = float(offset)

    def coordinate(self, q: Expr) -> Expr:
        """Joint angle (rad) or displacement (m) for the full configuration ``q``."""
        theta = q[self.idx_q]
        if self.scaling != 1.0:
            theta = self.scaling * theta
        if self.offset != 0.0:
            theta = theta + self.offset
        return theta

    def motion(self, q: Expr) -> Placement:
        theta = self.coordinate(q)
        if self.angular_axis is None:
            rotation = ca.DM.eye(3)
        else:
            rotation = rotation_about_axis(self.angular_axis, ca.cos(theta), ca.sin(theta))
        if self.linear_axis is None:
            translation = ca.DM.zeros(3, 1)
        else:
            translation = ca.DM(self.linear_axis) * theta
        return rotation, translation


class UnboundedRevoluteJoint(JointKinematics):
    """Revolute joint without limits, configuration ``(cos, sin)`` of the angle (nq = 2, nv = 1)."""

    def __init__(self, name: str, index: int, idx_q: int, idx_v: int, axis: np.ndarray) -> None:
        super().__init__(name, index, idx_q, 2, idx_v, 1)
        self.axis = np.asarray(axis, dtype=float).reshape(3)

    def motion(self, q: Expr) -> Placement:
        c, s = q[self.idx_q], q[self.idx_q + 1]
        return rotation_about_axis(self.axis, c, s), ca.DM.zeros(3, 1)

    def integrate(self, q_joint: Expr, v_joint: Expr) -> Expr:
        c, s = q_joint[0], q_joint[1]
        cw, sw = ca.cos(v_joint[0]), ca.sin(v_joint[0])
        return first_order_normalize(ca.vertcat(cw * c - sw * s, sw * c + cw * s))

    def configuration_error(self, q_joint: Expr, q_ref_joint: Expr) -> Expr:
        return angle_error(q_joint[0], q_joint[1], q_ref_joint[0], q_ref_joint[1])


class SphericalJoint(JointKinematics):
    """Ball joint, configuration a unit quaternion ``(x, y, z, w)``, velocity in the child frame (rad/s)."""

    def __init__(self, name: str, index: int, idx_q: int, idx_v: int) -> None:
        super().__init__(name, index, idx_q, 4, idx_v, 3)

    def motion(self, q: Expr) -> Placement:
        return quaternion_to_rotation(q[self.idx_q : self.idx_q + 4]), ca.DM.zeros(3, 1)

    def integrate(self, q_joint: Expr, v_joint: Expr) -> Expr:
        return _quaternion_integrate(q_joint, v_joint, same_hemisphere=False)

    def configuration_error(self, q_joint: Expr, q_ref_joint: Expr) -> Expr:
        return orientation_error(quaternion_to_rotation(q_joint), quaternion_to_rotation(q_ref_joint))


class FreeFlyerJoint(JointKinematics):
    """Floating base: ``(x, y, z)`` (m) then a unit quaternion ``(qx, qy, qz, qw)``.

    The velocity ``(linear (m/s), angular (rad/s))`` is expressed in the base
    frame and integrated with the SE(3) exponential, like ``pinocchio.integrate``.
    """

    def __init__(self, name: str, index: int, idx_q: int, idx_v: int) -> None:
        super().__init__(name, index, idx_q, 7, idx_v, 6)

    def motion(self, q: Expr) -> Placement:
        i = self.idx_q
        return quaternion_to_rotation(q[i + 3 : i + 7]), q[i : i + 3]

    def integrate(self, q_joint: Expr, v_joint: Expr) -> Expr:
        position, quat = q_joint[0:3], q_joint[3:7]
        linear, angular = v_joint[0:3], v_joint[3:6]
        step = ca.mtimes(quaternion_to_rotation(quat), se3_exp_translation(angular, linear))
        return ca.vertcat(position + step, _quaternion_integrate(quat, angular, same_hemisphere=True))

    def configuration_error(self, q_joint: Expr, q_ref_joint: Expr) -> Expr:
        """Position difference in the reference base frame (m), then the orientation error (rad)."""
        rotation_ref = quaternion_to_rotation(q_ref_joint[3:7])
        return ca.vertcat(
            ca.mtimes(rotation_ref.T, q_joint[0:3] - q_ref_joint[0:3]),
            orientation_error(quaternion_to_rotation(q_joint[3:7]), rotation_ref),
        )


class PlanarJoint(JointKinematics):
    """Planar joint: ``(x, y)`` (m) and ``(cos, sin)`` of the yaw; velocity ``(vx, vy, wz)`` in the child frame."""

    def __init__(self, name: str, index: int, idx_q: int, idx_v: int) -> None:
        super().__init__(name, index, idx_q, 4, idx_v, 3)

    def motion(self, q: Expr) -> Placement:
        i = self.idx_q
        c, s = q[i + 2], q[i + 3]
        return rotation_about_axis(UNIT_AXES["Z"], c, s), ca.vertcat(q[i], q[i + 1], 0)

    def integrate(self, q_joint: Expr, v_joint: Expr) -> Expr:
        c, s = q_joint[2], q_joint[3]
        cw, sw = ca.cos(v_joint[2]), ca.sin(v_joint[2])
        t = se2_exp_translation(v_joint[2], v_joint[0:2])
        return ca.vertcat(
            q_joint[0] + c * t[0] - s * t[1],
            q_joint[1] + s * t[0] + c * t[1],
            c * cw - s * sw,
            s * cw + c * sw,
        )

    def configuration_error(self, q_joint: Expr, q_ref_joint: Expr) -> Expr:
        """Position difference in the reference frame (m), then the yaw error (rad)."""
        c, s = q_ref_joint[2], q_ref_joint[3]
        dx, dy = q_joint[0] - q_ref_joint[0], q_joint[1] - q_ref_joint[1]
        return ca.vertcat(c * dx + s * dy, -s * dx + c * dy, angle_error(q_joint[2], q_joint[3], c, s))


class TranslationJoint(JointKinematics):
    """3-DoF translation joint ``(x, y, z)`` (m)."""

    def __init__(self, name: str, index: int, idx_q: int, idx_v: int) -> None:
        super().__init__(name, index, idx_q, 3, idx_v, 3)

    def motion(self, q: Expr) -> Placement:
        return ca.DM.eye(3), q[self.idx_q : self.idx_q + 3]


class SphericalZYXJoint(JointKinematics):
    """Ball joint with Euler angles ``(z, y, x)`` (rad): ``R = Rz(q0) Ry(q1) Rx(q2)``; velocity = angle rates."""

    def __init__(self, name: str, index: int, idx_q: int, idx_v: int) -> None:
        super().__init__(name, index, idx_q, 3, idx_v, 3)

    def motion(self, q: Expr) -> Placement:
        i = self.idx_q
        rotation = ca.DM.eye(3)
        for axis, angle in zip("ZYX", (q[i], q[i + 1], q[i + 2])):
            rotation = ca.mtimes(rotation, rotation_about_axis(UNIT_AXES[axis], ca.cos(angle), ca.sin(angle)))
        return rotation, ca.DM.zeros(3, 1)


class UniversalJoint(JointKinematics):
    """Two revolute axes in series (rad): ``R = R(axis1, q0) R(axis2, q1)``."""

    def __init__(self, name: str, index: int, idx_q: int, idx_v: int, axis1: np.ndarray, axis2: np.ndarray) -> None:
        super().__init__(name, index, idx_q, 2, idx_v, 2)
        self.axes = (np.asarray(axis1, dtype=float), np.asarray(axis2, dtype=float))

    def motion(self, q: Expr) -> Placement:
        a, b = q[self.idx_q], q[self.idx_q + 1]
        rotation = ca.mtimes(
            rotation_about_axis(self.axes[0], ca.cos(a), ca.sin(a)),
            rotation_about_axis(self.axes[1], ca.cos(b), ca.sin(b)),
        )
        return rotation, ca.DM.zeros(3, 1)


class CompositeJoint(JointKinematics):
    """Sub-joints in series, each after its own fixed placement: ``M = P_1 M_1(q) P_2 M_2(q) ...``."""

    def __init__(
        self,
        name: str,
        index: int,
        idx_q: int,
        nq: int,
        idx_v: int,
        nv: int,
        parts: List[Tuple[Placement, JointKinematics]],
    ) -> None:
        super().__init__(name, index, idx_q, nq, idx_v, nv)
        self.parts = parts  # (fixed placement before the sub-joint, sub-joint), in order

    def motion(self, q: Expr) -> Placement:
        placement = None
        for fixed, joint in self.parts:
            local = compose(fixed, joint.motion(q))
            placement = local if placement is None else compose(placement, local)
        return placement

    def _split(
        self, q_joint: Expr, v_joint: Optional[Expr] = None
    ) -> Iterator[Tuple[JointKinematics, Expr, Optional[Expr]]]:
        for _, joint in self.parts:
            a, b = joint.idx_q - self.idx_q, joint.idx_v - self.idx_v
            yield joint, q_joint[a : a + joint.nq], None if v_joint is None else v_joint[b : b + joint.nv]

    def integrate(self, q_joint: Expr, v_joint: Expr) -> Expr:
        return ca.vertcat(*[j.integrate(qj, vj) for j, qj, vj in self._split(q_joint, v_joint)])

    def configuration_error(self, q_joint: Expr, q_ref_joint: Expr) -> Expr:
        errors = []
        for (joint, qj, _), (_, rj, _) in zip(self._split(q_joint), self._split(q_ref_joint)):
            errors.append(joint.configuration_error(qj, rj))
        return ca.vertcat(*errors)


def _quaternion_integrate(quat: Expr, omega: Expr, same_hemisphere: bool) -> Expr:
    """``quat * exp(omega)``, first-order normalised, as pinocchio's SO(3) and SE(3) integrate.

    With ``same_hemisphere`` (pinocchio's SE(3)) the sign is flipped when the
    result is in the other hemisphere than ``quat``, which happens for steps
    beyond pi; the rotation is the same either way.
    """
    result = quaternion_product(quat, quaternion_exp(omega))
    if same_hemisphere:
        result = ca.if_else(ca.dot(result, quat) < 0, -result, result)
    return first_order_normalize(result)
