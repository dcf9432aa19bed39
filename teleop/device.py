"""The master's haptic device: the interface a real 3-DOF device implements, and its simulation.

The master process (:mod:`quadstep.teleop.master_process`) runs the haptic loop of the
paper's Sec. 4 at a fixed rate (1 kHz by default, ``[master] rate_hz``).  Every tick it calls,
in this order and exactly once each, :meth:`HapticDevice.read` (the device position ``q`` and
velocity ``q_dot``), the coupling (19) ``tau = -B q_dot - K1 q - K (q - ybar(k))`` of the
firmware master runtime, and :meth:`HapticDevice.command` (the force ``tau``).  A device
driver is any object with the methods of :class:`HapticDevice` (a :class:`typing.Protocol`:
no base class needed); ``quadstep teleop master --device MODULE:FACTORY`` imports
``MODULE``, calls ``FACTORY(config)`` with the :class:`quadstep.config.Config` and uses what
it returns.

:class:`SimulatedDevice` is the software-in-the-loop stand-in: the sim's device dynamics
``M q_ddot + D q_dot = tau + f_h`` (``qs_sim_device_step`` of ``sim/csrc/qs_sim.c``, the same
C function the closed-loop simulation integrates, through :class:`quadstep.sim.core.SimCore`)
driven by the scripted passive human of :class:`quadstep.sim.scenarios.HumanModel`, one
haptic tick at a time and deterministically (its time is the tick count, never the wall
clock).  It records the human force ``f_h`` of every tick so that the operator's energy
``int f_h' q_dot dt`` (Theorem 2.1) can be audited from the master's log.
"""

from __future__ import annotations

import importlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from quadstep.argtypes import is_real
from quadstep.config import Config

__all__ = [
    "DeviceError",
    "DeviceSample",
    "HapticDevice",
    "SimulatedDevice",
    "device_energy",
    "load_human",
    "open_device",
]

Vec3 = tuple[float, float, float]


class DeviceError(RuntimeError):
    """The device cannot go on (lost communication, motor or encoder fault, over-temperature,
    safety switch released).  Raised by :meth:`HapticDevice.read` or
    :meth:`HapticDevice.command`; the master then calls :meth:`HapticDevice.stop`, writes its
    log and exits with status 1 (docs/teleop.md)."""


@dataclass(frozen=True)
class DeviceSample:
    """One reading of the device.

    Attributes
    ----------
    q : tuple of 3 float
        Position [m] of the end effector relative to the workspace centre, in the master's
        command frame (see :class:`HapticDevice`).
    qdot : tuple of 3 float
        Its velocity [m/s] in the same frame.
    t : float or None
        When the sample was taken [s], on the device's own clock (any origin, one clock,
        never decreasing), or None.  The master steps its coupling (19) and PSPM clock by the
        difference of successive ``t`` -- the interval over which the device moved, which
        ``D_min`` of PSPM divides by -- and by the measured tick interval when ``t`` is None
        (a driver without timestamps: the device then moves in real time).  A stamp repeated
        (a device sampled slower than the loop, read from a single-slot buffer) credits the
        nominal period, which the next advancing stamp does not count again.
        :class:`SimulatedDevice` gives its simulated time, the tick count times its step.
    """

    q: Vec3
    qdot: Vec3
    t: float | None = None


