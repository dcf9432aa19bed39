"""``quadstep build``'s verification step and its exit codes (the main job of the README).

The whole job runs in CI's quickstart (``.ci/run`` fails unless it exits 0); these tests
show that its verification can fail, and how it refuses a configuration.
"""

from __future__ import annotations

import numpy as np
import pytest

from quadstep import build, cli, paper_numpy, verify


def test_controller_agreement_is_within_the_tolerances_it_reports(library):
    agreement = build.controller_agreement(library, n=400)
    assert agreement["double"] <= build.DOUBLE_TOLERANCE
    bound = verify.FLOAT_BOUNDS["qs_controller"]
    assert 0.0 < agreement["float"] <= bound  # float rounds: never exactly 0


def test_controller_agreement_sees_a_wrong_reference(library, monkeypatch):
    """A reference whose w1 has the wrong sign (a plausible transcription error of (9))
    is reported far outside the tolerance: the check is not a formality."""
    real = paper_numpy.controller

    def flipped(*args, **kwargs):
        lamdot, w, v_e = real(*args, **kwargs)
        w = np.array(w, dtype=float)
        w[0] = -w[0]
        return lamdot, w, v_e

    monkeypatch.setattr(paper_numpy, "controller", flipped)
    agreement = build.controller_agreement(library, n=400)
    assert agreement["double"] > 1e-3


def test_function_agreement_refuses_a_function_without_a_numpy_twin(library):
    """qs_gain_margins has no twin: its "agreement" was NaN, reported as a number."""
    with pytest.raises(ValueError, match="'qs_gain_margins' has no numpy twin"):
        build.function_agreement(library, "qs_gain_margins")
    with pytest.raises(ValueError, match="n = 0 must be an integer >= 1"):
        build.function_agreement(library, "qs_vp", n=0)


def test_every_checked_function_agrees_within_its_stated_bounds(library):
    for name in build.CHECKED_FUNCTIONS:
        got = build.function_agreement(library, name, n=300)
        assert got["double"] <= build.DOUBLE_TOLERANCE, name
        assert got["float"] <= verify.FLOAT_BOUNDS[name], name


@pytest.mark.parametrize("name", build.CHECKED_FUNCTIONS)
def test_function_agreement_sees_a_wrong_reference(library, monkeypatch, name):
    """One output column off by 1e-6 relative (a transcription-sized error) is seen: the
    double check of every function the build reports is not a formality."""
    real = verify.numpy_reference

    def nudged(fn_name, inputs):
        ref = real(fn_name, inputs)
        ref[:, 0] = ref[:, 0] * (1 + 1e-6) + 1e-6
        return ref

    monkeypatch.setattr(verify, "numpy_reference", nudged)
    assert build.function_agreement(library, name, n=50)["double"] > 1e-7


@pytest.mark.parametrize("command", ["build", "generate"])
def test_out_that_cannot_be_the_output_directory_exits_2_before_any_work(tmp_path, capsys, command):
    a_file = tmp_path / "afile"
    a_file.write_text("")
    for out, needle in (
        (a_file, "exists and is not a directory"),
        (a_file / "x", "cannot create the directory"),  # as quadstep sim says it
    ):
        assert cli.main([command, "--out", str(out)]) == 2
        assert needle in capsys.readouterr().err
    assert cli.main(["generate", "--check", "--out", str(tmp_path / "none")]) == 2
    assert "no such directory" in capsys.readouterr().err
    assert cli.main([command, "--out", ""]) == 2  # Path("") is the current directory
    assert "--out : is empty: give a directory" in capsys.readouterr().err


def test_generate_check_names_the_command_that_regenerates_that_directory(tmp_path, capsys):
    """--check of a directory generated with other options said "run 'quadstep generate'",
    which regenerates generated/ with the default options instead."""
    out = tmp_path / "gen2"
    assert cli.main(["generate", "--out", str(out), "--obstacles", "2"]) == 0
    assert cli.main(["generate", "--check", "--out", str(out), "--obstacles", "2"]) == 0
    capsys.readouterr()
    assert cli.main(["generate", "--check", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"'quadstep generate --out {out}' regenerates it" in err and "commit" not in err


@pytest.mark.parametrize(
    ("text", "needle"),
    [("[uav]\nm = 1\n", "missing table [controller]"), ("not toml [", "quadstep build: ")],
)
def test_unreadable_configuration_exits_2_before_any_work(tmp_path, capsys, text, needle):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert build.run_build(path, tmp_path / "out") == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # nothing generated
