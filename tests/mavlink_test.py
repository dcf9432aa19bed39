"""quadstep.teleop.mavlink: SET_ATTITUDE_TARGET frames checked against the MAVLink spec.

The frames are not only decoded with pymavlink: they are parsed here by hand per the
MAVLink 2 serialisation spec (https://mavlink.io/en/guide/serialization.html), with the
wire order and CRC_EXTRA derived independently from the message definition in pymavlink's
bundled common.xml, the X.25 (CRC-16/MCRF4XX) checksum recomputed, and the signature
recomputed with hashlib per https://mavlink.io/en/guide/message_signing.html.
"""

from __future__ import annotations

import hashlib
import math
import socket
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import pymavlink
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from quadstep.teleop.mavlink import (
    MAVLINK_EPOCH_UNIX_S,
    BytesSink,
    MavlinkOutput,
    RateScheduler,
    SigningConfig,
    ThrustModel,
    ThrustSaturationError,
    UdpSink,
    signing_timestamp,
)

# ---- the spec, implemented independently ------------------------------------------------

_TYPES = {  # MAVLink type -> (size, struct code)
    "char": (1, "c"),
    "uint8_t": (1, "B"),
    "int8_t": (1, "b"),
    "uint16_t": (2, "H"),
    "int16_t": (2, "h"),
    "uint32_t": (4, "I"),
    "int32_t": (4, "i"),
    "float": (4, "f"),
    "uint64_t": (8, "Q"),
    "int64_t": (8, "q"),
    "double": (8, "d"),
}


def _common_xml() -> Path:
    root = Path(pymavlink.__file__).parent
    for rel in ("message_definitions/v1.0/common.xml", "dialects/v20/common.xml"):
        if (root / rel).is_file():
            return root / rel
    pytest.fail(f"no common.xml bundled with pymavlink under {root}")


def _message_def(name: str) -> tuple[int, list[tuple[str, str, int]], list[tuple[str, str, int]]]:
    """(id, base fields, extension fields) with (base type, name, array length or 0)."""
    tree = ET.parse(_common_xml())
    for msg in tree.getroot().iter("message"):
        if msg.get("name") != name:
            continue
        base: list[tuple[str, str, int]] = []
        ext: list[tuple[str, str, int]] = []
        target = base
        for child in msg:
            if child.tag == "extensions":
                target = ext
            elif child.tag == "field":
                t = child.get("type", "")
                n = 0
                if "[" in t:
                    t, rest = t.split("[")
                    n = int(rest.rstrip("]"))
                if t == "uint8_t_mavlink_version":
                    t = "uint8_t"
                target.append((t, child.get("name", ""), n))
        return int(msg.get("id", "-1")), base, ext
    pytest.fail(f"{name} not in {_common_xml()}")


def _wire_order(base: list, ext: list) -> list[tuple[str, str, int]]:
    """Spec: base fields stably sorted by element type size, largest first; extensions after."""
    return sorted(base, key=lambda f: -_TYPES[f[0]][0]) + list(ext)


