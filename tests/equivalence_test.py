"""Compiled C (through cffi) against SymPy (lambdify) and the independent numpy reference.

Per function: >= 10 000 random admissible inputs (quadstep/verify.py, including VP near
r_in, active PSPM constraints and small lambda); the double C agrees with both references to
1e-12 per element relative to max(1, |reference|).  The float variants agree with double
within bounds stated in FLOAT_BOUNDS (fixed on a calibration seed before the fresh-seed run).
The VP's derivative outputs are also checked by finite differences, and the controller by a
closed-loop simulation that cannot share a derivation error with the code.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import sympy as sp
from quadstep.codegen.catalogue import HESS_PACKED_INDEX
from quadstep.symbolic import (
    backstepping,
    conditions,
    haptics,
    potential,
    pspm,
    virtual_point,
)
from quadstep.symbolic import filter as filter_
from scipy.integrate import solve_ivp

from quadstep import paper_numpy
from quadstep import verify as random_inputs
from quadstep.verify import FLOAT_BOUNDS, numpy_reference
from quadstep.verify import c_batch as _c_batch
from quadstep.verify import flat_outputs as _flat
from quadstep.verify import relative_error as _rel_err

N = 10_000
DOUBLE_TOLERANCE = 1e-12


# --- SymPy evaluation paths (lambdify, vectorised) ------------------------------------------


def _lam(args, exprs):
    return sp.lambdify(args, exprs, modules="numpy")


def _broadcast(values, n):
    return np.stack([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in values], axis=1)


def sympy_controller(inp):
    law = backstepping.build_tracking_law()
    u = law.uav
    args = (
        *u.x,
        *u.xdot,
        *u.R,
        u.lam,
        *law.xd,
        *law.xd_dot,
        *law.xd_ddot,
        *law.xd_dddot,
        law.w3,
        *law.gains(),
    )
    f = _lam(args, [law.lamdot, law.w1, law.w2, law.w3, *law.v_e])
    R = inp["R"]
    values = [
        *inp["x"].T,
        *inp["xdot"].T,
        *R.reshape(len(R), 9).T,
        inp["lam"],
        *inp["xd"].T,
        *inp["xd_dot"].T,
        *inp["xd_ddot"].T,
        *inp["xd_dddot"].T,
        inp["w3"],
        *inp["gains"].T,
    ]
    return _broadcast(f(*values), len(R))


def sympy_filter(inp):
    fd = filter_.derive_filter()
    f = _lam(
        (fd.qbar, fd.qbar_dot, fd.q, fd.bp, fd.dt),
        [fd.qbar_next, fd.qbar_dot_next, fd.qbar_ddot_next],
    )
    n = len(inp["bp"])
    cols = [
        f(inp["qbar"][:, i], inp["qbar_dot"][:, i], inp["q"][:, i], inp["bp"], inp["dt"])
        for i in range(3)
    ]
    return np.concatenate([np.stack([cols[i][k] for i in range(3)], 1) for k in range(3)], 1)[:n]


def sympy_vp(inp):
    pot = potential.derive_potential()
    vpd = virtual_point.build_virtual_point()
    n = len(inp["eta"])
    base = (*pot.p, *pot.p_o, pot.r_in, pot.r_out, pot.gain, pot.d)
    f_phi = _lam(base, pot.phi)
    f_grad = _lam(base, list(pot.grad))
    f_hess = _lam(base, list(pot.hess))
    f_hdot = _lam((*base, *pot.pdot), list(pot.hess_dot))
    p, obs = inp["p"], inp["obstacles"]

    def per_obstacle(j):
        d = np.linalg.norm(p - obs[:, 0:3, j], axis=1)
        return (*p.T, *obs[:, 0:3, j].T, obs[:, 3, j], obs[:, 4, j], obs[:, 5, j], d)

    with np.errstate(all="ignore"):
        phi = sum(_broadcast([f_phi(*per_obstacle(j))], n)[:, 0] for j in range(obs.shape[2]))
        grad = sum(_broadcast(f_grad(*per_obstacle(j)), n) for j in range(obs.shape[2]))
        hess = sum(_broadcast(f_hess(*per_obstacle(j)), n) for j in range(obs.shape[2]))
        f_pdot = _lam((*vpd.qbar, vpd.eta, *vpd.grad), list(vpd.pdot))
        pdot = _broadcast(f_pdot(*inp["qbar"].T, inp["eta"], *grad.T), n)
        hdot = sum(_broadcast(f_hdot(*per_obstacle(j), *pdot.T), n) for j in range(obs.shape[2]))
    full = (*vpd.qbar, *vpd.qbar_dot, *vpd.qbar_ddot, vpd.eta, *vpd.grad, *vpd.hess, *vpd.hess_dot)
    vals = (
        *inp["qbar"].T,
        *inp["qbar_dot"].T,
        *inp["qbar_ddot"].T,
        inp["eta"],
        *grad.T,
        *hess.T,
        *hdot.T,
    )
    pddot = _broadcast(_lam(full, list(vpd.pddot))(*vals), n)
    pdddot = _broadcast(_lam(full, list(vpd.pdddot))(*vals), n)
    # hess, hdot from SymPy are row-major; the C output is column-major: symmetric anyway
    # for hess, but not for hess_dot in general, so transpose explicitly.
    hess_cm = hess.reshape(n, 3, 3).transpose(0, 2, 1).reshape(n, 9)
    hdot_cm = hdot.reshape(n, 3, 3).transpose(0, 2, 1).reshape(n, 9)
    return np.concatenate([pdot, pddot, pdddot, grad, phi[:, None], hess_cm, hdot_cm], axis=1)


def sympy_haptic(inp):
    h = haptics.build_haptics()
    f = _lam((*h.xdot, *h.grad, h.eta), list(h.y))
    return _broadcast(f(*inp["xdot"].T, *inp["grad_phi"].T, inp["eta"]), len(inp["eta"]))


def sympy_master(inp):
    h = haptics.build_haptics()
    f = _lam((*h.q, *h.qdot, *h.ybar, *h.B, *h.K1, *h.K), list(h.tau))
    vals = [*inp["q"].T, *inp["qdot"].T, *inp["ybar"].T, *inp["B"].T, *inp["K1"].T, *inp["K"].T]
    return _broadcast(f(*vals), len(inp["q"]))


def sympy_pspm(inp):
    ps = pspm.derive_pspm()
    n = len(inp["E_prev"])
    base = (ps.E_prev, ps.Dmin_prev, *ps.q, *ps.y, *ps.ybar_prev, *ps.K, ps.E_max)
    vals = [
        inp["E_prev"],
        inp["Dmin_prev"],
        *inp["q_tk"].T,
        *inp["y_k"].T,
        *inp["ybar_prev"].T,
        *inp["K"].T,
        inp["E_max"],
    ]
    with np.errstate(all="ignore"):
        rho = np.broadcast_to(_lam(base, ps.rho_value)(*vals), (n,))
        step = _lam((*base, ps.rho, ps.mu), ps.newton_step)
        mu = np.zeros(n)
        for _ in range(pspm.NEWTON_ITERATIONS):
            mu = step(*vals, rho, mu)
        sel = (*base, ps.rho, ps.mu_final)
        ybar = _broadcast(_lam(sel, list(ps.ybar_selected))(*vals, rho, mu), n)
        energy = np.broadcast_to(_lam(sel, ps.energy_selected)(*vals, rho, mu), (n,))
        projected = np.broadcast_to(_lam(sel, ps.projected)(*vals, rho, mu), (n,))
        E = np.broadcast_to(
            _lam((ps.E_unceiled, ps.E_max), ps.energy_ceiled)(energy, inp["E_max"]), (n,)
        )
        disc = np.broadcast_to(
            _lam((ps.E_unceiled, ps.E_max), ps.discarded)(energy, inp["E_max"]), (n,)
        )
    return np.concatenate([ybar, E[:, None], projected[:, None], disc[:, None]], axis=1)


def sympy_dmin(inp):
    ps = pspm.derive_pspm()
    f = _lam((*ps.B, *ps.q_hi, *ps.q_lo, ps.T), ps.dmin)
    with np.errstate(all="ignore"):
        out = f(*inp["B"].T, *inp["q_hi"].T, *inp["q_lo"].T, inp["T"])
    return np.broadcast_to(out, (len(inp["T"]),))[:, None]


def sympy_margins(inp):
    margins, _ = conditions.derive_margins()
    s = conditions.margin_symbols()
    names = ("m", "g", "b", "k", "gamma", "alpha", "eps", "eta", "bp", "epsbar")
    f = _lam([s[n] for n in names], [m.expr for m in margins])
    vals = [*inp["gains"].T, inp["eta"], inp["bp"], inp["epsbar"]]
    return _broadcast(f(*vals), len(inp["eta"]))


SYMPY = {
    "qs_controller": sympy_controller,
    "qs_filter_step": sympy_filter,
    "qs_vp": sympy_vp,
    "qs_haptic": sympy_haptic,
    "qs_master": sympy_master,
    "qs_pspm": sympy_pspm,
    "qs_dmin": sympy_dmin,
    "qs_gain_margins": sympy_margins,
}


# --- numpy reference paths (per record) ----------------------------------------------------


def _inputs(name, seed, n=N):
    return random_inputs.GENERATORS[name](np.random.default_rng(seed), n)


@pytest.mark.parametrize("name", list(SYMPY))
def test_double_matches_sympy(library, name):
    inp = _inputs(name, 100)
    got = _flat(_c_batch(library, name, inp))
    assert _rel_err(got, SYMPY[name](inp), name) <= DOUBLE_TOLERANCE


@pytest.mark.parametrize("name", [n for n in SYMPY if n != "qs_gain_margins"])
def test_double_matches_independent_numpy(library, name):
    inp = _inputs(name, 200)
    got = _flat(_c_batch(library, name, inp))
    assert _rel_err(got, numpy_reference(name, inp), name) <= DOUBLE_TOLERANCE


def test_gain_margins_sign_matches_eigenvalues(library):
    """Independent of the margin formulas: definiteness by numpy eigenvalues."""
    inp = _inputs("qs_gain_margins", 300)
    margins = np.asarray(_c_batch(library, "qs_gain_margins", inp)[0])
    for i in range(len(inp["eta"])):
        m, g, b, k, gamma, alpha, eps = inp["gains"][i]
        eta, bp, epsbar = inp["eta"][i], inp["bp"][i], inp["epsbar"][i]
        kp = bp * bp
        mats = [
            np.array([[m, eps * m], [eps * m, k + eps * b]]),  # P of V1 (printed, verified)
            np.diag([b - eps * m, eps * k]),  # Q of (5)
            np.array([[kp + 2 * epsbar * bp, epsbar], [epsbar, 1.0]]),  # V_p (derived)
            np.array([[1, -eta / 2, 0], [-eta / 2, epsbar * kp, 0], [0, 0, 2 * bp - epsbar]]),
        ]
        expected = all(np.linalg.eigvalsh(M).min() > 0 for M in mats)
        assert bool(np.all(margins[i] > 0)) == expected


@pytest.mark.parametrize("name", list(SYMPY))
def test_float_within_stated_bound(library, name):
    inp = _inputs(name, 12345)  # fresh seed, not used to choose FLOAT_BOUNDS
    double = _flat(_c_batch(library, name, inp))
    single = _flat(_c_batch(library, name + "_f32", inp))
    if name == "qs_pspm":  # the 'projected' flag may flip exactly on the boundary
        flips = single[:, 4] != double[:, 4]
        assert flips.mean() < 1e-3
        single, double = single[~flips], double[~flips]
    assert _rel_err(single, double, name) <= FLOAT_BOUNDS[name]


def test_pspm_kkt_conditions(library):
    inp = _inputs("qs_pspm", 400)
    ybar, E, projected, disc = _c_batch(library, "qs_pspm", inp)
    q, y, K = inp["q_tk"], inp["y_k"], inp["K"]
    rho = 2 * (inp["E_prev"] + inp["Dmin_prev"]) + np.sum(K * (q - inp["ybar_prev"]) ** 2, 1)
    active = np.asarray(projected).ravel() == 1
    active &= rho > 0
    assert active.mean() > 0.2  # the constraint is exercised
    z = ybar[active] - q[active]
    # Primal feasibility / complementary slackness: on the ellipsoid.
    on = np.sum(K[active] * z**2, 1)
    assert np.max(np.abs(on - rho[active]) / np.maximum(1.0, rho[active])) < 1e-12
    # Stationarity: y - ybar = mu K (ybar - q) with one mu >= 0 (least squares estimate).
    r = y[active] - ybar[active]
    kz = K[active] * z
    mu = np.sum(r * kz, 1) / np.sum(kz * kz, 1)
    assert np.all(mu >= 0)
    resid = r - mu[:, None] * kz
    scale = np.maximum(1.0, np.max(np.abs(y[active]), 1))
    assert np.max(np.linalg.norm(resid, axis=1) / scale) < 1e-12
    assert np.all(np.asarray(E) >= 0)


def test_vp_derivatives_by_finite_differences(library):
    """pddot, pdddot, H and dH/dt of the compiled qs_vp against finite differences."""
    f = library.function("qs_vp")
    obs = np.zeros((6, 4))
    obs[:, 0] = [1.0, 0.2, -0.1, 0.4, 1.4, 0.9]
    obs[:, 1] = [-0.5, 1.0, 0.3, 0.3, 1.2, 0.5]
    w = np.array([0.7, 1.1, 0.5])

    def qbar_of(t):  # smooth filter output and its derivatives
        return (
            np.sin(w * t) * 0.3,
            0.3 * w * np.cos(w * t),
            -0.3 * w**2 * np.sin(w * t),
            -0.3 * w**3 * np.cos(w * t),
        )

    eta = 1.3

    def vp_at(p, t):
        qb, qbd, qbdd, _ = qbar_of(t)
        return f(p, qb, qbd, qbdd, eta, obs)

    sol = solve_ivp(
        lambda t, p: vp_at(p, t)[0],
        (0, 2),
        [0.1, 0.2, 0.0],
        method="DOP853",
        rtol=1e-12,
        atol=1e-13,
        dense_output=True,
    )
    h = 1e-4
    for t in (0.5, 1.2, 1.8):
        p = sol.sol(t)
        pdot, pddot, pdddot, grad, phi, hess, hdot = vp_at(p, t)
        assert np.linalg.norm(grad) > 1e-2  # an obstacle is active here
        pd = [vp_at(sol.sol(t + s * h), t + s * h)[0] for s in (-1, 0, 1)]
        fd_pddot = (pd[2] - pd[0]) / (2 * h)
        fd_pdddot = (pd[2] - 2 * pd[1] + pd[0]) / h**2
        assert np.allclose(fd_pddot, pddot, rtol=1e-6, atol=1e-7)
        assert np.allclose(fd_pdddot, pdddot, rtol=1e-4, atol=1e-4)
        hm = vp_at(sol.sol(t - h), t - h)[5]
        hp = vp_at(sol.sol(t + h), t + h)[5]
        assert np.allclose((hp - hm) / (2 * h), hdot, rtol=1e-6, atol=1e-7)
        fd_hess = np.zeros((3, 3))
        for j in range(3):
            e = np.zeros(3)
            e[j] = 1e-6
            fd_hess[:, j] = (vp_at(p + e, t)[3] - vp_at(p - e, t)[3]) / 2e-6
        assert np.allclose(fd_hess, hess, rtol=1e-6, atol=1e-7)
        assert np.max(np.abs(hess - hess.T)) < 1e-12  # off-diagonals (errata E13)


def _reference_traj(t):
    w = 1.1
    c, s = np.cos(w * t), np.sin(w * t)
    return [
        np.array([c, s, -0.5 + 0.2 * s]),
        w * np.array([-s, c, 0.2 * c]),
        w**2 * np.array([-c, -s, -0.2 * s]),
        w**3 * np.array([s, -c, -0.2 * c]),
    ]


def test_closed_loop_matches_linear_error_system(library):
    """(1)-(2) with the compiled (lamdot, w): v_e obeys (7) and (e, e_dot, v_e) = expm(A t) z0."""
    ctrl = library.function("qs_controller")
    m, g = 0.5, 9.81
    gains = np.array([m, g, 2.0, 2.0, 10.0, 6.0, 2.0])
    A = paper_numpy.error_system_matrix(*gains[[0, 2, 3, 4, 5, 6]])

    def control(t, s):
        x, xdot, R, lam = s[0:3], s[3:6], s[6:15].reshape(3, 3), s[15]
        xd = _reference_traj(t)
        lamdot, wcmd, v_e = ctrl(x, xdot, R, lam, *xd, 0.2, gains)
        return lamdot[0], wcmd, v_e

    def rhs(t, s):
        R, lam = s[6:15].reshape(3, 3), s[15]
        lamdot, wcmd, _ = control(t, s)
        S = np.array([[0, -wcmd[2], wcmd[1]], [wcmd[2], 0, -wcmd[0]], [-wcmd[1], wcmd[0], 0]])
        acc = (-lam * R[:, 2] + m * g * np.array([0, 0, 1.0])) / m
        return np.concatenate([s[3:6], acc, (R @ S).ravel(), [lamdot]])

    x0 = np.array([0.3, -0.2, -0.2])
    angle = 0.2
    R0 = scipy.linalg.expm(np.array([[0, 0, angle], [0, 0, 0], [-angle, 0, 0]]))
    s0 = np.concatenate([x0, [0.1, 0.0, 0.2], R0.ravel(), [m * g * 1.1]])
    sol = solve_ivp(rhs, (0, 3), s0, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True)

    def errors(t):
        s = sol.sol(t)
        xd = _reference_traj(t)
        v_e = control(t, s)[2]
        return np.stack([s[0:3] - xd[0], s[3:6] - xd[1], v_e])  # rows e, e_dot, v_e

    z0 = errors(0.0)
    for t in (0.5, 1.0, 2.0, 3.0):
        predicted = scipy.linalg.expm(A * t) @ z0
        assert np.max(np.abs(errors(t) - predicted)) < 1e-9
        h = 1e-4
        fd = (errors(t + h)[2] - errors(t - h)[2]) / (2 * h) if t < 3.0 else None
        if fd is not None:
            e, edot, v_e = errors(t)
            assert np.allclose(fd, 10.0 * (edot + 2.0 * e) - 6.0 * v_e, atol=1e-6)
    # R stayed on SO(3) and lambda positive along the way.
    R_end = sol.y[6:15, -1].reshape(3, 3)
    assert np.max(np.abs(R_end.T @ R_end - np.eye(3))) < 1e-9
    assert sol.y[15].min() > 0


def test_vp_very_near_r_in_within_conditioning(library):
    """0.01 % to 1 % of r_in from the surface.

    There the inputs themselves fix the accuracy: d - r_in carries a relative rounding error
    u r_in / gap (u = 2^-53).  An output growing like gap^-n inherits n times that (first
    order): n = 1 for phi, 2 for grad and pdot, 3 for H, 5 for pddot = eta qbar_dot - H pdot,
    6 for dH/dt = (third derivatives) pdot, 8 for pdddot.  Each output block is compared
    normwise against 32 n u (r_in/gap) -- 32 covering the few dozen roundings of each
    expression -- instead of 1e-12, which the tests above enforce down to 1 % of r_in.
    """
    inp = random_inputs.vp(np.random.default_rng(500), 3000, gap_exponents=(-4.0, -2.0))
    got = _flat(_c_batch(library, "qs_vp", inp))
    ref = numpy_reference("qs_vp", inp)
    obs, p = inp["obstacles"], inp["p"]
    d = np.linalg.norm(p[:, :, None] - obs[:, 0:3, :], axis=1)
    active = (obs[:, 5, :] > 0) & (d < obs[:, 4, :])
    ratio = np.where(active, obs[:, 3, :] / (d - obs[:, 3, :]), 1.0).max(axis=1)
    blocks = {(0, 3): 2, (3, 6): 5, (6, 9): 8, (9, 12): 2, (12, 13): 1, (13, 22): 3, (22, 31): 6}
    for (lo, hi), power in blocks.items():
        bound = 32 * power * 2.0**-53 * np.maximum(1.0, ratio)
        scale = np.maximum(1.0, np.max(np.abs(ref[:, lo:hi]), axis=1))
        err = np.max(np.abs(got[:, lo:hi] - ref[:, lo:hi]), axis=1) / scale
        assert np.all(err <= bound)


def test_constant_disturbance_offset_matches_derivation(library):
    """(1) with a constant delta under the compiled law settles at the derived offset."""
    from quadstep.symbolic import tracking_lyapunov

    resp = tracking_lyapunov.derive_disturbance_response()
    ctrl = library.function("qs_controller")
    m, g, b, k, gamma, alpha, eps = 0.5, 9.81, 2.0, 2.0, 10.0, 6.0, 2.0
    gains = np.array([m, g, b, k, gamma, alpha, eps])
    delta = np.array([0.3, -0.2, 0.4])  # N, wind
    ly = tracking_lyapunov.derive_tracking_lyapunov()
    values = {ly.m: m, ly.b: b, ly.k: k, ly.gamma: gamma, ly.alpha: alpha, ly.eps: eps}
    zero = np.zeros(3)
    xd = [np.array([0.0, 0.0, -1.0]), zero, zero, zero]

    def rhs(t, s):
        R, lam = s[6:15].reshape(3, 3), s[15]
        lamdot, w, _ = ctrl(s[0:3], s[3:6], R, lam, *xd, 0.0, gains)
        S = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        acc = (-lam * R[:, 2] + m * g * np.array([0, 0, 1.0]) + delta) / m
        return np.concatenate([s[3:6], acc, (R @ S).ravel(), [lamdot[0]]])

    s0 = np.concatenate([[0.1, 0.0, -1.0], zero, np.eye(3).ravel(), [m * g]])
    sol = solve_ivp(rhs, (0, 20), s0, method="DOP853", rtol=1e-10, atol=1e-12)
    e_end = sol.y[0:3, -1] - xd[0]
    for i in range(3):
        predicted = float(resp.steady_state[0].subs({**values, resp.delta: delta[i]}))
        assert abs(e_end[i] - predicted) < 1e-7
    assert np.linalg.norm(e_end) > 1e-3  # the offset is not trivially zero


# --- the qs_vp pieces the onboard runtime sums over the active obstacles ---------------------


def _vp_by_pieces(library, inp, suffix=""):
    """(11), (13), (14) as firmware_c's step computes them: qs_vp_obstacle_active selects the
    columns, qs_vp_obstacle_support / qs_vp_obstacle_rate chain the sums over those only (in
    column order, from zero; the rate from the rate_radial coefficients of
    qs_vp_obstacle_support),
    qs_vp_velocity and qs_vp_derivatives combine -- or, where no column is active,
    qs_vp_free.  Returns qs_vp's output layout."""
    p, obs = inp["p"], inp["obstacles"]
    n, n_obs = len(p), obs.shape[2]
    active = []
    for j in range(n_obs):
        is_active, gap = (
            np.asarray(out).reshape(n)
            for out in _c_batch(
                library, "qs_vp_obstacle_active" + suffix, {"p": p, "obstacle": obs[:, :, j]}
            )
        )
        active.append(is_active != 0)
        # The runtime faults where an active obstacle's gap is <= 0 (inside r_in); the
        # inputs keep out of r_in, so every active column is in the support.
        assert np.all(gap[active[-1]] > 0)
    # Sums in the precision of the C code (the runtime's qs_real).
    dt = np.float32 if suffix else np.float64
    phi, grad = np.zeros(n, dt), np.zeros((n, 3), dt)
    # the Hessian sums packed as the pieces take them (lower triangle, HESS_PACKED_INDEX)
    hess, hdp = np.zeros((n, len(HESS_PACKED_INDEX)), dt), np.zeros((n, 3), dt)
    radial: dict[int, np.ndarray] = {}
    with np.errstate(all="ignore"):
        for j in range(n_obs):
            a = active[j]
            sums = {"phi_sum": phi[a], "grad_phi_sum": grad[a], "hess_sum": hess[a]}
            t_phi, t_grad, t_hess, t_radial = _c_batch(
                library,
                "qs_vp_obstacle_support" + suffix,
                {"p": p[a], "obstacle": obs[a, :, j], **sums},
            )
            phi[a] = np.asarray(t_phi).reshape(-1)
            grad[a] = t_grad
            hess[a] = t_hess
            radial[j] = t_radial
        (pdot,) = _c_batch(
            library,
            "qs_vp_velocity" + suffix,
            {"qbar": inp["qbar"], "eta": inp["eta"], "grad_phi": grad},
        )
        for j in range(n_obs):
            a = active[j]
            (hdp[a],) = _c_batch(
                library,
                "qs_vp_obstacle_rate" + suffix,
                {"hess_dot_pdot_sum": hdp[a], "rate_radial": radial[j], "pdot": pdot[a]},
            )
        pddot, pdddot = _c_batch(
            library,
            "qs_vp_derivatives" + suffix,
            {
                "qbar": inp["qbar"],
                "qbar_dot": inp["qbar_dot"],
                "qbar_ddot": inp["qbar_ddot"],
                "eta": inp["eta"],
                "grad_phi": grad,
                "hess": hess,
                "hess_dot_pdot": hdp,
            },
        )
        free = ~np.any(active, axis=0)
        assert 0 < free.mean() < 1  # both paths are exercised
        free_out = _c_batch(
            library,
            "qs_vp_free" + suffix,
            {k: inp[k][free] for k in ("qbar", "qbar_dot", "qbar_ddot", "eta")},
        )
        for full, part in zip((pdot, pddot, pdddot), free_out, strict=True):
            full[free] = part
    return _flat([pdot, pddot, pdddot, grad, phi[:, None], _unpacked(hess)])


