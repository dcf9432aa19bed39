"""The link processes' parts, fast and in-process: device, loops, scheduler, log, keys, CLI.

* :class:`SimulatedDevice` is checked tick by tick against the C simulation core's own device
  and operator (``qs_sim_run`` of ``sim/csrc/qs_sim.c``): same forces in, same trajectory,
  human force and operator work out, bit for bit.
* :class:`MasterLoop` and :class:`OnboardLoop` run in lockstep on loopback sockets with an
  injected clock (no sleeping): handshake, q(k) and y(k) flow, the VP velocity ``eta q`` of
  (11), the link timeout's ramp to a standing VP, a restarted master's new session (the
  firmware mailbox never refuses its seq 1), the HELLO resend period, forged packets.
* MAVLink output and autopilot state input against frames parsed and signatures recomputed
  here (hashlib, per the MAVLink 2 signing spec), and a quaternion convention checked with
  SciPy.
* :class:`FixedRate`, :class:`Journal` (including recovery after SIGKILL), key files and the
  CLI's error messages and exit codes.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import signal
import socket
import stat
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from conftest import in_ci
from quadstep.sim import scenarios as sc
from quadstep.sim.core import load_core
from quadstep.teleop import device, mavlink, process_io, protocol
from quadstep.teleop import master_process as mp
from quadstep.teleop import onboard_process as op

from quadstep import cli as quadstep_cli
from quadstep.config import load

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "examples" / "hummingbird.toml"
KEY = bytes(range(32))


@pytest.fixture(scope="module")
def core():
    return load_core("float")


@pytest.fixture(scope="module")
def config():
    return load(CONFIG)


class Clock:
    """A settable monotonic clock for the loops' timers."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


# ---- the simulated device ------------------------------------------------------------------


def test_simulated_device_reproduces_the_sim_core_bit_for_bit(core, config):
    """The same applied forces give the sim core's q, q_dot, f_h and int f_h' q_dot dt."""
    scenario = sc.fig1_scenario(duration=2.0)
    run = sc.run_teleop(config, scenario, 0, core=core)
    log = run.log
    dev = device.SimulatedDevice(core, config, scenario.device, scenario.human, run.dt)
    n = len(log["t"])
    q, qdot, fh, intent = (np.empty((n, 3)) for _ in range(4))
    for k in range(n):
        sample = dev.read()
        q[k], qdot[k], fh[k], intent[k] = sample.q, sample.qdot, dev.f_h, dev.q_intent
        applied = dev.command(log["tau"][k])  # tau as the sim applied it (saturated)
        assert applied == tuple(log["tau"][k])
    np.testing.assert_array_equal(q, log["q"])
    np.testing.assert_array_equal(qdot, log["qdot"])
    np.testing.assert_array_equal(fh, log["f_h"])
    np.testing.assert_array_equal(intent, log["q_intent"])
    assert dev.work == run.result["work_final"]
    assert dev.work_min == run.result["work_min"]


def test_simulated_device_saturates_and_energy_matches_sim(core, config):
    scenario = sc.fig1_scenario(duration=1.0)
    run = sc.run_teleop(config, scenario, 0, core=core)
    dev = device.SimulatedDevice(core, config, scenario.device, scenario.human, run.dt)
    assert dev.command((10.0, -10.0, 1.0)) == (3.3, -3.3, 1.0)
    # device_energy against the core's own E_dev channel, at states away from rest
    mc = run.master_config
    for k in (0, 300, 700, 999):
        lg = run.log
        e = device.device_energy(
            scenario.device.M,
            mc.K1,
            mc.K,
            lg["q"][k],
            lg["qdot"][k],
            lg["ybar"][k],
            scenario.device.q_lim,
            scenario.device.wall_k,
        )
        assert e == pytest.approx(lg["E_dev"][k], rel=1e-12, abs=1e-15)
    with pytest.raises(device.DeviceError, match="not finite"):
        dev.command((math.nan, 0.0, 0.0))


@dataclasses.dataclass
class _Human:
    """A human model that is not :class:`quadstep.sim.scenarios.HumanModel` (no checks)."""

    K_h: tuple[float, ...] = (200.0, 200.0, 200.0)
    B_h: tuple[float, ...] = (2.0, 2.0, 2.0)
    B_adv: tuple[float, ...] = (20.0, 20.0, 20.0)
    move_time: float = 0.4
    segments: tuple[sc.HumanSegment, ...] = (sc.HumanSegment(0.0),)


@dataclasses.dataclass
class _Device:
    """A device model that is not :class:`quadstep.sim.scenarios.DeviceModel` (no checks)."""

    M: tuple[float, ...] = (0.08, 0.08, 0.08)
    D: tuple[float, ...] | None = None
    q_lim: tuple[float, ...] = (0.08, 0.06, 0.035)
    wall_k: float = 2000.0
    wall_b: float = 5.0
    tau_max: tuple[float, ...] = (3.3, 3.3, 3.3)


@pytest.mark.parametrize(
    ("device_model", "message"),
    [
        (_Device(D=(1.0, -1.0, 1.0)), "device D must be finite and >= 0"),
        (_Device(wall_k=-2000.0), "device wall_k must be finite and >= 0"),
        (_Device(wall_b=math.nan), "device wall_b must be finite and >= 0"),
    ],
)
def test_simulated_device_rejects_bad_device(core, config, device_model, message):
    with pytest.raises(ValueError, match=message):
        device.SimulatedDevice(core, config, device_model, sc.HumanModel(), 1e-3)


@pytest.mark.parametrize(
    ("human", "message"),
    [
        (sc.HumanModel(segments=(sc.HumanSegment(0.1),)), "start at t = 0"),
        (
            sc.HumanModel(segments=(sc.HumanSegment(0.0), sc.HumanSegment(0.0))),
            "increasing times",
        ),
        (sc.HumanModel(segments=(sc.HumanSegment(0.0, "wild"),)), "not one of"),
        # duck-typed models (the scenario's own dataclasses refuse these when built)
        (_Human(move_time=-1.0), "move_time"),
        (_Human(K_h=(200.0, -1.0, 200.0)), "human K_h must be finite and >= 0"),
    ],
)
def test_simulated_device_rejects_bad_scripts(core, config, human, message):
    with pytest.raises(ValueError, match=message):
        device.SimulatedDevice(core, config, sc.DeviceModel(), human, 1e-3)


def test_simulated_device_rejects_bad_tick(core, config):
    with pytest.raises(ValueError, match="dt must be finite and > 0"):
        device.SimulatedDevice(core, config, sc.DeviceModel(), sc.HumanModel(), 0.0)


def test_load_human(tmp_path):
    assert device.load_human("fig1") == sc.fig1_scenario().human
    assert device.load_human("hold").segments == (sc.HumanSegment(0.0, "impedance", (0, 0, 0)),)
    f = tmp_path / "h.json"
    f.write_text(
        json.dumps(
            {"K_h": 100, "move_time": 0.2, "segments": [{"t": 0}, {"t": 1, "q": [0.01, 0, 0]}]}
        )
    )
    h = device.load_human(str(f))
    assert h.K_h == (100.0, 100.0, 100.0) and h.move_time == 0.2
    assert h.segments[1] == sc.HumanSegment(1.0, "impedance", (0.01, 0.0, 0.0))
    for text, message in (
        ('{"Kh": 1}', "unknown key"),
        ('{"segments": []}', "non-empty"),
        ('{"segments": [{"t": 0, "mode": "x"}]}', "not one of"),
        ('{"segments": [{"q": [0, 0, 0]}]}', "with 't'"),
        ("[1]", "JSON object"),
        ("{", "not valid JSON"),
        # each of these was a traceback (TypeError, OverflowError), an unnamed message, or
        # (the string) silently read as (1, 2, 3)
        ('{"segments": [{"t": 0, "mode": ["x"]}]}', r"segment 0 mode \['x'\] is not one of"),
        ('{"segments": [{"t": 1e308}]}', r"segment 0 t must be a number in \[0, 1e\+09\] s"),
        ('{"segments": [{"t": -1}]}', r"segment 0 t must be a number in \[0, "),
        ('{"K_h": [1, "x", 2]}', r"K_h must be a number or 3 numbers, got \[1, 'x', 2\]"),
        ('{"K_h": true}', "K_h must be a number or 3 numbers, got True"),
        ('{"B_h": [1, 2]}', "B_h must be a number or 3 numbers"),
        ('{"segments": [{"t": 0, "q": "123"}]}', "segment 0 q must be a number or 3 numbers"),
    ):
        f.write_text(text)
        with pytest.raises(ValueError, match=message):
            device.load_human(str(f))
    with pytest.raises(ValueError, match="not fig1, hold or a readable file"):
        device.load_human(str(tmp_path / "absent.json"))


class ScriptedDevice:
    """A minimal driver of the HapticDevice protocol (stands for a real device)."""

    def __init__(self, config) -> None:
        self.started = self.stopped = 0
        self.forces: list[tuple[float, float, float]] = []
        self.q = (0.01, 0.0, 0.0)

    def start(self) -> None:
        self.started += 1

    def read(self) -> device.DeviceSample:
        return device.DeviceSample(self.q, (0.0, 0.0, 0.0))

    def command(self, tau):
        self.forces.append(tuple(tau))
        return tuple(tau)

    def stop(self) -> None:
        self.stopped += 1


