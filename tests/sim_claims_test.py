"""The paper's claims, each checked on the simulation with its stated tolerance.

Every claim of :mod:`quadstep.sim.claims` is run here and must hold; next to each, a
negative control shows that the check can fail (a violated hypothesis or a switched-off
mechanism makes it report ``holds = False``).  The sweep runs through the CLI.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
import math
import threading
import time

import numpy as np
import pytest
from quadstep.sim import claims, cli, core, sweep
from quadstep.sim import scenarios as sc

from quadstep import config as qconfig
from quadstep.config import Obstacle

CONFIG = qconfig.load(core.REPO_CONFIG)


@pytest.fixture(scope="module")
def sim() -> core.SimCore:
    return core.load_core("float")


def _report(result: claims.ClaimResult) -> None:
    print("\n" + claims.format_claim(result))


# --------------------------------------------------------------------------------------
# Theorem 1
# --------------------------------------------------------------------------------------


def test_theorem1_exponential_convergence_at_the_guaranteed_rate(sim):
    res = claims.theorem1_tracking(CONFIG, core=sim)
    _report(res)
    assert res.holds, res.explanation
    assert [c.name for c in res.cases] == ["circle", "figure8"]
    for case in res.cases:
        d = case.details
        assert all(d["checks"].values()), d["checks"]
        # V2(t) <= V2(0) exp(-ct) everywhere: the largest ratio to the envelope is < 1
        assert d["max_V2_over_envelope"] <= 1.0 + claims.THEOREM1_V2_RTOL
        assert d["max_norm_over_envelope"] <= 1.0
        assert d["measured_rate_V2"] >= d["guaranteed_rate_V2"]
        # the fitted rate is the slowest eigenvalue's (real -2 here: 2|Re| = 4 /s for V2)
        assert d["rate_rel_error_vs_eigen"] <= claims.THEOREM1_RATE_RTOL
        # the slowest eigenvalue of (4)+(7), written out here: m e'' = -b e' - k e + v_e,
        # v_e' = -gamma (e' + eps e) - alpha v_e
        m, b, k = CONFIG.m, CONFIG.b, CONFIG.k
        gamma, alpha, eps = CONFIG.gamma, CONFIG.alpha, CONFIG.eps
        A = np.array([[0, 1, 0], [-k / m, -b / m, 1 / m], [-gamma * eps, -gamma, -alpha]])
        slowest = max(np.linalg.eigvals(A), key=lambda z: z.real)
        assert d["slowest_eigenvalue"][0] == pytest.approx(slowest.real, rel=1e-9)
        assert d["eigen_rate_V2"] == pytest.approx(-2.0 * slowest.real, rel=1e-9)
        assert d["lambda_min_N"] >= claims.EPS_LAMBDA_FRACTION * CONFIG.m * CONFIG.g
        assert d["final_error_m"] <= claims.THEOREM1_FINAL_REL * d["initial_error_m"]


def test_theorem1_check_fails_when_its_hypothesis_delta_0_is_violated(sim):
    """A constant wind (delta != 0) leaves an offset: V2 does not go to 0, the check fails."""
    wind = sc.PlantModel(rate_tau=0.0, wind=(0.2, -0.1, 0.1))
    res = claims.theorem1_tracking(CONFIG, trajectories=("circle",), plant=wind, core=sim)
    assert not res.holds
    checks = res.cases[0].details["checks"]
    assert not checks["V2 <= V2(0) exp(-ct)"]
    assert not checks["final error -> 0"]


# --------------------------------------------------------------------------------------
# Prop. 1
# --------------------------------------------------------------------------------------


def test_prop1_vp_never_enters_the_obstacle_under_every_network_condition(sim):
    res = claims.prop1_obstacle_avoidance(CONFIG, core=sim)
    _report(res)
    assert res.holds, res.explanation
    nets = claims.network_conditions()
    assert len(res.cases) == 2 * len(nets)
    for case in res.cases:
        d = case.details
        assert d["min_clearance_m"] > claims.PROP1_CLEARANCE_TOL_M
        # the guarantee (errata E18): check-gains' figure for this configuration, 3302.7
        assert d["phi_level_e18"] == pytest.approx(3302.7, abs=0.05)
        assert d["phi_max"] <= d["phi_level_e18"]
        # observed, stricter than what Prop. 1 guarantees (E18): these runs start at rest
        # and stay below the printed level too
        assert d["phi_max"] <= CONFIG.M_bar and d["phi_le_M_bar"]
        assert d["q_k_max_m"] <= CONFIG.q_max
        # claims' potential (lambdified from the symbolic profile, itself checked against
        # paper_numpy above) agrees with the one the firmware reported in flight
        assert d["phi_max"] == pytest.approx(d["phi_max_onboard"], rel=1e-3, abs=1e-6)
    by_name = {c.name: c.details for c in res.cases}
    assert by_name["blackout / push"]["link_timeout_steps"] > 0  # the blackout did bite
    lossy = by_name["loss 30 % / push"]
    assert lossy["cmd_accepted"] < 0.8 * lossy["cmd_sent"]  # the loss did bite
    # the pushing operator got closer than Fig. 1's, so the push is the harder case
    assert by_name["worst / push"]["min_clearance_m"] < by_name["worst / fig1"]["min_clearance_m"]


def test_prop1_needs_17_and_judges_phi_by_the_e18_level(sim, monkeypatch):
    """Prop. 1 is checked with its hypothesis (17), evaluated as check-gains does, and phi_o
    against the level (17) guarantees, max(V_p(0), M_bar + F_r) (errata E18), not M_bar.

    * M_bar = 0.01: (17) fails (the gradient on Phi >= M_bar is too small); the claim fails
      naming it, and the pushing operator takes phi_o above M_bar.
    * A level below the flown phi_o (the evaluation replaced): the level check fails.
    """
    nets = {"ideal": claims.network_conditions()["ideal"]}
    low = dataclasses.replace(CONFIG, M_bar=0.01)
    res = claims.prop1_obstacle_avoidance(low, networks=nets, core=sim)
    assert not res.holds
    push = res.cases[1].details
    assert "hypothesis (17)" in push["failed_checks"] and push["condition_17_margin_m_s"] < 0
    assert push["phi_max"] > 0.01 and not push["phi_le_M_bar"]
    real = claims.prop1_hypothesis(CONFIG)
    assert real.margin > 0 and real.level_bound == pytest.approx(3302.7, abs=0.05)
    monkeypatch.setattr(
        claims, "prop1_hypothesis", lambda *a: dataclasses.replace(real, level_bound=1e-6)
    )
    res = claims.prop1_obstacle_avoidance(CONFIG, networks=nets, core=sim)
    assert not res.holds
    assert res.cases[1].details["failed_checks"] == "phi_o <= max(V_p(0), M_bar + F_r) (E18)"


def test_prop1_check_fails_without_the_repulsive_potential(sim):
    """Gain 0 (condition (17) violated): the pushing operator drives the VP into r_in."""
    pos, r_in, r_out, _ = dataclasses.astuple(CONFIG.obstacles[0])
    off = (Obstacle(pos, r_in, r_out, 0.0),)
    nets = {"internet": claims.network_conditions()["internet"]}
    res = claims.prop1_obstacle_avoidance(CONFIG, networks=nets, obstacles=off, core=sim)
    assert not res.holds
    assert res.measured < 0.0  # inside the obstacle surface
    assert "clearance > 0" in res.cases[1].details["failed_checks"]


def test_obstacle_levels_match_an_independent_potential():
    """claims.obstacle_levels lambdifies the symbolic profile; checked here against
    paper_numpy's hand-written profile and derivative (not the same code path)."""
    from quadstep import paper_numpy as pn

    ob = CONFIG.obstacles[0]
    p = np.array([[3.0 - 0.9, 0.1, -1.2], [3.0, 2.0, -1.0], [3.0, 0.2, -1.1]])
    clear, val, grad = claims.obstacle_levels(p, (ob,))
    d = np.linalg.norm(p - np.asarray(ob.position), axis=1)
    assert clear == pytest.approx(d - ob.r_in)
    phi0, dphi0, _, _ = pn.radial_profile(float(d[0]), ob.r_in, ob.r_out, ob.gain)
    assert val[0] == pytest.approx(phi0, rel=1e-12)
    assert val[1] == 0.0 and np.all(grad[1] == 0.0)  # outside r_out
    assert np.isinf(val[2]) and np.all(np.isnan(grad[2]))  # inside r_in
    unit = (p[0] - np.asarray(ob.position)) / d[0]
    assert grad[0] == pytest.approx(dphi0 * unit, rel=1e-12)