def _unpacked(packed: np.ndarray) -> np.ndarray:
    """The symmetric (n, 3, 3) Hessians of packed lower triangles (HESS_PACKED_INDEX)."""
    full = np.zeros((len(packed), 3, 3), packed.dtype)
    for k, (i, j) in enumerate(HESS_PACKED_INDEX):
        full[:, i, j] = full[:, j, i] = packed[:, k]
    return full


def test_vp_pieces_match_independent_numpy(library):
    inp = _inputs("qs_vp", 210)
    got = _vp_by_pieces(library, inp)
    want = numpy_reference("qs_vp", inp)[:, : got.shape[1]]  # all but hess_dot (last)
    assert _rel_err(got, want, "qs_vp_pieces") <= DOUBLE_TOLERANCE


def test_vp_pieces_reproduce_qs_vp_exactly(library):
    """Same derivation, same arithmetic: skipping an inactive column drops an exact zero."""
    for suffix in ("", "_f32"):
        inp = _inputs("qs_vp", 220)
        got = _vp_by_pieces(library, inp, suffix)
        whole = _flat(_c_batch(library, "qs_vp" + suffix, inp)[:-1])  # all but hess_dot
        same = (got == whole) | (np.isnan(got) & np.isnan(whole))
        assert same.all(), f"qs_vp{suffix}: {np.count_nonzero(~same)} entries differ"


