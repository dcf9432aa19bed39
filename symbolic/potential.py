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
``n = (p - p_o)/d``, ``s = n' p_dot`` and the profile's derivatives ``phi'``, ``phi''``,
``phi'''`` in ``d``, the chain rule for a function of ``d`` alone gives ``grad = phi' n``,
``H = a n n' + b I`` with ``a = phi'' - phi'/d``, ``b = phi'/d``, and ``dH/dt = (a' - 2a/d)
s n n' + (a/d)(p_dot n' + n p_dot') + b' s I``.  :func:`derive_potential` proves (SymPy, for
any profile) that ``b' = a/d`` and ``a' - 2a/d = phi''' - 3a/d``, so with ``k = a/d`` and
``k_nn = phi''' - 3k``::

    dH/dt = k_nn s n n' + k (p_dot n' + n p_dot' + s I)          (hess_dot_from_radial)

The C evaluates ``n``, ``k_nn`` and ``k`` (the ``rate_radial`` column, 0 where the obstacle
is inactive, NaN inside ``r_in``) once per obstacle together with its gradient and Hessian,
and assembles ``dH/dt`` from them once ``p_dot`` is known, so the distance and the profile are
evaluated once.  The profile's derivatives are taken by SymPy in ``sigma`` and factored (few
operations, no cancellation for small ``sigma``); :func:`derive_potential` proves that they
equal the derivatives in ``d``.  The radial form needs about a third of the operations of the
component-wise chain rule; that it equals the component-wise derivation is checked in exact
arithmetic in tests/symbolic_test.py, and the component-wise form stays the reference of the
equivalence tests.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import sympy as sp

from .calculus import vector

__all__ = [
    "RATE_RADIAL_SIZE",
    "ObstaclePotential",
    "ObstacleProfile",
    "derive_potential",
    "derive_profile",
    "hess_dot_from_radial",
    "hess_dot_pdot_from_radial",
    "radial_assembly",
    "radial_profile",
]

RATE_RADIAL_SIZE = 5
"""Length of the ``rate_radial`` column of one obstacle: ``n`` (3), ``k_nn``, ``k``."""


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


class _Profile:
    """The numeric profile of a dataclass with fields ``d, r_in, r_out, gain, phi_d``."""

    d: sp.Symbol
    r_in: sp.Symbol
    r_out: sp.Symbol
    gain: sp.Symbol
    phi_d: sp.Expr

    def lambdify_profile(self) -> Callable[..., float]:
        """Numeric ``phi(d, r_in, r_out, gain)`` of the formula branch."""
        return sp.lambdify((self.d, self.r_in, self.r_out, self.gain), self.phi_d, "math")

    def lambdify_slope(self) -> Callable[..., float]:
        """Numeric ``d phi / d d (d, r_in, r_out, gain)`` of the formula branch."""
        return sp.lambdify(
            (self.d, self.r_in, self.r_out, self.gain), sp.diff(self.phi_d, self.d), "math"
        )


@dataclass(frozen=True)
class ObstaclePotential(_Profile):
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
    sigma : sympy.Symbol
        Stands for :attr:`sigma_value` in the ``*_radial`` fields.
    sigma_value : sympy.Expr
        ``(r_out - d)/(r_out - r_in)``.
    phi_d : sympy.Expr
        Formula branch as a function of ``d``.
    phi, grad, hess, hess_dot : sympy.Expr / sympy.Matrix
        Piecewise outputs (0 when inactive, NaN for derivatives inside ``r_in``, +inf phi).
    grad_formula, hess_formula, hess_dot_formula : sympy.Matrix
        The formula branches (valid for ``r_in < d < r_out``).
    inactive, inside : sympy.Boolean
        Region conditions.
    phi_radial : sympy.Expr
        phi_o (piecewise) from the factored profile (equal to :attr:`phi_d`, proved).
    phi_radial_formula : sympy.Expr
        The formula branch of :attr:`phi_radial` (in ``sigma``), valid for
        ``r_in < d < r_out``.
    grad_radial, hess_radial, hess_dot_radial : sympy.Matrix
        The same outputs from the radial form of the module docstring, in ``p``, ``p_o``,
        ``pdot`` and ``d``: products of piecewise scalars (0 when inactive, NaN inside);
        ``*_radial_formula`` their formula branches.
    rate_radial : sympy.Matrix
        ``[n (3), k_nn, k]`` (piecewise), from which :func:`hess_dot_from_radial` assembles
        ``hess_dot_radial``.
    radial_scalars : sympy.Matrix
        Formula branch of ``[n (3), phi', a, b, k_nn, k]``: the scalars that
        :func:`radial_assembly` and :func:`hess_dot_from_radial` combine (each wrapped in the
        regions by :meth:`region`).
    """

    p: sp.Matrix
    p_o: sp.Matrix
    pdot: sp.Matrix
    r_in: sp.Symbol
    r_out: sp.Symbol
    gain: sp.Symbol
    d: sp.Symbol
    d_value: sp.Expr
    sigma: sp.Symbol
    sigma_value: sp.Expr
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
    phi_radial: sp.Expr
    phi_radial_formula: sp.Expr
    grad_radial: sp.Matrix
    hess_radial: sp.Matrix
    hess_dot_radial: sp.Matrix
    rate_radial: sp.Matrix
    radial_scalars: sp.Matrix
    grad_radial_formula: sp.Matrix
    hess_radial_formula: sp.Matrix
    hess_dot_radial_formula: sp.Matrix

    def region(self, value: sp.Expr) -> sp.Expr:
        """``value`` where ``r_in < d < r_out`` and gain > 0; 0 where inactive, NaN inside."""
        return _piecewise(value, self.inactive, self.inside, sp.nan)


@dataclass(frozen=True)
class ObstacleProfile(_Profile):
    """phi_o and its gradient alone: what Prop. 1 (17) and the tuner need.

    The same symbols and expressions as the fields of the same names of
    :class:`ObstaclePotential` (:func:`derive_potential` starts from them), without the
    Hessian, its rate and the region branches, which take most of the derivation's time.

    Attributes
    ----------
    p, p_o : sympy.Matrix
        VP position and obstacle centre.
    r_in, r_out, gain, d : sympy.Symbol
        Obstacle parameters; ``d`` stands for ``||p - p_o||`` (:attr:`d_value`).
    d_value : sympy.Expr
        ``sqrt((p - p_o)^T (p - p_o))``.
    r : sympy.Matrix
        Free symbols standing for ``p - p_o`` in :attr:`grad_r`.
    phi_d : sympy.Expr
        Formula branch of phi_o as a function of ``d`` (valid for ``r_in < d < r_out``).
    grad_r : sympy.Matrix
        Its gradient in :attr:`r` and ``d``.
    grad_formula : sympy.Matrix
        The same in ``p``, ``p_o`` and ``d``.
    """

    p: sp.Matrix
    p_o: sp.Matrix
    r_in: sp.Symbol
    r_out: sp.Symbol
    gain: sp.Symbol
    d: sp.Symbol
    d_value: sp.Expr
    r: sp.Matrix
    phi_d: sp.Expr
    grad_r: sp.Matrix
    grad_formula: sp.Matrix


@cache
def derive_profile() -> ObstacleProfile:
    """Derive phi_o (formula branch) and its gradient for one obstacle.

    Computed once per process (shared: do not modify its matrices).

    Returns
    -------
    ObstacleProfile
        Expressions in the symbols ``p``, ``p_o``, ``r_in``, ``r_out``, ``gain``, ``d``.
    """
    p, p_o = vector("p"), vector("p_o")
    r_in, r_out = sp.symbols("r_in r_out", positive=True)
    gain = sp.Symbol("gain", real=True)
    d = sp.Symbol("d", positive=True)
    r = p - p_o
    # Differentiate in r (equivalently p, since p_o is constant) with r as free symbols.
    r_sym = vector("r")
    phi_d = radial_profile(d, r_in, r_out, gain)
    grad_r = _radial_gradient(phi_d, r_sym, d)
    return ObstacleProfile(
        p=p,
        p_o=p_o,
        r_in=r_in,
        r_out=r_out,
        gain=gain,
        d=d,
        d_value=sp.sqrt((r.T * r)[0, 0]),
        r=r_sym,
        phi_d=phi_d,
        grad_r=grad_r,
        grad_formula=grad_r.subs(dict(zip(r_sym, r, strict=True))),
    )


def _radial_gradient(expr: sp.Expr, r: sp.Matrix, d: sp.Symbol) -> sp.Matrix:
    """``d expr / d p`` for ``expr(r, d)`` with ``r = p - p_o`` and ``d = ||r||``."""
    return sp.Matrix([sp.diff(expr, r_i) + sp.diff(expr, d) * r_i / d for r_i in r])


def hess_dot_from_radial(radial: sp.Matrix, pdot: sp.Matrix) -> sp.Matrix:
    """dH/dt of one obstacle along ``pdot`` from its ``rate_radial`` column, for (14).

    Parameters
    ----------
    radial : sympy.Matrix
        ``[n (3), k_nn, k]`` (:attr:`ObstaclePotential.rate_radial`).
    pdot : sympy.Matrix
        Direction of the rate, the VP velocity of (11) [m/s].

    Returns
    -------
    sympy.Matrix
        ``k_nn s n n' + k (pdot n' + n pdot' + s I)`` with ``s = n' pdot`` [1/s^2].
    """
    n = radial[0:3, 0]
    k_nn, k = radial[3], radial[4]
    s = (n.T * pdot)[0, 0]
    return (k_nn * s) * (n * n.T) + k * (pdot * n.T + n * pdot.T + s * sp.eye(3))


def hess_dot_pdot_from_radial(radial: sp.Matrix, pdot: sp.Matrix) -> sp.Matrix:
    """``(dH/dt) pdot`` of one obstacle from its ``rate_radial`` column: the term of (14).

    (14) needs the Hessian rate only applied to ``pdot``; with ``s = n' pdot`` that is
    ``k_nn s^2 n + k (2 s pdot + (pdot' pdot) n)``, 3 entries instead of 9 and a fraction of
    the operations, evaluated as ``(k_nn s^2 + k pdot' pdot) n + (2 k s) pdot``.
    :func:`derive_potential` proves it equal to ``hess_dot_from_radial(radial, pdot) *
    pdot``.

    Parameters
    ----------
    radial : sympy.Matrix
        ``[n (3), k_nn, k]`` (:attr:`ObstaclePotential.rate_radial`).
    pdot : sympy.Matrix
        The VP velocity of (11) [m/s].

    Returns
    -------
    sympy.Matrix
        ``(dH/dt) pdot`` [m/s^3].
    """
    n = radial[0:3, 0]
    k_nn, k = radial[3], radial[4]
    s = (n.T * pdot)[0, 0]
    speed2 = (pdot.T * pdot)[0, 0]
    # Grouped as c_n n + c_v pdot: two scalars per obstacle, then 2 multiplies per entry
    # (2 k s is formed as one product: SymPy would distribute a bare 2 over the sum s).
    return (k_nn * s**2 + k * speed2) * n + (2 * k * s) * pdot


def _prove_rate_product() -> None:
    """Prove :func:`hess_dot_pdot_from_radial` = :func:`hess_dot_from_radial` times pdot."""
    radial = sp.Matrix(sp.symbols(f"radial_0:{RATE_RADIAL_SIZE}", real=True))
    pdot = vector("v")
    difference = hess_dot_from_radial(radial, pdot) * pdot - hess_dot_pdot_from_radial(radial, pdot)
    if any(sp.expand(e) != 0 for e in difference):
        raise ArithmeticError("(dH/dt) pdot of the radial form differs from its product form")


def _profile_derivatives(
    phi_d: sp.Expr, d: sp.Symbol, r_in: sp.Expr, r_out: sp.Expr, sigma: sp.Symbol
) -> list[sp.Expr]:
    """The profile and its first three derivatives in ``d``, in ``sigma`` and factored.

    With ``d = r_out - sigma (r_out - r_in)``, ``d/dd = -(r_out - r_in)^-1 d/dsigma``.  The
    results are in the symbol ``sigma`` (bound to ``(r_out - d)/(r_out - r_in)`` by the code
    generator, so it is computed once); each is proved equal to SymPy's derivative of
    ``phi_d`` in ``d`` (ArithmeticError if not).
    """
    width = r_out - r_in
    f = sp.factor(sp.simplify(phi_d.subs(d, r_out - sigma * width)))
    out = []
    for order in range(4):
        factored = sp.factor(sp.diff(f, sigma, order)) * (-1 / width) ** order
        in_d = factored.subs(sigma, (r_out - d) / width)
        if sp.simplify(in_d - sp.diff(phi_d, d, order)) != 0:
            raise ArithmeticError(f"factored derivative {order} of phi_o differs in d")
        out.append(factored)
    return out


def _prove_rate_coefficients(d: sp.Symbol) -> None:
    """Prove ``b' = a/d`` and ``a' - 2a/d = phi''' - 3a/d`` for any profile ``phi(d)``."""
    profile = sp.Function("profile")(d)
    slope, curvature, third = (sp.diff(profile, d, k) for k in (1, 2, 3))
    b = slope / d
    a = curvature - b
    if sp.simplify(sp.diff(b, d) - a / d) != 0:
        raise ArithmeticError("b' != a/d in the radial Hessian rate")
    if sp.simplify((sp.diff(a, d) - 2 * a / d) - (third - 3 * a / d)) != 0:
        raise ArithmeticError("a' - 2a/d != phi''' - 3a/d in the radial Hessian rate")


def radial_assembly(
    n: sp.Matrix, slope: sp.Expr, a: sp.Expr, b: sp.Expr
) -> tuple[sp.Matrix, sp.Matrix]:
    """Gradient and Hessian of one radial potential from its scalars, for (11) and (13).

    Parameters
    ----------
    n : sympy.Matrix
        Unit vector ``(p - p_o)/d``.
    slope, a, b : sympy.Expr
        ``phi'``, ``a = phi'' - phi'/d`` and ``b = phi'/d`` (module docstring).

    Returns
    -------
    grad, hess : sympy.Matrix
        ``phi' n`` and ``a n n' + b I``.
    """
    return slope * n, a * (n * n.T) + b * sp.eye(3)


def _radial_scalars(profile: list[sp.Expr], d: sp.Symbol, r: sp.Matrix) -> sp.Matrix:
    """``[n (3), phi', a, b, k_nn, k]`` of ``phi(d)``, ``d = ||r||`` (formula branch)."""
    _, slope, curvature, third = profile
    b = slope / d
    a = curvature - b
    k = a / d
    return sp.Matrix([*(r / d), slope, a, b, third - 3 * k, k])


def _radial_forms(
    scalars: sp.Matrix, pdot: sp.Matrix
) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix, sp.Matrix]:
    """Gradient, Hessian, Hessian rate and ``rate_radial`` from :func:`_radial_scalars`."""
    n = scalars[0:3, 0]
    slope, a, b, k_nn, k = scalars[3:8, 0]
    grad, hess = radial_assembly(n, slope, a, b)
    radial = sp.Matrix([*n, k_nn, k])
    return grad, hess, hess_dot_from_radial(radial, pdot), radial