# --------------------------------------------------------------------------------------
# Theorem 2.1
# --------------------------------------------------------------------------------------


def test_theorem2_1_passivity_with_pspm_and_violation_without(sim):
    res = claims.theorem2_passivity(CONFIG, core=sim)
    _report(res)
    assert res.holds, res.explanation
    names = [c.name for c in res.cases]
    assert {"delay 0.5 s", "loss 30 %", "reorder + duplicate", "worst"} <= set(names)
    for case in res.cases:
        d = case.details
        for label in ("adversarial", "fig1"):
            assert d[label]["passivity_min_J"] >= d[label]["passivity_bound_J"]
        # the adversarial operator does drain the reservoir: PSPM is active, not idle
        assert d["adversarial"]["pspm_projections"] > 0
        off = d["adversarial_pspm_off"]
        # same seed and settings, only ybar = y(k): the bound is broken several times over
        assert off["passivity_min_J"] < off["passivity_bound_J"]
        assert off["extracted_over_bound"] > 2.0
        # Theorem 2.1's second sentence: q, q - ybar, p_dot bounded
        assert d["adversarial"]["q_max_m"] < 0.1
        assert d["adversarial"]["q_minus_ybar_max_m"] < 0.2


def test_theorem2_1_pspm_switch_is_the_only_difference():
    net = claims.network_conditions()["worst"]
    on = sc.adversarial_scenario(network=net)
    off = sc.adversarial_scenario(network=net, pspm_off=True)
    assert on != off and on.replace(pspm_off=True) == off


