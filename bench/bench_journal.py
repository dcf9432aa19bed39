"""Row-write latency of the link processes' crash-safe log, the Journal, against numpy's memmap.

Usage::

    python bench/bench_journal.py [--rows N] [--repeat R] [--dir DIR]
                                  [--segment-rows S] [--pause-ms P]

Each repetition creates a fresh log of the master's width (35 float64 columns) in ``DIR``
(default: a temporary directory on the disk the tests use) and times every row write the
way the fixed-rate loops make them (``next_row()``, one tuple assignment, ``commit()``):

* ``Journal``: :class:`quadstep.teleop.process_io.Journal` (segments 0 and 1 mapped before
  the first row, ``MADV_RANDOM``, each next one made ahead by the journal's thread) with
  ``S`` rows per segment (default 65536, as the link processes);
* ``np.memmap``: the same rows into a default ``np.memmap(mode="w+")`` created at the first
  row, as the Journal did before: its first write fault reads ahead a window of the sparse
  file.

Printed per way: the first row's time, the worst row that crosses a segment boundary (with
``--rows`` above ``--segment-rows``), the worst and the 99.9th percentile of the others [ms];
a 1 kHz loop has 1 ms for its whole tick.  ``--pause-ms`` sleeps between rows as a fixed-rate
loop does (the journal's thread then works while the loop sleeps); 0 writes back to back.
For the boundary: ``--rows 40000 --segment-rows 8192 --pause-ms 0.2``.  Numbers print, they
do not assert.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from quadstep.teleop.process_io import Journal

from quadstep.argtypes import finite_float, int_at_least

COLUMNS = 35  # the master's row (quadstep.teleop.master_process channels)


def _time_rows(next_row, commit, rows: int, pause_s: float) -> np.ndarray:
    values = tuple(float(k) for k in range(COLUMNS))
    out = np.empty(rows)
    for k in range(rows):
        t0 = time.perf_counter()
        row = next_row()
        row[:] = values
        commit()
        out[k] = time.perf_counter() - t0
        if pause_s > 0:
            time.sleep(pause_s)
    return out * 1e3


def journal_rows(directory: Path, rows: int, segment_rows: int, pause_s: float) -> np.ndarray:
    """Row times [ms] of a Journal (created before the timing, as run_loop does)."""
    j = Journal(directory / "j.npz", [("v", COLUMNS)], {}, segment_rows=segment_rows)
    times = _time_rows(j.next_row, j.commit, rows, pause_s)
    j.close()
    (directory / "j.npz").unlink()
    return times


def memmap_rows(directory: Path, rows: int, segment_rows: int, pause_s: float) -> np.ndarray:
    """Row times [ms] into a default np.memmap created at the first row: one file of 65536
    rows (the size of the Journal's segments in the link processes) or ``rows``, whichever
    is more; ``segment_rows`` is not used."""
    state: dict[str, object] = {"seg": None, "i": -1}
    path = directory / "m.f64"

    def next_row() -> np.ndarray:
        if state["seg"] is None:
            state["seg"] = np.memmap(
                path, dtype=np.float64, mode="w+", shape=(max(rows, 65536), COLUMNS)
            )
        state["i"] = int(state["i"]) + 1  # type: ignore[call-overload]
        return state["seg"][state["i"]]  # type: ignore[index]

    times = _time_rows(next_row, lambda: None, rows, pause_s)
    del state["seg"]
    path.unlink()
    return times


def main() -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int_at_least(1), default=2000)
    ap.add_argument("--repeat", type=int_at_least(1), default=5)
    ap.add_argument("--dir", type=Path, default=None)
    ap.add_argument("--segment-rows", type=int_at_least(1), default=65536)
    ap.add_argument("--pause-ms", type=finite_float(0.0, unit=" ms"), default=0.0)
    args = ap.parse_args()
    print(
        f"{'log':<10} {'first row ms':>13} {'worst boundary ms':>18} {'worst other ms':>15} "
        f"{'p99.9 other ms':>15}"
    )
    for name, fn in (("Journal", journal_rows), ("np.memmap", memmap_rows)):
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory(dir=args.dir) as d:
                t = fn(Path(d), args.rows, args.segment_rows, 1e-3 * args.pause_ms)
            boundary = np.zeros(args.rows, dtype=bool)
            if name == "Journal":
                boundary[args.segment_rows :: args.segment_rows] = True
            crossing = f"{t[boundary].max():18.3f}" if boundary.any() else f"{'-':>18}"
            rest = t[1:][~boundary[1:]]
            print(
                f"{name:<10} {t[0]:13.3f} {crossing} {rest.max():15.3f} "
                f"{np.percentile(rest, 99.9):15.3f}"
            )


if __name__ == "__main__":
    main()
