"""``quadstep teleop onboard``: the onboard side of the real link (paper Sec. 4, (11)-(18)).

A fixed-rate loop at the control rate (200 Hz by default, ``[link] control_rate_hz``;
:class:`quadstep.teleop.process_io.FixedRate`, overruns counted) around the firmware onboard runtime
(``qs_onboard_*`` of ``firmware_c``).  Tick ``n``:

1. **Link.**  The UDP socket is drained without blocking; each datagram goes through
   :meth:`quadstep.teleop.protocol.Onboard.receive`.  An accepted HELLO is answered with its
   HELLO_ACK (to the datagram's source).  An accepted COMMAND that is the newest of its
   session gives ``qs_onboard_on_command(q(k), seq, t)`` with ``t`` the onboard step clock
   at reception.  The runtime's mailbox only takes increasing sequence numbers, while a
   restarted master starts a new session at seq 1, so ``seq`` here is the process's own
   count of newest commands across sessions (the protocol's replay window has already
   refused replays and duplicates; ordering within a session is its ``newest`` flag).
2. **State.**  ``--plant sim`` (default): the simulation's UAV (1)-(2), integrated by
   ``qs_sim_plant_step`` of ``sim/csrc/qs_sim.c`` (the same C function as the closed-loop
   simulation; RK4 translation, exact attitude exponential, optional first-order rate lag,
   wind and gusts of :class:`quadstep.sim.scenarios.PlantModel`) at the plant tick
   (``--plant-rate-hz``, 1 kHz by default, an integer multiple of the control rate), its true
   state fed to the controller.  ``--plant none``: an autopilot flies and the state is the
   newest LOCAL_POSITION_NED (position, velocity, NED) and ATTITUDE_QUATERNION (body FRD to
   NED) it streams on the ``--mavlink`` connection; a state older than
   ``--state-timeout-s`` is fed as non-finite, so the runtime outputs its safe command
   (``lambda = m g``, ``w = 0``, ``QS_FLAG_FAULT_INPUT``) until fresh state arrives.
3. **Control.**  ``qs_onboard_step(x, x_dot, R, dt)``: link-timeout ramp, VP (11) with the
   filter (12) and the obstacle potential, backstepping control (8)-(10), haptic feedback
   (18).  After ``command_timeout`` (0.5 s) without an accepted command q(k) ramps to zero
   over ``command_ramp`` (1 s) and ``QS_FLAG_LINK_TIMEOUT`` is raised; the VP then comes to
   rest (``p_dot = eta qbar -> 0``, the filter's double pole at ``-b'``) and the UAV hovers
   there.  The flag clears as soon as a fresh command arrives.
4. **Feedback.**  A FEEDBACK with ``y`` (18) and the step's ``QS_FLAG_*`` word (faults, lambda
   floor, saturations, link timeout) when one is due (``--feedback-rate-hz``, default every
   step) and a session exists, to ``--peer`` if given, else to the source of the newest
   accepted COMMAND (a replayed HELLO cannot redirect it).
5. **MAVLink** (``--mavlink CONN``): SET_ATTITUDE_TARGET (type_mask 128, body rates ``w``,
   thrust ``lambda`` normalised by the hover-thrust model :class:`ThrustModel`) through
   :class:`quadstep.teleop.mavlink.MavlinkOutput` at ``--mavlink-rate-hz`` (>= 50 Hz),
   MAVLink 2 signed with ``--mavlink-signing-key``.
6. **Plant** (``--plant sim``): ``lambda, w`` held over the control period's plant ticks.
7. One log row.

The log (``--log FILE.npz``, crash-safe, :class:`quadstep.teleop.process_io.Journal`) has the
channels ``t`` (step clock [s]), ``wall``, ``x``, ``xdot``, ``R`` (row-major 3x3, the state
fed to the step), ``x_sub`` (the plant's position after each plant tick of the period,
``3 * plant_div`` columns), ``p``, ``pdot``, ``lam``, ``w``, ``y``, ``v_e``, ``phi``,
``flags``, ``status``, ``q_used``, ``qbar``, ``cmd_age`` (age of the newest command at the
step [s], as the link-timeout ramp sees it), ``session`` (index, 0 before
the first), and the cumulative counts ``rx``, ``rejected``, ``hello_acks``,
``cmd_newest``, ``cmd_accepted``, ``cmd_ignored`` (firmware mailbox), ``fb_sent``,
``mav_sent``, plus ``thrust_norm`` (the last MAVLink thrust, NaN without MAVLink).  ``meta``
has the per-reason counters of the protocol, the list of session changes and
``limited_steps`` (steps whose command the firmware scaled to ``[teleop] q_max``,
``QS_FLAG_COMMAND_LIMITED``; also in the summary line).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import socket
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from quadstep.codegen import firmware_bindings as fb

from quadstep.config import Config, parse_address

from . import protocol
from .process_io import (
    EXIT_OK,
    Journal,
    LinkEndpoint,
    SetupError,
    apply_realtime_priority,
    bind_udp,
    format_address,
    install_stop_handlers,
    load_firmware,
    read_key,
    resolve_peer,
    resolve_settings,
    run_loop,
    say,
)

if TYPE_CHECKING:
    from .mavlink import MavlinkOutput

__all__ = [
    "AutopilotState",
    "OnboardLoop",
    "SimulatedPlant",
    "channels",
    "main",
    "quaternion_to_matrix",
]

_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def channels(plant_div: int) -> tuple[tuple[str, int], ...]:
    """Log channels of the onboard process for ``plant_div`` plant ticks per step."""
    return (
        ("t", 1),
        ("wall", 1),
        ("x", 3),
        ("xdot", 3),
        ("R", 9),
        ("x_sub", 3 * plant_div),
        ("p", 3),
        ("pdot", 3),
        ("lam", 1),
        ("w", 3),
        ("y", 3),
        ("v_e", 3),
        ("phi", 1),
        ("flags", 1),
        ("status", 1),
        ("q_used", 3),
        ("qbar", 3),
        ("cmd_age", 1),
        ("session", 1),
        ("rx", 1),
        ("rejected", 1),
        ("hello_acks", 1),
        ("cmd_newest", 1),
        ("cmd_accepted", 1),
        ("cmd_ignored", 1),
        ("fb_sent", 1),
        ("mav_sent", 1),
        ("thrust_norm", 1),
    )


# --------------------------------------------------------------------------------------
# state sources
# --------------------------------------------------------------------------------------


class SimulatedPlant:
    """The simulation's UAV (1)-(2), advanced with ``qs_sim_plant_step``.

    Parameters
    ----------
    core : quadstep.sim.core.SimCore
        The loaded simulation core.
    config : quadstep.config.Config
        Mass and gravity.
    model : quadstep.sim.scenarios.PlantModel
        Rate lag, wind and gusts (drawn from ``seed`` with
        :func:`quadstep.sim.scenarios.gust_rng`: the gusts of a simulation run with the same
        seed).
    x0 : sequence of 3 float
        Initial position [m] (NED; at rest, level).
    tick_s : float
        Plant tick [s].
    seed : int
        Gust phases and frequencies.
    """

    def __init__(
        self,
        core: Any,
        config: Config,
        model: Any,
        x0: Sequence[float],
        tick_s: float,
        seed: int = 0,
    ) -> None:
        self.core, self.model, self.h = core, model, float(tick_s)
        from quadstep.sim.scenarios import gust_rng

        omega, amp, phase = model.gusts(gust_rng(seed))  # the simulation's gusts for seed
        wind = tuple(float(v) for v in np.broadcast_to(np.asarray(model.wind, float), (3,)))
        self.params = core.plant_params(config.m, config.g, model.rate_tau, wind, omega, amp, phase)
        ffi = core.ffi
        self.s = ffi.new("qs_sim_plant_t*")
        for i in range(3):
            self.s.x[i], self.s.v[i], self.s.w_act[i] = float(x0[i]), 0.0, 0.0
        for i in range(9):
            self.s.R[i] = _IDENTITY[i]
        self._w = ffi.new("double[3]")
        self._step = core.lib.qs_sim_plant_step
        self.k = 0

    def advance(self, lam: float, w: Sequence[float], ticks: int, x_out: list[float]) -> None:
        """Hold ``lam`` [N] and ``w`` [rad/s] over ``ticks`` plant ticks.

        Parameters
        ----------
        lam, w : float, sequence of 3 float
            The onboard output.
        ticks : int
            Plant ticks.
        x_out : list of float
            Receives the position after each tick (``3 * ticks`` numbers).
        """
        s, p, wb, h = self.s, self.params, self._w, self.h
        wb[0], wb[1], wb[2] = w[0], w[1], w[2]
        for j in range(ticks):
            self._step(s, p, lam, wb, self.k * h, h)
            self.k += 1
            x_out[3 * j], x_out[3 * j + 1], x_out[3 * j + 2] = s.x[0], s.x[1], s.x[2]

    def state(self) -> tuple[Sequence[float], Sequence[float], Sequence[float]]:
        """``(x, v, R)`` with ``R`` column-major (cffi arrays, live)."""
        return self.s.x, self.s.v, self.s.R


def quaternion_to_matrix(q: Sequence[float]) -> tuple[float, ...]:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``, column-major (9 numbers).

    MAVLink's ATTITUDE_QUATERNION ``(q1, q2, q3, q4) = (w, x, y, z)`` rotates body FRD into
    local NED, the ``R`` of (2) (body NED to inertial NED).  The quaternion is normalised
    first.

    Parameters
    ----------
    q : sequence of 4 float
        ``(w, x, y, z)``.

    Returns
    -------
    tuple of 9 float
        ``R`` column-major (all NaN for a zero or non-finite quaternion).
    """
    w, x, y, z = (float(v) for v in q)
    n = math.hypot(w, x, y, z)  # scaled: no overflow at 1e200, no underflow at 1e-200
    if not (math.isfinite(n) and n > 0.0):
        return (math.nan,) * 9
    w, x, y, z = w / n, x / n, y / n, z / n
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    return (r00, r10, r20, r01, r11, r21, r02, r12, r22)


