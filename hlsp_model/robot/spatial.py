"""Rotations, quaternions and rigid-body exponentials as CasADi expressions.

Conventions follow pinocchio: a quaternion is stored as ``(x, y, z, w)``,
a placement ``(R, p)`` maps coordinates of a child frame into its parent frame
(``x_parent = R @ x_child + p``), and tangent vectors of SE(3) are ordered
``(linear, angular)`` and expressed in the local frame.

The exponential maps switch to their Taylor series below a small rotation angle,
so every expression here has finite derivatives at zero rotation (no square
root of a squared norm is differentiated there).
"""

from __future__ import annotations

from typing import Callable, Tuple, Union

import casadi as ca
import numpy as np

Expr = Union[ca.SX, ca.MX]
Placement = Tuple[Expr, Expr]

#: Below this squared rotation angle (rad^2) the exponentials use Taylor series.
SMALL_ANGLE_SQUARED = 1e-8


def compose(a: Placement, b: Placement) -> Placement:
    """Product of two placements, ``a * b``, each given as ``(R, p)``."""
    ra, pa = a
    rb, pb = b
    return ca.mtimes(ra, rb), pa + ca.mtimes(ra, pb)


def rotation_about_axis(axis: np.ndarray, cos_angle: Expr, sin_angle: Expr) -> Expr:
    """Rotation matrix about a fixed unit ``axis`` from the cosine and sine of the angle.

    Rodrigues' formula ``R = c I + s [a]_x + (1 - c) a a^T`` written entry by
    entry, so that an axis such as ``(1, 0, 0)`` gives the plain matrix
    ``[[1, 0, 0], [0, c, -s], [0, s, c]]`` without spurious operations.
    """
    a = np.asarray(axis, dtype=float).reshape(3)
    outer = np.outer(a, a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    rows = []
    for i in range(3):
        row = []
        for j in range(3):
            cos_coef = (1.0 if i == j else 0.0) - outer[i, j]
            row.append(_linear_combination(outer[i, j], cos_coef, cos_angle, k[i, j], sin_angle))
        rows.append(ca.horzcat(*row))
    return ca.vertcat(*rows)


def _linear_combination(constant: float, c1: float, x1: Expr, c2: float, x2: Expr) -> Expr:
    """``constant + c1 x1 + c2 x2`` without terms whose coefficient is zero."""
    terms = []
    for coef, x in ((c1, x1), (c2, x2)):
        if coef == 1.0:
            terms.append(x)
        elif coef == -1.0:
            terms.append(-x)
        elif coef != 0.0:
            terms.append(coef * x)
    result = terms[0] if terms else 0
    for term in terms[1:]:
        result = result + term
    if constant != 0.0:
        result = constant + result
    return result


def quaternion_to_rotation(quat: Expr) -> Expr:
    """Rotation matrix of a unit quaternion stored as ``(x, y, z, w)``.

    Same formula as Eigen's ``toRotationMatrix`` (used by pinocchio), which
    assumes a unit quaternion and does not normalise.
    """
    x, y, z, w = quat[0], quat[1], quat[2], quat[3]
    tx, ty, tz = 2 * x, 2 * y, 2 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    return ca.vertcat(
        ca.horzcat(1 - (tyy + tzz), txy - twz, txz + twy),
        ca.horzcat(txy + twz, 1 - (txx + tzz), tyz - twx),
        ca.horzcat(txz - twy, tyz + twx, 1 - (txx + tyy)),
    )


def quaternion_product(a: Expr, b: Expr) -> Expr:
    """Hamilton product ``a * b`` of quaternions stored as ``(x, y, z, w)``."""
    av, aw = a[0:3], a[3]
    bv, bw = b[0:3], b[3]
    vec = aw * bv + bw * av + ca.cross(av, bv)
    return ca.vertcat(vec, aw * bw - ca.dot(av, bv))


def first_order_normalize(quat: Expr) -> Expr:
    """First-order projection of a nearly unit quaternion (or complex) onto the unit sphere.

    ``q (3 - |q|^2) / 2``, as in pinocchio's ``firstOrderNormalize``.
    """
    return quat * ((3 - ca.sumsqr(quat)) / 2)


def _series_or_exact(theta2: Expr, series: Callable[[Expr], Expr], exact: Callable[[Expr], Expr]) -> Expr:
    """Evaluate ``series(theta2)`` near zero angle and ``exact(theta2_safe)`` elsewhere.

    The exact branch receives a squared angle that is never below the
    threshold, so neither branch produces NaN or infinite derivatives.
    """
    small = theta2 < SMALL_ANGLE_SQUARED
    safe = ca.if_else(small, 1.0, theta2)
    return ca.if_else(small, series(theta2), exact(safe))


def quaternion_exp(omega: Expr) -> Expr:
    """Unit quaternion ``(x, y, z, w)`` of the rotation vector ``omega`` (rad)."""
    theta2 = ca.sumsqr(omega)

    def half_sinc_exact(t2):
        theta = ca.sqrt(t2)
        return ca.sin(theta / 2) / theta

    def cos_half_exact(t2):
        return ca.cos(ca.sqrt(t2) / 2)

    half_sinc = _series_or_exact(theta2, lambda t2: 0.5 - t2 / 48 + t2**2 / 3840, half_sinc_exact)
    cos_half = _series_or_exact(theta2, lambda t2: 1 - t2 / 8 + t2**2 / 384, cos_half_exact)
    return ca.vertcat(half_sinc * omega, cos_half)


def se3_exp_translation(omega: Expr, linear: Expr) -> Expr:
    """Translation part of ``exp6((linear, omega))``: ``V(omega) @ linear``.

    ``V = I + (1 - cos t) / t^2 [w]_x + (t - sin t) / t^3 [w]_x^2`` with ``t = |omega|``.
    """
    theta2 = ca.sumsqr(omega)

    def a_exact(t2):
        return (1 - ca.cos(ca.sqrt(t2))) / t2

    def b_exact(t2):
        theta = ca.sqrt(t2)
        return (theta - ca.sin(theta)) / (t2 * theta)

    a = _series_or_exact(theta2, lambda t2: 0.5 - t2 / 24 + t2**2 / 720, a_exact)
    b = _series_or_exact(theta2, lambda t2: 1.0 / 6 - t2 / 120 + t2**2 / 5040, b_exact)
    w_x_v = ca.cross(omega, linear)
    return linear + a * w_x_v + b * ca.cross(omega, w_x_v)


def se2_exp_translation(omega: Expr, linear: Expr) -> Expr:
    """Translation part of the SE(2) exponential of ``(vx, vy, omega)`` (local frame).

    ``[[sin w / w, -(1 - cos w) / w], [(1 - cos w) / w, sin w / w]] @ (vx, vy)``.
    """
    theta2 = omega**2
    small = theta2 < SMALL_ANGLE_SQUARED
    safe_omega = ca.if_else(small, 1.0, omega)
    sinc = ca.if_else(small, 1 - theta2 / 6 + theta2**2 / 120, ca.sin(safe_omega) / safe_omega)
    cosc = ca.if_else(
        small,
        omega / 2 - omega * theta2 / 24 + omega * theta2**2 / 720,
        (1 - ca.cos(safe_omega)) / safe_omega,
    )
    return ca.vertcat(sinc * linear[0] - cosc * linear[1], cosc * linear[0] + sinc * linear[1])


def angle_error(c: Expr, s: Expr, c_ref: Expr, s_ref: Expr) -> Expr:
    """``2 sin(d / 2)`` for the angle ``d`` from ``(c_ref, s_ref)`` to ``(c, s)`` (rad), without atan2.

    The planar case of :func:`orientation_error`.
    """
    c_rel = c_ref * c + s_ref * s
    s_rel = c_ref * s - s_ref * c
    return 2 * s_rel / ca.sqrt(ca.fmax(2 * (1 + c_rel), 1e-12))


def orientation_error(rotation: Expr, target_rotation: Expr) -> Expr:
    """Orientation error (rad) of ``rotation`` with respect to ``target_rotation``.

    With ``E = target_rotation^T rotation`` a rotation by angle ``t`` about the
    unit axis ``a`` (expressed in the target frame), the error is

        ``vee(E - E^T) / sqrt(1 + trace E) = 2 sin(t / 2) a``,

    twice the vector part of the quaternion of ``E`` (with non-negative scalar
    part). It is ``t a`` to first order, zero only at ``t = 0`` for
    ``|t| < pi``, and smooth with an invertible Jacobian for ``|t| < pi``: the
    square root is taken of ``1 + trace E``, which is 4 at zero error, so its
    derivatives are finite there and at the target. Unlike the sine error
    ``vee(E - E^T) / 2 = sin(t) a``, its Jacobian does not lose rank at a
    90-degree error. At exactly 180 degrees the expression stays finite (the
    denominator is floored) but the direction is undefined.

    Parameters
    ----------
    rotation, target_rotation : casadi SX/MX or array, shape (3, 3)
        Rotation matrices in the same world frame.

    Returns
    -------
    casadi expression, shape (3, 1)
    """
    e = ca.mtimes(ca.transpose(target_rotation), rotation)
    vee = ca.vertcat(e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1])
    return vee / ca.sqrt(ca.fmax(1 + ca.trace(e), 1e-12))
