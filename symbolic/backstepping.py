"""The backstepping tracking law, equations (3), (7), (8), (9) and (10) of the paper.

``v := -m xd_ddot + m g e3 + b e_dot + k e`` and ``v_e := lambda R e3 - v`` (3); the update law
``v_e_dot = gamma (e_dot + eps e) - alpha v_e`` (7) rewritten as (8)
``[(lambda_dot + alpha lambda) R + lambda R S(w)] e3 = v_dot + alpha v + gamma (e_dot + eps e)
=: v_bar`` and decoded in (9) into ``(w1, w2, lambda_dot)``.

``v_dot`` is *derived* here by differentiating ``v`` along the model (1) (which eliminates
``x_ddot``); it is not typed in.  :func:`printed_vdot` is the transcription of the printed
(10), kept only to compare: it differs in two derivative orders (see ``docs/errata.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from .calculus import time_derivative, vector
from .model import E3, UavSymbols, skew, translational_acceleration

__all__ = [
    "TrackingLaw",
    "body_frame_vbar",
    "build_tracking_law",
    "collect_by_error",
    "printed_vdot",
]


@dataclass(frozen=True)
class TrackingLaw:
    """All expressions of the law, in the symbols of ``uav`` and the reference.

    Attributes
    ----------
    uav : UavSymbols
        Model symbols.
    xd, xd_dot, xd_ddot, xd_dddot : sympy.Matrix
        Reference and its first three derivatives.
    b, k, gamma, alpha, eps : sympy.Symbol
        Gains of (3), (5), (7).
    w3 : sympy.Symbol
        Free yaw rate (not needed for position control, passed through).
    e, edot : sympy.Matrix
        Tracking error and its rate.
    v, v_e : sympy.Matrix
        Desired force and generation error of (3).
    vdot : sympy.Matrix
        ``d v / dt`` along (1) with ``delta = 0`` (derived; the correct (10)).
    vbar : sympy.Matrix
        Right-hand side of (8).
    w1, w2, lamdot : sympy.Expr
        Solution of the decoding (9).
    """

    uav: UavSymbols
    xd: sp.Matrix
    xd_dot: sp.Matrix
    xd_ddot: sp.Matrix
    xd_dddot: sp.Matrix
    b: sp.Symbol
    k: sp.Symbol
    gamma: sp.Symbol
    alpha: sp.Symbol
    eps: sp.Symbol
    w3: sp.Symbol
    e: sp.Matrix
    edot: sp.Matrix
    v: sp.Matrix
    v_e: sp.Matrix
    vdot: sp.Matrix
    vbar: sp.Matrix
    w1: sp.Expr
    w2: sp.Expr
    lamdot: sp.Expr

    @property
    def w(self) -> sp.Matrix:
        """Body-rate command ``(w1, w2, w3)`` [rad/s]."""
        return sp.Matrix([self.w1, self.w2, self.w3])

    def gains(self) -> tuple[sp.Symbol, ...]:
        """Gain vector in the C order ``(m, g, b, k, gamma, alpha, eps)``."""
        return (self.uav.m, self.uav.g, self.b, self.k, self.gamma, self.alpha, self.eps)


def _reference_rates(law_xd: tuple[sp.Matrix, ...]) -> dict[sp.Symbol, sp.Expr]:
    xd, xd_dot, xd_ddot, xd_dddot = law_xd
    rates: dict[sp.Symbol, sp.Expr] = {}
    for lower, higher in ((xd, xd_dot), (xd_dot, xd_ddot), (xd_ddot, xd_dddot)):
        rates.update(dict(zip(lower, higher, strict=True)))
    return rates


def build_tracking_law() -> TrackingLaw:
    """Derive (3), (7)-(10) and solve the decoding (9).

    Returns
    -------
    TrackingLaw
        The expressions; ``vdot`` is obtained by differentiating ``v`` along (1) with
        ``delta = 0`` (the controller cannot know delta), and ``(w1, w2, lamdot)`` by
        solving (8) after left-multiplying by ``R^T`` (``R^T R = I`` on SO(3), see
        :func:`body_frame_vbar`).

    Notes
    -----
    The decoding is solved with :func:`sympy.solve` on the linear system
    ``(lamdot + alpha lam) e3 + lam S(w) e3 = R^T v_bar`` in the unknowns ``(w1, w2, lamdot)``;
    it has a unique solution iff ``lam != 0`` (the assumption of Theorem 1).
    """
    uav = UavSymbols()
    xd, xd_dot, xd_ddot, xd_dddot = (vector(n) for n in ("xd", "xd_dot", "xd_ddot", "xd_dddot"))
    b, k, gamma, alpha, eps = sp.symbols("b k gamma alpha eps", positive=True)
    w3 = sp.Symbol("w3", real=True)

    e = uav.x - xd
    edot = uav.xdot - xd_dot
    v = -uav.m * xd_ddot + uav.m * uav.g * E3 + b * edot + k * e  # (3)
    v_e = uav.lam * uav.R * E3 - v  # (3)

    # d/dt along the model (1) with delta = 0: x -> xdot, xdot -> x_ddot of (1), and the
    # reference chain xd -> xd_dot -> xd_ddot -> xd_dddot.
    rates = _reference_rates((xd, xd_dot, xd_ddot, xd_dddot))
    rates.update(dict(zip(uav.x, uav.xdot, strict=True)))
    rates.update(
        dict(zip(uav.xdot, translational_acceleration(uav.lam, uav.R, uav.m, uav.g), strict=True))
    )
    vdot = sp.Matrix(time_derivative(v, rates)).applyfunc(sp.expand)

    vbar = vdot + alpha * v + gamma * (edot + eps * e)  # (8)

    # Decoding (9): R^T [(lamdot + alpha lam) R + lam R S(w)] e3 = R^T vbar =: c.  Solved for
    # generic c, then c is substituted, so the compiled code computes R^T vbar once.
    w1s, w2s, lamdots = sp.symbols("w1 w2 lamdot", real=True)
    c = sp.Matrix(sp.symbols("c_0:3", real=True))
    w_unknown = sp.Matrix([w1s, w2s, w3])
    lhs = (lamdots + alpha * uav.lam) * E3 + uav.lam * skew(w_unknown) * E3
    solution = sp.solve(list(lhs - c), [w1s, w2s, lamdots], dict=True)
    if len(solution) != 1:
        raise RuntimeError(f"decoding (9) expected one solution, SymPy found {len(solution)}")
    sol = solution[0]
    grouping = (xd, xd_dot, xd_ddot, xd_dddot)
    c_value = body_frame_vbar(collect_by_error(vbar, uav, grouping), uav)
    subs = dict(zip(c, c_value, strict=True))
    v_e = collect_by_error(v_e, uav, grouping)
    return TrackingLaw(
        uav=uav,
        xd=xd,
        xd_dot=xd_dot,
        xd_ddot=xd_ddot,
        xd_dddot=xd_dddot,
        b=b,
        k=k,
        gamma=gamma,
        alpha=alpha,
        eps=eps,
        w3=w3,
        e=e,
        edot=edot,
        v=v,
        v_e=v_e,
        vdot=vdot,
        vbar=vbar,
        w1=sol[w1s].subs(subs),
        w2=sol[w2s].subs(subs),
        lamdot=sol[lamdots].subs(subs),
    )


def collect_by_error(
    expr: sp.Matrix, uav: UavSymbols, reference: tuple[sp.Matrix, ...]
) -> sp.Matrix:
    """Rewrite ``expr`` as gain combinations times ``e``, ``e_dot`` and the reference terms.

    ``x = e + x_d`` and ``x_dot = e_dot + xd_dot`` are substituted, the result expanded and
    collected per component in ``e_i, e_dot_i, xd_ddot_i, xd_dddot_i, lambda`` (each coefficient
    factored), and ``e`` mapped back to ``x - x_d``: e.g. ``v_bar`` becomes
    ``(alpha k + gamma eps) e + (k + alpha b + gamma) e_dot - (b + alpha m) xd_ddot - ...``, so the
    compiled code forms each gain combination once.  The result is checked equal to ``expr``.

    Parameters
    ----------
    expr : sympy.Matrix
        Expression in the model and reference symbols.
    uav : UavSymbols
        Model symbols.
    reference : tuple of sympy.Matrix
        ``(xd, xd_dot, xd_ddot, xd_dddot)``.

    Returns
    -------
    sympy.Matrix
        The same expression, grouped.
    """
    xd, xd_dot, xd_ddot, xd_dddot = reference
    e_sym, edot_sym = vector("e_err"), vector("edot_err")
    to_errors = {
        **{uav.x[i]: e_sym[i] + xd[i] for i in range(3)},
        **{uav.xdot[i]: edot_sym[i] + xd_dot[i] for i in range(3)},
    }
    back = {
        **{e_sym[i]: uav.x[i] - xd[i] for i in range(3)},
        **{edot_sym[i]: uav.xdot[i] - xd_dot[i] for i in range(3)},
    }
    rows = []
    for i in range(expr.rows):
        terms = sp.expand(expr[i].subs(to_errors))
        keys = [e_sym[i], edot_sym[i], xd_ddot[i], xd_dddot[i], uav.lam]
        grouped = sp.collect(terms, keys, evaluate=False)
        total = sp.Integer(0)
        for key, coefficient in grouped.items():
            total += sp.factor(sp.cancel(coefficient)) * key
        rows.append(total.subs(back, simultaneous=True))
    result = sp.Matrix(rows)
    if sp.expand(result - expr) != sp.zeros(expr.rows, expr.cols):
        raise RuntimeError("grouping by tracking error changed the expression")
    return result


def body_frame_vbar(vbar: sp.Matrix, uav: UavSymbols) -> sp.Matrix:
    """``R^T v_bar`` of (9), using ``R^T R = I`` for the thrust term.

    ``v_bar`` is affine in ``lambda``; its ``lambda`` coefficient is ``-(b/m) R e3`` (checked
    here, not assumed), and on SO(3) ``R^T R e3 = e3``, so
    ``R^T v_bar = R^T v_bar|_{lambda=0} + lambda * (coefficient mapped by R^T)``.

    Parameters
    ----------
    vbar : sympy.Matrix
        Right-hand side of (8).
    uav : UavSymbols
        Model symbols.

    Returns
    -------
    sympy.Matrix
        ``R^T v_bar`` in a form that costs 9 fewer products than the literal one.
    """
    coefficient = vbar.diff(uav.lam)
    if sp.simplify(vbar - vbar.subs(uav.lam, 0) - uav.lam * coefficient) != sp.zeros(3, 1):
        raise RuntimeError("v_bar is expected to be affine in lambda")
    scale = sp.simplify(coefficient[2] / uav.R[2, 2])
    if sp.simplify(coefficient - scale * uav.R * E3) != sp.zeros(3, 1) or scale.has(uav.R[2, 2]):
        raise RuntimeError("the lambda term of v_bar is expected to be parallel to R e3")
    return uav.R.T * vbar.subs(uav.lam, 0) + uav.lam * scale * E3


def printed_vdot(law: TrackingLaw) -> sp.Matrix:
    """Transcription of the printed (10), for comparison only.

    The paper prints ``v_dot = -m xd_ddot - b xd_dot + k e_dot + (b/m)(-lambda R e3 + m g e3)``.

    Parameters
    ----------
    law : TrackingLaw
        Provides the symbols.

    Returns
    -------
    sympy.Matrix
        The printed right-hand side of (10).
    """
    u = law.uav
    return (
        -u.m * law.xd_ddot
        - law.b * law.xd_dot
        + law.k * law.edot
        + (law.b / u.m) * (-u.lam * u.R * E3 + u.m * u.g * E3)
    )
