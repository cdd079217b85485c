"""The :class:`Robot`: forward kinematics, centre of mass and integrate of a
pinocchio model, as CasADi expressions."""

from __future__ import annotations

import difflib
from collections import OrderedDict
from pathlib import Path
from typing import Dict, List, Optional, Union

import casadi as ca
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from .joints import JointKinematics
from .kinematics import joint_kinematics
from .spatial import Expr, Placement, compose

FrameRef = Union[str, int]

# pinocchio marks a missing limit with +-DBL_MAX; anything this large is "no limit".
_NO_LIMIT = 1e300
_CACHE_SIZE = 16


def _limits(values: np.ndarray, side: float, has_limit: Optional[np.ndarray] = None) -> np.ndarray:
    """Copy of a limit vector with ``side * inf`` where pinocchio stores +-DBL_MAX or no limit applies."""
    out = np.array(values, dtype=float)
    missing = np.abs(out) >= _NO_LIMIT
    if has_limit is not None:
        missing |= ~has_limit
    out[missing] = side * np.inf
    return out


def as_column(x: Union[Expr, npt.ArrayLike], n: int, what: str) -> Expr:
    """``x`` as a CasADi column of ``n`` entries: expressions are checked, numbers become SX constants."""
    if isinstance(x, (ca.SX, ca.MX)):
        if x.shape == (1, n) and n != 1:
            x = x.T
        if x.shape != (n, 1):
            raise ValueError(f"{what} must have shape ({n}, 1), got {x.shape}")
        return x
    arr = np.asarray(x, dtype=float).reshape(-1)
    if arr.size != n:
        raise ValueError(f"{what} must have {n} entries, got {arr.size}")
    return ca.SX(ca.DM(arr))


def _configuration_limit_mask(model: pin.Model) -> np.ndarray:
    """Which configuration entries carry a position limit (not quaternion or (cos, sin) entries).

    Built joint by joint because ``Model.hasConfigurationLimit`` of pinocchio
    4.1 returns two entries for helical joints (nq = 1).
    """
    mask = np.ones(model.nq, dtype=bool)
    for joint in model.joints[1:]:
        if joint.nq == 0:
            continue
        flags = list(joint.hasConfigurationLimit)
        if len(flags) == joint.nq:
            mask[joint.idx_q : joint.idx_q + joint.nq] = flags
    return mask


class _ForwardKinematics:
    """Joint placements in the world frame for one configuration expression, built on demand."""

    def __init__(self, robot: "Robot", q: Expr) -> None:
        self.q = q
        self._robot = robot
        self._world: List[Optional[Placement]] = [None] * robot.model.njoints

    def joint(self, index: int) -> Placement:
        chain = []
        i = index
        while i > 0 and self._world[i] is None:
            chain.append(i)
            i = self._robot.model.parents[i]
        for i in reversed(chain):
            local = compose(self._robot._joint_placements[i], self._robot.joints[i].motion(self.q))
            parent = self._robot.model.parents[i]
            self._world[i] = local if parent == 0 else compose(self._world[parent], local)
        if index == 0:
            return ca.DM.eye(3), ca.DM.zeros(3, 1)
        return self._world[index]


