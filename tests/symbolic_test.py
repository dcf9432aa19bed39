"""Tests of quadstep.symbolic against closed forms, numeric counterexamples and simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from quadstep.symbolic import (
    backstepping,
    conditions,
    model,
    potential,
    pspm,
    teleop_lyapunov,
    tracking_lyapunov,
    virtual_point,
)
from quadstep.symbolic import filter as filter_
from scipy.integrate import solve_ivp

from quadstep import paper_numpy


def test_skew_and_vee_are_inverse_and_cross_product():
    a, b = sp.Matrix(sp.symbols("a0:3")), sp.Matrix(sp.symbols("b0:3"))
    assert sp.simplify(model.skew(a) * b - a.cross(b)) == sp.zeros(3, 1)
    assert model.vee(model.skew(a)) == a
    assert model.skew(a).T == -model.skew(a)


def test_decoding_solves_8():
    law = backstepping.build_tracking_law()
    u = law.uav
    rng = np.random.default_rng(0)
    R = paper_numpy.random_rotation(rng)
    values = {s: v for s, v in zip(u.R, R.ravel(), strict=True)}
    values.update(
        {
            u.lam: 4.2,
            u.m: 0.5,
            u.g: 9.81,
            law.b: 2,
            law.k: 2,
            law.gamma: 10,
            law.alpha: 6,
            law.eps: 2,
            law.w3: 0.3,
        }
    )
    for vec in (u.x, u.xdot, law.xd, law.xd_dot, law.xd_ddot, law.xd_dddot):
        values.update(dict(zip(vec, rng.normal(size=3), strict=True)))
    w = np.array([float(c.subs(values)) for c in law.w])
    lamdot = float(law.lamdot.subs(values))
    vbar = np.array([float(c.subs(values)) for c in law.vbar])
    lam, alpha = 4.2, 6.0
    S = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    lhs = ((lamdot + alpha * lam) * R + lam * R @ S) @ np.array([0, 0, 1.0])
    assert np.allclose(lhs, vbar, rtol=1e-12, atol=1e-12)


def test_v_e_obeys_7_along_the_closed_loop():
    """d/dt v_e along (1)-(2) under the decoded (lamdot, w) equals (7), symbolically."""
    law = backstepping.build_tracking_law()
    u = law.uav
    # Rates of every time-varying symbol under the closed loop, with R_dot = R S(w).
    acc = model.translational_acceleration(u.lam, u.R, u.m, u.g)
    R_dot = model.attitude_rate(u.R, law.w)
    rates = {
        **dict(zip(u.x, u.xdot, strict=True)),
        **dict(zip(u.xdot, acc, strict=True)),
        **dict(zip(u.R, R_dot, strict=True)),
        u.lam: law.lamdot,
    }
    for lo, hi in ((law.xd, law.xd_dot), (law.xd_dot, law.xd_ddot), (law.xd_ddot, law.xd_dddot)):
        rates.update(dict(zip(lo, hi, strict=True)))
    from quadstep.symbolic.calculus import time_derivative

    ve_dot = time_derivative(law.v_e, rates)
    target = law.gamma * (law.edot + law.eps * law.e) - law.alpha * law.v_e
    # Holds on SO(3): evaluate at random rotations (the identity uses R^T R = I).
    rng = np.random.default_rng(1)
    for _ in range(3):
        R = paper_numpy.random_rotation(rng)
        vals = {s: v for s, v in zip(u.R, R.ravel(), strict=True)}
        vals.update(
            {
                u.lam: rng.uniform(2, 8),
                u.m: 0.5,
                u.g: 9.81,
                law.b: 2.0,
                law.k: 2.5,
                law.gamma: 10.0,
                law.alpha: 6.0,
                law.eps: 1.5,
                law.w3: 0.2,
            }
        )
        for vec in (u.x, u.xdot, law.xd, law.xd_dot, law.xd_ddot, law.xd_dddot):
            vals.update(dict(zip(vec, rng.normal(size=3), strict=True)))
        diff = [float((a - b).subs(vals)) for a, b in zip(ve_dot, target, strict=True)]
        assert np.max(np.abs(diff)) < 1e-10


def test_P_Q_conditions_by_sylvester():
    ly = tracking_lyapunov.derive_tracking_lyapunov()
    assert ly.P_minors[1] == sp.factor(ly.m * (ly.k + ly.eps * ly.b - ly.eps**2 * ly.m))
    assert ly.Q_minors[0] == ly.b - ly.eps * ly.m
    rng = np.random.default_rng(2)
    for _ in range(200):  # minors decide definiteness exactly as eigenvalues do
        m, b, k, eps = rng.uniform(0.1, 3, 4)
        vals = {ly.m: m, ly.b: b, ly.k: k, ly.eps: eps}
        P = np.array(ly.P.subs(vals), dtype=float)
        by_minors = all(float(x.subs(vals)) > 0 for x in ly.P_minors)
        assert by_minors == (np.linalg.eigvalsh(P).min() > 0)


def test_guaranteed_rate_bounds_the_simulated_decay():
    m, b, k, gamma, alpha, eps = 0.5, 2.0, 2.0, 10.0, 6.0, 2.0
    c = tracking_lyapunov.guaranteed_rate(m, b, k, gamma, alpha, eps)
    A = paper_numpy.error_system_matrix(m, b, k, gamma, alpha, eps)
    P2 = np.array([[k + eps * b, eps * m, 0], [eps * m, m, 0], [0, 0, 1 / gamma]])
    rng = np.random.default_rng(5)
    for _ in range(10):
        z0 = rng.normal(size=3)
        sol = solve_ivp(
            lambda t, z: A @ z, (0, 5), z0, t_eval=np.linspace(0, 5, 51), rtol=1e-10, atol=1e-12
        )
        V = np.einsum("it,ij,jt->t", sol.y, P2, sol.y) / 2
        assert np.all(V <= V[0] * np.exp(-c * sol.t) * (1 + 1e-8) + 1e-14)
    # and c is tight: some initial state decays no faster than e^{-ct} at t = 0.
    Q2 = np.diag([eps * k, b - eps * m, alpha / gamma])
    import scipy.linalg

    w, vecs = scipy.linalg.eigh(Q2, P2)
    z = vecs[:, 0]
    assert np.isclose(z @ Q2 @ z / (z @ P2 @ z / 2), c)


def test_filter_critical_damping_and_exact_step():
    f = filter_.derive_filter()
    assert sp.simplify(f.critical_kp - f.bp**2) == 0
    roots = sp.roots(sp.Poly(f.characteristic.subs(f.kp, f.critical_kp), f.s))
    assert roots == {-f.bp: 2}
    step = sp.lambdify(
        (f.qbar, f.qbar_dot, f.q, f.bp, f.dt), [f.qbar_next, f.qbar_dot_next, f.qbar_ddot_next]
    )
    rng = np.random.default_rng(6)
    for _ in range(20):
        qb, qbd, q = rng.normal(size=3)
        bp, dt = rng.uniform(0.5, 10), rng.uniform(0, 0.2)
        ours = np.array(step(qb, qbd, q, bp, dt), dtype=float)
        ref = np.array(  # the scalar filter on every axis of the reference's 3-vectors
            [
                r[0]
                for r in paper_numpy.filter_step(
                    np.full(3, qb), np.full(3, qbd), np.full(3, q), bp, dt
                )
            ]
        )
        assert np.allclose(ours, ref, rtol=1e-12, atol=1e-12)


def test_vp_13_14_follow_from_11():
    d13, d14 = virtual_point.verify_derivatives()
    assert d13 == sp.zeros(3, 1) and d14 == sp.zeros(6, 1)  # d14: pdddot and pdddot_rate


def test_teleop_lyapunov_derived_forms():
    t = teleop_lyapunov.derive_teleop_lyapunov()
    assert sp.simplify(t.c_derived - (t.kp + 2 * t.epsbar * t.bp)) == 0
    expected = sp.Matrix(
        [[1, -t.eta / 2, 0], [-t.eta / 2, t.epsbar * t.kp, 0], [0, 0, 2 * t.bp - t.epsbar]]
    )
    assert sp.simplify(t.Qbar - expected) == sp.zeros(3, 3)
    # (17)'s ||u|| = k' ||q|| sqrt(1 + eps_bar^2), as printed.
    unorm = sp.sqrt((t.u.T * t.u)[0, 0])
    assert sp.simplify(unorm - t.kp * sp.Abs(t.q) * sp.sqrt(1 + t.epsbar**2)) == 0


def test_margins_are_positive_exactly_when_definiteness_holds():
    margins, _ = conditions.derive_margins()
    t = teleop_lyapunov.derive_teleop_lyapunov()
    rng = np.random.default_rng(7)
    for _ in range(300):
        eta, bp, epsbar = rng.uniform(0.1, 6, 3)
        values = {
            "m": 0.5,
            "g": 9.81,
            "b": 2,
            "k": 2,
            "gamma": 10,
            "alpha": 6,
            "eps": 2,
            "eta": eta,
            "bp": bp,
            "epsbar": epsbar,
        }
        sub = {t.eta: eta, t.bp: bp, t.kp: bp**2, t.epsbar: epsbar}
        Qbar = np.array(t.Qbar.subs(sub), dtype=float)
        Vp = np.array(t.Vp_block.subs(sub), dtype=float)
        expected = np.linalg.eigvalsh(Qbar).min() > 0 and np.linalg.eigvalsh(Vp).min() > 0
        assert all(conditions.evaluate(m.expr, values) > 0 for m in margins) == expected


def test_potential_slope_monotone_proof():
    assert conditions.potential_slope_is_monotone().is_positive


def test_prop1_bound_matches_closed_form():
    # |phi'| = phi (4/sigma + 1/(1-sigma)) / Delta on the formula branch; at phi = M_bar.
    res = conditions.prop1_evaluation([((0, 0, 0), 0.5, 1.5, 1.0)], 10, 4, 3, 0.12, 2.0)
    sigma = (1.5 - res.levels[0]) / 1.0
    assert np.isclose(1.0 * sigma**4 / (1 - sigma), 2.0)
    assert np.isclose(res.min_gradient, 2.0 * (4 / sigma + 1 / (1 - sigma)))
    Qbar = np.array([[1, -5, 0], [-5, 3 * 16, 0], [0, 0, 8 - 3]])
    assert np.isclose(res.bound, 16 * 0.12 * np.sqrt(10) / np.linalg.eigvalsh(Qbar).min())


def _ray_min_gradient(obstacles, M_bar, rays=300):
    """min ||grad Phi|| over {Phi >= M_bar} outside every r_in, independently: on rays from
    each centre (paper_numpy's potential), the first boundary crossing Phi = M_bar found by
    scipy's brentq, and the interior points of a fine grid."""
    import scipy.optimize

    cols = np.array([[*c, ri, ro, g] for c, ri, ro, g in obstacles]).T
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(rays, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    best = np.inf
    for c, r_in, r_out, _ in obstacles:
        c = np.asarray(c, float)
        for n in dirs:

            def level(t, n=n, c=c):
                return paper_numpy.potential(c + t * n, cols)[0] - M_bar

            ts = r_in + (r_out - r_in) * np.concatenate(
                [np.geomspace(1e-12, 1e-3, 30), np.linspace(1e-3, 1, 300)]
            )
            vals = [level(t) for t in ts]
            for t, v in zip(ts, vals, strict=True):
                if np.isfinite(v) and v >= 0:
                    best = min(best, np.linalg.norm(paper_numpy.potential(c + t * n, cols)[1]))
            for a, b, va, vb in zip(ts[:-1], ts[1:], vals[:-1], vals[1:], strict=True):
                if np.isfinite(va) and np.isfinite(vb) and va >= 0 > vb:
                    t = scipy.optimize.brentq(level, a, b, xtol=1e-15, rtol=1e-15)
                    best = min(best, np.linalg.norm(paper_numpy.potential(c + t * n, cols)[1]))
    return best


def test_prop1_overlapping_regions_find_the_level_set_boundary():
    """Overlapping influence balls (sampled case): the minimum sits on {Phi = M_bar}, between
    grid radii, and close to r_in when the gain is small against M_bar.  Two obstacles whose
    level sets stay apart give the isolated obstacle's exact value (they used to give inf,
    no sample falling inside the set, and "holds"); where the sets interact, the value agrees
    with an independent ray search."""
    one = ((3.0, 0.0, -1.0), 0.5, 1.5, 1e-5)
    two = ((5.5, 0.0, -1.0), 0.5, 1.5, 1e-5)
    far = ((30.0, 0.0, -1.0), 0.5, 1.5, 1e-5)
    gains = (10.0, 4.0, 3.0, 0.12)
    sampled = conditions.prop1_evaluation([one, two], *gains, 0.01)
    exact = conditions.prop1_evaluation([one, far], *gains, 0.01)
    assert (sampled.method, exact.method) == ("sampled", "exact")
    assert np.isfinite(sampled.min_gradient)
    assert sampled.min_gradient == pytest.approx(exact.min_gradient, rel=1e-6)
    # the level sets interact: centres 1.6 apart, each level at 0.70 from its centre, the
    # sum lifts and bends {Phi = M_bar} between them, where the gradients partly cancel
    one, two = ((3.0, 0.0, -1.0), 0.5, 1.5, 1.0), ((4.6, 0.0, -1.0), 0.5, 1.5, 1.0)
    res = conditions.prop1_evaluation([one, two], *gains, 2.0)
    ref = _ray_min_gradient([one, two], 2.0, rays=100)  # fewer rays: an upper estimate
    assert 0.9 * ref <= res.min_gradient <= 1.001 * ref, (res.min_gradient, ref)
    alone = conditions.prop1_evaluation([one], *gains, 2.0)
    assert res.min_gradient < 0.7 * alone.min_gradient  # the overlap lowers it: not a no-op


def test_prop1_overlapping_regions_find_the_saddle_between_two_obstacles():
    """Two equal obstacles 1.1 m apart (r_in 0.5): the midpoint is a saddle of Phi, where the
    two radial slopes cancel (||grad Phi|| = 0, from the independent numpy potential) inside
    {Phi >= M_bar}, so (17) fails for any bound.  The sampled rays passed next to it and
    reported 12.90 > 12.81, "holds" (a review's case); the polish finds the zero."""
    one, two = ((3.0, 0.0, -1.0), 0.5, 1.5, 1.0), ((4.1, 0.0, -1.0), 0.5, 1.5, 1.0)
    cols = np.array([[*o[0], o[1], o[2], o[3]] for o in (one, two)]).T
    phi, grad, _ = paper_numpy.potential(np.array([3.55, 0.0, -1.0]), cols)
    M_bar = 2.0
    assert phi >= M_bar and np.linalg.norm(grad) < 1e-12  # the saddle, in the set
    res = conditions.prop1_evaluation([one, two], 10.0, 4.0, 3.0, 0.12, M_bar)
    assert res.method == "sampled"
    assert res.min_gradient < 1e-9 and res.margin < 0.0
    # a saddle outside the set does not count: centres 1.6 apart, Phi < M_bar at the midpoint
    two = ((4.6, 0.0, -1.0), 0.5, 1.5, 1.0)
    cols = np.array([[*o[0], o[1], o[2], o[3]] for o in (one, two)]).T
    assert paper_numpy.potential(np.array([3.8, 0.0, -1.0]), cols)[0] < M_bar
    assert conditions.prop1_evaluation([one, two], 10.0, 4.0, 3.0, 0.12, M_bar).min_gradient > 1.0


@pytest.mark.parametrize(
    "obstacle",
    [
        ((0, 0, 0), 0.5, 1.5, 1e-13),  # the level lies within 1e-12 of the width of r_in
        ((0, 0, 0), 1e8, 1.0000001e8, 1.0),  # r_in + 1e-12 (r_out - r_in) rounds to r_in
        ((0, 0, 0), 0.5, 1.5, 1e-310),  # the level closer to r_in than 1e-300 of the width
    ],
)
def test_prop1_level_is_found_for_any_gain_and_scale(obstacle):
    _, r_in, r_out, gain = obstacle
    res = conditions.prop1_evaluation([obstacle], 10.0, 4.0, 3.0, 0.12, 2.0)
    assert res.method == "exact" and res.min_gradient > 0 and not math.isnan(res.min_gradient)
    # closed form, u = (d - r_in)/w: phi = G (1-u)^4 / u = M_bar, i.e. the root of the
    # decreasing G (1-u)^4 - M_bar u on [0, 1] (bisection), |phi'| = M_bar (4/(1-u) + 1/u) / w
    lo, hi = 0.0, 1.0
    for _ in range(2000):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        lo, hi = (mid, hi) if gain * (1 - mid) ** 4 - 2.0 * mid > 0 else (lo, mid)
    u = lo
    w = r_out - r_in
    assert res.levels[0] == pytest.approx(r_in + u * w, rel=1e-15, abs=0)
    want = 2.0 * (4 / (1 - u) + 1 / u) / w if u > 0 else math.inf
    assert res.min_gradient == pytest.approx(want, rel=1e-9)


def test_pspm_ellipsoid_size_and_kkt_point():
    ps = pspm.derive_pspm()
    # E(k) >= 0 is the ellipsoid ||ybar - q||_K^2 <= rho: 2 E(k) = rho - ||ybar - q||_K^2 for
    # every ybar, with E(k) = E + D_min - (||q - ybar||_K^2 - ||q - ybar(k-1)||_K^2) / 2
    # retyped here from PSPM's definition, and rho free of ybar.
    K, q, ybar = ps.K, ps.q, ps.ybar
    knorm2 = sum(K[i] * (q[i] - ybar[i]) ** 2 for i in range(3))
    knorm2_prev = sum(K[i] * (q[i] - ps.ybar_prev[i]) ** 2 for i in range(3))
    energy = ps.E_prev + ps.Dmin_prev - (knorm2 - knorm2_prev) / 2
    assert sp.expand(2 * energy - (ps.rho_value - knorm2)) == 0
    assert sp.expand(ps.energy - energy) == 0
    assert not any(ps.rho_value.has(s) for s in ybar)
    # The KKT point satisfies stationarity for any mu.
    resid = ps.ybar_of_mu - ps.y + ps.mu * sp.diag(*ps.K) * (ps.ybar_of_mu - ps.q)
    assert sp.simplify(resid) == sp.zeros(3, 1)


def _sampled_coupling_energy_growth(D, K, B, *, backward, M=0.05, T=1e-3):
    """Largest energy above the initial one, relative to it, of a damped mass ``M`` (damping
    ``D``) coupled to a virtual spring ``K`` and damper ``B`` sampled at ``T`` and held,
    released from ``q = 0.01`` (fine-step semi-implicit Euler between the samples).  The
    damper uses the exact velocity or, as in Colgate and Schenkel's model, the backward
    difference ``(q_n - q_(n-1)) / T``."""
    q, qd, tau, q_prev = 0.01, 0.0, 0.0, 0.01
    energy0 = 0.5 * K * q**2
    sub = 50
    dt = T / sub
    worst = 0.0
    for n in range(20000):
        if n % sub == 0:
            velocity = (q - q_prev) / T if backward else qd
            tau = -K * q - B * velocity
            q_prev = q
        qdd = (tau - D * qd) / M
        qd += qdd * dt
        q += qd * dt
        worst = max(worst, 0.5 * M * qd**2 + 0.5 * K * q**2 - energy0)
    return worst / energy0


def test_colgate_schenkel_spring_term_is_tight():
    """Without a virtual damper the required damping is K T / 2, to within 5 %."""
    T, K = 1e-3, 3000.0
    required = conditions.sampled_coupling_passivity(
        [0.0] * 3, [K / 2] * 3, [K / 2] * 3, [0] * 3, 1 / T
    ).required[0]
    assert np.isclose(required, K * T / 2)  # the closed form, then the simulation:
    assert _sampled_coupling_energy_growth(1.05 * required, K, 0.0, backward=True) == 0
    assert _sampled_coupling_energy_growth(0.95 * required, K, 0.0, backward=True) > 0.1


def test_colgate_schenkel_damper_term_is_the_frequency_criterion():
    """The required damping is Colgate and Schenkel's criterion
    ``max_w T/2 Re[(1 - e^(-jwT)) H(e^(jwT))] / (1 - cos wT)`` for the sampled coupling
    ``H(z) = K_v + B_v (1 - z^-1) / T`` (backward-difference damper), evaluated on a grid of
    frequencies up to Nyquist, and it suffices with either damper velocity."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        T = 10 ** rng.uniform(-4, -2)
        K1, K, B = rng.uniform(10, 5000), rng.uniform(10, 5000), rng.uniform(-2, 2)
        required = conditions.sampled_coupling_passivity(
            [B] * 3, [K1] * 3, [K] * 3, [0] * 3, 1 / T
        ).required[0]
        theta = np.linspace(1e-3, np.pi, 20001)  # w T
        z_inv = np.exp(-1j * theta)
        H = (K1 + K) + B * (1 - z_inv) / T
        criterion = T / 2 * np.real((1 - z_inv) * H) / (1 - np.cos(theta))
        assert np.isclose(required, criterion.max(), rtol=1e-6)  # grid: w T >= 1e-3
    K, B = 3000.0, 0.5
    required = conditions.sampled_coupling_passivity(
        [B] * 3, [K / 2] * 3, [K / 2] * 3, [0] * 3, 1e3
    ).required[0]
    for backward in (True, False):
        assert _sampled_coupling_energy_growth(1.05 * required, K, B, backward=backward) == 0


def test_potential_is_C3_at_r_out_and_unbounded_at_r_in():
    from quadstep.symbolic import potential

    pot = potential.derive_potential()
    f = pot.phi_d
    for order in range(4):  # phi and its first three derivatives vanish at r_out: C^3
        assert sp.simplify(sp.diff(f, pot.d, order).subs(pot.d, pot.r_out)) == 0
    assert sp.simplify(sp.diff(f, pot.d, 4).subs(pot.d, pot.r_out)) != 0  # not C^4
    assert sp.limit(f.subs({pot.r_in: 1, pot.r_out: 2, pot.gain: 1}), pot.d, 1, "+") == sp.oo


def test_potential_radial_form_equals_componentwise_chain_rule():
    """grad, H and dH/dt in radial form (what the C uses) equal the component-wise chain rule,
    in exact rational arithmetic at points where d = ||p - p_o|| is rational (Pythagorean
    quadruples), over random rational radii, gains and directions."""
    pot = potential.derive_potential()
    rng = np.random.default_rng(41)
    quadruples = [
        (1, 2, 2, 3),
        (2, 3, 6, 7),
        (1, 4, 8, 9),
        (4, 4, 7, 9),
        (2, 6, 9, 11),
        (6, 6, 7, 11),
    ]

    def rational(lo: float, hi: float) -> sp.Rational:
        return sp.Rational(int(rng.integers(int(lo * 64), int(hi * 64))), 64)

    def radial(m: sp.Matrix) -> sp.Matrix:  # the radial form is in sigma: bind it
        return m.subs(pot.sigma, pot.sigma_value)

    args = (pot.d, pot.r_in, pot.r_out, pot.gain, *pot.p, *pot.p_o, *pot.pdot)
    differences = sp.lambdify(  # exact: sympy Rationals in, sympy arithmetic throughout
        args,
        [
            list(radial(pot.grad_radial_formula) - pot.grad_formula),
            list(radial(pot.hess_radial_formula) - pot.hess_formula),
            list(radial(pot.hess_dot_radial_formula) - pot.hess_dot_formula),
        ],
        modules="sympy",
    )
    checked = 0
    for x, y, z, dist in quadruples:
        for _ in range(3):
            scale = sp.Rational(int(rng.integers(1, 9)), 8)
            signs = rng.choice([-1, 1], 3)
            r = [scale * int(signs[0]) * x, scale * int(signs[1]) * y, scale * int(signs[2]) * z]
            d = scale * dist
            p_o = [rational(-2.0, 2.0) for _ in range(3)]
            values = (
                d,
                d * rational(0.2, 0.9),  # r_in < d
                d + rational(0.1, 2.0),  # r_out > d
                rational(0.1, 3.0),
                *[p_o[i] + r[i] for i in range(3)],
                *p_o,
                *[rational(-2.0, 2.0) for _ in range(3)],
            )
            for block in differences(*values):
                assert all(e == 0 for e in block), (r, values)
            checked += 1
    assert checked == 18


def test_potential_radial_fields_regions_and_rate_product():
    """The piecewise radial outputs (gradient, Hessian, Hessian rate, rate_radial) are 0 where
    the obstacle is inactive, NaN inside r_in, and equal the component-wise derivation in
    between; (dH/dt) pdot from rate_radial equals hess_dot_radial times pdot."""
    pot = potential.derive_potential()
    args = (pot.d, pot.r_in, pot.r_out, pot.gain, *pot.p, *pot.p_o, *pot.pdot)

    def numeric(m: sp.Matrix):
        return sp.lambdify(args, list(m.subs(pot.sigma, pot.sigma_value)), "numpy")

    radial = numeric(
        sp.Matrix([*pot.grad_radial, *pot.hess_radial, *pot.hess_dot_radial, *pot.rate_radial])
    )
    componentwise = numeric(
        sp.Matrix([*pot.grad_formula, *pot.hess_formula, *pot.hess_dot_formula])
    )
    product = numeric(potential.hess_dot_pdot_from_radial(pot.rate_radial, pot.pdot))
    rng = np.random.default_rng(43)
    seen = {"inactive": 0, "inside": 0, "between": 0}
    for _ in range(300):
        p_o = rng.normal(size=3)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        r_in = rng.uniform(0.2, 0.6)
        r_out = r_in + rng.uniform(0.3, 1.5)
        gain = rng.uniform(0.1, 2.0) if rng.random() < 0.9 else -rng.random()
        d = rng.uniform(0.5 * r_in, 1.5 * r_out)
        p = p_o + d * direction
        v = rng.normal(size=3)
        values = (d, r_in, r_out, gain, *p, *p_o, *v)
        got = np.array(radial(*values), dtype=float)
        if gain <= 0 or d >= r_out:
            assert np.all(got == 0.0)
            seen["inactive"] += 1
        elif d <= r_in:
            assert np.all(np.isnan(got))
            seen["inside"] += 1
        else:
            want = np.array(componentwise(*values), dtype=float)
            assert np.allclose(got[:21], want, rtol=1e-9, atol=1e-12)
            hess_dot = got[12:21].reshape(3, 3)
            assert np.allclose(np.array(product(*values), dtype=float), hess_dot @ v, rtol=1e-9)
            seen["between"] += 1
    assert min(seen.values()) > 10


def test_public_condition_functions_name_a_bad_argument():
    """Direct calls (not through config.parse) get a ValueError naming the argument and its
    bound, not a solver's or a division's error."""
    from quadstep.symbolic import teleop_lyapunov, tracking_lyapunov

    obstacle = [((3.0, 0.0, -1.0), 0.5, 1.5, 1.0)]
    with pytest.raises(ValueError, match=r"M_bar = 0\.0: the level of Prop\. 1 must be positive"):
        conditions.prop1_evaluation(obstacle, 10.0, 4.0, 3.0, 0.12, 0.0)
    with pytest.raises(ValueError, match=r"obstacle 0: r_in = 1.5, r_out = 0.5"):
        conditions.prop1_evaluation([((0, 0, 0), 1.5, 0.5, 1.0)], 10.0, 4.0, 3.0, 0.12, 2.0)
    with pytest.raises(ValueError, match=r"q_max = -0.12 is a bound on \|\|q\(k\)\|\|"):
        teleop_lyapunov.prop1_gradient_bound(10.0, 4.0, 3.0, -0.12)
    with pytest.raises(ValueError, match=r"rate_hz = 0: the haptic rate must be positive"):
        conditions.sampled_coupling_passivity([1] * 3, [10] * 3, [30] * 3, [1.2] * 3, 0)
    with pytest.raises(ValueError, match=r"K1\[0\] = -1000000\.0 must be finite and >= 0"):
        conditions.sampled_coupling_passivity([1] * 3, [-1e6] * 3, [30] * 3, [0] * 3, 1000)
    with pytest.raises(ValueError, match=r"D\[2\] = nan must be finite and >= 0"):
        conditions.sampled_coupling_passivity([1] * 3, [10] * 3, [30] * 3, [1, 1, math.nan], 1e3)
    with pytest.raises(ValueError, match=r"obstacle 0: gain = nan must be finite and >= 0"):
        conditions.prop1_evaluation([((0, 0, 0), 0.5, 1.5, math.nan)], 10.0, 4.0, 3.0, 0.12, 2.0)
    with pytest.raises(ValueError, match=r"gamma = 0\.0 is not positive and finite"):
        tracking_lyapunov.guaranteed_rate(0.5, 2.0, 2.0, 0.0, 6.0, 2.0)


def test_filter_energy_bound_is_the_largest_filter_part_on_the_ball():
    """F_r of Prop. 1 (errata E18) against V_p itself: the largest filter part of the derived
    V_p on a circle of radius r (one axis; the other axes only share the same ball) found by
    dense sampling, not by the eigenvalues of its matrix."""
    from quadstep.symbolic import teleop_lyapunov

    t = teleop_lyapunov.cached()
    eta, bp, epsbar, r = 10.0, 4.0, 3.0, 0.37  # examples/hummingbird.toml
    vp = sp.lambdify(
        (t.qbar, t.qbar_dot),
        t.Vp.subs({t.eta: eta, t.bp: bp, t.kp: bp * bp, t.epsbar: epsbar, t.g: 0}),
        "numpy",
    )
    angle = np.linspace(0.0, 2.0 * np.pi, 200_001)
    sampled = np.max(vp(r * np.cos(angle), r * np.sin(angle)))
    bound = teleop_lyapunov.filter_energy_bound(eta, bp, epsbar, r)
    assert sampled <= bound * (1 + 1e-12)
    assert sampled >= bound * (1 - 1e-9)  # the bound is attained: not a loose bound
    with pytest.raises(ValueError, match=r"epsbar = nan is not finite"):
        teleop_lyapunov.filter_energy_bound(eta, bp, math.nan, r)
