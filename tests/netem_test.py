"""Linux netem in a network namespace (quadstep.teleop.netem).

The statistical test creates its own namespace with a netem qdisc on its loopback, runs a
UDP echo and a pinging client inside it (``ip netns exec``, the venv's Python) and checks
the round-trip delay and the echo rate against the configured values.  On loopback netem
acts once per one-way trip, so a round trip takes ``2 * delay`` and survives with
probability ``(1 - loss) ** 2``.  It needs root, iproute2 and the kernel's sch_netem;
:func:`quadstep.teleop.netem.probe` tries that for real and the test skips with its reason
when something is missing.  The option mapping and validation are tested everywhere.
"""

from __future__ import annotations

import json
import math
import os
import select
import shutil
import statistics
import subprocess
import sys
import threading

import pytest
from quadstep.teleop import netem
from quadstep.teleop.netem import Namespace, NetemError
from quadstep.teleop.relay import Impairment, Relay

ECHO = r"""
import socket
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
while True:
    data, source = s.recvfrom(2048)
    s.sendto(data, source)
"""

# argv: port, count, interval [s], linger [s].  Prints one JSON object.
CLIENT = r"""
import json, selectors, socket, struct, sys, time
port, count = int(sys.argv[1]), int(sys.argv[2])
interval, linger = float(sys.argv[3]), float(sys.argv[4])
frame = struct.Struct("<Id")
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
s.setblocking(False)
sel = selectors.DefaultSelector()
sel.register(s, selectors.EVENT_READ)
rtt, copies, sent, errors = {}, 0, 0, 0
start = time.monotonic()
end = start + count * interval + linger
seq = 0
while True:
    now = time.monotonic()
    if now >= end:
        break
    if seq < count and now >= start + seq * interval:
        try:
            s.sendto(frame.pack(seq, time.monotonic()).ljust(80, b"\0"), ("127.0.0.1", port))
            sent += 1
        except OSError:
            errors += 1
        seq += 1
        continue
    due = start + seq * interval if seq < count else end
    for _ in sel.select(max(0.0, min(due, end) - time.monotonic())):
        while True:
            try:
                data = s.recv(2048)
            except BlockingIOError:
                break
            k, t = frame.unpack_from(data)
            copies += 1
            rtt.setdefault(k, time.monotonic() - t)
print(json.dumps({"sent": sent, "send_errors": errors, "copies": copies, "rtt": rtt}))
"""


@pytest.fixture(scope="module")
def netem_reason() -> str | None:
    return netem.probe()


def test_probe_says_why_without_iproute2(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))  # an empty directory: no `ip`, no `tc`
    monkeypatch.setattr(netem, "SBIN_DIRS", ())
    reason = netem.probe()
    assert reason is not None and "`ip` (iproute2) not installed" in reason


def test_probe_reason_names_the_failing_step(netem_reason):
    # Whatever this machine lacks, the reason says which step failed and with what message.
    if netem_reason is None:
        pytest.skip("netem works here: no reason to inspect")
    assert any(
        key in netem_reason
        for key in ("not installed", "network namespace", "netem qdisc", "lo up", "could not")
    ), netem_reason