def test_vp_pieces_float_within_stated_bound(library):
    inp = _inputs("qs_vp", 12346)
    single, double = _vp_by_pieces(library, inp, "_f32"), _vp_by_pieces(library, inp)
    assert _rel_err(single, double, "qs_vp_pieces") <= FLOAT_BOUNDS["qs_vp"]


def _obstacles_and_points(rng, n, dtype, radius_of, unused_share=0.0):
    """Random obstacle columns and points at ``radius_of(obstacle)`` from their centres, both
    rounded to ``dtype``; a share ``unused_share`` of the columns has gain <= 0 (an unused
    slot), the rest gain > 0."""
    obstacle = np.zeros((n, 6))
    obstacle[:, 0:3] = rng.normal(size=(n, 3))
    obstacle[:, 3] = rng.uniform(0.2, 0.6, n)
    obstacle[:, 4] = obstacle[:, 3] + rng.uniform(0.3, 1.5, n)
    gain = rng.uniform(0.1, 2.0, n)
    if unused_share > 0:
        gain = np.where(rng.random(n) < 1 - unused_share, gain, -rng.random(n))
    obstacle[:, 5] = gain
    obstacle = obstacle.astype(dtype).astype(float)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    p = obstacle[:, 0:3] + radius_of(obstacle)[:, None] * direction
    return obstacle, p.astype(dtype).astype(float)