# --------------------------------------------------------------------------------------
# Theorem 2.2
# --------------------------------------------------------------------------------------


def test_theorem2_2_force_perception_at_steady_state(sim):
    res = claims.theorem2_perception(CONFIG, core=sim)
    _report(res)
    assert res.holds, res.explanation
    free, stopped = res.cases
    for case in res.cases:
        d = case.details
        assert d["error_N"] <= d["tolerance_N"]
        assert d["qdot_max_m_s"] < claims.STEADY_QDOT_MAX and d["E_min_J"] > 0.0
        # the other mode's prediction is far off: the two perceptions are distinguished
        assert d["cross_rel_error"] > 0.5
    assert free.details["speed_m_s"] > 0.2  # really cruising
    assert stopped.details["speed_m_s"] < 1e-3  # really stopped
    assert np.linalg.norm(stopped.details["f_N"]) > 0.3  # the obstacle is felt


def test_theorem2_2_check_fails_before_steady_state(sim):
    """Averaged over the acceleration (0.5-2 s) the stylus moves: no steady state."""
    res = claims.theorem2_perception(CONFIG, duration=2.0, window_s=1.5, core=sim)
    assert not res.holds


# --------------------------------------------------------------------------------------
# delta != 0
# --------------------------------------------------------------------------------------


def test_constant_wind_offset_matches_derive_disturbance_response(sim):
    res = claims.disturbance_offset(CONFIG, core=sim)
    _report(res)
    assert res.holds, res.explanation
    a, b, k, gamma, eps, m = CONFIG.alpha, CONFIG.b, CONFIG.k, CONFIG.gamma, CONFIG.eps, CONFIG.m
    per_newton = (a + b / m) / (a * k + gamma * eps)
    for case in res.cases:
        d = case.details
        assert d["offset_per_newton_m_N"] == pytest.approx(per_newton)
        e_pred = np.asarray(d["e_pred_m"])
        assert e_pred == pytest.approx(per_newton * np.asarray(d["delta_N"]))
        assert np.all(np.abs(np.asarray(d["e_ss_m"]) - e_pred) <= d["tolerance_m"])
        assert np.asarray(d["v_e_ss"]) == pytest.approx(d["v_e_pred"], abs=1e-3)
        # not vacuous: the offset is many tolerances away from zero on every axis
        assert np.all(np.abs(e_pred) > 10 * np.asarray(d["tolerance_m"]))


