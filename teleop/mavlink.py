"""MAVLink output of the onboard process: SET_ATTITUDE_TARGET (id 82) to an autopilot.

The onboard runtime (``firmware_c/include/qs_runtime.h``) outputs the collective thrust
``lambda`` [N] and the body rates ``w`` [rad/s] in the body NED (FRD: x forward, y right,
z down) frame.  An autopilot in offboard mode (PX4 ``OFFBOARD``, ArduPilot ``GUIDED`` with
``GUID_OPTIONS`` bit 3 set -- by default ArduCopter reads ``thrust`` as a climb-rate
demand, 0.5 holding altitude) accepts exactly this pair as a SET_ATTITUDE_TARGET message
with

* ``type_mask = 128`` (``ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE``): the quaternion is
  ignored, the body rates and the thrust are used;
* ``body_roll_rate, body_pitch_rate, body_yaw_rate = w[0], w[1], w[2]``: MAVLink body
  rates are about the FRD body axes, the same frame as the runtime's ``w``, so the mapping
  is the identity (no sign flip);
* ``thrust`` normalised to ``[0, 1]`` by a :class:`ThrustModel` (see there);
* ``q = (1, 0, 0, 0)`` (ignored by the autopilot, but part of the payload).

Messages are encoded by pymavlink's MAVLink 2 ``common`` dialect
(``pymavlink.dialects.v20.common``), optionally signed (MAVLink 2 message signing:
secret key, link id, 48-bit timestamp in 10 us units since 2015-01-01 00:00 GMT), and
written to any object with a ``write(bytes)`` method: a :class:`BytesSink`, a
:class:`UdpSink`, or a pymavlink connection such as
``mavutil.mavlink_connection("udpout:127.0.0.1:14540")``.

The sending rate is decided by :class:`RateScheduler` (no sockets, no clock of its own: it is
given the time), so that the onboard loop may call :meth:`MavlinkOutput.offer` at its own
rate and a message leaves at the configured rate (>= 50 Hz: this project's floor for a rate
setpoint stream; PX4 itself leaves offboard mode only below about 2 Hz).
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from quadstep.argtypes import is_integer

__all__ = [
    "ATTITUDE_IGNORE_TYPE_MASK",
    "MIN_RATE_HZ",
    "MAVLINK_EPOCH_UNIX_S",
    "BytesSink",
    "MavlinkOutput",
    "RateScheduler",
    "SendResult",
    "SigningConfig",
    "ThrustModel",
    "ThrustNormalisation",
    "ThrustSaturationError",
    "UdpSink",
    "Writable",
    "signing_timestamp",
]

#: ``ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE``: use body rates and thrust, ignore q.
ATTITUDE_IGNORE_TYPE_MASK: int = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
#: Lowest accepted sending rate [Hz].
MIN_RATE_HZ: float = 50.0
#: The MAVLink signing epoch, 2015-01-01 00:00:00 GMT, as a Unix time [s].
MAVLINK_EPOCH_UNIX_S: int = 1420070400
_SIGNING_TIMESTAMP_MAX = (1 << 48) - 1


class Writable(Protocol):
    """Anything MAVLink frames can be written to (file, socket wrapper, pymavlink link)."""

    def write(self, data: bytes, /) -> object:
        """Write one complete frame."""
        ...


class ThrustSaturationError(ValueError):
    """Raised by a ``saturation="raise"`` :class:`ThrustModel` when thrust leaves [0, 1]."""


@dataclass(frozen=True)
class ThrustNormalisation:
    """Result of :meth:`ThrustModel.normalise`.

    Attributes
    ----------
    value : float
        Normalised thrust sent to the autopilot, in ``[0, 1]``.
    unclamped : float
        The model's value before clamping (may lie outside ``[0, 1]``).
    clamped : bool
        True when ``value != unclamped`` (the command was saturated).
    """

    value: float
    unclamped: float
    clamped: bool


@dataclass(frozen=True)
class ThrustModel:
    """Map the runtime's collective thrust ``lambda`` [N] to MAVLink's normalised thrust.

    With ``r = lambda / (m g)`` (thrust in units of the hover thrust) and ``h`` the
    autopilot's hover throttle (PX4 ``MPC_THR_HOVER``, ArduPilot ``MOT_THST_HOVER``):

    * ``"linear"``: ``thrust_norm = h * r`` -- the throttle-to-thrust curve is linear (PX4 with
      ``THR_MDL_FAC = 0``, ArduPilot with ``MOT_THST_EXPO = 0`` and a linearised ESC);
    * ``"quadratic"``: ``thrust_norm = h * sqrt(r)`` -- rotor thrust proportional to the square
      of the throttle (``T = T_hover (u/h)^2``), i.e. no thrust linearisation by the
      autopilot.

    The result is clamped to ``[0, 1]`` and the clamp is always reported
    (:attr:`ThrustNormalisation.clamped`); with ``saturation="raise"`` a value outside
    ``[0, 1]`` raises :class:`ThrustSaturationError` instead.  A non-finite ``lambda`` always
    raises ``ValueError``.

    Parameters
    ----------
    mass : float
        Vehicle mass ``m`` [kg], > 0.
    hover_thrust : float
        Normalised thrust ``h`` that holds hover, in ``(0, 1)``.
    g : float, optional
        Gravitational acceleration [m/s^2], > 0.
    model : {"linear", "quadratic"}, optional
        Throttle-to-thrust curve.
    saturation : {"clamp", "raise"}, optional
        Clamp to ``[0, 1]`` and flag it, or raise.
    """

    mass: float
    hover_thrust: float
    g: float = 9.81
    model: Literal["linear", "quadratic"] = "linear"
    saturation: Literal["clamp", "raise"] = "clamp"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mass) and self.mass > 0.0):
            raise ValueError(f"mass must be finite and > 0, got {self.mass!r}")
        if not (math.isfinite(self.g) and self.g > 0.0):
            raise ValueError(f"g must be finite and > 0, got {self.g!r}")
        if not math.isfinite(self.mass * self.g):  # every thrust would normalise to 0
            raise ValueError(f"mass * g = {self.mass!r} * {self.g!r} overflows")
        if not (0.0 < self.hover_thrust < 1.0):
            raise ValueError(f"hover_thrust must lie in (0, 1), got {self.hover_thrust!r}")
        if self.model not in ("linear", "quadratic"):
            raise ValueError(f"model must be 'linear' or 'quadratic', got {self.model!r}")
        if self.saturation not in ("clamp", "raise"):
            raise ValueError(f"saturation must be 'clamp' or 'raise', got {self.saturation!r}")

    @property
    def hover_lambda(self) -> float:
        """Collective thrust at hover, ``m g`` [N]."""
        return self.mass * self.g

    def unclamped(self, lam: float) -> float:
        """Model value of the normalised thrust for ``lam`` [N], before clamping.

        Parameters
        ----------
        lam : float
            Collective thrust [N].

        Returns
        -------
        float
            ``h r`` (linear) or ``h sqrt(r)`` (quadratic; ``-h sqrt(-r)`` for ``r < 0``, so
            that a negative thrust maps below 0 and is reported as clamped).
        """
        if not math.isfinite(lam):
            raise ValueError(f"lambda must be finite, got {lam!r}")
        r = lam / self.hover_lambda
        if self.model == "linear":
            return self.hover_thrust * r
        return math.copysign(self.hover_thrust * math.sqrt(abs(r)), r)

    def normalise(self, lam: float) -> ThrustNormalisation:
        """Normalised thrust for ``lam`` [N], clamped to ``[0, 1]`` with a flag.

        Parameters
        ----------
        lam : float
            Collective thrust [N].

        Returns
        -------
        ThrustNormalisation
            Value sent, value before clamping, and whether it was clamped.

        Raises
        ------
        ThrustSaturationError
            With ``saturation="raise"``, when the model value lies outside ``[0, 1]``.
        ValueError
            When ``lam`` is not finite.
        """
        u = self.unclamped(lam)
        v = min(1.0, max(0.0, u))
        clamped = v != u
        if clamped and self.saturation == "raise":
            raise ThrustSaturationError(
                f"thrust {lam!r} N maps to {u!r}, outside [0, 1] ({self.model} model, "
                f"hover_thrust={self.hover_thrust}, m g={self.hover_lambda} N)"
            )
        return ThrustNormalisation(value=v, unclamped=u, clamped=clamped)


class RateScheduler:
    """Decide when to send, at a fixed rate, given the time (no clock, no sockets).

    The schedule is a grid ``t0 + k/rate``: :meth:`due` returns True at most once per grid
    period, at the first call at or after the next deadline, then advances the deadline by
    one period.  A caller that fell more than one period behind (a stall) does not get a
    burst: the deadline is re-based to ``t + period``.  Calling :meth:`due` at a rate below
    the configured one sends on every call (the scheduler never sends more, only less).

    Parameters
    ----------
    rate_hz : float
        Sending rate [Hz], finite and ``>= MIN_RATE_HZ`` (50 Hz).
    """

    #: Tolerance [s] for a call marginally before a deadline (floating-point time).
    SLACK_S: float = 1e-9

    def __init__(self, rate_hz: float) -> None:
        if not (math.isfinite(rate_hz) and rate_hz >= MIN_RATE_HZ):
            raise ValueError(f"rate_hz must be finite and >= {MIN_RATE_HZ}, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self._t0: float | None = None  # grid origin
        self._n = 0  # index of the next deadline on the grid
        self.sent = 0
        self.skipped = 0

    def due(self, t: float) -> bool:
        """Whether a message is due at time ``t`` [s]; True consumes the slot.

        Deadlines are computed as ``t0 + n / rate`` (no accumulated rounding) and a call
        within ``SLACK_S`` (1 ns) before a deadline counts as on time.

        Parameters
        ----------
        t : float
            Current time [s], from a monotonic clock (non-decreasing between calls).

        Returns
        -------
        bool
            True when a message should be sent now.
        """
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        if self._t0 is not None:
            deadline = self._t0 + self._n * self.period
            if t < deadline - self.SLACK_S:
                self.skipped += 1
                return False
            if t - deadline < self.period:
                self._n += 1
                self.sent += 1
                return True
        # First call, or a stall of more than one period: re-base the grid, no burst.
        self._t0 = t
        self._n = 1
        self.sent += 1
        return True

    def reset(self) -> None:
        """Forget the schedule: the next :meth:`due` call sends."""
        self._t0 = None
        self._n = 0


_FLOAT32_MAX = 3.4028234663852886e38


def signing_timestamp(unix_time_s: float) -> int:
    """MAVLink 2 signing timestamp for a Unix time: 10 us units since 2015-01-01 GMT.

    Parameters
    ----------
    unix_time_s : float
        Seconds since 1970-01-01 00:00 UTC.

    Returns
    -------
    int
        The 48-bit timestamp, clamped to ``[0, 2^48 - 1]`` (0 before the epoch; the top
        value after about the year 2104).
    """
    ticks = int((unix_time_s - MAVLINK_EPOCH_UNIX_S) * 100_000)
    return min(max(ticks, 0), _SIGNING_TIMESTAMP_MAX)


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing of outgoing frames (https://mavlink.io/en/guide/message_signing.html).

    The signature appended to each frame is ``link_id`` (1 byte), ``timestamp`` (6 bytes,
    little endian) and the first 6 bytes of
    ``SHA-256(secret_key + header + payload + CRC + link_id + timestamp)``.  The timestamp of
    a frame is ``max(previous + 1, signing_timestamp(wall_clock()))``: strictly increasing
    per link, as the receiver's replay protection requires.

    Parameters
    ----------
    secret_key : bytes
        The 32-byte shared secret.
    link_id : int
        Link identifier, 0 .. 255.
    wall_clock : callable, optional
        Unix time [s] (default :func:`time.time`); injectable for tests.
    """

    secret_key: bytes
    link_id: int = 0
    wall_clock: Callable[[], float] = field(default=time.time, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.secret_key, bytes | bytearray) or len(self.secret_key) != 32:
            raise ValueError("secret_key must be 32 bytes")
        if not (isinstance(self.link_id, int) and 0 <= self.link_id <= 255):
            raise ValueError(f"link_id must be an integer in 0 .. 255, got {self.link_id!r}")