class AutopilotState:
    """The vehicle state streamed by the autopilot on a pymavlink connection.

    The newest LOCAL_POSITION_NED (``x, y, z, vx, vy, vz``: position and velocity in the
    local NED frame) and ATTITUDE_QUATERNION (``q1..q4``: body FRD to NED) received.  The
    autopilot must be configured to stream both (PX4: ``mavlink stream -d <dev> -s
    LOCAL_POSITION_NED -r 50`` and the same for ATTITUDE_QUATERNION, or the onboard link's
    default set; ArduPilot: ``SRn_POSITION`` and a message interval for
    ATTITUDE_QUATERNION, which no ``SRn_*`` group contains), at no less than the rate the
    state must be fresh at.  Only messages from the autopilot (``system``, ``component``:
    the ``--mavlink-target-*`` the setpoints go to) are taken, so that another vehicle or a
    ground station on a shared link cannot feed its state to the controller; the others are
    counted in ``foreign``.  Incoming frames are not required to be signed (the autopilot
    link is the vehicle's own serial or local UDP link).

    Parameters
    ----------
    conn : pymavlink connection
        ``mavutil.mavlink_connection(...)`` (the same one the commands go out on).
    timeout_s : float
        A state older than this (or missing) is stale.
    clock : callable, optional
        Monotonic time [s].
    system, component : int
        MAVLink system and component id of the autopilot (default 1, 1).
    """

    TYPES = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION")

    def __init__(
        self,
        conn: Any,
        timeout_s: float,
        clock: Callable[[], float] = time.monotonic,
        *,
        system: int = 1,
        component: int = 1,
    ) -> None:
        self.conn, self.timeout, self._clock = conn, float(timeout_s), clock
        self.source = (int(system), int(component))
        self.foreign = 0  # state messages from another system or component, not taken
        self.x = (math.nan,) * 3
        self.v = (math.nan,) * 3
        self.R = (math.nan,) * 9
        self.t_pos: float | None = None
        self.t_att: float | None = None
        self.received = {t: 0 for t in self.TYPES}

    def poll(self) -> None:
        """Drain the connection (non-blocking), keeping the newest state."""
        while True:
            msg = self.conn.recv_match(type=list(self.TYPES), blocking=False)
            if msg is None:
                return
            if (msg.get_srcSystem(), msg.get_srcComponent()) != self.source:
                self.foreign += 1
                continue
            now = self._clock()
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                self.x = (float(msg.x), float(msg.y), float(msg.z))
                self.v = (float(msg.vx), float(msg.vy), float(msg.vz))
                self.t_pos = now
            else:
                self.R = quaternion_to_matrix((msg.q1, msg.q2, msg.q3, msg.q4))
                self.t_att = now
            self.received[kind] += 1

    def fresh(self) -> bool:
        """Both parts received within ``timeout_s``."""
        now = self._clock()
        return (
            self.t_pos is not None
            and self.t_att is not None
            and now - self.t_pos <= self.timeout
            and now - self.t_att <= self.timeout
        )

    def state(self) -> tuple[Sequence[float], Sequence[float], Sequence[float]]:
        """``(x, v, R)`` (R column-major), all NaN when stale."""
        if not self.fresh():
            nan3 = (math.nan,) * 3
            return nan3, nan3, (math.nan,) * 9
        return self.x, self.v, self.R


