"""Each test here demonstrates one entry of docs/errata.md.

Every test shows the *printed* form violating an independent property -- a finite difference
along a simulated trajectory, or a numeric counterexample -- and the derived form satisfying
it.  The simulations integrate the paper's own ODEs with scipy, independently of the code
path that produced the derived expression.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from quadstep.symbolic import (
    backstepping,
    conditions,
    haptics,
    potential,
    teleop_lyapunov,
    tracking_lyapunov,
)
from scipy.integrate import solve_ivp

RTOL = dict(rtol=1e-11, atol=1e-12)


def _central_difference(f, t: float, h: float = 1e-4) -> np.ndarray:
    return (f(t + h) - f(t - h)) / (2 * h)


# --- E1: (10) derivative orders ------------------------------------------------------------


def _reference(t: float) -> list[np.ndarray]:
    """Smooth reference: a tilted circle, with its first three derivatives."""
    w = 1.3
    c, s = np.cos(w * t), np.sin(w * t)
    return [
        np.array([c, s, 0.3 * s]),
        w * np.array([-s, c, 0.3 * c]),
        w**2 * np.array([-c, -s, -0.3 * s]),
        w**3 * np.array([s, -c, -0.3 * c]),
    ]


def test_E1_printed_eq10_is_not_the_time_derivative_of_v():
    law = backstepping.build_tracking_law()
    u = law.uav
    m, g, b, k = 0.7, 9.81, 2.1, 3.4
    consts = {u.m: m, u.g: g, law.b: b, law.k: k}
    args = (*u.x, *u.xdot, *u.R, u.lam, *law.xd, *law.xd_dot, *law.xd_ddot, *law.xd_dddot)
    v_f = sp.lambdify(args, law.v.subs(consts), "numpy")
    vdot_f = sp.lambdify(args, law.vdot.subs(consts), "numpy")
    printed_f = sp.lambdify(args, backstepping.printed_vdot(law).subs(consts), "numpy")

    # Fly the model (1)-(2) open loop with smooth, arbitrary inputs: v_dot along (1) must
    # hold for any lambda(t), w(t).
    def lam_of(t):
        return m * g + 0.8 * np.sin(2 * t)

    def rhs(t, s):
        R = s[6:15].reshape(3, 3)
        w = np.array([0.3 * np.cos(t), -0.2 * np.sin(1.7 * t), 0.1])
        S = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        acc = (-lam_of(t) * R[:, 2] + m * g * np.array([0, 0, 1.0])) / m
        return np.concatenate([s[3:6], acc, (R @ S).ravel()])

    s0 = np.concatenate([[0.1, -0.2, 0.3], [0.5, 0.0, -0.1], np.eye(3).ravel()])
    sol = solve_ivp(rhs, (0, 2), s0, dense_output=True, method="DOP853", **RTOL)

    def full_args(t):
        s = sol.sol(t)
        return (*s[0:6], *s[6:15], lam_of(t), *np.concatenate(_reference(t)))

    for t in (0.5, 1.0, 1.5):
        fd = _central_difference(lambda tt: np.ravel(v_f(*full_args(tt))), t)
        derived = np.ravel(vdot_f(*full_args(t)))
        printed = np.ravel(printed_f(*full_args(t)))
        assert np.max(np.abs(fd - derived)) < 1e-6
        assert np.max(np.abs(fd - printed)) > 0.1
    # E2: the derived v_dot needs x_d's third derivative and nothing beyond the law's inputs
    assert all(law.vdot.has(s) for s in law.xd_dddot)
    assert law.vdot.free_symbols <= set(args) | {u.m, u.g, law.b, law.k}


# --- E17: the underbrace of (3) -------------------------------------------------------------


def test_E17_v_of_3_excludes_v_e():
    """Printed, the underbrace ``=: v`` of (3) covers ``+ v_e``: then ``v = lam R e3`` and
    ``v_e = lam R e3 - v = 0`` identically, so (7) would demand ``gamma (e_dot + eps e) = 0``.
    Along a closed-loop flight of (1)-(2) under the derived law, ``gamma (e_dot + eps e)`` is
    far from zero, while the derived ``v_e = lam R e3 - v`` (``v`` without ``v_e``) obeys (7)
    to finite-difference accuracy."""
    law = backstepping.build_tracking_law()
    u = law.uav
    m, g, b, k, gamma, alpha, eps = 0.5, 9.81, 2.0, 2.0, 10.0, 6.0, 2.0
    consts = {u.m: m, u.g: g, law.b: b, law.k: k, law.gamma: gamma, law.alpha: alpha}
    consts |= {law.eps: eps, law.w3: 0.0}
    args = (*u.x, *u.xdot, *u.R, u.lam, *law.xd, *law.xd_dot, *law.xd_ddot, *law.xd_dddot)
    f = {
        name: sp.lambdify(args, sp.Matrix(expr).subs(consts), "numpy")
        for name, expr in (
            ("v_e", law.v_e),
            ("w", law.w),
            ("lamdot", [law.lamdot]),
            ("coupling", gamma * (law.edot + eps * law.e)),
        )
    }

    def call(name, s, t):
        return np.ravel(f[name](*s[0:15], s[15], *np.concatenate(_reference(t)))).astype(float)

    def rhs(t, s):
        R = s[6:15].reshape(3, 3)
        w = call("w", s, t)
        S = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        acc = (-s[15] * R[:, 2] + m * g * np.array([0, 0, 1.0])) / m
        return np.concatenate([s[3:6], acc, (R @ S).ravel(), call("lamdot", s, t)])

    # Off the reference and with lam != m g: v_e(0) != 0.
    s0 = np.concatenate([[1.3, -0.2, 0.4], [0.2, 0.9, -0.1], np.eye(3).ravel(), [0.8 * m * g]])
    sol = solve_ivp(rhs, (0, 2), s0, dense_output=True, method="DOP853", **RTOL)
    assert sol.success
    for t in (0.1, 0.3, 0.6):  # while the errors are large (they decay as Theorem 1 says)
        fd = _central_difference(lambda tt: call("v_e", sol.sol(tt), tt), t)
        v_e, coupling = call("v_e", sol.sol(t), t), call("coupling", sol.sol(t), t)
        assert np.max(np.abs(fd - (coupling - alpha * v_e))) < 1e-6  # (7), derived v
        assert np.max(np.abs(coupling)) > 0.1  # the printed reading's (7) fails


# --- E3: which of P > 0 and Q > 0 implies which -------------------------------------------


def _V1_rate_at_start(m: float, b: float, k: float, eps: float) -> float:
    """dV1/dt at t = 0 by finite differences along (4) with v_e = 0 from (e_dot, e) = (1, 0)."""

    def V1(z):
        edot, e = z
        return 0.5 * m * edot**2 + m * eps * e * edot + 0.5 * (k + eps * b) * e**2

    sol = solve_ivp(
        lambda t, z: [(-b * z[0] - k * z[1]) / m, z[0]],
        (0, 1e-3),
        [1.0, 0.0],
        dense_output=True,
        **RTOL,
    )
    return _central_difference(lambda t: V1(sol.sol(t)), 1e-4, 1e-5)


def test_E3_P_positive_does_not_imply_Q_positive_and_V1_can_grow():
    m, b, k, eps = 1.0, 1.0, 100.0, 2.0
    P = np.array([[m, eps * m], [eps * m, k + eps * b]])
    Q = np.array([[b - eps * m, 0], [0, eps * k]])
    assert np.linalg.eigvalsh(P).min() > 0  # P > 0 holds ...
    assert np.linalg.eigvalsh(Q).min() < 0  # ... but Q > 0 does not.

    assert _V1_rate_at_start(m, b, k, eps) > 0


def test_E3_condition_6_implies_P_positive():
    proof = conditions.implication_proofs()["(6) => P > 0"]
    assert proof.is_positive


# --- E4: V2_dot -------------------------------------------------------------------------------


def test_E4_printed_V2_dot_disagrees_with_finite_differences():
    m, b, k, gamma, alpha, eps = 0.5, 2.0, 2.0, 10.0, 6.0, 3.5  # eps != b/(2m)
    A = np.array([[0, 1, 0], [-k / m, -b / m, -1 / m], [gamma * eps, gamma, -alpha]])

    def V2(z):
        e, edot, ve = z
        return (
            0.5 * m * edot**2
            + m * eps * e * edot
            + 0.5 * (k + eps * b) * e**2
            + ve**2 / (2 * gamma)
        )

    z0 = np.array([0.2, 1.0, -0.3])
    sol = solve_ivp(lambda t, z: A @ z, (0, 0.2), z0, dense_output=True, **RTOL)
    t = 0.1
    e, edot, ve = sol.sol(t)
    fd = _central_difference(lambda tt: V2(sol.sol(tt)), t, 1e-5)
    derived = -(b - m * eps) * edot**2 - eps * k * e**2 - alpha / gamma * ve**2
    printed = -b / 2 * edot**2 - eps * k * e**2 - alpha / gamma * ve**2
    assert abs(fd - derived) < 1e-7
    assert abs(fd - printed) > 0.1


# --- E5: "eps is chosen according to (16)" ----------------------------------------------------


def test_E5_eps_from_16_can_violate_6_and_make_V1_grow():
    # (16)'s interval with the teleoperation parameters of examples/hummingbird.toml (eta,
    # b'), eta^2/(2k') < value < b', is (3.125, 4); with the example's damping halved to
    # b = 1 (on purpose: with b = 2, b/m = 4 and (6)'s interval contains (16)'s), eps = 3.9
    # is in (16)'s interval but breaks (6), eps < b/m = 2.
    eta, bp, m, b, k = 10.0, 4.0, 0.5, 1.0, 2.0
    eps = 3.9
    assert eta**2 / (2 * bp**2) < eps < bp
    assert not eps < b / m

    assert _V1_rate_at_start(m, b, k, eps) > 0


# --- E6, E7, E11: V_p, Q_bar and u -----------------------------------------------------------


def _simulate_vp_filter(eta, bp, kp, q, grad_fn, hess_fn, p0, qbar0, qbar_dot0, T=0.05):
    """(11)-(12) integrated for one axis-free 3-D state with potential grad/Hessian."""

    def rhs(t, s):
        p, qbar, qbar_dot = s[0:3], s[3:6], s[6:9]
        pdot = eta * qbar - grad_fn(p)
        return np.concatenate([pdot, qbar_dot, kp * q - 2 * bp * qbar_dot - kp * qbar])

    return solve_ivp(
        rhs,
        (0, T),
        np.concatenate([p0, qbar0, qbar_dot0]),
        dense_output=True,
        method="DOP853",
        **RTOL,
    )


def _obstacle_fns():
    pot = potential.derive_potential()
    centre, r_in, r_out, gain = np.array([1.0, 0.0, 0.0]), 0.5, 1.5, 0.8
    vals = {
        **dict(zip(pot.p_o, centre, strict=True)),
        pot.r_in: r_in,
        pot.r_out: r_out,
        pot.gain: gain,
    }
    args = (*pot.p, pot.d)
    phi = sp.lambdify(args, pot.phi_d.subs(vals), "numpy")
    grad = sp.lambdify(args, list(pot.grad_formula.subs(vals)), "numpy")

    def with_d(f):
        return lambda p: np.asarray(f(*p, np.linalg.norm(p - centre)), dtype=float)

    return with_d(phi), with_d(grad)


def _vp_values(eta, bp, kp, epsbar, c, q, phi_fn, grad_fn, sol, t):
    s = sol.sol(t)
    p, qbar, qbar_dot = s[0:3], s[3:6], s[6:9]
    g = grad_fn(p)
    V = phi_fn(p) + 0.5 * qbar_dot @ qbar_dot + epsbar * qbar_dot @ qbar + 0.5 * c * qbar @ qbar
    return V, g, qbar, qbar_dot


def test_E6_printed_Vp_leaves_a_cross_term_with_filter_12():
    eta, bp, epsbar = 1.5, 2.0, 1.0
    kp = bp**2
    q = np.array([0.3, -0.2, 0.1])
    phi_fn, grad_fn = _obstacle_fns()
    sol = _simulate_vp_filter(
        eta,
        bp,
        kp,
        q,
        grad_fn,
        None,
        np.array([0.2, 0.3, 0.1]),
        np.array([0.5, 0.1, -0.2]),
        np.array([-0.3, 0.4, 0.2]),
    )
    t = 0.02
    tel = teleop_lyapunov.derive_teleop_lyapunov()
    c_derived = float(tel.c_derived.subs({tel.kp: kp, tel.bp: bp, tel.epsbar: epsbar}))
    for c, should_match in ((c_derived, True), (kp + epsbar * bp, False)):
        fd = _central_difference(
            lambda tt, c=c: _vp_values(eta, bp, kp, epsbar, c, q, phi_fn, grad_fn, sol, tt)[0],
            t,
            1e-5,
        )
        _, g, qbar, qbar_dot = _vp_values(eta, bp, kp, epsbar, c, q, phi_fn, grad_fn, sol, t)
        xi = np.stack([g, qbar, qbar_dot])  # rows: grad, qbar, qbar_dot
        Qbar = np.array([[1, -eta / 2, 0], [-eta / 2, epsbar * kp, 0], [0, 0, 2 * bp - epsbar]])
        form = -np.einsum("ia,ij,ja->", xi, Qbar, xi) + kp * q @ (epsbar * qbar + qbar_dot)
        if should_match:
            assert abs(fd - form) < 1e-6
        else:
            assert abs(fd - form) > 1e-2


def test_E7_printed_Qbar_does_not_match_dVp_dt():
    eta, bp, epsbar = 1.5, 2.0, 1.0
    kp = bp**2
    q = np.zeros(3)
    phi_fn, grad_fn = _obstacle_fns()
    sol = _simulate_vp_filter(
        eta,
        bp,
        kp,
        q,
        grad_fn,
        None,
        np.array([0.2, 0.3, 0.1]),
        np.array([0.5, 0.1, -0.2]),
        np.array([-0.3, 0.4, 0.2]),
    )
    t = 0.02
    c = kp + 2 * epsbar * bp
    fd = _central_difference(
        lambda tt: _vp_values(eta, bp, kp, epsbar, c, q, phi_fn, grad_fn, sol, tt)[0], t, 1e-5
    )
    _, g, qbar, qbar_dot = _vp_values(eta, bp, kp, epsbar, c, q, phi_fn, grad_fn, sol, t)
    xi = np.stack([g, qbar, qbar_dot])
    printed = np.array([[1, -eta / 2, 0], [-eta / 2, epsbar * kp**2, 0], [0, 0, bp - epsbar]])
    derived = np.array([[1, -eta / 2, 0], [-eta / 2, epsbar * kp, 0], [0, 0, 2 * bp - epsbar]])
    assert abs(fd + np.einsum("ia,ij,ja->", xi, derived, xi)) < 1e-6
    assert abs(fd + np.einsum("ia,ij,ja->", xi, printed, xi)) > 1e-2


def test_E7_printed_Qbar_positive_yet_Vp_increases():
    # k' = 4, eta = 4: the printed Q_bar (eps_bar k'^2 > eta^2/4) is positive definite for
    # eps_bar = 0.5, the derived one (eps_bar k' > eta^2/4) is not.
    eta, bp, epsbar = 4.0, 2.0, 0.5
    kp = bp**2
    printed = np.array([[1, -eta / 2, 0], [-eta / 2, epsbar * kp**2, 0], [0, 0, bp - epsbar]])
    assert np.linalg.eigvalsh(printed).min() > 0
    # A state in the negative cone of the derived (grad, qbar) block: g = (eta/2) qbar.
    centre = np.array([1.0, 0.0, 0.0])
    phi_fn, grad_fn = _obstacle_fns()
    p0 = np.array([1.0, 0.0, 0.0]) + np.array([-0.9, 0.0, 0.0])
    g0 = grad_fn(p0)
    qbar0 = g0 / (eta / 2)
    sol = _simulate_vp_filter(
        eta, bp, kp, np.zeros(3), grad_fn, None, p0, qbar0, np.zeros(3), T=1e-3
    )
    c = kp + 2 * epsbar * bp
    fd = _central_difference(
        lambda tt: _vp_values(eta, bp, kp, epsbar, c, np.zeros(3), phi_fn, grad_fn, sol, tt)[0],
        2e-4,
        1e-5,
    )
    assert np.linalg.norm(g0) > 0 and np.linalg.norm(centre - p0) < 1.5
    assert fd > 0  # V_p grows although the printed (15) with printed Q_bar says it decays


def test_E11_sign_of_u():
    eta, bp, epsbar = 1.5, 2.0, 1.0
    kp = bp**2
    q = np.array([0.4, -0.3, 0.2])
    far = (lambda p: 0.0, lambda p: np.zeros(3))  # no obstacle: grad phi = 0
    sol = _simulate_vp_filter(
        eta,
        bp,
        kp,
        q,
        far[1],
        None,
        np.zeros(3),
        np.array([0.1, 0.2, 0.0]),
        np.array([0.0, -0.1, 0.3]),
    )
    t, c = 0.02, kp + 2 * epsbar * bp
    fd = _central_difference(
        lambda tt: _vp_values(eta, bp, kp, epsbar, c, q, far[0], far[1], sol, tt)[0], t, 1e-5
    )
    _, g, qbar, qbar_dot = _vp_values(eta, bp, kp, epsbar, c, q, far[0], far[1], sol, t)
    quad = epsbar * kp * qbar @ qbar + (2 * bp - epsbar) * qbar_dot @ qbar_dot
    lin = kp * q @ (epsbar * qbar + qbar_dot)  # u^T xi with the printed u
    assert abs(fd - (-quad + lin)) < 1e-7  # dV/dt = -xi'Q xi - u'xi needs u = -k' q [0; e; 1]
    assert abs(fd - (-quad - lin)) > 1e-2
    # ... and the u quadstep derives (per axis, xi = (g, qbar, qbar_dot) with g = 0 here) is
    # that one: its linear term -u'xi matches the finite difference, the printed sign's not.
    tel = teleop_lyapunov.cached()
    u_axis = sp.lambdify((tel.q, tel.kp, tel.epsbar), list(tel.u), "math")
    code_lin = sum(
        -np.dot(u_axis(q[i], kp, epsbar), (g[i], qbar[i], qbar_dot[i])) for i in range(3)
    )
    assert abs(fd - (-quad + code_lin)) < 1e-7, tel.u


# --- E8, E9, E10: the conditions on eps_bar ---------------------------------------------------


def test_E8_printed_16_rejects_gains_whose_Vp_decreases():
    eta, bp, epsbar = 10.0, 4.0, 3.0  # examples/hummingbird.toml
    kp = bp**2
    assert not eta**2 / (2 * kp) < epsbar  # printed (16) says no ...
    rng = np.random.default_rng(3)
    phi_fn, grad_fn = _obstacle_fns()
    c = kp + 2 * epsbar * bp
    for _ in range(20):  # ... yet V_p decreases along every sampled trajectory with q = 0.
        p0 = np.array([1.0, 0, 0]) + rng.uniform(0.55, 1.6) * _unit(rng)
        sol = _simulate_vp_filter(
            eta,
            bp,
            kp,
            np.zeros(3),
            grad_fn,
            None,
            p0,
            rng.normal(size=3),
            rng.normal(size=3),
            T=1e-3,
        )
        fd = _central_difference(
            lambda tt, sol=sol: _vp_values(
                eta, bp, kp, epsbar, c, np.zeros(3), phi_fn, grad_fn, sol, tt
            )[0],
            5e-4,
            1e-5,
        )
        assert fd < 0


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def test_E9_printed_Vp_condition_rejects_a_positive_definite_Vp():
    bp, epsbar = 4.0, 8.0
    kp = bp**2
    assert not epsbar**2 - bp * epsbar - kp < 0  # printed condition fails
    rng = np.random.default_rng(4)
    c = kp + 2 * epsbar * bp
    samples = rng.normal(size=(10000, 2))
    values = (
        0.5 * samples[:, 1] ** 2
        + epsbar * samples[:, 0] * samples[:, 1]
        + 0.5 * c * samples[:, 0] ** 2
    )
    assert values.min() > 0  # the derived V_p (filter part) is positive on every sample


def test_E10_the_quadratic_condition_is_the_implied_one():
    assert conditions.implication_proofs()["eps_bar < 2b' => V_p > 0"].is_positive
    # The second printed condition (eps_bar < b') is *not* implied by the other two:
    bp, epsbar, eta = 1.0, 1.2, 0.1
    kp = bp**2
    assert epsbar**2 - bp * epsbar - kp < 0 and epsbar * kp > eta**2 / 2
    assert not epsbar < bp


# --- E12: the potential's limit ---------------------------------------------------------------


def test_E12_potential_vanishing_at_the_obstacle_lets_the_vp_in():
    # A potential that "converges to zero as ||p - p_o|| -> 0", as printed, e.g.
    # phi = G d^2 exp(-d^2): the VP commanded straight at the obstacle reaches its centre.
    G, eta = 1.0, 1.0
    q = np.array([1.0, 0.0, 0.0])

    def grad_printed(p):
        d2 = p @ p
        return G * 2 * p * np.exp(-d2) * (1 - d2)

    sol = solve_ivp(lambda t, p: eta * q - grad_printed(p), (0, 10), [-3.0, 0.0, 0.0], **RTOL)
    assert np.min(np.abs(sol.y[0])) < 0.05  # passes through p_o
    # The project's potential keeps it out of r_in.
    _, grad_fn = _obstacle_fns()
    sol = solve_ivp(
        lambda t, p: 0.2 * q - grad_fn(p) if np.linalg.norm(p - [1, 0, 0]) > 0.5 else np.zeros(3),
        (0, 20),
        [-1.0, 0.0, 0.0],
        **RTOL,
    )
    assert np.min(np.linalg.norm(sol.y.T - [1, 0, 0], axis=1)) > 0.5


# --- E14: Theorem 2.2 -------------------------------------------------------------------------


@pytest.mark.parametrize("wall", [False, True])
def test_E14_steady_state_human_force(wall):
    """Symbolically, and by integrating the teleoperation loop: a constant human force f on
    the device (M q_ddot + D q_dot = tau + f), the coupling (19) with ybar = y, the filter
    (12), the VP (11) and a UAV on the VP (x_dot = p_dot), y of (18).  At rest f equals
    (K1/eta)(x_dot + grad phi): (a) free space, grad = 0 and the VP cruises; (b) the VP held
    by a wall (a quadratic potential beyond x = 0.3 m), x_dot = 0 and grad != 0."""
    force, residual = haptics.steady_state_force()
    assert residual == sp.zeros(3, 1)
    M, D, B, K1, K, eta, bp = 0.05, 0.2, 1.0, 10.0, 30.0, 10.0, 4.0
    f = np.array([0.3, -0.2, 0.1])
    stiffness = 50.0 if wall else 0.0

    def grad(p):
        return stiffness * np.maximum(p - 0.3, 0.0) * np.array([1.0, 0.0, 0.0])

    def rhs(t, s):
        q, qd, qb, qbd, p = s[0:3], s[3:6], s[6:9], s[9:12], s[12:15]
        xdot = eta * qb - grad(p)  # (11), the UAV on the VP
        y = (xdot + grad(p)) / eta  # (18)
        tau = -B * qd - K1 * q - K * (q - y)  # (19), ybar = y
        qbdd = bp**2 * (q - qb) - 2 * bp * qbd  # (12), k' = b'^2
        return np.concatenate([qd, (tau + f - D * qd) / M, qbd, qbdd, xdot])

    sol = solve_ivp(rhs, (0, 40), np.zeros(15), method="LSODA", rtol=1e-10, atol=1e-12)
    s = sol.y[:, -1]
    p, qb = s[12:15], s[6:9]
    xdot, g = eta * qb - grad(p), grad(p)
    assert np.allclose(f, K1 / eta * (xdot + g), atol=1e-6)
    if wall:
        assert abs(xdot[0]) < 1e-6 and g[0] > 0.1  # (b)
    else:
        assert np.allclose(g, 0.0) and np.linalg.norm(xdot) > 0.1  # (a)


@pytest.mark.parametrize("name", ["P", "Q"])
def test_tracking_matrices_as_printed(name):
    """(5)'s P and Q are printed correctly (recorded in errata as verified)."""
    ly = tracking_lyapunov.derive_tracking_lyapunov()
    m, b, k, eps = ly.m, ly.b, ly.k, ly.eps
    printed = {
        "P": sp.Matrix([[m, eps * m], [eps * m, k + eps * b]]),
        "Q": sp.Matrix([[b - eps * m, 0], [0, eps * k]]),
    }[name]
    assert sp.simplify(getattr(ly, name) - printed) == sp.zeros(2, 2)
    assert sp.simplify(ly.V1_dot - ly.V1_dot_printed) == 0


