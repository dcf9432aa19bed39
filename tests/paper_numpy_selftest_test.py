"""Self-test of the numpy reference ``quadstep/paper_numpy.py`` against independent facts.

The reference is the second oracle for the generated C, so it is itself checked here
without any SymPy or ``quadstep`` code: finite differences of the potential chain,
``solve_ivp`` integrations of the filter (12), the virtual point (11)-(14) and the closed
loop (1)-(2) under the backstepping law (8)-(9), the Lyapunov identity behind (5)-(7), and
the KKT conditions of the PSPM projection.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from quadstep import paper_numpy as pn

# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------


def d5(f, t0, h):
    """Five-point central difference ``f'(t0)`` (error O(h^4))."""
    return (f(t0 - 2 * h) - 8 * f(t0 - h) + 8 * f(t0 + h) - f(t0 + 2 * h)) / (12 * h)


def grad_fd(f, p, h):
    """Five-point central-difference gradient/Jacobian of ``f`` at ``p`` (last axis = i)."""
    cols = []
    for i in range(3):
        ei = np.zeros(3)
        ei[i] = 1.0
        cols.append(d5(lambda s, ei=ei: np.asarray(f(p + s * ei)), 0.0, h))
    return np.stack(cols, axis=-1)


def shell_obstacles():
    """Two overlapping obstacles whose shells both contain the test points used below."""
    return np.array(
        [
            [0.0, 0.3],
            [0.0, -0.2],
            [0.0, 0.1],
            [0.4, 0.2],
            [2.0, 2.5],
            [1.3, 0.7],
        ]
    )


def rel(a, b):
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


# ---------------------------------------------------------------------------------------
# obstacle potential
# ---------------------------------------------------------------------------------------


def test_radial_profile_factored_forms_match_partial_fractions():
    # f(s) = s^4/(1-s) = 1/(1-s) - 1 - s - s^2 - s^3, differentiated term by term.
    r_in, r_out, G = 0.5, 2.0, 1.7
    D = r_out - r_in
    for d in np.linspace(0.6, 1.9, 27):
        s = (r_out - d) / D
        om = 1.0 - s
        f0 = 1 / om - 1 - s - s**2 - s**3
        f1 = 1 / om**2 - 1 - 2 * s - 3 * s**2
        f2 = 2 / om**3 - 2 - 6 * s
        f3 = 6 / om**4 - 6
        got = pn.radial_profile(d, r_in, r_out, G)
        want = (G * f0, -G * f1 / D, G * f2 / D**2, -G * f3 / D**3)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-13)


def test_radial_profile_derivatives_by_finite_differences():
    r_in, r_out, G = 0.4, 1.5, 2.3
    h = 1e-4
    for d in (0.55, 0.8, 1.0, 1.3, 1.45):

        def f(dd, j):
            return pn.radial_profile(dd, r_in, r_out, G)[j]

        for j in range(3):
            fd = d5(lambda dd, j=j: f(dd, j), d, h)
            exact = f(d, j + 1)
            assert abs(fd - exact) <= 1e-7 * max(1.0, abs(exact)), (d, j, fd, exact)


def test_radial_profile_regions_and_smooth_at_r_out():
    r_in, r_out = 0.5, 2.0
    assert pn.radial_profile(2.0, r_in, r_out, 1.0) == (0.0, 0.0, 0.0, 0.0)
    assert pn.radial_profile(3.0, r_in, r_out, 1.0) == (0.0, 0.0, 0.0, 0.0)
    assert pn.radial_profile(0.1, r_in, r_out, 0.0) == (0.0, 0.0, 0.0, 0.0)
    inside = pn.radial_profile(0.5, r_in, r_out, 1.0)
    assert inside[0] == math.inf and all(math.isnan(v) for v in inside[1:])
    # C^3 at r_out: all of phi, phi', phi'', phi''' -> 0 (phi''' ~ sigma).
    near = pn.radial_profile(2.0 - 1e-9, r_in, r_out, 1.0)
    assert all(abs(v) < 1e-7 for v in near)
    # blows up towards r_in
    assert pn.radial_profile(0.5 + 1e-9, r_in, r_out, 1.0)[0] > 1e8


