"""The real link end to end: onboard, relay and master as separate processes over UDP.

``quadstep teleop onboard`` (firmware runtime, the simulation's plant with Fig. 1's wind and
gusts), ``quadstep teleop relay`` (100 ms delay and 10 % loss, each way) and ``quadstep
teleop master`` (1 kHz haptic loop (19) with PSPM, the simulation's device and a scripted
passive operator) run on 127.0.0.1, every port picked by the kernel (``:0``) and read from
the readiness lines.  The operator of master run A pushes the stylus 5 cm north, towards the
obstacle of examples/hummingbird.toml, so the VP enters the potential's influence, then
steers sideways; A is SIGKILLed mid-flight (its log is recovered from its journal).  After
longer than ``command_timeout + command_ramp`` (0.5 s + 1 s) a new master B starts (same
port, new handshake) and steers south-west for 6 s.

Every claim is computed here from the logs, with its own formula (not the processes'
counters):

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
* **Obstacle** (Prop. 1): the VP (every control step) and the UAV (every 1 ms plant tick,
  ``x_sub``) stay strictly outside ``r_in``; the VP did enter ``r_out`` (the potential acted).
* **Tracking**: ``max |x - p| <= ||g||_1 ||sup delta|| + 0.1 m``, the bound the simulation
  holds teleoperation runs to (:func:`quadstep.sim.claims.tracking_error_bound`: the
  peak-to-peak gain of the linear error system (4)+(7) times the largest disturbance of the
  plant model, plus 0.1 m for the rate lag and the VP's accelerations the linear model leaves
  out).  The link does not enter this bound: the VP is computed on board, so delay and loss
  change what the VP does, not how well the UAV follows it.
* **Kill and timeout**: from the last command of session 1 on (its time taken from the
  command counter, not from the runtime), ``QS_FLAG_LINK_TIMEOUT`` is up exactly when the
  silence exceeds ``command_timeout``; ``q_used = 0`` once it exceeds ``command_timeout +
  command_ramp``; at the end of the silence the VP is stationary (``|p_dot| < 5 mm/s``, moved
  < 5 mm in the last second), the UAV hovers at it (``|x_dot| < 0.1 m/s``), no fault flag,
  ``lambda`` near ``m g``.
* **Restart**: the onboard side accepts master B's session (the session ids in the three
  logs agree), the timeout flag clears and stays clear, the firmware mailbox never refused a
  command (B's seq 1 was not stale), ``q_used`` equals B's device position and the VP moves
  at ``eta q_used`` (11).
* **Timing and link**: the master's 1 kHz loop keeps a median period within 10 % of 1 ms and
  fewer than 2 % of its periods above 2 ms (both runs), the onboard's 200 Hz loop within
  10 % of 5 ms; the relay dropped 5-15 % each way; B's measured round trip is 200-240 ms.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from quadstep.sim import claims
from quadstep.sim import scenarios as sc
from quadstep.sim.core import load_core
from quadstep.teleop.cli import read_log, write_key

from quadstep.config import load

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "examples" / "hummingbird.toml"
RUN_A_S = 8.0  # master A flies this long after its readiness line, then SIGKILL
GAP_S = 3.5  # no master: longer than command_timeout + command_ramp = 1.5 s
RUN_B_S = 6.0  # master B's --duration
STORAGE_TOL_J = 1e-6  # float32 rounding of E and ybar (ulp(0.05 J) = 3.7e-9 J)
FLAG_LINK_TIMEOUT = 1 << 1
FLAG_FAULT = (1 << 8) | (1 << 9) | (1 << 10)


def _start(args: list[str], name: str, tmp: Path) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "quadstep.cli", "teleop", *args],
        stdout=subprocess.PIPE,
        stderr=(tmp / f"{name}.err").open("w"),
        text=True,
        env=env,
    )


def _ready(proc: subprocess.Popen[str], marker: str, tmp: Path, name: str) -> str:
    """The readiness line (within 60 s), and the address after ``marker``."""
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 60.0)
    line = proc.stdout.readline() if ready else ""
    if marker not in line:
        proc.kill()
        err = (tmp / f"{name}.err").read_text()
        pytest.fail(f"{name} did not get ready: {line!r}\n{err}")
    return line.split(marker, 1)[1].split()[0].rstrip(",")


def _work(q: np.ndarray, f_h: np.ndarray) -> np.ndarray:
    """``int_0^{t_n} f_h' q_dot dt`` as the exact work of the held force, per row."""
    dw = np.sum(f_h[:-1] * np.diff(q, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(dw)])


