"""The UDP impairment relay (quadstep.teleop.relay) on real loopback sockets.

A thread-run UDP echo stands for the onboard process and a plain socket for the master; the
datagrams carry a sequence number and their send time (monotonic clock, shared by all
threads and processes of the machine), so delay, loss, duplication and reordering are
measured from what actually arrives and compared with the configured values: delays within
a tolerance, probabilities within a binomial 5-sigma band.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import select
import signal
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from quadstep.teleop import relay as relay_mod
from quadstep.teleop.relay import Impairment, Relay

from quadstep.config import parse_address

LOCAL = "127.0.0.1"
FRAME = struct.Struct("<Id")  # seq, send time [s]
SIZE = 80  # a COMMAND / FEEDBACK datagram of docs/protocol.md


def payload(seq: int) -> bytes:
    return FRAME.pack(seq, time.monotonic()).ljust(SIZE, b"\0")


def unpack(data: bytes) -> tuple[int, float]:
    return FRAME.unpack_from(data)


class Echo:
    """The "onboard": records (receipt time, datagram) and echoes every datagram."""

    def __init__(self, reply: bool = True) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((LOCAL, 0))
        self.sock.settimeout(0.05)
        self.reply = reply
        self.received: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, source = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                return
            self.received.append((time.monotonic(), data))
            if self.reply:
                self.sock.sendto(data, source)

    def seqs(self) -> list[int]:
        return [unpack(d)[0] for _, d in self.received]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


def master_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    sock.bind((LOCAL, 0))
    return sock


@contextlib.contextmanager
def running(
    up: Impairment | None = None, down: Impairment | None = None, seed: int = 0, **echo_kw
) -> Iterator[tuple[Relay, Echo]]:
    up = Impairment() if up is None else up
    down = Impairment() if down is None else down
    echo = Echo(**echo_kw)
    relay = Relay((LOCAL, 0), echo.address, up, down, seed=seed)
    stop = threading.Event()
    thread = threading.Thread(target=relay.serve, args=(stop,), daemon=True)
    thread.start()
    try:
        yield relay, echo
    finally:
        stop.set()
        thread.join(timeout=2)
        assert not thread.is_alive(), "Relay.serve did not return after stop was set"
        relay.close()
        echo.close()


def send_paced(sock: socket.socket, dest, n: int, every: int = 20, pause: float = 0.001) -> None:
    """Send seq 0..n-1, pausing after every ``every`` so no socket buffer overflows."""
    for seq in range(n):
        sock.sendto(payload(seq), dest)
        if (seq + 1) % every == 0:
            time.sleep(pause)


def drain(sock: socket.socket, quiet: float = 0.3) -> list[tuple[float, bytes]]:
    """Everything that arrives until nothing has for ``quiet`` seconds."""
    got = []
    sock.settimeout(quiet)
    while True:
        try:
            data = sock.recv(2048)
        except TimeoutError:
            return got
        got.append((time.monotonic(), data))


def settle(relay: Relay, timeout: float = 3.0) -> dict:
    """Wait until nothing is scheduled any more, then a little for the echo thread."""
    end = time.monotonic() + timeout
    while True:
        stats = relay.stats()
        if stats["up"]["pending"] == 0 and stats["down"]["pending"] == 0:
            break
        assert time.monotonic() < end, f"relay still has pending datagrams: {stats}"
        time.sleep(0.01)
    time.sleep(0.1)
    return relay.stats()


def band(n: int, p: float) -> float:
    """5-sigma half width of a binomial count."""
    return 5.0 * math.sqrt(n * p * (1.0 - p))


def check_conservation(stats: dict) -> None:
    for d in ("up", "down"):
        s = stats[d]
        assert s["pending"] == 0
        assert s["received"] - s["dropped"] + s["duplicated"] == (
            s["delivered"] + s["send_errors"] + s["no_master"]
        ), (d, s)


def ping(sock: socket.socket, dest, seq: int, timeout: float = 1.0) -> float:
    """Round-trip time [s] of one datagram."""
    sock.settimeout(timeout)
    t0 = time.monotonic()
    sock.sendto(payload(seq), dest)
    while True:
        data = sock.recv(2048)
        if unpack(data)[0] == seq:
            return time.monotonic() - t0


# ---- Impairment ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value", "bound"),
    [
        ("loss", 1.5, "[0, 1]"),
        ("loss", -0.1, "[0, 1]"),
        ("duplicate", 2.0, "[0, 1]"),
        ("reorder", math.nan, "[0, 1]"),
        ("delay_ms", -1.0, ">= 0"),
        ("jitter_ms", math.inf, "finite"),
        ("reorder_ms", math.nan, "finite"),
        ("delay_ms", "5", "real number"),
        ("loss", True, "real number"),
    ],
)
def test_invalid_impairment_names_the_field_and_bound(field, value, bound):
    with pytest.raises(ValueError, match=rf"Impairment\.{field}\b") as info:
        Impairment(**{field: value})
    assert bound in str(info.value)


def test_boundary_values_are_accepted_and_act_as_extremes():
    rng = __import__("random").Random(1)
    assert all(Impairment(loss=1.0).draw(rng) == [] for _ in range(200))
    assert all(len(Impairment(duplicate=1.0).draw(rng)) == 2 for _ in range(200))
    held = Impairment(delay_ms=10.0, reorder=1.0, reorder_ms=5.0).draw(rng)
    assert held == [(0.015, True)]
    assert Impairment().draw(rng) == [(0.0, False)]


def test_relay_rejects_bad_construction():
    with pytest.raises(ValueError, match="onboard port"):
        Relay((LOCAL, 0), (LOCAL, 0), Impairment(), Impairment())
    with pytest.raises(TypeError, match="up must be an Impairment"):
        Relay((LOCAL, 0), (LOCAL, 9), {"loss": 0.1}, Impairment())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="listen port"):
        Relay((LOCAL, 70000), (LOCAL, 9), Impairment(), Impairment())
    with pytest.raises(ValueError, match="seed must be an integer"):
        Relay((LOCAL, 0), (LOCAL, 9), Impairment(), Impairment(), seed=1.5)
    with pytest.raises(ValueError, match="does not resolve"):
        Relay(("no-such-host.invalid", 0), (LOCAL, 9), Impairment(), Impairment())


# ---- the relay on loopback ----------------------------------------------------------------


def test_no_impairment_delivers_everything_in_order_both_ways():
    n = 1000
    master = master_socket()
    with running() as (relay, echo):
        assert relay.listen_address[0] == LOCAL and relay.listen_address[1] != 0
        send_paced(master, relay.listen_address, n)
        back = drain(master)
        stats = settle(relay)
    master.close()
    assert echo.seqs() == list(range(n))
    assert [unpack(d)[0] for _, d in back] == list(range(n))
    assert all(len(d) == SIZE for _, d in back)
    for d in ("up", "down"):
        s = stats[d]
        assert (s["received"], s["delivered"], s["dropped"], s["duplicated"]) == (n, n, 0, 0)
        assert s["bytes"] == s["bytes_delivered"] == n * SIZE
    check_conservation(stats)


@pytest.mark.parametrize(("up_ms", "down_ms"), [(50.0, 0.0), (0.0, 50.0), (20.0, 30.0)])
def test_delay_is_applied_per_direction(up_ms, down_ms):
    master = master_socket()
    with running(Impairment(delay_ms=up_ms), Impairment(delay_ms=down_ms)) as (relay, echo):
        rtts = [ping(master, relay.listen_address, seq) for seq in range(12)]
        one_way_up = [t - unpack(d)[1] for t, d in echo.received]
    master.close()
    total = (up_ms + down_ms) / 1000.0
    # The relay holds each datagram at least its delay after it arrived, i.e. after it
    # was sent: no round trip can be shorter.
    assert min(rtts) >= total
    assert statistics.median(rtts) == pytest.approx(total, abs=0.015)
    assert min(one_way_up) >= up_ms / 1000.0
    assert statistics.median(one_way_up) == pytest.approx(up_ms / 1000.0, abs=0.015)


def test_jitter_spreads_the_delay_uniformly_and_reorders():
    n, delay, jitter = 300, 0.010, 0.020
    master = master_socket()
    with running(Impairment(delay_ms=10.0, jitter_ms=20.0), reply=False) as (relay, echo):
        send_paced(master, relay.listen_address, n, every=1, pause=0.001)
        settle(relay)
        received = list(echo.received)
    master.close()
    latency = [t - unpack(d)[1] for t, d in received]
    seqs = [unpack(d)[0] for _, d in received]
    assert sorted(seqs) == list(range(n))
    assert min(latency) >= delay
    assert max(latency) <= delay + jitter + 0.010
    # Uniform on [delay, delay + jitter]: mean delay + jitter / 2, std jitter / sqrt(12).
    assert statistics.mean(latency) == pytest.approx(delay + jitter / 2, abs=0.003)
    assert statistics.stdev(latency) == pytest.approx(jitter / math.sqrt(12), rel=0.3)
    # Two datagrams ~1 ms apart with independent U[0, 20 ms] jitter swap with probability
    # about (19/20)^2 / 2 = 0.45.
    descents = sum(1 for a, b in zip(seqs, seqs[1:], strict=False) if b < a)
    assert 0.25 * n < descents < 0.6 * n


@pytest.mark.parametrize(("direction", "p"), [("up", 0.3), ("down", 0.2)])
def test_loss_fraction_is_binomial(direction, p):
    n = 2000
    up = Impairment(loss=p) if direction == "up" else Impairment()
    down = Impairment(loss=p) if direction == "down" else Impairment()
    master = master_socket()
    with running(up, down, seed=3) as (relay, echo):
        send_paced(master, relay.listen_address, n)
        back = drain(master)
        stats = settle(relay)
    master.close()
    at_onboard = echo.seqs()
    at_master = [unpack(d)[0] for _, d in back]
    assert len(set(at_onboard)) == len(at_onboard) and len(set(at_master)) == len(at_master)
    observed = n - len(at_onboard) if direction == "up" else len(at_onboard) - len(at_master)
    assert abs(observed - n * p) <= band(n, p), (observed, n * p)
    assert set(at_master) <= set(at_onboard)
    assert stats["up"]["received"] == n
    assert stats["up"]["delivered"] == len(at_onboard)
    assert stats["down"]["received"] == len(at_onboard)
    assert stats["down"]["delivered"] == len(at_master)
    assert stats[direction]["dropped"] == observed
    other = "down" if direction == "up" else "up"
    assert stats[other]["dropped"] == 0
    check_conservation(stats)


def test_duplication_fraction_is_binomial():
    n, p = 2000, 0.25
    master = master_socket()
    with running(Impairment(duplicate=p), seed=5, reply=False) as (relay, echo):
        send_paced(master, relay.listen_address, n)
        stats = settle(relay)
    master.close()
    copies = Counter(echo.seqs())
    assert set(copies) == set(range(n))
    assert set(copies.values()) <= {1, 2}
    doubled = sum(1 for c in copies.values() if c == 2)
    assert abs(doubled - n * p) <= band(n, p), (doubled, n * p)
    assert stats["up"]["duplicated"] == doubled
    assert stats["up"]["delivered"] == n + doubled
    assert stats["up"]["bytes_delivered"] == (n + doubled) * SIZE
    check_conservation(stats)


def test_reorder_holds_back_a_share_that_later_datagrams_overtake():
    n, p, hold = 400, 0.2, 0.040
    master = master_socket()
    up = Impairment(reorder=p, reorder_ms=40.0)
    with running(up, seed=11, reply=False) as (relay, echo):
        send_paced(master, relay.listen_address, n, every=1, pause=0.001)
        stats = settle(relay)
        received = list(echo.received)
    master.close()
    latency = {unpack(d)[0]: t - unpack(d)[1] for t, d in received}
    assert sorted(latency) == list(range(n))
    held = [s for s, lat in latency.items() if lat >= hold]
    assert len(held) == stats["up"]["reordered"]
    assert all(lat < hold / 2 for s, lat in latency.items() if s not in held)
    assert abs(len(held) - n * p) <= band(n, p)
    seqs = [unpack(d)[0] for _, d in received]
    assert seqs != sorted(seqs)
    check_conservation(stats)


def test_down_direction_follows_the_latest_master_address():
    first, second = master_socket(), master_socket()
    with running() as (relay, _echo):
        dest = relay.listen_address
        ping(first, dest, 1)
        assert relay.master_address == first.getsockname()
        # A "restarted" master: new socket, new source port; the old one stays open but idle.
        ping(second, dest, 2)
        assert relay.master_address == second.getsockname()
        assert drain(first, quiet=0.2) == []
        ping(first, dest, 3)
        assert drain(second, quiet=0.2) == []
    first.close()
    second.close()


def test_same_seed_same_fate_other_seed_other_fate():
    def delivered(seed: int) -> list[int]:
        master = master_socket()
        with running(Impairment(loss=0.5), seed=seed, reply=False) as (relay, echo):
            send_paced(master, relay.listen_address, 300)
            settle(relay)
            seqs = echo.seqs()
        master.close()
        return seqs

    a, b, c = delivered(7), delivered(7), delivered(8)
    assert a == b
    assert a != c


def test_down_datagrams_before_any_master_are_counted_not_sent():
    echo = Echo(reply=False)
    with Relay((LOCAL, 0), echo.address, Impairment(), Impairment()) as relay:
        # The onboard talks first (it can reach the relay's forward socket).
        echo.sock.sendto(payload(0), relay.forward_address)
        relay.serve(duration=0.2)
        stats = relay.stats()
    echo.close()
    assert stats["down"]["received"] == 1 and stats["down"]["no_master"] == 1
    assert stats["down"]["delivered"] == 0
    check_conservation(stats)


def test_serve_returns_after_duration_and_close_stops_a_running_serve():
    echo = Echo()
    relay = Relay((LOCAL, 0), echo.address, Impairment(), Impairment())
    t0 = time.monotonic()
    relay.serve(duration=0.2)
    assert 0.2 <= time.monotonic() - t0 < 1.0
    thread = threading.Thread(target=relay.serve, daemon=True)
    thread.start()
    time.sleep(0.05)
    with pytest.raises(RuntimeError, match="already running"):
        relay.serve(duration=0.0)
    relay.close()
    thread.join(timeout=1.0)
    assert not thread.is_alive()
    with pytest.raises(RuntimeError, match="closed"):
        relay.serve(duration=0.0)
    echo.close()
    with Relay((LOCAL, 0), (LOCAL, 9), Impairment(), Impairment()) as bad:
        with pytest.raises(ValueError, match="duration"):
            bad.serve(duration=-1.0)


# ---- command line ------------------------------------------------------------------------


def test_add_arguments_and_per_direction_overrides():
    parser = argparse.ArgumentParser(prog="quadstep teleop")
    sub = parser.add_subparsers(dest="teleop_command", required=True)
    assert isinstance(relay_mod.add_arguments(sub), argparse.ArgumentParser)
    args = parser.parse_args(
        ["relay", "--listen", "127.0.0.1:0", "--onboard", "127.0.0.1:9001"]
        + ["--delay-ms", "10", "--loss", "0.1", "--down-delay-ms", "30", "--up-loss", "0"]
        + ["--reorder", "0.5", "--reorder-ms", "7", "--down-duplicate", "0.2", "--seed", "4"]
    )
    assert args.func is relay_mod.run
    assert args.listen == ("127.0.0.1", 0) and args.onboard == ("127.0.0.1", 9001)
    up, down = relay_mod.impairments_from_args(args)
    assert up == Impairment(delay_ms=10, loss=0.0, reorder=0.5, reorder_ms=7)
    assert down == Impairment(delay_ms=30, loss=0.1, reorder=0.5, reorder_ms=7, duplicate=0.2)
    assert args.seed == 4 and args.duration is None and args.stats is None


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "quadstep.teleop.relay", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def _ready_line(proc: subprocess.Popen, timeout: float = 10.0) -> str:
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    if not ready:
        proc.kill()
        pytest.fail(f"relay printed no readiness line within {timeout} s: {proc.stderr.read()}")
    return proc.stdout.readline().strip()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_cli_prints_readiness_relays_and_writes_stats_on_a_signal(tmp_path: Path, signum):
    echo = Echo()
    stats_file = tmp_path / "relay.json"
    host, port = echo.address
    proc = _cli(
        "--listen",
        "127.0.0.1:0",
        "--onboard",
        f"{host}:{port}",
        "--delay-ms",
        "5",
        "--down-delay-ms",
        "15",
        "--stats",
        str(stats_file),
    )
    master = master_socket()
    try:
        line = _ready_line(proc)
        prefix, _, target = line.partition(" -> ")
        assert prefix.startswith("relay listening on 127.0.0.1:"), line
        assert target == f"{host}:{port}"
        listen = parse_address(prefix.rsplit(" ", 1)[1])
        assert listen[1] != 0
        rtts = [ping(master, listen, seq, timeout=2.0) for seq in range(10)]
        assert min(rtts) >= 0.020
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        master.close()
        echo.close()
    assert proc.returncode == 0, err
    stats = json.loads(stats_file.read_text())
    assert stats["up"]["received"] == stats["up"]["delivered"] == 10
    assert stats["down"]["received"] == stats["down"]["delivered"] == 10
    assert stats["impairment"]["up"]["delay_ms"] == 5.0
    assert stats["impairment"]["down"]["delay_ms"] == 15.0
    assert stats["listen"] == prefix.rsplit(" ", 1)[1]


def test_cli_duration_stops_by_itself(tmp_path: Path):
    echo = Echo()
    stats_file = tmp_path / "s.json"
    t0 = time.monotonic()
    host, port = echo.address
    proc = _cli(
        *("--listen", "127.0.0.1:0", "--onboard", f"{host}:{port}"),
        *("--duration", "0.3", "--stats", str(stats_file)),
    )
    out, err = proc.communicate(timeout=10)
    echo.close()
    assert proc.returncode == 0, err
    assert time.monotonic() - t0 >= 0.3
    assert out.startswith("relay listening on ")
    assert json.loads(stats_file.read_text())["up"]["received"] == 0


@pytest.mark.parametrize(
    ("extra", "option", "bound"),
    [
        (["--loss", "1.5"], "--loss", "[0, 1]"),
        (["--down-duplicate", "-0.5"], "--down-duplicate", "[0, 1]"),
        (["--up-jitter-ms", "-3"], "--up-jitter-ms", ">= 0"),
        (["--delay-ms", "inf"], "--delay-ms", "finite"),
        (["--reorder", "nan"], "--reorder", "[0, 1]"),
        (["--duration", "-1"], "--duration", ">= 0"),
    ],
)
def test_cli_bad_values_exit_2_naming_the_option(extra, option, bound):
    proc = _cli("--listen", "127.0.0.1:0", "--onboard", "127.0.0.1:9", *extra)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 2
    assert f"argument {option}:" in err and bound in err, err
    assert out == ""


@pytest.mark.parametrize(
    ("listen", "onboard", "option", "why"),
    [
        ("127.0.0.1", "127.0.0.1:9", "--listen", "HOST:PORT"),
        ("127.0.0.1:0", "127.0.0.1:0", "--onboard", "port 0 is outside 1 .. 65535"),
        ("127.0.0.1:99999", "127.0.0.1:9", "--listen", "port 99999 is outside 0 .. 65535"),
    ],
)
def test_cli_bad_addresses_exit_2(listen, onboard, option, why):
    proc = _cli("--listen", listen, "--onboard", onboard)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 2
    assert f"argument {option}:" in err and why in err, err


def test_cli_address_in_use_exits_2_naming_the_addresses():
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    try:
        port = busy.getsockname()[1]
        proc = _cli("--listen", f"127.0.0.1:{port}", "--onboard", "127.0.0.1:9")
        _, err = proc.communicate(timeout=10)
    finally:
        busy.close()
    assert proc.returncode == 2  # as the master and the onboard process: nothing ran
    assert f"cannot set up the sockets (--listen 127.0.0.1:{port}, --onboard 127.0.0.1:9)" in err


def test_cli_stats_that_cannot_be_written_is_refused_before_the_run(tmp_path: Path):
    proc = _cli(
        *("--listen", "127.0.0.1:0", "--onboard", "127.0.0.1:9", "--duration", "5"),
        *("--stats", str(tmp_path)),
    )
    out, err = proc.communicate(timeout=10)  # refused at once, not after 5 s
    assert proc.returncode == 2 and out == ""
    assert "--stats" in err and "is a directory" in err, err


def test_stats_write_failure_is_reported_and_leaves_no_temporary_file(tmp_path: Path):
    target = tmp_path / "stats.json"
    target.mkdir()  # appeared after the start-up check: os.replace onto it fails
    failure = relay_mod._write_stats(target, {"up": {}})
    assert failure and "--stats: cannot write" in failure
    assert [p.name for p in tmp_path.iterdir()] == ["stats.json"]  # no .tmpPID left