def x25_accumulate(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (X.25 as MAVLink uses it), byte-wise per the spec's reference code."""
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def _crc_extra(name: str, wire_base: list[tuple[str, str, int]]) -> int:
    crc = x25_accumulate(f"{name} ".encode())
    for t, n, length in wire_base:
        crc = x25_accumulate(f"{t} {n} ".encode(), crc)
        if length:
            crc = x25_accumulate(bytes([length]), crc)
    return (crc & 0xFF) ^ (crc >> 8)


def _layout(name: str) -> tuple[int, list[tuple[str, str, int]], int, str]:
    """(msg id, wire order, CRC_EXTRA, little-endian struct format of the full payload)."""
    msgid, base, ext = _message_def(name)
    order = _wire_order(base, ext)
    fmt = "<" + "".join(f"{n or ''}{_TYPES[t][1]}" for t, _, n in order)
    return msgid, order, _crc_extra(name, _wire_order(base, [])), fmt


def parse_v2_frame(frame: bytes, crc_extra: int, secret_key: bytes | None = None) -> dict:
    """Parse one MAVLink 2 frame by hand; assert magic, length, CRC and signature."""
    assert frame[0] == 0xFD, "magic"
    plen, incompat, compat, seq, sysid, compid = frame[1:7]
    msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    header = frame[1:10]
    payload = frame[10 : 10 + plen]
    (crc,) = struct.unpack_from("<H", frame, 10 + plen)
    signed = bool(incompat & 0x01)
    assert incompat & ~0x01 == 0, "unknown incompat flag"
    assert len(frame) == 10 + plen + 2 + (13 if signed else 0), "frame length"
    assert crc == x25_accumulate(bytes([crc_extra]), x25_accumulate(header + payload)), "CRC"
    out = dict(
        len=plen,
        incompat=incompat,
        compat=compat,
        seq=seq,
        sysid=sysid,
        compid=compid,
        msgid=msgid,
        payload=payload,
        signed=signed,
    )
    if signed:
        link_id = frame[12 + plen]
        ts_bytes = frame[13 + plen : 19 + plen]
        sig = frame[19 + plen : 25 + plen]
        out.update(link_id=link_id, timestamp=int.from_bytes(ts_bytes, "little"), signature=sig)
        if secret_key is not None:
            # Signing spec: signature = first 6 bytes of SHA-256(secret_key + header + payload
            # + CRC + link_id + timestamp); the header is the full 10-byte header, magic included.
            crc_bytes = frame[10 + plen : 12 + plen]
            digest = hashlib.sha256(
                secret_key + frame[0:10] + payload + crc_bytes + bytes([link_id]) + ts_bytes
            ).digest()
            out["signature_ok"] = sig == digest[:6]
    return out


def decode_payload(payload: bytes, order: list, fmt: str) -> dict:
    """Undo MAVLink 2 zero-truncation and unpack the fields in wire order."""
    full = struct.calcsize(fmt)
    assert len(payload) <= full
    values = list(struct.unpack(fmt, payload + bytes(full - len(payload))))
    out = {}
    for _t, n, length in order:
        if length:
            out[n] = values[:length]
            del values[:length]
        else:
            out[n] = values.pop(0)
    return out


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


# ---- fixtures --------------------------------------------------------------------------

M, G, HOVER = 1.2, 9.81, 0.42
KEY = bytes(range(32))


class FakeClock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def make_output(sink, **kw) -> MavlinkOutput:
    kw.setdefault("clock", FakeClock())
    model = kw.pop("model", ThrustModel(mass=M, g=G, hover_thrust=HOVER))
    return MavlinkOutput(sink, model, **kw)


# ---- spec derivation -------------------------------------------------------------------


def test_x25_check_value():
    # CRC-16/MCRF4XX catalogue check value of "123456789".
    assert x25_accumulate(b"123456789") == 0x6F91


def test_wire_order_and_crc_extra_from_xml_match_pymavlink():
    msgid, order, crc_extra, fmt = _layout("SET_ATTITUDE_TARGET")
    assert msgid == 82 == mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
    cls = mavlink2.MAVLink_set_attitude_target_message
    assert [n for _, n, _ in order] == cls.ordered_fieldnames
    assert [n for _, n, _ in order] == [
        "time_boot_ms", "q", "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust",
        "target_system", "target_component", "type_mask",
    ]  # fmt: skip
    assert crc_extra == cls.crc_extra
    assert struct.calcsize(fmt) == 39
    # The same derivation reproduces pymavlink's table for every message of common.xml.
    tree = ET.parse(_common_xml())
    for msg in tree.getroot().iter("message"):
        name = msg.get("name", "")
        _, _, extra, _ = _layout(name)
        assert extra == mavlink2.mavlink_map[int(msg.get("id", "-1"))].crc_extra, name


# ---- frames ----------------------------------------------------------------------------


def test_unsigned_frame_by_hand():
    _, order, crc_extra, fmt = _layout("SET_ATTITUDE_TARGET")
    sink = BytesSink()
    clock = FakeClock(50.0)
    out = make_output(sink, clock=clock, source_system=7, source_component=191)
    w = (0.25, -1.5, 0.125)
    lam = 1.1 * M * G
    clock.t = 50.1234
    res = out.send(lam, w)
    (frame,) = sink.frames
    assert frame == res.frame
    p = parse_v2_frame(frame, crc_extra)
    assert p["signed"] is False and p["incompat"] == 0 and p["compat"] == 0
    assert (p["seq"], p["sysid"], p["compid"], p["msgid"]) == (0, 7, 191, 82)
    # type_mask (uint8, 128) is the last field in wire order, so nothing is truncated.
    assert p["len"] == 39
    f = decode_payload(p["payload"], order, fmt)
    assert f["type_mask"] == 128
    assert (f["target_system"], f["target_component"]) == (1, 1)
    assert f["q"] == [1.0, 0.0, 0.0, 0.0]
    assert (f["body_roll_rate"], f["body_pitch_rate"], f["body_yaw_rate"]) == w  # exact in f32
    assert f["thrust"] == f32(HOVER * 1.1)
    assert f["time_boot_ms"] == 123
    # pymavlink agrees.
    m = mavlink2.MAVLink(None).decode(bytearray(frame))
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.type_mask == 128


def test_rates_are_the_runtime_w_in_frd_and_seq_increments():
    _, order, crc_extra, fmt = _layout("SET_ATTITUDE_TARGET")
    sink = BytesSink()
    out = make_output(sink)
    ws = [(0.1, 0.2, -0.3), (-2.0, 0.0, 3.7), (1e-3, -1e-3, 0.0)]
    for w in ws:
        out.send(M * G, w)
    for i, (frame, w) in enumerate(zip(sink.frames, ws, strict=True)):
        p = parse_v2_frame(frame, crc_extra)
        assert p["seq"] == i
        f = decode_payload(p["payload"], order, fmt)
        assert [f["body_roll_rate"], f["body_pitch_rate"], f["body_yaw_rate"]] == [
            f32(x) for x in w
        ]
        assert f["thrust"] == f32(HOVER)


def test_hand_parser_handles_zero_truncation():
    # ATTITUDE_TARGET (83) ends in type_mask too; with type_mask = 0 and thrust = 0 the
    # trailing zero bytes are dropped on the wire (MAVLink 2 payload truncation).
    _, order, crc_extra, fmt = _layout("ATTITUDE_TARGET")
    mav = mavlink2.MAVLink(None, 1, 1)
    msg = mavlink2.MAVLink_attitude_target_message(5, 0, [1, 0, 0, 0], 0.5, 0, 0, 0)
    frame = bytes(msg.pack(mav))
    p = parse_v2_frame(frame, crc_extra)
    assert p["len"] < struct.calcsize(fmt) and p["payload"][-1] != 0
    f = decode_payload(p["payload"], order, fmt)
    assert f["body_roll_rate"] == 0.5 and f["thrust"] == 0.0 and f["type_mask"] == 0


def test_signed_frame_signature_per_spec():
    _, order, crc_extra, fmt = _layout("SET_ATTITUDE_TARGET")
    unix = MAVLINK_EPOCH_UNIX_S + 1000.0
    sink = BytesSink()
    out = make_output(sink, signing=SigningConfig(KEY, link_id=9, wall_clock=lambda: unix))
    results = [out.send(M * G, (0.1, 0.2, 0.3)) for _ in range(3)]
    stamps = []
    for frame, res in zip(sink.frames, results, strict=True):
        p = parse_v2_frame(frame, crc_extra, secret_key=KEY)
        assert p["signed"] and p["incompat"] == 0x01 and p["len"] == 39
        assert p["link_id"] == 9
        # signature = SHA-256(key + header (from magic) + payload + CRC + link id + ts)[:6]
        assert p["signature_ok"]
        assert p["timestamp"] == res.signing_timestamp
        stamps.append(p["timestamp"])
        assert parse_v2_frame(frame, crc_extra, secret_key=bytes(32))["signature_ok"] is False
        f = decode_payload(p["payload"], order, fmt)
        assert f["type_mask"] == 128
    # 10 us units since 2015-01-01; strictly increasing under a frozen wall clock.
    assert stamps[0] == 1000 * 100_000 == signing_timestamp(unix)
    assert stamps == [stamps[0], stamps[0] + 1, stamps[0] + 2]
    # pymavlink accepts it with the key and counts a good signature.
    rx = mavlink2.MAVLink(None)
    rx.signing.secret_key = KEY
    for frame in sink.frames:
        assert rx.decode(bytearray(frame)).get_type() == "SET_ATTITUDE_TARGET"
    assert rx.signing.goodsig_count == 3


def test_signing_timestamp_follows_wall_clock():
    clock = {"t": MAVLINK_EPOCH_UNIX_S + 5.0}
    out = make_output(BytesSink(), signing=SigningConfig(KEY, wall_clock=lambda: clock["t"]))
    a = out.send(M * G, (0, 0, 0)).signing_timestamp
    clock["t"] += 0.5
    b = out.send(M * G, (0, 0, 0)).signing_timestamp
    assert (a, b) == (500_000, 550_000)
    clock["t"] -= 10.0  # wall clock stepped back: still strictly increasing
    assert out.send(M * G, (0, 0, 0)).signing_timestamp == b + 1


def test_signing_config_validation():
    with pytest.raises(ValueError):
        SigningConfig(b"short")
    with pytest.raises(ValueError):
        SigningConfig(KEY, link_id=256)


def _udp_receiver() -> socket.socket:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    return rx


def test_udp_loopback_signed():
    _, order, crc_extra, fmt = _layout("SET_ATTITUDE_TARGET")
    rx = _udp_receiver()
    try:
        with UdpSink("127.0.0.1", rx.getsockname()[1]) as sink:
            out = make_output(sink, signing=SigningConfig(KEY, link_id=1))
            ws = [(0.5, -0.5, 0.25), (0.0, 1.0, -1.0)]
            sent = [out.send(0.8 * M * G, w) for w in ws]
            for i, (w, res) in enumerate(zip(ws, sent, strict=True)):
                data, _ = rx.recvfrom(2048)
                assert data == res.frame
                p = parse_v2_frame(data, crc_extra, secret_key=KEY)
                assert p["seq"] == i and p["signature_ok"]
                f = decode_payload(p["payload"], order, fmt)
                assert (f["body_roll_rate"], f["body_pitch_rate"], f["body_yaw_rate"]) == w
                assert f["thrust"] == f32(0.8 * HOVER) and f["type_mask"] == 128
    finally:
        rx.close()


def test_udp_loopback_through_mavutil_connection():
    from pymavlink import mavutil

    _, order, crc_extra, fmt = _layout("SET_ATTITUDE_TARGET")
    rx = _udp_receiver()
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rx.getsockname()[1]}")
    try:
        out = make_output(conn)
        out.send(M * G, (0.1, 0.2, 0.3))
        data, _ = rx.recvfrom(2048)
        p = parse_v2_frame(data, crc_extra)
        assert p["msgid"] == 82
        assert decode_payload(p["payload"], order, fmt)["type_mask"] == 128
    finally:
        conn.close()
        rx.close()