def test_potential_gradient_hessian_by_finite_differences():
    obs = shell_obstacles()
    rng = np.random.default_rng(1)
    h = 1e-5
    for _ in range(6):
        p = np.array([0.9, 0.6, -0.4]) + 0.15 * rng.normal(size=3)
        phi, grad, hess = pn.potential(p, obs)
        assert 0.0 < phi < math.inf
        g_fd = grad_fd(lambda x: pn.potential(x, obs)[0], p, h)
        assert rel(g_fd, grad) < 1e-8
        H_fd = grad_fd(lambda x: pn.potential(x, obs)[1], p, h)
        assert rel(H_fd, hess) < 1e-8
        np.testing.assert_allclose(hess, hess.T, atol=1e-14)


def test_hess_dot_along_curved_path_by_finite_differences():
    obs = shell_obstacles()
    rng = np.random.default_rng(2)
    h = 1e-4
    for _ in range(6):
        p0 = np.array([0.9, 0.6, -0.4]) + 0.15 * rng.normal(size=3)
        u = rng.normal(size=3)
        a = rng.normal(size=3)
        path = lambda t, p0=p0, u=u, a=a: p0 + u * t + 0.5 * a * t * t  # noqa: E731
        H_fd = d5(lambda t, path=path: pn.potential(path(t), obs)[2], 0.0, h)
        Hdot = pn.potential_hess_dot(p0, u, obs)
        assert rel(H_fd, Hdot) < 1e-7
        np.testing.assert_allclose(Hdot, Hdot.T, atol=1e-13)


def test_potential_outside_zero_and_inside_nan():
    obs = shell_obstacles()
    far = np.array([10.0, 0.0, 0.0])
    phi, grad, hess = pn.potential(far, obs)
    assert phi == 0.0 and not grad.any() and not hess.any()
    assert not pn.potential_hess_dot(far, np.ones(3), obs).any()
    phi, grad, hess = pn.potential(np.array([0.0, 0.0, 0.1]), obs)
    assert phi == math.inf and np.isnan(grad).all() and np.isnan(hess).all()
    assert np.isnan(pn.potential_hess_dot(np.zeros(3), np.ones(3), obs)).all()
    # zero gain: identically zero even at the centre
    obs0 = obs.copy()
    obs0[5, :] = 0.0
    phi, grad, hess = pn.potential(np.zeros(3), obs0)
    assert phi == 0.0 and not grad.any() and not hess.any()
    # no obstacles
    phi, grad, hess = pn.potential(np.zeros(3), np.zeros((6, 0)))
    assert phi == 0.0 and not grad.any()


def test_inputs_that_are_not_their_numbers_are_refused():
    """A review's probes: controller(x=1.0) broadcast x to (1, 1, 1), skew([1, 2, 3, 4])
    ignored the 4, x=None gave NaN and ["1", "2", "3"] was parsed; the reference of the
    generated code takes the documented shapes of real numbers only."""
    z, eye, gains = np.zeros(3), np.eye(3), (0.5, 9.81, 2.0, 2.0, 10.0, 6.0, 2.0)
    refused = [
        (lambda: pn.controller(1.0, z, eye, 5.0, z, z, z, z, 0.0, gains), ValueError,
         r"x must have shape \(3,\), got \(\)"),
        (lambda: pn.controller(None, z, eye, 5.0, z, z, z, z, 0.0, gains), TypeError,
         "x must be real numbers, got NoneType"),
        (lambda: pn.controller(z, z, eye[:2], 5.0, z, z, z, z, 0.0, gains), ValueError,
         r"R must have shape \(3, 3\)"),
        (lambda: pn.skew([1, 2, 3, 4]), ValueError, r"a must have shape \(3,\), got \(4,\)"),
        (lambda: pn.filter_step(z, z, ["1", "2", "3"], 2.0, 0.01), TypeError, "q must be real"),
        (lambda: pn.haptic(z, 1.0, 1.0), ValueError, "grad_phi must have shape"),
        (lambda: pn.master(z, z, z, 2.0, z, z), ValueError, "B must have shape"),
        (lambda: pn.dmin(z, z, z[:2], -1.0), ValueError, "q_lo must have shape"),
        (lambda: pn.pspm(0.1, 0.0, z, z, z, 1.0, 1.0), ValueError, "K must have shape"),
        (lambda: pn.potential(z[:2], np.zeros((6, 0))), ValueError, "p must have shape"),
    ]  # fmt: skip
    for call, kind, needle in refused:
        with pytest.raises(kind, match=needle):
            call()


