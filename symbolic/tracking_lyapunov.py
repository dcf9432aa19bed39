"""Lyapunov analysis of the tracking law: (4), (5), (6), V1, V2 and Theorem 1's rate.

Along the closed loop (4) ``m e_ddot + b e_dot + k e = -v_e`` with the update law (7)
``v_e_dot = gamma (e_dot + eps e) - alpha v_e``, this module derives ``V1_dot`` and
``V2_dot``, reads ``P`` and ``Q`` off the quadratic forms (``V1 = zeta^T P zeta / 2``,
``V1_dot|_{v_e=0} = -zeta^T Q zeta``, ``zeta = (e_dot, e)``), derives their exact
positive-definiteness conditions by Sylvester's criterion and the exponential rate ``c`` with
``V2(t) <= V2(0) exp(-c t)`` that V2 guarantees.  The printed forms of (5), V2_dot and (6) are
transcribed (``printed_*``) only to be compared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
import scipy.linalg
import sympy as sp

from .calculus import leading_principal_minors, quadratic_form_matrix, time_derivative

__all__ = [
    "SampledTracking",
    "TrackingLyapunov",
    "cached",
    "derive_tracking_lyapunov",
    "error_system_matrix",
    "guaranteed_rate",
    "sampled_tracking",
    "sampled_tracking_failure",
    "DisturbanceResponse",
    "derive_disturbance_response",
]


@dataclass(frozen=True)
class TrackingLyapunov:
    """Scalar (one-axis) Lyapunov analysis; the 3-D matrices are these ``(x) I3``.

    Each axis of (4)+(7) is decoupled and identical, so the Kronecker structure of the paper's
    ``P``, ``Q`` (``(.) (x) I3``) is exact and positive-definiteness is decided per axis.

    Attributes
    ----------
    m, b, k, gamma, alpha, eps : sympy.Symbol
        Positive parameters.
    e, edot, ve : sympy.Symbol
        One axis of ``e``, ``e_dot``, ``v_e``.
    V1, V2 : sympy.Expr
        As printed.
    V1_dot, V2_dot : sympy.Expr
        Derived along (4) (and (7) for V2), simplified.
    V1_dot_printed, V2_dot_printed : sympy.Expr
        The paper's (5) and its V2_dot (after (7)).
    P, Q : sympy.Matrix
        2x2 blocks in ``zeta = (e_dot, e)``.
    P_minors, Q_minors : list of sympy.Expr
        Leading principal minors (Sylvester).
    A : sympy.Matrix
        Linear error dynamics ``d/dt (e, e_dot, v_e) = A (e, e_dot, v_e)``.
    P2, Q2 : sympy.Matrix
        ``V2 = z^T P2 z / 2`` and ``V2_dot = -z^T Q2 z`` in ``z = (e, e_dot, v_e)``.
    """

    m: sp.Symbol
    b: sp.Symbol
    k: sp.Symbol
    gamma: sp.Symbol
    alpha: sp.Symbol
    eps: sp.Symbol
    e: sp.Symbol
    edot: sp.Symbol
    ve: sp.Symbol
    V1: sp.Expr
    V2: sp.Expr
    V1_dot: sp.Expr
    V2_dot: sp.Expr
    V1_dot_printed: sp.Expr
    V2_dot_printed: sp.Expr
    P: sp.Matrix
    Q: sp.Matrix
    P_minors: list[sp.Expr]
    Q_minors: list[sp.Expr]
    A: sp.Matrix
    P2: sp.Matrix
    Q2: sp.Matrix


def derive_tracking_lyapunov() -> TrackingLyapunov:
    """Derive V1_dot (5), V2_dot, P, Q and their Sylvester conditions.

    Returns
    -------
    TrackingLyapunov
        Every expression of the analysis.
    """
    m, b, k, gamma, alpha, eps = sp.symbols("m b k gamma alpha eps", positive=True)
    e, edot, ve = sp.symbols("e edot v_e", real=True)

    eddot = (-b * edot - k * e - ve) / m  # (4)
    ve_dot_law = gamma * (edot + eps * e) - alpha * ve  # (7)
    ve_dot_free = sp.Symbol("v_e_dot", real=True)

    V1 = m * edot**2 / 2 + m * eps * e * edot + (k + eps * b) * e**2 / 2
    V2 = V1 + ve**2 / (2 * gamma)

    V1_dot = sp.expand(time_derivative(V1, {e: edot, edot: eddot}))
    V2_dot_free = sp.expand(time_derivative(V2, {e: edot, edot: eddot, ve: ve_dot_free}))
    V2_dot = sp.expand(V2_dot_free.subs(ve_dot_free, ve_dot_law))

    V1_dot_printed = -(b - m * eps) * edot**2 - eps * k * e**2 - (edot + eps * e) * ve  # (5)
    V2_dot_printed = -b / 2 * edot**2 - eps * k * e**2 - alpha / gamma * ve**2

    zeta = [edot, e]
    P = quadratic_form_matrix(2 * V1, zeta)
    Q = quadratic_form_matrix(-V1_dot.subs(ve, 0), zeta)

    z = [e, edot, ve]
    A = sp.Matrix([[0, 1, 0], [-k / m, -b / m, -1 / m], [gamma * eps, gamma, -alpha]])
    # A is (4)+(7) written out; check it reproduces the derivation it summarises.
    state_rates = A * sp.Matrix(z)
    if sp.simplify(state_rates[1] - eddot) != 0 or sp.simplify(state_rates[2] - ve_dot_law) != 0:
        raise RuntimeError("error system matrix does not match (4)+(7)")
    P2 = quadratic_form_matrix(2 * V2, z)
    Q2 = quadratic_form_matrix(-V2_dot, z)
    return TrackingLyapunov(
        m=m,
        b=b,
        k=k,
        gamma=gamma,
        alpha=alpha,
        eps=eps,
        e=e,
        edot=edot,
        ve=ve,
        V1=V1,
        V2=V2,
        V1_dot=V1_dot,
        V2_dot=V2_dot,
        V1_dot_printed=sp.expand(V1_dot_printed),
        V2_dot_printed=sp.expand(V2_dot_printed),
        P=P,
        Q=Q,
        P_minors=leading_principal_minors(P),
        Q_minors=leading_principal_minors(Q),
        A=A,
        P2=P2,
        Q2=Q2,
    )


def error_system_matrix(
    m: float, b: float, k: float, gamma: float, alpha: float, eps: float
) -> np.ndarray:
    """Numeric per-axis matrix of the linear error system (4)+(7).

    Parameters
    ----------
    m, b, k, gamma, alpha, eps : float
        Mass and gains.

    Returns
    -------
    numpy.ndarray
        3x3 matrix ``A`` with ``d/dt (e, e_dot, v_e) = A (e, e_dot, v_e)`` on each axis.
    """
    ly = cached()
    values = {ly.m: m, ly.b: b, ly.k: k, ly.gamma: gamma, ly.alpha: alpha, ly.eps: eps}
    return np.array(ly.A.subs(values), dtype=float)


def guaranteed_rate(m: float, b: float, k: float, gamma: float, alpha: float, eps: float) -> float:
    """Largest ``c`` with ``V2_dot <= -c V2`` (so ``V2(t) <= V2(0) exp(-c t)``).

    ``V2 = z^T P2 z / 2`` and ``V2_dot = -z^T Q2 z`` give
    ``c = 2 * lambda_min(P2^{-1} Q2)`` (generalised eigenvalue), the best constant the
    quadratic forms allow; it is positive iff P2 and Q2 are positive definite.

    Parameters
    ----------
    m, b, k, gamma, alpha, eps : float
        Mass and gains.

    Returns
    -------
    float
        The rate c [1/s]; the errors ``(e, e_dot, v_e)`` then decay at least as
        ``exp(-c t / 2)``.  Non-positive when Q2 is not positive definite.

    Raises
    ------
    ValueError
        If a parameter is not positive and finite (P2 and Q2 divide by ``gamma``), or if P2
        is not positive definite (V2 is then no Lyapunov function).
    """
    for name, value in (
        ("m", m),
        ("b", b),
        ("k", k),
        ("gamma", gamma),
        ("alpha", alpha),
        ("eps", eps),
    ):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} = {value!r} is not positive and finite: no guaranteed rate")
    ly = cached()
    values = {ly.m: m, ly.b: b, ly.k: k, ly.gamma: gamma, ly.alpha: alpha, ly.eps: eps}
    P2 = np.array(ly.P2.subs(values), dtype=float)
    Q2 = np.array(ly.Q2.subs(values), dtype=float)
    if np.linalg.eigvalsh(P2).min() <= 0.0:
        raise ValueError("V2 is not positive definite for these gains: no guaranteed rate")
    eig = scipy.linalg.eigh(Q2, P2, eigvals_only=True)
    return float(2.0 * eig.min())


@dataclass(frozen=True)
class SampledTracking:
    """The error system (4)+(7) as the onboard runtime samples it (:func:`sampled_tracking`).

    Attributes
    ----------
    dt : float
        Control period [s].
    horizontal, vertical : float
        Spectral radius of the one-step map of a horizontal axis (body rates held: the
        acceleration ramps) and of the vertical axis (thrust held: the acceleration steps).
    """

    dt: float
    horizontal: float
    vertical: float

    @property
    def radius(self) -> float:
        """The larger of the two: the sampled loop is stable iff it is below 1."""
        return max(self.horizontal, self.vertical)

    @property
    def axes(self) -> tuple[tuple[str, float], tuple[str, float]]:
        """``(("horizontal", radius), ("vertical", radius))``."""
        return (("horizontal", self.horizontal), ("vertical", self.vertical))


def sampled_tracking(
    m: float, b: float, k: float, gamma: float, alpha: float, eps: float, rate_hz: float
) -> SampledTracking:
    """Stability of the error system (4)+(7) sampled at the control rate, as the runtime runs it.

    Theorem 1 is continuous-time: (6) says nothing about the rate.  The runtime evaluates
    the law at ``t_n`` and holds it for ``dt`` (docs/firmware.md items 3, 6, 7): the body
    rates ``w`` over the step, and the thrust ``lambda_n`` (the ``lamdot`` of the law takes
    effect at the next step, ``lambda_(n+1) = lambda_n + lamdot dt``).  Linearised about
    hover, in ``y = (e, e_dot, e_ddot)`` per axis (``e_ddot`` from (4), the second row of
    :func:`error_system_matrix` ``A``): the law asks for the jerk ``J y_n``, the last row of
    ``L A L^-1`` with ``y = L z``.  A horizontal axis accelerates with the tilt, which the held
    rates turn at a constant rate: the jerk is held, ``y_(n+1) = (exp(N dt) + g J) y_n`` with
    ``N`` the chain ``e -> e_dot -> e_ddot`` and ``g = (dt^3/6, dt^2/2, dt)``.  The vertical
    axis accelerates with the held thrust, which steps at the end: ``y_(n+1) = (exp(N dt) +
    (0, 0, dt) J) y_n``.  Both tend to ``exp(A dt)`` as ``dt -> 0``.  The model is (1)-(2)
    with ideal body rates (a real rate loop adds lag) and exact measurements; the maps are
    the homogeneous part (a reference with jerk adds a forcing term that does not depend on
    the state, so the spectral radii are the same).

    Parameters
    ----------
    m, b, k, gamma, alpha, eps : float
        Mass and gains.
    rate_hz : float
        Control rate [Hz] (``[link] control_rate_hz``).

    Returns
    -------
    SampledTracking
        The spectral radii (stable iff :attr:`SampledTracking.radius` ``< 1``).

    Raises
    ------
    ValueError
        If a parameter or the rate is not positive and finite.
    ArithmeticError
        If the one-step map overflows double precision (gains near its range).
    """
    for name, value in (
        ("m", m), ("b", b), ("k", k), ("gamma", gamma), ("alpha", alpha), ("eps", eps),
        ("rate_hz", rate_hz),
    ):  # fmt: skip
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} = {value!r} must be positive and finite")
    dt = 1.0 / rate_hz
    A = error_system_matrix(m, b, k, gamma, alpha, eps)
    L = np.vstack([np.eye(3)[:2], A[1]])  # (e, e_dot, v_e) -> (e, e_dot, e_ddot), by (4)
    with np.errstate(over="ignore", invalid="ignore"):
        jerk = (L @ A @ np.linalg.inv(L))[2]  # the law's e_dddot as a function of y
    if not np.all(np.isfinite(jerk)):
        raise ArithmeticError("the sampled error system overflows double precision")
    chain = np.diag([1.0, 1.0], 1)  # d/dt (e, e_dot, e_ddot) = (e_dot, e_ddot, jerk)
    augmented = np.zeros((4, 4))
    augmented[:3, :3], augmented[2, 3] = chain, 1.0
    held = scipy.linalg.expm(augmented * dt)  # [[exp(N dt), int_0^dt exp(N s) ds e3], [0, 1]]
    step, ramp = held[:3, :3], held[:3, 3]
    horizontal = step + np.outer(ramp, jerk)
    vertical = step + np.outer([0.0, 0.0, dt], jerk)
    return SampledTracking(
        dt,
        float(max(abs(np.linalg.eigvals(horizontal)))),
        float(max(abs(np.linalg.eigvals(vertical)))),
    )


def sampled_tracking_failure(
    axis: str, radius: float, rate_hz: float, alpha: float, k: float, m: float, where: str = ""
) -> str:
    """Why an axis of :func:`sampled_tracking` is unstable, and what to change.

    The usual cause is the decay ``alpha`` of (7): held for a step it behaves as forward
    Euler, stable only for ``alpha dt < 2`` when it is the fastest pole (the example at
    200 Hz turns unstable near ``alpha = 400``); a stiff ``k`` (``sqrt(k/m) dt``) is the
    other.  Lowering ``gamma`` does not help there.

    Parameters
    ----------
    axis : str
        ``"horizontal"`` or ``"vertical"``.
    radius : float
        Its spectral radius (``>= 1``).
    rate_hz : float
        Control rate [Hz].
    alpha, k, m : float
        Gains and mass.
    where : str, optional
        Where the rate comes from, put before it (e.g. ``"[link] control_rate_hz = "``).

    Returns
    -------
    str
        The message, with ``alpha dt`` and ``sqrt(k/m) dt``.
    """
    dt = 1.0 / rate_hz
    return (
        f"the {axis} error system (4)+(7) sampled at {where}{rate_hz:g} Hz is unstable "
        f"(spectral radius {radius:.4g} >= 1): raise the control rate or slow the law: "
        f"alpha dt = {alpha * dt:.3g} (a decay held for a step needs alpha dt < 2), "
        f"sqrt(k/m) dt = {math.sqrt(k / m) * dt:.3g}"
    )


@cache
def cached() -> TrackingLyapunov:
    """The derivation, computed once per process (shared: do not modify its matrices)."""
    return derive_tracking_lyapunov()


@dataclass(frozen=True)
class DisturbanceResponse:
    """Linear closed loop (4)+(7) with a disturbance force delta in (1), one axis.

    Attributes
    ----------
    delta : sympy.Symbol
        One axis of the disturbance [N].
    ve_dot_mismatch : sympy.Expr
        ``d v_e/dt`` along the true model minus the law (7): ``-(b/m) delta`` (derived).
    B : sympy.Matrix
        Input matrix: ``d/dt (e, e_dot, v_e) = A (e, e_dot, v_e) + B delta``.
    steady_state : sympy.Matrix
        ``(e, e_dot, v_e)`` at rest for constant delta: ``-A^-1 B delta``.
    """

    delta: sp.Symbol
    ve_dot_mismatch: sp.Expr
    B: sp.Matrix
    steady_state: sp.Matrix


@cache
def derive_disturbance_response() -> DisturbanceResponse:
    """Derive how a constant disturbance delta of (1) enters (4)+(7), and the offset it leaves.

    Computed once per process (shared: do not modify its matrices).

    The controller computes ``v_dot`` along (1) with ``delta = 0``; along the true model the
    derivative of ``v`` differs by ``b delta/m`` (through ``b e_ddot``), so the decoded law
    enforces ``v_e_dot = gamma (e_dot + eps e) - alpha v_e - (b/m) delta`` instead of (7), and
    (4) gains ``+ delta``: ``m e_ddot + b e_dot + k e = -v_e + delta``.

    Returns
    -------
    DisturbanceResponse
        Input matrix and steady state; for constant delta
        ``e_ss = delta (alpha + b/m) / (alpha k + gamma eps)``.
    """
    from . import backstepping, model

    law = backstepping.build_tracking_law()
    u = law.uav
    rates = {**dict(zip(u.x, u.xdot, strict=True))}
    acc_true = model.translational_acceleration(u.lam, u.R, u.m, u.g, u.delta)
    rates.update(dict(zip(u.xdot, acc_true, strict=True)))
    for lo, hi in ((law.xd, law.xd_dot), (law.xd_dot, law.xd_ddot), (law.xd_ddot, law.xd_dddot)):
        rates.update(dict(zip(lo, hi, strict=True)))
    vdot_true = sp.Matrix(time_derivative(law.v, rates))
    # v_e = lam R e3 - v and the decoding makes d/dt(lam R e3) = vdot_law + alpha v +
    # gamma (e_dot + eps e) - alpha lam R e3, so v_e_dot = (7) + (vdot_law - vdot_true).
    mismatch = sp.simplify(law.vdot[0] - vdot_true[0])
    ly = cached()
    delta = sp.Symbol("delta", real=True)
    mismatch_axis = mismatch.subs({u.delta[0]: delta, u.m: ly.m, law.b: ly.b})
    B = sp.Matrix([0, 1 / ly.m, mismatch_axis / delta])
    steady = sp.simplify(-ly.A.inv() * B * delta)
    return DisturbanceResponse(delta, mismatch_axis, B, steady)
