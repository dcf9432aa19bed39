"""Tests of quadstep.tune: proposed gains, eigenvalue placement, filter analysis, the CLI."""

from __future__ import annotations

import dataclasses
import doctest
import inspect
import math
import re
import tomllib
import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
from quadstep.symbolic import conditions
from quadstep.symbolic import filter as filter_
from quadstep.symbolic.tracking_lyapunov import error_system_matrix

from quadstep import cli, config, tune
from quadstep.check import run_checks

# (m, omega_n, zeta, tau_ve, coupling): underdamped, critically damped, overdamped, a v_e
# slower than the envelope of e (1/tau_ve < zeta omega_n), a heavy airframe.
TRACKING_CASES = [
    (0.5, 2.0, 0.9, 0.2, 0.25),
    (0.5, 2.0, 1.0, 0.1, 0.5),
    (0.5, 1.5, 2.0, 0.05, 0.1),
    (0.5, 3.0, 0.6, 2.0, 0.3),
    (1.8, 4.0, 0.4, 0.02, 0.9),
]


def expected_eigenvalues(omega_n: float, zeta: float, tau_ve: float) -> np.ndarray:
    """Requested eigenvalues written out independently of quadstep.tune."""
    if zeta < 1.0:
        wd = omega_n * math.sqrt(1.0 - zeta * zeta)
        pair = [complex(-zeta * omega_n, wd), complex(-zeta * omega_n, -wd)]
    else:
        wr = omega_n * math.sqrt(zeta * zeta - 1.0)
        pair = [complex(-zeta * omega_n + wr), complex(-zeta * omega_n - wr)]
    return np.array([*pair, complex(-1.0 / tau_ve)])


def matched_distance(a: np.ndarray, b: np.ndarray) -> float:
    cost = np.abs(a[:, None] - b[None, :])
    rows, cols = scipy.optimize.linear_sum_assignment(cost)
    return float(cost[rows, cols].max())


@pytest.mark.parametrize(("m", "omega_n", "zeta", "tau_ve", "coupling"), TRACKING_CASES)
def test_eigenvalues_of_error_system_equal_requested(m, omega_n, zeta, tau_ve, coupling):
    d = tune.propose_tracking(m, omega_n, zeta, tau_ve, coupling)
    A = error_system_matrix(m, d.b, d.k, d.gamma, d.alpha, d.eps)
    want = expected_eigenvalues(omega_n, zeta, tau_ve)
    scale = float(np.abs(want).max())
    # Characteristic polynomial coefficients are well conditioned even for repeated roots.
    np.testing.assert_allclose(np.poly(A), np.poly(want).real, rtol=1e-11, atol=1e-11 * scale**3)
    # Eigenvalues themselves: a double root (zeta = 1) is defective, known to ~sqrt(eps).
    tol = 1e-6 * scale if zeta == 1.0 else 1e-9 * scale
    assert matched_distance(np.linalg.eigvals(A), want) < tol
    assert min(d.b, d.k, d.gamma, d.alpha, d.eps) > 0.0
    assert d.eps == pytest.approx(d.b / (2.0 * m), rel=1e-15)
    assert 0.0 < d.eps < d.b / m  # (6)


def test_decoupled_limit_is_the_end_of_the_family():
    # rho -> 0: b -> 2 zeta omega_n m, k -> omega_n^2 m, alpha -> 1/tau_ve, gamma -> 0.
    m, omega_n, zeta, tau_ve = 0.5, 2.0, 0.9, 0.2
    d = tune.propose_tracking(m, omega_n, zeta, tau_ve, 1e-9)
    assert d.b_max == pytest.approx(2.0 * zeta * omega_n * m, rel=1e-12)
    assert d.b == pytest.approx(2.0 * zeta * omega_n * m, rel=1e-8)
    assert d.k == pytest.approx(omega_n**2 * m, rel=1e-6)
    assert d.alpha == pytest.approx(1.0 / tau_ve, rel=1e-6)
    assert 0.0 < d.gamma < 1e-6


def test_error_system_analysis_uses_python_control():
    m = 0.5
    d = tune.propose_tracking(m, 2.0, 0.9, 0.2, 0.25)
    a = tune.analyse_error_system(m, d)
    assert a.placed
    assert matched_distance(a.poles, expected_eigenvalues(2.0, 0.9, 0.2)) < 1e-9
    assert sorted(np.round(a.wn, 9)) == [2.0, 2.0, 5.0]
    assert a.rate > 0.0


