"""Coverage-guided fuzzing (atheris) of the Python link decoder, teleop/protocol.py.

Two harnesses in one file, chosen with ``--mode``:

``--mode=raw``
    The input is one datagram, fed to :func:`protocol.parse` (all types accepted), to an
    :class:`protocol.Onboard` that has answered the vectors' HELLO (so the vectors' COMMAND
    is in its pending session) and to a :class:`protocol.Master` that sent that HELLO.
``--mode=signed``
    The input is a sequence of records (format in fuzz/README.md, shared with
    fuzz/c_decoder_fuzz.c): each builds a well-formed packet from the fuzzer's bytes and signs
    it with the test key, so the fuzzer reaches the field checks, the handshake, the sessions
    and the replay window behind the tag check.  Invariants are asserted (a signed,
    uncorrupted packet is never ``bad_tag``; a corrupted one is never ``ok``; counters add
    up; accepted fields are the ones encoded; ...).

Every other argument goes to libFuzzer, e.g.::

    python fuzz/python_decoder_fuzz.py --mode=signed -max_total_time=10 WORK fuzz/corpus/signed

``--line-coverage DIR...`` (no atheris needed) replays the files of the directories through
the harness and prints, as JSON, the line coverage of the decoder functions of protocol.py.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import struct
import sys
import types
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # running from a checkout without `pip install -e .`
    sys.path.insert(0, str(ROOT))

if "--line-coverage" in sys.argv or __name__ != "__main__":
    from quadstep.teleop import protocol
else:
    import atheris

    with atheris.instrument_imports(include=["quadstep.teleop.protocol"]):
        from quadstep.teleop import protocol

KEY = bytes(range(0x40, 0x60))  # the test key of tests/link_vectors.json
NM = bytes.fromhex("000102030405060708090a0b0c0d0e0f")
NO = bytes.fromhex("f0e1d2c3b4a5968778695a4b3c2d1e0f")

R = protocol.Reason
PT = protocol.PacketType
SIZES = {1: 40, 2: 64, 3: 80, 4: 80}
CTL_FIX, CTL_SMALLSEQ, CTL_CORRUPT = 0x04, 0x08, 0x10


def _sign(body: bytes) -> bytes:
    """body || HMAC-SHA256(KEY, body)[:16], computed independently of protocol.py."""
    return body + hmac.new(KEY, body, hashlib.sha256).digest()[:16]


def _sid(nonce_m: bytes, nonce_o: bytes) -> int:
    label = b"quadstep-link-v1 session"
    return struct.unpack("<Q", hmac.new(KEY, label + nonce_m + nonce_o, "sha256").digest()[:8])[0]


def _check(got: protocol.Received, ep: protocol._Endpoint, n_rx: int) -> None:
    assert isinstance(got.reason, R), got
    assert (got.packet is not None) == (got.reason == R.OK), got
    assert sum(ep.counters.values()) == n_rx, ep.counters
    if got.packet is not None and got.packet.newest:
        assert got.packet.seq == ep.window.top


def raw_one_input(data: bytes) -> None:
    """Harness ``raw``: one datagram, as received, to parse() and both endpoints."""
    reason, pkt = protocol.parse(KEY, data)
    assert isinstance(reason, R) and (pkt is not None) == (reason == R.OK)
    if reason == R.OK:
        assert len(data) == SIZES[int(pkt.type)]
    onboard = protocol.Onboard(KEY)
    assert onboard.receive(protocol.encode_hello(KEY, NM), NO).reason == R.OK
    got = onboard.receive(data, NO)
    _check(got, onboard, 2)
    if got.reply:
        assert len(got.reply) == 64 and got.packet.type == PT.HELLO
    master = protocol.Master(KEY)
    master.hello(NM)
    _check(master.receive(data), master, 1)


WINDOW_VERDICTS = (R.OK, R.REPLAY, R.TOO_OLD)


class _WindowModel:
    """An endpoint's replay window, modelled independently of protocol.ReplayWindow
    (docs/protocol.md: the highest accepted sequence number and the 63 below it): the set
    of accepted numbers of the current session.  Reset when the endpoint starts a session
    (its window object is replaced)."""

    def __init__(self) -> None:
        self.window: object = None
        self.top = 0
        self.accepted: set[int] = set()

    def follow(self, endpoint: protocol._Endpoint) -> None:
        if endpoint.window is not self.window:  # a session (re)started: a fresh window
            self.window, self.top, self.accepted = endpoint.window, 0, set()

    def judge(self, got: protocol.Received, seq: int) -> None:
        """The verdict of an authentic data packet of the session, and the model's update."""
        if got.reason not in WINDOW_VERDICTS:
            return
        if seq > self.top:
            want = R.OK
        elif self.top - seq >= protocol.WINDOW_BITS:
            want = R.TOO_OLD
        else:
            want = R.REPLAY if seq in self.accepted else R.OK
        assert got.reason == want, (got.reason, want, seq, self.top)
        if want == R.OK:
            self.accepted.add(seq)
            self.top = max(self.top, seq)


