"""Regenerate the seed corpora fuzz/corpus/{raw,signed}/ from tests/link_vectors.json.

``raw/``: distinct datagrams of the vectors (valid ones under the test key and every rejection
class).  ``signed/``: record sequences in the signed harnesses' input format (fuzz/README.md)
built from the vectors' fields: handshake, COMMAND/FEEDBACK in the session, reordering,
replay, too-old, and one of each ``malformed`` class.  Deterministic; run
``python fuzz/make_corpus.py`` and commit the result.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import struct
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VECTORS = ROOT / "tests" / "link_vectors.json"
CORPUS = ROOT / "fuzz" / "corpus"
RAW_MAX = 36
CTL_FIX, CTL_SMALLSEQ, CTL_CORRUPT = 0x04, 0x08, 0x10


def _raw_seeds(vectors: dict) -> list[bytes]:
    seen: dict[bytes, None] = {}
    for group in ("stateless", "reject", "scenario"):
        for step in vectors["groups"][group]:
            expect = step.get("expect", {})
            for hexed in (step.get("packet"), expect.get("packet"), expect.get("reply")):
                if hexed is not None and isinstance(expect, dict):
                    seen.setdefault(bytes.fromhex(hexed), None)
    seeds = list(seen)
    # Keep every short/odd packet, then fill up with the (many, similar) 80-byte COMMANDs.
    odd = [s for s in seeds if len(s) != 80]
    return (odd + [s for s in seeds if len(s) == 80])[:RAW_MAX]


def hello(nonce_m: bytes, nonce_o: bytes, word: int = 0, ctl: int = 0) -> bytes:
    return bytes([ctl | 0]) + struct.pack("<I", word) + nonce_m + nonce_o


def ack(nonce_m: bytes, nonce_o: bytes, sid: int = 0, ctl: int = CTL_FIX) -> bytes:
    return bytes([ctl | 1]) + struct.pack("<IQ", 0, sid) + nonce_m + nonce_o


def data(
    ptype: int,
    seq: int,
    v: list[float],
    t_send: int = 0,
    t_echo: int = 0,
    word: int = 0,
    sid: int = 0,
    ctl: int = CTL_FIX,
) -> bytes:
    body = struct.pack("<IQQQQddd", word, sid, seq, t_send, t_echo, *v)
    return bytes([ctl | (ptype - 1)]) + body


def _signed_seeds(vectors: dict) -> list[bytes]:
    steps = vectors["groups"]["stateless"]
    nm = bytes.fromhex(steps[0]["nonce_m"])
    no = bytes.fromhex(steps[0]["nonce_o"])
    cmd = next(s for s in steps if s["op"] == "data" and s["type"] == 3)
    fb = next(s for s in steps if s["op"] == "data" and s["type"] == 4)
    mcmds = [s for s in vectors["groups"]["scenario"] if s["op"] == "mcmd"][1:9]
    hs = hello(nm, no)
    c7 = data(3, cmd["seq"], cmd["v"], cmd["t_send_ns"], cmd["t_echo_ns"])
    f1 = data(4, 1, fb["v"], fb["t_send_ns"], fb["t_echo_ns"], word=fb["status"])
    run = b"".join(
        data(3, k + 1, s["v"], s["t_send_ns"], s["t_echo_ns"]) for k, s in enumerate(mcmds)
    )
    nan = float("nan")
    return [
        hs,
        hello(nm, no, word=1),
        hs + c7,
        hs + c7 + f1,
        hs + run,
        hs + run + data(3, 3, [0.0, 0.0, 0.0]),  # replay
        hs + data(3, 200, [1.0, 2.0, 3.0]) + data(3, 100, [1.0, 2.0, 3.0]),  # too old
        # the window's edge: 65 then 1 (64 below the top: too old) and 2 (63 below: accepted)
        hs + data(3, 65, [1.0] * 3) + data(3, 1, [1.0] * 3) + data(3, 2, [1.0] * 3),
        hs + data(3, 5, [1.0] * 3) + data(3, 2, [1.0] * 3) + data(3, 4, [1.0] * 3),  # reorder
        hs + data(3, 0, [1.0] * 3),  # seq 0
        hs + data(3, 1, [nan, 0.0, 0.0]),
        hs + data(3, 1, [0.0, float("inf"), 0.0]),
        hs + data(3, 1, [1.0] * 3, word=1),  # reserved word of a COMMAND
        hs + c7 + data(4, 1, [0.0] * 3, word=0x2000),  # status outside the mask
        hs + c7 + data(4, 1, [0.0] * 3, word=0x1FFF),
        hs + data(3, 1, [1.0] * 3, sid=1, ctl=0),  # another session
        data(3, 1, [1.0] * 3, ctl=0),  # no session
        data(4, 1, [1.0] * 3, ctl=0),
        hs + ack(nm, no),  # replayed HELLO_ACK: unsolicited
        hello(nm, no) + hello(no, nm) + data(3, 1, [1.0] * 3),  # pending replaced
        ack(nm, no, sid=12345, ctl=0),  # wrong session id
        hs + data(3, 9, [0.5] * 3, ctl=CTL_FIX | CTL_SMALLSEQ) * 3,
        hs + c7[:-1] + b"\x00" + data(3, 1, [1.0] * 3, ctl=CTL_FIX | CTL_CORRUPT) + b"\x07",
        hs + c7 + bytes([CTL_CORRUPT | 0x60 | 3]) + bytes(57) + b"\x40",
    ]


def write(directory: Path, seeds: list[bytes]) -> None:
    if directory.exists():
        shutil.rmtree(directory)
    directory.mkdir(parents=True)
    for seed in seeds:
        (directory / hashlib.sha1(seed).hexdigest()).write_bytes(seed)


def main() -> None:
    """Write fuzz/corpus/raw/ and fuzz/corpus/signed/ (file name: SHA-1 of the content)."""
    vectors = json.loads(VECTORS.read_text())
    write(CORPUS / "raw", _raw_seeds(vectors))
    write(CORPUS / "signed", _signed_seeds(vectors))


if __name__ == "__main__":
    main()