def make_scripted(config):
    return ScriptedDevice(config)


def make_nothing(config):
    return object()


def test_open_device_plugs_a_driver(config, core):
    dev = device.open_device(f"{__name__}:make_scripted", config, None, None, 1e-3)
    assert isinstance(dev, ScriptedDevice) and isinstance(dev, device.HapticDevice)
    with pytest.raises(ValueError, match="lacks the HapticDevice methods"):
        device.open_device(f"{__name__}:make_nothing", config, None, None, 1e-3)
    with pytest.raises(ValueError, match="cannot import"):
        device.open_device("no_such_module_x:f", config, None, None, 1e-3)
    with pytest.raises(ValueError, match="sim' or MODULE:FACTORY"):
        device.open_device("omni", config, None, None, 1e-3)
    sim = device.open_device("sim", config, core, device.load_human("hold"), 1e-3)
    assert isinstance(sim, device.SimulatedDevice) and isinstance(sim, device.HapticDevice)


def _scripted_master(fw, config, dev, sock) -> mp.MasterLoop:
    """A 1 kHz master loop on ``dev`` whose peer (port 9, discard) never answers."""
    return mp.MasterLoop(
        fw,
        config,
        KEY,
        dev,
        sock,
        ("127.0.0.1", 9),
        rate_hz=1000.0,
        command_rate_hz=100.0,
        hello_period_s=0.5,
        rehandshake_after_s=1.0,
    )


def test_master_drives_a_plugged_device_with_19(config, core):
    """tau of (19) for the driver's q: -B qdot - K1 q - K (q - ybar), ybar(0) = q(0)."""
    fw = core.firmware
    dev = ScriptedDevice(config)
    sock = process_io.bind_udp(("127.0.0.1", 0))
    try:
        loop = _scripted_master(fw, config, dev, sock)
        loop.tick()
        dev.q = (0.02, -0.01, 0.0)
        loop.tick()
    finally:
        sock.close()
    K1, K = np.array(config.K1), np.array(config.K)
    q0, q1 = np.array((0.01, 0.0, 0.0)), np.array(dev.q)
    np.testing.assert_allclose(dev.forces[0], -K1 * q0, rtol=1e-6)
    np.testing.assert_allclose(dev.forces[1], -K1 * q1 - K * (q1 - q0), rtol=1e-6)


def _master_clock(core, config, dev, walls, after_tick=lambda: None) -> list[float]:
    """The master clock after each tick of a scripted master on ``dev``, ticked at ``walls``."""
    sock = process_io.bind_udp(("127.0.0.1", 0))
    try:
        loop = _scripted_master(core.firmware, config, dev, sock)
        s = loop.master.state
        clock = []
        for wall in walls:
            loop.tick(wall)
            clock.append(float(s.time) + float(s.time_lo))
            after_tick()
    finally:
        sock.close()
    return clock


def test_master_clock_is_real_time_after_a_stall(config, core):
    """A device without sample times (ScriptedDevice): dt of qs_master_step is the measured
    tick interval, so after a 50 ms stall (deadlines skipped) the master clock, and so PSPM's
    D_min interval, has advanced by 50 ms, not by one period; ticks without increasing times
    fall back to the period."""
    walls = (0.0, 0.001, 0.002, 0.052, 0.053, 0.053)
    clock = _master_clock(core, config, ScriptedDevice(config), walls)
    # the clock after each tick: first tick the period, then the measured intervals; the
    # repeated time (no increase) counts one period
    want = np.cumsum([0.001, 0.001, 0.001, 0.050, 0.001, 0.001])
    np.testing.assert_allclose(clock, want, rtol=0, atol=1e-6)


def test_master_clock_follows_the_simulated_device_not_the_wall(config, core):
    """The simulated device moves by its step per tick whatever the wall clock does: its
    samples carry that time, and the master clock follows it through a 50 ms wall-clock
    stall (stepped by the wall time, D_min = B (dq)^2 / T would divide the device's one-step
    motion by 50 ms and under-credit; after a late tick the short wall interval over-credit)."""
    dev = device.SimulatedDevice(core, config, sc.DeviceModel(), device.load_human("hold"), 1e-3)
    device_t: list[float] = []
    clock = _master_clock(
        core,
        config,
        dev,
        (0.0, 0.001, 0.0025, 0.052, 0.0525, 0.053),
        after_tick=lambda: device_t.append(dev.tick * dev.dt),
    )
    np.testing.assert_allclose(clock, 0.001 * np.arange(1, 7), rtol=0, atol=1e-9)
    np.testing.assert_allclose(clock, device_t, rtol=0, atol=1e-9)


class StampedDevice(ScriptedDevice):
    """A driver whose samples carry the device's own time ``t`` (set by the test)."""

    def __init__(self, config) -> None:
        super().__init__(config)
        self.t: float | None = 0.0

    def read(self) -> device.DeviceSample:
        return device.DeviceSample(self.q, (0.0, 0.0, 0.0), self.t)


