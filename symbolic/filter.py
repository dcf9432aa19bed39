"""The dynamic-extension filter, equation (12) of the paper, and its exact discrete step.

``qbar_ddot + 2 b' qbar_dot + k' qbar = k' q(k)`` (12), damping ``2 b'`` as printed (this is
authoritative).  Critical damping is derived from the characteristic polynomial
``s^2 + 2 b' s + k'``: a double root requires ``k' = b'^2`` (pole ``-b'``), which is what the
generated code uses.  The exact step over ``dt`` with ``q`` held constant is the matrix
exponential of the companion matrix, computed by SymPy in closed form.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import sympy as sp

__all__ = ["FilterDerivation", "derive_filter", "state_space"]


@dataclass(frozen=True)
class FilterDerivation:
    """Expressions of (12) for one axis.

    Attributes
    ----------
    bp, kp : sympy.Symbol
        ``b'`` and ``k'`` (positive).
    s : sympy.Symbol
        Laplace variable.
    characteristic : sympy.Expr
        ``s^2 + 2 b' s + k'``.
    critical_kp : sympy.Expr
        ``k'`` solving ``discriminant = 0``: ``b'^2``.
    transition : sympy.Matrix
        ``exp(A dt)`` of the critically damped companion matrix in closed form.
    qbar, qbar_dot, q, dt : sympy.Symbol
        Step inputs.
    qbar_next, qbar_dot_next, qbar_ddot_next : sympy.Expr
        Exact state after ``dt`` and (12)'s acceleration at that state.
    qbar_ddot : sympy.Expr
        (12)'s acceleration ``k' (q - qbar) - 2 b' qbar_dot`` at the state ``(qbar,
        qbar_dot)`` (substitute the state after a step to get :attr:`qbar_ddot_next`).
    transition_symbols : sympy.Matrix
        2 x 2 symbols ``T_ij`` (row i, column j) standing for :attr:`transition`.
    qbar_next_t, qbar_dot_next_t, qbar_ddot_next_t : sympy.Expr
        The same step in ``transition_symbols`` instead of ``exp(A dt)``: a runtime with a
        fixed ``dt`` evaluates the transition (the only transcendental) once and applies it
        every step.
    """

    bp: sp.Symbol
    kp: sp.Symbol
    s: sp.Symbol
    characteristic: sp.Expr
    critical_kp: sp.Expr
    transition: sp.Matrix
    qbar: sp.Symbol
    qbar_dot: sp.Symbol
    q: sp.Symbol
    dt: sp.Symbol
    qbar_next: sp.Expr
    qbar_dot_next: sp.Expr
    qbar_ddot_next: sp.Expr
    qbar_ddot: sp.Expr
    transition_symbols: sp.Matrix
    qbar_next_t: sp.Expr
    qbar_dot_next_t: sp.Expr
    qbar_ddot_next_t: sp.Expr


def companion(bp: sp.Expr, kp: sp.Expr) -> sp.Matrix:
    """Companion matrix of (12) in the state ``(qbar - q, qbar_dot)``.

    Parameters
    ----------
    bp, kp : sympy.Expr
        ``b'``, ``k'``.

    Returns
    -------
    sympy.Matrix
        ``[[0, 1], [-k', -2 b']]``.
    """
    return sp.Matrix([[0, 1], [-kp, -2 * bp]])


@cache
def derive_filter() -> FilterDerivation:
    """Derive critical damping and the exact step of (12).

    Computed once per process (the result is shared: do not modify its matrices).

    Returns
    -------
    FilterDerivation
        Closed forms; with ``z = qbar - q`` (``q`` constant over the step) the step is
        ``(z, qbar_dot)(t + dt) = exp(A dt) (z, qbar_dot)(t)``.
    """
    bp, kp = sp.symbols("bp kp", positive=True)
    s = sp.Symbol("s")
    characteristic = s**2 + 2 * bp * s + kp
    discriminant = sp.discriminant(characteristic, s)
    roots = sp.solve(sp.Eq(discriminant, 0), kp)
    if len(roots) != 1:
        raise RuntimeError(f"critical damping expected one k', found {roots}")
    critical_kp = roots[0]

    qbar, qbar_dot, q = sp.symbols("qbar qbar_dot q", real=True)
    dt = sp.Symbol("dt", nonnegative=True)
    transition = sp.simplify((companion(bp, critical_kp) * dt).exp())
    transition_symbols = sp.Matrix(2, 2, sp.symbols("T00 T01 T10 T11", real=True))

    def step(t: sp.Matrix) -> tuple[sp.Expr, sp.Expr, sp.Expr]:
        state = t * sp.Matrix([qbar - q, qbar_dot])
        # Kept as q + z(dt) (not simplified) so that exp(-b' dt) is the only transcendental
        # and q is not multiplied by exp(b' dt) exp(-b' dt) in floating point.
        nxt = q + state[0]
        return nxt, state[1], critical_kp * (q - nxt) - 2 * bp * state[1]  # (12)

    qbar_next, qbar_dot_next, qbar_ddot_next = step(transition)
    qbar_next_t, qbar_dot_next_t, qbar_ddot_next_t = step(transition_symbols)
    return FilterDerivation(
        bp=bp,
        kp=kp,
        s=s,
        characteristic=characteristic,
        critical_kp=critical_kp,
        transition=transition,
        qbar=qbar,
        qbar_dot=qbar_dot,
        q=q,
        dt=dt,
        qbar_next=qbar_next,
        qbar_dot_next=qbar_dot_next,
        qbar_ddot_next=qbar_ddot_next,
        qbar_ddot=critical_kp * (q - qbar) - 2 * bp * qbar_dot,  # (12)
        transition_symbols=transition_symbols,
        qbar_next_t=qbar_next_t,
        qbar_dot_next_t=qbar_dot_next_t,
        qbar_ddot_next_t=qbar_ddot_next_t,
    )


def state_space(bp: float) -> tuple[list[list[float]], list[list[float]], list[list[float]]]:
    """Numeric state-space ``(A, B, C)`` of the critically damped filter (12), one axis.

    State ``(qbar, qbar_dot)``, input ``q``, output ``qbar``.

    Parameters
    ----------
    bp : float
        ``b'`` [1/s] (``k' = b'^2``).

    Returns
    -------
    tuple of lists
        ``A``, ``B``, ``C`` as nested lists (for :mod:`control`).
    """
    kp = bp * bp
    return [[0.0, 1.0], [-kp, -2.0 * bp]], [[0.0], [kp]], [[1.0, 0.0]]