def test_flat_obstacles_are_column_major_as_qs_vp_takes_them():
    """A flat array was reshaped row-major: two obstacles flattened as qs_vp stores them
    (column after column) gave phi = 0 instead of the pair's potential (a review's probe)."""
    obs = np.array([[0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.5, 0.5], [1.5, 1.5], [1.0, 2.0]])
    p = np.array([0.5, 0.0, 0.7])
    phi_2d, grad_2d, _ = pn.potential(p, obs)
    # each column on its own (the sum is the definition) and the flat column-major layout
    phi_sum = sum(pn.potential(p, obs[:, [j]])[0] for j in range(2))
    assert phi_2d > 0.0 and phi_2d == pytest.approx(phi_sum, rel=1e-15)
    phi_flat, grad_flat, _ = pn.potential(p, obs.ravel(order="F"))
    assert phi_flat == phi_2d and np.array_equal(grad_flat, grad_2d)
    with pytest.raises(ValueError, match=r"\(6, N\), or \(6 N,\) column-major, got \(7,\)"):
        pn.potential(p, np.zeros(7))


# ---------------------------------------------------------------------------------------
# filter (12)
# ---------------------------------------------------------------------------------------


def test_filter_step_matches_solve_ivp_and_closed_form():
    rng = np.random.default_rng(3)
    for _ in range(5):
        qb, qbd, q = rng.normal(size=(3, 3))
        bp = float(rng.uniform(0.5, 8.0))
        dt = float(rng.uniform(0.001, 0.7))
        kp = bp * bp
        new, newd, newdd = pn.filter_step(qb, qbd, q, bp, dt)

        def rhs(_t, z, q=q, bp=bp, kp=kp):
            x, xd = z[:3], z[3:]
            return np.concatenate([xd, kp * (q - x) - 2 * bp * xd])

        sol = solve_ivp(
            rhs, (0.0, dt), np.concatenate([qb, qbd]), method="DOP853", rtol=1e-13, atol=1e-14
        )
        z = sol.y[:, -1]
        np.testing.assert_allclose(new, z[:3], rtol=1e-10, atol=1e-11)
        np.testing.assert_allclose(newd, z[3:], rtol=1e-10, atol=1e-11)
        np.testing.assert_allclose(newdd, rhs(0, z)[3:], rtol=1e-9, atol=1e-10)
        # closed form of the double pole: (c1 + c2 t) exp(-bp t) + q
        c1 = qb - q
        c2 = qbd + bp * c1
        ex = math.exp(-bp * dt)
        np.testing.assert_allclose(new, q + (c1 + c2 * dt) * ex, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(newd, (c2 - bp * (c1 + c2 * dt)) * ex, rtol=1e-12, atol=1e-13)


def test_filter_step_zero_dt_is_identity():
    qb, qbd, q = np.array([1.0, 2, 3]), np.array([0.1, -0.2, 0.3]), np.array([-1.0, 0, 1])
    new, newd, newdd = pn.filter_step(qb, qbd, q, 2.0, 0.0)
    np.testing.assert_array_equal(new, qb)
    np.testing.assert_array_equal(newd, qbd)
    np.testing.assert_allclose(newdd, 4.0 * (q - qb) - 4.0 * qbd, rtol=1e-15)


# ---------------------------------------------------------------------------------------
# virtual point (11), (13), (14)
# ---------------------------------------------------------------------------------------


def test_vp_derivatives_along_integrated_trajectory():
    obs = shell_obstacles()
    eta, bp = 0.8, 3.0
    kp = bp * bp
    q = np.array([0.4, -0.3, 0.2])

    def rhs(_t, z):
        p, qb, qbd = z[:3], z[3:6], z[6:]
        pdot = eta * qb - pn.potential(p, obs)[1]
        return np.concatenate([pdot, qbd, kp * (q - qb) - 2 * bp * qbd])

    z0 = np.concatenate([[0.9, 0.6, -0.4], [0.2, 0.5, -0.1], [-0.3, 0.2, 0.4]])
    t0, h = 0.1, 2e-3
    ts = t0 + h * np.arange(-2, 3)
    sol = solve_ivp(rhs, (0.0, 0.2), z0, method="DOP853", rtol=1e-13, atol=1e-14, t_eval=ts)
    assert sol.success
    outs = []
    for j in range(5):
        p, qb, qbd = sol.y[:3, j], sol.y[3:6, j], sol.y[6:, j]
        qbdd = kp * (q - qb) - 2 * bp * qbd
        outs.append(pn.vp(p, qb, qbd, qbdd, eta, obs))
    # the trajectory stays inside the shells (obstacle terms are exercised)
    assert all(0.0 < o[4] < math.inf for o in outs)
    assert all(np.linalg.norm(o[5]) > 1e-2 for o in outs)

    def stencil(idx):
        v = [np.asarray(o[idx]) for o in outs]
        return (v[0] - 8 * v[1] + 8 * v[3] - v[4]) / (12 * h)

    mid = outs[2]
    assert rel(stencil(0), mid[1]) < 1e-7  # d/dt pdot = pddot (13)
    assert rel(stencil(1), mid[2]) < 1e-6  # d/dt pddot = pdddot (14)
    assert rel(stencil(5), mid[6]) < 1e-7  # d/dt H = hess_dot
    # (11) itself
    np.testing.assert_allclose(mid[0], rhs(t0, sol.y[:, 2])[:3], rtol=1e-15, atol=1e-15)


# ---------------------------------------------------------------------------------------
# backstepping controller (1)-(2), (3), (7)-(10)
# ---------------------------------------------------------------------------------------

GAINS = (1.2, 9.81, 3.0, 4.0, 5.0, 3.0, 1.0)  # eps = 1 < b/m = 2.5


def circle(t):
    """Smooth reference and three analytic derivatives (circle + vertical wobble)."""
    r, w, h0, a, wz = 1.5, 0.9, -2.0, 0.3, 1.7
    c, s = math.cos(w * t), math.sin(w * t)
    cz, sz = math.cos(wz * t), math.sin(wz * t)
    xd = np.array([r * c, r * s, h0 + a * sz])
    xd1 = np.array([-r * w * s, r * w * c, a * wz * cz])
    xd2 = np.array([-r * w**2 * c, -r * w**2 * s, -a * wz**2 * sz])
    xd3 = np.array([r * w**3 * s, -r * w**3 * c, -a * wz**3 * cz])
    return xd, xd1, xd2, xd3


def closed_loop_rhs(gains, ref, w3_of_t):
    m, g = gains[0], gains[1]

    def rhs(t, z):
        x, xdot, R, lam = z[:3], z[3:6], z[6:15].reshape(3, 3), z[15]
        lamdot, w, _ = pn.controller(x, xdot, R, lam, *ref(t), w3_of_t(t), gains)
        xddot = -lam * (R @ pn.E3) / m + g * pn.E3  # (1), delta = 0
        Rdot = R @ pn.skew(w)  # (2)
        return np.concatenate([xdot, xddot, Rdot.ravel(), [lamdot]])

    return rhs


def diverged(mg):
    """Terminal event: thrust below 10 % of hover or speed above 100 m/s (keeps a broken
    reference from making the integrator crawl)."""

    def event(_t, z):
        return min(z[15] - 0.1 * mg, 100.0 - float(np.abs(z[3:6]).max()))

    event.terminal = True
    return event


def error_state(gains, ref, t, z):
    x, xdot, R, lam = z[:3], z[3:6], z[6:15].reshape(3, 3), z[15]
    xd, xd1, xd2, xd3 = ref(t)
    _, _, v_e = pn.controller(x, xdot, R, lam, xd, xd1, xd2, xd3, 0.0, gains)
    return x - xd, xdot - xd1, v_e


def test_controller_closed_loop_obeys_update_law_7():
    gains = GAINS
    m, g, b, k, gamma, alpha, eps = gains
    tilt = scipy.linalg.expm(pn.skew([0.15, -0.1, 0.4]))
    xd0, xd10, _, _ = circle(0.0)
    z0 = np.concatenate(
        [xd0 + [0.1, -0.05, 0.08], xd10 + [0.05, 0.02, -0.1], tilt.ravel(), [1.05 * m * g]]
    )
    rhs = closed_loop_rhs(gains, circle, lambda t: 0.3 * math.sin(t))
    T, h = 3.0, 2e-3
    centers = np.linspace(0.2, 2.8, 9)
    ts = np.sort(np.concatenate([c + h * np.arange(-2, 3) for c in centers]))
    sol = solve_ivp(
        rhs,
        (0.0, T),
        z0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-13,
        t_eval=ts,
        events=diverged(m * g),
    )
    assert sol.status == 0, "closed loop diverged (thrust collapsed or error exploded)"
    lams = sol.y[15]
    assert lams.min() > 0.5 * m * g  # thrust stays away from zero
    Rs = sol.y[6:15].T.reshape(-1, 3, 3)
    assert max(np.abs(R.T @ R - np.eye(3)).max() for R in Rs) < 1e-9

    errs = [error_state(gains, circle, t, sol.y[:, j]) for j, t in enumerate(sol.t)]
    ve = np.array([e[2] for e in errs]).reshape(len(centers), 5, 3)
    ee = np.array([e[0] for e in errs]).reshape(len(centers), 5, 3)
    ed = np.array([e[1] for e in errs]).reshape(len(centers), 5, 3)
    assert np.abs(ve[0, 2]).max() > 1e-2  # v_e is genuinely non-zero
    for c in range(len(centers)):
        ve_dot_fd = (ve[c, 0] - 8 * ve[c, 1] + 8 * ve[c, 3] - ve[c, 4]) / (12 * h)
        law = gamma * (ed[c, 2] + eps * ee[c, 2]) - alpha * ve[c, 2]  # (7)
        np.testing.assert_allclose(ve_dot_fd, law, atol=1e-6)

    # The error system is exactly the linear system (4) + (7): compare with expm(A t).
    A = pn.error_system_matrix(m, b, k, gamma, alpha, eps)
    e0, ed0, ve0 = error_state(gains, circle, 0.0, z0)
    Z0 = np.vstack([e0, ed0, ve0])  # (3 states, 3 axes)
    for j, t in enumerate(sol.t):
        Zt = scipy.linalg.expm(A * t) @ Z0
        np.testing.assert_allclose(Zt, np.vstack(errs[j]), atol=1e-10)


def test_controller_random_states_instantaneous_rate():
    rng = np.random.default_rng(4)
    h = 1e-3
    for _ in range(4):
        gains = pn.random_gains(rng)
        m, g, _b, _k, gamma, alpha, eps = gains
        R0 = pn.random_rotation(rng)
        lam0 = float(m * g * rng.uniform(0.5, 2.0))
        coeffs = rng.normal(size=(4, 3))

        def ref(t, coeffs=coeffs):
            c0, c1, c2, c3 = coeffs
            return (
                c0 + c1 * t + c2 * t * t / 2 + c3 * t**3 / 6,
                c1 + c2 * t + c3 * t * t / 2,
                c2 + c3 * t,
                c3.copy(),
            )

        z0 = np.concatenate([rng.normal(size=3), rng.normal(size=3), R0.ravel(), [lam0]])
        w3 = float(rng.normal())
        rhs = closed_loop_rhs(gains, ref, lambda _t, w3=w3: w3)
        ts = h * np.arange(0, 5)
        sol = solve_ivp(rhs, (0.0, 4 * h), z0, method="DOP853", rtol=1e-13, atol=1e-14, t_eval=ts)
        errs = [error_state(gains, ref, t, sol.y[:, j]) for j, t in enumerate(sol.t)]
        ve = np.array([e[2] for e in errs])
        fd = (ve[0] - 8 * ve[1] + 8 * ve[3] - ve[4]) / (12 * h)
        e, ed, v = errs[2]
        law = gamma * (ed + eps * e) - alpha * v
        assert rel(fd, law) < 1e-6
        # w3 passes through untouched
        out = pn.controller(*(np.split(z0[:6], 2)), R0, lam0, *ref(0.0), w3, gains)
        assert out[1][2] == w3


def test_controller_hover_equilibrium():
    m, g = GAINS[0], GAINS[1]
    xd = np.array([1.0, -2.0, -3.0])
    lamdot, w, v_e = pn.controller(
        xd, np.zeros(3), np.eye(3), m * g, xd, np.zeros(3), np.zeros(3), np.zeros(3), 0.0, GAINS
    )
    assert lamdot == 0.0 and not w.any() and not v_e.any()


def test_error_system_lyapunov_identity():
    # V2 = V1 + v_e^2/(2 gamma); along (4)+(7), dV2/dt = -(b - eps m) edot^2 - eps k e^2
    # - (alpha/gamma) v_e^2 (the printed "-b/2 edot^2" is a typo).
    rng = np.random.default_rng(5)
    for _ in range(20):
        m, _g, b, k, gamma, alpha, eps = pn.random_gains(rng)
        A = pn.error_system_matrix(m, b, k, gamma, alpha, eps)
        P = np.array([[k + eps * b, eps * m, 0.0], [eps * m, m, 0.0], [0.0, 0.0, 1 / gamma]])
        assert np.linalg.eigvalsh(P).min() > 0
        lhs = 0.5 * (A.T @ P + P @ A)
        want = -np.diag([eps * k, b - eps * m, alpha / gamma])
        np.testing.assert_allclose(lhs, want, atol=1e-12 * max(1.0, np.abs(want).max()))
        assert np.linalg.eigvals(A).real.max() < 0


# ---------------------------------------------------------------------------------------
# haptics (18), master (19), D_min, PSPM
# ---------------------------------------------------------------------------------------


def test_haptic_and_master_steady_state_theorem_2():
    # At rest with qbar = q and (x, xdot) = (p, pdot): y = q and the human force
    # f = -tau = K1 q = (K1/eta)(xdot + grad phi) (Theorem 2, item 2).
    obs = shell_obstacles()
    eta = 0.7
    q = np.array([0.3, -0.2, 0.5])
    p = np.array([0.9, 0.6, -0.4])
    pdot, _pdd, _pddd, grad, _phi, _H, _Hd = pn.vp(p, q, np.zeros(3), np.zeros(3), eta, obs)
    y = pn.haptic(pdot, grad, eta)
    np.testing.assert_allclose(y, q, rtol=1e-14, atol=1e-15)
    B, K1, K = np.array([1.0, 2, 3]), np.array([0.5, 0.7, 0.9]), np.array([4.0, 5, 6])
    tau = pn.master(q, np.zeros(3), y, B, K1, K)
    np.testing.assert_allclose(-tau, K1 / eta * (pdot + grad), rtol=1e-13, atol=1e-15)
    tau2 = pn.master(q, np.array([1.0, -1, 2]), np.zeros(3), B, K1, K)
    np.testing.assert_allclose(tau2, -B * [1.0, -1, 2] - K1 * q - K * q)


def test_dmin_lower_bounds_dissipation():
    # Cauchy-Schwarz: int_0^T b qdot^2 dt >= b (max q - min q)^2 / T.
    rng = np.random.default_rng(6)
    B = np.array([0.3, 1.1, 2.0])
    T = 0.05
    t = np.linspace(0.0, T, 20001)
    for _ in range(5):
        a = rng.normal(size=(3, 3))
        q = a[0][:, None] * np.sin(40 * t) + a[1][:, None] * t + a[2][:, None] * t * t * 100
        qdot = a[0][:, None] * 40 * np.cos(40 * t) + a[1][:, None] + a[2][:, None] * t * 200
        diss = float(np.sum(B * scipy.integrate.trapezoid(qdot**2, t, axis=1)))
        D = pn.dmin(B, q.max(axis=1), q.min(axis=1), T)
        assert 0.0 <= D <= diss * (1 + 1e-6)
    assert pn.dmin(B, np.ones(3), np.zeros(3), 0.0) == 0.0
    assert pn.dmin(B, np.ones(3), np.zeros(3), -1.0) == 0.0
    assert pn.dmin(B, np.ones(3), np.zeros(3), 2.0) == pytest.approx(B.sum() / 2.0, rel=1e-15)
    # and the bound is tight: for a linear q(t) = q0 + c t Cauchy-Schwarz is an equality,
    # D_min = int b qdot^2 dt = sum b_i c_i^2 T (with |c_i T| != 1, so dq^2 != |dq|)
    c = np.array([0.7, -3.0, 12.5])
    q_end = c * T
    D = pn.dmin(B, np.maximum(q_end, 0.0), np.minimum(q_end, 0.0), T)
    assert D == pytest.approx(float(np.sum(B * c * c * T)), rel=1e-12)


def pspm_case(rng):
    K = rng.uniform(0.2, 20.0, size=3)
    q = rng.normal(size=3)
    yp = q + 0.3 * rng.normal(size=3)
    y = q + rng.normal(size=3) * rng.uniform(0.1, 3.0)
    E_prev = float(rng.uniform(0.0, 0.5))
    Dmin_prev = float(rng.uniform(0.0, 0.2))
    return E_prev, Dmin_prev, q, y, yp, K


def test_pspm_kkt_conditions():
    rng = np.random.default_rng(7)
    n_proj = n_free = 0
    for _ in range(300):
        E_prev, Dmin_prev, q, y, yp, K = pspm_case(rng)
        ybar, E, projected, discarded = pn.pspm(E_prev, Dmin_prev, q, y, yp, K, 1e9)
        assert discarded == 0.0
        assert E >= 0.0  # the reference keeps the feasible end of the bracket
        # E is the printed formula at ybar
        dP = 0.5 * np.sum(K * (q - ybar) ** 2) - 0.5 * np.sum(K * (q - yp) ** 2)
        assert E == pytest.approx(E_prev + Dmin_prev - dP, abs=1e-13)
        scale = max(1.0, float(np.abs(y - q).max()))
        if projected == 0:
            n_free += 1
            np.testing.assert_array_equal(ybar, y)
            continue
        n_proj += 1
        # stationarity: ybar - y + mu K (ybar - q) = 0 with mu >= 0
        g = K * (ybar - q)
        mu = -float((ybar - y) @ g) / float(g @ g)
        assert mu >= 0.0
        assert np.abs(ybar - y + mu * g).max() <= 1e-10 * scale
        # complementary slackness: mu > 0 so the constraint is active, E = 0
        budget = E_prev + Dmin_prev + 0.5 * np.sum(K * (q - yp) ** 2)
        assert abs(E) <= 1e-10 * max(1.0, budget)
        # optimality against random points of the feasible ellipsoid
        dirs = rng.normal(size=(200, 3))
        dirs /= np.sqrt(np.sum(K * dirs**2, axis=1) / (2 * budget))[:, None]
        pts = q + dirs * rng.uniform(0.0, 1.0, size=(200, 1)) ** (1 / 3)
        assert np.linalg.norm(y - ybar) <= np.linalg.norm(pts - y, axis=1).min() + 1e-12
    assert n_proj > 50 and n_free > 20


def test_pspm_isotropic_is_radial_scaling():
    rng = np.random.default_rng(8)
    for _ in range(20):
        kk = float(rng.uniform(0.5, 5.0))
        K = np.full(3, kk)
        q, y, yp = rng.normal(size=(3, 3))
        y = q + 4.0 * (y - q)
        E_prev, Dmin_prev = 0.01, 0.02
        budget = E_prev + Dmin_prev + 0.5 * kk * np.sum((q - yp) ** 2)
        radius = math.sqrt(2 * budget / kk)
        ybar, E, projected, _ = pn.pspm(E_prev, Dmin_prev, q, y, yp, K, 10.0)
        if np.linalg.norm(y - q) <= radius:
            assert projected == 0
            continue
        assert projected == 1
        want = q + (y - q) * radius / np.linalg.norm(y - q)
        np.testing.assert_allclose(ybar, want, rtol=1e-12, atol=1e-13)


def test_pspm_ceiling_and_degenerate_budget():
    K = np.array([1.0, 2.0, 3.0])
    q = np.zeros(3)
    # feasible, lots of energy: ceiling discards the excess
    ybar, E, projected, discarded = pn.pspm(5.0, 1.0, q, q + 0.1, q + 0.2, K, 2.0)
    E_raw = 5.0 + 1.0 - (0.5 * np.sum(K * 0.01) - 0.5 * np.sum(K * 0.04))
    assert projected == 0 and E == 2.0
    assert discarded == pytest.approx(E_raw - 2.0, rel=1e-15)
    # budget <= 0 (negative reservoir from an outside source): ybar = q
    ybar, E, projected, discarded = pn.pspm(-1.0, 0.0, q, q + 1.0, q + 0.1, K, 2.0)
    assert projected == 1 and discarded == 0.0
    np.testing.assert_array_equal(ybar, q)
    assert E == pytest.approx(-1.0 + 0.5 * np.sum(K * 0.01), rel=1e-15)
    # zero budget exactly, y != q: only q is feasible
    ybar, E, projected, _ = pn.pspm(0.0, 0.0, q, q + 1.0, q, K, 2.0)
    assert projected == 1 and E == 0.0
    np.testing.assert_array_equal(ybar, q)


# ---------------------------------------------------------------------------------------
# random data helpers
# ---------------------------------------------------------------------------------------


def test_random_rotation_and_gains():
    rng = np.random.default_rng(9)
    for _ in range(50):
        R = pn.random_rotation(rng)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
        m, g, b, k, gamma, alpha, eps = pn.random_gains(rng)
        assert 0.0 < eps < b / m and min(m, b, k, gamma, alpha) > 0.0 and g == 9.81
    # a rotation about z by 90 degrees
    c = math.sqrt(0.5)
    np.testing.assert_allclose(
        pn.quaternion_to_rotation([c, 0, 0, c]), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15
    )
    with pytest.raises(ValueError, match=r"\(6\) fails"):
        pn.check_gains((1.0, 9.81, 2.0, 1.0, 1.0, 1.0, 2.5))
    with pytest.raises(ValueError, match="g = 0.0 must be positive"):  # as derived: g > 0
        pn.check_gains((1.0, 0.0, 2.0, 1.0, 1.0, 1.0, 1.0))
    # S(a) b = a x b
    a, bb = rng.normal(size=(2, 3))
    np.testing.assert_allclose(pn.skew(a) @ bb, np.cross(a, bb), atol=1e-15)