@pytest.mark.parametrize("suffix", ["", "_f32"])
def test_vp_obstacle_terms_vanish_exactly_where_inactive(library, suffix):
    """Outside the support that qs_vp_obstacle_active reports, every term is exactly 0, down
    to points within a few ulps of r_out; and the support is d < r_out with gain > 0."""
    rng = np.random.default_rng(230)
    n = 20_000
    dtype = np.float32 if suffix else np.float64

    def radius(ob):
        """A quarter within 4 ulps of r_out (either side), the rest across 1.05 r_in..2 r_out."""
        steps = rng.integers(-4, 5, n)
        at_boundary = ob[:, 4].astype(dtype)
        for k in range(4):
            move = np.abs(steps) > k
            toward = np.where(steps > 0, np.inf, -np.inf).astype(dtype)
            at_boundary[move] = np.nextafter(at_boundary[move], toward[move])
        spread = rng.uniform(1.05 * ob[:, 3], 2.0 * ob[:, 4])
        return np.where(rng.random(n) < 0.25, at_boundary.astype(float), spread)

    obstacle, p = _obstacles_and_points(rng, n, dtype, radius, unused_share=0.1)
    args = {"p": p, "obstacle": obstacle}
    active_out, gap = _c_batch(library, "qs_vp_obstacle_active" + suffix, args)
    active = np.asarray(active_out).reshape(n)
    assert set(np.unique(active)) <= {0.0, 1.0}
    inactive = active == 0
    assert 0.2 < inactive.mean() < 0.9  # both sides are exercised
    zero_sums = {"phi_sum": np.zeros(n), "grad_phi_sum": np.zeros((n, 3))}
    zero_sums["hess_sum"] = np.zeros((n, 3, 3))
    phi, grad, hess, radial = _c_batch(library, "qs_vp_obstacle" + suffix, {**args, **zero_sums})
    (hdot,) = _c_batch(
        library,
        "qs_vp_obstacle_rate" + suffix,
        {
            "hess_dot_pdot_sum": np.zeros((n, 3)),
            "rate_radial": radial,
            "pdot": rng.normal(size=(n, 3)),
        },
    )
    for out in (phi, grad, hess, radial, hdot):
        flat = np.asarray(out).reshape(n, -1)
        assert np.all(flat[inactive] == 0.0)
    # Independent predicate (numpy's norm may differ by an ulp right at r_out: skip those).
    d = np.linalg.norm(p - obstacle[:, 0:3], axis=1)
    clear = np.abs(d - obstacle[:, 4]) > 8 * np.finfo(dtype).eps * obstacle[:, 4]
    expected = (obstacle[:, 5] > 0) & (d < obstacle[:, 4])
    assert np.array_equal((active == 1)[clear], expected[clear])
    # The clearance d - r_in (the runtime's VP step limit), to a few roundings of d.
    gap_err = np.abs(np.asarray(gap).reshape(n) - (d - obstacle[:, 3]))
    assert np.all(gap_err <= 4 * np.finfo(dtype).eps * (d + obstacle[:, 3]))