def test_netem_arguments_map_the_relay_semantics():
    assert netem.netem_arguments() == []
    assert netem.netem_arguments(delay_ms=50, loss=0.2) == ["delay", "50000us"] + [
        "loss",
        "random",
        "20%",
    ]
    # Uniform in [delay, delay + jitter]: netem's delay D J is uniform in [D - J, D + J].
    assert netem.netem_arguments(delay_ms=40, jitter_ms=10) == ["delay", "45000us", "5000us"]
    assert netem.netem_arguments(delay_ms=1, duplicate=0.05, reorder=0.25) == [
        "delay",
        "1000us",
        "duplicate",
        "5%",
        "reorder",
        "25%",
    ]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"loss": 1.5}, r"loss = 1\.5 .*\[0, 1\]"),
        ({"duplicate": -0.1}, r"duplicate .*\[0, 1\]"),
        ({"delay_ms": -1.0}, r"delay_ms .*>= 0"),
        ({"jitter_ms": math.nan}, r"jitter_ms .*finite"),
        ({"reorder": 0.3}, r"reorder .*needs delay_ms > 0"),
        ({"name": "bad/name"}, r"name 'bad/name'"),
        ({"name": ""}, r"name ''"),
    ],
)
def test_namespace_validation_names_the_parameter(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Namespace(**kwargs)


def test_namespace_argv_creates_nothing_until_entered():
    ns = Namespace(name="qs-argv-test", delay_ms=5)
    tools = netem.find_tools()
    ip = tools[0] if isinstance(tools, tuple) else "ip"
    assert ns.argv(["python3", "-c", "pass"]) == [
        ip,
        "netns",
        "exec",
        "qs-argv-test",
        "python3",
        "-c",
        "pass",
    ]
    assert Namespace().name != Namespace().name


def _namespaces() -> str:
    return subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


def test_failed_setup_deletes_the_namespace(netem_reason):
    """Where namespaces work but netem does not, entering fails with tc's message and
    leaves no namespace behind."""
    if netem_reason is None:
        pytest.skip("netem works here, so attaching it cannot fail")
    if "netem qdisc" not in netem_reason:
        pytest.skip(f"cannot create a network namespace here: {netem_reason}")
    ns = Namespace(delay_ms=1)
    with pytest.raises(NetemError, match="cannot attach the netem qdisc.*said: .+"):
        ns.__enter__()
    assert ns.name not in _namespaces()


def test_namespace_is_deleted_on_error_in_the_body(require_netem):
    require_netem()
    ns = Namespace(delay_ms=1)
    with pytest.raises(RuntimeError, match="body failed"), ns:
        assert ns.name in _namespaces()
        raise RuntimeError("body failed")
    assert ns.name not in _namespaces()


def _read_line(proc: subprocess.Popen, timeout: float) -> str:
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    if not ready:
        raise AssertionError(f"no line within {timeout} s from {proc.args}")
    return proc.stdout.readline().strip()


DELAY, LOSS = 0.050, 0.2  # one way
COUNT, INTERVAL, LINGER = 500, 0.004, 0.5


def _echo_experiment(wrap, relay: Impairment | None = None) -> dict:
    """Run ECHO and CLIENT (argv through ``wrap``); with ``relay``, the client pings the echo
    through a Relay impairing both directions with it."""
    python = sys.executable
    server = subprocess.Popen(
        wrap([python, "-c", ECHO]), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        port = int(_read_line(server, timeout=10))

        def ping(target: int) -> subprocess.CompletedProcess:
            argv = [python, "-c", CLIENT, str(target), str(COUNT), str(INTERVAL), str(LINGER)]
            return subprocess.run(wrap(argv), capture_output=True, text=True, timeout=30)

        if relay is None:
            client = ping(port)
        else:
            with Relay(("127.0.0.1", 0), ("127.0.0.1", port), relay, relay, seed=1) as r:
                stop = threading.Event()
                thread = threading.Thread(target=r.serve, args=(stop,), daemon=True)
                thread.start()
                try:
                    client = ping(r.listen_address[1])
                finally:
                    stop.set()
                    thread.join(timeout=5)
    finally:
        server.kill()
        server.communicate(timeout=10)
    assert client.returncode == 0, client.stderr
    return json.loads(client.stdout)


def _check_round_trips(result: dict) -> None:
    assert result["send_errors"] == 0, result["send_errors"]
    sent = result["sent"]
    assert sent == COUNT
    rtt = list(result["rtt"].values())
    # Impaired once out and once back: 2 * delay, survival (1 - loss)^2 per ping.
    p_echo = (1.0 - LOSS) ** 2
    band = 5.0 * math.sqrt(sent * p_echo * (1.0 - p_echo))
    assert abs(len(rtt) - sent * p_echo) <= band, (len(rtt), sent * p_echo)
    assert min(rtt) >= 2 * DELAY - 0.001
    assert statistics.median(rtt) == pytest.approx(2 * DELAY, abs=0.020)
    assert result["copies"] == len(rtt)  # no duplication configured


def test_udp_echo_in_a_netem_namespace_has_the_delay_and_loss(require_netem):
    require_netem()
    assert os.access(sys.executable, os.X_OK) and shutil.which("ip")
    with Namespace(delay_ms=DELAY * 1000, loss=LOSS) as ns:
        result = _echo_experiment(ns.argv)
    _check_round_trips(result)


def test_the_same_experiment_through_the_relay_has_the_same_statistics():
    """The relay with the same one-way impairments gives what netem on lo must give; this
    also runs the echo and client programs of the netem test where netem is missing."""
    result = _echo_experiment(list, relay=Impairment(delay_ms=DELAY * 1000, loss=LOSS))
    _check_round_trips(result)


def test_the_experiment_without_impairment_echoes_everything_at_once():
    result = _echo_experiment(list)
    assert result["sent"] == COUNT and len(result["rtt"]) == COUNT
    assert statistics.median(result["rtt"].values()) < 0.010