def test_master_clock_credits_repeated_device_stamps_once(config, core):
    """A device sampled at 500 Hz, read by the 1 kHz loop, repeats every stamp once: the
    master clock stays on device time (each repeat credits a period that the next advancing
    stamp does not count again; counted twice, the clock ran 1.5x fast).  A stamp that steps
    back a little also credits a period; a restart of the device's clock (back by more than
    100 periods) re-bases; a non-finite stamp falls back to the tick's wall time."""
    fw = core.firmware
    dev = StampedDevice(config)
    sock = process_io.bind_udp(("127.0.0.1", 0))
    try:
        loop = _scripted_master(fw, config, dev, sock)
        s = loop.master.state

        def clock() -> float:
            return float(s.time) + float(s.time_lo)

        for n in range(1000):
            dev.t = 0.002 * (n // 2)  # 0, 0, 2 ms, 2 ms, ...
            loop.tick(10.0 + n * 1e-3)
        assert clock() == pytest.approx(1.0, abs=1.5e-3)  # 0.998 s of device time + 1 period
        dev.t = 0.9975  # a little older than the 0.999 credited: one period
        before = clock()
        loop.tick(11.0)
        assert clock() - before == pytest.approx(1e-3, abs=1e-9)
        dev.t = 0.2  # restarted: re-based, one period, then the device's steps again
        loop.tick(11.001)
        dev.t = 0.203
        loop.tick(11.002)
        assert clock() - before == pytest.approx(2e-3 + 3e-3, abs=1e-6)
        dev.t = math.inf  # not finite: the wall clock (re-based here), then its steps
        loop.tick(11.003)
        loop.tick(11.0075)
        assert clock() - before == pytest.approx(5e-3 + 1e-3 + 4.5e-3, abs=1e-6)
    finally:
        sock.close()


# ---- the two loops in lockstep -------------------------------------------------------------


class Pair:
    """Master and onboard loops on loopback sockets, stepped with a shared fake clock."""

    def __init__(self, core, config, human, tmp_path=None, key_m=KEY) -> None:
        self.core, self.config, self.clock = core, config, Clock()
        self.so = process_io.bind_udp(("127.0.0.1", 0))
        self.plant = op.SimulatedPlant(core, config, sc.PlantModel(rate_tau=0.0), X0, 1e-3)
        journal = None
        if tmp_path is not None:
            journal = process_io.Journal(tmp_path / "ob.npz", op.channels(5), {})
        self.ob = op.OnboardLoop(
            core.firmware,
            config,
            KEY,
            self.so,
            control_rate_hz=200.0,
            feedback_rate_hz=200.0,
            x0=X0,
            plant=self.plant,
            plant_div=5,
            journal=journal,
            clock=self.clock,
        )
        self.k = 0
        self.new_master(human, key_m)

    def new_master(self, human, key=KEY) -> None:
        self.sm = process_io.bind_udp(("127.0.0.1", 0))
        self.dev = device.SimulatedDevice(self.core, self.config, sc.DeviceModel(), human, 1e-3)
        self.m = mp.MasterLoop(
            self.core.firmware,
            self.config,
            key,
            self.dev,
            self.sm,
            self.so.getsockname(),
            rate_hz=1000.0,
            command_rate_hz=100.0,
            hello_period_s=0.5,
            rehandshake_after_s=1.0,
            clock=self.clock,
        )

    def run(self, seconds: float, master: bool = True) -> None:
        for _ in range(int(round(seconds * 1000))):
            self.clock.t = self.k * 1e-3
            if master:
                self.m.tick(self.clock.t)
            if self.k % 5 == 0:
                self.ob.tick(self.clock.t)
            self.k += 1

    def close(self) -> None:
        self.so.close()
        self.sm.close()


X0 = (0.5, 0.0, -1.0)
PUSH = sc.HumanModel(
    segments=(sc.HumanSegment(0.0), sc.HumanSegment(0.2, "impedance", (0.0, 0.03, 0.0)))
)


def test_lockstep_command_beyond_q_max_is_limited_and_counted(core, config):
    """[teleop] q_max = 1 cm while the operator holds the device 3 cm out: the onboard
    scales the command to q_max (Prop. 1's hypothesis), flags it and counts the steps."""
    small = dataclasses.replace(config, q_max=0.01)
    pair = Pair(core, small, PUSH)
    try:
        pair.run(2.0)
        stats = pair.ob.stats()
        assert stats["limited_steps"] > 100
        q_used = np.array(list(pair.ob.ob.state.q_used), dtype=float)
        assert 0.0099 < np.linalg.norm(q_used) <= 0.01 * (1 + 3 * np.finfo(np.float32).eps)
    finally:
        pair.close()


def test_lockstep_handshake_command_feedback_and_vp_velocity(core, config):
    pair = Pair(core, config, PUSH)
    try:
        pair.run(4.0)
        m, ob = pair.m, pair.ob
        assert m.session_index == 1 and ob.session_index == 1
        assert m.sessions[0]["session_id"] == ob.sessions[0]["session_id"]
        assert m.sessions[0]["tick"] <= 1  # HELLO at tick 0, HELLO_ACK at once on loopback
        assert ob.cmd_newest == m.cmd_sent == 400 and m.rejected == 0 and ob.rejected == 0
        assert m.fb_applied >= 790  # 200 Hz feedback
        # q(k) arrives unchanged: q_used is the last q the master sent
        np.testing.assert_allclose(ob.ob.q_used, pair.dev.q, atol=2e-5)
        # VP (11) far from the obstacle: p_dot = eta qbar, qbar -> q (12) (east, 0.3 m/s)
        snap = ob.ob.snapshot()
        eta = config.eta
        out = ob.ob.step(list(pair.plant.s.x), list(pair.plant.s.v), np.eye(3), 0.005)
        np.testing.assert_allclose(out.pdot, eta * snap["qbar"], atol=1e-5)
        assert out.pdot[1] == pytest.approx(eta * 0.03, rel=0.05)
        # the UAV tracks the VP (Theorem 1 without disturbance: small error)
        assert np.linalg.norm(np.array(list(pair.plant.s.x)) - out.p) < 0.05
        # the master's PSPM set-position follows y(k) = (x_dot + grad phi)/eta (18)
        ybar = np.array(list(m.master.state.ybar))
        assert np.linalg.norm(ybar - np.array(m.y)) < 5e-3
        assert 0.0 <= m.master.E <= config.E_max
    finally:
        pair.close()


def test_lockstep_link_timeout_ramp_and_restarted_master(core, config, tmp_path):
    """Master silent: after command_timeout the command ramps to 0 over command_ramp, the
    VP stops; a new master gets a new session and its seq 1 is accepted by the mailbox."""
    pair = Pair(core, config, PUSH, tmp_path)
    try:
        pair.run(3.0)
        t_silent = pair.clock.t
        pair.run(3.5, master=False)  # the master is gone
        ob = pair.ob
        snap = ob.ob.snapshot()
        assert snap["flags"] & core.lib.QS_FLAG_LINK_TIMEOUT
        np.testing.assert_array_equal(snap["q_used"], 0.0)
        out = ob.ob.step(list(pair.plant.s.x), list(pair.plant.s.v), np.eye(3), 0.005)
        assert np.linalg.norm(out.pdot) < 5e-3  # the VP comes to rest
        assert not out.flags & core.lib.QS_FLAG_FAULT
        pair.sm.close()
        pair.new_master(sc.HumanModel(segments=(sc.HumanSegment(0.0, "impedance", (0.02, 0, 0)),)))
        pair.run(1.0)
        assert ob.session_index == 2 and pair.m.session_index == 1
        assert ob.sessions[1]["session_id"] == pair.m.sessions[0]["session_id"]
        assert ob.ob.state.mailbox.ignored == 0  # seq 1 of the new session was not stale
        assert not ob.ob.flags & core.lib.QS_FLAG_LINK_TIMEOUT
        np.testing.assert_allclose(ob.ob.q_used, pair.dev.q, atol=2e-5)
        assert ob.proto.counters[protocol.Reason.OLD_SESSION] == 0
    finally:
        pair.close()
    ob.journal.close(**ob.stats())
    log = process_io.read_log(tmp_path / "ob.npz")
    t, flags, age = log["t"], log["flags"].astype(int), log["cmd_age"]
    timeout_bit = core.lib.QS_FLAG_LINK_TIMEOUT
    silent = (t > t_silent + 0.5 + 0.011) & (log["session"] == 1)
    assert silent.any() and np.all(flags[silent] & timeout_bit)
    assert not np.any(flags[(age < 0.49)] & timeout_bit)
    # the ramp: q_used = max(0, 1 - (age - timeout)/ramp) q_cmd, q_cmd the last command
    ramp = silent & (age < 1.5)
    q_cmd = log["q_used"][np.flatnonzero((log["session"] == 1) & (age <= 0.5))[-1]]
    expect = np.clip(1.0 - (age[ramp] - 0.5) / 1.0, 0.0, 1.0)[:, None] * q_cmd
    np.testing.assert_allclose(log["q_used"][ramp], expect, atol=2e-4)


def test_rebooted_onboard_side_gets_a_new_handshake_from_the_running_master(core, config):
    """The onboard computer reboots (a fresh endpoint: no session, every COMMAND no_session,
    no FEEDBACK): after rehandshake_after_s (1 s) without accepted feedback the master sends
    HELLO again, and the link resumes in a new session."""
    pair = Pair(core, config, PUSH)
    try:
        pair.run(1.0)
        assert pair.m.session_index == 1 and pair.ob.session_index == 1
        hellos, applied = pair.m.hello_sent, pair.m.fb_applied
        pair.ob = op.OnboardLoop(  # the reboot, on the same address
            core.firmware,
            config,
            KEY,
            pair.so,
            control_rate_hz=200.0,
            feedback_rate_hz=200.0,
            x0=X0,
            plant=pair.plant,
            plant_div=5,
            clock=pair.clock,
        )
        pair.run(0.9)
        assert pair.m.hello_sent == hellos  # not yet: feedback stopped < 1 s ago
        assert pair.ob.proto.counters[protocol.Reason.NO_SESSION] > 0
        pair.run(1.0)
        assert pair.m.hello_sent > hellos and pair.m.session_index == 2
        assert pair.ob.session_index == 1
        assert pair.ob.sessions[0]["session_id"] == pair.m.sessions[1]["session_id"]
        assert pair.ob.cmd_newest > 0 and pair.m.fb_applied > applied
        np.testing.assert_allclose(pair.ob.ob.q_used, pair.dev.q, atol=2e-5)
    finally:
        pair.close()


def test_master_resends_hello_at_its_period_until_answered(core, config):
    """No onboard listening: one HELLO per hello_period (fresh nonce each time)."""
    clock = Clock()
    sink = process_io.bind_udp(("127.0.0.1", 0))  # receives the HELLOs, never answers
    sm = process_io.bind_udp(("127.0.0.1", 0))
    dev = device.SimulatedDevice(core, config, sc.DeviceModel(), device.load_human("hold"), 1e-3)
    loop = mp.MasterLoop(
        core.firmware,
        config,
        KEY,
        dev,
        sm,
        sink.getsockname(),
        rate_hz=1000.0,
        command_rate_hz=100.0,
        hello_period_s=0.3,
        rehandshake_after_s=1.0,
        clock=clock,
    )
    try:
        for k in range(2000):
            clock.t = k * 1e-3
            loop.tick()
        nonces = []
        while True:
            try:
                data = sink.recv(100)
            except BlockingIOError:
                break
            reason, pkt = protocol.parse(KEY, data)
            assert reason == protocol.Reason.OK and pkt.type == protocol.PacketType.HELLO
            nonces.append(pkt.nonce_m)
    finally:
        sink.close()
        sm.close()
    assert loop.hello_sent == len(nonces) == 7  # t = 0, 0.3, ..., 1.8 s
    assert len(set(nonces)) == 7 and loop.cmd_sent == 0


def test_forged_and_foreign_packets_are_counted_not_acted_on(core, config):
    pair = Pair(core, config, PUSH, key_m=bytes(32))  # the master has another key
    try:
        pair.run(1.0)
        ob = pair.ob
        assert ob.proto.counters[protocol.Reason.BAD_TAG] >= 1 and ob.hello_acks == 0
        assert ob.session_index == 0 and ob.cmd_newest == 0
        pair.so.sendto(b"QS\x01", pair.so.getsockname())
        pair.run(0.01, master=False)
        assert ob.proto.counters[protocol.Reason.TRUNCATED] == 1
        assert ob.ob.flags & core.lib.QS_FLAG_NO_COMMAND
    finally:
        pair.close()


# ---- MAVLink and the autopilot state --------------------------------------------------------


def _frames(data: bytes) -> list:
    parser = mavlink.mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


def test_onboard_sends_set_attitude_target_at_its_rate(core, config):
    clock = Clock()
    sink = mavlink.BytesSink()
    out = mavlink.MavlinkOutput(
        sink, mavlink.ThrustModel(mass=config.m, hover_thrust=0.4, g=config.g), rate_hz=50.0
    )
    so = process_io.bind_udp(("127.0.0.1", 0))
    plant = op.SimulatedPlant(core, config, sc.PlantModel(rate_tau=0.0), X0, 1e-3)
    loop = op.OnboardLoop(
        core.firmware,
        config,
        KEY,
        so,
        control_rate_hz=200.0,
        feedback_rate_hz=200.0,
        x0=X0,
        plant=plant,
        plant_div=5,
        mavlink=out,
        clock=clock,
    )
    try:
        for k in range(200):  # 1 s
            clock.t = k * 0.005
            loop.tick()
    finally:
        so.close()
    msgs = [_frames(f)[0] for f in sink.frames]
    assert loop.mav_sent == len(msgs) == 50
    for msg in msgs:
        assert msg.get_type() == "SET_ATTITUDE_TARGET" and msg.type_mask == 128
        # hovering at rest: lambda = m g -> the hover throttle (linear model)
        assert msg.thrust == pytest.approx(0.4, abs=1e-3)
        assert max(abs(msg.body_roll_rate), abs(msg.body_pitch_rate)) < 1e-3


def test_setpoints_carry_the_steps_body_rates_and_thrust(core, config):
    """Away from hover (a wind pushes the UAV off its VP), each SET_ATTITUDE_TARGET carries
    the body rates w of the step that sent it, axis for axis and as float32, and the thrust
    of its lambda through the thrust model: checked against the runtime's own output of that
    step (only hover, or all-zero rates, were checked before, and a mutation that swapped
    the roll and pitch rates passed)."""
    clock = Clock()
    sink = mavlink.BytesSink()
    model = mavlink.ThrustModel(mass=config.m, hover_thrust=0.4, g=config.g)
    out = mavlink.MavlinkOutput(sink, model, rate_hz=50.0)
    so = process_io.bind_udp(("127.0.0.1", 0))
    windy = sc.PlantModel(rate_tau=0.0, wind=(1.5, -1.0, 0.0))
    plant = op.SimulatedPlant(core, config, windy, X0, 1e-3)
    loop = op.OnboardLoop(
        core.firmware, config, KEY, so, control_rate_hz=200.0, feedback_rate_hz=200.0,
        x0=X0, plant=plant, plant_div=5, mavlink=out, clock=clock,
    )  # fmt: skip
    checked = 0
    try:
        for k in range(200):  # 1 s
            clock.t = k * 0.005
            before = len(sink.frames)
            loop.tick()
            if len(sink.frames) == before:
                continue
            msg = _frames(sink.frames[-1])[0]
            w = np.float32([loop._out.w[0], loop._out.w[1], loop._out.w[2]])
            got = np.float32([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])
            np.testing.assert_array_equal(got, w)
            hover_ratio = float(loop._out.lam) / (config.m * config.g)  # linear: 0.4 r
            assert msg.thrust == pytest.approx(min(1.0, max(0.0, 0.4 * hover_ratio)), abs=1e-6)
            checked += 1
    finally:
        so.close()
    assert checked == 50
    rates = np.array([[m.body_roll_rate, m.body_pitch_rate] for m in map(
        lambda f: _frames(f)[0], sink.frames)])  # fmt: skip
    assert np.abs(rates).max(axis=0).min() > 0.05  # both axes really move


def test_quaternion_to_matrix_matches_scipy():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.normal(size=4)
        R = np.array(op.quaternion_to_matrix(q)).reshape(3, 3, order="F")
        ref = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy: (x, y, z, w)
        np.testing.assert_allclose(R, ref, atol=1e-12)
        # the same rotation at any scale: the norm neither overflows nor underflows
        for scale in (1e200, 1e-200):
            big = np.array(op.quaternion_to_matrix(q * scale)).reshape(3, 3, order="F")
            np.testing.assert_allclose(big, ref, atol=1e-12)
    assert all(math.isnan(v) for v in op.quaternion_to_matrix((0, 0, 0, 0)))


def test_autopilot_state_in_signed_setpoints_out(config, tmp_path):
    """--plant none: the state comes from LOCAL_POSITION_NED + ATTITUDE_QUATERNION; the
    SET_ATTITUDE_TARGET frames go back on the same connection, MAVLink 2 signed; stale state
    gives the runtime's safe command (FAULT_INPUT, lambda = m g, w = 0)."""
    from pymavlink import mavutil

    fw = load_core("float").firmware
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the fake autopilot
    ap.bind(("127.0.0.1", 0))
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1)
    enc = mavlink.mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    x_ap, v_ap = (1.0, -2.0, -3.0), (0.1, 0.0, -0.05)

    def send_state(t_ms: int) -> None:
        m1 = mavlink.mavlink2.MAVLink_local_position_ned_message(t_ms, *x_ap, *v_ap)
        m2 = mavlink.mavlink2.MAVLink_attitude_quaternion_message(t_ms, 1, 0, 0, 0, 0, 0, 0)
        for msg in (m1, m2):
            ap.sendto(msg.pack(enc), ("127.0.0.1", port))

    skey = bytes(range(100, 132))
    clock = Clock()
    out = mavlink.MavlinkOutput(
        conn,
        mavlink.ThrustModel(mass=config.m, hover_thrust=0.5, g=config.g),
        rate_hz=100.0,
        signing=mavlink.SigningConfig(skey, link_id=7),
        clock=clock,
    )
    state = op.AutopilotState(conn, timeout_s=0.1, clock=clock)
    so = process_io.bind_udp(("127.0.0.1", 0))
    try:
        send_state(0)
        deadline = time.monotonic() + 2.0
        while not state.fresh() and time.monotonic() < deadline:
            state.poll()
            time.sleep(0.005)
        assert state.fresh()
        np.testing.assert_array_equal(state.x, np.float32(x_ap))  # MAVLink floats are float32
        np.testing.assert_array_equal(state.v, np.float32(v_ap))
        # another system on the link (a second vehicle, a ground station) is not taken
        other = mavlink.mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
        rogue = mavlink.mavlink2.MAVLink_local_position_ned_message(1, 50.0, 0, -1, 0, 0, 0)
        ap.sendto(rogue.pack(other), ("127.0.0.1", port))
        deadline = time.monotonic() + 2.0
        while state.foreign == 0 and time.monotonic() < deadline:
            state.poll()
            time.sleep(0.005)
        assert state.foreign == 1
        np.testing.assert_array_equal(state.x, np.float32(x_ap))
        loop = op.OnboardLoop(
            fw,
            config,
            KEY,
            so,
            control_rate_hz=200.0,
            feedback_rate_hz=200.0,
            x0=state.x,
            autopilot=state,
            mavlink=out,
            clock=clock,
        )
        for k in range(40):  # 0.2 s with fresh state
            clock.t = k * 0.005
            send_state(k * 5)
            time.sleep(0.001)
            loop.tick()
        assert loop.ob.flags & core_flags(fw, "FAULT") == 0
        np.testing.assert_allclose(loop.ob.p, x_ap, atol=0.05)
        for k in range(40, 80):  # the autopilot falls silent: stale after 0.1 s
            clock.t = k * 0.005
            loop.tick()
        assert loop.ob.flags & fw.lib.QS_FLAG_FAULT_INPUT
        time.sleep(0.05)
        data = b""
        ap.setblocking(False)
        while True:
            try:
                data += ap.recv(65535)
            except BlockingIOError:
                break
    finally:
        so.close()
        conn.close()
        ap.close()
    frames = _split_frames(data)
    assert len(frames) == loop.mav_sent >= 30
    for frame in frames:
        assert frame[0] == 0xFD and frame[2] & 0x01  # MAVLink 2, signed
        assert frame[-13] == 7  # link id
        assert hashlib.sha256(skey + frame[:-6]).digest()[:6] == frame[-6:]
    last = _frames(frames[-1])[0]
    assert last.type_mask == 128 and last.thrust == pytest.approx(0.5, abs=1e-6)  # m g
    assert (last.body_roll_rate, last.body_pitch_rate, last.body_yaw_rate) == (0.0, 0.0, 0.0)


