"""firmware_c/tools/stack_report.py on hand-made -fstack-usage / call-graph files.

No toolchain needed: the .su and .ci files below are written in GCC's formats, as a
link-time unit of -flto writes them (make -C firmware_c size reads them from the link).
"""

from __future__ import annotations

import importlib.util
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


BENCH_REPORT = STACK_REPORT.parent / "bench_report.py"


def _bench(tmp_path: Path, runs: dict[str, int], budget: dict, key: str) -> str:
    """bench_report.py on a hand-made run: one bracket per label of ``runs`` (its count),
    after the empty and the 10-instruction self-test brackets (2 and 12 instructions)."""
    brackets = {"_empty": 2, "_known10": 12} | {lab: n + 2 for lab, n in runs.items()}
    guest, marks, total = [], [], 0
    for label, count in brackets.items():
        guest.append(f"M {label}")
        marks += [f"mark {total}", f"mark {total + count}"]
        total += count + 5
    (tmp_path / "guest.txt").write_text("\n".join([*guest, "END"]) + "\n")
    (tmp_path / "icount.txt").write_text("\n".join([f"total {total}", *marks]) + "\n")
    (tmp_path / "budget.json").write_text(json.dumps(budget))
    proc = subprocess.run(
        [sys.executable, str(BENCH_REPORT), str(tmp_path / "guest.txt"),
         str(tmp_path / "icount.txt"), str(tmp_path / "budget.json"), "--budget-key", key],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    return f"rc={proc.returncode}\n{proc.stdout}"


def test_bench_goals_score_the_default_paths_and_report_opt_in_paths(tmp_path: Path):
    """The goals' scope (budget.json "goals"): a default path over its goal is "not met" by
    the build, an opt-in path is reported outside the scope, whatever it costs; the goals are
    reported, not enforced, but a path in neither list, or a goal nothing measures, fails."""
    runs = {"qs_step:nominal": 1500, "qs_step:busy": 2100, "qs_step:substepped": 9000}
    limits = {"qs_step": 9000} | runs
    goals = {
        "instructions": {"qs_step:nominal": 2000, "qs_step:busy": 2000},
        "opt_in_paths": {"qs_step:substepped": "sub-steps"},
    }
    budget = {"goals": goals, "instructions_max_lto": limits, "instructions_max": limits}
    out = _bench(tmp_path, runs, budget, "instructions_max_lto")
    assert out.startswith("rc=0") and "BENCH PASS (instructions_max_lto)" in out, out
    assert "goal not met by the flight build (not enforced): qs_step:busy: max 2100" in out
    assert "qs_step:nominal: max" not in out, out
    assert "outside the goals' scope: qs_step:substepped: max 9000 (sub-steps)" in out, out
    assert "goals (2 rows: every path of the default configuration): 1 not met by the flight" in out
    # the separately compiled build is scored against the same goals, saying they are the
    # flight build's
    out = _bench(tmp_path, runs, budget, "instructions_max")
    assert "goal not met by separate compilation (goals: the flight build's)" in out, out
    # all within: met
    budget["goals"]["instructions"]["qs_step:busy"] = 2100
    out = _bench(tmp_path, runs, budget, "instructions_max_lto")
    assert "goals (2 rows: every path of the default configuration): met by the flight" in out
    # a path in neither list fails, and so does a goal of a path that is not measured
    del budget["goals"]["opt_in_paths"]["qs_step:substepped"]
    budget["goals"]["instructions"]["qs_step:gone"] = 2000
    out = _bench(tmp_path, runs, budget, "instructions_max_lto")
    assert out.startswith("rc=1") and "BENCH FAIL (instructions_max_lto)" in out, out
    assert "FAIL: goals: qs_step:substepped: no goal entry and not an opt-in path" in out, out
    assert "FAIL: goals: qs_step:gone: in goals but not measured" in out, out
    # and so does a call of the function without a path label (it would escape the goals)
    del budget["goals"]["instructions"]["qs_step:gone"]
    budget["goals"]["opt_in_paths"]["qs_step:substepped"] = "sub-steps"
    out = _bench(tmp_path, {**runs, "qs_step": 1000}, budget, "instructions_max_lto")
    assert "FAIL: goals: qs_step: 1 calls without a path label" in out, out


def test_flash_goal_scores_the_flight_images_of_the_flight_build():
    """size_report.image_verdict: the flash goal scores the listed flight images; linked
    separately an image that misses says the goal is the flight build's, and an image with the
    diagnostic texts is reported outside the scope, within or over the goal."""
    spec = importlib.util.spec_from_file_location(
        "size_report", STACK_REPORT.parent / "size_report.py"
    )
    assert spec is not None and spec.loader is not None
    size_report = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(size_report)
    budget = {"goals": {"flash_bytes": 100, "flight_images": ["side_flight"]}}
    verdict = size_report.image_verdict
    assert verdict("side_flight_lto", 100, 100, budget) == ": met"
    assert verdict("side_flight_lto", 101, 100, budget) == ": not met"
    assert verdict("side_flight", 99, 100, budget) == ": met"
    assert verdict("side_flight", 101, 100, budget) == (
        ": not met by separate compilation (goal: the flight build's)"
    )
    assert (
        verdict("side_lto", 101, 100, budget) == ": over it, outside its scope: not a flight image"
    )
    assert verdict("side", 50, 100, budget) == ": within it, outside its scope: not a flight image"
