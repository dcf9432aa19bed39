"""quadstep.sim: the C simulation core (plant, device, mocap, network replay) and the
experiments built on it (Fig. 1, passivity attack, Theorem 1 tracking).

The onboard and master runtimes inside the core are the firmware_c code, tested on its own
in firmware_test.py; here the models around it are checked against independent references
(scipy's solve_ivp, closed forms, the arrival schedules) and the experiments for their
physical claims.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from quadstep.sim import cli, core, experiments, network, sweep
from quadstep.sim import scenarios as sc
from scipy.integrate import solve_ivp

from quadstep import config as qconfig

CONFIG = qconfig.load(core.REPO_CONFIG)


@pytest.fixture(scope="module")
def sim() -> core.SimCore:
    return core.load_core("float")


def _skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


# --------------------------------------------------------------------------------------
# plant (1)-(2)
# --------------------------------------------------------------------------------------


def _gusts(seed: int, n: int = 4):
    rng = np.random.default_rng(seed)
    omega = 2 * np.pi * rng.uniform(0.2, 2.0, n)
    amp = rng.uniform(0.0, 0.3, (n, 3))
    phase = rng.uniform(0, 2 * np.pi, (n, 3))
    return omega, amp, phase


def _delta(t, wind, omega, amp, phase):
    return np.asarray(wind) + np.sum(amp * np.sin(omega[:, None] * t + phase), axis=0)


def _reference_flight(m, g, wind, gusts, lam, w, dt, block, x0, v0, R0, tau=0.0):
    """solve_ivp of (1)-(2) (plus the rate lag when tau > 0), input held per block."""
    omega, amp, phase = gusts

    def rhs(t, s, lam_k, w_k):
        R = s[6:15].reshape(3, 3)
        w_act = s[15:18] if tau > 0 else w_k
        acc = -lam_k / m * R[:, 2] + np.array([0, 0, g]) + _delta(t, wind, omega, amp, phase) / m
        dR = R @ _skew(w_act)
        dw = (w_k - s[15:18]) / tau if tau > 0 else np.zeros(3)
        return np.concatenate([s[3:6], acc, dR.ravel(), dw])

    s = np.concatenate([x0, v0, np.asarray(R0).ravel(), np.zeros(3)])
    out = [s]
    n = len(lam)
    for k0 in range(0, n, block):
        t0 = k0 * dt
        ts = t0 + dt * np.arange(1, min(block, n - k0) + 1)
        sol = solve_ivp(
            rhs,
            (t0, ts[-1]),
            s,
            args=(lam[k0], w[k0]),
            t_eval=ts,
            rtol=1e-12,
            atol=1e-13,
            method="DOP853",
        )
        out.extend(sol.y.T)
        s = sol.y[:, -1]
    return np.array(out)


@pytest.mark.parametrize("tau", [0.0, 0.03])
def test_plant_matches_solve_ivp_and_keeps_R_on_SO3(sim, tau):
    m, g, dt, block, n = 0.5, 9.81, 1e-3, 20, 1200
    rng = np.random.default_rng(3)
    lam = np.repeat(m * g * rng.uniform(0.7, 1.3, n // block), block)
    w = np.repeat(rng.uniform(-1.5, 1.5, (n // block, 3)), block, axis=0)
    gusts = _gusts(1)
    wind = (0.1, -0.05, 0.02)
    params = sim.plant_params(m, g, tau, wind, *gusts)
    R0 = np.eye(3)
    got = sim.plant_steps(params, [0, 0, -1], [0.1, 0, 0], R0, lam, w, dt)
    ref = _reference_flight(
        m, g, wind, gusts, lam, w, dt, block, np.array([0, 0, -1.0]), np.array([0.1, 0, 0]), R0, tau
    )
    x_err = np.abs(got["x"] - ref[:, 0:3]).max()
    v_err = np.abs(got["v"] - ref[:, 3:6]).max()
    R_err = np.abs(got["R"] - ref[:, 6:15].reshape(-1, 3, 3)).max()
    if tau == 0.0:
        # R by the exact exponential, translation RK4 with exact R at the stages
        assert x_err < 1e-10 and v_err < 1e-9 and R_err < 1e-11, (x_err, v_err, R_err)
    else:
        # the lagged rate changes direction within a tick: exp(S(integral w)) is O(h^2)
        assert x_err < 1e-6 and v_err < 1e-5 and R_err < 1e-5, (x_err, v_err, R_err)
        assert np.abs(got["w_act"] - ref[:, 15:18]).max() < 1e-10
    RtR = np.einsum("nji,njk->nik", got["R"], got["R"])
    assert np.abs(RtR - np.eye(3)).max() < 1e-14
    assert np.all(np.linalg.det(got["R"]) > 0)


def test_R_stays_orthonormal_over_long_fast_rotation(sim):
    n = 20000
    w = np.tile([2.0, -3.0, 1.0], (n, 1)) + 0.5 * np.sin(np.arange(n)[:, None] * [0.01, 0.02, 0.03])
    params = sim.plant_params(0.5, 9.81)
    got = sim.plant_steps(params, [0, 0, 0], [0, 0, 0], np.eye(3), np.full(n, 4.9), w, 1e-3)
    RtR = np.einsum("nji,njk->nik", got["R"], got["R"])
    assert np.abs(RtR - np.eye(3)).max() < 1e-14


def test_rodrigues_matches_expm(sim):
    from scipy.linalg import expm

    E = sim.ffi.new("double[9]")
    th = sim.ffi.new("double[3]")
    rng = np.random.default_rng(0)
    for v in [*rng.normal(size=(20, 3)), [1e-6, 0, 2e-6], [0, 0, 0], [3.0, 0.0, 0.0]]:
        th[0], th[1], th[2] = v
        sim.lib.qs_sim_rodrigues(th, E)
        got = np.array(list(E)).reshape(3, 3, order="F")
        assert np.abs(got - expm(_skew(v))).max() < 1e-14


# --------------------------------------------------------------------------------------
# master device
# --------------------------------------------------------------------------------------


def test_device_matches_closed_form(sim):
    M, D, dt, n = 0.08, 1.2, 1e-3, 2000
    F = np.array([0.5, -0.3, 0.2])
    q, qd = sim.device_steps([M] * 3, [D] * 3, [1.0] * 3, 2000.0, 5.0, np.tile(F, (n, 1)), dt)
    t = np.arange(n + 1) * dt
    a = D / M
    q_ref = np.outer(t, F / D) - np.outer(1 - np.exp(-a * t), F * M / D**2)
    qd_ref = np.outer(1 - np.exp(-a * t), F / D)
    # RK4 on the stable linear mode: local error x^5/120 (x = D h / M = 0.015) of the
    # remaining velocity change, summed over the decay: at most about x^4/120 of F/D
    bound = (a * dt) ** 4 / 60
    assert np.abs(qd - qd_ref).max() < bound * np.abs(F / D).max()
    assert np.abs(q - q_ref).max() < bound * np.abs(F * M / D**2).max()


def test_device_wall_is_a_passive_spring_damper(sim):
    M, D, k_w, b_w, lim, dt, n = 0.08, 1.2, 2000.0, 5.0, 0.05, 1e-3, 3000
    F = np.array([1.0, 0.0, 0.0])
    q, qd = sim.device_steps([M] * 3, [D] * 3, [lim] * 3, k_w, b_w, np.tile(F, (n, 1)), dt)
    # pushed against the wall, it settles at the penetration F/k_w
    assert q[-1, 0] == pytest.approx(lim + F[0] / k_w, rel=1e-6)
    # released from inside the wall, it is pushed out and never gains energy
    q, qd = sim.device_steps(
        [M] * 3, [D] * 3, [lim] * 3, k_w, b_w, np.zeros((n, 3)), dt, q0=[lim + 0.01, 0, 0]
    )
    pen = np.maximum(q[:, 0] - lim, 0.0)
    energy = 0.5 * M * qd[:, 0] ** 2 + 0.5 * k_w * pen**2
    assert np.all(np.diff(energy) <= 1e-12)
    assert q[-1, 0] < lim


# --------------------------------------------------------------------------------------
# full loop: mocap, network replay
# --------------------------------------------------------------------------------------


def _short(duration=3.0, **changes):
    return sc.fig1_scenario(duration=duration, **changes)


def test_mocap_latency_and_noise(sim):
    mocap = sc.MocapModel(
        rate_hz=100.0, latency_s=0.017, sigma_x=2e-3, sigma_v=2e-2, sigma_att=math.radians(1.0)
    )
    run = sc.run_teleop(CONFIG, _short(duration=6.0, mocap=mocap), seed=5, core=sim)
    log, div, lat = run.log, 10, 17
    n = np.arange(len(log["t"]))
    steps = n % run.control_div == 0
    steps &= n > 100
    meas_tick = log["meas_tick"][steps].astype(np.int64)
    expected = ((n[steps] - lat) // div) * div  # newest sample with sample + latency <= n
    assert np.array_equal(meas_tick, expected)
    age = n[steps] - meas_tick
    assert age.min() >= lat and age.max() <= lat + div - 1
    # the noise: measured minus true state at the sample tick
    ex = log["x_meas"][steps] - log["x"][meas_tick]
    ev = log["xdot_meas"][steps] - log["xdot"][meas_tick]
    for err, sigma in ((ex, 2e-3), (ev, 2e-2)):
        assert np.abs(err.mean(axis=0)).max() < 4 * sigma / np.sqrt(len(err))
        assert err.std(axis=0) == pytest.approx(np.full(3, sigma), rel=0.1)
    R_true = log["R"][meas_tick]
    R_meas = log["R_meas"][steps]
    E = np.einsum("nji,njk->nik", R_true, R_meas)  # R_true^T R_meas = exp(S(theta))
    theta = (
        np.stack(
            [E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], axis=1
        )
        / 2
    )
    assert theta.std(axis=0) == pytest.approx(np.full(3, math.radians(1.0)), rel=0.1)
    assert np.abs(np.einsum("nji,njk->nik", R_meas, R_meas) - np.eye(3)).max() < 1e-14


def test_core_randn_is_standard_normal(sim):
    z = sim.randn(42, 200000)
    assert abs(z.mean()) < 0.01 and z.std() == pytest.approx(1.0, abs=0.01)
    assert np.array_equal(z, sim.randn(42, 200000))


def _expected_acceptance(packets: np.ndarray) -> np.ndarray:
    """A receiver that accepts a packet iff its index exceeds every accepted one."""
    out, last = np.zeros(len(packets), bool), -1
    for i, p in enumerate(packets):
        if p > last:
            out[i], last = True, p
    return out


def _arrival_ticks(sched, send_div: int, dt: float, n_ticks: int):
    """The spec's delivery rule, by a search on the tick grid (not the core's ``ceil``
    formula, :func:`quadstep.sim.scenarios._arrivals`): a packet is delivered at the first
    tick ``k`` whose time ``k dt`` is at or after its arrival (to 1e-9 of a tick) and after
    its send tick; delivery order by tick, stable.  Returns (packet, tick) of those
    delivered before ``n_ticks``."""
    grid = np.arange(n_ticks + 1) * dt  # tick times, one past the end
    first = np.searchsorted(grid, sched.arrival - 1e-9 * dt, side="left")
    tick = np.maximum(first, sched.packet * send_div + 1)
    order = np.argsort(tick, kind="stable")
    pkt, tick = sched.packet[order], tick[order]
    keep = tick < n_ticks
    return pkt[keep], tick[keep]


def test_arrival_ticks_stay_exact_hours_into_a_run_and_a_dead_link_delivers_nothing(sim):
    """A 40 ms delay at 1 kHz is 40 ticks at any time: with an absolute 1e-9-tick allowance
    for the rounding of arrival / dt, packets sent after 2.3 h arrived one tick late (the
    quotient's rounding grows with the time).  And a delay so long it overflowed int64
    ticks (1e17 s) made a dead link perfect: delivered one tick after the send."""
    dt, div = 1e-3, 10
    pkt = np.arange(819_204, 819_204 + 2000, dtype=np.int64)  # sends from 8192.04 s on
    sched = network.Schedule(pkt, pkt * div * dt + 0.04, len(pkt), 0, 0)
    got_pkt, got_tick = sc._arrivals(sched, div, dt)
    np.testing.assert_array_equal(got_pkt, pkt)
    np.testing.assert_array_equal(got_tick, pkt * div + 40)
    dead = network.LinkModel(delay=1e17)
    net = sc.NetworkModel(uplink=dead, downlink=dead, cmd_rate_hz=100.0)
    run = sc.run_teleop(CONFIG, _short(duration=0.5, network=net), seed=0, core=sim)
    assert run.result["cmd_delivered"] == 0 and run.result["fb_delivered"] == 0


def test_core_refuses_paired_arrays_of_different_lengths(sim):
    """C reads n entries of each paired array: a tick array shorter than its packet array
    was read past its end (a review's probe delivered ticks it was never given)."""
    none = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
    short = (np.array([5, 6, 7]), np.array([51]))
    with pytest.raises(
        ValueError, match=r"cmd_arrivals: packet and tick arrays .* \(3,\) and \(1,\)"
    ):
        sim.run(
            sim.ffi.new("qs_sim_config_t*"), n_cmd=8, n_fb=0, cmd_arrivals=short,
            fb_arrivals=none, segments=None, log_rows=1,
        )  # fmt: skip
    cfg = sim.ffi.new("qs_sim_config_t*")
    segments = (np.array([0, 100, 200]), np.array([0, 1, 2], dtype=np.int32), np.zeros((1, 3)))
    with pytest.raises(
        ValueError, match=r"segments: .* must agree, got shapes \(3,\), \(3,\), \(1, 3\)"
    ):
        sim.run(
            cfg, n_cmd=0, n_fb=0, cmd_arrivals=none, fb_arrivals=none, segments=segments,
            log_rows=1,
        )  # fmt: skip


def test_network_delivery_matches_schedule(sim):
    link = network.LinkModel(
        delay=0.03,
        jitter=0.04,
        loss=0.1,
        burst_enter=0.05,
        burst_exit=0.3,
        duplicate=0.1,
        reorder=0.1,
        reorder_delay=0.05,
    )
    net = sc.NetworkModel(uplink=link, downlink=link, cmd_rate_hz=100.0)
    run = sc.run_teleop(CONFIG, _short(duration=4.0, network=net), seed=11, core=sim)
    cr, res, dt = run.core_run, run.result, run.dt
    n_ticks = len(run.log["t"])
    for name, div, status, ok in (
        ("uplink", 10, cr.cmd_status, 0),
        ("downlink", run.control_div, cr.fb_status, 0),
    ):
        sched = run.schedules[name]
        pkt, _ = _arrival_ticks(sched, div, dt, n_ticks)
        assert len(status) == len(pkt)
        assert sched.lost > 0 and sched.duplicated > 0  # the link did impair
        accepted = _expected_acceptance(pkt)
        assert np.array_equal(status == ok, accepted), name
        prefix = "cmd" if name == "uplink" else "fb"
        assert res[f"{prefix}_delivered"] == len(pkt)
        assert res[f"{prefix}_accepted"] == accepted.sum()
        assert res[f"{prefix}_stale"] == (~accepted).sum()
    # packets kept with their send ticks (seq = index + 1)
    assert np.array_equal(cr.cmd_send_tick, np.arange(len(cr.cmd_q)) * 10)
    assert np.array_equal(cr.fb_send_tick, np.arange(len(cr.fb_y)) * run.control_div)
    # onboard side: the runtime's own stale check reported QS_ERR_STALE
    assert set(np.unique(cr.cmd_status)) <= {0, int(sim.lib.QS_ERR_STALE)}
    # content: y_recv at the master is the y of the newest accepted packet
    pkt, tick = _arrival_ticks(run.schedules["downlink"], run.control_div, dt, n_ticks)
    acc = _expected_acceptance(pkt)
    pkt, tick = pkt[acc], tick[acc]
    rows = np.arange(n_ticks)
    idx = np.searchsorted(tick, rows, side="right") - 1  # last accepted at a tick <= row
    have = idx >= 0
    # delivered after the master step of its tick: visible from that tick's row on
    assert np.array_equal(run.log["y_recv"][have], cr.fb_y[pkt[idx[have]]])
    assert np.all(run.log["y_recv"][~have] == 0.0)
    # each packet is the y the onboard sent at its step
    assert np.array_equal(cr.fb_y, run.log["y"][:: run.control_div])
    # onboard side: q_used is the newest accepted command (no timeout in this run)
    assert res["timeout_steps"] == 0
    pkt, tick = _arrival_ticks(run.schedules["uplink"], 10, dt, n_ticks)
    acc = _expected_acceptance(pkt)
    pkt, tick = pkt[acc], tick[acc]
    steps = np.arange(0, n_ticks, run.control_div)
    idx = np.searchsorted(tick, steps, side="right") - 1
    have = idx >= 0
    want = cr.cmd_q[pkt[idx[have]]].astype(np.float32).astype(float)
    assert np.array_equal(run.log["q_used"][steps[have]], want)


def test_schedule_inconsistency_is_refused(sim):
    run = sc.run_teleop(CONFIG, _short(duration=0.2), seed=0, core=sim)
    assert run.result["status"] == 0
    none = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    segments = (np.array([0]), np.array([0]), np.zeros((1, 3)))
    kw = dict(n_cmd=20, n_fb=40, fb_arrivals=none, segments=segments, log_rows=0)
    ok = (np.array([5], np.int64), np.array([51], np.int64))  # packet 5 is sent at tick 50
    assert sim.run(cfg_from_run(sim, run), cmd_arrivals=ok, **kw).result["cmd_accepted"] == 1
    for bad in (
        (np.array([5], np.int64), np.array([50], np.int64)),  # arrives when it is sent
        (np.array([5, 6], np.int64), np.array([80, 70], np.int64)),  # unsorted
    ):
        with pytest.raises(core.SimError, match="arrival"):
            sim.run(cfg_from_run(sim, run), cmd_arrivals=bad, **kw)


def cfg_from_run(sim, run):
    """A qs_sim_config_t for a 0.2 s teleoperation run with run's firmware configs."""
    cfg = sim.new_config()
    cfg.dt, cfg.n_ticks, cfg.control_div, cfg.cmd_div = 1e-3, 200, 5, 10
    cfg.mocap_div, cfg.mocap_latency, cfg.log_div = 5, 0, 1
    cfg.mode = int(sim.lib.QS_SIM_MODE_TELEOP)
    cfg.plant = sim.plant_params(CONFIG.m, CONFIG.g)[0]
    cfg.x0[2] = -1.0
    for i in range(9):
        cfg.R0[i] = 1.0 if i in (0, 4, 8) else 0.0
    cfg.onboard = sim.firmware.onboard_config_struct(run.onboard_config)[0]
    cfg.master = sim.firmware.master_config_struct(run.master_config)[0]
    for i in range(3):
        cfg.device.M[i], cfg.device.D[i], cfg.device.q_lim[i] = 0.08, 1.2, 0.08
        cfg.tau_max[i] = 3.3
    return cfg


def test_runs_are_reproducible_from_the_seed(sim):
    a = sc.run_teleop(CONFIG, _short(duration=2.0), seed=7, core=sim)
    b = sc.run_teleop(CONFIG, _short(duration=2.0), seed=7, core=sim)
    c = sc.run_teleop(CONFIG, _short(duration=2.0), seed=8, core=sim)
    assert all(np.array_equal(a.log[k], b.log[k]) for k in a.log)
    assert not np.array_equal(a.log["x"], c.log["x"])


# --------------------------------------------------------------------------------------
# experiments
# --------------------------------------------------------------------------------------


def test_fig1_runs_writes_files_and_is_sane(tmp_path, capsys, record_property):
    out = tmp_path / "fig1"
    assert cli.main(["fig1", "--out", str(out), "--seed", "0"]) == 0
    names = {p.name for p in out.iterdir()}
    for f in (
        "positions",
        "topview",
        "obstacle_distance",
        "haptics",
        "reservoir",
        "inputs",
        "overview",
    ):
        assert f"fig1_{f}.png" in names
    assert "fig1_signals.csv" in names and "metrics.json" in names
    m = json.loads((out / "metrics.json").read_text())
    assert m["min_obstacle_clearance_m"] > 0.3  # the VP never inside r_in, a margin left
    assert m["min_uav_clearance_m"] > 0.3
    assert m["passivity_min_J"] >= m["passivity_bound_J"]
    assert m["passivity_bound_J"] == pytest.approx(-CONFIG.E0)  # device at rest at q = 0
    assert 0.0 < m["tracking_rms_m"] < 0.1
    assert m["lambda_min_N"] > 0.5 * CONFIG.m * CONFIG.g
    assert m["onboard_faults"] == 0 and m["law_invalid_steps"] == 0
    assert m["cmd_stale"] > 0 and m["fb_stale"] > 0  # the link reordered and duplicated
    header = (out / "fig1_signals.csv").read_text().splitlines()[0].split(",")
    assert {"t", "x_0", "p_0", "vp_clear", "f_h_0", "E", "lam", "w_2"} <= set(header)
    # the phases of Fig. 1: velocity perception, obstacle perception, velocity again
    run = experiments.run_fig1(seed=0)
    t, log = run.log["t"], run.log
    obstacle = np.linalg.norm(log["grad_phi"], axis=1) > np.linalg.norm(log["xdot_meas"], axis=1)
    assert not obstacle[(t > 2) & (t < 4)].any()
    assert obstacle[(t > 5.5) & (t < 8)].all()
    assert not obstacle[t > 9.5].any()
    speed = np.linalg.norm(log["xdot"], axis=1)
    assert speed[(t > 2.5) & (t < 4)].min() > 0.3 and speed[(t > 6) & (t < 8)].max() < 0.1
    rtf = run.metrics["realtime_factor"]
    record_property("fig1_realtime_factor", rtf)
    with capsys.disabled():
        print(
            f"\n[sim] fig1 realtime factor {rtf:.0f}x (C core "
            f"{run.metrics['core_realtime_factor']:.0f}x)"
        )
    # printed for the log only: the speed target (>= 50x on one core) is bench/bench_sim.py's


def test_adversarial_operator_is_bounded_by_pspm_only():
    runs = experiments.run_adversarial(seed=1)
    on, off = runs["pspm_on"].metrics, runs["pspm_off"].metrics
    assert on["passivity_min_J"] >= on["passivity_bound_J"]
    assert on["pspm_projections"] > 0
    # without PSPM the same operator extracts several times the bound
    assert off["passivity_min_J"] < 3 * off["passivity_bound_J"]


def test_pspm_off_matches_pspm_on_while_pspm_is_inactive(sim):
    a = sc.run_teleop(CONFIG, _short(duration=2.0), seed=2, core=sim)
    b = sc.run_teleop(CONFIG, _short(duration=2.0, pspm_off=True), seed=2, core=sim)
    assert a.metrics["pspm_projections"] == 0
    assert np.abs(a.log["tau"] - b.log["tau"]).max() < 1e-6
    assert np.abs(a.log["q"] - b.log["q"]).max() < 1e-7


@pytest.mark.parametrize("trajectory", ["circle", "figure8"])
def test_tracking_converges_at_least_at_the_guaranteed_rate(trajectory):
    run = experiments.run_tracking(trajectory=trajectory)
    m = run.metrics
    assert m["bound_holds"]  # V2(t) <= V2(0) exp(-c t) along the decay
    assert m["measured_rate_V2"] >= m["guaranteed_rate_V2"]
    assert m["measured_rate_V2"] == pytest.approx(m["eigen_rate_V2"], rel=0.1)
    assert m["final_error_m"] < 1e-3 * m["initial_error_m"]
    assert m["lambda_min_N"] > 0


def test_tracking_rate_of_a_run_too_short_to_level_off_is_fitted_over_the_whole_run():
    """A 1 s run ends mid-decay: its last quarter is no floor, so the fit spans the run (it
    stopped after 10 ms, 3 samples, at the "floor" 20 x median(last quarter) > V2(0)).  The
    minimum rate over the decay is then the one the 10 s run finds in the same first second
    (the runs are the same up to 1 s), and the fitted rate is near the slowest eigenvalue's."""
    short = experiments.run_tracking(duration=1.0).metrics
    full = experiments.run_tracking(duration=10.0).metrics
    assert not short["floor_reached"] and full["floor_reached"]
    assert short["fit_window_s"][1] >= 0.95
    assert short["min_rate_V2"] == pytest.approx(full["min_rate_V2"], rel=1e-9)
    assert short["measured_rate_V2"] == pytest.approx(short["eigen_rate_V2"], rel=0.1)


def test_double_build_runs_fig1_close_to_float():
    f = sc.run_teleop(CONFIG, _short(duration=3.0), seed=0, precision="float")
    d = sc.run_teleop(CONFIG, _short(duration=3.0), seed=0, precision="double")
    assert np.abs(f.log["x"] - d.log["x"]).max() < 1e-3
    assert d.metrics["onboard_faults"] == 0


def test_cli_track_and_bad_config(tmp_path, capsys):
    assert cli.main(["track", "--trajectory", "figure8", "--duration", "6"]) == 0
    assert "measured_rate_V2" in capsys.readouterr().out
    # runs too long to count or to log are refused, named, before any allocation (were
    # a MemoryError or an int32 OverflowError traceback)
    assert cli.main(["track", "--duration", "3e6"]) == 2
    assert "more than the simulation counts (2147483647)" in capsys.readouterr().err
    assert cli.main(["track", "--duration", "2e6"]) == 2
    assert "GiB log, more than 2 GiB: shorten the run" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[uav]\nm = 1\n")
    assert cli.main(["fig1", "--out", str(tmp_path / "x"), "--config", str(bad)]) == 2
    # a configuration the runtime refuses (more obstacles than QS_MAX_OBSTACLES): exit 2, named
    text = Path(core.REPO_CONFIG).read_text()
    block = text[text.index("[[obstacle]]") : text.index("[link]")]
    many = tmp_path / "many.toml"
    many.write_text(text.replace("[link]", block * 4 + "[link]", 1))
    capsys.readouterr()
    assert cli.main(["fig1", "--out", str(tmp_path / "y"), "--config", str(many)]) == 2
    assert "5 obstacles configured, more than the runtime's" in capsys.readouterr().err
    # gains the onboard init refuses: named with the bound they break, as check-gains does
    gains = tmp_path / "eps9.toml"
    gains.write_text(text.replace("b = 2.0 ", "b = 4.0 ", 1).replace("eps = 2.0", "eps = 9.0", 1))
    assert cli.main(["fig1", "--out", str(tmp_path / "z"), "--config", str(gains)]) == 2
    assert "(6) fails: eps = 9 is not below b/m = 8" in capsys.readouterr().err
    # track flies the controller without the onboard init: the same gains were a ValueError
    # traceback from its metrics after the run
    assert cli.main(["track", "--duration", "1", "--config", str(gains)]) == 2
    err = capsys.readouterr().err
    assert "no guaranteed rate of Theorem 1" in err and "(6) fails: eps = 9" in err
    assert "Traceback" not in err
    # P2 > 0 but Q2 not (eps between b/m and the P bound): c < 0, and the run's "bound" was
    # met by any decay at all
    q2 = tmp_path / "eps45.toml"
    q2.write_text(text.replace("eps = 2.0", "eps = 4.5", 1))
    assert cli.main(["track", "--duration", "1", "--config", str(q2)]) == 2
    err = capsys.readouterr().err
    assert "c = -2.047 1/s is not positive" in err and "(6) fails: eps = 4.5" in err
    # a tick rate ([master] rate_hz) the control rate does not divide: exit 2, named, for
    # every teleoperation command (it was a ValueError traceback)
    for rate, needle in (
        (
            "1500.0",
            "rate_hz (the tick rate) = 1500 Hz is not an integer multiple of the "
            "control rate 200 Hz",
        ),
        ("150.0", "control rate = 200 Hz must be finite, > 0 and <= [master] rate_hz"),
    ):
        odd = tmp_path / f"rate{rate}.toml"
        odd.write_text(text.replace("rate_hz = 1000.0", f"rate_hz = {rate}", 1))
        for command in ("fig1", "adversarial"):
            assert cli.main([command, "--out", str(tmp_path / "r"), "--config", str(odd)]) == 2
            assert needle in capsys.readouterr().err
    # arguments outside their bounds: argparse's exit 2, naming the bound
    for argv, needle in (
        (["track", "--duration", "0.002"], "--duration: must be finite and >= 0.5 s"),
        (["track", "--duration", "nan"], "--duration: must be finite and >= 0.5 s"),
        (["track", "--seed", "-1"], "--seed: must be >= 0"),
        (["adversarial", "--push", "-0.05"], "--push: must be finite and >= 0"),
        (["adversarial", "--push", "nan"], "--push: must be finite and >= 0"),
        (["adversarial", "--push", "inf"], "--push: must be finite and >= 0"),
    ):
        with pytest.raises(SystemExit) as exc:
            cli.main(argv)
        assert exc.value.code == 2 and needle in capsys.readouterr().err


def test_cli_refuses_an_unusable_out_before_running(tmp_path, capsys, monkeypatch):
    """--out is checked before the run (exit 2, naming it), never a traceback after it."""

    def no_run(*_args, **_kwargs):
        raise AssertionError("the run started although --out cannot take its output")

    monkeypatch.setattr(experiments, "run_fig1", no_run)
    monkeypatch.setattr(experiments, "run_adversarial", no_run)
    monkeypatch.setattr(sweep, "run_sweep", no_run)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for argv, needle in (
        (["fig1", "--out", str(a_file)], "exists and is not a directory"),
        (["fig1", "--out", str(a_file / "sub")], "cannot create the directory"),
        (["adversarial", "--out", str(a_file)], "exists and is not a directory"),
        (["sweep", "--runs", "1", "--out", str(tmp_path)], "is a directory"),
        (["sweep", "--runs", "1", "--out", str(a_file / "x.json")], "is not a directory"),
        (["fig1", "--out", ""], "is empty: give a directory"),  # was the current directory
        (["sweep", "--runs", "1", "--out", " "], "is empty"),
    ):
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert f"--out {argv[-1]}: " in err and needle in err, err
    # a directory that can be created is created, and the run goes ahead
    made = tmp_path / "new" / "dir"
    with pytest.raises(AssertionError, match="the run started"):
        cli.main(["fig1", "--out", str(made)])
    assert made.is_dir()


def test_sampled_tracking_radius_predicts_the_simulated_loop(sim):
    """The sampled error system (tracking_lyapunov.sampled_tracking) against the C simulation
    of the nonlinear UAV under the generated controller, held for each 200 Hz step as the
    runtime holds it: alpha = 380 (radius 0.991) settles, alpha = 420 (radius 1.12) grows
    although every continuous-time condition holds; on the vertical axis (no tilt: the
    linearisation is exact there up to the plant's integration) the growth per step is the
    predicted radius."""
    from dataclasses import replace

    from quadstep.symbolic import tracking_lyapunov as tl

    growth = {}
    for alpha in (380.0, 420.0):
        cfg = replace(CONFIG, alpha=alpha)
        gains = (cfg.m, cfg.b, cfg.k, cfg.gamma, cfg.alpha, cfg.eps)
        assert tl.guaranteed_rate(*gains) > 0.0  # Theorem 1 holds in continuous time
        radius = tl.sampled_tracking(*gains, 200.0)
        for axis, offset in ((0, (1e-3, 0.0, 0.0)), (2, (0.0, 0.0, 1e-3))):
            scenario = sc.TrackScenario(
                radius=0.0, offset=offset, duration=3.0, tick_hz=2000.0, log_div=10
            )
            run = sc.run_track(cfg, scenario, precision="double", core=sim)
            e = (run.log["x"] - run.log["p"])[:, axis]  # one row per control step
            growth[alpha, axis] = abs(e[-1]) / 1e-3
            if alpha == 420.0 and axis == 2:
                step = np.abs(np.diff(e))  # the growing mode alternates in sign
                per_step = (step[200] / step[150]) ** (1.0 / 50)
                assert per_step == pytest.approx(radius.vertical, rel=2e-3)
        assert (radius.radius < 1.0) == (alpha == 380.0)
    assert growth[380.0, 0] < 1.0 and growth[380.0, 2] < 1.0
    assert growth[420.0, 0] > 100.0 and growth[420.0, 2] > 100.0


def test_fig1_fails_where_theorem_1_does_not_apply_or_tracking_is_unbounded():
    """A review's probe: gains from `tune --tau-ve 1e-9` saturated every step (lambda at its
    floor, |x - p| = 2 m) and `sim fig1` exited 0."""
    ok = {
        "min_obstacle_clearance_m": 0.6, "passivity_holds": True, "pspm_off": False,
        "onboard_faults": 0, "lambda_min_N": 4.8, "law_invalid_steps": 0,
        "onboard_steps": 3000, "tracking_max_m": 0.04,
    }  # fmt: skip
    assert cli._fig1_failures(ok, tracking_bound=0.25) == []
    bad = cli._fig1_failures(ok | {"law_invalid_steps": 3000}, tracking_bound=0.25)
    assert bad == [
        "(7) did not hold on 3000 of 3000 onboard steps (thrust or body-rate limits "
        "saturated: Theorem 1 does not apply)"
    ]
    bad = cli._fig1_failures(ok | {"tracking_max_m": 2.04}, tracking_bound=0.2544)
    assert len(bad) == 1 and "max |x - p| = 2.0400 m above the bound 0.2544 m" in bad[0]


def test_clearance_counts_an_inactive_obstacle(sim):
    """gain = 0 (configured, inactive) still has a surface the VP must not cross: the
    clearance metric sees it (independently: claims.obstacle_levels on the logged VP)."""
    from dataclasses import replace

    from quadstep.sim import claims

    inactive = tuple(replace(ob, gain=0.0) for ob in CONFIG.obstacles)
    cfg = replace(CONFIG, obstacles=inactive)
    run = sc.run_teleop(cfg, _short(duration=8.0), seed=0, core=sim)
    logged, _, _ = claims.obstacle_levels(run.log["p"], inactive)
    assert logged.min() < 0.0  # nothing repels the VP: it flies through the obstacle
    metric = run.metrics["min_obstacle_clearance_m"]
    assert metric is not None and metric <= logged.min() + 1e-9
    assert cli._fig1_failures(run.metrics)  # and the fig1 check reports it
    # the UAV's clearance (tracked every plant tick) against the logged UAV positions: at
    # most their minimum, and close to it (the log has a row per control step; a review's
    # mutation computing it from the VP instead passed every test)
    uav_logged, _, _ = claims.obstacle_levels(run.log["x"], inactive)
    uav = run.metrics["min_uav_clearance_m"]
    assert uav is not None and uav <= uav_logged.min() + 1e-9
    assert uav >= uav_logged.min() - 0.008  # 5 ms between rows at <= 1.6 m/s (the VP: -0.013)


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        (dict(log_div=0), "log_div = 0 must be an integer >= 1"),
        (dict(log_div=2.5), "log_div = 2.5 must be an integer >= 1"),
        (dict(control_rate_hz=0.0), "control rate = 0 Hz must be finite, > 0"),
        (
            dict(control_rate_hz=300.0),
            "[master] rate_hz (the tick rate) = 1000 Hz is not an integer multiple of the "
            "control rate 300 Hz",
        ),
        (
            dict(tick_hz=500.0, control_rate_hz=200.0),
            "the tick rate = 500 Hz is not an integer multiple of the control rate 200 Hz",
        ),
        (dict(mocap=sc.MocapModel(latency_s=0.4)), "mocap latency = 0.4 s must be in [0, 0.314]"),
        (dict(mocap=sc.MocapModel(latency_s=-0.01)), "mocap latency = -0.01 s must be in"),
    ],
)
def test_scenario_values_out_of_range_are_named(sim, changes, needle):
    with pytest.raises(sc.ScenarioError) as exc:
        sc.run_teleop(CONFIG, _short(duration=0.1, **changes), seed=0, core=sim)
    assert needle in str(exc.value)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        (dict(push_amplitude=0.05, push_every=0.0), "push_every = 0.0 s must be finite and above"),
        (dict(push_amplitude=0.05, push_every=0.2), "push_every = 0.2 s must be finite and above"),
        (dict(push_amplitude=0.05, push_every=math.nan), "push_every = nan s"),
        (dict(push_amplitude=-0.05), "push_amplitude = -0.05 m must be finite and >= 0"),
        (dict(push_amplitude=math.inf), "push_amplitude = inf m must be finite and >= 0"),
        (dict(push_amplitude=1e9), "push_amplitude = 1000000000.0 m must be at most the devic"),
        (
            dict(push_amplitude=0.05, device=sc.DeviceModel(q_lim=(0.04, 0.06, 0.035))),
            "DeviceModel.q_lim[0] = 0.04 m",
        ),
    ],
)
def test_adversarial_pushes_that_would_overlap_or_never_end_are_refused(kwargs, needle):
    """push_every <= 0 looped for ever (the pushes' time never advanced); below the 0.3 s of a
    push, the pushes overlapped."""
    with pytest.raises(sc.ScenarioError) as exc:
        sc.adversarial_scenario(**kwargs)
    assert needle in str(exc.value)
    pushes = sc.adversarial_scenario(push_amplitude=0.05, push_every=0.31).human.segments
    starts = [s.t for s in pushes]
    assert starts[:5] == pytest.approx([0.0, 1.0, 1.3, 1.31, 1.61])  # pushes back to back


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda: sc.DeviceModel(tau_max=-1.0), "DeviceModel.tau_max = -1.0 must be finite and > 0"),
        (lambda: sc.DeviceModel(tau_max=math.nan), "DeviceModel.tau_max = nan must be finite"),
        (lambda: sc.DeviceModel(wall_k=-2000.0), "DeviceModel.wall_k = -2000.0 must be finite"),
        (lambda: sc.DeviceModel(D=(1.0, -1.0, 1.0)), "DeviceModel.D = (1.0, -1.0, 1.0) must be"),
        (lambda: sc.MocapModel(sigma_x=math.nan), "MocapModel.sigma_x = nan must be finite"),
        (lambda: sc.PlantModel(rate_tau=math.inf), "PlantModel.rate_tau = inf must be finite"),
        (lambda: sc.PlantModel(wind=(0.0, math.nan, 0.0)), "PlantModel.wind = (0.0, nan, 0.0)"),
        (lambda: sc.adversarial_scenario(push_amplitude=0.05, duration=math.inf), "duration = inf"),
        # a review's probes: tick_hz = 0 ran at [master] rate_hz ("0 or default"), period 0
        # divided by zero, a negative arm stiffness fed energy in, 100 gusts failed in the core
        (lambda: sc.TeleopScenario(tick_hz=0.0), "TeleopScenario.tick_hz = 0.0 must be finite"),
        (lambda: sc.TeleopScenario(x0=(0.0, 1.0)), "TeleopScenario.x0 = (0.0, 1.0) must be 3"),
        (lambda: sc.TrackScenario(period=0.0), "TrackScenario.period = 0.0 must be finite and >"),
        (lambda: sc.TrackScenario(radius=-1.0), "TrackScenario.radius = -1.0 must be finite"),
        (lambda: sc.TrackScenario(radius="1"), "TrackScenario.radius = '1' must be a real"),
        (lambda: sc.HumanModel(K_h=(200.0, -1.0, 200.0)), "HumanModel.K_h = (200.0, -1.0, 200"),
        (lambda: sc.HumanModel(move_time=math.nan), "HumanModel.move_time = nan must be finite"),
        (lambda: sc.HumanSegment(math.nan), "HumanSegment.t = nan must be finite"),
        (lambda: sc.HumanSegment(0.0, q=(0.0, 0.1)), "HumanSegment.q = (0.0, 0.1) must be 3"),
        (
            lambda: sc.PlantModel(n_gusts=100),
            "n_gusts = 100 must be an integer in [0, 16]",
        ),
        (lambda: sc.PlantModel(n_gusts=2.5), "PlantModel.n_gusts = 2.5 must be an integer"),
        (lambda: sc.PlantModel(gust_band_hz=(2.0, 0.1)), "must have 0 < low <= high"),
        (lambda: sc.DeviceModel(M=(0.08, 0.08)), "DeviceModel.M = (0.08, 0.08) must be 3 numbers"),
        (lambda: sc.NetworkModel(cmd_rate_hz=-100.0), "NetworkModel.cmd_rate_hz = -100.0 must be"),
    ],
)
def test_model_values_the_core_would_misbehave_on_are_refused(make, needle):
    """Each of these was accepted: tau_max = -1 clamped every force to -1 N, NaN switched the
    saturation off, a negative wall pushed outwards, sigma_x = NaN sent every step down the
    firmware's fault path in a run reported as fine, rate_tau = inf "diverged"."""
    with pytest.raises(sc.ScenarioError) as exc:
        make()
    assert needle in str(exc.value)


