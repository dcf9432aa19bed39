"""``quadstep teleop master``: the haptic loop of the real link (paper Sec. 4, (19) and PSPM).

A fixed-rate loop (1 kHz by default, ``[master] rate_hz``; absolute deadlines on
CLOCK_MONOTONIC, :class:`quadstep.teleop.process_io.FixedRate`, overruns counted) whose tick ``n``
is, in this order (the order of steps 4-5 of the simulation core ``sim/csrc/qs_sim.c``):

1. ``q, q_dot = device.read()`` (:class:`quadstep.teleop.device.HapticDevice`);
2. ``tau = qs_master_step(q, q_dot, dt)``: the PD coupling (19) ``tau = -B q_dot - K1 q -
   K (q - ybar(k))`` of the firmware master runtime with the current PSPM set-position;
   ``dt`` is the time since the previous sample on the device's clock
   (:attr:`~quadstep.teleop.device.DeviceSample.t`: the simulated device's own time), or,
   for a device without timestamps, the measured time since the previous tick started (the
   period at the first tick): the master clock -- and the interval ``T`` of ``D_min`` -- is
   the time the device moved in, also after overruns and skipped deadlines (stepped by the
   nominal period it would fall behind a real device, and ``D_min = B (Delta q)^2 / T``
   would over-credit the reservoir; stepped by wall time it would run ahead of the
   simulated device after a stall, and under-credit it);
3. ``device.command(tau)``;
4. the UDP socket is drained without blocking: each datagram goes through
   :meth:`quadstep.teleop.protocol.Master.receive`; an accepted HELLO_ACK starts the session;
   an accepted FEEDBACK that is the newest of its session (a reordered older one is only
   counted) gives ``qs_master_on_feedback(y(k), t_k)`` with ``t_k`` the master clock at
   reception: PSPM closes the interval and modulates ``ybar(k)`` so that the reservoir
   ``E(k) = E(k-1) + D_min(k-1) - Delta P(k) >= 0`` (Theorem 2.1); ``ybar`` takes effect
   from tick ``n + 1``;
5. a COMMAND with ``q(t_n)`` when one is due (``--command-rate-hz``, default 100 Hz, on the
   grid of haptic ticks) and a session exists;
6. the HELLO timer: with no session, or after ``--rehandshake-after-s`` (default 1 s)
   without an accepted FEEDBACK, a HELLO with a fresh nonce is sent, and resent every
   ``--hello-period-s`` (default 0.5 s) until a HELLO_ACK arrives (docs/protocol.md).  The
   period must exceed the round-trip time: each resend replaces the outstanding nonce, so a
   HELLO_ACK answering an earlier HELLO is refused as ``unsolicited``;
7. one log row.

The log (``--log FILE.npz``, :class:`quadstep.teleop.process_io.Journal`) survives SIGKILL (the
rows are in a memory-mapped journal) and is finalised at exit, also on SIGTERM/SIGINT.
Channels: ``t`` (master clock [s]), ``wall`` (tick start [s], monotonic, from the loop
start), ``q``, ``qdot``, ``tau`` (applied), ``tau_cmd`` ((19) before the device's
saturation), ``f_h`` (human force, NaN if the device does not report it), ``ybar`` and ``E``
(as used by this tick's ``tau``), ``y`` and ``onboard_status`` (newest accepted FEEDBACK),
``session`` (index of the current session, 0 before the first), ``cmd_sent``,
``hello_sent``, ``rx``, ``fb_applied``, ``rejected`` (cumulative counts), ``rtt_ms``,
``m_status`` (``qs_master_step`` status), ``pspm_projected`` and ``work_device`` (the
simulated device's own ``int f_h' q_dot dt``).
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from quadstep.codegen import firmware_bindings as fb

from quadstep.config import Config, parse_address

from . import protocol
from .device import DeviceError, HapticDevice, SimulatedDevice, load_human, open_device
from .process_io import (
    EXIT_RUNTIME,
    Journal,
    LinkEndpoint,
    SetupError,
    apply_realtime_priority,
    bind_udp,
    format_address,
    install_stop_handlers,
    load_firmware,
    resolve_peer,
    resolve_settings,
    run_loop,
)

__all__ = ["CHANNELS", "MasterLoop", "main"]

CHANNELS: tuple[tuple[str, int], ...] = (
    ("t", 1),
    ("wall", 1),
    ("q", 3),
    ("qdot", 3),
    ("tau", 3),
    ("tau_cmd", 3),
    ("f_h", 3),
    ("ybar", 3),
    ("E", 1),
    ("y", 3),
    ("onboard_status", 1),
    ("session", 1),
    ("cmd_sent", 1),
    ("hello_sent", 1),
    ("rx", 1),
    ("fb_applied", 1),
    ("rejected", 1),
    ("rtt_ms", 1),
    ("m_status", 1),
    ("pspm_projected", 1),
    ("work_device", 1),
)
_NAN3 = (math.nan, math.nan, math.nan)


class MasterLoop(LinkEndpoint):
    """The master side, one haptic tick per :meth:`tick` (the caller owns the timing).

    Parameters
    ----------
    fw : quadstep.codegen.firmware_bindings.FirmwareLibrary
        The firmware runtime (``qs_master_*``).
    config : quadstep.config.Config
        Gains ``B, K1, K`` of (19), reservoir ``E0, E_max``.
    key : bytes
        Pre-shared key (32 bytes).
    device : HapticDevice
        The device, started; read once here for ``q0`` (so ``ybar(0) = q(0)``).
    sock : socket.socket
        Bound, non-blocking UDP socket.
    peer : tuple
        Socket address of the onboard process (or of a relay in front of it).
    rate_hz, command_rate_hz : float
        Haptic rate and COMMAND rate [Hz] (``command_rate_hz <= rate_hz``).
    hello_period_s, rehandshake_after_s : float
        HELLO resend period and the FEEDBACK silence that starts a new handshake [s].
    journal : Journal, optional
        Log (one row per tick).
    clock : callable, optional
        Monotonic time [s] for the timers (default :func:`time.monotonic`).

    Raises
    ------
    quadstep.codegen.firmware_bindings.FirmwareError
        If ``qs_master_init`` refuses the configuration.
    """

    def __init__(
        self,
        fw: fb.FirmwareLibrary,
        config: Config,
        key: bytes,
        device: HapticDevice,
        sock: socket.socket,
        peer: tuple[Any, ...],
        *,
        rate_hz: float,
        command_rate_hz: float,
        hello_period_s: float,
        rehandshake_after_s: float,
        journal: Journal | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not command_rate_hz <= rate_hz:
            raise ValueError(
                f"command_rate_hz = {command_rate_hz} must not exceed rate_hz = {rate_hz}"
            )
        self.fw, self.config, self.device = fw, config, device
        super().__init__(sock, protocol.Master(key), journal)
        self.proto: protocol.Master
        self.peer = peer
        self.dt = 1.0 / rate_hz
        self.cmd_every = rate_hz / command_rate_hz
        self.hello_period, self.rehandshake_after = hello_period_s, rehandshake_after_s
        self._clock = clock
        sample = device.read()
        self.q0 = tuple(float(v) for v in sample.q)
        self.master = fw.master(fb.MasterConfig.from_config(config, q0=self.q0))
        ffi, lib = fw.ffi, fw.lib
        self._step, self._on_fb = lib.qs_master_step, lib.qs_master_on_feedback
        self._ok = lib.QS_OK
        self._projected_bit = lib.QS_FLAG_PSPM_PROJECTED
        self._state = self.master.state
        self._q, self._qd = ffi.new("qs_real[3]"), ffi.new("qs_real[3]")
        self._tau, self._y = ffi.new("qs_real[3]"), ffi.new("qs_real[3]")
        self._human = getattr(device, "human_force", None)
        self._work = device if isinstance(device, SimulatedDevice) else None
        self.n = 0
        self.cmd_sent = self.hello_sent = self.fb_applied = 0
        self.fb_errors = self.step_errors = 0
        self.y: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.onboard_status = 0
        self.rtt_ms = math.nan
        self._echo_ns = 0
        self._next_cmd = 0.0
        self._last_hello: float | None = None
        self._last_fb: float | None = None
        self._t_start = clock()
        self._last_stamp: float | None = None  # the time credited so far, on that clock
        self._stamp_is_device = False  # whether _last_stamp is on the device's clock

    # ---- one tick -----------------------------------------------------------------------

    def tick(self, wall: float = 0.0) -> None:
        """One haptic tick (steps 1-7 of the module docstring).

        Parameters
        ----------
        wall : float
            Start time of the tick [s] (from :meth:`FixedRate.wait`): logged, and, for a
            device whose samples carry no time ``t``, the difference to the previous tick's
            is this tick's ``dt`` (with a ``t``: the difference of the samples' ``t``; the
            nominal period at the first tick and when the time does not increase).

        Raises
        ------
        DeviceError
            From the device.
        """
        s, qr, qdr, taur = self._state, self._q, self._qd, self._tau
        sample = self.device.read()
        q, qd = sample.q, sample.qdot
        qr[0], qr[1], qr[2] = q[0], q[1], q[2]
        qdr[0], qdr[1], qdr[2] = qd[0], qd[1], qd[2]
        ybar = (float(s.ybar[0]), float(s.ybar[1]), float(s.ybar[2]))
        E = float(s.E)
        t = float(s.time) + float(s.time_lo)
        dt = self._tick_dt(getattr(sample, "t", None), wall)  # a driver's type may lack t
        status = int(self._step(s, qr, qdr, dt, taur))
        if status != self._ok:
            self.step_errors += 1
        tau_cmd = (float(taur[0]), float(taur[1]), float(taur[2]))
        f_h = self._human() if self._human is not None else _NAN3
        applied = self.device.command(tau_cmd)
        now = self._clock()
        self._poll(now)
        if self.proto.session is not None and self.n >= self._next_cmd:
            self._next_cmd += self.cmd_every
            if self._next_cmd <= self.n:  # no session for a while: no burst, re-base
                self._next_cmd = self.n + self.cmd_every
            t_ns = time.monotonic_ns()
            self._send(self.proto.command(t_ns, self._echo_ns, (q[0], q[1], q[2])), self.peer)
            self.cmd_sent += 1
        need_hello = self.proto.session is None or (
            self._last_fb is not None and now - self._last_fb > self.rehandshake_after
        )
        if need_hello and (self._last_hello is None or now - self._last_hello >= self.hello_period):
            self._send(self.proto.hello(), self.peer)
            self.hello_sent += 1
            self._last_hello = now
        if self.journal is not None:
            row = self.journal.next_row()
            work = self._work.work if self._work is not None else math.nan
            y = self.y
            row[:] = (
                t,
                wall,
                q[0],
                q[1],
                q[2],
                qd[0],
                qd[1],
                qd[2],
                applied[0],
                applied[1],
                applied[2],
                tau_cmd[0],
                tau_cmd[1],
                tau_cmd[2],
                f_h[0],
                f_h[1],
                f_h[2],
                ybar[0],
                ybar[1],
                ybar[2],
                E,
                y[0],
                y[1],
                y[2],
                self.onboard_status,
                self.session_index,
                self.cmd_sent,
                self.hello_sent,
                self.rx,
                self.fb_applied,
                self.rejected,
                self.rtt_ms,
                status,
                1.0 if int(s.flags) & self._projected_bit else 0.0,
                work,
            )
            self.journal.commit()
        self.n += 1

    def _tick_dt(self, t_sample: float | None, wall: float) -> float:
        """This tick's ``dt``: the time the device moved in since the time credited so far.

        On the device's clock when the sample has a finite ``t``, else on the tick starts.
        A time that does not advance past the credited one (a device sampled slower than
        the loop repeats its stamp; a stamp slightly older) credits the nominal period, so
        the next advancing stamp is not counted twice; a backward jump by more than 100
        periods (the device's clock restarted), a switch between the two clocks, the first
        tick and a non-finite stamp re-base on the nominal period.
        """
        on_device = t_sample is not None and math.isfinite(t_sample)
        stamp = float(t_sample) if on_device else wall  # type: ignore[arg-type]
        last = self._last_stamp
        dt = self.dt
        if last is None or on_device != self._stamp_is_device:
            self._last_stamp = stamp
        elif stamp > last:
            dt = stamp - last
            self._last_stamp = stamp
        elif stamp < last - 100.0 * self.dt:
            self._last_stamp = stamp
        else:
            self._last_stamp = last + dt
        self._stamp_is_device = on_device
        return dt

    def _poll(self, now: float) -> None:
        for pkt, _, _ in self._accepted():
            if pkt.type == protocol.PacketType.HELLO_ACK:
                self._last_fb = now
                self._session_started(pkt.session_id, wall=now - self._t_start, tick=self.n)
                continue
            self._last_fb = now
            if not pkt.newest:
                continue
            y = self._y
            y[0], y[1], y[2] = pkt.v
            s = self._state
            if int(self._on_fb(s, y, s.time)) == self._ok:
                self.fb_applied += 1
            else:
                self.fb_errors += 1
            self.y = pkt.v
            self.onboard_status = pkt.status
            self._echo_ns = pkt.t_send_ns
            if pkt.t_echo_ns:
                self.rtt_ms = (time.monotonic_ns() - pkt.t_echo_ns) * 1e-6

    # ---- summary ------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """Counters of the run (the log's ``meta``)."""
        s = self.master.state
        out: dict[str, Any] = {
            "ticks": self.n,
            "cmd_sent": self.cmd_sent,
            "hello_sent": self.hello_sent,
            "rx": self.rx,
            "fb_applied": self.fb_applied,
            "fb_errors": self.fb_errors,
            "rejected": self.rejected,
            "send_errors": self.send_errors,
            "step_errors": self.step_errors,
            "reasons": {r.name.lower(): n for r, n in self.proto.counters.items()},
            "sessions": self.sessions,
            "pspm_feedbacks": int(s.feedbacks),
            "pspm_projections": int(s.projections),
            "pspm_discarded_J": float(s.discarded),
            "E_final_J": float(s.E),
        }
        if self._work is not None:
            out["work_J"] = self._work.work
            out["work_min_J"] = self._work.work_min
        return out


def _meta(config: Config, loop: MasterLoop, device: HapticDevice, args: Any) -> dict[str, Any]:
    m = loop.master.config
    meta: dict[str, Any] = {
        "role": "master",
        "config": config.source,
        "precision": loop.fw.precision,
        "rate_hz": 1.0 / loop.dt,
        "command_rate_hz": (1.0 / loop.dt) / loop.cmd_every,
        "hello_period_s": loop.hello_period,
        "rehandshake_after_s": loop.rehandshake_after,
        "realtime_priority": getattr(args, "realtime_priority", None),
        "B": m.B,
        "K1": m.K1,
        "K": m.K,
        "E0": m.E0,
        "E_max": m.E_max,
        "q0": m.q0,
        "device": args.device,
        "human": args.human,
    }
    if isinstance(device, SimulatedDevice):
        meta.update(
            device_M=device.M,
            device_D=device.D,
            device_q_lim=device.q_lim,
            device_wall_k=device.wall_k,
            device_tau_max=device.tau_max,
        )
    return meta


def _check_sampled_passivity(config: Config, rate_hz: float) -> None:
    """Refuse gains whose coupling (19) is not passive when sampled at ``rate_hz``.

    Colgate-Schenkel, :func:`quadstep.symbolic.conditions.sampled_coupling_passivity`, at the
    rate the loop will run (``--rate-hz`` may differ from ``[master] rate_hz``, which
    ``quadstep check-gains`` checks).

    Raises
    ------
    SetupError
        Naming the first failing axis and its bound.
    """
    from ..symbolic.conditions import sampled_coupling_passivity

    passivity = sampled_coupling_passivity(config.B, config.K1, config.K, config.D_device, rate_hz)
    for i, axis in enumerate("xyz"):
        if not passivity.margin[i] > 0.0:
            raise SetupError(
                f"the master coupling is not passive at {rate_hz:g} Hz on axis {axis}: "
                f"{passivity.shortfall(i)} (raise the rate or the device damping)"
            )


def main(args: argparse.Namespace, stop: threading.Event | None = None) -> int:
    """Run ``quadstep teleop master`` with parsed options (:mod:`quadstep.teleop.cli`).

    Parameters
    ----------
    args : argparse.Namespace
        Options of the ``master`` subcommand.
    stop : threading.Event, optional
        Stop request (default: one set by SIGTERM/SIGINT).

    Returns
    -------
    int
        0 finished or stopped, 1 runtime failure (device fault, socket error; a device
        that fails before the readiness line -- opening, starting, its first read -- leaves
        no log: no tick ran).

    Raises
    ------
    SetupError
        Bad input (exit status 2 in the CLI), including gains whose sampled coupling is not
        passive at the haptic rate in use (as the onboard side refuses failing gains).
    """
    stop = stop if stop is not None else install_stop_handlers()
    config, link, key, rate_hz = resolve_settings(args, "master")
    _check_sampled_passivity(config, rate_hz)
    listen = parse_address(link.master_listen)
    where = "--peer" if getattr(args, "peer", None) is not None else "[link] master_peer"
    peer = resolve_peer(listen, parse_address(link.master_peer), where)
    core, fw = load_firmware(args.precision, simulated=args.device == "sim")

    def device_fault(exc: DeviceError) -> int:
        print(f"quadstep teleop master: error: device fault: {exc}", file=sys.stderr, flush=True)
        return EXIT_RUNTIME

    sock = bind_udp(listen)  # first: a device is not left open if the address is taken
    try:
        human = load_human(args.human) if args.device == "sim" else None
        device = open_device(args.device, config, core, human, 1.0 / rate_hz)
    except DeviceError as exc:
        sock.close()
        return device_fault(exc)
    except (ValueError, SetupError) as exc:
        sock.close()
        raise SetupError(str(exc)) from None
    try:
        device.start()
    except DeviceError as exc:
        sock.close()
        return device_fault(exc)
    try:
        try:
            loop = MasterLoop(
                fw,
                config,
                key,
                device,
                sock,
                peer,
                rate_hz=rate_hz,
                command_rate_hz=link.command_rate_hz,
                hello_period_s=link.hello_period_s,
                rehandshake_after_s=link.rehandshake_after_s,
            )
        except fb.FirmwareError as exc:
            raise SetupError(f"the master runtime refuses the configuration: {exc}") from None
        except DeviceError as exc:  # the first read of the device (stopped below)
            return device_fault(exc)
        # the loop alone, not the set-up (a compiler it may start)
        apply_realtime_priority(getattr(args, "realtime_priority", None))
        return run_loop(
            loop,
            "master",
            rate_hz,
            stop,
            duration=args.duration,
            log=args.log,
            quiet=args.quiet,
            channels=CHANNELS,
            meta=_meta(config, loop, device, args),
            ready=(
                f"master ready: listening on {format_address(sock.getsockname())}, peer "
                f"{format_address(loop.peer)}, haptic {rate_hz:g} Hz, commands "
                f"{rate_hz / loop.cmd_every:g} Hz, HELLO every {loop.hello_period:g} s"
            ),
            summary=lambda rate: (
                f"master done: {loop.n} ticks, overruns {rate.overruns}, skipped "
                f"{rate.skipped}, sessions {loop.session_index}, commands {loop.cmd_sent}, "
                f"feedback applied {loop.fb_applied}, rejected {loop.rejected}"
            ),
            failures=((DeviceError, "device fault"), (OSError, "socket error")),
            release=device.stop,
        )
    finally:
        device.stop()
        sock.close()
