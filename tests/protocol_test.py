"""Wire protocol of the Internet link: Python (teleop/protocol.py) and C
(firmware_c/link/qs_link.c) against each other through the shared vectors
tests/link_vectors.json, plus every rejection class, the replay window and the counters.

Regenerate the vectors (only when the protocol version changes):
``python tests/protocol_test.py --write-vectors``.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import in_ci
from quadstep.teleop import protocol as proto

ROOT = Path(__file__).resolve().parents[1]
VECTORS = ROOT / "tests" / "link_vectors.json"
LINK_DIR = ROOT / "firmware_c" / "link"
CLI = LINK_DIR / "build" / "qs_link_cli"
KEY = bytes(range(0x40, 0x60))
NM = bytes.fromhex("000102030405060708090a0b0c0d0e0f")
NO = bytes.fromhex("f0e1d2c3b4a5968778695a4b3c2d1e0f")
NM2 = bytes.fromhex("11" * 16)
NO2 = bytes.fromhex("22" * 16)


def _mask(types) -> int:
    return sum(1 << int(t) for t in types)


# ---- one normalised result per step, identical for both implementations -------------------


def _packet_fields(
    reason: proto.Reason, pkt: proto.Packet | None, reply: bytes | None = None
) -> dict:
    out: dict = {"reason": reason.name.lower()}
    if pkt is not None:
        out.update(
            type=int(pkt.type),
            status=pkt.status,
            session_id=pkt.session_id,
            seq=pkt.seq,
            t_send_ns=pkt.t_send_ns,
            t_echo_ns=pkt.t_echo_ns,
            v=list(pkt.v),
            nonce_m=pkt.nonce_m.hex(),
            nonce_o=pkt.nonce_o.hex(),
            newest=bool(pkt.newest),
        )
    if reply is not None:
        out["reply"] = reply.hex()
    return out


class PyRunner:
    """Runs vector steps on teleop/protocol.py."""

    def __init__(self) -> None:
        self.onboard = proto.Onboard(KEY)
        self.master = proto.Master(KEY)

    def run(self, step: dict) -> dict:
        op = step["op"]
        key = bytes.fromhex(step.get("key", KEY.hex()))
        if op == "session":
            nm, no = bytes.fromhex(step["nonce_m"]), bytes.fromhex(step["nonce_o"])
            sid = proto.session_id(key, nm, no)
            return {"session_id": sid}
        if op == "hello":
            return {"packet": proto.encode_hello(key, bytes.fromhex(step["nonce_m"])).hex()}
        if op == "ack":
            nm, no = bytes.fromhex(step["nonce_m"]), bytes.fromhex(step["nonce_o"])
            return {"packet": proto.encode_hello_ack(key, nm, no).hex()}
        if op == "data":
            pkt = proto.Packet(
                type=proto.PacketType(step["type"]),
                status=step["status"],
                session_id=step["session_id"],
                seq=step["seq"],
                t_send_ns=step["t_send_ns"],
                t_echo_ns=step["t_echo_ns"],
                v=tuple(step["v"]),
            )
            return {"packet": proto.encode_data(key, pkt).hex()}
        if op == "parse":
            accept = [t for t in proto.PacketType if step["mask"] >> int(t) & 1]
            reason, pkt = proto.parse(key, bytes.fromhex(step["packet"]), accept)
            return _packet_fields(reason, pkt)
        if op == "reset":
            self.__init__()
            return {"ok": True}
        if op == "orx":
            nonce = bytes.fromhex(step["nonce_o"]) if "nonce_o" in step else None
            r = self.onboard.receive(bytes.fromhex(step["packet"]), nonce)
            return _packet_fields(r.reason, r.packet, r.reply)
        if op == "mrx":
            r = self.master.receive(bytes.fromhex(step["packet"]))
            return _packet_fields(r.reason, r.packet)
        if op == "mhello":
            return {"packet": self.master.hello(bytes.fromhex(step["nonce_m"])).hex()}
        try:
            if op == "mcmd":
                pkt = self.master.command(step["t_send_ns"], step["t_echo_ns"], step["v"])
                return {"packet": pkt.hex()}
            if op == "ofb":
                pkt = self.onboard.feedback(
                    step["t_send_ns"], step["t_echo_ns"], step["status"], step["v"]
                )
                return {"packet": pkt.hex()}
        except proto.LinkStateError:
            return {"error": "state"}
        if op == "counters":
            ep = self.master if step["who"] == "master" else self.onboard
            return {"counters": [ep.counters[r] for r in proto.Reason]}
        raise ValueError(op)


def _hexarg(s: str) -> str:
    return s if s else "-"


def _c_line(step: dict) -> str:
    op, key = step["op"], step.get("key", KEY.hex())
    if op == "session":
        return f"session {key} {step['nonce_m']} {step['nonce_o']}"
    if op == "hello":
        return f"hello {key} {step['nonce_m']}"
    if op == "ack":
        return f"ack {key} {step['nonce_m']} {step['nonce_o']}"
    if op == "data":
        v = " ".join(repr(float(x)) for x in step["v"])
        return (
            f"data {key} {step['type']} {step['session_id']} {step['seq']} {step['t_send_ns']} "
            f"{step['t_echo_ns']} {step['status']} {v}"
        )
    if op == "parse":
        return f"parse {key} {step['mask']} {_hexarg(step['packet'])}"
    if op == "reset":
        return f"endpoint {KEY.hex()}"
    if op == "orx":
        return f"orx {_hexarg(step['packet'])} {step.get('nonce_o', '')}".rstrip()
    if op == "mrx":
        return f"mrx {_hexarg(step['packet'])}"
    if op == "mhello":
        return f"mhello {step['nonce_m']}"
    if op == "mcmd":
        v = " ".join(repr(float(x)) for x in step["v"])
        return f"mcmd {step['t_send_ns']} {step['t_echo_ns']} {v}"
    if op == "ofb":
        v = " ".join(repr(float(x)) for x in step["v"])
        return f"ofb {step['t_send_ns']} {step['t_echo_ns']} {step['status']} {v}"
    if op == "counters":
        return f"counters {step['who']}"
    raise ValueError(op)


def _c_result(step: dict, line: str) -> dict:
    op = step["op"]
    if op == "session":
        return {"session_id": int(line.split()[1])}
    if op == "reset":
        assert line == "ok"
        return {"ok": True}
    if op == "counters":
        return {"counters": [int(x) for x in line.split()]}
    if op in ("hello", "ack", "data", "mhello", "mcmd", "ofb"):
        if line.startswith("error"):
            assert line == "error -2", line
            return {"error": "state"}
        return {"packet": "" if line == "-" else line}
    words = line.split()
    kv = dict(w.split("=", 1) for w in words[1:])
    out: dict = {"reason": words[0]}
    if words[0] == "ok":
        out.update(
            type=int(kv["type"]),
            status=int(kv["status"]),
            session_id=int(kv["session"]),
            seq=int(kv["seq"]),
            t_send_ns=int(kv["t_send"]),
            t_echo_ns=int(kv["t_echo"]),
            v=[float(x) for x in kv["v"].split(",")],
            nonce_m=kv["nonce_m"],
            nonce_o=kv["nonce_o"],
            newest=kv["newest"] == "1",
        )
    if op == "orx":
        out["reply"] = "" if kv["reply"] == "-" else kv["reply"]
    return out


def run_c(steps: list[dict]) -> list[dict]:
    stdin = "".join(_c_line(s) + "\n" for s in steps)
    proc = subprocess.run(
        [str(CLI)], input=stdin, capture_output=True, text=True, check=True, timeout=60
    )
    lines = proc.stdout.splitlines()
    assert len(lines) == len(steps), proc.stdout
    assert "usage" not in lines, [s for s, ln in zip(steps, lines, strict=True) if ln == "usage"]
    return [_c_result(s, ln) for s, ln in zip(steps, lines, strict=True)]


# ---- the vectors ---------------------------------------------------------------------------


def _flip(h: str, i: int, mask: int = 1) -> str:
    b = bytearray.fromhex(h)
    b[i] ^= mask
    return b.hex()


def _retag(h: str, offset: int, data: bytes) -> str:
    """Overwrite bytes at offset and recompute the tag: an authentic but malformed packet."""
    b = bytearray.fromhex(h)
    b[offset : offset + len(data)] = data
    body = bytes(b[: -proto.TAG_BYTES])
    return (body + hmac.new(KEY, body, hashlib.sha256).digest()[: proto.TAG_BYTES]).hex()


def _build_vectors() -> dict:
    """The steps with their inputs resolved; expected results come from PyRunner."""
    groups: dict[str, list[dict]] = {}
    r = PyRunner()
    cmd_mask = _mask([proto.PacketType.HELLO, proto.PacketType.COMMAND])
    all_mask = _mask(proto.PacketType)

    def go(group: str, step: dict, want: str | None = None, newest: bool | None = None) -> dict:
        """Run a step; ``want``/``newest``: the verdict it must have (asserted here, so that a
        regression of the Python protocol cannot be written into the vectors)."""
        res = r.run(step)
        if want is not None:
            assert res["reason"] == want, (step, res)
        if newest is not None:
            assert res["newest"] is newest, (step, res)
        groups.setdefault(group, []).append({**step, "expect": res})
        return res

    sid = proto.session_id(KEY, NM, NO)
    go("stateless", {"op": "session", "nonce_m": NM.hex(), "nonce_o": NO.hex()})
    go("stateless", {"op": "session", "nonce_m": NM2.hex(), "nonce_o": NO2.hex()})
    hello = go("stateless", {"op": "hello", "nonce_m": NM.hex()})["packet"]
    ack = go("stateless", {"op": "ack", "nonce_m": NM.hex(), "nonce_o": NO.hex()})["packet"]
    base = dict(session_id=sid, t_send_ns=1_700_000_000_123_456_789, t_echo_ns=42)
    cmd = go(
        "stateless",
        {"op": "data", "type": 3, "status": 0, "seq": 7, "v": [0.25, -1.5, 1e-3], **base},
    )["packet"]
    fb = go(
        "stateless",
        {"op": "data", "type": 4, "status": 0x0108, "seq": 2**64 - 1, "v": [-0.0, 5e-324, 1e300]}
        | base,
    )["packet"]
    for pkt in (hello, ack, cmd, fb):
        go("stateless", {"op": "parse", "mask": all_mask, "packet": pkt})
    # rejection classes, stateless: name -> (packet, expected reason)
    forged_key = r.run(
        {"op": "data", "key": "00" * 32, "type": 3, "status": 0, "seq": 7, "v": [0, 0, 0]} | base
    )["packet"]
    bad = {
        "truncated_header": (cmd[:6], "truncated"),
        "truncated_body": (cmd[:-2], "truncated"),
        "empty": ("", "truncated"),
        "oversized": (cmd + "00", "oversized"),
        "bad_magic": (_flip(cmd, 0), "bad_magic"),
        "bad_version": (cmd[:4] + "02" + cmd[6:], "bad_version"),
        "bad_version_0": (cmd[:4] + "00" + cmd[6:], "bad_version"),
        "bad_type_unknown": (cmd[:6] + "09" + cmd[8:], "bad_type"),
        "bad_type_direction": (fb, "bad_type"),
        "forged_flip_q": (_flip(cmd, 45), "bad_tag"),
        "forged_flip_tag": (_flip(cmd, 79, 0x80), "bad_tag"),
        "forged_wrong_key": (forged_key, "bad_tag"),
    }
    for name, (pkt, reason) in bad.items():
        res = go("reject", {"op": "parse", "name": name, "mask": cmd_mask, "packet": pkt})
        assert res["reason"] == reason, name
    malformed = {
        "command_reserved_word": {"type": 3, "status": 1, "seq": 1, "v": [0, 0, 0]},
        "feedback_unknown_status_bit": {"type": 4, "status": 1 << 13, "seq": 1, "v": [0, 0, 0]},
        "seq_zero": {"type": 3, "status": 0, "seq": 0, "v": [0, 0, 0]},
        "nan": {"type": 3, "status": 0, "seq": 1, "v": [0, math.nan, 0]},
        "inf": {"type": 4, "status": 0, "seq": 1, "v": [0, 0, -math.inf]},
    }
    for name, fields in malformed.items():
        pkt = proto.encode_data(KEY, proto.Packet(**{**base, **fields, "v": tuple(fields["v"])}))
        if name == "command_reserved_word":  # encode_data writes no status word into a COMMAND
            pkt = bytes.fromhex(_retag(pkt.hex(), 4, b"\x01"))
        res = go("reject", {"op": "parse", "name": name, "mask": all_mask, "packet": pkt.hex()})
        assert res["reason"] == "malformed", name
    # authentic HELLO_ACK whose session id is not the derived one
    bad_ack = _retag(ack, 8, (sid ^ 1).to_bytes(8, "little"))
    res = go(
        "reject", {"op": "parse", "name": "ack_wrong_session", "mask": all_mask, "packet": bad_ack}
    )
    assert res["reason"] == "malformed"

    # ---- stateful scenario ------------------------------------------------------------------
    s = "scenario"
    go(s, {"op": "reset"})
    q = [0.1, -0.2, 0.3]
    c0 = go(s, {"op": "mcmd", "t_send_ns": 1, "t_echo_ns": 0, "v": q})  # no session: error
    assert c0 == {"error": "state"}
    h = go(s, {"op": "mhello", "nonce_m": NM.hex()})["packet"]
    a = go(s, {"op": "orx", "packet": h, "nonce_o": NO.hex()})["reply"]
    early = r.run({"op": "data", "type": 3, "status": 0, "seq": 1, "v": q, **base})["packet"]
    go(s, {"op": "mrx", "packet": a}, "ok")
    go(s, {"op": "mrx", "packet": a}, "unsolicited")  # replayed HELLO_ACK
    cmds = [
        go(s, {"op": "mcmd", "t_send_ns": 1000 + k, "t_echo_ns": 0, "v": [k, 0.5, -k]})["packet"]
        for k in range(1, 71)
    ]
    go(s, {"op": "orx", "packet": cmds[0]}, "ok", newest=True)  # confirms the session
    go(s, {"op": "orx", "packet": cmds[0]}, "replay")
    go(s, {"op": "orx", "packet": cmds[2]}, "ok", newest=True)  # seq 3 before 2
    go(s, {"op": "orx", "packet": cmds[1]}, "ok", newest=False)  # reordered: accepted once
    go(s, {"op": "orx", "packet": cmds[1]}, "replay")
    go(s, {"op": "orx", "packet": cmds[69]}, "ok", newest=True)  # seq 70: window now 7..70
    go(s, {"op": "orx", "packet": cmds[5]}, "too_old")  # seq 6
    go(s, {"op": "orx", "packet": cmds[6]}, "ok", newest=False)  # seq 7: oldest in window
    go(s, {"op": "orx", "packet": cmds[6]}, "replay")
    go(s, {"op": "orx", "packet": _flip(cmds[40], 50)}, "bad_tag")  # forged
    go(s, {"op": "orx", "packet": cmds[40][:-2]}, "truncated")
    go(s, {"op": "orx", "packet": early}, "too_old")  # authentic, seq 1 below the window
    f1 = go(s, {"op": "ofb", "t_send_ns": 555, "t_echo_ns": 1070, "status": 0x8, "v": q})
    f2 = go(s, {"op": "ofb", "t_send_ns": 556, "t_echo_ns": 1070, "status": 0x301, "v": q})
    go(s, {"op": "mrx", "packet": f2["packet"]}, "ok", newest=True)
    go(s, {"op": "mrx", "packet": f1["packet"]}, "ok", newest=False)  # older, in the window
    go(s, {"op": "mrx", "packet": f1["packet"]}, "replay")
    go(s, {"op": "mrx", "packet": cmds[3]}, "bad_type")  # a COMMAND at the master
    go(s, {"op": "counters", "who": "onboard"})
    go(s, {"op": "counters", "who": "master"})
    return {"version": proto.VERSION, "key": KEY.hex(), "groups": groups, **_session_change()}


def _session_change() -> dict:
    """Second scenario: a new handshake (restarted master) replaces the session."""
    steps: list[dict] = []
    r2 = PyRunner()

    def go(step: dict, want: str | None = None) -> dict:
        res = r2.run(step)
        if want is not None:
            assert res["reason"] == want, (step, res)
        steps.append({**step, "expect": res})
        return res

    go({"op": "reset"})
    a = go(
        {
            "op": "orx",
            "packet": go({"op": "mhello", "nonce_m": NM.hex()})["packet"],
            "nonce_o": NO.hex(),
        }
    )["reply"]
    go({"op": "mrx", "packet": a})
    old = [
        go({"op": "mcmd", "t_send_ns": k, "t_echo_ns": 0, "v": [0, 0, k]})["packet"]
        for k in range(1, 4)
    ]
    go({"op": "orx", "packet": old[0]}, "ok")
    go({"op": "orx", "packet": old[1]}, "ok")
    # a new HELLO (as from a restarted master): a new session once confirmed
    fb_old = go({"op": "ofb", "t_send_ns": 9, "t_echo_ns": 2, "status": 0, "v": [1, 2, 3]})
    h2 = go({"op": "mhello", "nonce_m": NM2.hex()})["packet"]
    go({"op": "mrx", "packet": fb_old["packet"]}, "ok")  # old session still current at master
    a2 = go({"op": "orx", "packet": h2, "nonce_o": NO2.hex()}, "ok")["reply"]
    go({"op": "orx", "packet": old[2]}, "ok")  # old session current on board until confirmed
    go({"op": "mrx", "packet": a2}, "ok")
    new = [
        go({"op": "mcmd", "t_send_ns": 100 + k, "t_echo_ns": 0, "v": [k, k, k]})["packet"]
        for k in range(1, 3)
    ]
    go({"op": "orx", "packet": new[0]}, "ok")  # seq 1 of the new session: switches
    go({"op": "orx", "packet": old[2]}, "old_session")
    go({"op": "mrx", "packet": fb_old["packet"]}, "old_session")  # at the master
    go({"op": "orx", "packet": new[1]}, "ok")
    fb_new = go({"op": "ofb", "t_send_ns": 10, "t_echo_ns": 102, "status": 0, "v": [4, 5, 6]})
    go({"op": "mrx", "packet": fb_new["packet"]}, "ok")
    go({"op": "mrx", "packet": a}, "unsolicited")  # stale HELLO_ACK of the first session
    go({"op": "counters", "who": "onboard"})
    go({"op": "counters", "who": "master"})
    # a fresh onboard (rebooted) refuses everything until a handshake
    go({"op": "reset"})
    go({"op": "orx", "packet": new[1]}, "no_session")
    go({"op": "mrx", "packet": fb_new["packet"]}, "no_session")
    go({"op": "counters", "who": "onboard"})
    return {"session_change": steps}


def _load() -> dict:
    return json.loads(VECTORS.read_text())


def _all_groups(v: dict) -> dict[str, list[dict]]:
    return {**v["groups"], "session_change": v["session_change"]}


def _strip(step: dict) -> dict:
    return {k: val for k, val in step.items() if k not in ("expect", "name")}


# ---- tests: Python side ---------------------------------------------------------------------


def test_vectors_are_current():
    assert _load() == json.loads(json.dumps(_build_vectors())), (
        "tests/link_vectors.json differs from what the protocol produces"
    )


@pytest.mark.parametrize("group", ["stateless", "reject", "scenario", "session_change"])
def test_vectors_python(group):
    steps = _all_groups(_load())[group]
    r = PyRunner()
    for step in steps:
        assert r.run(_strip(step)) == step["expect"], step


def test_reject_classes_covered():
    v = _load()
    reasons = {
        s["expect"]["reason"] for g in _all_groups(v).values() for s in g if "reason" in s["expect"]
    }
    assert reasons == {r.name.lower() for r in proto.Reason}


def test_layout_bytes():
    v = _load()["groups"]["stateless"]
    cmd = bytes.fromhex(v[4]["expect"]["packet"])
    assert len(cmd) == 80 and cmd[:4] == b"QS\x01\x03" and cmd[4:8] == bytes(4)
    assert int.from_bytes(cmd[16:24], "little") == 7
    assert cmd[40:48] == bytes.fromhex("000000000000d03f")  # 0.25, binary64 little-endian
    fb = bytes.fromhex(v[5]["expect"]["packet"])
    assert fb[3] == 4 and int.from_bytes(fb[4:8], "little") == 0x0108
    assert fb[16:24] == b"\xff" * 8


def _spec_tag(key: bytes, body: bytes) -> bytes:
    """docs/protocol.md: HMAC-SHA256(K, every byte before the tag), its first 16 bytes."""
    return hmac.new(key, body, hashlib.sha256).digest()[:16]


def _spec_session_id(key: bytes, nonce_m: bytes, nonce_o: bytes) -> int:
    """docs/protocol.md: the first 8 bytes, little-endian, of HMAC-SHA256(K, label || nonces)."""
    mac = hmac.new(key, b"quadstep-link-v1 session" + nonce_m + nonce_o, hashlib.sha256)
    return int.from_bytes(mac.digest()[:8], "little")


def test_stateless_vectors_match_an_encoder_written_from_the_spec():
    """Every packet and session id of the stateless vectors, rebuilt with struct and hmac
    from docs/protocol.md's tables alone (the vectors' expected values come from the
    Python protocol, and test_vectors_python replays them through it: this is the check
    that does not go through teleop/protocol.py, on machines without libsodium too)."""
    v = _load()
    key = bytes.fromhex(v["key"])
    assert v["version"] == 1
    header = struct.Struct("<2sBBI")  # magic, version, type, word
    steps = v["groups"]["stateless"]
    built = 0
    for step in steps:
        want = step["expect"]
        if step["op"] == "session":
            nm, no = bytes.fromhex(step["nonce_m"]), bytes.fromhex(step["nonce_o"])
            assert want["session_id"] == _spec_session_id(key, nm, no)
        elif step["op"] == "hello":
            body = header.pack(b"QS", 1, 1, 0) + bytes.fromhex(step["nonce_m"])
            assert len(body) == 24
            assert want["packet"] == (body + _spec_tag(key, body)).hex()
        elif step["op"] == "ack":
            nm, no = bytes.fromhex(step["nonce_m"]), bytes.fromhex(step["nonce_o"])
            sid = _spec_session_id(key, nm, no)
            body = header.pack(b"QS", 1, 2, 0) + struct.pack("<Q", sid) + nm + no
            assert len(body) == 48
            assert want["packet"] == (body + _spec_tag(key, body)).hex()
        elif step["op"] == "data":
            word = step["status"] if step["type"] == 4 else 0  # COMMAND: reserved, 0
            body = header.pack(b"QS", 1, step["type"], word) + struct.pack(
                "<QQQQ3d",
                step["session_id"],
                step["seq"],
                step["t_send_ns"],
                step["t_echo_ns"],
                *step["v"],
            )
            assert len(body) == 64
            assert want["packet"] == (body + _spec_tag(key, body)).hex()
        elif step["op"] == "parse" and want["reason"] == "ok":
            pkt = bytes.fromhex(step["packet"])
            magic, version, kind, word = header.unpack_from(pkt)
            assert (magic, version, kind) == (b"QS", 1, want["type"])
            assert pkt[-16:] == _spec_tag(key, pkt[:-16])
            if kind == 1:
                assert want["nonce_m"] == pkt[8:24].hex()
            elif kind == 2:
                assert want["session_id"] == struct.unpack_from("<Q", pkt, 8)[0]
                assert (want["nonce_m"], want["nonce_o"]) == (pkt[16:32].hex(), pkt[32:48].hex())
            else:
                sid, seq, t_send, t_echo, *q = struct.unpack_from("<QQQQ3d", pkt, 8)
                assert (want["session_id"], want["seq"]) == (sid, seq)
                assert (want["t_send_ns"], want["t_echo_ns"]) == (t_send, t_echo)
                assert [math.copysign(1, x) for x in want["v"]] == [math.copysign(1, x) for x in q]
                assert want["v"] == q and want["status"] == (word if kind == 4 else 0)
        else:
            continue
        built += 1
    assert built == 10  # two session ids, HELLO, HELLO_ACK, COMMAND, FEEDBACK, and their parses


def test_docs_example_matches_vectors():
    doc = (ROOT / "docs" / "protocol.md").read_text()
    block = doc.split("## Example")[1].split("```")[1]
    rows = [ln[:49] for ln in block.splitlines() if re.match(r"^[0-9a-f]{2} ", ln)]
    shown = "".join("".join(re.findall(r"\b[0-9a-f]{2}\b", row)) for row in rows)
    v = _load()["groups"]["stateless"]
    assert shown == v[2]["expect"]["packet"] + v[4]["expect"]["packet"]


def test_status_mask_matches_runtime_flags():
    header = (ROOT / "firmware_c" / "include" / "qs_runtime.h").read_text()
    flags = dict(re.findall(r"#define (QS_FLAG_\w+)\s+\(1u << (\d+)\)", header))
    # version 1 carries the flags of bits 0..12; a flag added later is above the mask, and
    # the onboard masks it out (teleop/onboard_process.py, qs_link.h)
    later = {"QS_FLAG_COMMAND_LIMITED", "QS_FLAG_VP_MOVE_REFUSED"}
    carried = {int(b) for name, b in flags.items() if name not in later}
    assert sum(1 << b for b in carried) == proto.STATUS_MASK
    assert all((1 << int(flags[name])) & proto.STATUS_MASK == 0 for name in later)
    c_header = (LINK_DIR / "qs_link.h").read_text()
    assert f"QS_LINK_STATUS_MASK 0x{proto.STATUS_MASK:08X}u" in c_header
    for name, size in proto.SIZES.items():
        assert f"#define QS_LINK_{name.name}_SIZE {size}\n" in c_header
    assert f"#define QS_LINK_REASON_COUNT {len(proto.Reason)}\n" in c_header


def test_round_trip_and_window_python():
    m, o = proto.Master(KEY), proto.Onboard(KEY)
    ack = o.receive(m.hello()).reply
    assert m.receive(ack).reason == proto.Reason.OK and m.session == o.pending
    pk = [m.command(k, 0, [k * 0.5, -1.0, 2.0]) for k in range(1, 200)]
    got = o.receive(pk[0])
    assert got.reason == proto.Reason.OK and got.packet.v == (0.5, -1.0, 2.0) and got.packet.newest
    assert o.session == m.session
    for k in range(150, 0, -1):  # heavy reordering
        res = o.receive(pk[k])
        expect = proto.Reason.OK if k > 150 - 64 else proto.Reason.TOO_OLD
        assert res.reason == expect, k
    assert o.receive(pk[150]).reason == proto.Reason.REPLAY
    assert o.counters[proto.Reason.OK] == 1 + 1 + 64
    assert o.counters[proto.Reason.TOO_OLD] == 150 - 64
    fb = o.feedback(5, 6, proto.STATUS_MASK, [1.0, 2.0, 3.0])
    res = m.receive(fb)
    assert res.packet.status == proto.STATUS_MASK and res.packet.seq == 1
    with pytest.raises(ValueError):
        o.feedback(0, 0, 1 << 13, [0, 0, 0])
    with pytest.raises(proto.LinkStateError):
        proto.Master(KEY).command(0, 0, [0, 0, 0])


def test_sender_refuses_what_it_cannot_send_before_using_a_sequence_number():
    """A review's probes: a NaN q was encoded and sent (the onboard side dropped it as
    malformed) and used up seq; a float time raised struct.error after seq += 1; a str key
    of 32 characters failed inside hmac; parse(key, 80) read 80 zero bytes; a short test
    nonce became the pending one."""
    m, o = proto.Master(KEY), proto.Onboard(KEY)
    assert m.receive(o.receive(m.hello()).reply).reason == proto.Reason.OK
    for q, t, needle in (
        ([math.nan, 0.0, 0.0], 1, r"q = \(nan, 0.0, 0.0\) must be finite"),
        ([math.inf, 0.0, 0.0], 1, "must be finite"),
        ([0.0, 0.0], 1, "q must have 3 components"),
        ([0.0, 0.0, 0.0], 0.5, r"t_send_ns = 0.5 must be an integer in \[0, 2\*\*64 - 1\]"),
        ([0.0, 0.0, 0.0], -1, "t_send_ns = -1 must be an integer"),
    ):
        with pytest.raises(ValueError, match=needle):
            m.command(t, 0, q)
        assert m.tx_seq == 0
    first = o.receive(m.command(1, 0, [0.0, 0.0, 0.0]))
    assert first.reason == proto.Reason.OK and first.packet.seq == 1  # no gap
    with pytest.raises(ValueError, match="y = "):
        o.feedback(1, 1, 0, [0.0, math.nan, 0.0])
    assert o.tx_seq == 0
    with pytest.raises(TypeError, match="key must be 32 bytes, got str"):
        proto.Master("k" * 32)
    with pytest.raises(TypeError, match="data must be a datagram"):
        proto.parse(KEY, 80)
    pending = m.pending_nonce
    with pytest.raises(ValueError, match="nonce must be"):
        m.hello(b"short")
    assert m.pending_nonce == pending
    # the onboard side's test nonce_o: a short one became the answered one, and a genuine
    # copy of the same HELLO raised from then on
    m2, o2 = proto.Master(KEY), proto.Onboard(KEY)
    hello = m2.hello()
    with pytest.raises(ValueError, match="nonce must be"):
        o2.receive(hello, b"short")
    assert o2.answered is None
    assert m2.receive(o2.receive(hello).reply).reason == proto.Reason.OK


def test_window_large_jump_and_u64_edge():
    w = proto.ReplayWindow()
    assert w.check(2**64 - 1) == proto.Reason.OK and w.update(2**64 - 1)
    assert w.check(2**64 - 1) == proto.Reason.REPLAY
    assert w.check(2**64 - 64) == proto.Reason.OK and w.check(2**64 - 65) == proto.Reason.TOO_OLD
    assert w.bitmap == 1


# ---- tests: C side ----------------------------------------------------------------------------


def _require_c() -> None:
    ci = in_ci()
    why = None
    if shutil.which("gcc") is None or shutil.which("make") is None:
        why = "gcc/make not found"
    else:
        probe = subprocess.run(
            ["gcc", "-x", "c", "-", "-o", os.devnull, "-lsodium"],
            input="#include <sodium.h>\nint main(void){return sodium_init() < 0;}\n",
            capture_output=True,
            text=True,
        )
        if probe.returncode != 0:
            why = "libsodium (libsodium-dev) not usable: " + probe.stderr.strip()[:200]
    if why:
        if ci:
            pytest.fail(f"CI=true but {why}")
        pytest.skip(why)


@pytest.fixture(scope="module")
def c_link():
    _require_c()
    proc = subprocess.run(
        ["make", "-C", str(LINK_DIR), "test"], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert CLI.exists()
    return proc


def test_c_unit_tests(c_link):
    assert "all checks passed" in c_link.stdout


@pytest.mark.parametrize("group", ["stateless", "reject", "scenario", "session_change"])
def test_vectors_c(c_link, group):
    steps = _all_groups(_load())[group]
    got = run_c([_strip(s) for s in steps])
    for step, res in zip(steps, got, strict=True):
        assert res == step["expect"], step


def _fresh_nonce_steps() -> list[dict]:
    """Two HELLOs (different nonce_m) answered with nonces the onboard side draws itself."""
    steps: list[dict] = [{"op": "reset"}]  # the endpoints, with KEY
    for nm in (NM, NM2):
        hello = PyRunner().run({"op": "mhello", "nonce_m": nm.hex()})["packet"]
        steps.append({"op": "orx", "packet": hello})
    return steps


def _drawn_nonces(results: list[dict]) -> list[bytes]:
    acks = [bytes.fromhex(r["reply"]) for r in results[1:]]  # after the reset
    assert all(len(a) == 64 and a[3] == int(proto.PacketType.HELLO_ACK) for a in acks)
    return [a[32:48] for a in acks]  # nonce_o, docs/protocol.md HELLO_ACK offsets 32..47


def _check_fresh(nonces: list[bytes]) -> None:
    assert len(set(nonces)) == len(nonces), nonces
    assert all(n != bytes(proto.NONCE_BYTES) for n in nonces)


def test_onboard_draws_a_fresh_nonce_per_handshake_python():
    """nonce_o must be fresh randomness: a constant one (e.g. zeros) gives the same session
    id for a replayed HELLO, and a replayed COMMAND of that old session is accepted again
    (a review's mutation of the nonce passed every other test)."""
    r = PyRunner()
    _check_fresh(_drawn_nonces([r.run(step) for step in _fresh_nonce_steps()]))
    # the replay: session 1's HELLO and then its COMMAND, after session 2 started
    master, onboard = proto.Master(KEY), proto.Onboard(KEY)
    hello1 = master.hello()
    ack1 = onboard.receive(hello1).reply
    assert master.receive(ack1).reason == proto.Reason.OK
    cmd1 = master.command(1, 0, (5.0, 0.0, 0.0))
    assert onboard.receive(cmd1).reason == proto.Reason.OK
    ack2 = onboard.receive(master.hello()).reply
    assert master.receive(ack2).reason == proto.Reason.OK
    assert onboard.receive(master.command(2, 0, (0.0, 0.0, 0.0))).reason == proto.Reason.OK
    onboard.receive(hello1)  # replayed: a new pending session with a fresh nonce_o
    assert onboard.receive(cmd1).reason == proto.Reason.OLD_SESSION


def test_onboard_draws_a_fresh_nonce_per_handshake_c(c_link):
    _check_fresh(_drawn_nonces(run_c(_fresh_nonce_steps())))


if __name__ == "__main__":
    if sys.argv[1:] == ["--write-vectors"]:
        VECTORS.write_text(json.dumps(_build_vectors(), indent=1) + "\n")
        print(f"wrote {VECTORS}")
    else:
        sys.exit("usage: python tests/protocol_test.py --write-vectors")


def test_duplicated_hello_keeps_one_handshake_python():
    """A HELLO delivered twice (network duplicate, or a resend before the answer) is answered
    twice with the same HELLO_ACK: the master takes the first, and its COMMANDs are accepted
    (a fresh nonce per copy would leave the onboard side pending another session)."""
    m, o = proto.Master(KEY), proto.Onboard(KEY)
    hello = m.hello()
    first, second = o.receive(hello), o.receive(hello)
    assert first.reply == second.reply and first.reason == second.reason == proto.Reason.OK
    assert m.receive(first.reply).reason == proto.Reason.OK
    assert m.receive(second.reply).reason == proto.Reason.UNSOLICITED
    got = o.receive(m.command(1, 0, [0.1, 0.0, 0.0]))
    assert got.reason == proto.Reason.OK and o.session == m.session
    late = o.receive(hello)  # a late copy after the switch: same answer, nothing pending
    assert late.reply == first.reply and o.pending is None and o.session == m.session
    # a new HELLO (new nonce_m) still starts a new handshake
    assert o.receive(m.hello()).reply != first.reply and o.pending not in (None, o.session)