# ---- thrust model ----------------------------------------------------------------------


def test_linear_thrust_model():
    tm = ThrustModel(mass=M, g=G, hover_thrust=HOVER)
    assert tm.normalise(M * G).value == pytest.approx(HOVER)
    assert tm.normalise(0.5 * M * G).value == pytest.approx(0.5 * HOVER)
    r = tm.normalise(0.0)
    assert r.value == 0.0 and not r.clamped


def test_quadratic_thrust_model():
    tm = ThrustModel(mass=M, g=G, hover_thrust=HOVER, model="quadratic")
    assert tm.normalise(M * G).value == pytest.approx(HOVER)
    # T = T_hover (u/h)^2  <=>  u = h sqrt(T/T_hover)
    u = tm.normalise(2.0 * M * G).value
    assert M * G * (u / HOVER) ** 2 == pytest.approx(2.0 * M * G)


@pytest.mark.parametrize("model", ["linear", "quadratic"])
def test_thrust_clamping_is_flagged_or_raises(model):
    tm = ThrustModel(mass=M, g=G, hover_thrust=HOVER, model=model)
    hi = tm.normalise(100.0 * M * G)
    assert hi.value == 1.0 and hi.clamped and hi.unclamped > 1.0
    lo = tm.normalise(-1.0)
    assert lo.value == 0.0 and lo.clamped and lo.unclamped < 0.0
    assert not tm.normalise(M * G).clamped
    strict = ThrustModel(mass=M, g=G, hover_thrust=HOVER, model=model, saturation="raise")
    with pytest.raises(ThrustSaturationError):
        strict.normalise(100.0 * M * G)
    with pytest.raises(ThrustSaturationError):
        strict.normalise(-1.0)
    with pytest.raises(ValueError):
        tm.normalise(math.nan)


