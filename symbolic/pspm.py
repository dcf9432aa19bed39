"""Passive set-position modulation (PSPM) of the master side, Section 4 of the paper.

At each master reception time ``t_k``::

    min_ybar ||y(k) - ybar||   s.t.   E(k) = E(k-1) + D_min(k-1) - Delta_P_bar(k) >= 0
    Delta_P_bar(k) = ||q(t_k) - ybar||_K^2 / 2 - ||q(t_k) - ybar(k-1)||_K^2 / 2
    D_min(k) = sum_i b_i (q_hi_i - q_lo_i)^2 / (t_{k+1} - t_k)

then the reservoir is ceiled at ``E_max`` (the paper's ``E_bar``), the excess discarded.

Derived here: ``E(k) + ||q - ybar||_K^2 / 2`` does not depend on ``ybar``, so the constraint
is ``||ybar - q||_K^2 <= rho`` with ``rho = 2 (E(k-1) + D_min(k-1)) + ||q - ybar(k-1)||_K^2``:
the Euclidean projection of ``y(k)`` onto a K-ellipsoid centred at ``q(t_k)``.  Its KKT
stationarity ``ybar - y + mu K (ybar - q) = 0`` gives ``ybar(mu)_i = q_i + (y_i - q_i) /
(1 + mu K_i)``; ``mu > 0`` solves the secular equation
``h(mu) = 1/||ybar(mu) - q||_K - 1/sqrt(rho) = 0``.  ``h`` is increasing and concave in ``mu``
(it is the trust-region secular function for ``H = K^-1``), so Newton's method from
``mu = 0`` increases monotonically to the root without overshoot; a fixed number of
iterations (:data:`NEWTON_ITERATIONS`) meets the KKT conditions to 1e-12 (tested).
Degenerate case: ``rho <= 0`` (empty reservoir and ``ybar(k-1) = q(t_k)``) gives
``ybar = q(t_k)``, the ellipsoid's only point.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from .calculus import vector

__all__ = ["NEWTON_ITERATIONS", "Pspm", "derive_pspm"]

#: Newton iterations on the secular equation, unrolled in the generated code.
NEWTON_ITERATIONS = 12


@dataclass(frozen=True)
class Pspm:
    """PSPM expressions.

    Attributes
    ----------
    E_prev, Dmin_prev, E_max : sympy.Symbol
        Reservoir, dissipation bound of the previous interval, ceiling.
    q, y, ybar_prev, K : sympy.Matrix
        ``q(t_k)``, ``y(k)``, ``ybar(k-1)`` and the diagonal of ``K``.
    ybar : sympy.Matrix
        Free decision variable.
    delta_P : sympy.Expr
        ``Delta_P_bar(k)`` as a function of ``ybar``.
    energy : sympy.Expr
        ``E(k)`` before the ceiling, as a function of ``ybar``.
    rho : sympy.Symbol
        Ellipsoid size ``rho`` as a symbol (the secular equation is written in it).
    rho_value : sympy.Expr
        Its value in the inputs (derived, independent of ``ybar``).
    mu : sympy.Symbol
        KKT multiplier.
    ybar_of_mu : sympy.Matrix
        Stationary point for a given ``mu``.
    secular : sympy.Expr
        ``h(mu)``.
    newton_step : sympy.Expr
        ``mu - h(mu)/h'(mu)``.
    ellipsoid_norm2 : sympy.Expr
        ``||y - q||_K^2`` (feasibility test: ``<= rho``).
    mu_final : sympy.Symbol
        The multiplier after the Newton iterations.
    ybar_selected : sympy.Matrix
        ``ybar(k)``: ``y(k)`` if feasible, ``q(t_k)`` if ``rho <= 0``, else the KKT point.
    energy_selected : sympy.Expr
        ``E(k)`` before the ceiling (0 when the constraint is active).
    projected : sympy.Expr
        1 when the constraint was active, else 0.
    E_unceiled : sympy.Symbol
        Stands for ``energy_selected`` in the ceiling expressions.
    energy_ceiled, discarded : sympy.Expr
        ``min(E, E_max)`` and ``max(E - E_max, 0)``.
    B, q_hi, q_lo, T : sympy.Matrix / sympy.Symbol
        D_min inputs: diagonal of B, max and min of q over the interval, its length.
    dmin : sympy.Expr
        ``sum_i B_i (q_hi_i - q_lo_i)^2 / T`` for ``T > 0``, else 0.
    """

    E_prev: sp.Symbol
    Dmin_prev: sp.Symbol
    E_max: sp.Symbol
    q: sp.Matrix
    y: sp.Matrix
    ybar_prev: sp.Matrix
    K: sp.Matrix
    ybar: sp.Matrix
    delta_P: sp.Expr
    energy: sp.Expr
    rho: sp.Symbol
    rho_value: sp.Expr
    mu: sp.Symbol
    ybar_of_mu: sp.Matrix
    secular: sp.Expr
    newton_step: sp.Expr
    ellipsoid_norm2: sp.Expr
    mu_final: sp.Symbol
    ybar_selected: sp.Matrix
    energy_selected: sp.Expr
    projected: sp.Expr
    E_unceiled: sp.Symbol
    energy_ceiled: sp.Expr
    discarded: sp.Expr
    B: sp.Matrix
    q_hi: sp.Matrix
    q_lo: sp.Matrix
    T: sp.Symbol
    dmin: sp.Expr


def _k_norm2(vec: sp.Matrix, K: sp.Matrix) -> sp.Expr:
    return sp.Add(*[K[i] * vec[i] ** 2 for i in range(vec.rows)])


def derive_pspm() -> Pspm:
    """Derive the PSPM constraint, its ellipsoid form, KKT point and Newton step.

    Returns
    -------
    Pspm
        The expressions.
    """
    E_prev, Dmin_prev, E_max = sp.symbols("E_prev Dmin_prev E_max", real=True)
    q, y, ybar_prev, ybar = vector("q_tk"), vector("y_k"), vector("ybar_prev"), vector("ybar")
    K = sp.Matrix(sp.symbols("K_0:3", positive=True))
    delta_P = _k_norm2(q - ybar, K) / 2 - _k_norm2(q - ybar_prev, K) / 2
    energy = E_prev + Dmin_prev - delta_P

    # E(k) >= 0  <=>  ||ybar - q||_K^2 <= rho, with rho = 2 (E + ||q - ybar||_K^2 / 2).
    rho_expanded = sp.expand(2 * (energy + _k_norm2(q - ybar, K) / 2))
    if any(rho_expanded.has(s) for s in ybar):
        raise RuntimeError("PSPM ellipsoid size must not depend on ybar")
    # The same value in unexpanded form: with ybar(k-1) = q(t_k) and an empty reservoir it is
    # exactly 0 in floating point (the expanded K q^2 - 2 K q ybar + K ybar^2 is not).
    rho_value = 2 * (E_prev + Dmin_prev) + _k_norm2(q - ybar_prev, K)
    if sp.expand(rho_value - rho_expanded) != 0:
        raise RuntimeError("PSPM ellipsoid size: factored form mismatch")
    rho = sp.Symbol("rho", real=True)

    mu = sp.Symbol("mu", nonnegative=True)
    lagrangian = _k_norm2(ybar - y, sp.ones(3, 1)) / 2 + mu / 2 * (_k_norm2(ybar - q, K) - rho)
    stationarity = [sp.diff(lagrangian, s) for s in ybar]
    solution = sp.solve(stationarity, list(ybar), dict=True)[0]
    # Written as q + (y - q)/(1 + mu K) (checked equal to SymPy's solution) so that
    # ybar - q carries no cancellation when mu is large.
    ybar_of_mu = sp.Matrix([q[i] + (y[i] - q[i]) / (1 + mu * K[i]) for i in range(3)])
    if sp.simplify(ybar_of_mu - sp.Matrix([solution[s] for s in ybar])) != sp.zeros(3, 1):
        raise RuntimeError("KKT stationary point mismatch")
    secular = 1 / sp.sqrt(_k_norm2(ybar_of_mu - q, K)) - 1 / sp.sqrt(rho)
    newton_step = mu - secular / sp.diff(secular, mu)

    # Selection: feasible y(k) is its own projection (mu = 0); an empty ellipsoid (rho <= 0)
    # leaves only its centre; otherwise the KKT point at the final multiplier mu_final.
    mu_final = sp.Symbol("mu_final", nonnegative=True)
    feasible = _k_norm2(y - q, K) <= rho
    degenerate = rho <= 0
    ybar_selected = sp.Matrix(
        [
            sp.Piecewise(
                (y[i], feasible), (q[i], degenerate), (ybar_of_mu[i].subs(mu, mu_final), True)
            )
            for i in range(3)
        ]
    )
    # Complementary slackness: with the constraint active (mu > 0), E(k) = 0 exactly; the
    # formula would only add rounding of order eps * rho.
    energy_selected = sp.Piecewise(
        (energy.subs(dict(zip(ybar, y, strict=True))), feasible), (0, True)
    )
    projected = sp.Piecewise((0, feasible), (1, True))
    E_unceiled = sp.Symbol("E_unceiled", real=True)
    energy_ceiled = sp.Min(E_unceiled, E_max)
    discarded = sp.Max(E_unceiled - E_max, 0)

    B, q_hi, q_lo = vector("B"), vector("q_hi"), vector("q_lo")
    T = sp.Symbol("T", real=True)
    dmin_formula = sp.Add(*[B[i] * (q_hi[i] - q_lo[i]) ** 2 for i in range(3)]) / T
    dmin = sp.Piecewise((dmin_formula, T > 0), (0, True))
    return Pspm(
        E_prev=E_prev,
        Dmin_prev=Dmin_prev,
        E_max=E_max,
        q=q,
        y=y,
        ybar_prev=ybar_prev,
        K=K,
        ybar=ybar,
        delta_P=delta_P,
        energy=energy,
        rho=rho,
        rho_value=rho_value,
        mu=mu,
        ybar_of_mu=ybar_of_mu,
        secular=secular,
        newton_step=newton_step,
        ellipsoid_norm2=_k_norm2(y - q, K),
        mu_final=mu_final,
        ybar_selected=ybar_selected,
        energy_selected=energy_selected,
        projected=projected,
        E_unceiled=E_unceiled,
        energy_ceiled=energy_ceiled,
        discarded=discarded,
        B=B,
        q_hi=q_hi,
        q_lo=q_lo,
        T=T,
        dmin=dmin,
    )
