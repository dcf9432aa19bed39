"""``quadstep build``'s verification step and its exit codes (the main job of the README).

The whole job runs in CI's quickstart (``.ci/run`` fails unless it exits 0); these tests
show that its verification can fail, and how it refuses a configuration.
"""

from __future__ import annotations

import numpy as np
import pytest

from quadstep import build, paper_numpy


def test_controller_agreement_is_within_the_tolerances_it_reports(library):
    agreement = build.controller_agreement(library, n=400)
    assert agreement["double"] <= build.DOUBLE_TOLERANCE
    assert 0.0 < agreement["float"] <= build.FLOAT_TOLERANCE  # float rounds: never exactly 0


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
    assert agreement["double"] > 1e-3 and agreement["float"] > 1e-3


@pytest.mark.parametrize(
    ("text", "needle"),
    [("[uav]\nm = 1\n", "missing table [controller]"), ("not toml [", "quadstep build: ")],
)
def test_unreadable_configuration_exits_2_before_any_work(tmp_path, capsys, text, needle):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert build.run_build(path, tmp_path / "out") == 2
    assert needle in capsys.readouterr().out
    assert not (tmp_path / "out").exists()  # nothing generated