def core_flags(fw, name: str) -> int:
    return int(getattr(fw.lib, f"QS_FLAG_{name}"))


def _split_frames(data: bytes) -> list[bytes]:
    """MAVLink 2 frames of a byte stream (header 10, payload, CRC 2, signature 13)."""
    frames, i = [], 0
    while i < len(data):
        assert data[i] == 0xFD
        n = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        frames.append(data[i : i + n])
        i += n
    return frames


# ---- scheduler, journal, keys -----------------------------------------------------------


def test_fixed_rate_deadlines_overruns_and_skips():
    now = [0.0]
    slept: list[float] = []

    def sleep(d: float) -> None:
        slept.append(d)
        now[0] += d + 1e-5  # wake-up latency

    rate = process_io.FixedRate(1000.0, max_lag_periods=5, clock=lambda: now[0], sleep=sleep)
    starts = [rate.wait()]
    for _ in range(9):
        now[0] += 2e-4  # work of a tick
        starts.append(rate.wait())
    # absolute deadlines: the wake-up latency does not accumulate
    np.testing.assert_allclose(np.array(starts[1:]) - np.arange(1, 10) * 1e-3, 1e-5, atol=1e-12)
    assert rate.overruns == 0 and rate.skipped == 0
    now[0] += 2.5e-3  # a tick's work runs 2.5 periods: the next start is late
    rate.wait()
    assert rate.overruns == 1 and rate.skipped == 0
    now[0] += 20e-3  # a stall of 20 periods: deadlines skipped, no burst
    rate.wait()
    assert rate.skipped == 20 and rate.overruns == 2
    t = rate.wait()
    assert slept[-1] > 0.0 and t > now[0] - 1e-4  # back on a grid, sleeping again
    with pytest.raises(ValueError, match="rate_hz"):
        process_io.FixedRate(0.0)


