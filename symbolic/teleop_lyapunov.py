"""Stability of the VP with the filter: V_p, (15), Q_bar, u, (16) and Prop. 1's bound (17).

Per axis (the paper's matrices are ``(.) (x) I3``, and every term pairs equal axes, so the
scalar analysis is exact), with ``g`` one component of ``d phi_o / d p`` and
``d phi_o / dt = grad^T p_dot = g (eta qbar - g)`` from (11):

* ``V_p`` is taken with a free coefficient ``c`` on ``|qbar|^2 / 2``; differentiating along
  (11)-(12) (damping ``2 b'`` as printed) and requiring the ``qbar qbar_dot`` cross term of
  ``dV_p/dt`` to vanish (so that it has the block form of (15)) *derives*
  ``c = k' + 2 eps_bar b'``.  The printed ``c = k' + eps_bar b'`` leaves the cross term
  ``-eps_bar b' qbar^T qbar_dot`` (it fits a filter with damping ``b'``); see docs/errata.md.
* ``Q_bar`` and ``u`` are read off ``dV_p/dt = -xi^T Q_bar xi - u^T xi``.
* Conditions: Sylvester on the ``(qbar, qbar_dot)`` block of V_p and on Q_bar.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
import sympy as sp

from .calculus import leading_principal_minors, quadratic_form_matrix, time_derivative

__all__ = [
    "TeleopLyapunov",
    "derive_teleop_lyapunov",
    "q_bar_min_eigenvalue",
    "prop1_gradient_bound",
    "filter_energy_bound",
]


@dataclass(frozen=True)
class TeleopLyapunov:
    """Expressions of the VP/filter Lyapunov analysis (one axis).

    Attributes
    ----------
    eta, bp, kp, epsbar : sympy.Symbol
        Parameters of (11), (12) and V_p.
    g, qbar, qbar_dot, q : sympy.Symbol
        One axis of grad phi, the filter state and the received command.
    Vp_printed, Vp : sympy.Expr
        V_p as printed and as derived (filter part only; phi is added by the caller).
    Vp_dot_printed_form, Vp_dot : sympy.Expr
        d/dt of the printed V_p and of the derived V_p along (11)-(12).
    c_derived : sympy.Expr
        Coefficient of ``|qbar|^2/2`` in the derived V_p.
    Qbar_of_printed_Vp, Qbar, Qbar_printed : sympy.Matrix
        Quadratic form of ``-dV_p/dt`` in ``xi = (g, qbar, qbar_dot)`` for the printed V_p, the
        derived V_p, and the paper's printed Q_bar.
    u, u_printed : sympy.Matrix
        Linear term (``dV_p/dt = -xi^T Q_bar xi - u^T xi``) derived and printed.
    Vp_block : sympy.Matrix
        ``(qbar, qbar_dot)`` matrix of the derived V_p (times 2).
    Vp_minors, Qbar_minors : list of sympy.Expr
        Sylvester minors.
    """

    eta: sp.Symbol
    bp: sp.Symbol
    kp: sp.Symbol
    epsbar: sp.Symbol
    g: sp.Symbol
    qbar: sp.Symbol
    qbar_dot: sp.Symbol
    q: sp.Symbol
    Vp_printed: sp.Expr
    Vp: sp.Expr
    Vp_dot_printed_form: sp.Expr
    Vp_dot: sp.Expr
    c_derived: sp.Expr
    Qbar_of_printed_Vp: sp.Matrix
    Qbar: sp.Matrix
    Qbar_printed: sp.Matrix
    u: sp.Matrix
    u_printed: sp.Matrix
    Vp_block: sp.Matrix
    Vp_minors: list[sp.Expr]
    Qbar_minors: list[sp.Expr]


def derive_teleop_lyapunov() -> TeleopLyapunov:
    """Derive V_p, (15), Q_bar and u from (11)-(12).

    Returns
    -------
    TeleopLyapunov
        Expressions for general ``k'`` (critical damping ``k' = b'^2`` is substituted by the
        conditions module).
    """
    eta, bp, kp, epsbar = sp.symbols("eta bp kp epsbar", positive=True)
    g, qbar, qbar_dot, q, phi = sp.symbols("g qbar qbar_dot q phi", real=True)
    c = sp.Symbol("c", real=True)

    rates = {
        phi: g * (eta * qbar - g),  # d phi/dt = grad^T p_dot with (11)
        qbar: qbar_dot,
        qbar_dot: kp * q - 2 * bp * qbar_dot - kp * qbar,  # (12)
    }

    def filter_part(coefficient: sp.Expr) -> sp.Expr:
        return qbar_dot**2 / 2 + epsbar * qbar_dot * qbar + coefficient * qbar**2 / 2

    Vp_printed = filter_part(kp + epsbar * bp)
    Vp_general = filter_part(c)
    xi = [g, qbar, qbar_dot]

    def derivative(vp: sp.Expr) -> sp.Expr:
        return sp.expand(time_derivative(phi + vp, rates))

    dV_general = derivative(Vp_general)
    cross = sp.diff(dV_general, qbar, qbar_dot)
    c_solutions = sp.solve(cross, c)
    if len(c_solutions) != 1:
        raise RuntimeError(f"expected one coefficient removing the cross term, got {c_solutions}")
    c_derived = sp.expand(c_solutions[0])
    Vp = filter_part(c_derived)
    Vp_dot = derivative(Vp)
    Vp_dot_printed_form = derivative(Vp_printed)

    Qbar = quadratic_form_matrix(-Vp_dot.subs(q, 0), xi)
    Qbar_of_printed_Vp = quadratic_form_matrix(-Vp_dot_printed_form.subs(q, 0), xi)
    linear = sp.expand(Vp_dot - Vp_dot.subs(q, 0))  # = -u^T xi
    u = sp.Matrix([-sp.diff(linear, x_i) for x_i in xi])
    Qbar_printed = sp.Matrix([[1, -eta / 2, 0], [-eta / 2, epsbar * kp**2, 0], [0, 0, bp - epsbar]])
    u_printed = kp * q * sp.Matrix([0, epsbar, 1])
    Vp_block = quadratic_form_matrix(2 * Vp, [qbar, qbar_dot])
    return TeleopLyapunov(
        eta=eta,
        bp=bp,
        kp=kp,
        epsbar=epsbar,
        g=g,
        qbar=qbar,
        qbar_dot=qbar_dot,
        q=q,
        Vp_printed=Vp_printed,
        Vp=Vp,
        Vp_dot_printed_form=Vp_dot_printed_form,
        Vp_dot=Vp_dot,
        c_derived=c_derived,
        Qbar_of_printed_Vp=Qbar_of_printed_Vp,
        Qbar=Qbar,
        Qbar_printed=Qbar_printed,
        u=u,
        u_printed=u_printed,
        Vp_block=Vp_block,
        Vp_minors=leading_principal_minors(Vp_block),
        Qbar_minors=leading_principal_minors(Qbar),
    )


@cache
def cached() -> TeleopLyapunov:
    """The derivation, computed once per process."""
    return derive_teleop_lyapunov()


def _require_finite(**values: float) -> None:
    """A ValueError naming the first of ``values`` that is not a finite number."""
    for name, value in values.items():
        if not math.isfinite(value):
            raise ValueError(f"{name} = {value!r} is not finite")


def q_bar_min_eigenvalue(eta: float, bp: float, epsbar: float) -> float:
    """Minimum eigenvalue (= singular value, Q_bar symmetric) of the derived Q_bar, k' = b'^2.

    Parameters
    ----------
    eta, bp, epsbar : float
        Parameters of (11), (12), V_p.

    Returns
    -------
    float
        ``sigma_min[Q_bar]`` of (15) (negative when Q_bar is not positive definite).

    Raises
    ------
    ValueError
        If an argument is not finite.
    """
    _require_finite(eta=eta, bp=bp, epsbar=epsbar)
    t = cached()
    values = {t.eta: eta, t.bp: bp, t.kp: bp * bp, t.epsbar: epsbar}
    return float(np.linalg.eigvalsh(np.array(t.Qbar.subs(values), dtype=float)).min())


def prop1_gradient_bound(eta: float, bp: float, epsbar: float, q_max: float) -> float:
    """Right-hand side of (17): ``k' q_max sqrt(1 + eps_bar^2) / sigma_min[Q_bar]``.

    ``||u|| = k' ||q(k)|| sqrt(eps_bar^2 + 1)`` is read off the derived ``u`` (it equals the
    printed one up to sign, so (17) stands as printed).

    Parameters
    ----------
    eta, bp, epsbar : float
        Parameters (``k' = b'^2``).
    q_max : float
        Bound on ``||q(k)||``.

    Returns
    -------
    float
        The gradient magnitude [m/s] phi_o must exceed wherever ``phi_o >= M_bar``;
        ``inf`` if Q_bar is not positive definite.

    Raises
    ------
    ValueError
        If ``q_max`` is negative or any argument is not finite.
    """
    for name, value in (("eta", eta), ("bp", bp), ("epsbar", epsbar), ("q_max", q_max)):
        if not math.isfinite(value):
            raise ValueError(f"{name} = {value!r} is not finite")
    if q_max < 0.0:
        raise ValueError(f"q_max = {q_max:g} is a bound on ||q(k)||: it must be >= 0")
    t = cached()
    sigma = q_bar_min_eigenvalue(eta, bp, epsbar)
    if sigma <= 0.0:
        return float("inf")
    unorm = sp.sqrt((t.u.T * t.u)[0, 0]).subs({t.kp: bp * bp, t.epsbar: epsbar, t.q: q_max})
    return float(unorm) / sigma


def filter_energy_bound(eta: float, bp: float, epsbar: float, radius: float) -> float:
    """Largest filter part of the derived V_p on the ball ``||(qbar, qbar_dot)|| <= radius``.

    The filter part is ``zeta^T (Vp_block / 2) zeta`` per axis, ``zeta = (qbar, qbar_dot)``,
    so the largest value is ``lambda_max(Vp_block) radius^2 / 2`` (summed over the axes it is
    the same bound on the 3-D ball).  With ``radius`` = the bound of (17) it is the term
    ``F_r`` of Prop. 1's corrected level ``max(V_p(0), M_bar + F_r)`` (docs/errata.md E18):
    where V_p may grow (``||xi|| < ||u|| / sigma_min[Q_bar]`` by (15)) the filter part is
    below ``F_r`` and (17) keeps ``phi_o < M_bar``.

    Parameters
    ----------
    eta, bp, epsbar : float
        Parameters (``k' = b'^2``).
    radius : float
        Radius of the ball [m, m/s] (``inf`` gives ``inf``).

    Returns
    -------
    float
        ``lambda_max(Vp_block) radius^2 / 2`` [m^2/s].

    Raises
    ------
    ValueError
        If ``radius`` is negative or NaN, or ``eta``, ``bp``, ``epsbar`` not finite.
    """
    _require_finite(eta=eta, bp=bp, epsbar=epsbar)
    if not radius >= 0.0:
        raise ValueError(f"radius = {radius!r} must be >= 0")
    if radius == 0.0:
        return 0.0
    t = cached()
    values = {t.eta: eta, t.bp: bp, t.kp: bp * bp, t.epsbar: epsbar}
    block = np.array(t.Vp_block.subs(values), dtype=float)
    return float(np.linalg.eigvalsh(block).max()) * radius * radius / 2.0