def test_negative_gain_is_an_unused_slot_in_the_oracle_as_in_the_code(library):
    """gain <= 0 marks an unused slot (qs_vp's header): the generated code and the numpy
    oracle both give no potential for a negative gain, where the formula would attract."""
    column = np.array([[0.0], [0.0], [0.0], [0.5], [1.5], [-1.0]])  # p_o, r_in, r_out, gain
    p = np.array([1.0, 0.0, 0.0])  # inside r_out
    phi, grad, hess = paper_numpy.potential(p, column)
    assert phi == 0.0 and not grad.any() and not hess.any()
    active, _gap = _c_batch(library, "qs_vp_obstacle_active", {"p": p[None], "obstacle": column.T})
    assert np.asarray(active).item() == 0.0
    # and a positive gain there is active in both (the case is inside the support)
    column[5, 0] = 1.0
    active, _gap = _c_batch(library, "qs_vp_obstacle_active", {"p": p[None], "obstacle": column.T})
    assert np.asarray(active).item() == 1.0 and paper_numpy.potential(p, column)[0] > 0.0


@pytest.mark.parametrize("suffix", ["", "_f32"])
def test_vp_obstacle_support_is_qs_vp_obstacle_in_the_support(library, suffix):
    """In the support that qs_vp_obstacle_active reports (active, gap > 0), the select-free
    qs_vp_obstacle_support computes the value of qs_vp_obstacle: every output, with non-zero
    running sums, across the band and within a few ulps of r_in and r_out."""
    rng = np.random.default_rng(231)
    n = 20_000
    dtype = np.float32 if suffix else np.float64
    eps = np.finfo(dtype).eps

    def radius(ob):
        band = rng.uniform(ob[:, 3], ob[:, 4])
        edge = np.where(rng.random(n) < 0.5, ob[:, 3], ob[:, 4])
        near = edge * (1 + rng.integers(-6, 7, n) * eps)
        return np.where(rng.random(n) < 0.3, near, band)

    obstacle, p = _obstacles_and_points(rng, n, dtype, radius)
    args = {"p": p, "obstacle": obstacle}
    active, gap = (
        np.asarray(out).reshape(n)
        for out in _c_batch(library, "qs_vp_obstacle_active" + suffix, args)
    )
    support = (active == 1) & (gap > 0)
    assert 0.5 < support.mean() < 0.95  # both edges are crossed
    hess_sum = rng.normal(size=(n, 3, 3))
    hess_sum = hess_sum + hess_sum.transpose(0, 2, 1)  # running sums of Hessians: symmetric
    sums = {
        "phi_sum": rng.normal(size=n),
        "grad_phi_sum": rng.normal(size=(n, 3)),
        "hess_sum": hess_sum,
    }
    inside = {k: v[support] for k, v in {**args, **sums}.items()}
    whole = list(_c_batch(library, "qs_vp_obstacle" + suffix, inside))
    # the support's piece takes and gives the Hessian sum packed (its lower triangle)
    rows, cols = np.array(HESS_PACKED_INDEX).T
    packed = {**inside, "hess_sum": inside["hess_sum"][:, rows, cols]}
    pieces = list(_c_batch(library, "qs_vp_obstacle_support" + suffix, packed))
    pieces[2] = _unpacked(np.asarray(pieces[2]).reshape(len(pieces[2]), -1))
    whole[2] = np.asarray(whole[2]).reshape(len(whole[2]), 3, 3)
    for w, g in zip(whole, pieces, strict=True):
        w, g = np.asarray(w).reshape(len(w), -1), np.asarray(g).reshape(len(g), -1)
        # Within ulps of r_in, sigma can round to 1 with gap > 0: +inf or NaN in both.
        assert np.isfinite(w).mean() > 0.99 and np.array_equal(w, g, equal_nan=True)


