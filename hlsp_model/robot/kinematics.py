"""Conversion of pinocchio joint models into symbolic :mod:`~hlsp_model.robot.joints`.

:func:`joint_kinematics` reads the joint type (``shortname()``), axes, pitch,
mimic scaling and offset, and composite sub-joints from a ``pin.Model``.
Where pinocchio's Python bindings do not expose a parameter (the axis of
``JointModelRevoluteUnboundedUnaligned``, the joint inside a mimic joint) it
is recovered from the joint's numeric ``calc`` and checked.
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence, Tuple

import casadi as ca
import numpy as np
import pinocchio as pin

from .joints import (
    UNIT_AXES,
    CompositeJoint,
    FreeFlyerJoint,
    JointKinematics,
    PlanarJoint,
    ScrewJoint,
    SphericalJoint,
    SphericalZYXJoint,
    TranslationJoint,
    UnboundedRevoluteJoint,
    UniversalJoint,
)

SUPPORTED_JOINT_TYPES = (
    "FreeFlyer",
    "RX, RY, RZ",
    "RevoluteUnaligned",
    "RUBX, RUBY, RUBZ",
    "RevoluteUnboundedUnaligned",
    "PX, PY, PZ",
    "PrismaticUnaligned",
    "HX, HY, HZ",
    "HelicalUnaligned",
    "Spherical",
    "Planar",
    "Translation",
    "SphericalZYX",
    "Universal",
    "Composite (of supported joints)",
    "Mimic (of a 1-DoF revolute, prismatic or helical joint)",
)


class UnsupportedJointError(NotImplementedError):
    """Raised for a pinocchio joint type that has no symbolic model here."""


def _probe_screw(
    joint_model, name: str, configuration: Callable[[float], np.ndarray], rate: float, offset: float
) -> Tuple[Optional[np.ndarray], Optional[np.ndarray]]:
    """Recover the screw axes of a 1-DoF joint from pinocchio's numeric ``calc``.

    ``configuration(x)`` is a configuration vector giving the joint the value
    ``x``; the joint coordinate is ``rate * x + offset``. Returns
    ``(angular_axis, linear_axis)``, ``None`` for a zero axis, after checking
    that the screw model reproduces ``calc`` at another value.
    """
    data = joint_model.createData()

    def placement(x: float) -> pin.SE3:
        joint_model.calc(data, configuration(x))
        return pin.SE3(data.M)

    step = 0.5 / abs(rate)
    delta = placement(0.0).inverse() * placement(step)
    angle = rate * step
    angular = pin.log3(delta.rotation) / angle
    linear = delta.translation / angle
    angular[np.abs(angular) < 1e-12] = 0.0
    linear[np.abs(linear) < 1e-12] = 0.0
    norm = np.linalg.norm(angular)
    angular_axis = angular / norm if norm > 0 else None
    linear_axis = linear if np.any(linear) else None
    check = ScrewJoint(name, 0, 0, 1, 0, 1, angular_axis, linear_axis, rate, offset)
    x = 1.7 * step
    rotation, translation = check.motion(ca.DM([x]))
    expected = placement(x)
    if not (
        np.allclose(np.array(rotation), expected.rotation, atol=1e-9)
        and np.allclose(np.array(translation).ravel(), expected.translation, atol=1e-9)
    ):
        raise UnsupportedJointError(
            f"joint '{name}': its motion is not a screw motion about an axis through the joint origin"
        )
    return angular_axis, linear_axis


def _unit_value_configuration(joint_model, values: Callable[[float], Sequence[float]]):
    """``x -> configuration vector`` with ``values(x)`` at the joint's own configuration indices."""

    def configuration(x: float) -> np.ndarray:
        entries = list(values(x))
        q = np.zeros(joint_model.idx_q + len(entries))
        q[joint_model.idx_q :] = entries
        return q

    return configuration


def _mimic(joint, name: str, index: int, iq: int, iv: int) -> ScrewJoint:
    mimic = joint.extract()
    description = str(mimic)
    marker = "Mimicking joint type:"
    inner = description.split(marker)[-1].split()[0] if marker in description else "unknown"
    if joint.nvExtended != 1:
        raise UnsupportedJointError(
            f"joint {index} '{name}': mimic of a {inner} joint with {joint.nvExtended} DoF; "
            "only mimics of 1-DoF revolute, prismatic or helical joints are supported"
        )
    if mimic.scaling == 0.0:
        raise UnsupportedJointError(f"joint {index} '{name}': mimic joint with zero scaling; use a fixed joint")
    configuration = _unit_value_configuration(mimic, lambda x: [x])
    angular, linear = _probe_screw(mimic, name, configuration, mimic.scaling, mimic.offset)
    return ScrewJoint(name, index, iq, 0, iv, 0, angular, linear, mimic.scaling, mimic.offset)


