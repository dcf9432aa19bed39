#!/usr/bin/env python3
"""Compare the host and Cortex-M4F (QEMU) outputs of the PIL replay (make -C firmware_c pil).

Usage: pil_compare.py DIR [BOARD]
       (DIR holds host.out, host.rc, host.err and BOARD.out, BOARD.rc, BOARD.err; BOARD is a
       board run's name, default "arm": make -C firmware_c pil compares "arm_lto", the flight
       build linked with -flto, and "arm", the same sources linked without)

Pass (exit 0) iff both programs exited 0 and their outputs are byte-identical.  The replay
prints every result as 32-bit hex words with NaNs canonicalised (pil/pil_main.c), so "byte
identical" is "bit identical, NaN compared as NaN".  On a mismatch the first differing lines
are shown with the differing words marked.  Python 3 standard library only.
"""

from __future__ import annotations

import sys
from pathlib import Path


def _read(d: Path, name: str) -> str:
    p = d / name
    return p.read_text(errors="replace") if p.exists() else ""


def _rc(d: Path, name: str) -> int:
    text = _read(d, name).strip()
    return int(text) if text.lstrip("-").isdigit() else -1


def _word_diff(a: str, b: str) -> str:
    """The differing result words of two event lines ("<index> <event> w0 w1 ...")."""
    wa, wb = a.split(), b.split()
    if len(wa) != len(wb) or wa[:2] != wb[:2]:
        return ""
    pairs = enumerate(zip(wa, wb, strict=True))
    marks = [f"word {i - 2}: host {x} arm {y}" for i, (x, y) in pairs if x != y]
    more = f" (+{len(marks) - 8} more)" if len(marks) > 8 else ""
    return "; ".join(marks[:8]) + more


def main(argv: list[str]) -> int:
    if len(argv) not in (2, 3):
        print(__doc__, file=sys.stderr)
        return 2
    d = Path(argv[1])
    board = argv[2] if len(argv) == 3 else "arm"
    host, arm = _read(d, "host.out"), _read(d, f"{board}.out")
    host_rc, arm_rc = _rc(d, "host.rc"), _rc(d, f"{board}.rc")
    hl, al = host.splitlines(), arm.splitlines()
    ok = True

    for line in hl:
        if line.startswith(("summary", "categories", "recorded", "nan_in")):
            print(f"pil: host: {line}")
    print(f"pil: host exit status {host_rc}, {board} (QEMU) exit status {arm_rc}")
    if host_rc != 0 or arm_rc != 0:
        ok = False
        for name in ("host.err", f"{board}.err"):
            err = _read(d, name).strip()
            if err:
                print(f"pil: {name}: {err[:2000]}")
        for label, lines in (("host", hl), (board, al)):
            tail = [x for x in lines[-6:] if not x[:1].isdigit()]
            for x in tail:
                print(f"pil: {label}: {x}")

    if host == arm and hl:
        n_words = sum(len(x.split()) - 2 for x in hl if x[:1].isdigit())
        print(f"pil: {board}: outputs bit-identical: {len(hl)} lines, {n_words} result words")
    else:
        ok = False
        shown = 0
        for i in range(max(len(hl), len(al))):
            a = hl[i] if i < len(hl) else "<missing>"
            b = al[i] if i < len(al) else "<missing>"
            if a != b:
                if shown == 0:
                    n_diff = sum(1 for j in range(min(len(hl), len(al))) if hl[j] != al[j])
                    n_diff += abs(len(hl) - len(al))
                    n_all = max(len(hl), len(al))
                    print(f"pil: {board}: MISMATCH: {n_diff} of {n_all} lines differ")
                print(f"pil:  line {i + 1}:\n    host: {a}\n    {board}: {b}")
                wd = _word_diff(a, b)
                if wd:
                    print(f"    {wd}")
                shown += 1
                if shown >= 5:
                    break
    print(f"PIL PASS ({board})" if ok else f"PIL FAIL ({board})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