def test_clamped_thrust_counted_by_output_and_sent_as_one():
    _, order, crc_extra, fmt = _layout("SET_ATTITUDE_TARGET")
    sink = BytesSink()
    out = make_output(sink)
    res = out.send(10.0 * M * G, (0, 0, 0))
    assert res.thrust.clamped and out.thrust_clamped_count == 1
    f = decode_payload(parse_v2_frame(sink.frames[0], crc_extra)["payload"], order, fmt)
    assert f["thrust"] == 1.0
    with pytest.raises(ValueError):
        out.send(M * G, (0.0, math.inf, 0.0))
    with pytest.raises(ValueError):
        out.send(M * G, (0.0, 0.0))
    # a review's probes: struct.error / "cannot convert float NaN" instead of a ValueError
    with pytest.raises(ValueError, match="beyond float32"):
        out.send(M * G, (1e300, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"time_boot_ms = -1 must be an integer in \[0, 2\^32"):
        out.encode(M * G, (0.0, 0.0, 0.0), time_boot_ms=-1)
    with pytest.raises(ValueError, match="time_boot_ms = 1.5 must be an integer"):
        out.encode(M * G, (0.0, 0.0, 0.0), time_boot_ms=1.5)
    with pytest.raises(ValueError, match="t = nan s must be finite"):
        out.send(M * G, (0.0, 0.0, 0.0), t=math.nan)


@pytest.mark.parametrize(
    "kw",
    [
        dict(mass=0.0),
        dict(hover_thrust=0.0),
        dict(hover_thrust=1.0),
        dict(model="cubic"),
        dict(mass=1e200, g=1e200),  # m g = inf: every thrust normalised to 0, unflagged
    ],
)
def test_thrust_model_validation(kw):
    args = dict(mass=M, g=G, hover_thrust=HOVER) | kw
    with pytest.raises(ValueError):
        ThrustModel(**args)


# ---- rate ------------------------------------------------------------------------------


@pytest.mark.parametrize("rate", [50.0, 100.0, 250.0])
def test_scheduler_rate_from_fast_loop(rate):
    s = RateScheduler(rate)
    loop_hz, duration = 1000.0, 4.0
    times = [k / loop_hz for k in range(int(duration * loop_hz))]
    sent = [t for t in times if s.due(t)]
    assert len(sent) == pytest.approx(rate * duration, abs=1)
    gaps = [b - a for a, b in zip(sent, sent[1:], strict=False)]
    assert min(gaps) >= 1.0 / rate - 1.0 / loop_hz - 1e-9  # never faster than the rate
    assert (sent[-1] - sent[0]) / (len(sent) - 1) == pytest.approx(1.0 / rate, rel=1e-3)


def test_scheduler_jittery_loop_keeps_mean_rate():
    s = RateScheduler(50.0)
    t, sent = 0.0, 0
    for k in range(3000):
        t += 0.001 + 0.0007 * ((k * 7919) % 3 - 1)  # 0.3 .. 1.7 ms steps, mean 1 ms
        sent += s.due(t)
    assert sent == pytest.approx(50.0 * t, abs=1)


def test_scheduler_stall_no_burst_and_validation():
    s = RateScheduler(50.0)
    assert s.due(0.0) and not s.due(0.01) and s.due(0.02)
    assert s.due(1.0)  # after a stall: one frame, then the grid restarts
    assert not s.due(1.001) and not s.due(1.019) and s.due(1.02)
    for bad in (49.9, 0.0, math.inf, math.nan):
        with pytest.raises(ValueError):
            RateScheduler(bad)
    with pytest.raises(ValueError):
        MavlinkOutput(BytesSink(), ThrustModel(mass=M, hover_thrust=HOVER), rate_hz=20.0)


def test_offer_sends_at_configured_rate():
    clock = FakeClock(0.0)
    sink = BytesSink()
    out = make_output(sink, clock=clock, rate_hz=100.0)
    for k in range(2000):  # 2 s at 1 kHz
        clock.t = k / 1000.0
        out.offer(M * G, (0.0, 0.0, 0.1))
    assert len(sink.frames) == 200
    _, order, crc_extra, fmt = _layout("SET_ATTITUDE_TARGET")
    stamps = [
        decode_payload(parse_v2_frame(fr, crc_extra)["payload"], order, fmt)["time_boot_ms"]
        for fr in sink.frames
    ]
    assert stamps[:3] == [0, 10, 20] and stamps[-1] == 1990
    seqs = [parse_v2_frame(fr, crc_extra)["seq"] for fr in sink.frames]
    assert seqs == [k % 256 for k in range(200)]