def _piecewise(
    formula: sp.Expr, inactive: sp.Boolean, inside: sp.Boolean, inside_value: sp.Expr
) -> sp.Expr:
    return sp.Piecewise((0, inactive), (inside_value, inside), (formula, True))


@cache
def derive_potential() -> ObstaclePotential:
    """Derive phi_o, its gradient, Hessian and Hessian rate for one obstacle.

    Computed once per process (the result is shared: do not modify its matrices).

    Returns
    -------
    ObstaclePotential
        Expressions in the symbols ``p``, ``p_o``, ``pdot``, ``r_in``, ``r_out``, ``gain``
        and ``d``.
    """
    prof = derive_profile()
    p, p_o, pdot = prof.p, prof.p_o, vector("pdot_dir")
    r_in, r_out, gain, d = prof.r_in, prof.r_out, prof.gain, prof.d
    r = p - p_o
    r_sym = prof.r
    to_p = dict(zip(r_sym, r, strict=True))

    phi_d = prof.phi_d
    grad_r = prof.grad_r
    hess_r = sp.Matrix.hstack(*[_radial_gradient(grad_r[j], r_sym, d) for j in range(3)])
    hess_dot_r = sp.zeros(3, 3)
    for k in range(3):
        hess_dot_r += hess_r.applyfunc(lambda h, k=k: _radial_gradient(h, r_sym, d)[k]) * pdot[k]

    grad_f = prof.grad_formula
    hess_f = hess_r.subs(to_p)
    hess_dot_f = hess_dot_r.subs(to_p)

    inactive = sp.Or(gain <= 0, d >= r_out)
    inside = d <= r_in
    sigma = sp.Symbol("sigma", positive=True)
    profile = _profile_derivatives(phi_d, d, r_in, r_out, sigma)

    def branches(m: sp.Matrix) -> sp.Matrix:
        return m.applyfunc(lambda f: _piecewise(f, inactive, inside, sp.nan))

    # The identities the radial Hessian rate rests on, for any profile (ArithmeticError).
    _prove_rate_coefficients(d)
    _prove_rate_product()
    scalars = _radial_scalars(profile, d, r)
    grad_rad, hess_rad, hess_dot_rad, radial = _radial_forms(branches(scalars), pdot)
    grad_rad_f, hess_rad_f, hess_dot_rad_f, _ = _radial_forms(scalars, pdot)

    return ObstaclePotential(
        p=p,
        p_o=p_o,
        pdot=pdot,
        r_in=r_in,
        r_out=r_out,
        gain=gain,
        d=d,
        d_value=prof.d_value,
        sigma=sigma,
        sigma_value=(r_out - d) / (r_out - r_in),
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
        phi_radial=_piecewise(profile[0], inactive, inside, sp.oo),
        phi_radial_formula=profile[0],
        grad_radial=grad_rad,
        hess_radial=hess_rad,
        hess_dot_radial=hess_dot_rad,
        rate_radial=radial,
        radial_scalars=scalars,
        grad_radial_formula=grad_rad_f,
        hess_radial_formula=hess_rad_f,
        hess_dot_radial_formula=hess_dot_rad_f,
    )
