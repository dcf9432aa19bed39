"""The virtual point (VP) kinematics, equations (11), (13) and (14) of the paper.

``p_dot = eta qbar - grad phi`` (11), ``p_ddot = eta qbar_dot - H p_dot`` (13) and
``p_dddot = eta qbar_ddot - H p_ddot - (dH/dt) p_dot`` (14).  (13) and (14) are the
expressions the generated code uses; :func:`verify_derivatives` derives them by
differentiating (11) along the flow for an arbitrary smooth potential, which is how this
module proves that the printed (13)-(14) are right.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from .calculus import matrix3, time_derivative, vector

__all__ = ["VirtualPoint", "build_virtual_point", "verify_derivatives"]


@dataclass(frozen=True)
class VirtualPoint:
    """(11), (13), (14) in terms of the potential's summed derivatives.

    Attributes
    ----------
    qbar, qbar_dot, qbar_ddot : sympy.Matrix
        Filter output (12) and its derivatives.
    eta : sympy.Symbol
        Velocity scale of (11) [1/s per unit of q].
    grad, hess, hess_dot : sympy.Matrix
        Sum over obstacles of grad phi, H and dH/dt along p_dot.
    pdot, pddot, pdddot : sympy.Matrix
        (11), (13), (14).
    hess_dot_pdot : sympy.Matrix
        Sum over obstacles of ``(dH/dt) p_dot`` (the last term of (14), 3 entries).
    pdddot_rate : sympy.Matrix
        (14) with that term as :attr:`hess_dot_pdot`: ``eta qbar_ddot - H p_ddot -
        hess_dot_pdot`` (what a runtime that forms ``(dH/dt) p_dot`` directly evaluates).
    """

    qbar: sp.Matrix
    qbar_dot: sp.Matrix
    qbar_ddot: sp.Matrix
    eta: sp.Symbol
    grad: sp.Matrix
    hess: sp.Matrix
    hess_dot: sp.Matrix
    pdot: sp.Matrix
    pddot: sp.Matrix
    pdddot: sp.Matrix
    hess_dot_pdot: sp.Matrix
    pdddot_rate: sp.Matrix


def build_virtual_point() -> VirtualPoint:
    """(11), (13), (14) with the potential derivatives as free symbols.

    Returns
    -------
    VirtualPoint
        Expressions; the caller substitutes the summed derivatives of
        :mod:`quadstep.symbolic.potential`.
    """
    qbar, qbar_dot, qbar_ddot = vector("qbar"), vector("qbar_dot"), vector("qbar_ddot")
    eta = sp.Symbol("eta", positive=True)
    grad, hess, hess_dot = vector("grad_phi"), matrix3("hess"), matrix3("hess_dot")
    pdot = eta * qbar - grad  # (11)
    pddot = eta * qbar_dot - hess * pdot  # (13)
    pdddot = eta * qbar_ddot - hess * pddot - hess_dot * pdot  # (14)
    hess_dot_pdot = vector("hess_dot_pdot")
    pdddot_rate = eta * qbar_ddot - hess * pddot - hess_dot_pdot  # (14), (dH/dt) pdot given
    return VirtualPoint(
        qbar,
        qbar_dot,
        qbar_ddot,
        eta,
        grad,
        hess,
        hess_dot,
        pdot,
        pddot,
        pdddot,
        hess_dot_pdot,
        pdddot_rate,
    )


def verify_derivatives() -> tuple[sp.Matrix, sp.Matrix]:
    """Differentiate (11) along the flow for a generic potential and compare with (13)-(14).

    The potential is an undefined SymPy function ``phi(p_0, p_1, p_2)``; the flow is
    ``p -> p_dot`` of (11), ``qbar -> qbar_dot``, ``qbar_dot -> qbar_ddot``,
    ``qbar_ddot -> qbar_dddot``.

    The expressions compared are :func:`build_virtual_point`'s own (those codegen uses),
    with the generic potential's gradient, Hessian and Hessian rate substituted for their
    free symbols; its ``pdddot_rate`` (``(dH/dt) pdot`` given) is compared too.

    Returns
    -------
    tuple of sympy.Matrix
        ``d/dt (11) - (13)`` and ``d^2/dt^2 (11) - (14)``, both simplified (zero when
        (13)-(14) as built are right; the second stacks ``pdddot`` and ``pdddot_rate``).
    """
    p = vector("p")
    qbar, qbar_dot, qbar_ddot, qbar_dddot = (
        vector(n) for n in ("qbar", "qbar_dot", "qbar_ddot", "qbar_dddot")
    )
    eta = sp.Symbol("eta", positive=True)
    phi = sp.Function("phi")(*p)
    grad = sp.Matrix([sp.diff(phi, p_i) for p_i in p])
    hess = sp.hessian(phi, list(p))
    pdot = eta * qbar - grad
    rates = dict(zip(p, pdot, strict=True))
    for lower, higher in ((qbar, qbar_dot), (qbar_dot, qbar_ddot), (qbar_ddot, qbar_dddot)):
        rates.update(dict(zip(lower, higher, strict=True)))
    pddot = time_derivative(pdot, rates)
    pdddot = time_derivative(pddot, rates)
    hess_dot = time_derivative(hess, rates)
    vp = build_virtual_point()
    generic = {vp.eta: eta}
    for built, value in (
        (vp.qbar, qbar),
        (vp.qbar_dot, qbar_dot),
        (vp.qbar_ddot, qbar_ddot),
        (vp.grad, grad),
        (vp.hess, hess),
        (vp.hess_dot, hess_dot),
        (vp.hess_dot_pdot, sp.Matrix(hess_dot) * pdot),
    ):
        generic.update(zip(list(built), list(value), strict=True))
    built_13 = vp.pddot.subs(generic)
    built_14 = vp.pdddot.subs(generic).col_join(vp.pdddot_rate.subs(generic))
    return (
        sp.simplify(sp.Matrix(pddot) - built_13),
        sp.simplify(sp.Matrix(pdddot).col_join(sp.Matrix(pdddot)) - built_14),
    )
