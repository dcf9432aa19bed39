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

Every claim is computed from the logs, with its own formula (not the processes' counters):

* **Passivity** per master run, **obstacle**, **tracking**, **no fault**: as defined in
  ``teleop_claims.py`` (shared with ``teleop_netem_test.py``); run A's log is the journal
  recovered after the SIGKILL.
* **Kill and timeout**: from the last command of session 1 on (its time taken from the
  command counter, not from the runtime), ``QS_FLAG_LINK_TIMEOUT`` is up once the silence
  exceeds ``command_timeout`` (within one control step) and never before; ``q_used = 0``
  once it exceeds ``command_timeout + command_ramp``; at the end of the silence the VP is
  stationary (``|p_dot| < 5 mm/s``, moved < 5 mm in the last second), the UAV hovers at it
  (``|x_dot| < 0.1 m/s``), no fault flag, ``lambda`` near ``m g``.
* **Restart**: the onboard side accepts master B's session (the session ids in the three
  logs agree), the timeout flag clears and stays clear, the firmware mailbox never refused a
  command (B's seq 1 was not stale), ``q_used`` equals B's device position and the VP moves
  at ``eta q_used`` (11).
* **Timing and link**: the master's 1 kHz loop keeps a median period within 10 % of 1 ms and
  fewer than 2 % of its periods above 2 ms (both runs), the onboard's 200 Hz loop within
  10 % of 5 ms; the relay dropped 5-15 % each way; B's measured round trip is 200-240 ms.
  Master and onboard run under SCHED_FIFO (``--realtime-priority``) where the machine allows
  it, as such loops are deployed, so that what the test suite runs beside them does not
  preempt them.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time

import numpy as np
import pytest
import teleop_claims as tc
from quadstep.teleop.process_io import read_log

pytestmark = pytest.mark.slow

RUN_A_S = 8.0  # master A flies this long after its readiness line, then SIGKILL
GAP_S = 3.5  # no master: longer than command_timeout + command_ramp = 1.5 s
RUN_B_S = 6.0  # master B's --duration


def test_real_link_delay_loss_kill_and_restart(tmp_path):
    t_begin = time.monotonic()
    config, key = tc.prepare(
        tmp_path,
        {
            "a": tc.OPERATOR_NORTH_THEN_SIDEWAYS,
            "b": {"segments": [{"t": 0.0, "q": [0, 0, 0]}, {"t": 0.5, "q": [-0.02, -0.03, 0]}]},
        },
    )
    logs = {n: tmp_path / f"{n}.npz" for n in ("ob", "a", "b")}
    procs: list[subprocess.Popen[str]] = []
    try:
        ob, ob_addr = tc.start_onboard(key, logs["ob"], tmp_path)
        procs.append(ob)
        relay = tc.start(
            ["relay", "--listen", "127.0.0.1:0", "--onboard", ob_addr, "--delay-ms", "100"]
            + ["--loss", "0.1", "--seed", "11", "--stats", str(tmp_path / "relay.json")],
            "relay",
            tmp_path,
        )
        procs.append(relay)
        relay_addr = tc.ready(relay, "listening on ", tmp_path, "relay")
        master_args = ["master", "--key", key, "--peer", relay_addr, "--quiet", *tc.realtime_args()]
        a = tc.start(
            master_args
            + ["--listen", "127.0.0.1:0", "--human", str(tmp_path / "a.json")]
            + ["--log", str(logs["a"])],
            "master_a",
            tmp_path,
        )
        procs.append(a)
        a_addr = tc.ready(a, "listening on ", tmp_path, "master_a")
        time.sleep(RUN_A_S)
        a.kill()  # SIGKILL mid-flight: no clean-up, the log stays a journal
        assert a.wait(timeout=10) == -signal.SIGKILL
        time.sleep(GAP_S)
        b = tc.start(
            master_args
            + ["--listen", a_addr, "--human", str(tmp_path / "b.json")]
            + ["--log", str(logs["b"]), "--duration", str(RUN_B_S)],
            "master_b",
            tmp_path,
        )
        procs.append(b)
        tc.ready(b, "listening on ", tmp_path, "master_b")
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

    # ---- passivity, each master run separately; obstacle; tracking ----------------------
    for name, log in (("A", la), ("B", lb)):
        assert len(log["t"]) > 1000 * (RUN_A_S - 1.0 if name == "A" else RUN_B_S - 0.01)
        tc.check_passivity(name, log, config, report)
    # the device's own audit (logged after the tick's integration: the work up to t_n+1)
    # agrees with the independent sum
    np.testing.assert_allclose(lb["work_device"][:-1], tc.work(lb["q"], lb["f_h"])[1:], atol=1e-12)
    tc.check_obstacle(o, config, report)
    err, bound_track = tc.check_tracking(o, config, report)
    n = len(o["t"])

    # ---- no fault anywhere; the sessions of the three logs agree ---------------------------
    tc.check_no_fault(o)
    tc.check_sessions(o, [la, lb])  # the mailbox never refused a command (B's seq 1)
    flags = o["flags"].astype(np.int64)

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
    up = (flags & tc.FLAG_LINK_TIMEOUT) > 0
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
        tc.check_master_timing(name, log, report)
    loop_b = lb.meta["loop"]
    why_b = tc.stall_report("master B", lb)
    assert loop_b["overruns"] < 0.02 * loop_b["ticks"] and loop_b["skipped"] <= 10, why_b
    tc.check_onboard_timing(o, report)
    stats = json.loads((tmp_path / "relay.json").read_text())
    for direction in ("up", "down"):
        c = stats[direction]
        frac = c["dropped"] / c["received"]
        report[f"relay_{direction}_loss"] = frac
        assert c["received"] > 1000 and 0.05 < frac < 0.15
    tc.check_round_trip(lb, report, 200.0, 240.0)
    print(json.dumps(report, indent=1))