@runtime_checkable
class HapticDevice(Protocol):
    """A 3-DOF impedance-type haptic device (PHANToM-Omni-like) as the master loop drives it.

    **Units and frames.**  ``q`` in metres, ``q_dot`` in m/s, ``tau`` in newtons, one number
    per axis, in the *command frame*: the frame in which ``eta q`` is the virtual point's
    velocity (11), i.e. the UAV's NED frame as the operator sees it.  For a desk-mounted
    device facing the operator the driver maps: ``q[0]`` = stylus pushed away from the
    operator (north), ``q[1]`` = to the operator's right (east), ``q[2]`` = down; ``q = 0`` is
    the workspace centre where the spring ``K1`` of (19) is relaxed.  The driver owns this
    mapping (axis permutation, signs, the offset of the centre, the kinematics from joint
    angles to the Cartesian position and the transpose Jacobian from ``tau`` to joint
    torques), so that ``tau' q_dot`` is the mechanical power the motors deliver into the
    hand: the passivity argument of Theorem 2.1 needs a force and a velocity that are
    power-conjugate.

    **Velocity.**  Devices without tachometers (the Omni has only encoders) estimate
    ``q_dot`` by a filtered finite difference; the filter is the driver's (a first-order
    low-pass of 20-50 Hz is usual).  It enters the damping ``-B q_dot`` of (19) only; the
    PSPM dissipation estimate ``D_min`` uses the extremes of ``q``.

    **Timing.**  The master process owns the timing: its fixed-rate loop calls ``read`` and
    then ``command`` once per haptic tick (1 ms at 1 kHz), from one thread.  Neither may block
    for more than a small fraction of the tick (aim at < 100 us).  A vendor API with its own
    servo thread (e.g. OpenHaptics' scheduler) is adapted by exchanging the newest sample and
    the newest force through a lock-free single-slot buffer; the force is then held by the
    device until the next ``command``.

    **Saturation.**  ``command`` returns the force actually applied (after the device's own
    motor limits, e.g. 3.3 N for the Omni), which the master logs.

    **Faults.**  On any condition that makes the reading or the force untrustworthy
    (communication lost, encoder error, motor over-temperature, safety switch, calibration
    lost) ``read`` or ``command`` raises :class:`DeviceError`.  The master then calls
    ``stop`` (which must command zero force and must not raise), writes its log and exits
    with status 1; the onboard side sees the link fall silent and, after its
    ``command_timeout``, ramps the command to zero (the safe command: hover in place).

    **Lifecycle.**  ``start`` once before the loop (enable the motors, check the
    calibration), ``stop`` once after it (also after a fault or a signal).
    """

    def start(self) -> None:
        """Enable the device before the first tick (may raise :class:`DeviceError`)."""
        ...

    def read(self) -> DeviceSample:
        """Position and velocity at the start of this tick (idempotent within a tick)."""
        ...

    def command(self, tau: Sequence[float]) -> Vec3:
        """Apply the force ``tau`` [N] until the next call; returns the force applied."""
        ...

    def stop(self) -> None:
        """Command zero force and release the device; never raises, may be called twice."""
        ...


def device_energy(
    M: Sequence[float],
    K1: Sequence[float],
    K: Sequence[float],
    q: Sequence[float],
    qdot: Sequence[float],
    ybar: Sequence[float],
    q_lim: Sequence[float] = (math.inf, math.inf, math.inf),
    wall_k: float = 0.0,
) -> float:
    """Energy stored in the device and the couplings of (19) with set-position ``ybar``.

    ``sum_i M_i qdot_i^2/2 + K1_i q_i^2/2 + K_i (q_i - ybar_i)^2/2`` plus the potential of
    the workspace walls (``wall_k`` times the squared penetration beyond ``q_lim``, halved),
    as ``device_energy`` of ``sim/csrc/qs_sim.c``: at ``t = 0`` it is the ``E_dev(0)`` of
    Theorem 2.1's bound ``int_0^T f_h' q_dot dt >= -(E(0) + E_dev(0))``.

    Parameters
    ----------
    M, K1, K : sequence of 3 float
        Apparent mass [kg] and the spring gains [N/m] of (19).
    q, qdot, ybar : sequence of 3 float
        Position [m], velocity [m/s] and the PSPM set-position [m].
    q_lim : sequence of 3 float, optional
        Workspace half-widths [m] (default: no walls).
    wall_k : float, optional
        Wall stiffness [N/m].

    Returns
    -------
    float
        [J].
    """
    e = 0.0
    for i in range(3):
        pen = 0.0
        if q[i] > q_lim[i]:
            pen = q[i] - q_lim[i]
        elif q[i] < -q_lim[i]:
            pen = q[i] + q_lim[i]
        e += 0.5 * wall_k * pen * pen
    for i in range(3):
        d = q[i] - ybar[i]
        e += 0.5 * M[i] * qdot[i] * qdot[i] + 0.5 * K1[i] * q[i] * q[i] + 0.5 * K[i] * d * d
    return e


_MODES = {"impedance": 0, "damper": 1, "free": 2}


