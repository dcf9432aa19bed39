"""The firmware_c make targets pil, bench and size (mk/*.mk), run as a user runs them.

Each test runs ``make -C firmware_c TARGET`` and checks its exit status and key output
lines.  They need the ARM cross compiler and QEMU: a missing tool skips the test with the
reason, except with ``CI=true``, where it fails (CI installs everything).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import in_ci

FIRMWARE = Path(__file__).resolve().parent.parent / "firmware_c"
TOOLS = ("arm-none-eabi-gcc", "qemu-system-arm", "make")
pytestmark = pytest.mark.arm


def _require_tools() -> None:
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if not missing:
        return
    message = f"{', '.join(missing)} not found on PATH; needed for the firmware_c PIL/bench/size"
    if in_ci():
        pytest.fail(f"{message} (CI=true: the tools are mandatory)")
    pytest.skip(message)


def _make(target: str) -> tuple[int, str]:
    _require_tools()
    proc = subprocess.run(
        ["make", "-C", str(FIRMWARE), "-j2", f"PYTHON={sys.executable}", target],
        capture_output=True,
        text=True,
        timeout=600,
    )
    return proc.returncode, proc.stdout + proc.stderr


def _tail(out: str, n: int = 60) -> str:
    return "\n".join(out.splitlines()[-n:])


def _row(out: str, name: str) -> list[str]:
    """The fields of the table row that starts with ``name``."""
    for line in out.splitlines():
        fields = line.split()
        if fields and fields[0] == name:
            return fields
    raise AssertionError(f"no table row {name!r} in:\n{_tail(out)}")


def _tables(out: str, heading: str) -> list[str]:
    """The output split at each line starting with ``heading`` (one part per table)."""
    parts = re.split(rf"^(?={re.escape(heading)})", out, flags=re.M)
    return [p for p in parts if p.startswith(heading)]


def test_pil_host_and_cortex_m4_bit_identical():
    """Both board builds -- the flight build (-flto) and the separately compiled one -- print
    the host's bits."""
    rc, out = _make("pil")
    assert rc == 0, _tail(out)
    for board in ("arm_lto", "arm"):
        assert f"PIL PASS ({board})" in out, _tail(out)
        assert re.search(rf"pil: {board}: outputs bit-identical: \d+ lines", out), _tail(out)
        assert f"{board} (QEMU) exit status 0" in out, _tail(out)
    m = re.search(r"summary events \d+ input_vectors (\d+)", out)
    assert m and int(m.group(1)) >= 1000, _tail(out)
    cats = re.search(r"pil: host: categories (.*)", out)
    assert cats, _tail(out)
    counts = dict(kv.split("=") for kv in cats.group(1).split())
    assert set(counts) == {
        "near_r_in",
        "pspm_projected",
        "lambda_floor",
        "fault",
        "command_limited",
        "vp_limited",  # item 5's limit: the default configuration near an obstacle
        "vp_substepped",
        "vp_provisional",  # item 5's rounding guard
    }
    assert all(int(v) > 0 for v in counts.values()), counts
    assert "nan_in_onboard_outputs 0" in out, _tail(out)


def test_pil_vectors_are_what_the_runtime_records_now():
    """make pil-record-check: the committed stream pil/vectors.c is the closed loop of the
    runtime as it is (recorded again on the host, compared byte for byte but for the
    compiler's version in the banner), so the PIL compares the paths the code takes now."""
    rc, out = _make("pil-record-check")
    assert rc == 0, _tail(out)
    assert "PIL RECORD CHECK PASS: pil/vectors.c, .h up to date" in out, _tail(out)


def test_bench_instruction_counts_within_budget():
    """make bench: a table for the flight build (-flto) and one for separate compilation,
    each within its budget."""
    rc, out = _make("bench")
    assert rc == 0, _tail(out)
    assert "BENCH PASS (instructions_max_lto)" in out, _tail(out)
    assert "BENCH PASS (instructions_max)" in out, _tail(out)
    tables = _tables(out, "bench: instructions per call")
    assert len(tables) == 2, _tail(out)
    assert "flight build" in tables[0].splitlines()[0], tables[0].splitlines()[0]
    assert "separate compilation" in tables[1].splitlines()[0], tables[1].splitlines()[0]
    assert out.count("self-test 10 -> [10]") == 2, _tail(out)
    for table in tables:
        for name in ("qs_controller_f32", "qs_onboard_step", "qs_master_step",
                     "qs_master_on_feedback"):  # fmt: skip
            fields = _row(table, name)
            calls, lo, _median, hi = (int(x) for x in fields[1:5])
            assert calls > 0 and 0 < lo <= hi, fields
        # straight-line generated code: the same count on every call
        fields = _row(table, "qs_controller_f32")
        assert fields[2] == fields[4], fields
        # the synthetic paths ran: the rounding guard (provisional moves) with 1, 2 and 4
        # active obstacles, within 2B of r_in, refusing a move, and 4 obstacles limited and
        # sub-stepped
        synthetic = ("near_obstacle_guard", "near_two_obstacles_guard", "four_obstacles_guard",
                     "four_obstacles_guard_within_2b", "four_obstacles_refused",
                     "three_obstacles", "four_obstacles", "four_obstacles_substepped")  # fmt: skip
        for label in synthetic:
            assert int(_row(table, f"qs_onboard_step:{label}")[1]) > 0, label
        # every step of the guard runs took the guard (none left its band): 40 steps each,
        # and the refusing run's 40 are 20 refusals and the 20 moves they refused; the run
        # 5 km from the origin is within 2B of r_in at every one of its 200 steps
        guard_calls = {"near_obstacle_guard": 40, "near_two_obstacles_guard": 40,
                       "four_obstacles_guard": 60, "four_obstacles_refused": 20,
                       "four_obstacles_guard_within_2b": 200}  # fmt: skip
        for label, calls in guard_calls.items():
            assert int(_row(table, f"qs_onboard_step:{label}")[1]) == calls, label
        assert "qs_onboard_step:guard_run_unguarded" not in table, table