class _FakeLoop:
    """A TickLoop that raises ``error`` at tick ``fail_at`` (None: never)."""

    def __init__(self, error: BaseException | None = None, fail_at: int | None = None):
        self.n, self.journal, self.error, self.fail_at = 0, None, error, fail_at
        self.walls: list[float] = []

    def tick(self, wall: float = 0.0) -> None:
        if self.n == self.fail_at:
            raise self.error
        self.walls.append(wall)
        self.journal.next_row()[:] = (self.n,)
        self.journal.commit()
        self.n += 1

    def stats(self) -> dict:
        return {"ticks_done": self.n}


def _run_fake(tmp_path, loop: _FakeLoop, duration: float | None = None) -> int:
    released: list[int] = []
    code = process_io.run_loop(
        loop,
        "master",
        1000.0,
        threading.Event(),
        duration=duration,
        log=tmp_path / "f.npz",
        quiet=True,
        channels=[("n", 1)],
        meta={"role": "fake"},
        ready="fake ready",
        summary=lambda rate: f"fake done: {loop.n} ticks",
        failures=((device.DeviceError, "device fault"), (OSError, "socket error")),
        release=lambda: released.append(loop.n),
    )
    assert released == [loop.n]  # released once, when the loop ended
    return code


def test_run_loop_duration_failures_and_the_log(tmp_path, capsys):
    """run_loop: ``duration`` ticks, then exit 0 (quiet: no summary); a runtime failure of a
    listed kind is exit 1 with its message on stderr and the summary; the log is closed with
    the outcome either way, also when an unlisted exception propagates."""
    loop = _FakeLoop()
    assert _run_fake(tmp_path, loop, duration=0.02) == process_io.EXIT_OK
    out, err = capsys.readouterr()
    assert (out, err, loop.n, loop.walls[0]) == ("fake ready\n", "", 20, 0.0)
    log = process_io.read_log(tmp_path / "f.npz")
    assert log.complete and log.meta["exit_code"] == 0 and log.meta["failure"] == ""
    assert log.meta["ticks_done"] == 20 and log.meta["loop"]["ticks"] == 20
    np.testing.assert_array_equal(log["n"], np.arange(20))

    for error, what in (
        (device.DeviceError("encoder"), "device fault"),
        (OSError("x"), "socket error"),
    ):
        loop = _FakeLoop(error, fail_at=3)
        assert _run_fake(tmp_path, loop) == process_io.EXIT_RUNTIME
        out, err = capsys.readouterr()
        assert err == f"quadstep teleop master: error: {what}: {error}\n"
        assert out == "fake ready\nfake done: 3 ticks\n"
        log = process_io.read_log(tmp_path / "f.npz")
        assert log.meta["exit_code"] == 1 and log.meta["failure"] == f"{what}: {error}"
        assert len(log["n"]) == 3

    with pytest.raises(ValueError, match="a bug"):  # not a runtime failure: propagates
        _run_fake(tmp_path, _FakeLoop(ValueError("a bug"), fail_at=2))
    log = process_io.read_log(tmp_path / "f.npz")
    assert log.complete and len(log["n"]) == 2
    # ... and the log does not call that a clean exit
    assert log.meta["exit_code"] == 1 and "unexpected ValueError" in log.meta["failure"]


def test_journal_roundtrip_and_recovery(tmp_path):
    chans = [("t", 1), ("v", 3)]
    j = process_io.Journal(tmp_path / "a.npz", chans, {"role": "x"}, segment_rows=7)
    for k in range(20):
        row = j.next_row()
        row[:] = (k, k, 2 * k, 3 * k)
        j.commit()
    j.set_meta(sessions=[{"index": 1}])
    rec = process_io.read_log(tmp_path / "a.npz")  # the process still running: from the journal
    assert not rec.complete and rec.meta["sessions"] == [{"index": 1}]
    np.testing.assert_array_equal(rec["t"], np.arange(20))
    np.testing.assert_array_equal(rec["v"][:, 2], 3 * np.arange(20))
    j.close(extra=5)
    log = process_io.read_log(tmp_path / "a.npz")
    assert log.complete and log.meta["extra"] == 5 and log.meta["role"] == "x"
    np.testing.assert_array_equal(log["v"], rec["v"])
    assert not process_io.journal_dir(tmp_path / "a.npz").exists()
    with pytest.raises(process_io.SetupError, match="does not exist"):
        process_io.Journal(tmp_path / "no" / "b.npz", chans, {})
    (tmp_path / "isdir.npz").mkdir()
    with pytest.raises(process_io.SetupError, match="is a directory, not a file name"):
        process_io.Journal(tmp_path / "isdir.npz", chans, {})
    with pytest.raises(FileNotFoundError):
        process_io.read_log(tmp_path / "c.npz")


def _mapped_segments(journal: process_io.Journal) -> dict[str, list[list[str]]]:
    """The journal's mapped segment files (name -> the ``VmFlags`` of each mapping), from one
    read of /proc/self/smaps."""
    out: dict[str, list[list[str]]] = {}
    where = str(journal.dir.resolve())
    name = None
    for line in Path("/proc/self/smaps").read_text().splitlines():
        fields = line.split()
        if fields and "-" in fields[0] and len(fields) >= 5:  # a mapping's header line
            path = Path(fields[-1])
            name = path.name if str(path.parent) == where and path.suffix == ".f64" else None
        elif name is not None and fields and fields[0] == "VmFlags:":
            out.setdefault(name, []).append(fields[1:])
    return out


