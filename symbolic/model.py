"""The "mixed" quadrotor UAV model, equations (1)-(2) of the paper.

``m x_ddot = -lambda R e3 + m g e3 + delta`` (1) and ``R_dot = R S(w)`` (2), with ``x`` in the
NED (north-east-down) inertial frame, ``e3 = (0, 0, 1)`` pointing down, ``lambda`` the thrust
along the body down axis (so a hovering UAV has ``lambda = m g > 0``), ``w`` the body rates and
``S(a) b = a x b``.
"""

from __future__ import annotations

import sympy as sp

from .calculus import matrix3, vector

__all__ = [
    "E3",
    "skew",
    "vee",
    "translational_acceleration",
    "attitude_rate",
    "UavSymbols",
]

#: Down direction of the NED frame, e3 of (1).
E3 = sp.Matrix([0, 0, 1])


def skew(a: sp.Matrix) -> sp.Matrix:
    """Skew-symmetric operator S(a) of (2): ``S(a) b = a x b``.

    Parameters
    ----------
    a : sympy.Matrix
        3x1 vector.

    Returns
    -------
    sympy.Matrix
        3x3 skew-symmetric matrix.
    """
    return sp.Matrix([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def vee(S: sp.Matrix) -> sp.Matrix:
    """Inverse of :func:`skew`: the vector ``a`` with ``S(a) = S`` (S skew-symmetric).

    Parameters
    ----------
    S : sympy.Matrix
        3x3 skew-symmetric matrix.

    Returns
    -------
    sympy.Matrix
        3x1 vector.
    """
    return sp.Matrix([S[2, 1], S[0, 2], S[1, 0]])


def translational_acceleration(
    lam: sp.Expr, R: sp.Matrix, m: sp.Expr, g: sp.Expr, delta: sp.Matrix | None = None
) -> sp.Matrix:
    """``x_ddot`` from (1): ``(-lambda R e3 + m g e3 + delta) / m``.

    Parameters
    ----------
    lam : sympy.Expr
        Thrust lambda [N].
    R : sympy.Matrix
        Attitude (body NED to inertial NED).
    m, g : sympy.Expr
        Mass [kg], gravitational acceleration [m/s^2].
    delta : sympy.Matrix, optional
        Disturbance force [N]; zero if omitted.

    Returns
    -------
    sympy.Matrix
        Acceleration [m/s^2].
    """
    force = -lam * R * E3 + m * g * E3
    if delta is not None:
        force = force + delta
    return force / m


def attitude_rate(R: sp.Matrix, w: sp.Matrix) -> sp.Matrix:
    """``R_dot`` from (2): ``R S(w)``.

    Parameters
    ----------
    R : sympy.Matrix
        Attitude.
    w : sympy.Matrix
        Body angular rates [rad/s].

    Returns
    -------
    sympy.Matrix
        3x3 time derivative of R.
    """
    return R * skew(w)


class UavSymbols:
    """The symbols of (1)-(2) and of the controller's inputs, created once.

    Attributes
    ----------
    x, xdot : sympy.Matrix
        Position [m] and velocity [m/s] (NED).
    R : sympy.Matrix
        Attitude, 3x3 symbols ``R_ij``.
    lam : sympy.Symbol
        Thrust [N].
    w : sympy.Matrix
        Body rates [rad/s].
    m, g : sympy.Symbol
        Mass [kg] and gravity [m/s^2], positive.
    delta : sympy.Matrix
        Disturbance force [N].
    """

    def __init__(self) -> None:
        self.x = vector("x")
        self.xdot = vector("xdot")
        self.R = matrix3("R")
        self.lam = sp.Symbol("lam", real=True)
        self.w = vector("w")
        self.m, self.g = sp.symbols("m g", positive=True)
        self.delta = vector("delta")