class _Signed:
    """State of one ``signed`` input: both endpoints and their receive counts."""

    def __init__(self) -> None:
        self.onboard = protocol.Onboard(KEY)
        self.master = protocol.Master(KEY)
        self.n_onboard = 0
        self.n_master = 0
        self.master_nonce: bytes | None = None
        self.models = {"onboard": _WindowModel(), "master": _WindowModel()}

    def _data(
        self,
        name: str,
        endpoint: protocol._Endpoint,
        receive: Callable[[bytes], protocol.Received],
        pkt: bytes,
        seq: int,
    ) -> protocol.Received:
        model = self.models[name]
        model.follow(endpoint)
        got = receive(pkt)
        model.follow(endpoint)  # this packet may have started the session (the onboard's)
        model.judge(got, seq)
        return got

    def to_onboard(self, pkt: bytes, nonce_o: bytes | None = None) -> protocol.Received:
        self.n_onboard += 1
        if nonce_o is None and pkt[3] == PT.COMMAND and len(pkt) == SIZES[3]:
            seq = struct.unpack_from("<Q", pkt, 16)[0]
            got = self._data("onboard", self.onboard, self.onboard.receive, pkt, seq)
        else:
            got = self.onboard.receive(pkt, nonce_o)
        _check(got, self.onboard, self.n_onboard)
        return got

    def to_master(self, pkt: bytes) -> protocol.Received:
        self.n_master += 1
        if pkt[3] == PT.FEEDBACK and len(pkt) == SIZES[4]:
            seq = struct.unpack_from("<Q", pkt, 16)[0]
            got = self._data("master", self.master, self.master.receive, pkt, seq)
        else:
            got = self.master.receive(pkt)
        _check(got, self.master, self.n_master)
        if got.reason == R.OK and got.packet.type == PT.HELLO_ACK:
            self.master_nonce = None
        return got

    def record(self, data: bytes, i: int) -> int:
        """Run the record at data[i:]; return the offset of the next one."""
        ctl = data[i]
        ptype = 1 + (ctl & 3)
        size = SIZES[ptype]
        need = 4 + size - 24 + (16 if ptype == 1 else 0) + (1 if ctl & CTL_CORRUPT else 0)
        rec = data[i + 1 : i + 1 + need].ljust(need, b"\0")
        (word,) = struct.unpack_from("<I", rec, 0)
        payload = bytearray(rec[4 : 4 + size - 24])
        if ptype == 2 and ctl & CTL_FIX:  # a HELLO_ACK answering the master's HELLO
            if self.master_nonce is not None:
                payload[8:24] = self.master_nonce
            payload[0:8] = struct.pack("<Q", _sid(bytes(payload[8:24]), bytes(payload[24:40])))
        if ptype in (3, 4):
            if ctl & CTL_FIX:
                if ptype == 3:
                    ob = self.onboard
                    sid = ob.pending if ob.pending is not None else (ob.session or 0)
                else:
                    sid = self.master.session or 0
                payload[0:8] = struct.pack("<Q", sid)
            if ctl & CTL_SMALLSEQ:
                payload[8:16] = struct.pack("<Q", payload[8] & 0x7F)
        pkt = bytearray(_sign(b"QS\x01" + bytes([ptype]) + struct.pack("<I", word) + payload))
        assert len(pkt) == size
        corrupt_at = -1
        if ctl & CTL_CORRUPT:
            corrupt_at = rec[-1] % size
            pkt[corrupt_at] ^= 1 << (ctl >> 5)
        pkt = bytes(pkt)
        if ptype == 1:
            self.master_nonce = bytes(payload[0:16])
            self.master.hello(self.master_nonce)
            got = self.to_onboard(pkt, rec[4 + 16 : 4 + 32])
        elif ptype == 3:
            got = self.to_onboard(pkt)
        else:
            got = self.to_master(pkt)
        if corrupt_at < 0:
            assert got.reason != R.BAD_TAG, got
        else:
            assert got.reason != R.OK, got
            if corrupt_at >= 4:
                assert got.reason == R.BAD_TAG, got
        if got.reason == R.OK and ptype in (3, 4):
            sid, seq, t_send, t_echo = struct.unpack_from("<QQQQ", payload, 0)
            v = struct.unpack_from("<ddd", payload, 32)
            p = got.packet
            assert (p.session_id, p.seq, p.t_send_ns, p.t_echo_ns) == (sid, seq, t_send, t_echo)
            assert p.v == v and all(math.isfinite(x) for x in v) and seq >= 1
            assert p.status == word and (word & ~protocol.STATUS_MASK) == 0
        if ptype == 1 and got.reason == R.OK:
            assert len(got.reply) == 64
            ack = self.to_master(got.reply)
            assert ack.reason == R.OK, ack
        return i + 1 + need