@pytest.mark.parametrize(("bp", "dt"), [(4.0, 0.01), (0.5, 0.1), (30.0, 0.001), (4.0, 1.0)])
def test_exact_filter_step_matches_c2d(bp, dt):
    A_d, B_d, difference = tune.filter_discretisation(bp, dt)
    assert difference < 1e-12
    A, B, _ = filter_.state_space(bp)
    expected = scipy.linalg.expm(np.array(A) * dt)
    np.testing.assert_allclose(A_d, expected, rtol=0.0, atol=1e-13)
    # Step of q = 1 from rest: qbar -> 1 - (1 + b' dt) exp(-b' dt).
    assert B_d[0, 0] == pytest.approx(1.0 - (1.0 + bp * dt) * math.exp(-bp * dt), abs=1e-15)
    assert B[1][0] == bp * bp


def test_filter_bandwidth_and_step():
    f = tune.analyse_filter(4.0, 0.01)
    assert f.bandwidth == pytest.approx(f.bandwidth_closed_form, rel=1e-6)
    assert f.step["Overshoot"] == pytest.approx(0.0, abs=1e-9)  # critically damped
    np.testing.assert_allclose(f.poles, [-4.0, -4.0], atol=1e-6)


def test_epsbar_inside_derived_interval_and_bp_raised_when_empty():
    t = tune.propose_teleop(4.0, 0.12, 1.2, [((3.0, 0.0, -1.0), 0.5, 1.5)])
    lo, hi = t.epsbar_interval
    assert (lo, hi) == pytest.approx((t.eta**2 / (4.0 * t.kp), 2.0 * t.bp), rel=1e-12)
    assert t.epsbar == pytest.approx(math.sqrt(lo * hi), rel=1e-15)
    assert t.bp == t.bp_requested and not t.notes

    # eta = 10, b' = 1: eta^2/(4k') = 25 > 2b' = 2, the derived interval is empty.
    assert tune.derived_interval("epsbar", {"eta": 10.0, "bp": 1.0}) is None
    # a margin left out widened the interval: epsbar alone was (0, inf) (a review's probe)
    with pytest.raises(ValueError, match=r"also involve \['bp', 'eta'\]: give their values"):
        tune.derived_interval("epsbar", {})
    with pytest.raises(ValueError, match="eta = nan must be a finite number > 0"):
        tune.derived_interval("epsbar", {"eta": math.nan, "bp": 1.0})
    r = tune.propose_teleop(1.0, 0.12, 1.2, [((3.0, 0.0, -1.0), 0.5, 1.5)])
    assert r.bp > 1.0 and "raised" in r.notes[0] and "is empty" in r.notes[0]
    lo, hi = r.epsbar_interval
    assert hi / lo == pytest.approx(tune.EPSBAR_MIN_RATIO, rel=1e-9)
    values = {"eta": r.eta, "bp": r.bp, "epsbar": r.epsbar}
    margins, _ = conditions.derive_margins()
    for margin in margins:
        names = {str(s) for s in margin.expr.free_symbols}
        if "epsbar" in names and names <= set(values):
            assert conditions.evaluate(margin.expr, values) > 0.0, margin.label


REQUESTS = [
    tune.TuneRequest(),
    tune.TuneRequest(m=0.5, omega_n=3.0, zeta=0.7, tau_ve=0.05, coupling=0.5, bp=8.0),
    tune.TuneRequest(
        m=1.2,
        omega_n=1.0,
        zeta=1.2,
        tau_ve=0.5,
        bp=0.8,  # raised: empty eps_bar interval
        v_max=2.0,
        obstacles=(((3.0, 0.0, -1.0), 0.5, 1.5), ((-4.0, 2.0, 0.0), 0.3, 1.0)),
        level_depth=0.3,
        safety=1.5,
    ),
]


@pytest.mark.parametrize("request_", REQUESTS)
def test_proposed_gains_pass_check_gains(request_):
    p = tune.propose(request_)
    assert p.report.failures == []
    assert p.problems == []
    assert p.ok
    # The TOML is the configuration that was checked.
    assert config.parse(tomllib.loads(p.toml), source="<quadstep tune>") == p.config
    assert p.config.b == p.tracking.b and p.config.epsbar == p.teleop.epsbar
    prop1 = [r for r in p.report.derived if r.group == "Prop. 1 (17)"][0]
    assert prop1.margin > 0.0


def test_cli_writes_a_config_that_check_gains_accepts(tmp_path, capsys):
    out = tmp_path / "proposed.toml"
    argv = ["tune", "--omega-n", "2.5", "--zeta", "0.8", "--ve-rate", "8", "--out", str(out)]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "RESULT: every derived condition holds" in text
    assert re.search(r"max difference \S+ \(required < 1e-12;", text)
    loaded = config.load(out)
    assert not run_checks(loaded).failures
    assert cli.main(["check-gains", str(out)]) == 0
    A = error_system_matrix(loaded.m, loaded.b, loaded.k, loaded.gamma, loaded.alpha, loaded.eps)
    assert matched_distance(np.linalg.eigvals(A), expected_eigenvalues(2.5, 0.8, 1 / 8)) < 1e-8