class Robot:
    """Kinematics of a pinocchio model as CasADi expressions.

    Every method taking a configuration ``q`` accepts a CasADi SX symbol or
    expression of shape ``(nq, 1)`` (MX works too) or a numeric vector, and
    returns CasADi expressions built from ``model.parents``,
    ``model.jointPlacements``, the joint types, ``model.frames`` and
    ``model.inertias`` (no ``pinocchio.casadi`` needed). Joint placements are
    cached per configuration object, so asking for many frames of the same
    ``q`` shares the kinematic chain.

    Parameters
    ----------
    model : pinocchio.Model
        The robot model. Supported joint types: see
        :data:`hlsp_model.robot.kinematics.SUPPORTED_JOINT_TYPES`.

    Attributes
    ----------
    model : pinocchio.Model
    nq, nv : int
        Sizes of the configuration and of the velocity (tangent) vectors.
    neutral : numpy.ndarray, shape (nq,)
        Neutral configuration (``pinocchio.neutral``).
    lower_position_limit, upper_position_limit : numpy.ndarray, shape (nq,)
        Joint position limits (rad or m); ``-inf``/``inf`` where the joint has
        no limit (free-flyer orientation, unbounded revolute joints, limits
        pinocchio stores as ``DBL_MAX``).
    lower_velocity_limit, upper_velocity_limit : numpy.ndarray, shape (nv,)
        Joint velocity limits (rad/s or m/s), ``-inf``/``inf`` where none.
    joints : list of JointKinematics
        Symbolic joint models, index 0 (the universe) is ``None``.
    reference_configurations : dict of str to numpy.ndarray
        Named configurations of the model (e.g. ``"half_sitting"`` from an SRDF).

    Raises
    ------
    UnsupportedJointError
        If the model contains a joint type without a symbolic model.
    """

    def __init__(self, model: pin.Model) -> None:
        self.model = model
        self.nq = int(model.nq)
        self.nv = int(model.nv)
        self.joints: List[Optional[JointKinematics]] = [None] + [
            joint_kinematics(model, i) for i in range(1, model.njoints)
        ]
        self.neutral = np.array(pin.neutral(model))
        has_q_limit = _configuration_limit_mask(model)
        self.lower_position_limit = _limits(model.lowerPositionLimit, -1.0, has_q_limit)
        self.upper_position_limit = _limits(model.upperPositionLimit, 1.0, has_q_limit)
        if hasattr(model, "lowerVelocityLimit"):
            # pinocchio 4 fills lowerVelocityLimit from a URDF's (positive) velocity
            # magnitude: a positive lower limit means -magnitude
            lower = np.array(model.lowerVelocityLimit, dtype=float)
            self.lower_velocity_limit = _limits(np.where(lower > 0, -lower, lower), -1.0)
            self.upper_velocity_limit = _limits(model.upperVelocityLimit, 1.0)
        else:  # pinocchio < 4: symmetric limits only
            self.lower_velocity_limit = -_limits(model.velocityLimit, 1.0)
            self.upper_velocity_limit = _limits(model.velocityLimit, 1.0)
        self.reference_configurations: Dict[str, np.ndarray] = {
            entry.key(): np.array(entry.data()) for entry in model.referenceConfigurations
        }
        self._joint_placements: List[Placement] = [
            (ca.DM(np.array(m.rotation)), ca.DM(np.array(m.translation))) for m in model.jointPlacements
        ]
        self._masses = np.array([inertia.mass for inertia in model.inertias])
        self._cache: "OrderedDict[int, _ForwardKinematics]" = OrderedDict()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(
        cls, path: Union[str, Path], floating_base: bool = False, srdf: Optional[Union[str, Path]] = None
    ) -> "Robot":
        """Load a robot from a URDF file.

        Parameters
        ----------
        path : str or Path
            URDF file. Meshes are not needed (only kinematics and inertias are read).
        floating_base : bool
            Add a ``JointModelFreeFlyer`` root joint (a humanoid or any mobile base):
            7 more configuration entries (position (m), quaternion ``(x, y, z, w)``)
            and 6 more velocity entries.
        srdf : str or Path, optional
            SRDF file whose named configurations (e.g. ``half_sitting``) go to
            :attr:`reference_configurations`.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"URDF file not found: {path}")
        if floating_base:
            model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
        else:
            model = pin.buildModelFromUrdf(str(path))
        if srdf is not None:
            if not Path(srdf).is_file():
                raise FileNotFoundError(f"SRDF file not found: {srdf}")
            pin.loadReferenceConfigurations(model, str(srdf), False)
        return cls(model)

    @classmethod
    def talos(cls, floating_base: bool = True) -> "Robot":
        """Talos from the optional example-robot-data wheel; see :func:`hlsp_model.robot.models.talos`."""
        from .models import talos

        return talos(floating_base)

    def __repr__(self) -> str:
        return f"Robot({self.model.name!r}, nq={self.nq}, nv={self.nv}, frames={self.model.nframes})"

    # ------------------------------------------------------------------ names
    @property
    def frame_names(self) -> List[str]:
        """Names of all frames of the model, in index order."""
        return [frame.name for frame in self.model.frames]

    @property
    def joint_names(self) -> List[str]:
        """Names of all joints, index 0 being the universe."""
        return list(self.model.names)

    def frame_id(self, frame: FrameRef) -> int:
        """Index of a frame given by name or index; ``KeyError`` naming close matches otherwise."""
        if isinstance(frame, (int, np.integer)):
            if not 0 <= frame < self.model.nframes:
                raise KeyError(f"frame index {frame} out of range [0, {self.model.nframes})")
            return int(frame)
        if not self.model.existFrame(frame):
            close = difflib.get_close_matches(frame, self.frame_names, n=3)
            hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
            raise KeyError(f"no frame named {frame!r} in model {self.model.name!r}{hint}")
        return int(self.model.getFrameId(frame))

    def joint_id(self, joint: FrameRef) -> int:
        """Index of a joint given by name or index."""
        if isinstance(joint, (int, np.integer)):
            if not 0 <= joint < self.model.njoints:
                raise KeyError(f"joint index {joint} out of range [0, {self.model.njoints})")
            return int(joint)
        if not self.model.existJointName(joint):
            close = difflib.get_close_matches(joint, self.joint_names, n=3)
            hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
            raise KeyError(f"no joint named {joint!r} in model {self.model.name!r}{hint}")
        return int(self.model.getJointId(joint))

    # ------------------------------------------------------------------ inputs
    def _kinematics(self, q: Union[Expr, npt.ArrayLike]) -> _ForwardKinematics:
        q = as_column(q, self.nq, "configuration q")
        key = id(q)
        fk = self._cache.get(key)
        if fk is not None and fk.q is q:
            self._cache.move_to_end(key)
            return fk
        fk = _ForwardKinematics(self, q)
        self._cache[key] = fk
        if len(self._cache) > _CACHE_SIZE:
            self._cache.popitem(last=False)
        return fk

    # ------------------------------------------------------------------ kinematics
    def joint_placement(self, q: Union[Expr, npt.ArrayLike], joint: FrameRef) -> Placement:
        """World placement ``(R, p)`` of a joint frame (pinocchio's ``data.oMi``)."""
        return self._kinematics(q).joint(self.joint_id(joint))

    def frame_placement(self, q: Union[Expr, npt.ArrayLike], frame: FrameRef) -> Placement:
        """World placement of a frame (pinocchio's ``data.oMf``).

        Parameters
        ----------
        q : casadi SX, shape (nq, 1), or array
            Configuration.
        frame : str or int
            Frame name or index.

        Returns
        -------
        (R, p) : tuple of casadi expressions
            Rotation matrix (3, 3) and position (3, 1) (m) of the frame in the world frame.
        """
        frame_index = self.frame_id(frame)
        data = self.model.frames[frame_index]
        parent = self._kinematics(q).joint(int(data.parentJoint))
        placement = data.placement
        if placement.isIdentity():
            return parent
        return compose(parent, (ca.DM(np.array(placement.rotation)), ca.DM(np.array(placement.translation))))

    def frame_position(self, q: Union[Expr, npt.ArrayLike], frame: FrameRef) -> Expr:
        """World position (m) of a frame origin, shape (3, 1)."""
        return self.frame_placement(q, frame)[1]

    def frame_rotation(self, q: Union[Expr, npt.ArrayLike], frame: FrameRef) -> Expr:
        """Rotation matrix (3, 3) of a frame in the world frame."""
        return self.frame_placement(q, frame)[0]

    @property
    def mass(self) -> float:
        """Total mass (kg) of the bodies attached to the joints (the universe excluded, as pinocchio)."""
        return float(self._masses[1:].sum())

    def com(self, q: Union[Expr, npt.ArrayLike]) -> Expr:
        """Centre of mass (m) in the world frame, shape (3, 1), as ``pinocchio.centerOfMass``."""
        total = self.mass
        if total <= 0.0:
            raise ValueError(f"model {self.model.name!r} has no mass: the centre of mass is undefined")
        fk = self._kinematics(q)
        moment = ca.DM.zeros(3, 1)
        for i in range(1, self.model.njoints):
            mass = self._masses[i]
            if mass == 0.0:
                continue
            rotation, position = fk.joint(i)
            lever = ca.DM(np.array(self.model.inertias[i].lever))
            moment = moment + mass * (position + ca.mtimes(rotation, lever))
        return moment / total

    # ------------------------------------------------------------------ configuration space
    def integrate(self, q: Union[Expr, npt.ArrayLike], dv: Union[Expr, npt.ArrayLike]) -> Expr:
        """Configuration reached from ``q`` along the tangent step ``dv`` (``pinocchio.integrate``).

        This is the retraction to give a manifold variable of a hierarchy
        (``h.variable("q", robot.nq, tangent=robot.nv, integrate=robot.integrate)``):
        free-flyer joints follow the SE(3) exponential of the step in the base
        frame, spherical joints multiply their quaternion by the exponential,
        unbounded revolute joints rotate their ``(cos, sin)`` pair, other joints
        add. Quaternions and ``(cos, sin)`` pairs are first-order normalised as
        in pinocchio. Finite derivatives everywhere, in particular at ``dv = 0``.

        Parameters
        ----------
        q : casadi SX, shape (nq, 1), or array
            Configuration.
        dv : casadi SX, shape (nv, 1), or array
            Tangent step (rad, m; a velocity times a time step).

        Returns
        -------
        casadi SX, shape (nq, 1)
        """
        q = as_column(q, self.nq, "configuration q")
        dv = as_column(dv, self.nv, "tangent step dv")
        parts = []
        covered = 0
        for joint in self.joints[1:]:
            if joint.nq == 0:
                continue
            if joint.idx_q > covered:  # entries owned by no joint (not in pinocchio models)
                parts.append(q[covered : joint.idx_q])
            parts.append(
                joint.integrate(q[joint.idx_q : joint.idx_q + joint.nq], dv[joint.idx_v : joint.idx_v + joint.nv])
            )
            covered = joint.idx_q + joint.nq
        return ca.vertcat(*parts) if parts else q

    def configuration_error(self, q: Union[Expr, npt.ArrayLike], q_ref: Union[Expr, npt.ArrayLike]) -> Expr:
        """Tangent-space error of ``q`` with respect to ``q_ref``, shape (nv, 1).

        Zero exactly when the two configurations are equal (up to the sign of
        quaternions), with finite derivatives everywhere and
        ``configuration_error(integrate(q_ref, dv), q_ref) = dv`` to first
        order. Per joint: 1-DoF joints ``q - q_ref`` (rad or m); rotations
        (spherical joints, free-flyer and planar orientation, unbounded
        revolute joints) the orientation error ``2 sin(t / 2) a`` of
        :func:`~hlsp_model.robot.spatial.orientation_error`; free-flyer and
        planar positions the position difference in the reference base frame.
        No sqrt-based logarithm is used, unlike ``pinocchio.difference``.
        """
        q = as_column(q, self.nq, "configuration q")
        q_ref = as_column(q_ref, self.nq, "reference configuration q_ref")
        parts = []
        for joint in self.joints[1:]:
            if joint.nv == 0:
                continue
            a, n = joint.idx_q, joint.nq
            parts.append(joint.configuration_error(q[a : a + n], q_ref[a : a + n]))
        return ca.vertcat(*parts)

