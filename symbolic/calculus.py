"""Small SymPy helpers shared by the derivations: vectors, time derivatives, quadratic forms.

These carry no equation of the paper themselves; they make each derivation read like the
paper: a vector is a 3x1 ``sympy.Matrix`` of real symbols, and ``d/dt`` along a flow is the
Lie derivative ``sum_s (d expr / d s) * s_dot`` over the state symbols ``s``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import sympy as sp

__all__ = [
    "vector",
    "matrix3",
    "time_derivative",
    "quadratic_form_matrix",
    "leading_principal_minors",
    "dot",
]


def vector(name: str, n: int = 3) -> sp.Matrix:
    """Column vector of ``n`` real symbols ``name_0 .. name_{n-1}``.

    Parameters
    ----------
    name : str
        Base name of the symbols.
    n : int
        Length.

    Returns
    -------
    sympy.Matrix
        ``n x 1`` matrix of real symbols.
    """
    return sp.Matrix(sp.symbols(f"{name}_0:{n}", real=True))


def matrix3(name: str) -> sp.Matrix:
    """3x3 matrix of real symbols ``name_ij`` (row i, column j).

    Parameters
    ----------
    name : str
        Base name of the symbols.

    Returns
    -------
    sympy.Matrix
        3x3 matrix of real symbols.
    """
    return sp.Matrix(3, 3, lambda i, j: sp.Symbol(f"{name}_{i}{j}", real=True))


def dot(a: sp.Matrix, b: sp.Matrix) -> sp.Expr:
    """Euclidean inner product ``a^T b`` as a scalar expression.

    Parameters
    ----------
    a, b : sympy.Matrix
        Column vectors of equal length.

    Returns
    -------
    sympy.Expr
        The scalar ``a^T b``.
    """
    return (a.T * b)[0, 0]


def time_derivative(
    expr: sp.Expr | sp.Matrix, rates: Mapping[sp.Symbol, sp.Expr]
) -> sp.Expr | sp.Matrix:
    """Derivative of ``expr`` along the flow ``s_dot = rates[s]``.

    Every symbol in ``rates`` is a time-varying state; all other symbols are constants.

    Parameters
    ----------
    expr : sympy.Expr or sympy.Matrix
        Expression (element-wise for matrices).
    rates : mapping
        ``{state symbol: its time derivative}``.

    Returns
    -------
    sympy.Expr or sympy.Matrix
        ``sum_s d expr/d s * rates[s]``.
    """
    if isinstance(expr, sp.MatrixBase):
        return expr.applyfunc(lambda e: time_derivative(e, rates))
    return sp.Add(*[sp.diff(expr, s) * r for s, r in rates.items()])


def quadratic_form_matrix(expr: sp.Expr, variables: Sequence[sp.Symbol]) -> sp.Matrix:
    """Symmetric matrix ``M`` with ``expr = z^T M z`` for the quadratic part in ``z``.

    Parameters
    ----------
    expr : sympy.Expr
        Expression whose part of degree two in ``variables`` is wanted.
    variables : sequence of sympy.Symbol
        The vector ``z``.

    Returns
    -------
    sympy.Matrix
        ``hessian(expr, z) / 2`` evaluated at ``z = 0``, i.e. the exact quadratic part.
    """
    zero = {v: 0 for v in variables}
    return (sp.hessian(expr, list(variables)) / 2).subs(zero).applyfunc(sp.simplify)


def leading_principal_minors(M: sp.Matrix) -> list[sp.Expr]:
    """Leading principal minors of ``M`` (Sylvester's criterion: all > 0 iff ``M`` is PD).

    Parameters
    ----------
    M : sympy.Matrix
        Square symmetric matrix.

    Returns
    -------
    list of sympy.Expr
        ``det(M[:i, :i])`` for ``i = 1..n``, factored.
    """
    return [sp.factor(M[:i, :i].det()) for i in range(1, M.rows + 1)]