def _until(condition, what: str, timeout_s: float = 5.0) -> None:
    """Poll ``condition`` (the journal's thread works asynchronously) until true, else fail."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"not within {timeout_s} s: {what}")
        time.sleep(0.001)


def test_journal_maps_its_segments_ahead_and_without_readahead(tmp_path):
    """Segments 0 and 1 exist (mapped) when the constructor returns, before the caller's
    fixed-rate loop; while segment k fills, the journal's thread has segment k + 1 made (the
    row that crosses the boundary only switches mappings; making one there took ~0.4 ms) and
    the full ones unmapped (two mappings and descriptors however long the run).  Every
    segment is mapped MADV_RANDOM ("rr" in /proc/self/smaps): on a default mapping the first
    write fault reads ahead a window of the sparse file, a stall of milliseconds in a tick of
    a 1 kHz loop (bench/bench_journal.py)."""
    if not Path("/proc/self/smaps").exists():
        if in_ci():
            pytest.fail("CI=true: /proc/self/smaps is needed to read the mappings' flags")
        pytest.skip("no /proc/self/smaps (not Linux): the mappings' flags cannot be read")
    fds_before = len(os.listdir("/proc/self/fd"))
    j = process_io.Journal(tmp_path / "m.npz", [("t", 1), ("v", 3)], {}, segment_rows=5)
    assert (j.dir / "seg-000000.f64").stat().st_size == 5 * 4 * 8
    fds = len(os.listdir("/proc/self/fd"))  # with segments 0 and 1

    def ahead(k: int) -> Callable[[], bool]:
        want = {f"seg-{k:06d}.f64", f"seg-{k + 1:06d}.f64"}
        return lambda: set(_mapped_segments(j)) == want and len(os.listdir("/proc/self/fd")) == fds

    assert ahead(0)()  # made by the constructor, not by the thread
    assert all("rr" in f for flags in _mapped_segments(j).values() for f in flags)
    assert process_io.read_log(tmp_path / "m.npz")["t"].shape == (0,)  # nothing committed
    for k in range(16):  # rows 5, 10, 15 switch to segments 1, 2, 3
        j.next_row()[:] = (k, 0, 0, 0)
        j.commit()
        assert len(_mapped_segments(j)) <= 3  # the current, the next and one being unmapped
        _until(ahead(k // 5), f"segments {k // 5} and {k // 5 + 1} alone mapped after row {k}")
    mapped = _mapped_segments(j)
    assert all("rr" in f for flags in mapped.values() for f in flags), mapped
    np.testing.assert_array_equal(process_io.read_log(tmp_path / "m.npz")["t"], np.arange(16))
    np.testing.assert_array_equal(j.arrays()["t"], np.arange(16))  # read back from the files
    j.close()
    np.testing.assert_array_equal(process_io.read_log(tmp_path / "m.npz")["t"], np.arange(16))
    assert len(os.listdir("/proc/self/fd")) == fds_before  # the segment made ahead closed too


def test_journal_that_cannot_be_created_is_a_setup_error_and_leaves_nothing(tmp_path, monkeypatch):
    """A failing segment file (disk full, quota, no shared mmap) at start is a SetupError
    naming the journal, before the readiness line, and no half-made journal stays behind
    (the next run would keep it as an "unfinished journal of an earlier run")."""

    def no_space(*_args, **_kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(process_io.os, "ftruncate", no_space)  # segment 0's file
    with pytest.raises(process_io.SetupError, match=r"cannot create the journal .*No space"):
        process_io.Journal(tmp_path / "s.npz", [("t", 1)], {})
    assert not process_io.journal_dir(tmp_path / "s.npz").exists()


def test_journal_segment_that_fails_is_removed_and_the_retry_works(tmp_path, monkeypatch):
    """A segment whose file cannot be sized or mapped -- made ahead by the journal's thread --
    is the error of the row that needs it; it is removed again, so that a retry (made in the
    loop's thread) reports the real cause (or succeeds), not "File exists"."""
    j = process_io.Journal(tmp_path / "r.npz", [("t", 1)], {}, segment_rows=2)

    def no_space(*_args, **_kwargs):
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr(process_io.os, "ftruncate", no_space)  # segment 1 exists already: not 2
        for k in range(4):  # row 2 switches to segment 1 and asks for segment 2
            j.next_row()[:] = (k,)
            j.commit()
        for _ in range(2):  # the thread's failure, then the retry's: the same cause
            with pytest.raises(process_io.JournalError, match="seg-000002.f64: .*No space left"):
                j.next_row()
            assert not (j.dir / "seg-000002.f64").exists()
    j.next_row()[:] = (4,)
    j.commit()
    np.testing.assert_array_equal(j.arrays()["t"], [0, 1, 2, 3, 4])
    j.close()


def test_journal_segment_failing_in_the_run_is_named_a_log_failure(tmp_path, capsys):
    """A segment that cannot be created during the run ends it with exit status 1 as a
    "log" failure (not as the OSError default, "socket error"), the rows so far kept."""
    loop = _FakeLoop()
    real = process_io.Journal._map_segment

    def fail_later(self, index):
        if index > 0:
            raise OSError(28, "No space left on device")
        return real(self, index)

    class ThreeRowSegments(process_io.Journal):
        def __init__(self, path, channels, meta):
            super().__init__(path, channels, meta, segment_rows=3)

    with pytest.MonkeyPatch.context() as mp_:
        mp_.setattr(process_io.Journal, "_map_segment", fail_later)
        mp_.setattr(process_io, "Journal", ThreeRowSegments)  # the one run_loop creates
        assert _run_fake(tmp_path, loop) == process_io.EXIT_RUNTIME
    assert "error: log: cannot create" in capsys.readouterr().err
    log = process_io.read_log(tmp_path / "f.npz")
    assert log.meta["failure"].startswith("log: ") and list(log["n"]) == [0, 1, 2]


def test_journal_close_failure_keeps_the_journal_and_no_temp_file(tmp_path, monkeypatch):
    """A failing write of the .npz (disk full, say) leaves no temporary file behind and keeps
    the journal, which read_log still reads."""
    j = process_io.Journal(tmp_path / "d.npz", [("t", 1)], {})
    row = j.next_row()
    row[:] = (7.0,)
    j.commit()

    def full(*_args, **_kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(process_io.os, "replace", full)
    with pytest.raises(OSError, match="No space left"):
        j.close()
    assert not (tmp_path / "d.npz.tmp.npz").exists() and not (tmp_path / "d.npz").exists()
    np.testing.assert_array_equal(process_io.read_log(tmp_path / "d.npz")["t"], [7.0])


def test_journal_of_a_killed_run_is_kept_when_the_log_is_reused(tmp_path, capsys):
    first = process_io.Journal(tmp_path / "r.npz", [("t", 1)], {"run": 1})
    for k in range(5):
        first.next_row()[:] = (k,)
        first.commit()
    del first  # never closed: as after a SIGKILL
    second = process_io.Journal(tmp_path / "r.npz", [("t", 1)], {"run": 2})
    assert second.kept == tmp_path / "r.npz.1.journal"
    assert "kept as" in capsys.readouterr().err
    old = process_io.read_log(tmp_path / "r.npz.1")
    assert old.meta["run"] == 1 and not old.complete
    np.testing.assert_array_equal(old["t"], np.arange(5))
    second.close()
    assert process_io.read_log(tmp_path / "r.npz").meta["run"] == 2


def test_resolve_peer_in_the_listen_family(monkeypatch):
    real = socket.getaddrinfo

    def dual_stack(host, port, family=0, type=0, *args):  # noqa: A002 - socket's name
        if host != "vehicle.example":
            return real(host, port, family, type, *args)
        v6 = (socket.AF_INET6, socket.SOCK_DGRAM, 17, "", ("2001:db8::7", port, 0, 0))
        v4 = (socket.AF_INET, socket.SOCK_DGRAM, 17, "", ("192.0.2.7", port))
        return [r for r in (v6, v4) if family in (0, r[0])]

    monkeypatch.setattr(socket, "getaddrinfo", dual_stack)
    assert process_io.resolve_peer(("0.0.0.0", 0), ("vehicle.example", 47600)) == (
        "192.0.2.7",
        47600,
    )
    assert process_io.resolve_peer(("::", 0), ("vehicle.example", 47600))[0] == "2001:db8::7"
    with pytest.raises(process_io.SetupError, match="is IPv6 but --listen 0.0.0.0:0 is IPv4"):
        process_io.resolve_peer(("0.0.0.0", 0), ("::1", 47600))
    with pytest.raises(process_io.SetupError, match="port 0 is not a destination"):
        process_io.resolve_peer(("0.0.0.0", 0), ("127.0.0.1", 0))


def make_broken(config):  # a --device factory whose driver cannot open the device
    raise OSError("no device on /dev/ttyACM0")


def test_device_that_cannot_be_opened_is_a_device_fault(tmp_path, capsys, config):
    with pytest.raises(device.DeviceError, match="ttyACM0"):
        device.open_device(f"{__name__}:make_broken", config, None, None, 1e-3)
    key = process_io.write_key(tmp_path / "k")
    log = tmp_path / "m.npz"
    broken = f"{__name__}:make_broken"
    code, err = _cli(capsys, "master", "--key", str(key), "--device", broken, "--log", str(log))
    assert code == 1 and "device fault" in err and "ttyACM0" in err
    # before the readiness line no tick ran: no log and no journal (docs/teleop.md)
    assert not log.exists() and not process_io.journal_dir(log).exists()


def test_in_process_cli_restores_the_signal_handlers(tmp_path, capsys):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    key = process_io.write_key(tmp_path / "k")
    code, _ = _cli(capsys, "master", "--key", str(key), "--peer", "127.0.0.1:0")
    assert code == 2
    code, _ = _cli(capsys, "onboard", "--key", str(key), "--peer", "127.0.0.1:0")
    assert code == 2
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_journal_survives_sigkill(tmp_path):
    code = textwrap.dedent(
        f"""
        import os, signal
        from quadstep.teleop.process_io import Journal
        j = Journal({str(tmp_path / "k.npz")!r}, [("t", 1), ("q", 3)], {{"role": "test"}},
                    segment_rows=100)
        for k in range(250):
            r = j.next_row(); r[:] = (k, k, k, k); j.commit()
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], timeout=60, capture_output=True)
    assert proc.returncode == -signal.SIGKILL
    log = process_io.read_log(tmp_path / "k.npz")
    assert not log.complete and log.meta["role"] == "test"
    np.testing.assert_array_equal(log["t"], np.arange(250))


def test_keys(tmp_path):
    path = process_io.write_key(tmp_path / "k")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and len(path.read_bytes()) == 32
    assert process_io.read_key(path) == path.read_bytes()
    with pytest.raises(process_io.SetupError, match="refusing to overwrite"):
        process_io.write_key(path)
    first = path.read_bytes()
    second = process_io.write_key(path, force=True).read_bytes()
    other = process_io.write_key(tmp_path / "k2").read_bytes()
    # fresh randomness each time: an all-zero or repeated key passed the length checks
    assert len({first, second, other}) == 3 and bytes(32) not in (first, second, other)
    hexkey = tmp_path / "h"
    hexkey.write_text(KEY.hex() + "\n")
    os.chmod(hexkey, 0o600)
    assert process_io.read_key(hexkey) == KEY
    bad = tmp_path / "b"
    bad.write_bytes(b"short")
    with pytest.raises(process_io.SetupError, match="exactly 32 raw bytes or 64 hexadecimal"):
        process_io.read_key(bad)
    with pytest.raises(process_io.SetupError, match="cannot read"):
        process_io.read_key(tmp_path / "absent")


# ---- command line --------------------------------------------------------------------------


def _cli(capsys, *argv: str) -> tuple[int, str]:
    try:
        code = quadstep_cli.main(["teleop", *argv])
    except SystemExit as exc:  # argparse
        code = int(exc.code)
    return code, capsys.readouterr().err


def test_keygen_cli(tmp_path, capsys):
    code, _ = _cli(capsys, "keygen", str(tmp_path / "k"))
    assert code == 0 and stat.S_IMODE((tmp_path / "k").stat().st_mode) == 0o600
    code, err = _cli(capsys, "keygen", str(tmp_path / "k"))
    assert code == 2 and "refusing to overwrite" in err
    (tmp_path / "d").mkdir()
    code, err = _cli(capsys, "keygen", "--force", str(tmp_path / "d"))
    assert code == 2 and "is a directory, not a key file name" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (("master",), "no key: give --key FILE or [link] key_file"),
        (("master", "--key", "{key}", "--peer", "127.0.0.1"), "must be HOST:PORT"),
        (("master", "--key", "{key}", "--peer", "127.0.0.1:0"), "port 0 is not a destination"),
        (
            ("master", "--key", "{key}", "--listen", "127.0.0.1:0", "--peer", "[::1]:47600"),
            "is IPv6 but --listen 127.0.0.1:0 is IPv4",
        ),
        (
            ("onboard", "--key", "{key}", "--listen", "127.0.0.1:0", "--peer", "[::1]:47601"),
            "is IPv6 but --listen 127.0.0.1:0 is IPv4",
        ),
        (("master", "--key", "{key}", "--command-rate-hz", "2000"), "--command-rate-hz = 2000"),
        (("master", "--key", "{key}", "--human", "nobody.json"), "not fig1, hold or a readable"),
        (("master", "--key", "{key}", "--rate-hz", "-5"), "must be finite and > 0"),
        (("master", "--key", "{key}", "--realtime-priority", "100"), "must be <= 99 (SCHED_FIFO"),
        (("onboard", "--key", "{key}", "--realtime-priority", "0"), "must be >= 1, got 0"),
        # every tick overran (a review's probe logged 999 999 overruns, exit 0)
        (("master", "--key", "{key}", "--rate-hz", "1e6"), "--rate-hz = 1e+06 Hz is above 10000"),
        (
            ("onboard", "--key", "{key}", "--rate-hz", "20000", "--plant-rate-hz", "20000"),
            "--rate-hz = 20000 Hz is above 10000 Hz, the fastest loop",
        ),
        (("onboard", "--key", "{key}", "--seed", "-1"), "--seed: must be >= 0"),
        (
            ("master", "--key", "{key}", "--rate-hz", "100"),
            "the master coupling is not passive at 100 Hz on axis x: D_device = 1.2",
        ),
        (("onboard", "--key", "{key}", "--plant", "none"), "--plant none needs --mavlink"),
        (  # no simulated plant: its rate does not constrain the control rate
            ("onboard", "--key", "{key}", "--plant", "none", "--rate-hz", "300"),
            "--plant none needs --mavlink",
        ),
        (
            ("onboard", "--key", "{key}", "--plant", "none", "--mavlink", "udpout:1.2.3.4:5"),
            "use udpin",
        ),
        (
            ("onboard", "--key", "{key}", "--feedback-rate-hz", "500"),
            "--feedback-rate-hz = 500.0 must not exceed [link] control_rate_hz",
        ),
        (("onboard", "--key", "{key}", "--plant-rate-hz", "1100"), "integer multiple"),
        (  # from the file: checked where the simulated plant runs
            ("onboard", "--key", "{key}", "--config", "{plant1100}"),
            "[link] plant_rate_hz = 1100.0 must be an integer multiple",
        ),
        (
            ("onboard", "--key", "{key}", "--mavlink-rate-hz", "20", "--mavlink", "udpout:x:1"),
            ">= 50",
        ),
        (("onboard", "--key", "{key}", "--config", "nothing.toml"), "--config: cannot read"),
        (  # gains the runtime refuses: check-gains' words, with the bound broken
            ("onboard", "--key", "{key}", "--listen", "127.0.0.1:0", "--config", "{eps9}"),
            "(6) fails: eps = 9 is not below b/m = 8",
        ),
        (  # Theorem 1 holds, but the loop sampled at the control rate in use is unstable
            ("onboard", "--key", "{key}", "--listen", "127.0.0.1:0", "--config", "{alpha420}"),
            "the horizontal error system (4)+(7) sampled at 200 Hz is unstable (spectral "
            "radius 1.121 >= 1): raise the control rate or slow the law: alpha dt = 2.1",
        ),
        (  # stable at 200 Hz; an autopilot holds each setpoint for the 50 Hz MAVLink period
            ("onboard", "--key", "{key}", "--plant", "none", "--config", "{alpha150}")
            + ("--mavlink", "udpin:127.0.0.1:0", "--mavlink-rate-hz", "50"),
            "sampled at 50 Hz is unstable",
        ),
        (("onboard", "--key", "{short}"), "exactly 32 raw bytes"),
        (
            ("onboard", "--key", "{key}", "--listen", "127.0.0.1:0", "--hover-thrust", "1.5")
            + ("--mavlink", "udpout:x:1"),
            "hover",
        ),
    ],
)
def test_cli_bad_input_exits_2_and_names_it(tmp_path, capsys, argv, message):
    key = process_io.write_key(tmp_path / "k")
    short = tmp_path / "s"
    short.write_bytes(b"1234")
    plant1100 = tmp_path / "plant1100.toml"
    plant1100.write_text(
        CONFIG.read_text().replace("plant_rate_hz = 1000.0", "plant_rate_hz = 1100.0", 1)
    )
    eps9 = tmp_path / "eps9.toml"
    text = CONFIG.read_text().replace("b = 2.0 ", "b = 4.0 ", 1)
    eps9.write_text(text.replace("eps = 2.0", "eps = 9.0", 1))
    alpha = {}  # the example with alpha alone changed
    for value in (150, 420):
        alpha[value] = tmp_path / f"alpha{value}.toml"
        alpha[value].write_text(CONFIG.read_text().replace("alpha = 6.0", f"alpha = {value}.0", 1))
    argv = tuple(
        a.format(
            key=key, short=short, plant1100=plant1100, eps9=eps9, alpha420=alpha[420],
            alpha150=alpha[150],
        )
        for a in argv
    )  # fmt: skip
    code, err = _cli(capsys, *argv)
    assert code == 2, err
    assert message in err


def test_realtime_priority_is_set_or_refused_with_the_reason(monkeypatch):
    """SCHED_FIFO at the priority asked for; a system that refuses it is a setup error that
    says why (not a silent run at normal priority)."""
    calls = []

    def refuse(pid, policy, param):
        calls.append((pid, policy, param.sched_priority))
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(process_io.os, "sched_setscheduler", refuse)
    with pytest.raises(
        process_io.SetupError,
        match=r"--realtime-priority 20: cannot set "
        r"SCHED_FIFO \(Operation not permitted; it needs root or CAP_SYS_NICE",
    ):
        process_io.apply_realtime_priority(20)
    assert calls == [(0, process_io.os.SCHED_FIFO, 20)]
    process_io.apply_realtime_priority(None)  # nothing asked: nothing called
    assert len(calls) == 1


def test_cli_address_in_use_exits_2(tmp_path, capsys):
    key = process_io.write_key(tmp_path / "k")
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    try:
        port = busy.getsockname()[1]
        code, err = _cli(capsys, "onboard", "--key", str(key), "--listen", f"127.0.0.1:{port}")
    finally:
        busy.close()
    assert code == 2 and "cannot bind" in err


def test_link_config_defaults_feed_the_cli(tmp_path):
    """[link] keys are the defaults; command-line options override them."""
    text = CONFIG.read_text().replace('master_peer = "127.0.0.1:47600"', 'master_peer = "h:1"')
    text = text.replace("# key_file", "key_file")
    conf = tmp_path / "c.toml"
    conf.write_text(text)
    process_io.write_key(tmp_path / "link.key")
    ns = argparse.Namespace(
        config=str(conf),
        key=None,
        listen=None,
        peer=("127.0.0.1", 5),
        rate_hz=None,
        command_rate_hz=50.0,
        hello_period_s=None,
        rehandshake_after_s=None,
    )
    config, link, key, haptic = process_io.resolve_settings(ns, "master")
    assert key == (tmp_path / "link.key").read_bytes() and haptic == 1000.0
    assert link.master_peer == "127.0.0.1:5" and link.command_rate_hz == 50.0
    assert link.hello_period_s == 0.5 and config.link.master_peer == "h:1"


def test_sigterm_stops_cleanly_and_writes_the_log(tmp_path):
    """A real process: readiness line, SIGTERM, exit 0, complete log."""
    key = process_io.write_key(tmp_path / "k")
    log = tmp_path / "ob.npz"
    proc = subprocess.Popen(
        [sys.executable, "-m", "quadstep.cli", "teleop", "onboard", "--key", str(key)]
        + ["--listen", "127.0.0.1:0", "--log", str(log)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("onboard ready: listening on 127.0.0.1:"), line
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "onboard done:" in out
    data = process_io.read_log(log)
    assert data.complete and data.meta["exit_code"] == 0 and len(data["t"]) >= 50
    assert np.all(data["flags"].astype(int) & 1)  # QS_FLAG_NO_COMMAND: nobody commanded
    np.testing.assert_allclose(data["x"][-1], (0.5, 0.0, -1.0), atol=0.05)  # hover at x0


def test_a_flood_of_refused_datagrams_does_not_hold_the_tick():
    """A link process reads at most RX_PER_TICK datagrams per tick: a flood (no key needed,
    each refused datagram costs microseconds) held one tick for as long as it lasted.  The
    rest stays queued and is read by the next ticks, a valid packet among it too."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        process_io.enlarge_buffers(rx)
        rx.bind(("127.0.0.1", 0))
        rx.setblocking(False)
        onboard = protocol.Onboard(bytes(32))
        ep = process_io.LinkEndpoint(rx, onboard)
        forged = bytes.fromhex("5153010100000000") + bytes(32)  # a HELLO with a wrong tag
        n_forged = 3 * process_io.RX_PER_TICK + 5
        for _ in range(n_forged):
            tx.sendto(forged, rx.getsockname())
        tx.sendto(protocol.Master(bytes(32)).hello(), rx.getsockname())
        time.sleep(0.05)  # all queued
        accepted, ticks = [], 0
        while not accepted and ticks < 10:
            before = ep.rx
            accepted = list(ep._accepted())
            assert ep.rx - before <= process_io.RX_PER_TICK
            ticks += 1
        assert ticks == 4 and ep.rejected == n_forged  # the HELLO is read at the 4th tick
        assert accepted[0][0].type == protocol.PacketType.HELLO
    finally:
        rx.close()
        tx.close()


def test_say_to_a_closed_pipe_silences_the_stream_instead_of_raising():
    """A reader gone away (``| head -1``) is EPIPE: the stream then goes to /dev/null."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    with os.fdopen(write_end, "w") as stream:
        for _ in range(2):  # the first write finds the pipe closed; later ones go nowhere
            process_io.say("a line nobody reads", stream)
        assert os.path.samefile(f"/proc/self/fd/{stream.fileno()}", os.devnull)


def test_process_whose_reader_closed_the_pipe_runs_and_logs(tmp_path):
    """``quadstep teleop master ... | true``: the readiness line finds stdout closed.  The run
    goes on to its duration, exit 0 and a complete log (it was a BrokenPipeError traceback,
    exit 1, the journal left behind)."""
    key = process_io.write_key(tmp_path / "k")
    log = tmp_path / "m.npz"
    read_end, write_end = os.pipe()
    os.close(read_end)  # nobody will read
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "quadstep.cli", "teleop", "master", "--key", str(key)]
            + ["--listen", "127.0.0.1:0", "--peer", "127.0.0.1:9", "--duration", "0.3"]
            + ["--log", str(log)],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=60,
        )
    finally:
        os.close(write_end)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    data = process_io.read_log(log)
    assert data.complete and data.meta["exit_code"] == 0 and len(data["t"]) >= 250
    assert not process_io.journal_dir(log).exists()


def test_onboard_process_flies_an_autopilot_over_signed_mavlink(tmp_path):
    """``--plant none --mavlink udpin:...``: a fake autopilot streams a hovering state; the
    process starts at its position and answers with signed SET_ATTITUDE_TARGET at 50 Hz."""
    key = process_io.write_key(tmp_path / "k")
    skey_path = process_io.write_key(tmp_path / "mav.key")
    skey = skey_path.read_bytes()
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind(("127.0.0.1", 0))
    ap.settimeout(0.01)
    enc = mavlink.mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    x_ap = (2.0, 1.0, -1.5)
    received: list[bytes] = []
    done = threading.Event()

    def autopilot() -> None:
        k = 0
        while not done.is_set():
            for msg in (
                mavlink.mavlink2.MAVLink_local_position_ned_message(k, *x_ap, 0, 0, 0),
                mavlink.mavlink2.MAVLink_attitude_quaternion_message(k, 1, 0, 0, 0, 0, 0, 0),
            ):
                ap.sendto(msg.pack(enc), ("127.0.0.1", port))
            k += 10
            try:
                received.append(ap.recv(65535))
            except TimeoutError:
                pass

    thread = threading.Thread(target=autopilot, daemon=True)
    thread.start()
    log = tmp_path / "ob.npz"
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "quadstep.cli", "teleop", "onboard", "--key", str(key)]
            + ["--listen", "127.0.0.1:0", "--plant", "none", "--mavlink", f"udpin:127.0.0.1:{port}"]
            + ["--mavlink-signing-key", str(skey_path), "--mavlink-link-id", "3"]
            + ["--mavlink-rate-hz", "50", "--hover-thrust", "0.45", "--duration", "1"]
            + ["--log", str(log)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        done.set()
        thread.join(timeout=5)
        ap.close()
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("onboard ready:")
    data = process_io.read_log(log)
    np.testing.assert_allclose(data["x"], np.broadcast_to(x_ap, data["x"].shape), atol=1e-6)
    np.testing.assert_allclose(data["p"][-1], x_ap, atol=1e-3)  # the VP starts at the vehicle
    assert not np.any(data["flags"].astype(int) & core_flags(load_core("float").firmware, "FAULT"))
    frames = [f for chunk in received for f in _split_frames(chunk)]
    assert abs(len(frames) - 50) <= 3 and data.meta["mav_sent"] == len(frames)
    for frame in frames:
        assert frame[2] & 0x01 and frame[-13] == 3
        assert hashlib.sha256(skey + frame[:-6]).digest()[:6] == frame[-6:]
        msg = _frames(frame)[0]
        assert msg.get_type() == "SET_ATTITUDE_TARGET" and msg.type_mask == 128
        assert msg.thrust == pytest.approx(0.45, abs=2e-3)  # hover: lambda = m g


def test_late_older_command_moves_neither_feedback_peer_nor_echo(core, config):
    """FEEDBACK goes to the newest accepted COMMAND's source and echoes its timestamp: an
    older COMMAND that arrives late (accepted by the replay window) changes neither."""
    pair = Pair(core, config, PUSH)
    other = process_io.bind_udp(("127.0.0.1", 0))
    try:
        pair.run(1.0)
        ob = pair.ob
        assert ob.session_index == 1
        older = pair.m.proto.command(111, 0, (0.01, 0.0, 0.0))
        newer = pair.m.proto.command(222, 0, (0.02, 0.0, 0.0))
        pair.sm.sendto(newer, pair.so.getsockname())
        pair.run(0.01, master=False)
        assert ob.peer == pair.sm.getsockname() and ob._echo_ns == 222
        newest = ob.cmd_newest
        other.sendto(older, pair.so.getsockname())  # from elsewhere, and out of order
        pair.run(0.01, master=False)
        assert ob.proto.counters[protocol.Reason.OK] > 0
        assert ob.cmd_newest == newest  # accepted by the window, but not the newest
        assert ob.peer == pair.sm.getsockname() and ob._echo_ns == 222
    finally:
        other.close()
        pair.close()


def test_simulated_plant_draws_the_simulations_gusts_for_a_seed(core, config):
    """``teleop onboard --plant sim --seed S`` flies the gusts of ``quadstep sim ... --seed S``:
    its disturbance delta(t) equals the one the simulation logged (another seed differs)."""
    scenario = sc.fig1_scenario(duration=1.0)
    run = sc.run_teleop(config, scenario, seed=3, core=core)
    rows = np.arange(0, len(run.log["t"]), 97)
    delta = np.empty(3)
    out = core.ffi.cast("double*", delta.ctypes.data)
    for seed, same in ((3, True), (4, False)):
        plant = op.SimulatedPlant(core, config, scenario.plant, X0, 1e-3, seed=seed)
        got = []
        for i in rows:
            core.lib.qs_sim_disturbance(plant.params, float(run.log["t"][i]), out)
            got.append(delta.copy())
        assert np.array_equal(np.array(got), run.log["delta"][rows]) == same, seed


def test_onboard_init_starts_from_the_autopilots_velocity_and_attitude(core, config):
    """With --plant none the first state is the autopilot's: init gets its velocity and
    attitude (not rest and level), so the start is consistent in flight too
    (docs/firmware.md "Init": the VP with the vehicle's velocity, v_e(0) = 0)."""
    moving = (0.4, -0.3, 0.1)
    tilted = op.quaternion_to_matrix((math.cos(0.1), math.sin(0.1), 0.0, 0.0))  # 0.2 rad roll

    class Autopilot:
        def state(self):
            return X0, moving, tilted

    so = process_io.bind_udp(("127.0.0.1", 0))
    try:
        loop = op.OnboardLoop(
            core.firmware, config, KEY, so, control_rate_hz=200.0, feedback_rate_hz=200.0,
            x0=X0, autopilot=Autopilot(), clock=Clock(),
        )  # fmt: skip
    finally:
        so.close()
    fw = core.firmware
    direct = fw.onboard(loop.ob_config, X0, moving, tilted).snapshot()
    got = loop.ob.snapshot()
    for field in ("lam", "qbar", "qbar_dot", "p"):
        np.testing.assert_array_equal(got[field], direct[field])
    assert got["lam"] == pytest.approx(config.m * config.g * math.cos(0.2), rel=1e-5)
    assert np.linalg.norm(got["qbar"]) > 0.01  # the velocity arrived (at rest it is 0)
