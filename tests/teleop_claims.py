"""Claims of the real-link tests, computed from the processes' logs with their own formulas.

Shared by ``teleop_integration_test.py`` (onboard, relay and master over 127.0.0.1) and
``teleop_netem_test.py`` (onboard and master in a network namespace whose loopback carries
Linux netem): starting a ``quadstep teleop`` process and reading its readiness line, and the
checks both make.  Not a test module itself (no ``_test`` suffix); the tests import it as a
sibling (pytest puts ``tests/`` on ``sys.path``).

* **Passivity** (Theorem 2.1, as ``sim/claims.py`` and ``teleop_metrics`` define it), per
  master run: ``min_T int_0^T f_h' q_dot dt >= -(E0 + E_dev(0))`` with the integral summed
  as the exact work ``f_h(t_n)' (q(t_n+1) - q(t_n))`` of the held human force and
  ``E_dev(0) = sum_i M_i qdot_i^2/2 + K1_i q_i^2/2 + K_i (q_i - ybar_i)^2/2`` (+ walls) from
  the first row; no slack (:data:`quadstep.sim.claims.PASSIVITY_TOL_J` = 0).  Also
  ``0 <= E(k) <= E_max`` and the storage inequality behind the theorem, which is much
  tighter for a passive operator who only injects energy: ``E_dev(t) + E(t) <= E_dev(0) +
  E(0) + int_0^t f_h' q_dot dt`` at every tick (the device and PSPM store no more than the
  operator supplied: the damping ``B`` dissipates at least the ``D_min`` that PSPM credits,
  and the physical damping ``D_device`` covers the sampled spring), to 1e-6 J.
* **Obstacle** (Prop. 1): the VP (every control step) and the UAV (every plant tick,
  ``x_sub``) stay strictly outside ``r_in``; the VP did enter ``r_out`` (the potential acted).
* **Tracking**: ``max |x - p| <= ||g||_1 ||sup delta|| + 0.1 m``, the bound the simulation
  holds teleoperation runs to (:func:`quadstep.sim.claims.tracking_error_bound`: the
  peak-to-peak gain of the linear error system (4)+(7) times the largest disturbance of the
  plant model, plus 0.1 m for the rate lag and the VP's accelerations the linear model leaves
  out).  The link does not enter this bound: the VP is computed on board, so delay and loss
  change what the VP does, not how well the UAV follows it.
* **Timing**: the master's 1 kHz loop keeps a median period within 10 % of 1 ms and fewer
  than 2 % of its periods above 2 ms; the onboard's 200 Hz loop a median within 10 % of 5 ms
  and overruns on fewer than 2 % of its steps.
"""

from __future__ import annotations

import functools
import json
import os
import select
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest
from quadstep.sim import claims
from quadstep.sim import scenarios as sc
from quadstep.sim.core import load_core
from quadstep.teleop.process_io import LogData, write_key

from quadstep.config import Config, load

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "examples" / "hummingbird.toml"
STORAGE_TOL_J = 1e-6  # float32 rounding of E and ybar (ulp(0.05 J) = 3.7e-9 J)
FLAG_LINK_TIMEOUT = 1 << 1
FLAG_FAULT = (1 << 8) | (1 << 9) | (1 << 10)

Report = dict[str, float]

#: The scripted operator of the first master run in both tests: 5 cm north from 0.5 s,
#: towards the obstacle of examples/hummingbird.toml (the VP enters its influence), then
#: sideways (east-south-east) from 5.5 s.
OPERATOR_NORTH_THEN_SIDEWAYS = {
    "segments": [
        {"t": 0.0, "q": [0.0, 0.0, 0.0]},
        {"t": 0.5, "q": [0.05, 0.0, 0.0]},
        {"t": 5.5, "q": [-0.02, 0.05, 0.0]},
    ]
}


def prepare(tmp: Path, operators: dict[str, dict]) -> tuple[Config, str]:
    """Build (or find cached) the float simulation core once, not in several processes at the
    same time; write a key and the operators' scripts (``tmp/NAME.json``).

    Returns
    -------
    tuple
        The example configuration and the key file's path.
    """
    load_core("float")
    for name, script in operators.items():
        (tmp / f"{name}.json").write_text(json.dumps(script))
    return load(CONFIG), str(write_key(tmp / "link.key"))