def _passivity_bound(log, config, dev: sc.DeviceModel) -> float:
    """``-(E0 + E_dev(0))`` from the first logged row (Theorem 2.1's ``-c1^2``)."""
    q, qd, ybar = log["q"][0], log["qdot"][0], log["ybar"][0]
    M, K1, K = np.array(dev.M), np.array(config.K1), np.array(config.K)
    lim = np.array(dev.q_lim)
    pen = np.maximum(np.abs(q) - lim, 0.0)
    e_dev = np.sum(0.5 * M * qd**2 + 0.5 * K1 * q**2 + 0.5 * K * (q - ybar) ** 2)
    e_dev += np.sum(0.5 * dev.wall_k * pen**2)
    return -(config.E0 + float(e_dev))


def _storage(log, config, dev: sc.DeviceModel) -> np.ndarray:
    """``E_dev(t_n) + E(t_n)``: device, couplings of (19) at the ``ybar`` in use, reservoir."""
    q, qd, ybar = log["q"], log["qdot"], log["ybar"]
    M, K1, K = np.array(dev.M), np.array(config.K1), np.array(config.K)
    pen = np.maximum(np.abs(q) - np.array(dev.q_lim), 0.0)
    e_dev = 0.5 * (M * qd**2 + K1 * q**2 + K * (q - ybar) ** 2 + dev.wall_k * pen**2)
    return np.sum(e_dev, axis=1) + log["E"]


def _periods_ms(log) -> np.ndarray:
    return np.diff(log["wall"]) * 1e3