def test_haptic_rate_below_the_default_command_rate_writes_the_link_rate(tmp_path, capsys):
    """--haptic-rate 50: [link]'s default command rate (100 Hz) exceeds it, so the proposal
    sets [link] command_rate_hz to the haptic rate (it was a RuntimeError traceback)."""
    out = tmp_path / "slow.toml"
    # exit 1: at 50 Hz the default device damping no longer makes the sampled coupling
    # passive, (K1 + K) T/2 + |B| = 1.4 > 1.2 N s/m -- a verdict, not a crash
    assert cli.main(["tune", "--haptic-rate", "50", "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert "sampled passivity fails on axis x: D_device = 1.2 N s/m" in captured.out
    loaded = config.load(out)
    assert loaded.rate_hz == 50.0 and loaded.link.command_rate_hz == 50.0


def test_cli_failing_condition_exits_1(capsys):
    # D_device below (K1 + K) T/2 + B = 1.02 N s/m: sampled passivity fails.
    assert cli.main(["tune", "--device-damping", "0.5"]) == 1
    assert "sampled passivity fails on axis x" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--mass", "-0.5"], "--mass = -0.5 must be > 0"),
        (["--zeta", "0"], "--zeta = 0 must be > 0"),
        (["--tau-ve", "-1"], "--tau-ve = -1 must be > 0"),
        (["--coupling", "1"], "--coupling = 1 must lie in (0, 1)"),
        (["--filter-bandwidth", "0"], "--filter-bandwidth = 0 must be finite and > 0"),
        (["--filter-tau", "inf"], "--filter-tau = inf must be finite and > 0"),
        (["--ve-rate", "inf"], "--ve-rate = inf must be finite and > 0"),
        (["--v-max", "1e200", "--q-max", "1e-200"], "eta = --v-max / --q-max = 1e+200 / 1e-200"),
        (["--mass", "1e-300"], "the request is numerically out of reach (ZeroDivisionError"),
        (["--master-K", "1", "2"], "--master-K takes 1 or 3 values, got 2"),
        (["--obstacle", "0", "0", "0", "1", "0.5"], "R_OUT = 0.5 must exceed R_IN = 1"),
        (["--E0", "1", "--E-max", "0.5"], "--E-max = 0.5 must be >= --E0 = 1"),
        (["--prop1-safety", "1"], "--prop1-safety = 1 must be > 1"),
        # each in range, but their design out of reach: these were RuntimeError tracebacks
        (["--prop1-safety", "1e308"], "no valid configuration ([teleop] M_bar must be finite"),
        (["--zeta", "1e-300"], "out of reach (RuntimeError: placement family not positive"),
        (["--coupling", "1e-16"], "out of reach (RuntimeError: placement gave non-positive"),
        (["--v-max", "1e-300"], "out of reach (RuntimeError: eps_bar interval"),
        (["--filter-tau", "1e300"], "b' (--filter-tau, --filter-bandwidth) = "),
        (["--vp-rate", "1e-300"], "--vp-rate = 1e-300 Hz: b' dt = 4e+300 must be <= 700"),
    ],
)
def test_cli_bad_option_exits_2(argv, needle, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # refused with a message, not after a numpy warning
        assert cli.main(["tune", *argv]) == 2
    captured = capsys.readouterr()
    assert needle in captured.err
    assert "Traceback" not in captured.err and captured.out == ""


def test_request_fields_of_the_wrong_type_or_length_are_named():
    """Built in Python (not through the CLI): a str gave a raw TypeError and a 2-vector of B
    failed later, inside propose."""
    base = tune.TuneRequest()
    for changes, needle in (
        (dict(m="0.5"), "--mass = '0.5' must be a real number"),
        (dict(B=(1.0, 1.0)), "--master-B = (1.0, 1.0) must have 3 components"),
        (dict(obstacles=(((0.0, 0.0), 0.5, 1.5),)), "--obstacle 0 = "),
    ):
        with pytest.raises(tune.TuneError, match=re.escape(needle)):
            dataclasses.replace(base, **changes).validate()
    base.validate()


def test_unwritable_out_exits_2_before_the_report(tmp_path, capsys):
    """The whole report was printed before a write error ended the run with exit 2."""
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for out, needle in (
        (str(a_file / "x.toml"), "is not a directory"),
        (str(tmp_path), "is a directory; give the name of the file to write"),
        ("", "is empty"),
    ):
        assert cli.main(["tune", "--out", out]) == 2
        captured = capsys.readouterr()
        assert needle in captured.err and captured.out == "", out


def test_doctests():
    result = doctest.testmod(tune, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def test_public_functions_document_every_argument():
    for name in tune.__all__:
        obj = getattr(tune, name)
        if not inspect.isfunction(obj):
            continue
        doc = inspect.getdoc(obj) or ""
        for parameter in inspect.signature(obj).parameters:
            assert re.search(rf"^\s*(\w+, )*{parameter}(, \w+)* :", doc, re.M), (name, parameter)