# --------------------------------------------------------------------------------------
# the loop
# --------------------------------------------------------------------------------------


class OnboardLoop(LinkEndpoint):
    """The onboard side, one control step per :meth:`tick` (the caller owns the timing).

    Parameters
    ----------
    fw : quadstep.codegen.firmware_bindings.FirmwareLibrary
        The firmware runtime (``qs_onboard_*``).
    config : quadstep.config.Config
        Gains, teleoperation parameters, obstacles.
    key : bytes
        Pre-shared key.
    sock : socket.socket
        Bound, non-blocking UDP socket.
    control_rate_hz : float
        Step rate [Hz].
    feedback_rate_hz : float
        FEEDBACK rate [Hz], at most ``control_rate_hz``.
    x0 : sequence of 3 float
        Initial position [m] for ``qs_onboard_init`` (``p(0) = x0``); its velocity and
        attitude are the plant's or the autopilot's (rest and level without either).
    plant : SimulatedPlant, optional
        The simulated UAV (with ``plant_div`` ticks per step).
    plant_div : int
        Plant ticks per control step.
    autopilot : AutopilotState, optional
        State source when no plant is simulated.
    mavlink : quadstep.teleop.mavlink.MavlinkOutput, optional
        SET_ATTITUDE_TARGET output.
    peer : tuple, optional
        Fixed FEEDBACK destination (socket address).
    command_timeout_s, command_ramp_s : float
        The runtime's link supervision.
    journal : Journal, optional
        Log.
    clock : callable, optional
        Monotonic time [s] (MAVLink scheduling).

    Raises
    ------
    quadstep.codegen.firmware_bindings.FirmwareError
        If ``qs_onboard_init`` refuses the configuration.
    """

    def __init__(
        self,
        fw: fb.FirmwareLibrary,
        config: Config,
        key: bytes,
        sock: socket.socket,
        *,
        control_rate_hz: float,
        feedback_rate_hz: float,
        x0: Sequence[float],
        plant: SimulatedPlant | None = None,
        plant_div: int = 1,
        autopilot: AutopilotState | None = None,
        mavlink: MavlinkOutput | None = None,
        peer: tuple[Any, ...] | None = None,
        command_timeout_s: float = 0.5,
        command_ramp_s: float = 1.0,
        journal: Journal | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if (plant is None) == (autopilot is None):
            raise ValueError("exactly one state source: a simulated plant or an autopilot")
        if not feedback_rate_hz <= control_rate_hz:
            raise ValueError(
                f"feedback_rate_hz = {feedback_rate_hz} must not exceed "
                f"control_rate_hz = {control_rate_hz}"
            )
        super().__init__(sock, protocol.Onboard(key), journal)
        self.proto: protocol.Onboard
        self.fw, self.config = fw, config
        self.plant, self.plant_div, self.autopilot = plant, int(plant_div), autopilot
        self.mavlink, self.fixed_peer = mavlink, peer
        self.dt = 1.0 / control_rate_hz
        self.fb_every = control_rate_hz / feedback_rate_hz
        self._clock = clock
        self.ob_config = fb.OnboardConfig.from_config(
            config, command_timeout=command_timeout_s, command_ramp=command_ramp_s
        )
        # init starts consistently from the vehicle's velocity and attitude (docs/firmware.md
        # "Init": v_e(0) = 0): the plant's or the autopilot's, at rest and level without one
        source = plant if plant is not None else autopilot
        v0: Sequence[float] = (0.0, 0.0, 0.0)
        R0: Sequence[float] | np.ndarray = np.eye(3)
        if source is not None:
            _x, v, R = source.state()
            v0, R0 = [float(v[i]) for i in range(3)], [float(R[i]) for i in range(9)]
        self.ob = fw.onboard(self.ob_config, x0, v0, R0)
        # a fixed-rate loop, as firmware_c/examples/minimal_loop.c: no step evaluates the
        # filter's exponential (docs/firmware.md item 5; results are the same bits)
        self.ob.set_period(self.dt)
        ffi, lib = fw.ffi, fw.lib
        self._step = lib.qs_onboard_step
        self._state = self.ob.state
        self._x, self._v = ffi.new("qs_real[3]"), ffi.new("qs_real[3]")
        self._R = ffi.new("qs_real[9]")
        self._out = ffi.new("qs_onboard_output_t*")
        self._ok = lib.QS_OK
        self._x_sub = [math.nan] * (3 * self.plant_div)
        self.n = 0
        self.hello_acks = self.cmd_newest = 0
        self.fb_sent = 0
        self.limited_steps = 0  # steps whose command was scaled to q_max (COMMAND_LIMITED)
        self._limited_bit = int(fw.lib.QS_FLAG_COMMAND_LIMITED)
        self.mav_sent = 0
        self.mav_errors = 0
        self.thrust_norm = math.nan
        self.fw_seq = 0
        self._session: int | None = None
        self._peer: tuple[Any, ...] | None = None
        self._echo_ns = 0
        self._next_fb = 0.0
        self._t_start = clock()

    @property
    def peer(self) -> tuple[Any, ...] | None:
        """Where FEEDBACK goes (``--peer``, else the newest accepted COMMAND's source)."""
        return self.fixed_peer if self.fixed_peer is not None else self._peer

    def tick(self, wall: float = 0.0) -> None:
        """One control step (steps 1-7 of the module docstring).

        Parameters
        ----------
        wall : float
            Start time of the tick [s] (logged).
        """
        s, out = self._state, self._out
        t = float(s.time) + float(s.time_lo)
        self._drain(float(s.time))
        # 2. state
        if self.plant is not None:
            x, v, R = self.plant.state()
        else:
            assert self.autopilot is not None
            self.autopilot.poll()
            x, v, R = self.autopilot.state()
        xr, vr, Rr = self._x, self._v, self._R
        for i in range(3):
            xr[i], vr[i] = x[i], v[i]
        for i in range(9):
            Rr[i] = R[i]
        x_log = (x[0], x[1], x[2], v[0], v[1], v[2])
        R_log = (R[0], R[3], R[6], R[1], R[4], R[7], R[2], R[5], R[8])  # row-major
        # 3. control (the command's age as this step sees it, docs/firmware.md item 1)
        mb = s.mailbox
        age = (float(s.time) - float(mb.t)) + float(s.time_lo) if mb.has_command else math.nan
        qbar = (float(s.qbar[0]), float(s.qbar[1]), float(s.qbar[2]))  # at t_n, as p, pdot
        status = int(self._step(s, xr, vr, Rr, self.dt, out))
        lam = float(out.lam)
        w = (float(out.w[0]), float(out.w[1]), float(out.w[2]))
        y = (float(out.y[0]), float(out.y[1]), float(out.y[2]))
        flags = int(out.flags)
        self.limited_steps += bool(flags & self._limited_bit)
        # 4. feedback
        if self.proto.session is not None and self.n >= self._next_fb:
            self._next_fb += self.fb_every
            if self._next_fb <= self.n:  # no session for a while: no burst, re-base
                self._next_fb = self.n + self.fb_every
            peer = self.peer
            if peer is not None:
                data = self.proto.feedback(
                    time.monotonic_ns(), self._echo_ns, flags & protocol.STATUS_MASK, y
                )
                self._send(data, peer)
                self.fb_sent += 1
        # 5. MAVLink
        if self.mavlink is not None:
            try:
                sent = self.mavlink.offer(lam, w, self._clock())
            except (OSError, ValueError):
                self.mav_errors += 1
            else:
                if sent is not None:
                    self.mav_sent += 1
                    self.thrust_norm = sent.thrust.value
        # 6. plant
        if self.plant is not None:
            self.plant.advance(lam, w, self.plant_div, self._x_sub)
        # 7. log
        if self.journal is not None:
            row = self.journal.next_row()
            row[:] = (
                t,
                wall,
                *x_log,
                *R_log,
                *self._x_sub,
                out.p[0],
                out.p[1],
                out.p[2],
                out.pdot[0],
                out.pdot[1],
                out.pdot[2],
                lam,
                *w,
                *y,
                out.v_e[0],
                out.v_e[1],
                out.v_e[2],
                out.phi,
                flags,
                status,
                s.q_used[0],
                s.q_used[1],
                s.q_used[2],
                *qbar,
                age,
                self.session_index,
                self.rx,
                self.rejected,
                self.hello_acks,
                self.cmd_newest,
                mb.accepted,
                mb.ignored,
                self.fb_sent,
                self.mav_sent,
                self.thrust_norm,
            )
            self.journal.commit()
        self.n += 1

    def _drain(self, t_rx: float) -> None:
        proto = self.proto
        for pkt, reply, addr in self._accepted():
            if pkt.type == protocol.PacketType.HELLO:
                self._send(reply, addr)
                self.hello_acks += 1
                continue
            if proto.session != self._session:
                self._session = proto.session
                assert proto.session is not None
                self._session_started(
                    proto.session,
                    wall=self._clock() - self._t_start,
                    t=t_rx,
                    step=self.n,
                )
            if pkt.newest:  # a late, reordered older COMMAND moves neither peer nor echo
                self._peer = addr
                self._echo_ns = pkt.t_send_ns
                self.fw_seq += 1
                self.cmd_newest += 1
                self.ob.on_command(pkt.v, self.fw_seq, t_rx)

    def stats(self) -> dict[str, Any]:
        """Counters of the run (the log's ``meta``)."""
        mb = self._state.mailbox
        out = {
            "steps": self.n,
            "rx": self.rx,
            "rejected": self.rejected,
            "hello_acks": self.hello_acks,
            "cmd_newest": self.cmd_newest,
            "cmd_accepted": int(mb.accepted),
            "cmd_ignored": int(mb.ignored),
            "fb_sent": self.fb_sent,
            "limited_steps": self.limited_steps,
            "send_errors": self.send_errors,
            "mav_sent": self.mav_sent,
            "mav_errors": self.mav_errors,
            "reasons": {r.name.lower(): n for r, n in self.proto.counters.items()},
            "sessions": self.sessions,
            "onboard_steps_ok": int(self._state.steps),
            "onboard_faults": int(self._state.faults),
        }
        if self.mavlink is not None:
            out["mav_thrust_clamped"] = int(self.mavlink.thrust_clamped_count)
        if self.autopilot is not None:
            out["autopilot_received"] = dict(self.autopilot.received)
            out["autopilot_foreign"] = int(self.autopilot.foreign)
        return out


# --------------------------------------------------------------------------------------
# the process
# --------------------------------------------------------------------------------------


def _plant_model(args: argparse.Namespace) -> Any:
    from quadstep.sim import scenarios as sc

    model = sc.fig1_scenario().plant
    changes: dict[str, Any] = {}
    if args.wind is not None:
        changes["wind"] = args.wind
    if args.gust_sigma is not None:
        if any(v < 0.0 for v in args.gust_sigma):
            raise SetupError(f"--gust-sigma must be >= 0 per axis, got {args.gust_sigma}")
        changes["gust_sigma"] = args.gust_sigma
    if args.rate_tau is not None:
        changes["rate_tau"] = args.rate_tau
    return dataclasses.replace(model, **changes)


def _mavlink_output(
    args: argparse.Namespace, config: Config, rate_hz: float
) -> tuple[Any, MavlinkOutput]:
    from pymavlink import mavutil

    from . import mavlink

    try:
        thrust = mavlink.ThrustModel(
            mass=config.m, hover_thrust=args.hover_thrust, g=config.g, model=args.thrust_model
        )
    except ValueError as exc:
        raise SetupError(f"--hover-thrust/--thrust-model: {exc}") from None
    signing = None
    if args.mavlink_signing_key is not None:
        key = read_key(args.mavlink_signing_key, "--mavlink-signing-key")
        try:
            signing = mavlink.SigningConfig(key, link_id=args.mavlink_link_id)
        except ValueError as exc:
            raise SetupError(f"--mavlink-link-id: {exc}") from None
    try:
        conn = mavutil.mavlink_connection(args.mavlink, source_system=1, source_component=191)
    except Exception as exc:  # pymavlink raises a variety of types for a bad string
        raise SetupError(f"--mavlink {args.mavlink!r}: cannot open: {exc}") from None
    try:
        out = mavlink.MavlinkOutput(
            conn,
            thrust,
            rate_hz=rate_hz,
            target_system=args.mavlink_target_system,
            target_component=args.mavlink_target_component,
            signing=signing,
        )
    except ValueError as exc:
        conn.close()
        raise SetupError(f"--mavlink: {exc}") from None
    return conn, out


def _check_sampled_tracking(config: Config, rate_hz: float) -> None:
    """Refuse gains whose error system (4)+(7), held for a control step as the runtime runs
    it, is unstable at ``rate_hz`` (:func:`quadstep.symbolic.tracking_lyapunov.
    sampled_tracking`; ``--rate-hz`` may differ from the file's ``control_rate_hz``, which
    ``quadstep check-gains`` checks).  Gains the runtime's init refuses are left to it.

    Raises
    ------
    SetupError
        Naming the axis, its spectral radius and the rate.
    """
    from ..symbolic.tracking_lyapunov import sampled_tracking, sampled_tracking_failure

    try:
        sampled = sampled_tracking(
            config.m, config.b, config.k, config.gamma, config.alpha, config.eps, rate_hz
        )
    except ValueError:  # a gain init refuses (with check-gains' words)
        return
    except ArithmeticError as exc:  # not shown stable: refused, as check-gains fails it
        raise SetupError(f"the error system sampled at {rate_hz:g} Hz: {exc}") from None
    for axis, radius in sampled.axes:
        if not radius < 1.0:
            raise SetupError(
                sampled_tracking_failure(axis, radius, rate_hz, config.alpha, config.k, config.m)
            )


def main(args: argparse.Namespace, stop: threading.Event | None = None) -> int:
    """Run ``quadstep teleop onboard`` with parsed options (:mod:`quadstep.teleop.cli`).

    Parameters
    ----------
    args : argparse.Namespace
        Options of the ``onboard`` subcommand.
    stop : threading.Event, optional
        Stop request (default: one set by SIGTERM/SIGINT).

    Returns
    -------
    int
        0 finished or stopped, 1 runtime failure.

    Raises
    ------
    SetupError
        Bad input (exit status 2 in the CLI), including gains whose error system (4)+(7) is
        unstable when sampled at the rate the law is held at (the control rate, or the
        MAVLink setpoint rate when an autopilot flies), as the master refuses a coupling that
        is not passive at its rate.
    """
    stop = stop if stop is not None else install_stop_handlers()
    config, link, key, _ = resolve_settings(args, "onboard")
    # the rate the law is held at: the autopilot holds each MAVLink setpoint until the next
    hold_rate = link.control_rate_hz
    if args.plant == "none" and args.mavlink is not None:
        hold_rate = min(hold_rate, link.mavlink_rate_hz)
    _check_sampled_tracking(config, hold_rate)
    listen = parse_address(link.onboard_listen)
    peer = None if args.peer is None else resolve_peer(listen, args.peer)
    plant_div = int(round(link.plant_rate_hz / link.control_rate_hz))
    if args.plant == "none":
        if args.mavlink is None:
            raise SetupError(
                "--plant none needs --mavlink CONN: the state then comes from the autopilot"
            )
        if args.mavlink.startswith("udpout:"):
            raise SetupError(
                "--plant none with a udpout: connection cannot work: the autopilot's state must "
                "arrive before anything is sent; use udpin:HOST:PORT (where the autopilot "
                "streams, e.g. udpin:0.0.0.0:14540 for PX4 SITL), tcp: or a serial device"
            )
    core, fw = load_firmware(args.precision, simulated=args.plant == "sim")
    sock = bind_udp(listen)
    conn = mav = None
    try:
        if args.mavlink is not None:
            conn, mav = _mavlink_output(args, config, link.mavlink_rate_hz)
        plant = autopilot = None
        x0: Sequence[float] = args.x0
        if args.plant == "sim":
            plant = SimulatedPlant(
                core, config, _plant_model(args), x0, 1.0 / link.plant_rate_hz, seed=args.seed
            )
        else:
            autopilot = AutopilotState(
                conn,
                args.state_timeout_s,
                system=args.mavlink_target_system,
                component=args.mavlink_target_component,
            )
            state = _wait_for_state(autopilot, stop)
            if state is None:  # stopped (SIGTERM / SIGINT) while waiting: a clean exit
                say("onboard stopped before the autopilot's state arrived")
                return EXIT_OK
            x0 = state
            plant_div = 1
        try:
            loop = OnboardLoop(
                fw,
                config,
                key,
                sock,
                control_rate_hz=link.control_rate_hz,
                feedback_rate_hz=link.feedback_rate_hz,
                x0=x0,
                plant=plant,
                plant_div=plant_div,
                autopilot=autopilot,
                mavlink=mav,
                peer=peer,
                command_timeout_s=link.command_timeout_s,
                command_ramp_s=link.command_ramp_s,
            )
        except fb.FirmwareError as exc:
            from quadstep.check import gain_failure_detail

            detail = gain_failure_detail(config, "; ")  # check-gains' words for why
            raise SetupError(
                f"the onboard runtime refuses the configuration: {exc}{detail}"
            ) from None
        meta = {
            "role": "onboard",
            "config": config.source,
            "precision": fw.precision,
            "control_rate_hz": link.control_rate_hz,
            "plant_rate_hz": link.plant_rate_hz if plant is not None else None,
            "plant_div": plant_div,
            "feedback_rate_hz": link.feedback_rate_hz,
            "command_timeout_s": link.command_timeout_s,
            "command_ramp_s": link.command_ramp_s,
            "plant": args.plant,
            "plant_model": None if plant is None else dataclasses.asdict(plant.model),
            "seed": args.seed,
            "x0": tuple(x0),
            "eta": config.eta,
            "m": config.m,
            "g": config.g,
            "obstacles": [dataclasses.asdict(o) for o in config.obstacles],
            "mavlink": args.mavlink,
            "mavlink_rate_hz": link.mavlink_rate_hz if mav is not None else None,
            "mavlink_signed": args.mavlink_signing_key is not None,
            "realtime_priority": getattr(args, "realtime_priority", None),
        }
        rate_hz = link.control_rate_hz
        peer_text = "newest COMMAND's source" if peer is None else format_address(peer)
        # the loop alone, not the set-up (a compiler it may start)
        apply_realtime_priority(getattr(args, "realtime_priority", None))
        return run_loop(
            loop,
            "onboard",
            rate_hz,
            stop,
            duration=args.duration,
            log=args.log,
            quiet=args.quiet,
            channels=channels(plant_div),
            meta=meta,
            ready=(
                f"onboard ready: listening on {format_address(sock.getsockname())}, feedback "
                f"to {peer_text}, control {rate_hz:g} Hz, timeout "
                f"{loop.ob_config.command_timeout:g} s + ramp {loop.ob_config.command_ramp:g} s"
            ),
            summary=lambda rate: (
                f"onboard done: {loop.n} steps, overruns {rate.overruns}, skipped "
                f"{rate.skipped}, sessions {loop.session_index}, commands {loop.cmd_newest}, "
                f"feedback {loop.fb_sent}, rejected {loop.rejected}, faults "
                f"{int(loop.ob.state.faults)}, steps with the command limited to q_max "
                f"{loop.limited_steps}"
            ),
        )
    finally:
        sock.close()
        if conn is not None:
            conn.close()


def _wait_for_state(
    autopilot: AutopilotState, stop: threading.Event, limit_s: float = 10.0
) -> Any | None:
    """The autopilot's first position (None if ``stop`` was set while waiting)."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if stop.is_set():
            return None
        autopilot.poll()
        if autopilot.fresh():
            return autopilot.x
        time.sleep(0.01)
    raise SetupError(
        f"--plant none: no LOCAL_POSITION_NED and ATTITUDE_QUATERNION from the autopilot "
        f"within {limit_s:g} s (is it streaming them to this connection?)"
    )