def test_E18_prop1_needs_the_initial_filter_energy():
    """Printed, Prop. 1 concludes ``phi_o <= M_bar`` for all t from (17) alone.  With the
    command ``q = 0`` (``q_max = 0``: the bound of (17) is 0, so (17) holds for every
    ``M_bar``) the VP starts outside the obstacle's influence (``phi_o = 0 <= M_bar``), but
    with the filter moving towards it (``qbar_dot(0) != 0``).  Along (11)+(12), integrated
    with scipy on paper_numpy's potential, ``phi_o`` exceeds ``M_bar``.  The derived level
    holds: ``phi_o <= V_p <= max(V_p(0), M_bar + F_r)`` (``F_r = 0`` here) and V_p never
    increases."""
    from quadstep import paper_numpy as pn

    eta, bp, epsbar, M_bar = 10.0, 4.0, 3.0, 0.01
    obstacle = ((3.0, 0.0, -1.0), 0.5, 1.5, 1.0)
    res = conditions.prop1_evaluation([obstacle], eta, bp, epsbar, 0.0, M_bar)
    assert res.bound == 0.0 and res.margin >= 0.0  # (17) holds
    assert res.level_bound == M_bar  # F_r = 0: no filter energy can be held where V_p grows
    cols = np.array([[*obstacle[0], *obstacle[1:]]]).T
    kp = bp * bp

    def rhs(t, s):
        p, qb, qbd = s[0:3], s[3:6], s[6:9]
        _, grad, _ = pn.potential(p, cols)
        return np.concatenate([eta * qb - grad, qbd, -kp * qb - 2.0 * bp * qbd])  # q = 0

    s0 = np.array([1.4, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0])  # d = 1.6 > r_out
    sol = solve_ivp(rhs, (0.0, 3.0), s0, dense_output=True, method="DOP853", **RTOL)
    assert sol.success
    t = teleop_lyapunov.cached()
    block = np.array(t.Vp_block.subs({t.eta: eta, t.bp: bp, t.kp: kp, t.epsbar: epsbar}), float)
    ts = np.linspace(0.0, 3.0, 3001)
    phi = np.array([pn.potential(sol.sol(x)[0:3], cols)[0] for x in ts])
    filt = []
    for x in ts:
        s = sol.sol(x)
        z = np.stack([s[3:6], s[6:9]])  # (qbar, qbar_dot) per axis
        filt.append(0.5 * np.einsum("ia,ij,ja->", z, block, z))
    Vp = phi + np.array(filt)
    assert phi[0] == 0.0 and phi.max() > 2.0 * M_bar  # the printed conclusion fails
    assert phi.max() <= max(Vp[0], res.level_bound)  # the derived one holds
    assert np.all(np.diff(Vp) <= 1e-9 * Vp[0])  # and V_p does not increase (u = 0)


def test_E18_level_quoted_for_the_example_is_the_computed_one():
    """docs/errata.md E18 and the README quote check-gains' corrected level for
    examples/hummingbird.toml."""
    import re
    from pathlib import Path

    from quadstep import config as qconfig

    repo = Path(__file__).resolve().parent.parent
    cfg = qconfig.load(repo / "examples" / "hummingbird.toml")
    obstacles = [(o.position, o.r_in, o.r_out, o.gain) for o in cfg.obstacles]
    res = conditions.prop1_evaluation(obstacles, cfg.eta, cfg.bp, cfg.epsbar, cfg.q_max, cfg.M_bar)
    for doc in ("docs/errata.md", "README.md"):
        text = (repo / doc).read_text()
        quoted = re.search(r"\(([\d.]+) m²/s for the\s+example", text)
        assert quoted and float(quoted.group(1)) == round(res.level_bound, 1), doc
