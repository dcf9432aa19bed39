#!/usr/bin/env python3
"""Worst-case stack of the firmware's functions from GCC's -fstack-usage and call graph.

Usage:
  stack_report.py --list-public qs_runtime.h [qs_math_f32.h ...]   (the public function names)
  stack_report.py --objdir DIR --objects A.o,B.o,... --header qs_runtime.h
                  --generated NAME,... [--elf IMAGE --objdump OBJDUMP --nm NM]
                  [--budget budget.json] [--budget-key KEY] [--build TITLE]
                  [--functions NAME,...]

KEY: the budget entry checked and written (default "stack_bytes"; make size checks the
separately compiled objects against it and the flight build's link-time unit, -flto,
against "stack_bytes_lto").  --functions restricts the report to the functions of one
deployed image (make size checks each side's flight image against the budget measured on
the image that keeps every function: inlining may differ between them); it never writes the
budget.

DIR holds, for every object X.o compiled with -fstack-usage -fcallgraph-info=su, the files
X.su (one line per function: "file:line:col:name<TAB>bytes<TAB>qualifier") and X.ci (the
call graph in VCG form: a node per function, with "N bytes (qualifier)" in its label when
the function is defined in that unit, and an edge per call site).  Only the listed objects
are read: the firmware (runtime and generated float code).

The frame of each function is taken from .su (cross-checked with the .ci label); the call
graph from .ci (GCC titles a static function "file:name" there).  A call from unit U to a
name resolves to U's own definition if there is one (static functions), else to the unique
definition in another unit (in a link-time unit of -flto, a call to a static copy
NAME.lto_priv.K that was folded into another copy of the same source function resolves to
every copy of it, and the deepest counts);
otherwise it is an external function, a library routine such
as memset or memcpy that the compiler may call for struct copies and initialisers.  Its
stack is measured in the linked image (--elf): the function is disassembled and must be a
leaf (no BL/BLX, no branch out of its body); its stack is the sum of every push, vpush,
stmdb/str/strd with sp write-back and sub sp in it (an upper bound).  Without --elf, or
when the analysis fails, "stack_external_assumed" {name: bytes} of the budget file is used
if it lists the function, else it is an error.  The worst case of a function is its frame
plus the largest worst case of its callees.  Errors: a dynamic stack frame (alloca / VLA:
"dynamic" or "dynamic,bounded"), recursion (a cycle in the call graph), an indirect call
(the callee is unknown), an external function whose stack is unknown, a name defined in
several units and called from none of them.

Reported: every public function of the runtime (the functions declared in --header) and
every generated entry point (--generated, e.g. qs_vp_f32), with frame, worst case and the
deepest call chain.  Exit 1 on any error in their call trees or when a worst case exceeds
"stack_bytes" in the budget file, or when a reported function has no budget entry or a budget
entry names no reported function ("goals" are reported, not enforced).  With
QS_UPDATE_BUDGET=1 in the environment the measured worst cases are written there instead.
Python 3 standard library only.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

QSTR = r'"((?:[^"\\]|\\.)*)"'  # a quoted VCG string
NODE_RE = re.compile(r"node:\s*\{\s*title:\s*" + QSTR + r"\s*label:\s*" + QSTR)
EDGE_RE = re.compile(r"edge:\s*\{\s*sourcename:\s*" + QSTR + r"\s*targetname:\s*" + QSTR)
BYTES_RE = re.compile(r"(\d+) bytes \(([^)]*)\)")
LTO_PRIV_RE = re.compile(r"\.lto_priv\.\d+$")


@dataclass
class Func:
    unit: str  # object stem
    name: str
    loc: str  # file:line:col
    frame: int
    qualifier: str
    callees: list[str] = field(default_factory=list)  # raw target names
    display: str = ""


@dataclass
class Graph:
    funcs: dict[tuple[str, str], Func] = field(default_factory=dict)
    by_name: dict[str, list[tuple[str, str]]] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)


def _unescape(s: str) -> str:
    return s.replace('\\"', '"').replace("\\\\", "\\")


def parse_su(path: Path) -> dict[tuple[str, str], tuple[int, str]]:
    """(location, name) -> (bytes, qualifier) for one .su file."""
    out: dict[tuple[str, str], tuple[int, str]] = {}
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        locname, nbytes, qual = line.rsplit("\t", 2)
        loc, name = locname.rsplit(":", 1)
        out[(loc, name)] = (int(nbytes), qual.strip())
    return out


def load(objdir: Path, objects: list[str]) -> Graph:
    g = Graph()
    for obj in objects:
        stem = Path(obj).stem
        su_path, ci_path = objdir / f"{stem}.su", objdir / f"{stem}.ci"
        if not su_path.exists() or not ci_path.exists():
            g.errors.append(
                f"{stem}: missing {su_path.name} or {ci_path.name} "
                "(compile with -fstack-usage -fcallgraph-info=su)"
            )
            continue
        su = parse_su(su_path)
        text = ci_path.read_text()
        defined: dict[str, Func] = {}
        seen_su: set[tuple[str, str]] = set()
        for m in NODE_RE.finditer(text):
            title, label = _unescape(m.group(1)), m.group(2)
            parts = label.split("\\n")
            bm = BYTES_RE.search(label)
            if bm is None:
                continue  # declaration only (external) or the indirect-call placeholder
            loc = parts[1] if len(parts) > 1 else "?"
            frame, qual = int(bm.group(1)), bm.group(2)
            name = parts[0] if parts and parts[0] else title  # a static one: title "file:name"
            su_entry = su.get((loc, name)) or su.get((loc, title))
            if su_entry is None:
                g.errors.append(
                    f"{stem}: {title} ({loc}) is in the call graph but not in {su_path.name}"
                )
            else:
                if su_entry[0] != frame or su_entry[1] != qual:
                    g.errors.append(
                        f"{stem}: {title}: .su says {su_entry}, .ci says {(frame, qual)}"
                    )
                frame, qual = su_entry
            f = Func(stem, title, loc, frame, qual, display=name)
            defined[title] = f
            seen_su.add((loc, name))
            g.funcs[(stem, title)] = f
            g.by_name.setdefault(title, []).append((stem, title))
        for m in EDGE_RE.finditer(text):
            src, dst = _unescape(m.group(1)), _unescape(m.group(2))
            if src in defined:
                defined[src].callees.append(dst)
        for (loc, name), (frame, qual) in su.items():
            if (loc, name) not in seen_su and name not in defined:
                # in .su but not in the graph: a function with no node (should not happen)
                f = Func(stem, name, loc, frame, qual, display=name)
                g.funcs[(stem, name)] = f
                g.by_name.setdefault(name, []).append((stem, name))
    return g


@dataclass
class Result:
    worst: int
    chain: list[str]
    errors: list[str]


def analyse(
    g: Graph,
    external: dict[str, int],
    leaf: dict[str, tuple[int, str]],
    leaf_errors: dict[str, str],
) -> Callable[[tuple[str, str]], Result]:
    memo: dict[tuple[str, str], Result] = {}
    on_stack: set[tuple[str, str]] = set()

    def resolve(unit: str, name: str) -> list[tuple[str, str]]:
        """The definition a call resolves to; several where any of them may be it."""
        if (unit, name) in g.funcs:
            return [(unit, name)]
        defs = g.by_name.get(name, [])
        if len(defs) == 1:
            return defs
        # A link-time unit (-flto) numbers the static copies of one source function
        # (NAME.lto_priv.K) and may fold identical ones into one body (-fipa-icf): a call to a
        # folded copy names a title with no node.  It resolves to one of the copies of the
        # same source function (same name and location); each is analysed, and the deepest
        # counts.
        base = LTO_PRIV_RE.sub("", name)
        if base != name:
            copies = [k for k in g.funcs if k[0] == unit and LTO_PRIV_RE.sub("", k[1]) == base]
            if copies and len({g.funcs[k].loc for k in copies}) == 1:
                return copies
        return []

    def visit(key: tuple[str, str]) -> Result:
        if key in memo:
            return memo[key]
        f = g.funcs[key]
        errors: list[str] = []
        fname = f.display or f.name
        if "dynamic" in f.qualifier:
            errors.append(f"{fname} ({f.loc}): dynamic stack frame ({f.qualifier})")
        on_stack.add(key)
        best = Result(0, [], [])
        for callee in dict.fromkeys(f.callees):  # unique, in order
            if callee == "__indirect_call":
                errors.append(f"{fname}: indirect call (callee and its stack unknown)")
                continue
            targets = resolve(f.unit, callee)
            if not targets:
                if len(g.by_name.get(callee, [])) > 1:
                    errors.append(f"{fname}: calls {callee}, defined in several units")
                    continue
                if callee in leaf:
                    nbytes, how = leaf[callee]
                    r = Result(nbytes, [f"{callee} [{how} {nbytes}]"], [])
                elif callee in external:
                    r = Result(external[callee], [f"{callee} [assumed {external[callee]}]"], [])
                else:
                    why = leaf_errors.get(callee, "not analysed (no --elf)")
                    errors.append(
                        f"{fname}: calls external {callee} whose stack is unknown: {why} "
                        "(or list it in stack_external_assumed of budget.json)"
                    )
                    continue
            elif any(t in on_stack for t in targets):
                errors.append(f"{fname}: recursion through {callee}")
                continue
            else:  # the deepest of the copies a call may reach; the errors of every one
                results = [visit(t) for t in targets]
                r = max(results, key=lambda res: res.worst)
                errors.extend(e for res in results if res is not r for e in res.errors)
            errors.extend(r.errors)
            if r.worst > best.worst or not best.chain:
                best = Result(r.worst, r.chain, [])
        on_stack.discard(key)
        res = Result(f.frame + best.worst, [fname] + best.chain, list(dict.fromkeys(errors)))
        memo[key] = res
        return res

    return visit


REG_BYTES = {"r": 4, "s": 4, "d": 8}
COND_BRANCH_RE = re.compile(r"b(eq|ne|cs|cc|hs|lo|mi|pl|vs|vc|hi|ls|ge|lt|gt|le)")
STORES = ("str", "strd", "strb", "strh", "vstr")
SP_READERS = ("add", "ldr", "ldm", "pop", "vpop", "cmp", "str")


def _reglist_bytes(reglist: str) -> int:
    """Bytes pushed by a register list such as "{r4, r5, lr}" or "{d8-d11}"."""
    total = 0
    for item in reglist.strip("{} ").split(","):
        item = item.strip()
        if not item:
            continue
        m = re.fullmatch(r"([rsd])(\d+)-[rsd]?(\d+)", item)
        if m:
            total += REG_BYTES[m.group(1)] * (int(m.group(3)) - int(m.group(2)) + 1)
        elif item[0] in "sd" and item[1:].isdigit():
            total += REG_BYTES[item[0]]
        else:
            total += 4  # r0-r15, sl, fp, ip, lr, ...
    return total


def leaf_stack(elf: Path, name: str, objdump: str, nm: str) -> tuple[int, str]:
    """Upper bound of the stack of leaf function `name` in the linked image `elf`."""
    out = subprocess.run(
        [nm, "-S", "--defined-only", str(elf)], capture_output=True, text=True, check=True
    ).stdout
    addr = size = None
    for line in out.splitlines():
        f = line.split()
        if len(f) == 4 and f[3] == name and f[2] in "TtWw":
            addr, size = int(f[0], 16) & ~1, int(f[1], 16)
    if addr is None or not size:
        raise ValueError(f"{name} not found in {elf.name}")
    dis = subprocess.run(
        [
            objdump,
            "-d",
            "--no-show-raw-insn",
            f"--start-address={addr:#x}",
            f"--stop-address={addr + size:#x}",
            str(elf),
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    total = 0
    for line in dis.splitlines():
        m = re.match(r"\s*([0-9a-f]+):\s+(\S+)\s*(.*)", line)
        if not m:
            continue
        op, args = m.group(2).split(".")[0], m.group(3).split("@")[0].split(";")[0].strip()
        if op in ("bl", "blx"):
            raise ValueError(f"{name} is not a leaf ({op} {args})")
        if op in ("b", "bx", "cbz", "cbnz") or COND_BRANCH_RE.fullmatch(op):
            t = re.search(r"\b([0-9a-f]+) <", args)
            if t and not addr <= int(t.group(1), 16) < addr + size:
                raise ValueError(f"{name} branches out of its body ({op} {args})")
        if op in ("push", "vpush"):
            total += _reglist_bytes(args)
        elif op in ("stmdb", "stmfd", "vstmdb") and args.startswith("sp!"):
            total += _reglist_bytes(args.split(",", 1)[1])
        elif op in STORES and "[sp, #-" in args and args.endswith("!"):
            total += int(re.search(r"#-(\d+)", args).group(1))
        elif op in ("sub", "subw") and re.match(r"sp, (sp, )?#\d+", args):
            total += int(re.search(r"#(\d+)", args).group(1))
        elif re.match(r"sp\b", args) and op not in SP_READERS:
            raise ValueError(f"{name} writes sp in a way not analysed ({op} {args})")
    return total, "leaf, measured"


def public_functions(header: Path) -> list[str]:
    text = header.read_text()
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    text = re.sub(r"//[^\n]*", " ", text)
    text = re.sub(r"^\s*#[^\n]*", " ", text, flags=re.M)
    names = re.findall(r"\b(qs_[a-z0-9_]+)\s*\(", text)
    return list(dict.fromkeys(names))


def main(argv: list[str]) -> int:
    if len(argv) >= 3 and argv[1] == "--list-public":  # used by mk/size.mk
        names = [n for h in argv[2:] for n in public_functions(Path(h))]
        print(" ".join(dict.fromkeys(names)))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objdir", required=True, type=Path)
    ap.add_argument("--objects", required=True, help="comma- or space-separated object names")
    ap.add_argument(
        "--header",
        type=Path,
        action="append",
        default=[],
        help="public API header (qs_runtime.h, qs_math_f32.h; repeatable)",
    )
    ap.add_argument("--generated", default="", help="generated entry points (qs_vp_f32, ...)")
    ap.add_argument("--budget", type=Path)
    ap.add_argument("--elf", type=Path, help="linked image, for library leaf functions")
    ap.add_argument("--objdump", default="arm-none-eabi-objdump")
    ap.add_argument("--nm", default="arm-none-eabi-nm")
    ap.add_argument("--budget-key", default="stack_bytes", help="the budget entry checked")
    ap.add_argument("--build", default="", help="names the build in the heading")
    ap.add_argument(
        "--functions",
        default="",
        help="report these functions only (of one deployed image), each checked against its "
        "entry of the budget key; never writes the budget",
    )
    args = ap.parse_args(argv[1:])
    subset = [n for n in re.split(r"[,\s]+", args.functions) if n]

    objects = [o for o in re.split(r"[,\s]+", args.objects) if o]
    budget = json.loads(args.budget.read_text()) if args.budget else {}
    update = os.environ.get("QS_UPDATE_BUDGET") == "1" and args.budget is not None and not subset
    budget_key = args.budget_key
    limits: dict[str, int] = {} if update else budget.get(budget_key, {})
    measured: dict[str, int] = {}
    goal = budget.get("goals", {}).get("stack_bytes_per_function")
    external: dict[str, int] = {
        k: v for k, v in budget.get("stack_external_assumed", {}).items() if not k.startswith("_")
    }

    g = load(args.objdir, objects)
    leaf: dict[str, tuple[int, str]] = {}
    leaf_errors: dict[str, str] = {}
    if args.elf:
        called = {c for f in g.funcs.values() for c in f.callees}
        for name in sorted(called - set(g.by_name) - {"__indirect_call"}):
            try:
                leaf[name] = leaf_stack(args.elf, name, args.objdump, args.nm)
            except (ValueError, OSError, subprocess.CalledProcessError) as e:
                leaf_errors[name] = str(e)
    visit = analyse(g, external, leaf, leaf_errors)
    wanted: list[tuple[str, str]] = []
    for header in args.header:
        wanted += [("runtime", n) for n in public_functions(header) if ("runtime", n) not in wanted]
    wanted += [("generated", n) for n in re.split(r"[,\s]+", args.generated) if n]
    if subset:
        known = {n for _kind, n in wanted}
        wanted = [(k, n) for k, n in wanted if n in subset]
        wanted += [("runtime", n) for n in subset if n not in known]

    ok = not g.errors
    for e in g.errors:
        print(f"stack: ERROR: {e}")
    for name, (nbytes, how) in sorted(leaf.items()):
        print(f"stack: library function {name}: {nbytes} B ({how} in {args.elf.name})")
    print(
        "stack: worst-case stack per function (ARM float build, -fstack-usage + call graph)"
        + (f"; {args.build}" if args.build else "")
    )
    header = (
        f"{'function':<28} {'kind':<9} {'frame':>6} {'worst':>6} {'budget':>6} {'goal':>5}"
        "  deepest chain"
    )
    print(header)
    print("-" * (len(header) + 20))
    over: list[str] = []
    over_goal: list[str] = []
    for kind, name in wanted:
        defs = g.by_name.get(name, [])
        if len(defs) != 1:
            print(f"{name:<28} {kind:<9} {'-':>6} {'-':>6}  ERROR: {len(defs)} definitions found")
            ok = False
            continue
        r = visit(defs[0])
        f = g.funcs[defs[0]]
        measured[name] = r.worst
        lim = limits.get(name)
        print(
            f"{name:<28} {kind:<9} {f.frame:>6} {r.worst:>6} {lim if lim is not None else '-':>6} "
            f"{goal if goal is not None else '-':>5}  {' > '.join(r.chain)}"
        )
        for e in r.errors:
            print(f"stack: ERROR: {name}: {e}")
            ok = False
        if lim is None:
            if not update:  # a new or renamed function must get its own budget
                over.append(f"{name}: {r.worst} B, no budget entry")
        elif r.worst > lim:
            over.append(f"{name}: {r.worst} B > budget {lim} B")
        if goal is not None and r.worst > goal:
            over_goal.append(f"{name}: {r.worst} B > goal {goal} B")
    for key in limits:
        if key not in measured and not update and not subset:  # a budget that checks nothing
            over.append(f"{key}: budgeted but not a reported function")
    if update:
        budget = json.loads(args.budget.read_text())  # size_report.py may have just written it
        budget[budget_key] = measured
        args.budget.write_text(json.dumps(budget, indent=2) + "\n")
        print(f"stack: {args.budget}: {budget_key} set to the measured worst cases")
    for o in over_goal:
        print(f"stack: goal not met (not enforced): {o}")
    for o in over:
        print(f"stack: OVER BUDGET: {o}")
    if over:
        ok = False
    print(f"STACK PASS ({budget_key})" if ok else f"STACK FAIL ({budget_key})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