def test_bench_lto_inlining_makes_no_onboard_path_dearer():
    """make bench-lto (the flight build's half of make bench): inlining the generated
    functions into the runtime makes no onboard path dearer than separate compilation (the
    per-obstacle calls are what it saves)."""
    rc, out = _make("bench-lto")
    assert rc == 0, _tail(out)
    assert "BENCH PASS (instructions_max_lto)" in out and "self-test 10 -> [10]" in out, _tail(out)
    separate = json.loads((FIRMWARE / "budget.json").read_text())["instructions_max"]
    paths = [k for k in separate if k.startswith("qs_onboard_step:")]
    assert len(paths) >= 9, paths
    for name in paths:
        hi = int(_row(out, name)[4])
        assert 0 < hi <= separate[name], (name, hi, separate[name])


def test_size_flash_ram_and_stack_within_budget(tmp_path: Path):
    rc, out = _make("size")
    assert rc == 0, _tail(out)
    assert "SIZE PASS" in out, _tail(out)
    assert "STACK PASS (stack_bytes_lto)" in out and "STACK PASS (stack_bytes)" in out, _tail(out)
    flight, separate = out.split("== size: separate compilation")
    # the image keeping every function, then each side's flight image as deployed
    assert flight.count("STACK PASS (stack_bytes_lto)") == 3, _tail(flight)
    for side in ("onboard_flight", "master_flight"):
        assert f"flight build, -flto: the {side} image" in flight, side
    for image in ("onboard", "master", "onboard_flight", "master_flight"):  # -flto, enforced
        flash = re.search(rf"size: {image}_lto image: runtime \+ generated flash (\d+) B", flight)
        assert flash and int(flash.group(1)) > 0, image
    for name in ("qs_onboard_step", "qs_master_on_feedback", "qs_controller_f32", "qs_vp_f32"):
        fields = _row(flight, name)
        assert int(fields[3]) >= int(fields[2]) >= 0, fields  # worst >= own frame
    out = separate
    fields = _row(out, "firmware")
    assert int(fields[-2]) > 0, fields  # flash of runtime + generated code
    for image in ("onboard", "master", "onboard_flight", "master_flight"):  # each enforced
        assert re.search(rf"size: {image} image: runtime \+ generated flash \d+ B", out), image
    for name in ("qs_onboard_step", "qs_master_on_feedback", "qs_controller_f32", "qs_vp_f32"):
        fields = _row(out, name)
        assert int(fields[3]) >= int(fields[2]) >= 0, fields  # worst >= own frame
    for image in ("onboard", "master", "onboard_flight", "master_flight"):  # none parsed as 0 B
        flash = re.search(rf"size: {image} image: runtime \+ generated flash (\d+) B", out)
        assert flash and int(flash.group(1)) > 0, image

    # The report refuses a map it cannot read instead of passing every module as 0 B: the
    # map of the run above, cut after its memory-map header.
    full = (FIRMWARE / "build" / "targets" / "size" / "size.map").read_text()
    cut = full[: full.index("Linker script and memory map")] + "Linker script and memory map\n"
    (tmp_path / "cut.map").write_text(cut)
    objects = " ".join(re.findall(r"^(qs_\w+\.o) +\d+", out, re.M))  # the module table
    assert "qs_runtime_onboard.o" in objects, _tail(out)
    for image in ((), ("--image", "onboard_flight")):
        proc = subprocess.run(
            [sys.executable, str(FIRMWARE / "tools" / "size_report.py"), str(tmp_path / "cut.map"),
             "--objects", objects, "--budget", str(FIRMWARE / "budget.json"), *image],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert proc.returncode == 1 and "lists no code of qs_runtime_" in proc.stdout, proc


def test_quoted_state_sizes_are_the_cortex_m4_sizeof(tmp_path: Path):
    """README and qs_runtime.h quote sizeof(qs_onboard_t) and of its scratch on the target;
    a field added to the state (cmd_limited) moved them and the text stayed behind."""
    _require_tools()
    probe = tmp_path / "sizes.c"
    probe.write_text(
        '#include "qs_runtime.h"\n'
        "char size_state[sizeof(qs_onboard_t)];\n"
        "char size_work[sizeof(((qs_onboard_t*)0)->work)];\n"
    )
    obj = tmp_path / "sizes.o"
    cc = ["arm-none-eabi-gcc", "-std=c99", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard"]
    include = [f"-I{FIRMWARE / 'include'}", f"-I{FIRMWARE.parent / 'generated'}"]
    subprocess.run(
        [*cc, "-mfpu=fpv4-sp-d16", *include, "-c", str(probe), "-o", str(obj)],
        check=True, timeout=60,
    )  # fmt: skip
    nm = subprocess.run(
        ["arm-none-eabi-nm", "-S", str(obj)], capture_output=True, text=True, check=True
    ).stdout
    sizes = {p[3]: int(p[1], 16) for p in (line.split() for line in nm.splitlines()) if len(p) == 4}
    state, work = sizes["size_state"], sizes["size_work"]
    header = (FIRMWARE / "include" / "qs_runtime.h").read_text()
    readme = (FIRMWARE.parent / "README.md").read_text()
    assert f"{work} B of the {state} B of" in " ".join(header.split()), (state, work)
    assert f"`qs_onboard_t` is {state} B including the step's scratch" in " ".join(readme.split())
