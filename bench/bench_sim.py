"""Real-time factor of the software-in-the-loop Fig. 1 run (target: >= 50x on one core).

    python bench/bench_sim.py [--repeat N] [--precision float|double]

Pins the process to one CPU (where the OS allows it), compiles the core first (not timed),
then times ``quadstep.sim.scenarios.run_teleop`` on the Fig. 1 scenario (15 s simulated:
1 kHz plant and haptic loop, 200 Hz onboard runtime, both network directions): the whole
run (schedules, setup, C core, metrics) and the C core alone.  Plotting is not included.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from quadstep.sim import core, experiments
from quadstep.sim import scenarios as sc

from quadstep.argtypes import int_at_least


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int_at_least(1), default=7)
    parser.add_argument("--precision", choices=("float", "double"), default="float")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        print(f"pinned to CPU {cpu}")
    t0 = time.perf_counter()
    sim = core.load_core(args.precision)
    print(
        f"core {sim.extension.path.name} ready in {time.perf_counter() - t0:.2f} s "
        f"({'compiled' if sim.extension.built else 'cached'})"
    )
    config = experiments.default_config()
    scenario = sc.fig1_scenario()
    ticks = int(round(scenario.duration * config.rate_hz))
    whole, cores = [], []
    for _ in range(args.repeat):
        run = sc.run_teleop(config, scenario, seed=0, core=sim)
        whole.append(run.metrics["wall_s"])
        cores.append(run.metrics["core_wall_s"])
    best, med, best_core = min(whole), statistics.median(whole), min(cores)
    print(
        f"fig1: {scenario.duration:.0f} s simulated, {ticks} ticks at {config.rate_hz:.0f} Hz, "
        f"{run.result['onboard_steps']} onboard steps ({args.precision} firmware)"
    )
    print(
        f"  whole run  best {best * 1e3:7.1f} ms  median {med * 1e3:7.1f} ms  "
        f"real-time factor {scenario.duration / best:6.0f}x (median "
        f"{scenario.duration / med:.0f}x)"
    )
    print(
        f"  C core     best {best_core * 1e3:7.1f} ms  "
        f"real-time factor {scenario.duration / best_core:6.0f}x  "
        f"({best_core / ticks * 1e9:.0f} ns per tick)"
    )
    print(f"realtime_factor {scenario.duration / best:.1f}")


if __name__ == "__main__":
    main()
