"""The SymPy -> CasADi translator, construct by construct, against SymPy's own evaluation."""

from __future__ import annotations

import casadi
import numpy as np
import pytest
import sympy as sp
from quadstep.codegen.translate import TranslationError, to_casadi, to_casadi_matrix

x, y, z = sp.symbols("x y z", real=True)

CASES = [
    x**4 * y / (3 * z),
    sp.sqrt(x**2 + y**2) ** 3,
    x ** sp.Rational(-3, 2),
    sp.exp(-x) * sp.Min(x, y) + sp.Max(y, z),
    sp.Abs(x - y) + sp.sign(z) + sp.sin(x) * sp.cos(y) - sp.tan(z / 7),
    sp.Piecewise((0, x > 1), (sp.oo, y < -0.5), (x * y, True)),
    sp.Piecewise((1, sp.And(x > 0, y > 0)), (2, sp.Or(z < 0, sp.Not(x < 0.5))), (3, True)),
    sp.log(x**2 + 1) + sp.atan2(y, z) + sp.pi * sp.E,
    (x + y) ** -2 - 1 / (x * y * z) + sp.Rational(5, 7) * x,
    sp.atan(x * y) + sp.tanh(z),
    sp.Piecewise((1, sp.Eq(x, y)), (2, sp.Ne(x, z)), (3, True)),
    sp.Piecewise((sp.S.NegativeInfinity, x <= y), (4, x >= z), (sp.nan, y > 1.5), (5, True)),
]


@pytest.mark.parametrize("expr", CASES, ids=[str(i) for i in range(len(CASES))])
def test_construct_matches_sympy(expr):
    X, Y, Z = (casadi.SX.sym(n) for n in "xyz")
    f = casadi.Function("f", [X, Y, Z], to_casadi([expr], {x: X, y: Y, z: Z}))
    g = sp.lambdify((x, y, z), expr, "numpy")
    rng = np.random.default_rng(0)
    for _ in range(200):
        v = rng.uniform(0.1, 2.0, 3) * rng.choice([-1.0, 1.0], 3)
        v[0] = abs(v[0])  # keep x ** -3/2 real
        got = float(f(*v))
        ref = float(g(*v))
        if not np.isfinite(ref):  # the same infinity, or NaN for NaN
            assert got == ref or (np.isnan(got) and np.isnan(ref)), (v, got, ref)
        else:
            assert abs(got - ref) <= 1e-14 * max(1, abs(ref)), (v, got, ref)


def test_integer_powers_use_products_not_pow():
    X = casadi.SX.sym("x")
    (e,) = to_casadi([x**7], {x: X})
    assert "pow" not in str(e)
    f = casadi.Function("f", [X], [e])
    assert float(f(1.3)) == pytest.approx(1.3**7, rel=1e-15)


def test_matrix_shape_and_composition():
    X = casadi.SX.sym("x", 2)
    M = sp.Matrix([[x, y], [x * y, 1]])
    out = to_casadi_matrix(M, {x: X[0], y: X[1] ** 2})
    assert out.shape == (2, 2)
    f = casadi.Function("f", [X], [out])
    assert np.allclose(np.array(f([2.0, 3.0])), [[2, 9], [18, 1]])


def test_missing_symbol_is_named():
    with pytest.raises(TranslationError, match="symbols without a CasADi value: y"):
        to_casadi([x + y], {x: casadi.SX.sym("x")})


def test_equality_branches_are_reached():
    """Eq/Ne are exercised on their own values too (random floats are never equal)."""
    X, Y, Z = (casadi.SX.sym(n) for n in "xyz")
    expr = sp.Piecewise((1, sp.Eq(x, y)), (2, sp.Ne(x, z)), (3, True))
    f = casadi.Function("f", [X, Y, Z], to_casadi([expr], {x: X, y: Y, z: Z}))
    assert [float(f(*v)) for v in ((1, 1, 0), (1, 2, 0), (1, 2, 1))] == [1.0, 2.0, 3.0]


@pytest.mark.parametrize(
    "constant", [sp.Float("1e400"), sp.Integer(10) ** 400, -(sp.Integer(10) ** 309)]
)
def test_constant_beyond_the_double_range_is_refused(constant):
    with pytest.raises(TranslationError, match="finite but beyond the double range"):
        to_casadi([x * constant + 1], {x: casadi.SX.sym("x")})


def test_constants_that_fit_are_kept():
    X = casadi.SX.sym("x")
    tiny, big = sp.Rational(1, 10**400), sp.Rational(10**20, 3)  # underflows to 0; p >= 2**53
    f = casadi.Function("f", [X], to_casadi([x * tiny + x * big], {x: X}))
    assert float(f(3.0)) == pytest.approx(1e20, rel=1e-15)


def test_unsupported_construct_is_refused():
    with pytest.raises(TranslationError):
        to_casadi([sp.gamma(x)], {x: casadi.SX.sym("x")})


def test_mx_values_give_mx_expressions():
    X = casadi.MX.sym("x", 2)
    (e,) = to_casadi([sp.Piecewise((0, x > 1), (x * y + 2, True))], {x: X[0], y: X[1]})
    assert isinstance(e, casadi.MX)
    f = casadi.Function("f", [X], [e])
    assert float(f([0.5, 4.0])) == 4.0 and float(f([2.0, 4.0])) == 0.0
