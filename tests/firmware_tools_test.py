"""firmware_c/tools/stack_report.py on hand-made -fstack-usage / call-graph files.

No toolchain needed: the .su and .ci files below are written in GCC's formats, as a
link-time unit of -flto writes them (make -C firmware_c size reads them from the link).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

STACK_REPORT = Path(__file__).resolve().parent.parent / "firmware_c" / "tools" / "stack_report.py"


def _node(title: str, name: str, loc: str, frame: int) -> str:
    return f'node: {{ title: "{title}" label: "{name}\\n{loc}\\n{frame} bytes (static)" }}\n'


def _edge(src: str, dst: str) -> str:
    return f'edge: {{ sourcename: "{src}" targetname: "{dst}" }}\n'


def _worst(out: str, name: str) -> int:
    for line in out.splitlines():
        fields = line.split()
        if fields and fields[0] == name:
            return int(fields[3])
    raise AssertionError(f"no row {name} in:\n{out}")


def test_a_call_to_a_folded_lto_copy_counts_the_deepest_copy(tmp_path: Path):
    """-fipa-icf folds identical static copies (NAME.lto_priv.K) into one body, and a call to
    a folded copy names a title without a node.  Both copies below have the frame 16 B; one
    calls a 100 B function.  The call resolves to either copy, so the worst case is the
    deeper one's: 8 + 16 + 100 B (choosing by frame alone could give 8 + 16)."""
    unit = "./u.o"
    ci = 'graph: { title: "u.o"\n'
    ci += _node("qs_caller", "qs_caller", "a.c:1:1", 8)
    ci += _edge("qs_caller", f"{unit}:helper.lto_priv.1")  # folded: no node of that title
    for k in (0, 2):
        ci += _node(f"{unit}:helper.lto_priv.{k}", "helper", "h.h:5:1", 16)
    ci += _edge(f"{unit}:helper.lto_priv.2", f"{unit}:deep")
    ci += _node(f"{unit}:deep", "deep", "d.c:1:1", 100)
    ci += "}\n"
    (tmp_path / "u.ci").write_text(ci)
    (tmp_path / "u.su").write_text(
        "a.c:1:1:qs_caller\t8\tstatic\nh.h:5:1:helper\t16\tstatic\nd.c:1:1:deep\t100\tstatic\n"
    )
    proc = _report(tmp_path, budget_bytes=124)
    assert _worst(proc.stdout, "qs_caller") == 124, proc.stdout
    assert proc.returncode == 0 and "STACK PASS (stack_bytes)" in proc.stdout, proc.stdout
    # One byte less of budget fails: the deep copy is what the budget is checked against.
    proc = _report(tmp_path, budget_bytes=123)
    assert proc.returncode == 1 and "OVER BUDGET: qs_caller: 124 B > budget 123 B" in proc.stdout


def _report(objdir: Path, budget_bytes: int) -> subprocess.CompletedProcess[str]:
    """stack_report.py on objdir's u.su / u.ci with a budget of budget_bytes for qs_caller."""
    budget = objdir / "budget.json"
    budget.write_text(json.dumps({"stack_bytes": {"qs_caller": budget_bytes}}))
    return subprocess.run(
        [sys.executable, str(STACK_REPORT), "--objdir", str(objdir), "--objects", "u.o",
         "--generated", "qs_caller", "--budget", str(budget)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
