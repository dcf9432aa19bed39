"""Wire protocol of the quadstep Internet link (master <-> onboard).

Versioned, fixed-size, little-endian datagrams authenticated with HMAC-SHA256 under a
pre-shared key (tag truncated to 16 bytes), in sessions established by a nonce handshake,
with a 64-entry sliding replay window per session.  The byte-by-byte specification is
docs/protocol.md; the C twin is firmware_c/link/qs_link.c, and both are checked against the
shared vectors tests/link_vectors.json.

Packets are encoded with :mod:`struct`, authenticated with :mod:`hmac` / :mod:`hashlib`
(compared with :func:`hmac.compare_digest`), nonces come from :func:`secrets.token_bytes`.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import secrets
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum

from quadstep.argtypes import is_integer

MAGIC = b"QS"
VERSION = 1
KEY_BYTES = 32
TAG_BYTES = 16
NONCE_BYTES = 16
WINDOW_BITS = 64
#: Status bits a FEEDBACK may carry: QS_FLAG_* bits 0..12 of firmware_c/include/qs_runtime.h
#: (version 1; the later QS_FLAG_COMMAND_LIMITED, bit 13, and QS_FLAG_VP_MOVE_REFUSED, bit 14,
#: are not carried).
STATUS_MASK = 0x00001FFF
SESSION_LABEL = b"quadstep-link-v1 session"
_U64_MAX = (1 << 64) - 1


class PacketType(IntEnum):
    """Byte 3 of every packet."""

    HELLO = 1
    HELLO_ACK = 2
    COMMAND = 3
    FEEDBACK = 4


SIZES: dict[PacketType, int] = {
    PacketType.HELLO: 40,
    PacketType.HELLO_ACK: 64,
    PacketType.COMMAND: 80,
    PacketType.FEEDBACK: 80,
}
MAX_SIZE = 80


class Reason(IntEnum):
    """Verdict on a received packet (same codes as QS_LINK_* in qs_link.h)."""

    OK = 0
    TRUNCATED = 1
    OVERSIZED = 2
    BAD_MAGIC = 3
    BAD_VERSION = 4
    BAD_TYPE = 5
    BAD_TAG = 6
    MALFORMED = 7
    NO_SESSION = 8
    OLD_SESSION = 9
    REPLAY = 10
    TOO_OLD = 11
    UNSOLICITED = 12


class LinkStateError(RuntimeError):
    """Sending is impossible: no session, or the sequence numbers are exhausted."""


@dataclass(frozen=True)
class Packet:
    """One decoded packet; fields a type does not carry are zero.

    Attributes
    ----------
    type : PacketType
        Packet type.
    status : int
        FEEDBACK: status word (QS_FLAG_* bits).
    session_id : int
        Session id (HELLO_ACK, COMMAND, FEEDBACK), unsigned 64-bit.
    seq : int
        Sequence number within the session (COMMAND, FEEDBACK), >= 1.
    t_send_ns : int
        Sender's clock at sending, ns.
    t_echo_ns : int
        ``t_send_ns`` of the newest packet the sender accepted from its peer.
    v : tuple of float
        COMMAND: q(k); FEEDBACK: y(k).
    nonce_m, nonce_o : bytes
        Handshake nonces (HELLO: nonce_m; HELLO_ACK: both).
    newest : bool
        Set by the endpoints: the sequence number is above every one accepted before.
    """

    type: PacketType
    status: int = 0
    session_id: int = 0
    seq: int = 0
    t_send_ns: int = 0
    t_echo_ns: int = 0
    v: tuple[float, float, float] = (0.0, 0.0, 0.0)
    nonce_m: bytes = bytes(NONCE_BYTES)
    nonce_o: bytes = bytes(NONCE_BYTES)
    newest: bool = False


def _check_key(key: bytes) -> None:
    if not isinstance(key, (bytes, bytearray)):  # a str of 32 characters failed in hmac
        raise TypeError(f"key must be {KEY_BYTES} bytes, got {type(key).__name__}")
    if len(key) != KEY_BYTES:
        raise ValueError(f"key must be {KEY_BYTES} bytes, got {len(key)}")


def _check_nonce(nonce: bytes) -> None:
    if not isinstance(nonce, (bytes, bytearray)):
        raise TypeError(f"nonce must be {NONCE_BYTES} bytes, got {type(nonce).__name__}")
    if len(nonce) != NONCE_BYTES:
        raise ValueError(f"nonce must be {NONCE_BYTES} bytes, got {len(nonce)}")


def _check_u64(value: int, name: str) -> None:
    if not (is_integer(value) and 0 <= value <= _U64_MAX):
        raise ValueError(f"{name} = {value!r} must be an integer in [0, 2**64 - 1] (ns)")


def _tag(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body, hashlib.sha256).digest()[:TAG_BYTES]


def session_id(key: bytes, nonce_m: bytes, nonce_o: bytes) -> int:
    """Session id of a handshake.

    Parameters
    ----------
    key : bytes
        Pre-shared key, 32 bytes.
    nonce_m, nonce_o : bytes
        Master's and onboard's nonces, 16 bytes each.

    Returns
    -------
    int
        First 8 bytes, little-endian, of HMAC-SHA256(key, SESSION_LABEL || nonce_m || nonce_o).
    """
    _check_key(key)
    _check_nonce(nonce_m)
    _check_nonce(nonce_o)
    digest = hmac.new(key, SESSION_LABEL + nonce_m + nonce_o, hashlib.sha256).digest()
    return int.from_bytes(digest[:8], "little")


def _header(ptype: PacketType, word: int) -> bytes:
    return MAGIC + struct.pack("<BBI", VERSION, int(ptype), word)


def encode_hello(key: bytes, nonce_m: bytes) -> bytes:
    """HELLO (40 bytes): header, nonce_m, tag.

    Parameters
    ----------
    key : bytes
        Pre-shared key.
    nonce_m : bytes
        The master's fresh nonce, 16 bytes.

    Returns
    -------
    bytes
        The packet.
    """
    _check_key(key)
    _check_nonce(nonce_m)
    body = _header(PacketType.HELLO, 0) + nonce_m
    return body + _tag(key, body)


def encode_hello_ack(key: bytes, nonce_m: bytes, nonce_o: bytes) -> bytes:
    """HELLO_ACK (64 bytes): header, session id, nonce_m, nonce_o, tag.

    Parameters
    ----------
    key : bytes
        Pre-shared key.
    nonce_m : bytes
        Nonce of the HELLO answered.
    nonce_o : bytes
        The onboard's fresh nonce.

    Returns
    -------
    bytes
        The packet.
    """
    sid = session_id(key, nonce_m, nonce_o)
    body = _header(PacketType.HELLO_ACK, 0) + struct.pack("<Q", sid) + nonce_m + nonce_o
    return body + _tag(key, body)


def encode_data(key: bytes, packet: Packet) -> bytes:
    """COMMAND or FEEDBACK (80 bytes) with the fields of ``packet`` as they are.

    Parameters
    ----------
    key : bytes
        Pre-shared key.
    packet : Packet
        Type COMMAND or FEEDBACK; ``status`` is written for FEEDBACK only.

    Returns
    -------
    bytes
        The packet.
    """
    _check_key(key)
    if packet.type not in (PacketType.COMMAND, PacketType.FEEDBACK):
        raise ValueError(f"encode_data takes COMMAND or FEEDBACK, not {packet.type!r}")
    word = packet.status if packet.type == PacketType.FEEDBACK else 0
    body = _header(packet.type, word) + struct.pack(
        "<QQQQddd",
        packet.session_id,
        packet.seq,
        packet.t_send_ns,
        packet.t_echo_ns,
        *(float(x) for x in packet.v),
    )
    return body + _tag(key, body)


def parse(
    key: bytes, data: bytes, accept: Iterable[PacketType] = tuple(PacketType)
) -> tuple[Reason, Packet | None]:
    """Framing, authentication and field validation of one datagram (no session logic).

    Checks in the order of docs/protocol.md: length >= 4, magic, version, type (known and
    in ``accept``), exact size, tag, then the fields of the authentic packet.

    Parameters
    ----------
    key : bytes
        Pre-shared key.
    data : bytes
        The datagram as received.
    accept : iterable of PacketType
        Types this receiver takes; others are ``Reason.BAD_TYPE``.

    Returns
    -------
    tuple of (Reason, Packet or None)
        The verdict and, if ``Reason.OK``, the packet.
    """
    _check_key(key)
    if not isinstance(data, (bytes, bytearray, memoryview)):  # bytes(80) is 80 zero bytes
        raise TypeError(f"data must be a datagram (bytes), got {type(data).__name__}")
    data = bytes(data)
    if len(data) < 4:
        return Reason.TRUNCATED, None
    if data[0:2] != MAGIC:
        return Reason.BAD_MAGIC, None
    if data[2] != VERSION:
        return Reason.BAD_VERSION, None
    try:
        ptype = PacketType(data[3])
    except ValueError:
        return Reason.BAD_TYPE, None
    if ptype not in set(accept):
        return Reason.BAD_TYPE, None
    size = SIZES[ptype]
    if len(data) < size:
        return Reason.TRUNCATED, None
    if len(data) > size:
        return Reason.OVERSIZED, None
    if not hmac.compare_digest(_tag(key, data[: size - TAG_BYTES]), data[size - TAG_BYTES :]):
        return Reason.BAD_TAG, None
    (word,) = struct.unpack_from("<I", data, 4)
    if ptype == PacketType.HELLO:
        if word != 0:
            return Reason.MALFORMED, None
        return Reason.OK, Packet(type=ptype, nonce_m=data[8:24])
    if ptype == PacketType.HELLO_ACK:
        (sid,) = struct.unpack_from("<Q", data, 8)
        nonce_m, nonce_o = data[16:32], data[32:48]
        if word != 0 or sid != session_id(key, nonce_m, nonce_o):
            return Reason.MALFORMED, None
        return Reason.OK, Packet(type=ptype, session_id=sid, nonce_m=nonce_m, nonce_o=nonce_o)
    bad_word = word != 0 if ptype == PacketType.COMMAND else (word & ~STATUS_MASK) != 0
    sid, seq, t_send, t_echo, v0, v1, v2 = struct.unpack_from("<QQQQddd", data, 8)
    if bad_word or seq == 0 or not all(math.isfinite(x) for x in (v0, v1, v2)):
        return Reason.MALFORMED, None
    packet = Packet(
        type=ptype,
        status=word,
        session_id=sid,
        seq=seq,
        t_send_ns=t_send,
        t_echo_ns=t_echo,
        v=(v0, v1, v2),
    )
    return Reason.OK, packet


@dataclass
class ReplayWindow:
    """Sliding window of the highest accepted sequence number and the 63 below it.

    Attributes
    ----------
    top : int
        Highest accepted sequence number (0: none yet).
    bitmap : int
        Bit i set: ``top - i`` accepted.
    """

    top: int = 0
    bitmap: int = 0

    def check(self, seq: int) -> Reason:
        """Verdict on ``seq`` without changing the window.

        Parameters
        ----------
        seq : int
            Sequence number of an authentic packet.

        Returns
        -------
        Reason
            ``OK``, ``REPLAY`` or ``TOO_OLD``.
        """
        if seq > self.top:
            return Reason.OK
        d = self.top - seq
        if d >= WINDOW_BITS:
            return Reason.TOO_OLD
        return Reason.REPLAY if (self.bitmap >> d) & 1 else Reason.OK

    def update(self, seq: int) -> bool:
        """Mark ``seq`` accepted (after ``check`` gave ``OK``).

        Parameters
        ----------
        seq : int
            The sequence number.

        Returns
        -------
        bool
            True if ``seq`` became the new top.
        """
        if seq > self.top:
            d = seq - self.top
            self.bitmap = 0 if d >= WINDOW_BITS else (self.bitmap << d) & _U64_MAX
            self.bitmap |= 1
            self.top = seq
            return True
        d = self.top - seq
        if d < WINDOW_BITS:
            self.bitmap |= 1 << d
        return False


@dataclass(frozen=True)
class Received:
    """Outcome of an endpoint's ``receive``.

    Attributes
    ----------
    reason : Reason
        The verdict (counted in the endpoint's ``counters``).
    packet : Packet or None
        The accepted packet, None when rejected.
    reply : bytes
        Datagram to send back (onboard: HELLO_ACK to a HELLO), else empty.
    """

    reason: Reason
    packet: Packet | None = None
    reply: bytes = b""


@dataclass
class _Endpoint:
    key: bytes
    session: int | None = None
    window: ReplayWindow = field(default_factory=ReplayWindow)
    tx_seq: int = 0
    counters: dict[Reason, int] = field(default_factory=lambda: {r: 0 for r in Reason})

    def __post_init__(self) -> None:
        _check_key(self.key)

    def _count(self, reason: Reason, packet: Packet | None = None, reply: bytes = b"") -> Received:
        self.counters[reason] += 1
        return Received(reason, packet if reason == Reason.OK else None, reply)

    def _start_session(self, sid: int) -> None:
        self.session = sid
        self.window = ReplayWindow()
        self.tx_seq = 0

    def _accept_data(self, packet: Packet) -> Received:
        verdict = self.window.check(packet.seq)
        if verdict != Reason.OK:
            return self._count(verdict)
        newest = self.window.update(packet.seq)
        return self._count(Reason.OK, replace(packet, newest=newest))

    def _send(
        self,
        ptype: PacketType,
        t_send_ns: int,
        t_echo_ns: int,
        status: int,
        v: Sequence[float],
    ) -> bytes:
        if self.session is None:
            raise LinkStateError("no session: complete the handshake first")
        if self.tx_seq >= _U64_MAX:
            raise LinkStateError("sequence numbers exhausted: start a new session")
        # Checked before a sequence number is used: the receiver would drop the packet as
        # malformed (non-finite) or it could not be packed.
        name = "q" if ptype == PacketType.COMMAND else "y"
        if isinstance(v, (str, bytes)) or len(v) != 3:
            raise ValueError(f"{name} must have 3 components")
        values = tuple(float(x) for x in v)
        if not all(math.isfinite(x) for x in values):
            raise ValueError(f"{name} = {values} must be finite (the receiver drops it)")
        _check_u64(t_send_ns, "t_send_ns")
        _check_u64(t_echo_ns, "t_echo_ns")
        packet = Packet(
            type=ptype,
            status=status,
            session_id=self.session,
            seq=self.tx_seq + 1,
            t_send_ns=int(t_send_ns),
            t_echo_ns=int(t_echo_ns),
            v=values,
        )
        data = encode_data(self.key, packet)
        self.tx_seq += 1
        return data


@dataclass
class Onboard(_Endpoint):
    """Onboard (slave) endpoint: takes HELLO and COMMAND, sends HELLO_ACK and FEEDBACK.

    Attributes
    ----------
    key : bytes
        Pre-shared key, 32 bytes.
    session : int or None
        Current session id.
    pending : int or None
        Session id answered by the last HELLO_ACK, current once a COMMAND of it arrives.
    counters : dict of Reason to int
        Verdicts of every received datagram.
    """

    pending: int | None = None
    #: nonce_m and nonce_o of the last HELLO answered: a copy of that HELLO (duplicated by the
    #: network, or resent before its answer arrived) gets the same HELLO_ACK, so the master's
    #: outstanding nonce and the pending session stay one handshake.
    answered: tuple[bytes, bytes] | None = field(default=None, repr=False)

    def receive(self, data: bytes, nonce_o: bytes | None = None) -> Received:
        """Verdict on one datagram from the master.

        Parameters
        ----------
        data : bytes
            The datagram.
        nonce_o : bytes, optional
            Nonce for the HELLO_ACK (tests only); default a fresh random nonce.  A HELLO with
            the nonce_m of the last one answered is answered again with that answer's nonce.

        Returns
        -------
        Received
            Verdict, packet and, for a HELLO, the HELLO_ACK to send back.
        """
        reason, packet = parse(self.key, data, (PacketType.HELLO, PacketType.COMMAND))
        if packet is None:
            return self._count(reason)
        if packet.type == PacketType.HELLO:
            if self.answered is not None and self.answered[0] == packet.nonce_m:
                nonce = self.answered[1]
            else:
                nonce = secrets.token_bytes(NONCE_BYTES) if nonce_o is None else nonce_o
            reply = encode_hello_ack(self.key, packet.nonce_m, nonce)  # checks the nonce
            nonce = bytes(nonce)
            self.answered = (packet.nonce_m, nonce)  # only once the answer could be made
            sid = session_id(self.key, packet.nonce_m, nonce)
            if sid != self.session:  # a copy of the HELLO that made the current session: no-op
                self.pending = sid
            answered = Packet(
                type=packet.type, session_id=sid, nonce_m=packet.nonce_m, nonce_o=nonce
            )
            return self._count(Reason.OK, answered, reply)
        if self.session is not None and packet.session_id == self.session:
            return self._accept_data(packet)
        if self.pending is not None and packet.session_id == self.pending:
            self._start_session(self.pending)
            self.pending = None
            return self._accept_data(packet)
        if self.session is None and self.pending is None:
            return self._count(Reason.NO_SESSION)
        return self._count(Reason.OLD_SESSION)

    def feedback(self, t_send_ns: int, t_echo_ns: int, status: int, y: Sequence[float]) -> bytes:
        """FEEDBACK y(k) in the current session.

        Parameters
        ----------
        t_send_ns : int
            Onboard clock now, ns.
        t_echo_ns : int
            ``t_send_ns`` of the newest accepted COMMAND.
        status : int
            QS_FLAG_* bits (within ``STATUS_MASK``).
        y : sequence of float
            Haptic feedback y(k), 3 components.

        Returns
        -------
        bytes
            The packet.

        Raises
        ------
        ValueError
            If ``status`` has bits outside ``STATUS_MASK``, ``y`` is not 3 finite numbers, or
            a time is not an integer in ``[0, 2**64 - 1]`` (no sequence number is used then).
        LinkStateError
            Without a session, or with the sequence numbers exhausted.
        """
        if status & ~STATUS_MASK:
            raise ValueError(f"status {status:#x} has bits outside {STATUS_MASK:#x}")
        return self._send(PacketType.FEEDBACK, t_send_ns, t_echo_ns, status, y)


@dataclass
class Master(_Endpoint):
    """Master endpoint: sends HELLO and COMMAND, takes HELLO_ACK and FEEDBACK.

    Attributes
    ----------
    key : bytes
        Pre-shared key, 32 bytes.
    session : int or None
        Current session id.
    pending_nonce : bytes or None
        nonce_m of the HELLO awaiting its HELLO_ACK.
    counters : dict of Reason to int
        Verdicts of every received datagram.
    """

    pending_nonce: bytes | None = None

    def hello(self, nonce_m: bytes | None = None) -> bytes:
        """Start a new session: the HELLO to send.

        Parameters
        ----------
        nonce_m : bytes, optional
            Nonce (tests only); default a fresh random nonce.

        Returns
        -------
        bytes
            The packet.
        """
        nonce = secrets.token_bytes(NONCE_BYTES) if nonce_m is None else nonce_m
        packet = encode_hello(self.key, nonce)  # checks the nonce
        self.pending_nonce = bytes(nonce)  # only once the HELLO could be made
        return packet

    def receive(self, data: bytes) -> Received:
        """Verdict on one datagram from the onboard side.

        Parameters
        ----------
        data : bytes
            The datagram.

        Returns
        -------
        Received
            Verdict and packet.
        """
        reason, packet = parse(self.key, data, (PacketType.HELLO_ACK, PacketType.FEEDBACK))
        if packet is None:
            return self._count(reason)
        if packet.type == PacketType.HELLO_ACK:
            if self.pending_nonce is None or not hmac.compare_digest(
                packet.nonce_m, self.pending_nonce
            ):
                return self._count(Reason.UNSOLICITED)
            self._start_session(packet.session_id)
            self.pending_nonce = None
            return self._count(Reason.OK, packet)
        if self.session is None:
            return self._count(Reason.NO_SESSION)
        if packet.session_id != self.session:
            return self._count(Reason.OLD_SESSION)
        return self._accept_data(packet)

    def command(self, t_send_ns: int, t_echo_ns: int, q: Sequence[float]) -> bytes:
        """COMMAND q(k) in the current session.

        Parameters
        ----------
        t_send_ns : int
            Master clock now, ns.
        t_echo_ns : int
            ``t_send_ns`` of the newest accepted FEEDBACK.
        q : sequence of float
            Master device position q(k), 3 components.

        Returns
        -------
        bytes
            The packet.

        Raises
        ------
        ValueError
            If ``q`` is not 3 finite numbers, or a time is not an integer in ``[0, 2**64 -
            1]`` (no sequence number is used then).
        LinkStateError
            Without a session, or with the sequence numbers exhausted.
        """
        return self._send(PacketType.COMMAND, t_send_ns, t_echo_ns, 0, q)
