"""firmware_c's own make targets: host unit tests (ASan/UBSan) and the Cortex-M4F build."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

FIRMWARE = Path(__file__).resolve().parent.parent / "firmware_c"


def _make(target: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["make", "-C", str(FIRMWARE), target], capture_output=True, text=True, timeout=900
    )


def test_host_unit_tests_under_sanitizers(require_executable):
    require_executable("make", "building firmware_c")
    proc = _make("host-test")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summaries = re.findall(r"^(\d+) passed, (\d+) failed$", proc.stdout, re.MULTILINE)
    assert len(summaries) == 2  # float and double builds
    assert all(int(passed) > 0 and int(failed) == 0 for passed, failed in summaries)


@pytest.mark.arm
def test_cortex_m4f_library_builds_clean(require_executable):
    require_executable("arm-none-eabi-gcc", "the Cortex-M4F build of firmware_c")
    proc = _make("arm")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (FIRMWARE / "build" / "arm" / "libquadstep.a").is_file()