def signed_one_input(data: bytes) -> None:
    """Harness ``signed``: a sequence of records, each a signed packet (fuzz/README.md)."""
    state = _Signed()
    i = 0
    while i < len(data) and i < 4096:
        i = state.record(data, i)


HARNESSES: dict[str, Callable[[bytes], None]] = {"raw": raw_one_input, "signed": signed_one_input}
#: Decoder functions whose line coverage --line-coverage reports.
DECODER_FUNCS = {
    "parse": protocol.parse,
    "ReplayWindow.check": protocol.ReplayWindow.check,
    "ReplayWindow.update": protocol.ReplayWindow.update,
    "_Endpoint._count": protocol._Endpoint._count,
    "_Endpoint._accept_data": protocol._Endpoint._accept_data,
    "Onboard.receive": protocol.Onboard.receive,
    "Master.receive": protocol.Master.receive,
}


def _code_lines(code: types.CodeType) -> set[int]:
    lines = {ln for _, _, ln in code.co_lines() if ln is not None and ln != code.co_firstlineno}
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            lines |= _code_lines(const)
    return lines


def line_coverage(harness: Callable[[bytes], None], files: list[Path]) -> dict:
    """Replay ``files`` through ``harness`` and return the decoder functions' line coverage."""
    target = protocol.__file__
    hit: set[int] = set()

    def local(frame: types.FrameType, event: str, arg: object) -> Callable | None:
        if event == "line":
            hit.add(frame.f_lineno)
        return local

    def global_(frame: types.FrameType, event: str, arg: object) -> Callable | None:
        return local if frame.f_code.co_filename == target else None

    sys.settrace(global_)
    try:
        for f in files:
            harness(f.read_bytes())
    finally:
        sys.settrace(None)
    report: dict = {"inputs": len(files), "functions": {}}
    total = covered = 0
    for name, fn in DECODER_FUNCS.items():
        lines = _code_lines(fn.__code__)
        done = lines & hit
        total, covered = total + len(lines), covered + len(done)
        report["functions"][name] = {
            "lines": len(lines),
            "covered": len(done),
            "missed": sorted(lines - hit),
        }
    report["lines"], report["covered"] = total, covered
    report["percent"] = round(100.0 * covered / total, 1)
    return report


def main(argv: list[str]) -> int:
    """Parse ``--mode`` / ``--line-coverage``; run atheris or the coverage replay."""
    modes = [a.split("=", 1)[1] for a in argv[1:] if a.startswith("--mode=")]
    mode = modes[-1] if modes else "raw"
    harness = HARNESSES[mode]
    rest = [a for a in argv[1:] if not a.startswith("--mode=")]
    if "--line-coverage" in rest:
        dirs = [Path(a) for a in rest if a != "--line-coverage"]
        files = sorted(f for d in dirs for f in d.iterdir() if f.is_file())
        print(json.dumps({"mode": mode, **line_coverage(harness, files)}, indent=1))
        return 0
    atheris.Setup([argv[0], *rest], harness)
    atheris.Fuzz()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