@pytest.mark.parametrize("suffix", ["", "_f32"])
def test_vp_obstacle_gap_sign_is_the_inside_region(library, suffix):
    """The runtime's test of the inside region, gap = d - r_in <= 0, is the potential's own
    condition d <= r_in on the same d, at points within a few ulps of r_in on either side.

    d is recomputed here in the precision of the C code with the same operations
    (sqrt((dx0^2 + dx1^2) + dx2^2)), which the exact gap == d - r_in confirms; where
    d <= r_in, qs_vp_obstacle reports the inside region's +inf."""
    rng = np.random.default_rng(232)
    n = 20_000
    dtype = np.float32 if suffix else np.float64
    eps = np.finfo(dtype).eps
    obstacle, p = _obstacles_and_points(
        rng, n, dtype, lambda ob: ob[:, 3] * (1 + rng.integers(-6, 7, n) * eps)
    )
    args = {"p": p, "obstacle": obstacle}
    active, gap = (
        np.asarray(out).reshape(n)
        for out in _c_batch(library, "qs_vp_obstacle_active" + suffix, args)
    )
    assert np.all(active == 1)
    dx = p.astype(dtype) - obstacle[:, 0:3].astype(dtype)
    d = np.sqrt((dx[:, 0] * dx[:, 0] + dx[:, 1] * dx[:, 1]) + dx[:, 2] * dx[:, 2])
    r_in = obstacle[:, 3].astype(dtype)
    assert np.array_equal(gap.astype(dtype), d - r_in)
    inside = d <= r_in
    assert 0.2 < inside.mean() < 0.8  # both sides of r_in are exercised
    assert np.array_equal(gap <= 0, inside)
    zero_sums = {"phi_sum": np.zeros(n), "grad_phi_sum": np.zeros((n, 3))}
    zero_sums["hess_sum"] = np.zeros((n, 3, 3))
    phi = np.asarray(_c_batch(library, "qs_vp_obstacle" + suffix, {**args, **zero_sums})[0])
    assert np.all(np.isposinf(phi.reshape(n)[inside]))