def test_a_start_inside_an_obstacle_is_named_as_the_initial_state(sim):
    """The step's wording ("a computed value was not finite: safe command output") was
    reported for an init refusal (a review's probe)."""
    x_in = tuple(CONFIG.obstacles[0].position)  # the centre: inside r_in
    with pytest.raises(core.SimError) as exc:
        sc.run_teleop(CONFIG, _short(duration=0.1, x0=x_in), seed=0, core=sim)
    text = str(exc.value)
    assert "initial state" in text and "x0 on or inside an active obstacle's r_in" in text
    assert "safe command" not in text


@pytest.mark.parametrize("seed", [-1, 1.5, "0"])
def test_a_seed_that_is_not_a_nonnegative_integer_is_named(sim, seed):
    """numpy's "expected non-negative integer" did not say which argument."""
    with pytest.raises(sc.ScenarioError, match=f"seed = {seed!r} must be an integer >= 0"):
        sc.run_teleop(CONFIG, _short(duration=0.1), seed=seed, core=sim)


@pytest.mark.parametrize("duration", [0.0005, math.inf, math.nan])
def test_a_run_without_one_control_step_is_refused(sim, duration):
    """0.5 ms rounded to 0 ticks, and the metrics failed on empty arrays (a traceback)."""
    with pytest.raises(sc.ScenarioError, match="must be finite and at least one control step"):
        sc.run_teleop(CONFIG, _short(duration=duration), seed=0, core=sim)


def test_longest_mocap_latency_the_buffer_holds_runs(sim):
    """The bound named above is the C core's own (0.314 s runs, 0.315 s is refused)."""
    run = sc.run_teleop(
        CONFIG, _short(duration=0.5, mocap=sc.MocapModel(latency_s=0.314)), core=sim
    )
    assert run.result["onboard_steps"] > 0
    with pytest.raises(ValueError, match="mocap latency"):
        sc.run_teleop(CONFIG, _short(duration=0.5, mocap=sc.MocapModel(latency_s=0.315)), core=sim)
