"""quadstep check-gains: exit codes, messages naming the condition, no traceback."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from quadstep.check import format_report, run_checks
from quadstep.cli import main
from quadstep.config import load

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "hummingbird.toml"


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = EXAMPLE.read_text()
    assert old in text
    path = tmp_path / "variant.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_example_passes_with_printed_16_warning(capsys):
    assert main(["check-gains", str(EXAMPLE)]) == 0
    out = capsys.readouterr().out
    assert "RESULT: every derived condition holds" in out
    assert "printed (16): eta^2/(2k') < eps_bar fails" in out
    assert "c = 1.17157 1/s" in out  # Theorem 1's rate for the example


def test_condition_6_failure_is_named(tmp_path, capsys):
    path = _variant(tmp_path, "b = 2.0 ", "b = 4.0 ")
    path.write_text(path.read_text().replace("eps = 2.0", "eps = 9.0"))
    assert main(["check-gains", str(path)]) == 1
    assert "(6) fails: eps = 9 is not below b/m = 8" in capsys.readouterr().out


def test_failure_names_the_bound_the_value_breaks_not_one_it_keeps(tmp_path, capsys):
    """k = -1: P > 0 (b eps - m eps^2 + k > 0) holds for eps between the roots (b -+ sqrt(b^2 +
    4 k m))/(2m) = 2 -+ sqrt(2) (m = 0.5, b = 2); eps = 0.3 breaks the lower one, and is
    below the upper one (which the message named before)."""
    path = _variant(tmp_path, "k = 2.0 ", "k = -1.0 ")
    path.write_text(path.read_text().replace("eps = 2.0", "eps = 0.3"))
    assert main(["check-gains", str(path)]) == 1
    out = capsys.readouterr().out
    lower = 2.0 - 2.0**0.5
    assert f"P > 0 fails: eps = 0.3 is not above (b - sqrt(b**2 + 4*k*m))/(2*m) = {lower:g}" in out
    assert "is not below (b + sqrt" not in out


def test_condition_16_failure_is_named(tmp_path, capsys):
    path = _variant(tmp_path, "epsbar = 3.0", "epsbar = 1.0")
    assert main(["check-gains", str(path)]) == 1
    assert "(16) fails: epsbar = 1 is not above eta**2/(4*bp**2) = 1.5625" in (
        capsys.readouterr().out
    )


def test_prop1_failure_is_named(tmp_path, capsys):
    path = _variant(tmp_path, "M_bar = 2.0", "M_bar = 0.5")
    assert main(["check-gains", str(path)]) == 1
    assert "(17) fails" in capsys.readouterr().out


def test_values_beyond_double_precision_fail_prop1_named_not_a_traceback():
    """bp = 1e155 (k' = bp^2 overflows): (17) cannot be evaluated, so it is not shown to
    hold: a failing row that says so (it was a LinAlgError traceback).  A configuration file
    cannot carry it (config.parse keeps every value in the float range of the flight build,
    below), so the checks get it from the library API."""
    config = dataclasses.replace(load(EXAMPLE), bp=1e155, epsbar=1.0)
    text = format_report(run_checks(config), config)
    assert "(17) could not be evaluated (" in text and "bp = 1e+155" in text


def test_a_value_beyond_the_float_range_is_refused_by_the_file(tmp_path, capsys):
    path = _variant(tmp_path, "bp = 4.0", "bp = 1e39")
    assert main(["check-gains", str(path)]) == 2
    assert "[teleop] bp = 1e+39 is beyond the float range" in capsys.readouterr().err


def test_margin_that_holds_only_in_double_is_a_warning(tmp_path, capsys):
    # eps = 3.9999999 rounds to 4 = b/m in float32: the float firmware's (6) margin is 0
    path = _variant(tmp_path, "eps = 2.0 ", "eps = 3.9999999 ")
    assert main(["check-gains", str(path)]) == 0  # the derived conditions hold (in double)
    out = capsys.readouterr().out
    assert "but not in float32 (0): the float flight build's init" in out
    assert "Q > 0 (V1_dot < 0): b - eps*m > 0: holds in double" in out  # in the warnings


def test_q_max_beyond_the_runtime_range_is_a_warning(tmp_path, capsys):
    path = _variant(tmp_path, "q_max = 0.12 ", "q_max = 20.0 ")
    main(["check-gains", str(path)])
    out = capsys.readouterr().out
    assert "[teleop] q_max = 20 m is outside the firmware runtime's range" in out
    assert "QS_COMMAND_MAX = 16] m" in out


def test_rate_beyond_double_precision_is_a_warning():
    config = dataclasses.replace(load(EXAMPLE), b=1e300)
    report = run_checks(config)
    assert any("Theorem 1's rate c = 0 1/s is not a positive number" in w for w in report.warnings)


def test_gains_unstable_at_the_control_rate_fail_although_theorem_1_holds(tmp_path, capsys):
    """A review's probe: `tune --tau-ve 1e-9` proposed alpha = 1e9, which every continuous-time
    condition accepts and no 200 Hz loop can fly.  alpha = 420 is unstable sampled at 200 Hz
    (tests/sim_core_test.py shows it in the simulation), and stable at 400 Hz."""
    path = _variant(tmp_path, "alpha = 6.0 ", "alpha = 420.0 ")
    assert main(["check-gains", str(path)]) == 1
    out = capsys.readouterr().out
    assert "[FAILS] control sampling ((4)+(7) held for a step, linearised): horizontal" in out
    assert "sampled at [link] control_rate_hz = 200 Hz is unstable (spectral radius 1.121" in out
    assert "[FAILS] Q of (5)" not in out  # the continuous-time conditions hold
    text = path.read_text().replace("control_rate_hz = 200.0", "control_rate_hz = 400.0", 1)
    text = text.replace("feedback_rate_hz = 200.0", "feedback_rate_hz = 400.0", 1)
    faster = tmp_path / "faster.toml"
    faster.write_text(text)
    assert main(["check-gains", str(faster)]) == 0
    assert "[holds] control sampling" in capsys.readouterr().out


def test_sampled_check_that_cannot_be_evaluated_fails(tmp_path, capsys):
    """m = 1e-300 overflows the one-step map: that was a warning and exit 0 (not shown stable
    is no pass, as for Prop. 1)."""
    path = _variant(tmp_path, "\nm = 0.5 ", "\nm = 1e-300 ")
    assert main(["check-gains", str(path)]) == 1
    out = capsys.readouterr().out
    assert "[FAILS] control sampling ((4)+(7) held for a step, linearised): at 200 Hz" in out
    assert "could not be evaluated (the sampled error system overflows" in out


def test_failing_6_is_named_not_blamed_on_precision(tmp_path, capsys):
    # eps in (b/m, (b + sqrt(b^2 + 4 k m))/(2 m)) = (4, 4.83): P2 > 0 but Q2 is not, so
    # Theorem 1's c would be negative; the derived (6) row is the reason, and the printed
    # (6), failing with it, is no contrast to it.
    path = _variant(tmp_path, "eps = 2.0 ", "eps = 4.5 ")
    assert main(["check-gains", str(path)]) == 1
    out = capsys.readouterr().out
    assert "[FAILS] Q of (5), cf. printed (6)" in out and "eps = 4.5 is not below" in out
    assert "c: not evaluated" in out and "Theorem 1's rate is not evaluated" in out
    assert "double precision" not in out
    assert "printed (6): eps < b/m fails" not in out.split("Warnings")[-1]


def test_link_defaults_against_the_haptic_rate_say_they_are_defaults(tmp_path, capsys):
    """Without a [link] table its defaults are checked: the refusal says the value is one."""
    text = EXAMPLE.read_text().replace("rate_hz = 1000.0", "rate_hz = 50.0", 1)
    path = tmp_path / "nolink.toml"
    path.write_text(text[: text.index("[link]")])
    assert main(["check-gains", str(path)]) == 2
    err = capsys.readouterr().err
    assert "[link] command_rate_hz = 100.0 must not exceed the haptic rate 50.0 Hz" in err
    assert "the value is [link]'s default (the configuration has no [link] table)" in err


def test_sampled_passivity_failure_is_named(tmp_path, capsys):
    path = _variant(tmp_path, "D_device = [1.2, 1.2, 1.2]", "D_device = [0.5, 1.2, 1.2]")
    assert main(["check-gains", str(path)]) == 1
    assert "sampled passivity fails on axis x" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ("\nm = 0.5", "\n#", "[uav] is missing key 'm'"),
        ("rate_hz = 1000.0", "rate_hz = 'fast'", "[master] rate_hz must be a number"),
    ],
)
def test_bad_config_exit_2_without_traceback(tmp_path, old, new, needle):
    path = _variant(tmp_path, old, new)
    proc = subprocess.run(
        [sys.executable, "-m", "quadstep.cli", "check-gains", str(path)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ("bp = 4.0 ", "bp = 0.0 ", "bp = 0 is not positive"),
        ("gamma = 10.0 ", "gamma = 0.0 ", "gamma = 0 is not positive"),
        ("gamma = 10.0 ", "gamma = -1.0 ", "gamma = -1 is not positive"),
    ],
)
def test_non_positive_gain_fails_named_without_traceback(tmp_path, old, new, needle):
    """A failing positivity hypothesis is a failing derived row (exit 1); what divides by the
    gains (Prop. 1, the printed forms, Theorem 1's rate) is skipped with a warning."""
    path = _variant(tmp_path, old, new)
    proc = subprocess.run(
        [sys.executable, "-m", "quadstep.cli", "check-gains", str(path)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1, proc.stderr
    assert needle in proc.stdout
    assert "were not evaluated" in proc.stdout
    assert "Traceback" not in proc.stderr + proc.stdout


def test_more_obstacles_than_runtime_slots_is_a_warning(tmp_path, capsys):
    text = EXAMPLE.read_text()
    block = text[text.index("[[obstacle]]") : text.index("[link]")]
    extra = "".join(block.replace("3.0, 0.0, -1.0", f"{10 + 3 * i}.0, 0.0, -1.0") for i in range(4))
    path = tmp_path / "five.toml"
    path.write_text(text.replace("[link]", extra + "[link]", 1))
    assert main(["check-gains", str(path)]) == 0
    assert "5 obstacles configured, more than the firmware runtime's" in capsys.readouterr().out


def test_generate_refuses_zero_obstacle_columns(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "quadstep.cli",
            "generate",
            "--obstacles",
            "0",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "--obstacles: must be >= 1, got 0" in proc.stderr and "Traceback" not in proc.stderr


def test_shared_integer_argument_type_names_the_bound():
    import argparse

    from quadstep.argtypes import SEED, int_at_least

    parse = int_at_least(3)
    assert parse("3") == 3 and SEED("0") == 0
    with pytest.raises(argparse.ArgumentTypeError, match=r"must be >= 3, got 2"):
        parse("2")
    with pytest.raises(argparse.ArgumentTypeError, match=r"'x' is not an integer"):
        parse("x")
    with pytest.raises(argparse.ArgumentTypeError, match=r"must be >= 0 \(a NumPy seed\), got -1"):
        SEED("-1")
