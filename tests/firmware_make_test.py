"""firmware_c's own make targets: host unit tests (ASan/UBSan) and the Cortex-M4F build."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

FIRMWARE = Path(__file__).resolve().parent.parent / "firmware_c"


def _make(target: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["make", "-C", str(FIRMWARE), f"PYTHON={sys.executable}", target],
        capture_output=True,
        text=True,
        timeout=900,
    )


def test_host_test_runs_unit_tests_under_sanitizers_and_the_cffi_comparison(require_executable):
    """``make host-test``: the C unit tests (float and double, ASan/UBSan), then the runtime
    through cffi against the Python reference (tests/firmware_test.py)."""
    require_executable("make", "building firmware_c")
    proc = _make("host-test")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summaries = re.findall(r"^(\d+) passed, (\d+) failed$", proc.stdout, re.MULTILINE)
    assert len(summaries) == 2  # float and double builds
    assert all(int(passed) > 0 and int(failed) == 0 for passed, failed in summaries)
    cffi = re.search(r"^(\d+) passed in [\d.]+s$", proc.stdout, re.MULTILINE)
    assert cffi and int(cffi.group(1)) > 0, proc.stdout[-3000:]
    assert not re.search(r"\d+ (failed|error)", proc.stdout.splitlines()[-1])


def test_host_test_py_names_a_python_without_the_package(require_executable):
    require_executable("make", "building firmware_c")
    proc = subprocess.run(
        ["make", "-C", str(FIRMWARE), "PYTHON=/bin/false", "host-test-py"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode != 0
    assert "cannot import pytest and quadstep" in proc.stdout, proc.stdout[-2000:]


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
