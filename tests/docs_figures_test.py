"""The instruction, stack and flash figures the docs quote are the measured, enforced ones.

``firmware_c/budget.json`` holds what ``make -C firmware_c bench`` and ``make size`` measured
when the budgets were last written (``make budget-update``), and both targets fail when a
figure grows past it.  The README tables, docs/firmware.md and the header comments quote
those figures by hand; here each quoted figure is read back from its text and compared with
the budget entry it stands for, so a change of the code that moves a figure fails until the
docs say the new one (no make or toolchain needed: text against JSON).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
BUDGET = json.loads((REPO / "firmware_c" / "budget.json").read_text())
README = (REPO / "README.md").read_text()
FIRMWARE_MD = (REPO / "docs" / "firmware.md").read_text()
RUNTIME_H = (REPO / "firmware_c" / "include" / "qs_runtime.h").read_text()

# README instruction table: a phrase of the row's first cell -> (bench label, stack function)
INSTRUCTION_ROWS = {
    "`qs_controller_f32`": ("qs_controller_f32", "qs_controller_f32"),
    "nominal (VP outside every `r_out`)": ("qs_onboard_step:nominal", "qs_onboard_step"),
    "VP inside one obstacle's `r_out`": ("qs_onboard_step:near_obstacle", "qs_onboard_step"),
    "VP inside two obstacles' `r_out`": ("qs_onboard_step:near_two_obstacles", "qs_onboard_step"),
    "provisional move within rounding of `r_in` (recorded": (
        "qs_onboard_step:rounding_guard",
        "qs_onboard_step",
    ),
    "three overlapping active obstacles": ("qs_onboard_step:three_obstacles", "qs_onboard_step"),
    "four overlapping active obstacles": ("qs_onboard_step:four_obstacles", "qs_onboard_step"),
    "provisional move within rounding of `r_in` (item 5's rounding guard), one active": (
        "qs_onboard_step:near_obstacle_guard",
        "qs_onboard_step",
    ),
    "provisional move, two active": ("qs_onboard_step:near_two_obstacles_guard", "qs_onboard_step"),
    "provisional move, four active": ("qs_onboard_step:four_obstacles_guard", "qs_onboard_step"),
    "move within 2B of `r_in`": (
        "qs_onboard_step:four_obstacles_guard_within_2b",
        "qs_onboard_step",
    ),
    "refusal of the last step's provisional move": (
        "qs_onboard_step:four_obstacles_refused",
        "qs_onboard_step",
    ),
    "sub-stepping configuration (`vp_max_substeps = 8`, opt-in)": (
        "qs_onboard_step:substepped",
        "qs_onboard_step",
    ),
    "worst case: 4 overlapping obstacles, 16 sub-steps": (
        "qs_onboard_step:four_obstacles_substepped",
        "qs_onboard_step",
    ),
    "`qs_master_step`": ("qs_master_step", "qs_master_step"),
    "`qs_master_on_feedback` (PSPM)": ("qs_master_on_feedback", "qs_master_on_feedback"),
}

# README flash table: a phrase of the row's first cell -> image of budget "flash_bytes"
FLASH_ROWS = {
    "onboard flight (init": "onboard_flight",
    "onboard flight + `qs_status_string`": "onboard_flight_status",
    "onboard with the diagnostic texts": "onboard",
    "master flight": "master_flight",
    "master with the diagnostic texts": "master",
    "both sides and all texts": "firmware",
}


def _table_rows(text: str) -> list[list[str]]:
    return [
        [cell.strip() for cell in line.strip().strip("|").split("|")]
        for line in text.splitlines()
        if line.startswith("| ") and not line.startswith("|---")
    ]


def _row(rows: list[list[str]], phrase: str) -> list[str]:
    found = [r for r in rows if phrase in r[0]]
    assert len(found) == 1, f"{len(found)} README table rows contain {phrase!r}"
    return found[0]


@pytest.mark.parametrize("phrase", list(INSTRUCTION_ROWS))
def test_readme_instruction_table_is_the_budget(phrase):
    """Columns: the flight build (-flto), separate compilation, the stack of both, the goal."""
    label, function = INSTRUCTION_ROWS[phrase]
    row = _row(_table_rows(README), phrase)
    for cell, key in ((row[1], "instructions_max_lto"), (row[2], "instructions_max")):
        m = re.fullmatch(r"(\d+) / (\d+)", cell)
        assert m, row
        median, worst = int(m.group(1)), int(m.group(2))
        assert worst == BUDGET[key][label], (row, key, label)
        assert median <= worst
    stack = f"{BUDGET['stack_bytes_lto'][function]} B / {BUDGET['stack_bytes'][function]} B"
    assert row[3] == stack, (row, function)
    goal = BUDGET["goals"]["instructions"].get(label)
    if label in BUDGET["goals"]["opt_in_paths"]:  # outside the goals' scope, saying so
        assert goal is None and row[4].startswith("opt-in, outside the goal's scope ("), row
    elif label.startswith("qs_onboard_step"):  # every default path has its goal
        assert goal == 2000, (row, goal)
    if goal is not None:  # the verdict is the flight build's (and says so where only it meets)
        met_lto = BUDGET["instructions_max_lto"][label] <= goal
        met_separate = BUDGET["instructions_max"][label] <= goal
        verdict = row[4].split(":", 1)[1].strip()
        if met_lto and met_separate:
            assert verdict == "met", row
        elif met_lto:
            assert verdict == "met by the flight build", row
        else:
            assert verdict.startswith("not met"), row


@pytest.mark.parametrize("phrase", list(FLASH_ROWS))
def test_readme_flash_table_is_the_budget(phrase):
    """Columns: the flight build (-flto) without and with newlib's memcpy/memset, the same
    separately compiled, the goal (on runtime + generated)."""
    image = FLASH_ROWS[phrase]
    row = _row(_table_rows(README), phrase)
    assert row[3] == f"{BUDGET['flash_bytes'][image]} B", (row, image)
    if image == "firmware":  # the both-sides total is not one image: no flight image, no verdict
        return
    lto = BUDGET["flash_bytes"][image + "_lto"]
    assert row[1] == f"{lto} B", (row, image)
    newlib = {"memcpy": 308, "memset": 164}  # the figures the README's text quotes
    assert "`memcpy` 308 B, `memset` 164 B" in README
    # make size's lines: separately compiled, both sides call both; linked with -flto the
    # master side's struct copies are inlined, and only its memset call is left
    lto_extra = newlib["memset"] + (0 if image.startswith("master") else newlib["memcpy"])
    assert row[2] == f"{lto + lto_extra} B", (row, image)
    assert row[4] == f"{BUDGET['flash_bytes'][image] + sum(newlib.values())} B", (row, image)
    goal = BUDGET["goals"]["flash_bytes"]
    if image not in BUDGET["goals"]["flight_images"]:  # as make size says: the texts are optional
        verdict = f"{'within' if lto <= goal else 'over'} it, outside its scope: not a flight image"
    elif lto <= goal and BUDGET["flash_bytes"][image] <= goal:
        verdict = "met"
    elif lto <= goal:  # as the instruction table: the flight build's, saying so
        verdict = "met by the flight build"
    else:
        verdict = "not met"
    assert row[5] == verdict, (row, goal)


def test_quoted_instruction_maxima_are_the_budget():
    text = " ".join(FIRMWARE_MD.split())
    worst = re.search(
        r"four_obstacles_substepped`\): (\d+) instructions at most separately compiled, "
        r"(\d+) in the flight build",
        text,
    )
    assert worst, "docs/firmware.md: the worst-case figures are not where they were"
    assert int(worst.group(1)) == BUDGET["instructions_max"]["qs_onboard_step"]
    assert int(worst.group(2)) == BUDGET["instructions_max_lto"]["qs_onboard_step"]
    whole = re.search(r"`qs_vp_f32` \((\d+) instructions at most", README)
    assert whole, "README: the qs_vp_f32 figure is not where it was"
    assert int(whole.group(1)) == BUDGET["instructions_max"]["qs_vp_f32"]


def test_header_stack_figures_are_the_budget():
    block = RUNTIME_H[RUNTIME_H.index(" * Stack (float build") :]
    block = block[: block.index("*/")]
    text = " ".join(line.lstrip(" *") for line in block.splitlines())
    flight, separate = text.split("separately compiled:")
    quoted_lto = dict(re.findall(r"(qs_[a-z_]+) (\d+) B", flight))
    assert set(quoted_lto) == {"qs_onboard_step", "qs_onboard_init", "qs_master_on_feedback"}
    for name, nbytes in quoted_lto.items():
        assert int(nbytes) == BUDGET["stack_bytes_lto"][name], name
    quoted = dict(re.findall(r"(qs_[a-z_]+) (\d+) B", separate))
    for name in (
        "qs_onboard_step",
        "qs_onboard_init",
        "qs_master_on_feedback",
        "qs_master_step",
        "qs_onboard_on_command",
    ):
        assert int(quoted[name]) == BUDGET["stack_bytes"][name], name
    assert max(BUDGET["stack_bytes"].values()) == int(quoted["qs_onboard_step"])