def start(
    args: Sequence[str],
    name: str,
    tmp: Path,
    wrap: Callable[[list[str]], list[str]] = list,
) -> subprocess.Popen[str]:
    """``quadstep teleop ARGS`` as a process (stdout piped, stderr to ``tmp/NAME.err``).

    ``wrap`` turns the command line into the one to run (e.g. ``Namespace.argv``: inside a
    network namespace).
    """
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with (tmp / f"{name}.err").open("w") as err:  # the child keeps its own descriptor
        return subprocess.Popen(
            wrap([sys.executable, "-m", "quadstep.cli", "teleop", *args]),
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            env=env,
        )


def ready(proc: subprocess.Popen[str], marker: str, tmp: Path, name: str) -> str:
    """The readiness line (within 60 s), and the address after ``marker``."""
    assert proc.stdout is not None
    is_ready, _, _ = select.select([proc.stdout], [], [], 60.0)
    line = proc.stdout.readline() if is_ready else ""
    if marker not in line:
        proc.kill()
        err = (tmp / f"{name}.err").read_text()
        pytest.fail(f"{name} did not get ready: {line!r}\n{err}")
    return line.split(marker, 1)[1].split()[0].rstrip(",")


@functools.cache
def realtime_args() -> tuple[str, ...]:
    """``--realtime-priority 20`` where this machine lets a process run under SCHED_FIFO
    (root or CAP_SYS_NICE: the priority a haptic or control loop is deployed with, so that
    the loops' timing is the deployment's, not that of whatever else the host runs), else
    nothing (the loops then run at normal priority)."""
    probe = subprocess.run(
        [sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
         "os.sched_param(20))"],
        capture_output=True, timeout=30,
    )  # fmt: skip
    return ("--realtime-priority", "20") if probe.returncode == 0 else ()


def start_onboard(
    key: str, log: Path, tmp: Path, wrap: Callable[[list[str]], list[str]] = list
) -> tuple[subprocess.Popen[str], str]:
    """The onboard process on 127.0.0.1 (any port; Fig. 1's plant, gust seed 3), ready; and
    the address it listens on.  At SCHED_FIFO priority where the machine allows it
    (:func:`realtime_args`)."""
    ob = start(
        ["onboard", "--key", key, "--listen", "127.0.0.1:0", "--log", str(log), "--seed", "3",
         *realtime_args()],
        "onboard",
        tmp,
        wrap,
    )  # fmt: skip
    return ob, ready(ob, "listening on ", tmp, "onboard")


def work(q: np.ndarray, f_h: np.ndarray) -> np.ndarray:
    """``int_0^{t_n} f_h' q_dot dt`` as the exact work of the held force, per row."""
    dw = np.sum(f_h[:-1] * np.diff(q, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(dw)])


def passivity_bound(log: LogData, config: Config, dev: sc.DeviceModel) -> float:
    """``-(E0 + E_dev(0))`` from the first logged row (Theorem 2.1's ``-c1^2``)."""
    q, qd, ybar = log["q"][0], log["qdot"][0], log["ybar"][0]
    M, K1, K = np.array(dev.M), np.array(config.K1), np.array(config.K)
    lim = np.array(dev.q_lim)
    pen = np.maximum(np.abs(q) - lim, 0.0)
    e_dev = np.sum(0.5 * M * qd**2 + 0.5 * K1 * q**2 + 0.5 * K * (q - ybar) ** 2)
    e_dev += np.sum(0.5 * dev.wall_k * pen**2)
    return -(config.E0 + float(e_dev))


def storage(log: LogData, config: Config, dev: sc.DeviceModel) -> np.ndarray:
    """``E_dev(t_n) + E(t_n)``: device, couplings of (19) at the ``ybar`` in use, reservoir."""
    q, qd, ybar = log["q"], log["qdot"], log["ybar"]
    M, K1, K = np.array(dev.M), np.array(config.K1), np.array(config.K)
    pen = np.maximum(np.abs(q) - np.array(dev.q_lim), 0.0)
    e_dev = 0.5 * (M * qd**2 + K1 * q**2 + K * (q - ybar) ** 2 + dev.wall_k * pen**2)
    return np.sum(e_dev, axis=1) + log["E"]


def periods_ms(log: LogData) -> np.ndarray:
    """Loop periods [ms] from the ``wall`` channel (every tick's start)."""
    return np.diff(log["wall"]) * 1e3


def stall_report(name: str, log: LogData) -> str:
    """A failing timing bound's message: the loop's counters and where it stalled (the five
    longest periods, with the tick that ended each)."""
    per = periods_ms(log)
    worst = [(int(i), round(float(per[i]), 2)) for i in np.argsort(per)[-5:][::-1]]
    return f"{name}: loop {log.meta.get('loop')}, longest periods (tick, ms): {worst}"