@pytest.mark.parametrize("suffix", ["", "_f32"])
def test_filter_transition_then_apply_is_filter_step_exactly(library, suffix):
    """The runtime keeps qs_filter_transition's exp(A dt) for a fixed dt and applies it with
    qs_filter_apply: bit for bit what qs_filter_step computes (same SX)."""
    inp = _inputs("qs_filter_step", 240)
    (transition,) = _c_batch(
        library, "qs_filter_transition" + suffix, {"bp": inp["bp"], "dt": inp["dt"]}
    )
    applied = _c_batch(
        library,
        "qs_filter_apply" + suffix,
        {**{k: inp[k] for k in ("qbar", "qbar_dot", "q")}, "transition": transition},
    )
    whole = _c_batch(library, "qs_filter_step" + suffix, inp)[0:2]
    for got, want in zip(applied, whole, strict=True):
        assert np.array_equal(np.asarray(got), np.asarray(want))
    # exp(A dt) against the closed form of the critically damped companion matrix
    bp, h = np.asarray(inp["bp"]).reshape(-1), np.asarray(inp["dt"]).reshape(-1)
    e = np.exp(-bp * h)
    closed = np.stack(
        [e * (1 + bp * h), -(bp**2) * h * e, h * e, e * (1 - bp * h)], axis=1
    )  # column-major [[T00, T01], [T10, T11]]
    got_t = np.asarray(transition).transpose(0, 2, 1).reshape(len(bp), 4)
    eps = np.finfo(np.float32 if suffix else np.float64).eps
    # a few roundings (of bp and dt too, in float) relative to max(1, |T_ij|)
    assert np.all(np.abs(got_t - closed) <= 32 * eps * np.maximum(1.0, np.abs(closed)))
