"""Bounded coverage-guided fuzzing of the link decoders (fuzz/): no crash, coverage floor.

Four harnesses, each run for FUZZ_SECONDS on the committed seeds fuzz/corpus/{raw,signed}/
(new inputs go to a temporary directory, the corpus is not modified):

* atheris on teleop/protocol.py (fuzz/python_decoder_fuzz.py --mode=raw / --mode=signed);
* libFuzzer + ASan/UBSan on firmware_c/link/qs_link.c (fuzz/c_decoder_fuzz.c, built by
  ``make -C firmware_c/link fuzz-build`` as build/fuzz_raw and build/fuzz_signed).

The ``signed`` harnesses sign well-formed packets with the test key, so they get past the
tag check into the field checks, sessions and replay window.  The floors below are under
what the seeds alone reach, so a slow machine passes; a decoder or harness that stops
reaching the payload checks fails.  Missing atheris / clang: skip locally, fail with CI=true.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import in_ci

ROOT = Path(__file__).resolve().parents[1]
FUZZ = ROOT / "fuzz"
LINK_DIR = ROOT / "firmware_c" / "link"
FUZZ_SECONDS = 10
#: libFuzzer "cov:" (edges) of the final DONE line, and for Python the line coverage (%) of
#: the decoder functions of protocol.py (parse, ReplayWindow, Onboard/Master.receive ...).
PY_COV_FLOOR = {"raw": 70, "signed": 90}
PY_LINE_FLOOR = {"raw": 80.0, "signed": 90.0}
C_COV_FLOOR = {"raw": 85, "signed": 130}
_DONE = re.compile(r"^#\d+\s+DONE\s+cov: (\d+) ft: (\d+)", re.M)


def _missing(message: str) -> None:
    if in_ci():
        pytest.fail(f"{message} (CI=true: optional tools are mandatory)")
    pytest.skip(message)


def _done_cov(output: str) -> tuple[int, int]:
    found = _DONE.findall(output)
    assert found, f"no libFuzzer DONE line in:\n{output[-3000:]}"
    cov, ft = found[-1]
    return int(cov), int(ft)


def _run(cmd: list[str], timeout: float) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"{cmd} exited {proc.returncode} (crash?):\n{out[-6000:]}"
    return proc


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["raw", "signed"])
def test_python_decoder_fuzz(mode: str, tmp_path: Path) -> None:
    try:
        import atheris  # noqa: F401
    except ImportError:
        _missing("atheris not importable (pip install atheris==3.0.0); needed for fuzzing")
    harness = str(FUZZ / "python_decoder_fuzz.py")
    corpus = str(FUZZ / "corpus" / mode)
    proc = _run(
        [
            sys.executable,
            harness,
            f"--mode={mode}",
            f"-max_total_time={FUZZ_SECONDS}",
            "-seed=1",
            str(tmp_path),
            corpus,
        ],
        timeout=FUZZ_SECONDS * 6 + 30,
    )
    cov, ft = _done_cov(proc.stdout + proc.stderr)
    assert cov >= PY_COV_FLOOR[mode], (cov, ft)
    report = _run(
        [sys.executable, harness, f"--mode={mode}", "--line-coverage", str(tmp_path), corpus],
        timeout=120,
    )
    lines = json.loads(report.stdout)
    print(f"python {mode}: cov {cov} ft {ft}, decoder lines {lines['percent']}%")
    assert lines["percent"] >= PY_LINE_FLOOR[mode], lines


_TOOLCHAIN_PROBE = """#include <sodium.h>
#include <stddef.h>
#include <stdint.h>
int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  (void)data; (void)size; return sodium_init() < 0;
}
"""


@pytest.fixture(scope="module")
def c_fuzzers(tmp_path_factory) -> Path:
    # The tools first: only their absence may skip; a failing build with them is a failure.
    probe = tmp_path_factory.mktemp("fuzz_probe")
    (probe / "probe.c").write_text(_TOOLCHAIN_PROBE)
    try:
        tools = subprocess.run(
            ["clang", "-fsanitize=fuzzer", "probe.c", "-lsodium", "-o", "probe"],
            cwd=probe, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    except FileNotFoundError:
        _missing("clang not found (clang with libFuzzer, libclang-rt-14-dev, libsodium-dev)")
    if tools.returncode != 0:
        _missing(
            "clang cannot build a libFuzzer target with libsodium (libclang-rt-14-dev, "
            f"libsodium-dev needed):\n{tools.stderr}"
        )
    proc = subprocess.run(
        ["make", "-C", str(LINK_DIR), "fuzz-build"], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, f"make -C firmware_c/link fuzz-build:\n{proc.stdout}{proc.stderr}"
    return LINK_DIR / "build"


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["raw", "signed"])
def test_c_decoder_fuzz(mode: str, tmp_path: Path, require_executable, request) -> None:
    require_executable("clang", "libFuzzer harnesses of firmware_c/link (fuzz/c_decoder_fuzz.c)")
    build = request.getfixturevalue("c_fuzzers")
    proc = _run(
        [
            str(build / f"fuzz_{mode}"),
            f"-max_total_time={FUZZ_SECONDS}",
            "-seed=1",
            str(tmp_path),
            str(FUZZ / "corpus" / mode),
        ],
        timeout=FUZZ_SECONDS * 6 + 30,
    )
    cov, ft = _done_cov(proc.stdout + proc.stderr)
    print(f"C {mode}: cov {cov} ft {ft}")
    assert cov >= C_COV_FLOOR[mode], (cov, ft)
