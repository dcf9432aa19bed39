"""quadstep check-gains: exit codes, messages naming the condition, no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from quadstep.cli import main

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
