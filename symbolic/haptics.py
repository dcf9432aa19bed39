"""Haptic feedback (18), the master coupling (19) and Theorem 2.2's steady state.

``y = (x_dot + grad phi_o) / eta`` (18) is sent to the master; the master applies
``tau = -B q_dot - K1 q - K (q - ybar(k))`` (19) with diagonal ``B, K1, K``.
:func:`steady_state_force` derives Theorem 2.2: with the device at rest
(``M q_ddot + D q_dot = tau + f``, ``q_dot = q_ddot = 0``), the filter (12) settled
(``qbar = q``), the UAV on the VP (``x_dot = p_dot`` of (11)) and no modulation
(``ybar = y``), the human force is ``f = (K1/eta)(x_dot + grad phi_o)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from .calculus import vector

__all__ = ["Haptics", "build_haptics", "steady_state_force"]


@dataclass(frozen=True)
class Haptics:
    """Expressions of (18) and (19).

    Attributes
    ----------
    xdot, grad : sympy.Matrix
        UAV velocity and summed potential gradient.
    eta : sympy.Symbol
        Scale of (11).
    y : sympy.Matrix
        (18).
    q, qdot, ybar : sympy.Matrix
        Master position, velocity and modulated set-position.
    B, K1, K : sympy.Matrix
        Diagonals of the gain matrices of (19).
    tau : sympy.Matrix
        (19).
    """

    xdot: sp.Matrix
    grad: sp.Matrix
    eta: sp.Symbol
    y: sp.Matrix
    q: sp.Matrix
    qdot: sp.Matrix
    ybar: sp.Matrix
    B: sp.Matrix
    K1: sp.Matrix
    K: sp.Matrix
    tau: sp.Matrix


def build_haptics() -> Haptics:
    """Build (18) and (19).

    Returns
    -------
    Haptics
        The expressions.
    """
    xdot, grad = vector("xdot"), vector("grad_phi")
    eta = sp.Symbol("eta", positive=True)
    y = (xdot + grad) / eta  # (18)
    q, qdot, ybar = vector("q"), vector("qdot"), vector("ybar")
    B, K1, K = vector("B"), vector("K1"), vector("K")
    tau = sp.Matrix(
        [-B[i] * qdot[i] - K1[i] * q[i] - K[i] * (q[i] - ybar[i]) for i in range(3)]
    )  # (19)
    return Haptics(xdot, grad, eta, y, q, qdot, ybar, B, K1, K, tau)


def steady_state_force() -> tuple[sp.Matrix, sp.Matrix]:
    """Derive the human force of Theorem 2.2 at steady state.

    Returns
    -------
    tuple of sympy.Matrix
        ``(f, f - (K1/eta)(x_dot + grad))``; the second is zero when Theorem 2.2 holds, which
        covers both of its cases (a) ``grad = 0`` and (b) ``x_dot = 0``.
    """
    h = build_haptics()
    f = vector("f")
    # Device at rest: 0 = tau + f.  VP on the filter's steady state: x_dot = eta q - grad.
    at_rest = sp.solve(list(h.tau.subs({**dict(zip(h.qdot, [0, 0, 0], strict=True))}) + f), list(f))
    force = sp.Matrix([at_rest[f_i] for f_i in f])
    q_solution = sp.solve(list(h.xdot - (h.eta * h.q - h.grad)), list(h.q), dict=True)[0]
    ybar_is_y = dict(zip(h.ybar, h.y, strict=True))
    force = force.subs(ybar_is_y).subs(q_solution).applyfunc(sp.simplify)
    expected = sp.Matrix([h.K1[i] / h.eta * (h.xdot[i] + h.grad[i]) for i in range(3)])
    return force, (force - expected).applyfunc(sp.simplify)