def test_gust_error_stays_within_the_linear_l1_bound(sim):
    res = claims.disturbance_gust_bound(CONFIG, core=sim)
    _report(res)
    assert res.holds, res.explanation
    assert claims.error_l1_gain(CONFIG) == pytest.approx(claims.disturbance_steady_state(CONFIG)[0])
    for case in res.cases:
        d = case.details
        assert np.all(np.asarray(d["forced_peak_m"]) <= np.asarray(d["bound_m"]))
        assert np.all(np.asarray(d["delta_sup_seen_N"]) <= np.asarray(d["delta_sup_bound_N"]))
        assert d["linear_prediction_max_dev_m"] <= claims.GUST_LINEAR_ATOL_M
        # not vacuous: the gusts use a good part of the bound
        assert case.measured > 0.2


def test_tracking_bound_holds_for_its_disturbance_fails_beyond_it_and_is_not_vacuous(sim):
    """The sweep's bounded-tracking claim (``max |x - p| <= ||g||_1 ||sup delta|| + 0.1 m``)
    under a 2 N steady wind: it holds with the bound of that wind, the bound of Fig. 1's
    disturbance (0.06 N wind) is exceeded -- the check can fail -- and the measured error
    uses most of its own bound (at Fig. 1's wind the 0.1 m allowance dominates and the bound
    is loose: 0.037 m of 0.196 m)."""
    fig = sc.fig1_scenario()
    strong = dataclasses.replace(fig, plant=dataclasses.replace(fig.plant, wind=(2.0, 0.0, 0.0)))
    err = sc.run_teleop(CONFIG, strong, 0, core=sim).metrics["tracking_max_m"]
    own = claims.tracking_error_bound(CONFIG, strong.plant)
    assert err <= own
    assert err > claims.tracking_error_bound(CONFIG, fig.plant)  # negative control
    assert err > 0.75 * own  # not vacuous where the disturbance dominates


# --------------------------------------------------------------------------------------
# sweep
# --------------------------------------------------------------------------------------


def test_sweep_cases_are_seeded_and_in_range():
    a, b, c = sweep.draw_cases(8, 5), sweep.draw_cases(8, 5), sweep.draw_cases(8, 6)
    assert a == b and a != c
    for case in a:
        for link in (case.uplink, case.downlink):
            assert 0.0 <= link.delay <= 0.5 and 0.0 <= link.loss <= 0.3
        assert 0.03 <= case.push <= CONFIG.q_max
    assert any(case.uplink.blackouts or case.downlink.blackouts for case in a)
    assert any(case.uplink.burst_enter > 0 for case in a)


def test_sweep_check_detects_a_violation(sim):
    """Without repulsion the same sweep run reports Prop. 1 as failed."""
    case = dataclasses.replace(sweep.draw_cases(1, 0)[0], push=0.08)
    pos, r_in, r_out, _ = dataclasses.astuple(CONFIG.obstacles[0])
    no_rep = dataclasses.replace(CONFIG, obstacles=(Obstacle(pos, r_in, r_out, 0.0),))
    bad = sweep.run_case(case, no_rep, sim)
    assert not bad["claims"]["prop1"] and bad["derived"]["min_clearance_m"] < 0.0
    good = sweep.run_case(case, CONFIG, sim)
    assert all(good["claims"].values()), good["claims"]
    assert good["derived"]["phi_level_e18"] == pytest.approx(3302.7, abs=0.05)