def test_real_link_delay_loss_kill_and_restart(tmp_path):
    t_begin = time.monotonic()
    load_core("float")  # build (or find cached) once, not in three processes at the same time
    config = load(CONFIG)
    key = str(write_key(tmp_path / "link.key"))
    (tmp_path / "a.json").write_text(
        json.dumps(
            {
                "segments": [
                    {"t": 0.0, "q": [0.0, 0.0, 0.0]},
                    {"t": 0.5, "q": [0.05, 0.0, 0.0]},  # towards the obstacle (north)
                    {"t": 5.5, "q": [-0.02, 0.05, 0.0]},  # sideways (east-south-east)
                ]
            }
        )
    )
    (tmp_path / "b.json").write_text(
        json.dumps({"segments": [{"t": 0.0, "q": [0, 0, 0]}, {"t": 0.5, "q": [-0.02, -0.03, 0]}]})
    )
    logs = {n: tmp_path / f"{n}.npz" for n in ("ob", "a", "b")}
    procs: list[subprocess.Popen[str]] = []
    try:
        ob = _start(
            ["onboard", "--key", key, "--listen", "127.0.0.1:0", "--log", str(logs["ob"])]
            + ["--seed", "3"],
            "onboard",
            tmp_path,
        )
        procs.append(ob)
        ob_addr = _ready(ob, "listening on ", tmp_path, "onboard")
        relay = _start(
            ["relay", "--listen", "127.0.0.1:0", "--onboard", ob_addr, "--delay-ms", "100"]
            + ["--loss", "0.1", "--seed", "11", "--stats", str(tmp_path / "relay.json")],
            "relay",
            tmp_path,
        )
        procs.append(relay)
        relay_addr = _ready(relay, "listening on ", tmp_path, "relay")
        master_args = ["master", "--key", key, "--peer", relay_addr, "--quiet"]
        a = _start(
            master_args
            + ["--listen", "127.0.0.1:0", "--human", str(tmp_path / "a.json")]
            + ["--log", str(logs["a"])],
            "master_a",
            tmp_path,
        )
        procs.append(a)
        a_addr = _ready(a, "listening on ", tmp_path, "master_a")
        time.sleep(RUN_A_S)
        a.kill()  # SIGKILL mid-flight: no clean-up, the log stays a journal
        assert a.wait(timeout=10) == -signal.SIGKILL
        time.sleep(GAP_S)
        b = _start(
            master_args
            + ["--listen", a_addr, "--human", str(tmp_path / "b.json")]
            + ["--log", str(logs["b"]), "--duration", str(RUN_B_S)],
            "master_b",
            tmp_path,
        )
        procs.append(b)
        _ready(b, "listening on ", tmp_path, "master_b")
        b_out, _ = b.communicate(timeout=RUN_B_S + 30)
        assert b.returncode == 0, (tmp_path / "master_b.err").read_text()
        time.sleep(0.3)
        for proc in (ob, relay):
            proc.send_signal(signal.SIGTERM)
        for proc, name in ((ob, "onboard"), (relay, "relay")):
            proc.communicate(timeout=30)
            assert proc.returncode == 0, (tmp_path / f"{name}.err").read_text()
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    wall_total = time.monotonic() - t_begin

    o, la, lb = read_log(logs["ob"]), read_log(logs["a"]), read_log(logs["b"])
    assert o.complete and lb.complete and not la.complete  # A's log: recovered journal
    report: dict[str, float] = {"wall_total_s": wall_total}

    # ---- passivity, each master run separately --------------------------------------------
    dev = sc.DeviceModel()
    for name, log in (("A", la), ("B", lb)):
        assert len(log["t"]) > 1000 * (RUN_A_S - 1.0 if name == "A" else RUN_B_S - 0.01)
        work = _work(log["q"], log["f_h"])
        bound = _passivity_bound(log, config, dev)
        margin = float(work.min() - bound)
        report[f"passivity_margin_{name}_J"] = margin
        assert margin >= -claims.PASSIVITY_TOL_J, (name, work.min(), bound)
        assert np.all(log["E"] >= 0.0) and np.all(log["E"] <= config.E_max + 1e-6)
        excess = _storage(log, config, dev) - (_storage(log, config, dev)[0] + work)
        report[f"storage_excess_max_{name}_J"] = float(excess.max())
        assert excess.max() <= STORAGE_TOL_J, (name, excess.max())
        assert log["fb_applied"][-1] > 500  # y(k) reached PSPM through the relay
    # the device's own audit (logged after the tick's integration: the work up to t_n+1)
    # agrees with the independent sum
    np.testing.assert_allclose(lb["work_device"][:-1], _work(lb["q"], lb["f_h"])[1:], atol=1e-12)

    # ---- obstacle: VP and UAV never inside r_in, and the potential acted ------------------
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

    # ---- tracking -------------------------------------------------------------------------
    bound_track = claims.tracking_error_bound(config, sc.fig1_scenario().plant)
    err = np.linalg.norm(o["x"] - o["p"], axis=1)
    report["tracking_max_m"] = float(err.max())
    report["tracking_bound_m"] = bound_track
    assert err.max() <= bound_track

    # ---- no fault anywhere; the sessions of the three logs agree ---------------------------
    flags = o["flags"].astype(np.int64)
    assert not np.any(flags & FLAG_FAULT) and np.all(o["status"] == 0)
    sessions = o.meta["sessions"]
    assert [s["index"] for s in sessions] == [1, 2]
    assert sessions[0]["session_id"] == la.meta["sessions"][0]["session_id"]
    assert sessions[1]["session_id"] == lb.meta["sessions"][0]["session_id"]
    assert o.meta["cmd_ignored"] == 0  # the mailbox never refused a command (B's seq 1)

    # ---- the silence after the kill ---------------------------------------------------------
    t, sess = o["t"], o["session"]
    timeout, ramp = o.meta["command_timeout_s"], o.meta["command_ramp_s"]
    dt = 1.0 / o.meta["control_rate_hz"]
    new_cmd = np.concatenate([[False], np.diff(o["cmd_newest"]) > 0])
    s1 = np.flatnonzero(new_cmd & (sess == 1))
    s2 = np.flatnonzero(new_cmd & (sess == 2))
    t_last = t[s1[-1]]  # reception of A's last command (the step clock at reception)
    i_switch = s2[0]
    silence = (t > t_last) & (np.arange(n) < i_switch)
    age = t - t_last
    report["silence_s"] = float(t[i_switch] - t_last)
    assert t[i_switch] - t_last > timeout + ramp + 1.0
    up = (flags & FLAG_LINK_TIMEOUT) > 0
    assert np.all(up[silence & (age > timeout + dt + 1e-6)])
    assert not np.any(up[silence & (age < timeout - 1e-6)])
    after_ramp = silence & (age >= timeout + ramp + dt)
    assert after_ramp.sum() > 100
    np.testing.assert_array_equal(o["q_used"][after_ramp], 0.0)
    i_end = i_switch - 1
    speed = np.linalg.norm(o["pdot"], axis=1)
    report["vp_speed_end_of_silence_m_s"] = float(speed[i_end])
    assert speed[i_end] < 5e-3
    i_1s = np.searchsorted(t, t[i_end] - 1.0)
    assert np.linalg.norm(o["p"][i_end] - o["p"][i_1s]) < 5e-3
    assert np.linalg.norm(o["xdot"][i_end]) < 0.1
    assert err[i_end] <= bound_track
    assert 0.8 * config.m * config.g < o["lam"][i_end] < 1.2 * config.m * config.g

    # ---- resumption with master B -------------------------------------------------------------
    resumed = np.arange(n) >= s2[0]
    assert not np.any(up[resumed & (np.arange(n) <= s2[-1])])
    win = resumed & (t >= t[s2[0]] + 3.5) & (t <= t[s2[-1]] - 0.2)
    assert win.sum() > 200
    q_used = o["q_used"][win].mean(axis=0)
    tb = lb["t"]
    q_b = lb["q"][(tb >= 3.5) & (tb <= tb[-1] - 0.3)].mean(axis=0)
    report["q_used_vs_master_B_m"] = float(np.linalg.norm(q_used - q_b))
    assert np.linalg.norm(q_used - q_b) < 1e-3
    assert np.linalg.norm(q_used - (-0.02, -0.03, 0.0)) < 0.01  # B's operator's intent
    pdot = o["pdot"][win].mean(axis=0)
    np.testing.assert_allclose(pdot, config.eta * q_used, rtol=0.03, atol=5e-3)

    # ---- timing and the link -------------------------------------------------------------------
    for name, log in (("A", la), ("B", lb)):
        per = _periods_ms(log)
        report[f"master_{name}_median_period_ms"] = float(np.median(per))
        report[f"master_{name}_over_2ms_fraction"] = float(np.mean(per > 2.0))
        assert abs(np.median(per) - 1.0) <= 0.1
        assert np.mean(per > 2.0) < 0.02
    loop_b = lb.meta["loop"]
    assert loop_b["overruns"] < 0.02 * loop_b["ticks"] and loop_b["skipped"] <= 10
    per_o = _periods_ms(o)
    report["onboard_median_period_ms"] = float(np.median(per_o))
    assert abs(np.median(per_o) - 5.0) <= 0.5
    assert o.meta["loop"]["overruns"] < 0.02 * o.meta["loop"]["ticks"]
    stats = json.loads((tmp_path / "relay.json").read_text())
    for direction in ("up", "down"):
        c = stats[direction]
        frac = c["dropped"] / c["received"]
        report[f"relay_{direction}_loss"] = frac
        assert c["received"] > 1000 and 0.05 < frac < 0.15
    rtt = float(np.nanmedian(lb["rtt_ms"]))
    report["rtt_median_ms"] = rtt
    assert 200.0 <= rtt <= 240.0
    print(json.dumps(report, indent=1))
