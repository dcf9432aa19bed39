"""Microseconds per call of the firmware runtime driven from Python through cffi.

Usage::

    python bench/bench_runtime.py [--steps N] [--repeat R] [--precision float|double]

Times, through :mod:`quadstep.codegen.firmware_bindings` (the wrappers the simulation and
the link processes use), ``Onboard.step`` (``qs_onboard_step``: the 200 Hz onboard step of
the example configuration, a command received, the VP far from the obstacle, and the VP
5 cm outside its ``r_in``: that state restored before every timed step, the restore's own
time subtracted, since the obstacle pushes the VP away within a few steps)
and ``Master.step`` / ``Master.on_feedback`` (``qs_master_step`` at 1 kHz, PSPM).  The
instruction counts of the same C on the Cortex-M4F are ``make -C firmware_c bench``; this
is the host cost of the Python loop around it (a 1 kHz master has 1000 us per tick).

Numbers are the best of ``R`` repetitions of ``N`` calls; they print, they do not assert.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from quadstep.codegen import firmware_bindings as fb
from quadstep.sim.core import REPO_CONFIG

from quadstep.argtypes import int_at_least
from quadstep.config import load


def best_us(fn: Callable[[], object], steps: int, repeat: int) -> float:
    """Best time per call [us] of ``repeat`` runs of ``steps`` calls."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        best = min(best, (time.perf_counter() - t0) / steps)
    return best * 1e6


def main() -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int_at_least(1), default=3000)
    ap.add_argument("--repeat", type=int_at_least(1), default=5)
    ap.add_argument("--precision", choices=fb.PRECISIONS, default="float")
    args = ap.parse_args()
    config = load(REPO_CONFIG)
    fw = fb.load(args.precision)
    R = np.eye(3)
    rows = []
    obstacle = np.array(config.obstacles[0].position, dtype=float)
    near = obstacle - np.array([config.obstacles[0].r_in + 0.05, 0.0, 0.0])
    v = np.zeros(3)
    uav = fw.onboard(fb.OnboardConfig.from_config(config), x0=np.zeros(3))
    uav.on_command([0.0, 0.0, 0.0], 1, 0.0)
    far = best_us(lambda: uav.step(np.zeros(3), v, R, 0.005), args.steps, args.repeat)
    rows.append(("Onboard.step, VP far from the obstacle", far))
    # 5 cm off r_in the obstacle pushes the VP away within a few steps: each timed step
    # starts from the same state (restored by a memmove, whose own time is subtracted)
    uav = fw.onboard(fb.OnboardConfig.from_config(config), x0=near)
    uav.on_command([0.0, 0.0, 0.0], 1, 0.0)
    uav.step(near, v, R, 0.005)  # the filter's transition kept, as in a running loop
    size = fw.ffi.sizeof("qs_onboard_t")
    saved = fw.ffi.new("qs_onboard_t*")
    fw.ffi.memmove(saved, uav.state, size)

    def restore() -> None:
        fw.ffi.memmove(uav.state, saved, size)

    def restored_step() -> None:
        restore()
        uav.step(near, v, R, 0.005)

    held = best_us(restored_step, args.steps, args.repeat) - best_us(
        restore, args.steps, args.repeat
    )
    rows.append(("Onboard.step, VP held 5 cm off r_in", held))
    master = fw.master(fb.MasterConfig.from_config(config))
    q, qd = np.array([0.01, 0.0, 0.0]), np.zeros(3)
    rows.append(("Master.step", best_us(lambda: master.step(q, qd, 1e-3), args.steps, args.repeat)))
    clock = {"t": 0.0}

    def feedback() -> None:
        clock["t"] += 0.01
        master.on_feedback([0.0, 0.0, 0.0], clock["t"])

    rows.append(("Master.on_feedback", best_us(feedback, args.steps, args.repeat)))
    print(f"{'call (' + args.precision + ')':<40} {'us per call':>12}")
    for name, us in rows:
        print(f"{name:<40} {us:12.2f}")


if __name__ == "__main__":
    main()
