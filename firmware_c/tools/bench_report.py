#!/usr/bin/env python3
"""Instruction counts per call from the bench run (make -C firmware_c bench).

Usage: bench_report.py GUEST_OUT ICOUNT_OUT BUDGET_JSON [--budget-key KEY] [--build TITLE]

GUEST_OUT  the bench program's stdout (bench/bench_main.c): one "M <label>" line per
           measured bracket  bench_mark(); call; bench_mark();  then "END"
ICOUNT_OUT the plugin's output (bench/qs_icount.c): "total N", then one "mark C" line per
           execution of bench_mark(), C = executed instructions so far

A call's figure is (C_end - C_begin) minus the same for an empty bracket: the exact number
of instructions the call executes (argument set-up, BL, callee and its callees, return).
Prints a table per label (function[:path]) and per function: calls, min, median, max, mean.
Fails (exit 1) if a function's or label's maximum exceeds its budget, the entry of
BUDGET_JSON[KEY] (default "instructions_max"; make -C firmware_c bench checks the flight
build, linked with -flto, against "instructions_max_lto" and the separately compiled one
against "instructions_max"), if a measured row has no budget entry or a budget entry no
measured row (a new, renamed or vanished path must not pass unchecked), if the counting
self-test (a known 10-instruction call) is off, or if the outputs are inconsistent.  The
goals, "goals" / "instructions", are reported but not enforced; their scope ("goals" /
"_scope") is every path of the default configuration in the flight build, and the paths of
opt-in configurations ("goals" / "opt_in_paths", each with the reason it is outside) are
reported with their cost.  Every measured path of a function that has a goal must be in one
of the two, else the report fails (a new path must not fall outside the goals unnoticed).
A last line sums the goals up for the build.  TITLE names the build in the heading.  With
QS_UPDATE_BUDGET=1 in the environment (make -C firmware_c budget-update) the measured
maxima are written to BUDGET_JSON[KEY] instead of being checked.
Python 3 standard library only.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

PRIMARY = ["qs_controller_f32", "qs_onboard_step", "qs_master_step", "qs_master_on_feedback"]


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("guest", type=Path)
    ap.add_argument("icount", type=Path)
    ap.add_argument("budget", type=Path)
    ap.add_argument("--budget-key", default="instructions_max")
    ap.add_argument("--build", default="")
    args = ap.parse_args(argv[1:])
    guest = args.guest.read_text(errors="replace").splitlines()
    counts = args.icount.read_text().splitlines()
    budget_path = args.budget
    budget = json.loads(budget_path.read_text())
    budget_key = args.budget_key
    update = os.environ.get("QS_UPDATE_BUDGET") == "1"
    limits: dict[str, int] = {} if update else budget.get(budget_key, {})
    if not update and not limits:
        print(f"bench: FAIL: {budget_path} has no {budget_key!r} budgets")
        return 1
    measured: dict[str, int] = {}
    goals: dict[str, int] = budget.get("goals", {}).get("instructions", {})
    opt_in: dict[str, str] = budget.get("goals", {}).get("opt_in_paths", {})
    # the goals are the flight build's (-flto); separate compilation is measured against them
    flight = budget_key.endswith("_lto")

    if "END" not in guest:
        print("bench: FAIL: the bench program did not finish; its output ends with:")
        for line in guest[-5:]:
            print(f"bench:   {line}")
        return 1
    labels = [x[2:].strip() for x in guest if x.startswith("M ")]
    marks = [int(x.split()[1]) for x in counts if x.startswith("mark ")]
    total = next((int(x.split()[1]) for x in counts if x.startswith("total ")), None)
    if len(marks) != 2 * len(labels):
        print(f"bench: FAIL: {len(marks)} marks for {len(labels)} labelled brackets")
        return 1
    deltas = [marks[2 * i + 1] - marks[2 * i] for i in range(len(labels))]
    empty = [d for lab, d in zip(labels, deltas, strict=True) if lab == "_empty"]
    if not empty:
        print("bench: FAIL: no empty bracket measured")
        return 1
    base = min(empty)
    ok = True
    if max(empty) != base:
        print(f"bench: FAIL: empty bracket not constant: {sorted(set(empty))}")
        ok = False
    known = sorted({d - base for lab, d in zip(labels, deltas, strict=True) if lab == "_known10"})
    if known != [10]:
        print(f"bench: FAIL: counting self-test: a 10-instruction call counted as {known}")
        ok = False

    by_label: dict[str, list[int]] = {}
    by_func: dict[str, list[int]] = {}
    for lab, d in zip(labels, deltas, strict=True):
        if lab.startswith("_"):
            continue
        by_label.setdefault(lab, []).append(d - base)
        by_func.setdefault(lab.split(":")[0], []).append(d - base)

    print(
        f"bench: {len(labels)} brackets, {total} instructions executed in all; "
        f"empty bracket = {base} instructions (subtracted), self-test 10 -> {known}"
    )
    print(
        "bench: instructions per call on the emulated Cortex-M4F (QEMU mps2-an386, -O2, "
        f"call included){'; ' + args.build if args.build else ''}"
    )
    header = (
        f"{'function[:path]':<34} {'calls':>6} {'min':>7} {'median':>7} {'max':>7} "
        f"{'mean':>9} {'budget':>7} {'goal':>6}"
    )
    print(header)
    print("-" * len(header))
    funcs = [f for f in PRIMARY if f in by_func] + sorted(f for f in by_func if f not in PRIMARY)
    over: list[str] = []
    over_goal: list[str] = []
    outside: list[str] = []
    unscoped: list[str] = []  # the goals' scope broken: a path in neither list, a stale goal
    # functions whose paths are scored: each measured path must be in goals or opt_in
    scored_funcs = {key.split(":")[0] for key in [*goals, *opt_in] if ":" in key}
    for f in funcs:
        rows = [(f, by_func[f])]
        subs = sorted(lab for lab in by_label if lab.startswith(f + ":"))
        if subs and not (len(subs) == 1 and by_label[subs[0]] == by_func[f]):
            rows += [(lab, by_label[lab]) for lab in subs]
        elif subs:
            rows = [(subs[0], by_func[f])]
        for name, vals in rows:
            lim = limits.get(name)
            goal = goals.get(name)
            mx = max(vals)
            measured[name] = mx
            print(
                f"{name:<34} {len(vals):>6} {min(vals):>7} {int(statistics.median(vals)):>7} "
                f"{mx:>7} {statistics.fmean(vals):>9.1f} {lim if lim is not None else '-':>7} "
                f"{goal if goal is not None else 'opt-in' if name in opt_in else '-':>6}"
            )
            if lim is None:
                if not update:  # a new or renamed path must get its own budget
                    over.append(f"{name}: max {mx}, no budget entry")
            elif mx > lim:
                over.append(f"{name}: max {mx} > budget {lim}")
            if goal is not None and mx > goal:
                over_goal.append(f"{name}: max {mx} > goal {goal}")
            if name in opt_in:
                outside.append(f"{name}: max {mx} ({opt_in[name]})")
            elif goal is None and ":" in name and f in scored_funcs:
                unscoped.append(f"{name}: no goal entry and not an opt-in path")
    for key in limits:
        if key not in measured and not update:  # a budget that checks nothing any more
            over.append(f"{key}: budgeted but not measured")
    for key in [*goals, *opt_in]:
        if key not in measured:  # a goal that scores nothing any more
            unscoped.append(f"{key}: in goals but not measured")
    for f in scored_funcs & set(by_func):  # a call without a path label escapes the goals
        calls = by_func[f]
        labelled = sum(len(v) for lab, v in by_label.items() if lab.startswith(f + ":"))
        if labelled != len(calls):
            unscoped.append(f"{f}: {len(calls) - labelled} calls without a path label")
    if update:
        budget[budget_key] = measured
        budget_path.write_text(json.dumps(budget, indent=2) + "\n")
        print(f"bench: {budget_path}: {budget_key} set to the measured maxima")
    build = "the flight build" if flight else "separate compilation (goals: the flight build's)"
    for o in over_goal:
        print(f"bench: goal not met by {build} (not enforced): {o}")
    for o in outside:
        print(f"bench: opt-in path, outside the goals' scope: {o}")
    scored = sorted(name for name in goals if name in measured)
    print(
        f"bench: goals ({len(scored)} rows: every path of the default configuration): "
        + (f"met by {build}" if not over_goal else f"{len(over_goal)} not met by {build}")
    )
    for o in over:
        print(f"bench: OVER BUDGET: {o}")
    for o in unscoped:
        print(f"bench: FAIL: goals: {o}")
    if over or unscoped:
        ok = False
    print(f"BENCH PASS ({budget_key})" if ok else f"BENCH FAIL ({budget_key})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
