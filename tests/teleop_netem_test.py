"""The real link over Linux netem: onboard and master in a network namespace of their own.

The same link as ``teleop_integration_test.py``, impaired by the kernel instead of the relay:
the test creates a network namespace whose loopback carries ``netem delay 100ms loss random
10%`` (:class:`quadstep.teleop.netem.Namespace`), runs ``quadstep teleop onboard`` (Fig. 1's
plant with wind and gusts) and ``quadstep teleop master`` (1 kHz haptic loop with PSPM, the
simulated device and a scripted passive operator) inside it with ``ip netns exec``, and
talks to them only through their pipes and logs.  On loopback netem acts once per one-way
trip (docs of :mod:`quadstep.teleop.netem`), so this is 100 ms and 10 % loss each way, the
relay test's impairment.  The operator pushes 5 cm north (the VP enters the obstacle's
influence), then steers sideways; the master stops after 8 s.

Claims, from the logs (``teleop_claims.py`` for the shared ones): the session was
established (one on each side, same id, no command refused by the firmware mailbox);
passivity (Theorem 2.1's bound, the storage inequality, ``0 <= E <= E_max``); VP and UAV
outside ``r_in`` and the VP inside ``r_out`` at some time; tracking within the simulation's
bound; no fault; the master's and the onboard's loop timing; the master's measured round
trip 200-240 ms (2 x 100 ms plus up to a control step, a command interval and a haptic tick
of waiting for the next drain, send and poll); and the COMMAND loss seen end to end, ``1 -
accepted / sent``, between 5 and 15 % (10 % nominal; the 600-800 commands of a run give a
standard deviation of 1.1-1.3 %).

It needs root (or CAP_SYS_ADMIN and CAP_NET_ADMIN), iproute2 and the kernel's sch_netem;
:func:`quadstep.teleop.netem.probe` tries that for real, and the test skips with its reason
when something is missing.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest
import teleop_claims as tc
from quadstep.teleop import netem
from quadstep.teleop.process_io import read_log

pytestmark = pytest.mark.slow

DELAY_MS, LOSS = 100.0, 0.1  # per one-way trip on the namespace's lo
RUN_S = 8.0  # master's --duration


def test_real_link_over_netem_in_a_network_namespace(tmp_path, require_netem):
    require_netem()
    t_begin = time.monotonic()
    config, key = tc.prepare(tmp_path, {"human": tc.OPERATOR_NORTH_THEN_SIDEWAYS})
    logs = {n: tmp_path / f"{n}.npz" for n in ("ob", "m")}
    with netem.Namespace(delay_ms=DELAY_MS, loss=LOSS) as ns:
        procs: list[subprocess.Popen[str]] = []
        try:  # every process ends before the namespace is deleted
            ob, ob_addr = tc.start_onboard(key, logs["ob"], tmp_path, wrap=ns.argv)
            procs.append(ob)
            m = tc.start(
                ["master", "--key", key, "--peer", ob_addr, "--listen", "127.0.0.1:0"]
                + ["--human", str(tmp_path / "human.json"), "--duration", str(RUN_S)]
                + ["--log", str(logs["m"]), "--quiet", *tc.realtime_args()],
                "master",
                tmp_path,
                wrap=ns.argv,
            )
            procs.append(m)
            tc.ready(m, "listening on ", tmp_path, "master")
            m.communicate(timeout=RUN_S + 30)
            assert m.returncode == 0, (tmp_path / "master.err").read_text()
            time.sleep(0.3)  # the last commands are still in netem's queue (100 ms)
            ob.send_signal(signal.SIGTERM)
            ob.communicate(timeout=30)
            assert ob.returncode == 0, (tmp_path / "onboard.err").read_text()
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait(timeout=10)
    wall_total = time.monotonic() - t_begin

    o, lm = read_log(logs["ob"]), read_log(logs["m"])
    assert o.complete and lm.complete
    report: dict[str, float] = {"wall_total_s": wall_total}
    assert len(lm["t"]) > 1000 * (RUN_S - 0.01)

    tc.check_sessions(o, [lm])
    assert lm.meta["sessions"][0]["index"] == 1 and len(lm.meta["sessions"]) == 1
    tc.check_passivity("master", lm, config, report)
    tc.check_obstacle(o, config, report)
    tc.check_tracking(o, config, report)
    tc.check_no_fault(o)
    tc.check_master_timing("master", lm, report)
    loop = lm.meta["loop"]
    assert loop["overruns"] < 0.02 * loop["ticks"] and loop["skipped"] <= 10
    tc.check_onboard_timing(o, report)
    tc.check_round_trip(lm, report, 2 * DELAY_MS, 2 * DELAY_MS + 40.0)

    # COMMAND loss end to end: every COMMAND belongs to the one session, so the onboard side
    # accepts each that arrives (accepted packets minus the HELLOs it answered).
    sent = lm.meta["cmd_sent"]
    accepted = o.meta["reasons"]["ok"] - o.meta["hello_acks"]
    assert o.meta["rejected"] == 0 and accepted == o.meta["cmd_newest"]
    loss = 1.0 - accepted / sent
    report["command_loss"] = loss
    assert sent > 500 and 0.05 < loss < 0.15, (sent, accepted)
    print(json.dumps(report, indent=1))