def _composite(joint, name: str, index: int, iq: int, iv: int) -> CompositeJoint:
    composite = joint.extract()
    parts = []
    sub_q, sub_v = iq, iv  # sub-joints own consecutive slices of the composite's configuration
    for k, (sub, fixed) in enumerate(zip(composite.joints, composite.jointPlacements)):
        sub_joint = _from_joint_model(sub, f"{name}[{k}]", index, sub_q, sub_v)
        parts.append(((ca.DM(np.array(fixed.rotation)), ca.DM(np.array(fixed.translation))), sub_joint))
        sub_q, sub_v = sub_q + sub.nq, sub_v + sub.nv
    return CompositeJoint(name, index, iq, joint.nq, iv, joint.nv, parts)


def _from_joint_model(joint, name: str, index: int, iq: int, iv: int) -> JointKinematics:
    """Symbolic model of a pinocchio joint model whose configuration starts at ``iq``, velocity at ``iv``."""
    kind = joint.shortname().removeprefix("JointModel")
    if kind in ("RX", "RY", "RZ"):
        return ScrewJoint(name, index, iq, 1, iv, 1, UNIT_AXES[kind[1]], None)
    if kind in ("PX", "PY", "PZ"):
        return ScrewJoint(name, index, iq, 1, iv, 1, None, UNIT_AXES[kind[1]])
    if kind in ("HX", "HY", "HZ"):
        axis = UNIT_AXES[kind[1]]
        return ScrewJoint(name, index, iq, 1, iv, 1, axis, joint.extract().pitch * axis)
    if kind == "RevoluteUnaligned":
        return ScrewJoint(name, index, iq, 1, iv, 1, np.array(joint.extract().axis), None)
    if kind == "PrismaticUnaligned":
        return ScrewJoint(name, index, iq, 1, iv, 1, None, np.array(joint.extract().axis))
    if kind == "HelicalUnaligned":
        helical = joint.extract()
        axis = np.array(helical.axis)
        return ScrewJoint(name, index, iq, 1, iv, 1, axis, helical.pitch * axis)
    if kind in ("RUBX", "RUBY", "RUBZ"):
        return UnboundedRevoluteJoint(name, index, iq, iv, UNIT_AXES[kind[3]])
    if kind == "RevoluteUnboundedUnaligned":
        # pinocchio's Python bindings do not expose this joint's axis: read it from calc.
        unbounded = joint.extract()
        configuration = _unit_value_configuration(unbounded, lambda x: [np.cos(x), np.sin(x)])
        axis, _ = _probe_screw(unbounded, name, configuration, 1.0, 0.0)
        return UnboundedRevoluteJoint(name, index, iq, iv, axis)
    if kind == "Spherical":
        return SphericalJoint(name, index, iq, iv)
    if kind == "SphericalZYX":
        return SphericalZYXJoint(name, index, iq, iv)
    if kind == "Universal":
        universal = joint.extract()
        return UniversalJoint(name, index, iq, iv, np.array(universal.axis1), np.array(universal.axis2))
    if kind == "FreeFlyer":
        return FreeFlyerJoint(name, index, iq, iv)
    if kind == "Planar":
        return PlanarJoint(name, index, iq, iv)
    if kind == "Translation":
        return TranslationJoint(name, index, iq, iv)
    if kind == "Composite":
        return _composite(joint, name, index, iq, iv)
    if kind == "Mimic":
        return _mimic(joint, name, index, iq, iv)
    raise UnsupportedJointError(
        f"joint {index} '{name}' has type {joint.shortname()}, which hlsp_model.robot cannot "
        f"express symbolically; supported types: {'; '.join(SUPPORTED_JOINT_TYPES)}"
    )


def joint_kinematics(model: pin.Model, index: int) -> JointKinematics:
    """Symbolic model of joint ``index`` of a pinocchio model.

    Raises
    ------
    UnsupportedJointError
        For a joint type not in :data:`SUPPORTED_JOINT_TYPES`; the message names
        the joint and its type.
    """
    joint = model.joints[index]
    return _from_joint_model(joint, model.names[index], index, joint.idx_q, joint.idx_v)
