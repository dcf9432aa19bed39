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

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import sympy as sp

from . import potential, teleop_lyapunov, tracking_lyapunov

__all__ = [
    "Margin",
    "PrintedCondition",
    "PRINTED",
    "derive_margins",
    "margin_symbols",
    "implication_proofs",
    "Prop1Result",
    "potential_slope_is_monotone",
    "prop1_evaluation",
    "SampledPassivity",
    "sampled_coupling_passivity",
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


def _lyapunov_in_margin_symbols() -> tuple[
    tracking_lyapunov.TrackingLyapunov,
    dict[sp.Symbol, sp.Expr],
    teleop_lyapunov.TeleopLyapunov,
    dict[sp.Symbol, sp.Expr],
]:
    """The derived V1 and V_p matrices and the maps of their symbols to :func:`margin_symbols`
    (``k' = b'^2``: the critical damping of (12), derived in ``quadstep.symbolic.filter``)."""
    s = margin_symbols()
    trk = tracking_lyapunov.cached()
    tel = teleop_lyapunov.cached()
    to_trk = {
        trk.m: s["m"],
        trk.b: s["b"],
        trk.k: s["k"],
        trk.gamma: s["gamma"],
        trk.alpha: s["alpha"],
        trk.eps: s["eps"],
    }
    to_tel = {tel.eta: s["eta"], tel.bp: s["bp"], tel.kp: s["bp"] ** 2, tel.epsbar: s["epsbar"]}
    return trk, to_trk, tel, to_tel


def derive_margins() -> tuple[list[Margin], list[tuple[str, sp.Expr]]]:
    """Derive the margins from the Lyapunov matrices.

    Returns
    -------
    margins : list of Margin
        In the documented order of ``qs_gain_margins``.
    implied : list of (str, sympy.Expr)
        Minors that need no margin of their own (not margins): proved positive by SymPy
        under the positivity hypotheses, or an earlier margin times such factors (e.g.
        ``Q_MINOR2 = eps k (b - eps m)``, positive exactly where the (6) margin is).
    """
    s = margin_symbols()
    trk, to_trk, tel, to_tel = _lyapunov_in_margin_symbols()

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
    m, b, eps, bp, epsbar = (s[n] for n in ("m", "b", "eps", "bp", "epsbar"))
    trk, to_trk, tel, to_tel = _lyapunov_in_margin_symbols()
    # The last (determinant) minors as derived, without their positive factors.
    p_minor = _strip_positive_factors(trk.P_minors[-1].subs(to_trk))
    vp_minor = _strip_positive_factors(tel.Vp_minors[-1].subs(to_tel))
    return {
        "(6) => P > 0": sp.factor(p_minor.subs(eps, b / m * u / (1 + u))),
        "eps_bar < 2b' => V_p > 0": sp.factor(vp_minor.subs(epsbar, 2 * bp * u / (1 + u))),
    }


@dataclass(frozen=True)
class Prop1Result:
    """Evaluation of Prop. 1's bound (17) on the summed potential.

    Attributes
    ----------
    bound : float
        Required gradient magnitude ``k' q_max sqrt(1 + eps_bar^2) / sigma_min[Q_bar]`` [m/s].
    min_gradient : float
        Smallest ``||grad Phi||`` over the set ``Phi >= M_bar`` [m/s] (``inf`` without an
        active obstacle: the set is then empty).
    margin : float
        ``min_gradient - bound`` (>= 0 when (17) holds).
    method : str
        ``"exact"`` (disjoint influence regions: radial, monotone slope) or ``"sampled"``.
    levels : tuple of float
        Per obstacle: the distance ``d_M`` with ``phi_o(d_M) = M_bar``.
    level_bound : float
        ``M_bar + F_r`` [m^2/s]: where (17) holds, ``phi_o(t) <= V_p(t) <= max(V_p(0),
        level_bound)`` for all t (docs/errata.md E18: Prop. 1 as printed, ``phi_o <= M_bar``,
        needs this correction), ``F_r`` the largest filter part of V_p on the ball of radius
        ``bound`` (:func:`~quadstep.symbolic.teleop_lyapunov.filter_energy_bound`).
    """

    bound: float
    min_gradient: float
    margin: float
    method: str
    levels: tuple[float, ...]
    level_bound: float = math.inf


def potential_slope_is_monotone() -> sp.Expr:
    """``d^2 phi_o / d d^2`` of the formula branch with ``sigma = u/(1+u)``, ``u > 0``.

    Returns
    -------
    sympy.Expr
        An expression SymPy proves positive: ``|d phi_o / d d|`` increases towards ``r_in``,
        so on ``{phi_o >= M_bar}`` (``d <= d_M``) the slope is smallest at ``d_M``.
    """
    pot = potential.derive_profile()
    u = sp.Symbol("u", positive=True)
    second = sp.diff(pot.phi_d, pot.d, 2)
    sigma_u = u / (1 + u)
    d_of_u = pot.r_out - sigma_u * (pot.r_out - pot.r_in)
    delta = sp.Symbol("Delta", positive=True)  # r_out - r_in
    gain = sp.Symbol("G", positive=True)
    expr = second.subs(pot.d, d_of_u).subs({pot.r_out: pot.r_in + delta, pot.gain: gain})
    return sp.factor(sp.simplify(expr))


def prop1_evaluation(
    obstacles: Sequence[tuple[Sequence[float], float, float, float]],
    eta: float,
    bp: float,
    epsbar: float,
    q_max: float,
    M_bar: float,
) -> Prop1Result:
    """Evaluate (17) for the configured potential.

    For each active obstacle ``phi_o(d_M) = M_bar`` is solved for ``d_M`` (phi_o decreases
    strictly on ``(r_in, r_out)``; solved on ``log phi_o`` in ``u = (d - r_in)/(r_out -
    r_in)``, so that any gain and level work, however close to ``r_in`` the level lies); with
    disjoint influence balls ``{Phi >= M_bar}`` is the union of the balls ``d <= d_M`` and,
    the slope being monotone (:func:`potential_slope_is_monotone`), ``min ||grad Phi||`` is
    ``|phi_o'(d_M)|``.  Overlapping influence regions are sampled on rays through each
    obstacle: the set's interior at grid points, and its boundary ``Phi = M_bar`` located on
    every ray by bisection (a numerical estimate, reported as ``"sampled"``).

    Parameters
    ----------
    obstacles : sequence
        ``(position, r_in, r_out, gain)`` per obstacle.
    eta, bp, epsbar : float
        Parameters of (11), (12), V_p.
    q_max : float
        Bound on ``||q(k)||``.
    M_bar : float
        Level of Prop. 1.

    Returns
    -------
    Prop1Result
        The evaluation.

    Raises
    ------
    ValueError
        If ``M_bar`` is not positive and finite (phi_o takes every level in ``(0, inf)`` on
        ``(r_in, r_out)`` exactly once), if a gain is not finite and >= 0, if an active
        obstacle has not ``0 < r_in < r_out``,
        or as :func:`~quadstep.symbolic.teleop_lyapunov.prop1_gradient_bound`.
    """
    import numpy as np

    if not (math.isfinite(M_bar) and M_bar > 0.0):
        raise ValueError(f"M_bar = {M_bar!r}: the level of Prop. 1 must be positive and finite")
    for j, (_, r_in, r_out, gain) in enumerate(obstacles):
        if not (math.isfinite(gain) and gain >= 0.0):  # NaN would pass as inactive
            raise ValueError(f"obstacle {j}: gain = {gain!r} must be finite and >= 0 (0: unused)")
        if gain > 0.0 and not 0.0 < r_in < r_out:
            raise ValueError(
                f"obstacle {j}: r_in = {r_in:g}, r_out = {r_out:g}: need 0 < r_in < r_out"
            )
    bound = teleop_lyapunov.prop1_gradient_bound(eta, bp, epsbar, q_max)
    level_bound = M_bar + teleop_lyapunov.filter_energy_bound(eta, bp, epsbar, bound)
    pot = potential.derive_profile()
    active = [o for o in obstacles if o[3] > 0.0]
    if not active:
        return Prop1Result(bound, float("inf"), float("inf"), "exact", (), level_bound)
    # Per obstacle, in u = (d - r_in)/(r_out - r_in): the level u_M of phi_o = M_bar and the
    # slope |phi_o'| there (solved on log phi_o, so that no gain, M_bar or r_in rounds the
    # bracket away or overflows).
    log_phi, dlog_phi = _profile_in_u()
    levels: list[float] = []
    level_u: list[float] = []
    level_slopes: list[float] = []
    for _, r_in, r_out, gain in active:
        u_M = _level_u(log_phi, gain, M_bar)
        level_u.append(u_M)
        levels.append(r_in + u_M * (r_out - r_in))
        # |d phi/d d| = phi |d log phi / d u| / (r_out - r_in), with phi = M_bar at u_M
        level_slopes.append(M_bar * abs(dlog_phi(u_M)) / (r_out - r_in) if u_M > 0 else math.inf)
    centres = [np.asarray(o[0], dtype=float) for o in active]
    overlapping = any(
        np.linalg.norm(centres[i] - centres[j]) < active[i][2] + active[j][2]
        for i in range(len(active))
        for j in range(i + 1, len(active))
    )
    if not overlapping:
        min_gradient = float(min(level_slopes))
        return Prop1Result(
            bound, min_gradient, min_gradient - bound, "exact", tuple(levels), level_bound
        )
    min_gradient = _sampled_min_gradient(active, level_u, level_slopes, M_bar, pot)
    return Prop1Result(
        bound, min_gradient, min_gradient - bound, "sampled", tuple(levels), level_bound
    )


@cache
def _profile_in_u() -> tuple[Callable[[float, float], float], Callable[[float], float]]:
    """``log phi_o`` as a function of ``(u, G)`` and ``d log phi_o / d u`` of ``u``, with
    ``u = (d - r_in)/(r_out - r_in)`` in ``(0, 1)``: derived from the profile of
    :func:`~quadstep.symbolic.potential.radial_profile` (it depends on d, r_in, r_out through
    u alone)."""
    pot = potential.derive_profile()
    u = sp.Symbol("u", positive=True)
    g = sp.Symbol("G", positive=True)
    width = sp.Symbol("w", positive=True)  # r_out - r_in
    phi_u = sp.factor(
        sp.cancel(
            pot.phi_d.subs(pot.r_out, pot.r_in + width)
            .subs(pot.d, pot.r_in + u * width)
            .subs(pot.gain, g)
        )
    )
    if phi_u.free_symbols - {u, g}:
        raise ArithmeticError(f"the profile is not a function of u alone: {phi_u}")
    # (u - 1)**even as (1 - u)**even, so that the logarithm's arguments are positive on
    # 0 < u < 1 (the same function; checked)
    flipped = phi_u.replace(
        lambda e: e.is_Pow and e.base == u - 1 and e.exp.is_even,
        lambda e: (1 - u) ** e.exp,
    )
    if sp.simplify(flipped - phi_u) != 0:
        raise ArithmeticError(f"rewriting {phi_u} changed it")
    log_phi = sp.expand_log(sp.log(flipped), force=True)
    dlog = sp.simplify(sp.diff(log_phi, u))
    if dlog.free_symbols - {u}:
        raise ArithmeticError(f"d log phi / d u depends on the gain: {dlog}")
    return sp.lambdify((u, g), log_phi, "math"), sp.lambdify((u,), dlog, "math")


def _level_u(log_phi: Callable[[float, float], float], gain: float, M_bar: float) -> float:
    """``u`` in ``[0, 1)`` with ``phi_o = M_bar`` (phi_o falls strictly from infinity at
    ``u = 0`` to 0 at ``u = 1``); 0 when the level lies closer to ``r_in`` than ``1e-300``
    of the width (the gradient there exceeds ``M_bar 1e300 / width``)."""
    import scipy.optimize

    target = math.log(M_bar)
    lo, hi = 1e-300, 1.0 - 2.0**-52
    if log_phi(lo, gain) < target:
        return 0.0
    if log_phi(hi, gain) >= target:
        return hi
    return float(
        scipy.optimize.brentq(
            lambda u: log_phi(u, gain) - target, lo, hi, xtol=1e-300, rtol=4 * 2.0**-52
        )
    )


#: Rays per obstacle, and samples per ray, of the overlapping case.
_RAYS = 2000
_SAMPLES_OUT = 400  # from the obstacle's own level u_M to r_out
_SAMPLES_IN = 40  # geometric, from 1e-3 u_M to u_M (the own set, near r_in)
#: Sampled points per obstacle from which the overlapping case's minimum is polished, and
#: the half-width of the box the polish may move in (relative to the narrowest width).
_POLISH_STARTS = 8
_POLISH_BOX = 0.05
#: The nearest an overlapping-case sample comes to r_in (relative to the width): closer
#: points are not resolved by the coordinates; the own slope there exceeds M_bar 1e12/width.
_U_FLOOR = 1e-12


def _sampled_min_gradient(
    active: Sequence[tuple[Sequence[float], float, float, float]],
    level_u: Sequence[float],
    level_slopes: Sequence[float],
    M_bar: float,
    pot: potential.ObstacleProfile,
) -> float:
    """``min ||grad Phi||`` over ``{Phi >= M_bar}`` (outside every ``r_in``) for
    overlapping influence regions, on rays from each obstacle centre: the set's interior at
    the samples, and its boundary ``Phi = M_bar`` where a ray leaves it, located by
    bisection (the minimum of a rising slope sits there, between grid points).  Besides
    ``_RAYS`` random rays, each obstacle casts one towards every other centre (a saddle of
    two obstacles lies on their line of centres), and the smallest samples are polished by
    :func:`_polished_min_gradient` (a critical point lies between samples).  The set is
    never empty (phi_o grows without bound at ``r_in``), so the result is finite."""
    import numpy as np

    args = (*pot.p, *pot.p_o, pot.r_in, pot.r_out, pot.gain, pot.d)
    phi_f = sp.lambdify(args, pot.phi_d, "numpy")
    grad_f = sp.lambdify(args, list(pot.grad_formula), "numpy")

    def total(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Phi, grad Phi and "inside some r_in" at the points."""
        phi = np.zeros(len(pts))
        grad = np.zeros((len(pts), 3))
        inside = np.zeros(len(pts), dtype=bool)
        for c2, ri2, ro2, g2 in active:
            d = np.linalg.norm(pts - np.asarray(c2, dtype=float), axis=1)
            mask = (d > ri2) & (d < ro2)
            inside |= d <= ri2
            a = (*pts[mask].T, *c2, ri2, ro2, g2, d[mask])
            phi[mask] += phi_f(*a)
            grad[mask] += np.stack([np.broadcast_to(gk, mask.sum()) for gk in grad_f(*a)], 1)
        return phi, grad, inside

    rng = np.random.default_rng(0)
    random_directions = rng.normal(size=(_RAYS, 3))
    random_directions /= np.linalg.norm(random_directions, axis=1, keepdims=True)
    centres = [np.asarray(o[0], dtype=float) for o in active]
    best = float("inf")
    starts: list[np.ndarray] = []  # the smallest sampled gradients: where the polish starts
    for i, ((_, r_in, r_out, _), u_M, slope_M) in enumerate(
        zip(active, level_u, level_slopes, strict=True)
    ):
        c = centres[i]
        width = r_out - r_in
        # the rays towards every other centre: where two radial slopes can cancel (a saddle
        # of Phi on the line of centres, ||grad Phi|| = 0 there), which random rays miss
        towards = [cj - c for j, cj in enumerate(centres) if j != i]
        towards = [v / np.linalg.norm(v) for v in towards if np.linalg.norm(v) > 0.0]
        directions = np.concatenate([random_directions, np.reshape(towards, (-1, 3))])
        u_start = max(u_M, _U_FLOOR)
        if u_M < _U_FLOOR:
            # the own set is thinner than the coordinates resolve: its boundary slope is
            # at least the own one less the others' (which are finite there); not sampled
            best = min(best, slope_M)
        u = np.concatenate(
            [
                np.geomspace(max(1e-3 * u_start, _U_FLOOR), u_start, _SAMPLES_IN)
                if u_start > _U_FLOOR
                else np.array([u_start]),
                np.linspace(u_start, 1.0, _SAMPLES_OUT + 1)[1:-1],
            ]
        )
        radii = r_in + u * width
        pts = c[None, None, :] + radii[None, :, None] * directions[:, None, :]
        n_rays = len(directions)
        phi, grad, inside = total(pts.reshape(-1, 3))
        phi, inside = phi.reshape(n_rays, -1), inside.reshape(n_rays, -1)
        norm = np.linalg.norm(grad, axis=1).reshape(n_rays, -1)
        in_set = (phi >= M_bar) & ~inside
        if in_set.any():
            best = min(best, float(norm[in_set].min()))
            flat = np.flatnonzero(in_set.ravel())
            smallest = flat[np.argsort(norm.ravel()[flat])[:_POLISH_STARTS]]
            starts.extend(pts.reshape(-1, 3)[smallest])
            for ray in range(_RAYS, n_rays):  # and the best of each ray towards a centre
                if in_set[ray].any():
                    k = np.flatnonzero(in_set[ray])[np.argmin(norm[ray][in_set[ray]])]
                    starts.append(pts[ray, k])
        # where a ray leaves the set (in the set at sample k, out of it and not inside an
        # r_in at k + 1): bisect Phi = M_bar between the two radii
        leave = in_set[:, :-1] & ~in_set[:, 1:] & ~inside[:, 1:]
        ray, k = np.nonzero(leave)
        if len(ray):
            lo, hi = radii[k], radii[k + 1]
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                phi_m, _, inside_m = total(c + mid[:, None] * directions[ray])
                up = (phi_m >= M_bar) & ~inside_m
                lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
            _, grad_b, _ = total(c + lo[:, None] * directions[ray])
            best = min(best, float(np.linalg.norm(grad_b, axis=1).min()))
    return min(best, _polished_min_gradient(total, starts, M_bar, active))


def _polished_min_gradient(
    total: Callable[[Any], tuple[Any, Any, Any]],
    starts: Sequence[Any],
    M_bar: float,
    active: Sequence[tuple[Sequence[float], float, float, float]],
) -> float:
    """``min ||grad Phi||`` over the local least-squares solutions of ``grad Phi = 0`` near
    the sampled points of smallest gradient (trust region within a box of
    ``_POLISH_BOX`` of the narrowest influence width around each), where they lie in
    ``{Phi >= M_bar}`` outside every ``r_in``.  A critical point of ``Phi`` in the set (a
    saddle between two obstacles, ``||grad Phi|| = 0``: (17) fails for any bound) lies
    between samples, and the sampled minimum next to it can lie above the bound; an
    unconstrained minimiser of ``||grad Phi||^2`` steps out of the support (gradient 0
    there) instead."""
    import numpy as np
    import scipy.optimize

    box = _POLISH_BOX * min(r_out - r_in for _, r_in, r_out, _ in active)
    best = float("inf")
    for p0 in starts:
        p0 = np.asarray(p0, dtype=float)
        res = scipy.optimize.least_squares(
            lambda p: total(np.reshape(p, (1, 3)))[1][0],
            p0,
            bounds=(p0 - box, p0 + box),
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
        )
        phi, grad, inside = total(np.reshape(res.x, (1, 3)))
        if phi[0] >= M_bar and not inside[0] and np.all(np.isfinite(grad)):
            best = min(best, float(np.linalg.norm(grad[0])))
    return best


@dataclass(frozen=True)
class SampledPassivity:
    """Colgate-Schenkel passivity of the sampled master coupling, per axis.

    Attributes
    ----------
    required : tuple of float
        ``(K1_i + K_i) T / 2 + |B_i|`` [N s/m].
    margin : tuple of float
        ``D_i - required_i``.
    damping : tuple of float
        The device damping ``D_i`` checked [N s/m].
    """

    required: tuple[float, float, float]
    margin: tuple[float, float, float]
    damping: tuple[float, float, float]

    def shortfall(self, i: int) -> str:
        """Why axis ``i`` fails: ``"D_device = ... N s/m is not above (K1 + K) T/2 + |B| =
        ... N s/m"`` (the one text of ``check-gains`` and the teleop master)."""
        return (
            f"D_device = {self.damping[i]:g} N s/m is not above (K1 + K) T/2 + |B| = "
            f"{self.required[i]:g} N s/m"
        )


def sampled_coupling_passivity(
    B: Sequence[float],
    K1: Sequence[float],
    K: Sequence[float],
    D: Sequence[float],
    rate_hz: float,
) -> SampledPassivity:
    """Colgate and Schenkel's condition ``D > K_v T / 2 + |B_v|`` for the coupling (19).

    A virtual spring ``K_v`` and damper ``B_v`` evaluated at period ``T`` and held (zero-order
    hold), the damper on the backward-difference velocity ``(q_n - q_(n-1))/T`` as a device
    with an encoder computes it, is passive iff the device's physical damping ``D`` exceeds
    ``K_v T/2 + |B_v|`` (J. E. Colgate, G. G. Schenkel, "Passivity of a class of sampled-data
    systems: application to haptic interfaces", J. Robotic Systems 14(1), 1997); the ``|B_v|``
    term is their criterion's value at the Nyquist frequency.  With an exactly measured
    velocity a positive ``B_v`` dissipates, and the condition is sufficient (conservative).
    In (19) the virtual stiffness acting on ``q`` is ``K1 + K`` and the virtual damping
    ``B``.  This is a cited result, not derived from the paper;
    ``tests/symbolic_test.py::test_colgate_schenkel_*`` checks it against the frequency
    criterion and by simulation.

    Parameters
    ----------
    B, K1, K, D : sequence of float
        Diagonals [N s/m, N/m, N/m, N s/m].
    rate_hz : float
        Haptic loop rate [Hz].

    Returns
    -------
    SampledPassivity
        Required damping and margins per axis.

    Raises
    ------
    ValueError
        If ``rate_hz`` is not positive and finite, a value of ``B`` is not finite, or one of
        ``K1``, ``K``, ``D`` is not finite and >= 0.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f"rate_hz = {rate_hz!r}: the haptic rate must be positive and finite")
    # The criterion takes |B| (any sign) and a stiffness K1 + K >= 0: a negative spring is
    # active, and no damping D < 0 is physical.
    for name, values, low in (("B", B, None), ("K1", K1, 0.0), ("K", K, 0.0), ("D", D, 0.0)):
        if len(values) != 3:
            raise ValueError(f"{name} = {values!r}: a diagonal of 3 values")
        for i, v in enumerate(values):
            if not (math.isfinite(v) and (low is None or v >= low)):
                bound = "finite" if low is None else "finite and >= 0"
                raise ValueError(f"{name}[{i}] = {v!r} must be {bound}")
    T = 1.0 / rate_hz
    required = tuple((K1[i] + K[i]) * T / 2 + abs(B[i]) for i in range(3))
    margin = tuple(D[i] - required[i] for i in range(3))
    damping = tuple(float(D[i]) for i in range(3))
    return SampledPassivity(required, margin, damping)  # type: ignore[arg-type]
