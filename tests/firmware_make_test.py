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


def test_minimal_loop_example_builds_and_flies(tmp_path, require_executable):
    """The README's flight-loop example compiles with the project's C flags and runs."""
    cc = require_executable("gcc", "building the firmware_c example")
    root = FIRMWARE.parent
    sources = [
        FIRMWARE / "examples" / "minimal_loop.c",
        *sorted((FIRMWARE / "src").glob("*.c")),
        *sorted((root / "generated").glob("qs_*_f32.c")),
    ]
    exe = tmp_path / "minimal_loop"
    build = subprocess.run(
        [
            cc,
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Wpedantic",
            "-Werror",
            "-Wdouble-promotion",
            f"-I{FIRMWARE / 'include'}",
            f"-I{root / 'generated'}",
            '-DQS_MATH_F32_HEADER="qs_math_f32.h"',
            "-ffp-contract=off",
            "-fno-math-errno",
            *map(str, sources),
            "-lm",
            "-o",
            str(exe),
        ],
        capture_output=True,
        text=True,
    )
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    lam, vp_x = map(float, re.findall(r"[-\d.]+", run.stdout)[:2])
    assert abs(lam - 0.5 * 9.81) < 0.5 and vp_x > 0.05  # hovering; the VP follows q(k)