class SimulatedDevice:
    """The sim's master device and scripted passive operator, one haptic tick per call pair.

    Per tick ``n`` (time ``t_n = n dt``), exactly as steps 4 and 7 of ``qs_sim_run``
    (``sim/csrc/qs_sim.c``): :meth:`read` returns ``(q, q_dot)(t_n)`` and fixes the human
    force of the tick, ``f_h = K_h (q_intent - q) - B_h q_dot`` (impedance segment: a hand
    holding the stylus towards an intended position that moves to each segment's ``q`` along
    a minimum-jerk profile of ``move_time``), ``f_h = -B_adv q_dot`` (damper) or 0 (free);
    :meth:`command` saturates ``tau`` at ``tau_max``, integrates ``M q_ddot + D q_dot = tau +
    f_h`` (plus the passive workspace walls) over ``dt`` with ``qs_sim_device_step`` (RK4) and
    adds the exact work of the held human force, ``f_h' (q(t_n+1) - q(t_n))``, to
    :attr:`work`.

    Parameters
    ----------
    core : quadstep.sim.core.SimCore
        The loaded simulation core (its ``lib.qs_sim_device_step``).
    config : quadstep.config.Config
        ``[master] D_device`` is the device damping when ``device.D`` is None.
    device : quadstep.sim.scenarios.DeviceModel
        Mass, damping, workspace and walls, force limits.
    human : quadstep.sim.scenarios.HumanModel
        Impedance gains and the schedule of segments (first at ``t = 0``, increasing times;
        times are rounded to ticks as the simulation does).
    dt : float
        Haptic tick [s], > 0.
    q0 : sequence of 3 float, optional
        Initial position [m] (at rest).

    Raises
    ------
    ValueError
        Non-positive ``dt``, a schedule that does not start at 0 or is not increasing, or an
        unknown mode.

    Attributes
    ----------
    tick : int
        Ticks completed (``command`` calls).
    work : float
        ``int_0^{t_tick} f_h' q_dot dt`` [J] (the exact work of the held force).
    work_min : float
        Its minimum so far (0 at the start).
    f_h : tuple of 3 float
        Human force of the current tick [N] (valid after :meth:`read`).
    q_intent : tuple of 3 float
        The operator's intended position of the current tick [m].
    """

    def __init__(
        self,
        core: Any,
        config: Config,
        device: Any,
        human: Any,
        dt: float,
        q0: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        self.core, self.dt = core, float(dt)
        self.model, self.human = device, human
        ffi = core.ffi
        self._step = core.lib.qs_sim_device_step
        D = config.D_device if device.D is None else device.D
        self.M = _vec3(device.M, "device M")
        self.D = _vec3(D, "device D")
        self.q_lim = _vec3(device.q_lim, "device q_lim")
        self.tau_max = _vec3(device.tau_max, "device tau_max")
        self.wall_k, self.wall_b = float(device.wall_k), float(device.wall_b)
        for name, vec in (("M", self.M), ("q_lim", self.q_lim), ("tau_max", self.tau_max)):
            if not all(math.isfinite(v) and v > 0.0 for v in vec):
                raise ValueError(f"device {name} must be finite and > 0 per axis, got {vec}")
        # a negative damping or wall would push energy into the device
        for name, vec in (("D", self.D), ("wall_k", (self.wall_k,)), ("wall_b", (self.wall_b,))):
            if not all(math.isfinite(v) and v >= 0.0 for v in vec):
                raise ValueError(f"device {name} must be finite and >= 0, got {vec}")
        self._params = ffi.new("qs_sim_device_params_t*")
        for i in range(3):
            self._params.M[i], self._params.D[i] = self.M[i], self.D[i]
            self._params.q_lim[i] = self.q_lim[i]
        self._params.wall_k, self._params.wall_b = self.wall_k, self.wall_b
        self._dev = ffi.new("qs_sim_device_t*")
        q0v = _vec3(q0, "q0")
        for i in range(3):
            self._dev.q[i], self._dev.qd[i] = q0v[i], 0.0
        self._force = ffi.new("double[3]")
        self.K_h = _vec3(human.K_h, "human K_h")
        self.B_h = _vec3(human.B_h, "human B_h")
        self.B_adv = _vec3(human.B_adv, "human B_adv")
        for name, vec in (("K_h", self.K_h), ("B_h", self.B_h), ("B_adv", self.B_adv)):
            if not all(math.isfinite(v) and v >= 0.0 for v in vec):
                raise ValueError(f"human {name} must be finite and >= 0 per axis, got {vec}")
        self.move_time = float(human.move_time)
        if not (math.isfinite(self.move_time) and self.move_time >= 0.0):
            raise ValueError(f"human move_time must be finite and >= 0, got {human.move_time!r}")
        segs = sorted(human.segments, key=lambda s: s.t)
        tick_hz = 1.0 / self.dt
        self._seg_tick = [int(round(s.t * tick_hz)) for s in segs]
        if (
            not segs
            or self._seg_tick[0] != 0
            or any(b <= a for a, b in zip(self._seg_tick, self._seg_tick[1:], strict=False))
        ):
            raise ValueError(
                "human segments must start at t = 0 with increasing times "
                f"(at least one haptic tick of {self.dt:g} s apart), got "
                f"{[s.t for s in segs]}"
            )
        try:
            self._seg_mode = [_MODES[s.mode] for s in segs]
        except KeyError as exc:
            raise ValueError(f"human mode {exc} is not one of {sorted(_MODES)}") from None
        self._seg_q = [_vec3(s.q, f"human segment q at t = {s.t}") for s in segs]
        self._seg = 0
        self._from = list(q0v)
        self._now = list(q0v)
        self.tick = 0
        self.work = 0.0
        self.work_min = 0.0
        self.f_h: Vec3 = (0.0, 0.0, 0.0)
        self.q_intent: Vec3 = q0v
        self.mode = self._seg_mode[0]
        self._read_tick = -1
        self._started = False

    # ---- HapticDevice -------------------------------------------------------------------

    def start(self) -> None:
        """Nothing to enable in simulation."""
        self._started = True

    def stop(self) -> None:
        """Nothing to release in simulation."""
        self._started = False

    @property
    def q(self) -> Vec3:
        """Current position [m]."""
        d = self._dev
        return (d.q[0], d.q[1], d.q[2])

    @property
    def qdot(self) -> Vec3:
        """Current velocity [m/s]."""
        d = self._dev
        return (d.qd[0], d.qd[1], d.qd[2])

    def read(self) -> DeviceSample:
        """``(q, q_dot)(t_n)`` at ``t_n = tick * dt``; the first call of a tick also fixes its
        human force."""
        if self._read_tick != self.tick:
            self._human()
            self._read_tick = self.tick
        return DeviceSample(self.q, self.qdot, self.tick * self.dt)

    def command(self, tau: Sequence[float]) -> Vec3:
        """Hold ``tau`` (saturated at ``tau_max``) and ``f_h`` over the tick; integrate it.

        Parameters
        ----------
        tau : sequence of 3 float
            Coupling force (19) [N].

        Returns
        -------
        tuple of 3 float
            The applied (saturated) force [N].

        Raises
        ------
        DeviceError
            If ``tau`` is not finite or the device state became non-finite.
        """
        if self._read_tick != self.tick:
            self.read()
        applied = [0.0, 0.0, 0.0]
        for i in range(3):
            t = float(tau[i])
            if not math.isfinite(t):
                raise DeviceError(f"tau[{i}] = {t} is not finite")
            lim = self.tau_max[i]
            applied[i] = lim if t > lim else (-lim if t < -lim else t)
        d, f, fh = self._dev, self._force, self.f_h
        q_prev = (d.q[0], d.q[1], d.q[2])
        f[0], f[1], f[2] = applied[0] + fh[0], applied[1] + fh[1], applied[2] + fh[2]
        self._step(d, self._params, f, self.dt)
        self.work += (
            fh[0] * (d.q[0] - q_prev[0])
            + fh[1] * (d.q[1] - q_prev[1])
            + fh[2] * (d.q[2] - q_prev[2])
        )
        if self.work < self.work_min:
            self.work_min = self.work
        if not all(math.isfinite(v) for v in (d.q[0], d.q[1], d.q[2], d.qd[0], d.qd[1], d.qd[2])):
            raise DeviceError("the simulated device state became non-finite")
        self.tick += 1
        return (applied[0], applied[1], applied[2])

    def human_force(self) -> Vec3:
        """Human force of the current tick [N] (the audit hook the master logs)."""
        return self.f_h

    def stored_energy(
        self, K1: Sequence[float], K: Sequence[float], ybar: Sequence[float]
    ) -> float:
        """:func:`device_energy` of the current state with this device's mass and walls."""
        return device_energy(self.M, K1, K, self.q, self.qdot, ybar, self.q_lim, self.wall_k)

    # ---- the operator -------------------------------------------------------------------

    def _human(self) -> None:
        """Step 4 of ``qs_sim_run``: segment, minimum-jerk intent and ``f_h`` at tick n."""
        n, d = self.tick, self._dev
        q = (d.q[0], d.q[1], d.q[2])
        while self._seg + 1 < len(self._seg_tick) and self._seg_tick[self._seg + 1] <= n:
            self._seg += 1
            self._from = list(self._now)
        seg = self._seg
        mode = self._seg_mode[seg]
        if mode != 0:
            self._from = list(q)
        if self.move_time > 0.0:
            u = (float(n - self._seg_tick[seg]) * self.dt) / self.move_time
        else:
            u = 1.0
        sh = 1.0 if u >= 1.0 else u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
        target = self._seg_q[seg]
        now = [self._from[i] + (target[i] - self._from[i]) * sh for i in range(3)]
        if mode != 0:
            now = list(q)
        elif n == 0 and seg == 0:
            now = list(self._seg_q[0])
            self._from = list(now)
        self._now = now
        qd = (d.qd[0], d.qd[1], d.qd[2])
        if mode == 0:
            fh = tuple(self.K_h[i] * (now[i] - q[i]) - self.B_h[i] * qd[i] for i in range(3))
        elif mode == 1:
            fh = tuple(-self.B_adv[i] * qd[i] for i in range(3))
        else:
            fh = (0.0, 0.0, 0.0)
        self.f_h = (fh[0], fh[1], fh[2])
        self.q_intent = (now[0], now[1], now[2])
        self.mode = mode


def _vec3(value: Any, name: str) -> Vec3:
    """``value`` (a number, or a sequence of 3 numbers) as 3 finite floats; anything else
    (a string, a bool, a wrong length, a non-finite entry) is a ValueError naming ``name``."""
    if is_real(value):
        value = (value, value, value)
    if (
        isinstance(value, str | bytes)
        or not hasattr(value, "__len__")
        or len(value) != 3
        or not all(is_real(v) for v in value)
    ):
        raise ValueError(f"{name} must be a number or 3 numbers, got {value!r}")
    out = tuple(float(v) for v in value)
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return (out[0], out[1], out[2])


#: Latest segment time of a --human file [s] (its tick count must stay an integer).
_HUMAN_T_MAX_S = 1e9


_HUMAN_KEYS = ("K_h", "B_h", "B_adv", "move_time", "segments")


def load_human(spec: str) -> Any:
    """The scripted operator of :class:`SimulatedDevice`.

    Parameters
    ----------
    spec : str
        ``"fig1"``: the operator of :func:`quadstep.sim.scenarios.fig1_scenario` (hold, push
        5 cm north at 0.5 s, steer east-south-east at 8 s, north-east at 11 s); ``"hold"``:
        holds the stylus at the centre; otherwise a JSON file with the fields of
        :class:`quadstep.sim.scenarios.HumanModel`, every one optional::

            {"K_h": 200, "B_h": [2, 2, 2], "B_adv": 20, "move_time": 0.4,
             "segments": [{"t": 0, "mode": "impedance", "q": [0, 0, 0]},
                          {"t": 0.5, "mode": "impedance", "q": [0.05, 0, 0]}]}

        (``mode``: ``impedance``, ``damper`` or ``free``; gains per axis or one number).

    Returns
    -------
    quadstep.sim.scenarios.HumanModel
        The operator.

    Raises
    ------
    ValueError
        An unreadable file, unknown keys, or malformed segments (named).
    """
    from quadstep.sim import scenarios as sc

    if spec == "fig1":
        return sc.fig1_scenario().human
    if spec == "hold":
        return sc.HumanModel(segments=(sc.HumanSegment(0.0, "impedance", (0.0, 0.0, 0.0)),))
    path = Path(spec)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(
            f"--human {spec}: not fig1, hold or a readable file ({exc.strerror})"
        ) from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"--human {spec}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"--human {spec}: must be a JSON object")
    unknown = sorted(set(data) - set(_HUMAN_KEYS))
    if unknown:
        raise ValueError(f"--human {spec}: unknown key(s) {unknown}; known: {list(_HUMAN_KEYS)}")
    values: dict[str, Any] = {}
    for key in ("K_h", "B_h", "B_adv"):
        if key in data:
            vec = _vec3(data[key], f"--human {spec}: {key}")
            if not all(v >= 0.0 for v in vec):
                raise ValueError(f"--human {spec}: {key} must be >= 0 per axis, got {vec}")
            values[key] = vec
    if "move_time" in data:
        mt = data["move_time"]
        if isinstance(mt, bool) or not isinstance(mt, int | float) or not mt >= 0.0:
            raise ValueError(f"--human {spec}: move_time must be a number >= 0, got {mt!r}")
        values["move_time"] = float(mt)
    if "segments" in data:
        segs = data["segments"]
        if not isinstance(segs, list) or not segs:
            raise ValueError(f"--human {spec}: segments must be a non-empty list")
        out = []
        for j, seg in enumerate(segs):
            if not isinstance(seg, dict) or "t" not in seg:
                raise ValueError(f"--human {spec}: segment {j} must be an object with 't'")
            extra = sorted(set(seg) - {"t", "mode", "q"})
            if extra:
                raise ValueError(f"--human {spec}: segment {j} has unknown key(s) {extra}")
            t = seg["t"]
            if not (is_real(t) and 0.0 <= t <= _HUMAN_T_MAX_S):
                raise ValueError(
                    f"--human {spec}: segment {j} t must be a number in [0, "
                    f"{_HUMAN_T_MAX_S:g}] s, got {t!r}"
                )
            mode = seg.get("mode", "impedance")
            if not isinstance(mode, str) or mode not in _MODES:
                raise ValueError(
                    f"--human {spec}: segment {j} mode {mode!r} is not one of {sorted(_MODES)}"
                )
            q = _vec3(seg.get("q", 0.0), f"--human {spec}: segment {j} q")
            out.append(sc.HumanSegment(float(t), mode, q))
        values["segments"] = tuple(out)
    return sc.HumanModel(**values)


def open_device(spec: str, config: Config, core: Any, human: Any, dt: float) -> HapticDevice:
    """The master's device from ``--device``.

    Parameters
    ----------
    spec : str
        ``"sim"``: :class:`SimulatedDevice` with the default
        :class:`quadstep.sim.scenarios.DeviceModel` and ``human``; ``"MODULE:FACTORY"``:
        ``importlib.import_module(MODULE).FACTORY(config)`` (a driver of a real device).
    config : quadstep.config.Config
        Passed to the factory; the simulated device takes ``D_device`` from it.
    core : quadstep.sim.core.SimCore or None
        Needed for ``"sim"``.
    human : quadstep.sim.scenarios.HumanModel or None
        The scripted operator (``"sim"`` only).
    dt : float
        Haptic tick [s].

    Returns
    -------
    HapticDevice
        The device.

    Raises
    ------
    ValueError
        An unknown spec, a module or factory that cannot be loaded, or a factory result
        without the methods of :class:`HapticDevice`.
    """
    if spec == "sim":
        from quadstep.sim import scenarios as sc

        return SimulatedDevice(core, config, sc.DeviceModel(), human, dt)
    module_name, sep, factory_name = spec.partition(":")
    if not sep or not module_name or not factory_name:
        raise ValueError(f"--device must be 'sim' or MODULE:FACTORY, got {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"--device {spec}: cannot import {module_name!r}: {exc}") from None
    factory = getattr(module, factory_name, None)
    if not callable(factory):
        raise ValueError(f"--device {spec}: {module_name}.{factory_name} is not callable")
    try:
        device = factory(config)
    except Exception as exc:  # the driver's own errors: the device cannot be opened
        raise DeviceError(f"--device {spec}: {factory_name}(config) failed: {exc!r}") from exc
    if not isinstance(device, HapticDevice):
        raise ValueError(
            f"--device {spec}: the factory returned {type(device).__name__}, which lacks the "
            f"HapticDevice methods start, read, command, stop"
        )
    return device
