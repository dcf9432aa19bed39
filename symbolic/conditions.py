"""Every gain condition of the paper, derived, as a signed margin beside its printed twin.

Derived conditions (positive margin exactly when the condition holds, given the positivity
hypotheses listed first):

* positivity hypotheses of the derivations: ``m, g, b, k, gamma, alpha, eps, eta, b',
  eps_bar > 0`` (``g > 0`` because hover thrust ``lambda = m g`` must be positive for
  Theorem 1's ``lambda >= eps_lambda > 0``);
* Sylvester minors of ``P`` and ``Q`` (``V1``, (5), (6)), of the ``(qbar, qbar_dot)`` block of
  the derived ``V_p`` and of the derived ``Q_bar`` ((15), (16)), with critical damping
  ``k' = b'^2`` of (12) substituted; factors positive under the hypotheses are divided out,
  minors that SymPy proves positive under them are reported as implied, and duplicates are
  merged.

The printed (6), (16) and the printed V_p condition are transcribed in :data:`PRINTED` as
data, for comparison only.  Implications are proved by substitution: e.g.
``eps = (b/m) u/(1+u)``, ``u > 0`` turns the P minor into ``k + b^2 u / (m (1+u)^2)``,
evidently positive, so (6) implies ``P > 0``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import sympy as sp

from . import teleop_lyapunov, tracking_lyapunov

__all__ = [
    "Margin",
    "PrintedCondition",
    "PRINTED",
    "derive_margins",
    "margin_symbols",
    "implication_proofs",
]


@dataclass(frozen=True)
class Margin:
    """One derived condition ``expr > 0``.

    Attributes
    ----------
    key : str
        Identifier (also the C index macro suffix), e.g. ``"Q_DAMPING"``.
    label : str
        Human-readable, e.g. ``"Q > 0: b - eps m > 0"``.
    source : str
        Where it comes from, e.g. ``"Q (5), cf. printed (6)"``.
    expr : sympy.Expr
        The margin in the symbols of :func:`margin_symbols`.
    """

    key: str
    label: str
    source: str
    expr: sp.Expr


@dataclass(frozen=True)
class PrintedCondition:
    """A condition as printed in the paper (transcribed data, for comparison only).

    Attributes
    ----------
    key : str
        Identifier.
    label : str
        As printed.
    expr : sympy.Expr
        Positive exactly when the printed inequality holds.
    """

    key: str
    label: str
    expr: sp.Expr


def margin_symbols() -> dict[str, sp.Symbol]:
    """The parameters of the margins, in the order of ``qs_gain_margins``' inputs.

    Returns
    -------
    dict
        ``m, g, b, k, gamma, alpha, eps`` (gains[7]), then ``eta, bp, epsbar``.
    """
    names = ("m", "g", "b", "k", "gamma", "alpha", "eps", "eta", "bp", "epsbar")
    return {n: sp.Symbol(n, positive=True) for n in names}


def _printed() -> tuple[PrintedCondition, ...]:
    s = margin_symbols()
    m, b, eps, eta, bp, epsbar = (s[n] for n in ("m", "b", "eps", "eta", "bp", "epsbar"))
    kp = bp**2
    return (
        PrintedCondition("P6_LOWER", "(6): 0 < eps", eps),
        PrintedCondition("P6_UPPER", "(6): eps < b/m", b / m - eps),
        PrintedCondition("P16_LOWER", "(16): eta^2/(2k') < eps_bar", epsbar - eta**2 / (2 * kp)),
        PrintedCondition("P16_UPPER", "(16): eps_bar < b'", bp - epsbar),
        PrintedCondition(
            "PVP_QUADRATIC",
            "V_p > 0 as printed: eps_bar^2 - b' eps_bar - k' < 0",
            -(epsbar**2 - bp * epsbar - kp),
        ),
    )


#: The printed conditions (transcribed, never used as a check of their own).
PRINTED: tuple[PrintedCondition, ...] = _printed()


def _strip_positive_factors(expr: sp.Expr) -> sp.Expr:
    expr = sp.factor(expr)
    factors = sp.Mul.make_args(expr)
    kept = [f for f in factors if not (f.is_positive and (f.is_Number or f.is_Symbol or f.is_Pow))]
    return sp.Mul(*kept) if kept else sp.Integer(1)


def derive_margins() -> tuple[list[Margin], list[tuple[str, sp.Expr]]]:
    """Derive the margins from the Lyapunov matrices.

    Returns
    -------
    margins : list of Margin
        In the documented order of ``qs_gain_margins``.
    implied : list of (str, sympy.Expr)
        Minors proved positive by SymPy under the positivity hypotheses (not margins).
    """
    s = margin_symbols()
    trk = tracking_lyapunov.derive_tracking_lyapunov()
    tel = teleop_lyapunov.cached()
    to_trk = {
        trk.m: s["m"],
        trk.b: s["b"],
        trk.k: s["k"],
        trk.gamma: s["gamma"],
        trk.alpha: s["alpha"],
        trk.eps: s["eps"],
    }
    kp_critical = s["bp"] ** 2  # critical damping of (12), derived in quadstep.symbolic.filter
    to_tel = {tel.eta: s["eta"], tel.bp: s["bp"], tel.kp: kp_critical, tel.epsbar: s["epsbar"]}

    margins = [
        Margin(f"{n.upper()}_POSITIVE", f"{n} > 0", "positivity hypothesis", s[n])
        for n in ("m", "g", "b", "k", "gamma", "alpha", "eps", "eta", "bp", "epsbar")
    ]
    implied: list[tuple[str, sp.Expr]] = []
    candidates: list[tuple[str, str, str, sp.Expr]] = []
    for i, minor in enumerate(trk.P_minors, 1):
        candidates.append(
            (f"P_MINOR{i}", "P > 0 (V1 > 0)", "P of V1, Sylvester minor", minor.subs(to_trk))
        )
    for i, minor in enumerate(trk.Q_minors, 1):
        candidates.append(
            (f"Q_MINOR{i}", "Q > 0 (V1_dot < 0)", "Q of (5), cf. printed (6)", minor.subs(to_trk))
        )
    for i, minor in enumerate(tel.Vp_minors, 1):
        candidates.append(
            (f"VP_MINOR{i}", "V_p > 0", "derived V_p, cf. printed conditions", minor.subs(to_tel))
        )
    for i, minor in enumerate(tel.Qbar_minors, 1):
        candidates.append(
            (f"QBAR_MINOR{i}", "Q_bar > 0", "derived Q_bar of (15), cf. (16)", minor.subs(to_tel))
        )

    seen = {sp.srepr(mg.expr) for mg in margins}
    for key, label, source, minor in candidates:
        reduced = _strip_positive_factors(minor)
        if reduced.is_positive:
            implied.append((f"{label} [{key}]", minor))
            continue
        # A minor that is a product of an earlier margin and new factors: keep the new part.
        for earlier in list(margins):
            quotient = sp.factor(reduced / earlier.expr)
            if earlier.expr not in (s[n] for n in s) and sp.denom(quotient) == 1:
                reduced = _strip_positive_factors(quotient)
        if reduced.is_positive or reduced == 1:
            implied.append((f"{label} [{key}]", minor))
            continue
        if sp.srepr(reduced) in seen:
            continue
        seen.add(sp.srepr(reduced))
        margins.append(
            Margin(key, f"{label}: {sp.sstr(sp.expand(reduced))} > 0", source, sp.expand(reduced))
        )
    return margins, implied


def evaluate(expr: sp.Expr, values: Mapping[str, float]) -> float:
    """Evaluate a margin or printed condition numerically.

    Parameters
    ----------
    expr : sympy.Expr
        In the symbols of :func:`margin_symbols`.
    values : mapping
        Parameter name -> value.

    Returns
    -------
    float
        The value.
    """
    s = margin_symbols()
    return float(expr.subs({s[n]: v for n, v in values.items() if n in s}))


def implication_proofs() -> dict[str, sp.Expr]:
    """Substitutions that make the paper's implication claims evident.

    Returns
    -------
    dict
        ``"(6) => P > 0"``: the P minor with ``eps = (b/m) u/(1+u)`` (positive for ``u > 0``);
        ``"eps_bar < 2b' => V_p > 0"``: the V_p minor with ``eps_bar = 2 b' u/(1+u)``.
        Each value is an expression SymPy proves positive (``is_positive``) for ``u > 0``.
    """
    s = margin_symbols()
    u = sp.Symbol("u", positive=True)
    m, b, k, eps, bp, epsbar = (s[n] for n in ("m", "b", "k", "eps", "bp", "epsbar"))
    p_minor = k + b * eps - eps**2 * m
    vp_minor = bp**2 + 2 * bp * epsbar - epsbar**2
    return {
        "(6) => P > 0": sp.factor(p_minor.subs(eps, b / m * u / (1 + u))),
        "eps_bar < 2b' => V_p > 0": sp.factor(vp_minor.subs(epsbar, 2 * bp * u / (1 + u))),
    }