def test_sweep_run_that_cannot_run_is_an_error_not_a_failed_claim(sim, monkeypatch):
    """A scenario whose simulation raises SimError is reported as an error of that run (the
    CLI exits 2 on it), and the claims that needed it do not hold."""
    real, calls = sc.run_teleop, []

    def second_fails(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:  # the "adversarial" scenario of run_case
            raise core.SimError(-1, 0, "injected")
        return real(*args, **kwargs)

    monkeypatch.setattr(sc, "run_teleop", second_fails)
    row = sweep.run_case(sweep.draw_cases(1, 0)[0], CONFIG, sim)
    ((index, scenario, error),) = sweep.errored_runs({"runs": [row]})
    assert (index, scenario) == (row["index"], "adversarial") and "(injected)" in error
    assert not row["claims"]["passivity"] and not row["claims"]["no_nan_fault"]


def test_sweep_gather_cancels_the_cases_not_started_when_one_raises():
    """A worker's exception propagates at once: the cases not started are cancelled (the
    pool's shutdown ran every one of them before the traceback appeared)."""
    from quadstep.sim.sweep import _as_completed

    ran = []
    lock = threading.Lock()

    def case(k: int) -> int:
        if k == 0:
            raise ZeroDivisionError("case 0")
        time.sleep(0.05)
        with lock:
            ran.append(k)
        return k

    with cf.ThreadPoolExecutor(max_workers=1) as pool:
        futures = [pool.submit(case, k) for k in range(10)]
        with pytest.raises(ZeroDivisionError, match="case 0"):
            list(_as_completed(futures))
    assert len(ran) <= 1, ran  # at most the one the worker took before the cancel
    assert sum(f.cancelled() for f in futures) >= 8


def test_sweep_cli_runs_in_parallel_and_writes_json(tmp_path, capsys):
    out = tmp_path / "sweep.json"
    rc = cli.main(["sweep", "--runs", "4", "--jobs", "2", "--out", str(out), "--seed", "3"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "4/4 runs" in captured.err  # the progress bar
    for row in sweep.SWEEP_CLAIMS.values():
        assert row[0] in captured.out
    data = json.loads(out.read_text())
    assert data["schema"] == sweep.SCHEMA and data["jobs"] == 2 and data["all_held"]
    assert [r["index"] for r in data["runs"]] == [0, 1, 2, 3]
    for key, row in data["claims"].items():
        assert row["runs"] == 4 and row["held"] + row["failed"] == 4
        assert row["held"] == sum(r["claims"][key] for r in data["runs"])
    run = data["runs"][0]
    assert {"fig1", "adversarial", "adversarial_pspm_off"} <= set(run["metrics"])
    assert run["params"]["uplink"]["delay"] <= 0.5
    assert run["metrics"]["fig1"]["passivity_min_J"] >= run["metrics"]["fig1"]["passivity_bound_J"]
    # the same seed drawn in-process gives the same conditions
    assert [r["params"] for r in data["runs"]] == [c.describe() for c in sweep.draw_cases(4, 3)]


def test_perception_figures_against_a_naive_computation():
    """fig1/sweep's ``perception_rms_N`` and ``perception_rel`` (Theorem 2.2: ``f_h -> K1 y``
    where the stylus is still) against a loop-by-loop moving average and mask: a known
    constant error on the still rows, moving and pushing rows excluded."""
    rows, rows_per_s = 1000, 100.0  # 0.5 s windows of 50 rows
    K1 = np.array([10.0, 12.0, 8.0])
    y = np.tile([0.1, 0.2, -0.1], (rows, 1))
    f_h = K1 * y + np.array([0.3, 0.0, -0.4])
    qdot = np.zeros((rows, 3))
    qdot[600:, 1] = 0.05  # the stylus moves from row 600
    mode = np.zeros(rows, dtype=int)
    mode[100:150] = 1  # the operator pushes (not a still row either)
    log = {"f_h": f_h, "y_recv": y, "qdot": qdot, "human_mode": mode}
    got = sc._perception(log, K1, rows_per_s)

    def naive_average(x: np.ndarray, n: int) -> np.ndarray:
        out = np.empty_like(x)
        for i in range(len(x)):
            lo, hi = max(0, i - n // 2), min(len(x), i - n // 2 + n)
            out[i] = x[lo:hi].mean(axis=0)
        return out

    n = 50
    still = [
        bool(np.all(np.abs(naive_average(qdot, n)[i]) < 2e-3)) and mode[i] == 0 for i in range(rows)
    ]
    diff = naive_average(f_h, n) - K1 * naive_average(y, n)
    ref = K1 * naive_average(y, n)
    idx = np.flatnonzero(still)
    rms = math.sqrt(np.mean(np.sum(diff[idx] ** 2, axis=1)))
    scale = math.sqrt(np.mean(np.sum(ref[idx] ** 2, axis=1)))
    # rows 0..576 (row 576's window holds one moving row: 1e-3 < 2e-3), less the push
    assert got["perception_samples"] == len(idx) == 577 - 50
    assert got["perception_rms_N"] == pytest.approx(rms, rel=1e-12) == pytest.approx(0.5)
    assert got["perception_rel"] == pytest.approx(rms / scale, rel=1e-12)
    # nothing still: no figure rather than a number
    moving = {**log, "qdot": np.full((rows, 3), 0.05)}
    none = sc._perception(moving, K1, rows_per_s)
    assert none["perception_samples"] == 0 and none["perception_rms_N"] is None
