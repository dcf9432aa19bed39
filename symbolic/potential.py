"""The obstacle potential phi_o of Section 4 and the derivatives used by (11), (13), (14).

Design (the paper leaves phi_o open; this is quadstep's choice).  For an obstacle at ``p_o``
with radius ``r_in``, influence radius ``r_out > r_in`` and gain ``G > 0`` [m^2/s], with
``d = ||p - p_o||`` and ``sigma = (r_out - d) / (r_out - r_in)``::

    phi_o(d) = G sigma^4 / (1 - sigma)     for r_in < d < r_out
    phi_o(d) = 0                           for d >= r_out, or G <= 0 (inactive obstacle)
    phi_o(d) = +inf                        for d <= r_in (inside: no valid state)

Why this form: ``sigma^4`` makes phi_o and its first three derivatives vanish at ``r_out``, so
the potential is C^3 across the influence boundary (the Hessian rate of (14) exists and is
continuous, as Prop. 1 needs); ``1/(1 - sigma) = (r_out - r_in)/(d - r_in)`` makes it unbounded
as ``d -> r_in``, and ``|d phi_o / d d|`` grows monotonically towards ``r_in`` like
``(d - r_in)^-2``, so "phi_o large implies gradient large" (the assumption before Prop. 1)
holds, and Prop. 1's bound (17) can be met by choosing ``G``.  It is radial, as the paper's
``phi_o(||p - p_o||)``.

The gradient, Hessian ``H`` and ``dH/dt`` along ``p_dot`` (the third-derivative tensor
contracted with ``p_dot``) are derived by SymPy with the chain rule through ``d``
(``d d / d p = (p - p_o)/d``), keeping ``d`` one symbol so it is computed once.

The generated C uses the same derivatives assembled in radial form (``*_radial``): with
``n = (p - p_o)/d``, ``s = n' p_dot`` and the profile's derivatives ``phi'``, ``phi''`` taken
by SymPy in ``d``, the chain rule for a function of ``d`` alone gives ``grad = phi' n``,
``H = a n n' + b I`` with ``a = phi'' - phi'/d``, ``b = phi'/d``, and ``dH/dt = (a' - 2a/d)
s n n' + (a/d)(p_dot n' + n p_dot') + b' s I``.  That form needs about a third of the
operations of the component-wise chain rule (the rank-one structure is explicit); that it
equals the component-wise derivation is checked in tests/symbolic_test.py, and the
component-wise form stays the reference of the equivalence tests.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import sympy as sp

from .calculus import vector

__all__ = ["ObstaclePotential", "derive_potential", "radial_profile"]


def radial_profile(d: sp.Expr, r_in: sp.Expr, r_out: sp.Expr, gain: sp.Expr) -> sp.Expr:
    """The formula branch ``G sigma^4 / (1 - sigma)`` of phi_o, valid for ``r_in < d < r_out``.

    Parameters
    ----------
    d : sympy.Expr
        Distance to the obstacle centre [m].
    r_in, r_out : sympy.Expr
        Obstacle radius and influence radius [m].
    gain : sympy.Expr
        ``G`` [m^2/s].

    Returns
    -------
    sympy.Expr
        phi_o(d) [m^2/s].
    """
    sigma = (r_out - d) / (r_out - r_in)
    return gain * sigma**4 / (1 - sigma)


@dataclass(frozen=True)
class ObstaclePotential:
    """One obstacle's potential and derivatives as SymPy expressions.

    Attributes
    ----------
    p, p_o, pdot : sympy.Matrix
        VP position, obstacle centre, and the direction along which dH/dt is taken.
    r_in, r_out, gain : sympy.Symbol
        Obstacle parameters.
    d : sympy.Symbol
        Stands for ``||p - p_o||`` (substitute :attr:`d_value`).
    d_value : sympy.Expr
        ``sqrt((p - p_o)^T (p - p_o))``.
    phi_d : sympy.Expr
        Formula branch as a function of ``d``.
    phi, grad, hess, hess_dot : sympy.Expr / sympy.Matrix
        Piecewise outputs (0 when inactive, NaN for derivatives inside ``r_in``, +inf phi).
    grad_formula, hess_formula, hess_dot_formula : sympy.Matrix
        The formula branches (valid for ``r_in < d < r_out``).
    inactive, inside : sympy.Boolean
        Region conditions.
    grad_radial, hess_radial, hess_dot_radial : sympy.Matrix
        The same outputs (piecewise) from the radial form of the module docstring, in ``p``,
        ``p_o``, ``pdot`` and ``d``; ``*_radial_formula`` their formula branches.
    """

    p: sp.Matrix
    p_o: sp.Matrix
    pdot: sp.Matrix
    r_in: sp.Symbol
    r_out: sp.Symbol
    gain: sp.Symbol
    d: sp.Symbol
    d_value: sp.Expr
    phi_d: sp.Expr
    phi: sp.Expr
    grad: sp.Matrix
    hess: sp.Matrix
    hess_dot: sp.Matrix
    grad_formula: sp.Matrix
    hess_formula: sp.Matrix
    hess_dot_formula: sp.Matrix
    inactive: sp.Boolean
    inside: sp.Boolean
    grad_radial: sp.Matrix
    hess_radial: sp.Matrix
    hess_dot_radial: sp.Matrix
    grad_radial_formula: sp.Matrix
    hess_radial_formula: sp.Matrix
    hess_dot_radial_formula: sp.Matrix

    def lambdify_profile(self) -> Callable[..., float]:
        """Numeric ``phi(d, r_in, r_out, gain)`` of the formula branch."""
        return sp.lambdify((self.d, self.r_in, self.r_out, self.gain), self.phi_d, "math")

    def lambdify_slope(self) -> Callable[..., float]:
        """Numeric ``d phi / d d (d, r_in, r_out, gain)`` of the formula branch."""
        return sp.lambdify(
            (self.d, self.r_in, self.r_out, self.gain), sp.diff(self.phi_d, self.d), "math"
        )


def _radial_gradient(expr: sp.Expr, r: sp.Matrix, d: sp.Symbol) -> sp.Matrix:
    """``d expr / d p`` for ``expr(r, d)`` with ``r = p - p_o`` and ``d = ||r||``."""
    return sp.Matrix([sp.diff(expr, r_i) + sp.diff(expr, d) * r_i / d for r_i in r])


def _radial_forms(
    phi_d: sp.Expr, d: sp.Symbol, r: sp.Matrix, pdot: sp.Matrix
) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix]:
    """Gradient, Hessian and Hessian rate of ``phi_d(d)``, ``d = ||r||``, in radial form."""
    slope = sp.diff(phi_d, d)
    curvature = sp.diff(slope, d)
    n = r / d
    s = (n.T * pdot)[0, 0]
    a = curvature - slope / d  # H = a n n' + b I
    b = slope / d
    eye = sp.eye(3)
    grad = slope * n
    hess = a * (n * n.T) + b * eye
    hess_dot = (
        (sp.diff(a, d) - 2 * a / d) * s * (n * n.T)
        + (a / d) * (pdot * n.T + n * pdot.T)
        + sp.diff(b, d) * s * eye
    )
    return grad, hess, hess_dot


def _piecewise(
    formula: sp.Expr, inactive: sp.Boolean, inside: sp.Boolean, inside_value: sp.Expr
) -> sp.Expr:
    return sp.Piecewise((0, inactive), (inside_value, inside), (formula, True))


def derive_potential() -> ObstaclePotential:
    """Derive phi_o, its gradient, Hessian and Hessian rate for one obstacle.

    Returns
    -------
    ObstaclePotential
        Expressions in the symbols ``p``, ``p_o``, ``pdot``, ``r_in``, ``r_out``, ``gain``
        and ``d``.
    """
    p, p_o, pdot = vector("p"), vector("p_o"), vector("pdot_dir")
    r_in, r_out = sp.symbols("r_in r_out", positive=True)
    gain = sp.Symbol("gain", real=True)
    d = sp.Symbol("d", positive=True)
    r = p - p_o
    # Differentiate in r (equivalently p, since p_o is constant) with r as free symbols.
    r_sym = vector("r")
    to_p = dict(zip(r_sym, r, strict=True))

    phi_d = radial_profile(d, r_in, r_out, gain)
    grad_r = _radial_gradient(phi_d, r_sym, d)
    hess_r = sp.Matrix.hstack(*[_radial_gradient(grad_r[j], r_sym, d) for j in range(3)])
    hess_dot_r = sp.zeros(3, 3)
    for k in range(3):
        hess_dot_r += hess_r.applyfunc(lambda h, k=k: _radial_gradient(h, r_sym, d)[k]) * pdot[k]

    grad_f = grad_r.subs(to_p)
    hess_f = hess_r.subs(to_p)
    hess_dot_f = hess_dot_r.subs(to_p)

    inactive = sp.Or(gain <= 0, d >= r_out)
    inside = d <= r_in
    grad_rad, hess_rad, hess_dot_rad = _radial_forms(phi_d, d, r, pdot)

    def branches(m: sp.Matrix) -> sp.Matrix:
        return m.applyfunc(lambda f: _piecewise(f, inactive, inside, sp.nan))

    return ObstaclePotential(
        p=p,
        p_o=p_o,
        pdot=pdot,
        r_in=r_in,
        r_out=r_out,
        gain=gain,
        d=d,
        d_value=sp.sqrt((r.T * r)[0, 0]),
        phi_d=phi_d,
        phi=_piecewise(phi_d, inactive, inside, sp.oo),
        grad=branches(grad_f),
        hess=branches(hess_f),
        hess_dot=branches(hess_dot_f),
        grad_formula=grad_f,
        hess_formula=hess_f,
        hess_dot_formula=hess_dot_f,
        inactive=inactive,
        inside=inside,
        grad_radial=branches(grad_rad),
        hess_radial=branches(hess_rad),
        hess_dot_radial=branches(hess_dot_rad),
        grad_radial_formula=grad_rad,
        hess_radial_formula=hess_rad,
        hess_dot_radial_formula=hess_dot_rad,
    )
