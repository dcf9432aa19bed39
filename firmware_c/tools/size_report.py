#!/usr/bin/env python3
"""Flash and RAM per module of the ARM float build, from the GNU ld map file.

Usage: size_report.py MAP --objects A.o,B.o,... [--budget budget.json]
       size_report.py MAP --objects A.o,B.o,... --image NAME [--budget budget.json]

MAP is the map (-Wl,-Map) of an image linked with --gc-sections (tools/size_main.c keeps
every public runtime function alive), so only the input sections that survived garbage
collection are counted.  Every input section is attributed to its object file and
classified by its name: .text* -> text, .rodata* -> rodata, .data* -> data, .bss* and
COMMON -> bss (other sections, e.g. .ARM.exidx, count as rodata when they are in the image).
Per module: flash = text + rodata + data (the initial values of .data are stored in flash),
RAM = data + bss.  The listed objects are the firmware (runtime + generated float code); the
library members they pull in (e.g. memset) are listed separately, and the rest of the image
(start-up, newlib with semihosting) is summarised on one line.

Fails (exit 1) when the firmware's flash or RAM exceeds "flash_bytes" / "ram_bytes"
{"firmware": N} in the budget file; "goals" are reported, not enforced.  With
QS_UPDATE_BUDGET=1 in the environment the measured figures are written there instead.
With --image NAME the map is of one deployable image (e.g. the onboard side alone: only
its public functions kept): one line with that image's firmware total (runtime + generated
code) against the goal "goals" / "flash_bytes" -- the goal is per image: the two sides run on
different computers; it scores the flight images "goals" / "flight_images" of the flight build
(image_verdict) -- and against its budget "flash_bytes" / NAME, which is enforced (an
image without a budget entry fails too).  The library members the firmware pulls in (newlib's
memcpy and memset: GCC requires every environment, freestanding ones included, to provide
memcpy, memmove, memset and memcmp, and emits calls to them for struct copies) are reported
on the same line, not counted in the firmware total.
Python 3 standard library only.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

SECTION_RE = re.compile(r"^ (\S+)(?:\s+0x([0-9a-fA-F]+)\s+0x([0-9a-fA-F]+)\s+(.*\S))?\s*$")
CONT_RE = re.compile(r"^\s+0x([0-9a-fA-F]+)\s+0x([0-9a-fA-F]+)\s+(.*\S)\s*$")
MEMBER_RE = re.compile(r"^(\S+\.a)\(([^)]+)\)\s*$")
KINDS = ("text", "rodata", "data", "bss")


def image_verdict(name: str, flash_bytes: int, goal: int, budget: dict) -> str:
    """The goal's verdict on image ``name``: the goal scores the flight images ("goals" /
    "flight_images": the public functions a flight loop calls) of the flight build (images
    named ``*_lto``, linked with -flto); separate compilation is measured against it, saying
    so, and the other images (those with the optional diagnostic texts) are reported outside
    its scope."""
    within = flash_bytes <= goal
    if name.removesuffix("_lto") not in budget.get("goals", {}).get("flight_images", []):
        return f": {'within' if within else 'over'} it, outside its scope: not a flight image"
    if within:
        return ": met"
    if name.endswith("_lto"):
        return ": not met"
    return ": not met by separate compilation (goal: the flight build's)"


def classify(sec: str) -> str | None:
    if sec.startswith((".text", ".glue_7", ".vfp11_veneer", ".v4_bx", ".init", ".fini")):
        return "text"
    if sec.startswith(
        (
            ".rodata",
            ".ARM.exidx",
            ".ARM.extab",
            ".init_array",
            ".fini_array",
            ".preinit_array",
            ".isr_vector",
        )
    ):
        return "rodata"
    if sec.startswith(".data"):
        return "data"
    if sec.startswith((".bss", "COMMON")):
        return "bss"
    return None


def parse_map(text: str) -> tuple[dict[str, dict[str, int]], dict[str, tuple[str, str]]]:
    """Sizes per input file and kind; and library member -> (the first file referencing it,
    the symbol whose reference pulled it in)."""
    lines = text.splitlines()
    # Archive members included, and by whom (the map's first section).
    needed_by: dict[str, tuple[str, str]] = {}
    i = 0
    while i < len(lines) and not lines[i].startswith("Archive member included"):
        i += 1
    i += 1
    while i < len(lines) and not lines[i].startswith(("Discarded input", "Memory Configuration")):
        m = MEMBER_RE.match(lines[i].strip()) if not lines[i].startswith(" ") else None
        if m and i + 1 < len(lines):
            ref = lines[i + 1].strip()
            file, sep, symbol = ref.rpartition(" (")
            if not sep:  # no "(symbol)" on the line
                file, symbol = ref, ""
            needed_by[f"{m.group(1)}({m.group(2)})"] = (file, symbol.rstrip(")"))
            i += 2
            continue
        i += 1
    try:
        start = next(k for k, x in enumerate(lines) if x.startswith("Linker script and memory map"))
    except StopIteration:
        raise SystemExit("size: not a GNU ld map file") from None
    sizes: dict[str, dict[str, int]] = {}
    k = start + 1
    while k < len(lines):
        line = lines[k]
        if line.startswith(("OUTPUT(", "LOAD ", "/DISCARD/")):
            k += 1
            continue
        m = SECTION_RE.match(line)
        if m and not line.startswith("  "):
            sec = m.group(1)
            if m.group(2) is not None:
                size, owner = int(m.group(3), 16), m.group(4)
            elif k + 1 < len(lines) and (c := CONT_RE.match(lines[k + 1])):
                size, owner = int(c.group(2), 16), c.group(3)
                k += 1
            else:
                k += 1
                continue
            kind = classify(sec)
            if kind and size and sec != "*fill*" and not owner.startswith("load address"):
                sizes.setdefault(owner, dict.fromkeys(KINDS, 0))[kind] += size
        k += 1
    return sizes, needed_by


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", type=Path)
    ap.add_argument("--objects", required=True)
    ap.add_argument("--budget", type=Path)
    ap.add_argument("--image", help="one line for this image (no table, no budget)")
    ap.add_argument(
        "--undefined",
        default="",
        help="symbols the firmware objects reference (readelf): the library members that "
        "define them count as needed by the firmware even where the map credits another "
        "file (a link-time unit of -flto is placed after the start-up code)",
    )
    args = ap.parse_args(argv[1:])
    fw = [o for o in re.split(r"[,\s]+", args.objects) if o]
    fw_names = {Path(o).name for o in fw}
    budget = json.loads(args.budget.read_text()) if args.budget else {}
    sizes, needed_by = parse_map(args.map.read_text())

    def is_fw(owner: str) -> bool:
        return Path(owner).name in fw_names and "(" not in owner

    rows = {Path(o).name: v for o, v in sizes.items() if is_fw(o)}
    lib_rows = {}
    fw_undefined = {x for x in re.split(r"[,\s]+", args.undefined) if x}
    for owner, v in sizes.items():
        ref, symbol = needed_by.get(owner, (None, None))
        if ref is not None and Path(ref).name in fw_names:
            lib_rows[owner] = (v, Path(ref).name)
        elif ref is not None and symbol in fw_undefined:
            lib_rows[owner] = (v, ", ".join(sorted(fw_names)))
    rest = dict.fromkeys(KINDS, 0)
    for owner, v in sizes.items():
        if not is_fw(owner) and owner not in lib_rows:
            for kd in KINDS:
                rest[kd] += v[kd]

    def flash(v: dict[str, int]) -> int:
        return v["text"] + v["rodata"] + v["data"]

    def ram(v: dict[str, int]) -> int:
        return v["data"] + v["bss"]

    # A truncated or unparsable map yields no sections: every module would be 0 B and pass
    # every budget.  The runtime's modules (qs_runtime_*.o) always have code where they are
    # linked: in an image at least one of them, in the whole firmware each.
    # The flight build's map has one firmware object, the link-time unit (*.ltrans*.o).
    runtime = sorted(n for n in fw_names if n.startswith("qs_runtime_")) or sorted(fw_names)
    empty = [n for n in runtime if n not in rows or not flash(rows[n])]
    if empty and (not args.image or len(empty) == len(runtime)):
        print(
            f"size: FAIL: {args.map} lists no code of {', '.join(empty)}: a truncated map, or "
            "not the linker map of an image with the firmware"
        )
        return 1
    if args.image:
        image = dict.fromkeys(KINDS, 0)
        for v in rows.values():
            for kd in KINDS:
                image[kd] += v[kd]
        goal = budget.get("goals", {}).get("flash_bytes")
        kept = ", ".join(sorted(n.removesuffix(".o") for n, v in rows.items() if flash(v)))
        if all(".ltrans" in n for n in rows):
            kept = f"one link-time unit ({kept}: -flto, the generated code inlined)"
        verdict = "" if goal is None else image_verdict(args.image, flash(image), goal, budget)
        libs = sorted(
            (owner.split("(")[-1].rstrip(")").removeprefix("lib_a-").removesuffix(".o"), flash(v))
            for owner, (v, _ref) in lib_rows.items()
        )
        lib_flash = sum(n for _m, n in libs)
        lib_text = " + ".join(f"{m} {n} B" for m, n in libs) or "none"
        if os.environ.get("QS_UPDATE_BUDGET") == "1" and args.budget:
            budget.setdefault("flash_bytes", {})[args.image] = flash(image)
            args.budget.write_text(json.dumps(budget, indent=2) + "\n")
        limit = budget.get("flash_bytes", {}).get(args.image)
        print(
            f"size: {args.image} image: runtime + generated flash {flash(image)} B, RAM "
            f"{ram(image)} B (budget {limit} B; goal {goal} B{verdict}); library code it "
            f"needs: {lib_text} (with it {flash(image) + lib_flash} B); modules: {kept}"
        )
        if limit is None:
            print(f"size: OVER BUDGET: no flash_bytes budget for image {args.image!r}")
            return 1
        if flash(image) > limit:
            print(f"size: OVER BUDGET: {args.image} image flash {flash(image)} B > {limit} B")
            return 1
        return 0

    print("size: flash and RAM per module (ARM float build, -ffunction-sections, --gc-sections)")
    header = (
        f"{'module':<34} {'text':>7} {'rodata':>7} {'data':>6} {'bss':>6} {'flash':>7} {'RAM':>6}"
    )
    print(header)
    print("-" * len(header))
    total = dict.fromkeys(KINDS, 0)
    for name in sorted(fw_names):
        v = rows.get(name, dict.fromkeys(KINDS, 0))
        for kd in KINDS:
            total[kd] += v[kd]
        print(
            f"{name:<34} {v['text']:>7} {v['rodata']:>7} {v['data']:>6} {v['bss']:>6} "
            f"{flash(v):>7} {ram(v):>6}"
        )
    print("-" * len(header))
    print(
        f"{'firmware (runtime + generated)':<34} {total['text']:>7} {total['rodata']:>7} "
        f"{total['data']:>6} {total['bss']:>6} {flash(total):>7} {ram(total):>6}"
    )
    lib_total = dict.fromkeys(KINDS, 0)
    notes = []
    for owner, (v, ref) in sorted(lib_rows.items()):
        member = owner.split("(")[-1].rstrip(")").removeprefix("lib_a-").removesuffix(".o")
        lib = Path(owner.split("(")[0]).stem
        label = f"  + {lib} {member}"
        notes.append(f"size: {lib} {member} is linked in for {ref}")
        for kd in KINDS:
            lib_total[kd] += v[kd]
        print(
            f"{label:<34} {v['text']:>7} {v['rodata']:>7} {v['data']:>6} {v['bss']:>6} "
            f"{flash(v):>7} {ram(v):>6}"
        )
    if lib_rows:
        both = {kd: total[kd] + lib_total[kd] for kd in KINDS}
        print(
            f"{'firmware + library code it needs':<34} {both['text']:>7} {both['rodata']:>7} "
            f"{both['data']:>6} {both['bss']:>6} {flash(both):>7} {ram(both):>6}"
        )
    print(
        f"{'(rest of the test image)':<34} {rest['text']:>7} {rest['rodata']:>7} "
        f"{rest['data']:>6} {rest['bss']:>6} {flash(rest):>7} {ram(rest):>6}"
    )

    for note in notes:
        print(note)
    ok = True
    missing = sorted(n for n in fw_names if n not in rows)
    if missing:
        print(f"size: note: nothing kept from {', '.join(missing)}")
    if os.environ.get("QS_UPDATE_BUDGET") == "1" and args.budget:
        budget.setdefault("flash_bytes", {})["firmware"] = flash(total)
        budget.setdefault("ram_bytes", {})["firmware"] = ram(total)
        args.budget.write_text(json.dumps(budget, indent=2) + "\n")
        print(f"size: {args.budget}: flash_bytes / ram_bytes set to the measured figures")
    for name in budget.get("goals", {}).get("flight_images", []):  # the goal must score them
        for image in (name, name + "_lto"):
            if image not in budget.get("flash_bytes", {}):
                print(f"size: FAIL: flight image {image!r} (goals / flight_images) has no budget")
                ok = False
    fb = budget.get("flash_bytes", {}).get("firmware")
    rb = budget.get("ram_bytes", {}).get("firmware")
    goal = budget.get("goals", {}).get("flash_bytes")
    print(
        f"size: firmware flash {flash(total)} B (budget {fb}; both sides and every text, not "
        f"one image: the goal of {goal} B applies to each side's image, below), "
        f"RAM {ram(total)} B (budget {rb})"
    )
    for key, value in (("flash_bytes", fb), ("ram_bytes", rb)):
        if value is None:  # as the image, bench and stack budgets: no entry is a failure
            print(f"size: OVER BUDGET: no {key}.firmware budget in {args.budget}")
            ok = False
    if fb is not None and flash(total) > fb:
        print(f"size: OVER BUDGET: flash {flash(total)} B > {fb} B")
        ok = False
    if rb is not None and ram(total) > rb:
        print(f"size: OVER BUDGET: RAM {ram(total)} B > {rb} B")
        ok = False
    print("SIZE PASS" if ok else "SIZE FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