@dataclass(frozen=True)
class SendResult:
    """What :meth:`MavlinkOutput.send` wrote.

    Attributes
    ----------
    frame : bytes
        The complete MAVLink 2 frame.
    thrust : ThrustNormalisation
        The thrust sent and whether it was clamped.
    seq : int
        The frame's sequence number.
    signing_timestamp : int or None
        The signature timestamp, None when unsigned.
    """

    frame: bytes
    thrust: ThrustNormalisation
    seq: int
    signing_timestamp: int | None


class BytesSink:
    """A sink that keeps every frame written to it (for tests and logging).

    Attributes
    ----------
    frames : list of bytes
        Frames in write order.
    """

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes, /) -> int:
        """Store one frame; returns its length."""
        self.frames.append(bytes(data))
        return len(data)

    def getvalue(self) -> bytes:
        """All frames concatenated."""
        return b"".join(self.frames)


class UdpSink:
    """Send each frame as one UDP datagram to ``(host, port)``.

    Parameters
    ----------
    host : str
        Destination address (e.g. ``"127.0.0.1"``).
    port : int
        Destination port (PX4 SITL offboard: 14540; ArduPilot SITL: 14550).
    """

    def __init__(self, host: str, port: int) -> None:
        self.address = (host, port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def write(self, data: bytes, /) -> int:
        """Send one frame as one datagram; returns the bytes sent."""
        return self._sock.sendto(data, self.address)

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()

    def __enter__(self) -> UdpSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class MavlinkOutput:
    """Encode the runtime's ``(lambda, w)`` as SET_ATTITUDE_TARGET and write it to a sink.

    Parameters
    ----------
    sink : Writable
        Where frames go (``write(bytes)``): :class:`BytesSink`, :class:`UdpSink`, a file
        opened in binary mode, or a pymavlink ``mavutil`` connection.
    thrust_model : ThrustModel
        Maps ``lambda`` [N] to the normalised thrust.
    rate_hz : float, optional
        Sending rate of :meth:`offer` [Hz], >= 50.
    source_system, source_component : int, optional
        This sender's ids (default: system 1, ``MAV_COMP_ID_ONBOARD_COMPUTER`` = 191).
    target_system, target_component : int, optional
        The autopilot's ids (default 1, 1).
    signing : SigningConfig or None, optional
        Sign every frame (MAVLink 2 signing) when given.
    clock : callable, optional
        Monotonic time [s] (default :func:`time.monotonic`), used for ``time_boot_ms``
        (milliseconds since this object was created, modulo 2^32) and by :meth:`offer`.
    """

    def __init__(
        self,
        sink: Writable,
        thrust_model: ThrustModel,
        *,
        rate_hz: float = MIN_RATE_HZ,
        source_system: int = 1,
        source_component: int = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER,
        target_system: int = 1,
        target_component: int = 1,
        signing: SigningConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        for name, v in (
            ("source_system", source_system),
            ("source_component", source_component),
            ("target_system", target_system),
            ("target_component", target_component),
        ):
            if not (isinstance(v, int) and 0 <= v <= 255):
                raise ValueError(f"{name} must be an integer in 0 .. 255, got {v!r}")
        self.sink = sink
        self.thrust_model = thrust_model
        self.scheduler = RateScheduler(rate_hz)
        self.target_system = target_system
        self.target_component = target_component
        self.signing = signing
        self._clock = clock
        self._t0 = clock()
        # The encoder writes into a throw-away buffer; frames go to the sink from send().
        self._mav = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        if signing is not None:
            self._mav.signing.secret_key = bytes(signing.secret_key)
            self._mav.signing.link_id = signing.link_id
            self._mav.signing.sign_outgoing = True
            self._mav.signing.timestamp = 0
        self.thrust_clamped_count = 0

    @property
    def rate_hz(self) -> float:
        """Configured sending rate [Hz]."""
        return self.scheduler.rate_hz

    def time_boot_ms(self, t: float | None = None) -> int:
        """Milliseconds since construction at monotonic time ``t`` (now), modulo 2^32.

        Raises
        ------
        ValueError
            If ``t`` is not finite.
        """
        t = self._clock() if t is None else t
        if not math.isfinite(t):
            raise ValueError(f"t = {t!r} s must be finite (time_boot_ms)")
        return int((t - self._t0) * 1000.0) & 0xFFFFFFFF

    def encode(self, lam: float, w: Sequence[float], *, time_boot_ms: int) -> SendResult:
        """Build (and sign) one frame without writing it; advances seq and the timestamp.

        Parameters
        ----------
        lam : float
            Collective thrust [N].
        w : sequence of 3 float
            Body rates [rad/s] about the FRD axes (roll, pitch, yaw).
        time_boot_ms : int
            The message's timestamp [ms], 0 .. 2^32 - 1.

        Returns
        -------
        SendResult
            The frame and what it carries.

        Raises
        ------
        ValueError
            Non-finite ``lam`` or ``w``, wrong length of ``w``, a rate beyond float32 (the
            message's type), or ``time_boot_ms`` not an integer in ``[0, 2^32 - 1]``.
        ThrustSaturationError
            Thrust out of ``[0, 1]`` with a ``saturation="raise"`` model.
        """
        rates = [float(x) for x in w]
        if len(rates) != 3 or not all(math.isfinite(x) for x in rates):
            raise ValueError(f"w must be 3 finite body rates, got {w!r}")
        if not all(abs(x) <= _FLOAT32_MAX for x in rates):
            raise ValueError(f"w = {w!r} rad/s: beyond float32, the message's type")
        if not (is_integer(time_boot_ms) and 0 <= time_boot_ms <= 0xFFFFFFFF):
            raise ValueError(f"time_boot_ms = {time_boot_ms!r} must be an integer in [0, 2^32 - 1]")
        thrust = self.thrust_model.normalise(float(lam))
        if thrust.clamped:
            self.thrust_clamped_count += 1
        msg = mavlink2.MAVLink_set_attitude_target_message(
            time_boot_ms=time_boot_ms,
            target_system=self.target_system,
            target_component=self.target_component,
            type_mask=ATTITUDE_IGNORE_TYPE_MASK,
            q=[1.0, 0.0, 0.0, 0.0],
            body_roll_rate=rates[0],
            body_pitch_rate=rates[1],
            body_yaw_rate=rates[2],
            thrust=thrust.value,
        )
        ts: int | None = None
        if self.signing is not None:
            ts = max(self._mav.signing.timestamp, signing_timestamp(self.signing.wall_clock()))
            if ts > _SIGNING_TIMESTAMP_MAX:
                raise OverflowError("MAVLink signing timestamp exhausted (48 bits)")
            self._mav.signing.timestamp = ts  # pymavlink signs with it, then adds 1
        seq = self._mav.seq
        frame = bytes(msg.pack(self._mav))
        self._mav.seq = (seq + 1) % 256
        return SendResult(frame=frame, thrust=thrust, seq=seq, signing_timestamp=ts)

    def send(self, lam: float, w: Sequence[float], t: float | None = None) -> SendResult:
        """Encode and write one frame now, regardless of the rate.

        Parameters
        ----------
        lam : float
            Collective thrust [N].
        w : sequence of 3 float
            Body rates [rad/s], FRD.
        t : float, optional
            Monotonic time [s] (default: the clock), for ``time_boot_ms``.

        Returns
        -------
        SendResult
            The frame written and what it carries.
        """
        result = self.encode(lam, w, time_boot_ms=self.time_boot_ms(t))
        self.sink.write(result.frame)
        return result

    def offer(self, lam: float, w: Sequence[float], t: float | None = None) -> SendResult | None:
        """Send ``(lam, w)`` if the rate scheduler says a frame is due at ``t``.

        Call it from the control loop at any rate (typically faster than ``rate_hz``).

        Parameters
        ----------
        lam : float
            Collective thrust [N].
        w : sequence of 3 float
            Body rates [rad/s], FRD.
        t : float, optional
            Monotonic time [s] (default: the clock).

        Returns
        -------
        SendResult or None
            The frame written, or None when not due.
        """
        t = self._clock() if t is None else t
        if not self.scheduler.due(t):
            return None
        return self.send(lam, w, t)
