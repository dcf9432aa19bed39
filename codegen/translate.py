"""The one translator from SymPy expressions to CasADi SX.

Every generated function is built from :mod:`quadstep.symbolic` expressions through
:func:`to_casadi`, so the expressions that were proved are the ones that get compiled.
Common subexpressions are eliminated twice: :func:`sympy.cse` before translation (so a shared
SymPy subtree becomes one SX node) and CasADi's own ``cse`` option on the resulting Function.

Mapping rules (chosen for embedded cost and exactness):

* integer powers become products by binary exponentiation (``x**4 = (x*x)*(x*x)``), negative
  powers a division, half-integer powers ``sqrt`` times a product; no ``pow`` call is emitted
  for them;
* ``Piecewise`` becomes nested ``if_else`` (a C ternary per branch, so a NaN or infinity in an
  untaken branch never reaches the result); relations and ``And``/``Or``/``Not`` map to SX
  logic; ``oo`` to infinity, ``nan`` to NaN;
* ``Min``/``Max``/``Abs``/``sign``/``exp``/``log``/``sin``/``cos``/``tan``/``atan``/``tanh``/
  ``atan2`` to their SX counterparts;
* numeric constants to the nearest double; one that is finite in SymPy but not as a double
  (``1e400``, ``10**-400`` rounds to 0 and is allowed) raises :class:`TranslationError`.

Two IEEE details differ from a plain evaluation of the SymPy expression (lambdify), by
design of the C they become: CasADi emits an ``if_else`` as ``(c ? a : 0) + (!c ? b : 0)``, so
a taken branch that is ``-0.0`` yields ``+0.0``; and ``Min``/``Max`` become C99
``fmin``/``fmax``, which return the other operand when one is NaN (lambdify propagates the
NaN).  The generated functions' results are compared with that in mind (the sign of an exact
zero; no catalogue expression takes the minimum of a NaN for finite inputs).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import casadi
import sympy as sp
from sympy.functions.elementary.piecewise import ExprCondPair

__all__ = ["TranslationError", "to_casadi", "to_casadi_matrix"]


class TranslationError(ValueError):
    """Raised for a SymPy construct the translator does not map."""


_UNARY: dict[type, Callable[[casadi.SX], casadi.SX]] = {
    sp.exp: casadi.exp,
    sp.log: casadi.log,
    sp.sin: casadi.sin,
    sp.cos: casadi.cos,
    sp.tan: casadi.tan,
    sp.Abs: casadi.fabs,
    sp.sign: casadi.sign,
    sp.atan: casadi.atan,
    sp.tanh: casadi.tanh,
}


def _integer_power(base: casadi.SX, n: int) -> casadi.SX:
    """``base**n`` for ``n >= 1`` by binary exponentiation (fewest multiplications)."""
    result: casadi.SX | None = None
    square = base
    while n:
        if n & 1:
            result = square if result is None else result * square
        n >>= 1
        if n:
            square = square * square
    assert result is not None
    return result


def _power(base: casadi.SX, exponent: sp.Expr) -> casadi.SX:
    if exponent.is_Integer:
        n = int(exponent)
        if n == 0:
            return type(base)(1.0)
        positive = _integer_power(base, abs(n))
        return positive if n > 0 else 1 / positive
    if exponent.is_Rational and exponent.q == 2:
        n = int(exponent.p)
        root = casadi.sqrt(base)
        positive = root if abs(n) == 1 else _integer_power(base, (abs(n) - 1) // 2) * root
        return positive if n > 0 else 1 / positive
    raise TranslationError(f"power with exponent {exponent} is not supported")


#: Integers below 2**53 are exact doubles: p/q is stated as a division only then.
_EXACT_INT = 2**53


def _double(number: sp.Expr) -> float:
    """``number`` as the nearest double; a finite number beyond the double range is an error
    (it would become an infinity in the generated C)."""
    try:
        value = float(number)
    except OverflowError:
        value = float("inf")
    if value in (float("inf"), float("-inf")) and number.is_finite:
        raise TranslationError(
            f"constant {sp.sstr(number)[:40]} is finite but beyond the double range "
            f"(|x| <= 1.7976931348623157e308)"
        )
    return value


class _Translator:
    def __init__(self, mapping: Mapping[sp.Symbol, casadi.SX]) -> None:
        self.memo: dict[sp.Basic, casadi.SX] = dict(mapping)
        # Constants take the symbolic type of the values (SX, or MX for call graphs).
        is_mx = any(isinstance(v, casadi.MX) for v in mapping.values())
        self.const: Callable[[float], casadi.SX] = casadi.MX if is_mx else casadi.SX

    def __call__(self, expr: sp.Basic) -> casadi.SX:
        # Iterative post-order walk: SymPy trees of (14) are deep enough to make naive
        # recursion fragile, and the memo shares repeated subtrees.
        stack: list[tuple[sp.Basic, bool]] = [(expr, False)]
        while stack:
            node, children_done = stack.pop()
            if node in self.memo:
                continue
            if children_done or not node.args or isinstance(node, sp.Number):
                self.memo[node] = self._node(node)
                continue
            stack.append((node, True))
            for arg in node.args:
                if isinstance(arg, sp.Basic) and arg not in self.memo:
                    stack.append((arg, False))
        return self.memo[expr]

    def _node(self, node: sp.Basic) -> casadi.SX:
        args = [self.memo[a] for a in node.args if isinstance(a, sp.Basic)]
        if isinstance(node, sp.Symbol):
            raise TranslationError(f"symbol {node} has no CasADi value")
        if node is sp.oo:
            return self.const(casadi.inf)
        if node is sp.S.NegativeInfinity:
            return self.const(-casadi.inf)
        if node is sp.nan:
            return self.const(float("nan"))
        if isinstance(node, sp.Number):
            return self.const(_double(node))
        if node in (sp.true, sp.S.true):
            return self.const(1.0)
        if node in (sp.false, sp.S.false):
            return self.const(0.0)
        if isinstance(node, sp.NumberSymbol):
            return self.const(_double(node))
        if isinstance(node, sp.Add):
            total = args[0]
            for a in args[1:]:
                total = total + a
            return total
        if isinstance(node, sp.Mul):
            return self._product(node)
        if isinstance(node, sp.Pow):
            return _power(self.memo[node.base], node.exp)
        if isinstance(node, sp.Piecewise):
            return self._piecewise(node)
        if isinstance(node, ExprCondPair):
            # Its parts are translated as children; the pair itself is read by _piecewise.
            return self.const(0.0)
        if isinstance(node, sp.StrictLessThan):
            return args[0] < args[1]
        if isinstance(node, sp.LessThan):
            return args[0] <= args[1]
        if isinstance(node, sp.StrictGreaterThan):
            return args[0] > args[1]
        if isinstance(node, sp.GreaterThan):
            return args[0] >= args[1]
        if isinstance(node, sp.Equality):
            return args[0] == args[1]
        if isinstance(node, sp.Unequality):
            return args[0] != args[1]
        if isinstance(node, sp.And):
            return _fold(casadi.logic_and, args)
        if isinstance(node, sp.Or):
            return _fold(casadi.logic_or, args)
        if isinstance(node, sp.Not):
            return casadi.logic_not(args[0])
        if isinstance(node, sp.Min):
            return _fold(casadi.fmin, args)
        if isinstance(node, sp.Max):
            return _fold(casadi.fmax, args)
        if isinstance(node, sp.atan2):
            return casadi.atan2(args[0], args[1])
        for kind, function in _UNARY.items():
            if isinstance(node, kind):
                return function(args[0])
        raise TranslationError(f"no CasADi mapping for {type(node).__name__}: {node}")

    def _product(self, node: sp.Mul) -> casadi.SX:
        # Collect negative powers into one denominator: a*b/(c*d) costs one division.
        numerator: list[casadi.SX] = []
        denominator: list[casadi.SX] = []
        coefficient = sp.Integer(1)
        for factor in node.args:
            if isinstance(factor, sp.Number):
                coefficient *= factor
            elif isinstance(factor, sp.Pow) and factor.exp.is_negative:
                denominator.append(_power(self.memo[factor.base], -factor.exp))
            else:
                numerator.append(self.memo[factor])
        if (
            coefficient.is_Rational
            and coefficient.q != 1
            and not denominator
            and abs(coefficient.p) < _EXACT_INT
            and coefficient.q < _EXACT_INT
        ):
            # x/3 is exact as a division and cheaper to state than x*0.333...
            num = _fold(lambda a, b: a * b, numerator) if numerator else self.const(1.0)
            scaled = num * float(coefficient.p) if coefficient.p != 1 else num
            return scaled / float(coefficient.q)
        value: casadi.SX | None = None
        if coefficient != 1 or not numerator:
            value = self.const(_double(coefficient))
        for f in numerator:
            value = f if value is None else value * f
        assert value is not None
        if denominator:
            value = value / _fold(lambda a, b: a * b, denominator)
        return value

    def _piecewise(self, node: sp.Piecewise) -> casadi.SX:
        pieces = list(node.args)
        expr, cond = pieces[-1]
        if cond not in (sp.true, sp.S.true):
            raise TranslationError("Piecewise must end with a (value, True) branch")
        result = self.memo[expr]
        for expr, cond in reversed(pieces[:-1]):
            result = casadi.if_else(self.memo[cond], self.memo[expr], result)
        return result


def _fold(op: Callable[[casadi.SX, casadi.SX], casadi.SX], items: Sequence[casadi.SX]) -> casadi.SX:
    result = items[0]
    for item in items[1:]:
        result = op(result, item)
    return result


def to_casadi(
    exprs: Sequence[sp.Expr], mapping: Mapping[sp.Symbol, casadi.SX], *, cse: bool = True
) -> list[casadi.SX]:
    """Translate SymPy expressions to CasADi SX.

    Parameters
    ----------
    exprs : sequence of sympy.Expr
        Scalar expressions.
    mapping : mapping
        Value of every free symbol as an SX expression (a symbol or an already translated
        expression, which composes derivations).
    cse : bool
        Run :func:`sympy.cse` first.

    Returns
    -------
    list of casadi.SX
        One scalar SX per expression.

    Raises
    ------
    TranslationError
        For a free symbol missing from ``mapping`` or an unsupported construct.
    """
    exprs = [sp.sympify(e) for e in exprs]
    missing = set().union(*(e.free_symbols for e in exprs)) - set(mapping)
    if missing:
        names = ", ".join(sorted(str(s) for s in missing))
        raise TranslationError(f"symbols without a CasADi value: {names}")
    translator = _Translator(mapping)
    if cse:
        replacements, reduced = sp.cse(exprs, order="none")
        for symbol, value in replacements:
            translator.memo[symbol] = translator(value)
        exprs = reduced
    return [translator(e) for e in exprs]


def to_casadi_matrix(
    matrix: sp.Matrix, mapping: Mapping[sp.Symbol, casadi.SX], *, cse: bool = True
) -> casadi.SX:
    """Translate a SymPy matrix to a dense SX matrix of the same shape.

    Parameters
    ----------
    matrix : sympy.Matrix
        Matrix expression.
    mapping : mapping
        As for :func:`to_casadi`.
    cse : bool
        Run :func:`sympy.cse` first.

    Returns
    -------
    casadi.SX
        ``rows x cols`` SX.
    """
    flat = to_casadi(list(matrix), mapping, cse=cse)  # row-major from SymPy
    rows = [
        casadi.horzcat(*flat[r * matrix.cols : (r + 1) * matrix.cols]) for r in range(matrix.rows)
    ]
    return casadi.vertcat(*rows)