def check_passivity(name: str, log: LogData, config: Config, report: Report) -> None:
    """Theorem 2.1's bound, the storage inequality and ``0 <= E <= E_max`` for one master
    run; and that FEEDBACK reached PSPM (else the claim would be about an idle link)."""
    dev = sc.DeviceModel()
    w = work(log["q"], log["f_h"])
    bound = passivity_bound(log, config, dev)
    margin = float(w.min() - bound)
    report[f"passivity_margin_{name}_J"] = margin
    assert margin >= -claims.PASSIVITY_TOL_J, (name, w.min(), bound)
    assert np.all(log["E"] >= 0.0) and np.all(log["E"] <= config.E_max + 1e-6)
    s = storage(log, config, dev)
    excess = s - (s[0] + w)
    report[f"storage_excess_max_{name}_J"] = float(excess.max())
    assert excess.max() <= STORAGE_TOL_J, (name, excess.max())
    assert log["fb_applied"][-1] > 500  # y(k) reached PSPM over the impaired link


def check_obstacle(o: LogData, config: Config, report: Report) -> None:
    """VP (every step) and UAV (every plant tick) outside ``r_in``; the VP entered ``r_out``."""
    (obst,) = config.obstacles
    po = np.array(obst.position)
    n = len(o["t"])
    vp_dist = np.linalg.norm(o["p"] - po, axis=1)
    uav_sub = o["x_sub"].reshape(n, -1, 3)
    uav_dist = np.linalg.norm(np.concatenate([o["x"][:, None, :], uav_sub], axis=1) - po, axis=2)
    report["vp_clearance_m"] = float(vp_dist.min() - obst.r_in)
    report["uav_clearance_m"] = float(uav_dist.min() - obst.r_in)
    assert vp_dist.min() > obst.r_in + claims.PROP1_CLEARANCE_TOL_M
    assert uav_dist.min() > obst.r_in
    assert vp_dist.min() < obst.r_out  # the VP was inside the influence region
    assert np.max(o["phi"]) > 0.0


def check_tracking(o: LogData, config: Config, report: Report) -> tuple[np.ndarray, float]:
    """``max |x - p|`` within the simulation's bound; returns ``(|x - p| per step, bound)``."""
    bound = claims.tracking_error_bound(config, sc.fig1_scenario().plant)
    err = np.linalg.norm(o["x"] - o["p"], axis=1)
    report["tracking_max_m"] = float(err.max())
    report["tracking_bound_m"] = bound
    assert err.max() <= bound
    return err, bound


def check_no_fault(o: LogData) -> None:
    """No fault flag and a QS_OK step status throughout."""
    assert not np.any(o["flags"].astype(np.int64) & FLAG_FAULT) and np.all(o["status"] == 0)


def check_master_timing(name: str, log: LogData, report: Report) -> None:
    """The 1 kHz haptic loop: median period within 10 % of 1 ms, < 2 % of periods > 2 ms."""
    per = periods_ms(log)
    report[f"master_{name}_median_period_ms"] = float(np.median(per))
    report[f"master_{name}_over_2ms_fraction"] = float(np.mean(per > 2.0))
    why = stall_report(f"master {name}", log)
    assert abs(np.median(per) - 1.0) <= 0.1, why
    assert np.mean(per > 2.0) < 0.02, why


def check_onboard_timing(o: LogData, report: Report) -> None:
    """The 200 Hz control loop: median period within 10 % of 5 ms, overruns < 2 %."""
    per = periods_ms(o)
    report["onboard_median_period_ms"] = float(np.median(per))
    assert abs(np.median(per) - 5.0) <= 0.5
    assert o.meta["loop"]["overruns"] < 0.02 * o.meta["loop"]["ticks"]


def check_sessions(o: LogData, masters: Sequence[LogData]) -> None:
    """One onboard session per master run, in order, with the id the master negotiated; the
    firmware mailbox never refused a command (a new master's seq 1 was not stale)."""
    sessions = o.meta["sessions"]
    assert [s["index"] for s in sessions] == list(range(1, len(masters) + 1))
    for s, m in zip(sessions, masters, strict=True):
        assert s["session_id"] == m.meta["sessions"][0]["session_id"]
    assert o.meta["cmd_ignored"] == 0


def check_round_trip(log: LogData, report: Report, low_ms: float, high_ms: float) -> float:
    """The master's measured round trip (``rtt_ms``: COMMAND out, FEEDBACK echoing it back)
    has its median in ``[low_ms, high_ms]``; returns the median [ms]."""
    rtt = float(np.nanmedian(log["rtt_ms"]))
    report["rtt_median_ms"] = rtt
    assert low_ms <= rtt <= high_ms, rtt
    return rtt
