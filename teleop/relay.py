"""UDP impairment relay: the Internet between the master and the onboard process.

The relay stands for the Internet of the paper's Sec. 4-5: the network between the master
(the haptic device's side) and the slave (the UAV's onboard side), which carries the master
position q(k) up and the haptic feedback y(k) down and is unreliable -- datagrams arrive
late, with a varying delay, out of order, twice, or not at all.  :class:`Relay` puts that
network between two real processes talking the datagram protocol of docs/protocol.md.  It
is a UDP proxy with two sockets:

* the *listen* socket, where the master sends (the relay's address is the master's idea of
  the onboard's address).  Datagrams arriving there go "up": they are impaired with the
  ``up`` :class:`Impairment` and forwarded to the onboard;
* the *forward* socket, connected to the onboard (the kernel gives it an ephemeral port on
  the address that routes to the onboard, so the loopback address for an onboard on
  loopback).  Datagrams the onboard sends back to it go "down": they are impaired with
  ``down`` and delivered to the most recent source address a master datagram came from,
  so a restarted master (new source port) is served, as behind a NAT.

Per datagram and direction, independently: lost with probability ``loss``; otherwise
delayed by ``delay_ms`` plus a uniform draw in ``[0, jitter_ms]`` (a jitter larger than the
interval between datagrams reorders them), plus ``reorder_ms`` with probability
``reorder`` (held back so that later ones overtake it); with probability ``duplicate`` a
second copy is delivered, with its own jitter and reorder draws.  This is the model of
``quadstep.sim.network.LinkModel`` (without bursts and blackouts), acted out on real
sockets in real time, with one difference: there a duplicate shares the first copy's
reorder draw (a packet is held back with both its copies), here each copy draws its own.
The relay does not read the datagrams: authentication, replay and staleness are the
endpoints' business.

Each direction draws from its own :class:`random.Random` seeded from ``seed``, so a run is
reproducible given the same datagrams in the same order.  One thread serves both sockets
with :mod:`selectors`; due datagrams wait in a heap ordered by due time on the monotonic
clock (ties keep arrival order, so an unimpaired relay keeps the order).

Command line: ``quadstep teleop relay`` (see :func:`add_arguments`) or
``python -m quadstep.teleop.relay`` (:func:`main`), e.g.::

    python -m quadstep.teleop.relay --listen 127.0.0.1:9000 --onboard 127.0.0.1:9001 \\
        --delay-ms 50 --jitter-ms 10 --loss 0.05 --down-loss 0.1 --stats relay.json
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import os
import random
import selectors
import signal
import socket
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

from quadstep.argtypes import SEED, finite_float, is_integer, is_real
from quadstep.config import parse_address

from .process_io import enlarge_buffers, format_address, resolve, say

__all__ = [
    "DIRECTIONS",
    "Impairment",
    "Relay",
    "add_arguments",
    "impairments_from_args",
    "main",
    "run",
]

#: The two directions: "up" master -> onboard (q(k)), "down" onboard -> master (y(k)).
DIRECTIONS = ("up", "down")
_PROBABILITIES = ("loss", "duplicate", "reorder")
_TIMES = ("delay_ms", "jitter_ms", "reorder_ms")
_RECV_BYTES = 65535  # any UDP datagram; the relay never truncates
_DRAIN_MAX = 256  # datagrams read per socket per loop turn, so delivery is never starved
_IDLE_WAIT = 0.05  # [s] longest select() wait: how soon a stop request is noticed


@dataclass(frozen=True)
class Impairment:
    """Impairments of one direction of the relay.

    Attributes
    ----------
    delay_ms : float
        Base one-way delay [ms], finite and >= 0.
    jitter_ms : float
        Extra delay drawn uniformly in ``[0, jitter_ms]`` [ms] per copy, finite and >= 0.
        Jitter larger than the interval between datagrams reorders them.
    loss : float
        Probability in [0, 1] that a datagram is dropped.
    duplicate : float
        Probability in [0, 1] that a datagram that is not dropped is delivered twice; the
        copy gets its own jitter and reorder draws.
    reorder : float
        Probability in [0, 1] that a copy is held back by an extra ``reorder_ms``.
    reorder_ms : float
        Extra delay [ms] of held-back copies, finite and >= 0.

    Raises
    ------
    ValueError
        When a field is not a real number or breaks its bound; the message names the field
        and the bound.
    """

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_ms: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not is_real(value):
                raise ValueError(
                    f"Impairment.{f.name} = {value!r} must be a real number (int or float)"
                )
            if f.name in _PROBABILITIES and not 0.0 <= value <= 1.0:
                raise ValueError(
                    f"Impairment.{f.name} = {value!r} is a probability and must be in [0, 1]"
                )
            if f.name in _TIMES and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"Impairment.{f.name} = {value!r} [ms] must be finite and >= 0")

    def draw(self, rng: random.Random) -> list[tuple[float, bool]]:
        """Fate of one datagram.

        Parameters
        ----------
        rng : random.Random
            The direction's generator.

        Returns
        -------
        list of (float, bool)
            One ``(delay_s, reordered)`` per copy to deliver: empty when the datagram is
            lost, two entries when it is duplicated.  ``delay_s`` is in seconds.
        """
        if self.loss > 0.0 and rng.random() < self.loss:
            return []
        copies = 2 if self.duplicate > 0.0 and rng.random() < self.duplicate else 1
        fate = []
        for _ in range(copies):
            delay = self.delay_ms
            if self.jitter_ms > 0.0:
                delay += rng.uniform(0.0, self.jitter_ms)
            held = self.reorder > 0.0 and rng.random() < self.reorder
            if held:
                delay += self.reorder_ms
            fate.append((delay / 1000.0, held))
        return fate


def _new_counts() -> dict[str, int]:
    return {
        "received": 0,
        "bytes": 0,
        "dropped": 0,
        "duplicated": 0,
        "reordered": 0,
        "delivered": 0,
        "bytes_delivered": 0,
        "send_errors": 0,
        "no_master": 0,
    }


class Relay:
    """A UDP relay that impairs both directions between a master and an onboard process.

    Parameters
    ----------
    listen : tuple of (str, int)
        Address the master sends to; port 0 picks a free port (see :attr:`listen_address`).
    onboard : tuple of (str, int)
        The onboard process's address.
    up, down : Impairment
        Impairments master -> onboard and onboard -> master.
    seed : int
        Seed of the two directions' generators (each direction has its own stream).

    Raises
    ------
    ValueError
        On a malformed address, a host that does not resolve, an onboard port 0 or a
        non-integer seed.
    TypeError
        When ``up`` or ``down`` is not an :class:`Impairment`.
    OSError
        When a socket cannot be bound (e.g. the listen port is in use).

    Notes
    -----
    The sockets are bound in the constructor, so the relay is reachable (datagrams queue in
    the kernel) before :meth:`serve` runs.  :meth:`stats` counts per direction:

    ``received``, ``bytes``
        Datagrams read from the direction's ingress socket and their bytes.
    ``dropped``
        Lost by the impairment.
    ``duplicated``
        Extra copies scheduled.
    ``reordered``
        Copies held back by ``reorder_ms``.
    ``delivered``, ``bytes_delivered``
        Copies sent on to the destination, and their bytes.
    ``send_errors``
        Copies the kernel refused to send (e.g. the onboard's port was closed).
    ``no_master``
        Down copies due before any master datagram had been seen (nowhere to send).
    ``pending``
        Copies scheduled and not yet due.

    Once everything is due, ``received - dropped + duplicated`` equals
    ``delivered + send_errors + no_master``.
    """

    def __init__(
        self,
        listen: tuple[str, int],
        onboard: tuple[str, int],
        up: Impairment,
        down: Impairment,
        seed: int = 0,
    ) -> None:
        for name, value in (("up", up), ("down", down)):
            if not isinstance(value, Impairment):
                raise TypeError(f"Relay {name} must be an Impairment, not {type(value).__name__}")
        self.up = up
        self.down = down
        if not is_integer(seed):
            raise ValueError(f"Relay seed must be an integer, got {seed!r}")
        self.seed = int(seed)
        self._impairment = {"up": up, "down": down}
        self._rng = {d: random.Random(f"quadstep-relay:{self.seed}:{d}") for d in DIRECTIONS}
        self._counts = {d: _new_counts() for d in DIRECTIONS}
        self._lock = threading.Lock()
        self._heap: list[tuple[float, int, str, bytes]] = []
        self._ticket = 0
        self._master: tuple[Any, ...] | None = None
        self._halt = threading.Event()
        self._serving = threading.Lock()
        self._closed = False

        listen_info = _resolve(listen, "listen")
        onboard_info = _resolve(onboard, "onboard")
        if onboard_info[1][1] == 0:
            raise ValueError("Relay onboard port must be in 1..65535, got 0")
        self._listen = socket.socket(listen_info[0], socket.SOCK_DGRAM)
        try:
            self._forward = socket.socket(onboard_info[0], socket.SOCK_DGRAM)
        except BaseException:
            self._listen.close()
            raise
        try:
            for sock in (self._listen, self._forward):
                enlarge_buffers(sock)
                sock.setblocking(False)
            self._listen.bind(listen_info[1])
            self._forward.connect(onboard_info[1])
        except BaseException:
            self._listen.close()
            self._forward.close()
            raise
        self.onboard_address: tuple[str, int] = (onboard_info[1][0], onboard_info[1][1])
        self._listen_address: tuple[str, int] = self._listen.getsockname()[:2]
        self._forward_address: tuple[str, int] = self._forward.getsockname()[:2]
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listen, selectors.EVENT_READ, "up")
        self._selector.register(self._forward, selectors.EVENT_READ, "down")

    # ---- addresses -----------------------------------------------------------------------

    @property
    def listen_address(self) -> tuple[str, int]:
        """The ``(host, port)`` the master must send to (the bound listen socket)."""
        return self._listen_address

    @property
    def forward_address(self) -> tuple[str, int]:
        """The ``(host, port)`` the onboard sees the master's datagrams come from."""
        return self._forward_address

    @property
    def master_address(self) -> tuple[str, int] | None:
        """Source address of the most recent master datagram (None before the first).

        Down copies go to the address that is the most recent one when they fall due.
        """
        master = self._master
        return None if master is None else (master[0], master[1])

    # ---- serving -------------------------------------------------------------------------

    def serve(self, stop: threading.Event | None = None, duration: float | None = None) -> None:
        """Relay datagrams until ``stop`` is set, ``duration`` has passed or :meth:`close`.

        Parameters
        ----------
        stop : threading.Event, optional
            Set it (from another thread or a signal handler) to return within about 50 ms.
        duration : float, optional
            Return after this many seconds [s], >= 0.

        Notes
        -----
        Copies not yet due when it returns stay scheduled (``pending``) and go out if
        ``serve`` is called again.  Only one ``serve`` runs at a time.
        """
        if duration is not None and not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"Relay.serve duration = {duration!r} [s] must be finite and >= 0")
        if self._closed:
            raise RuntimeError("Relay.serve on a closed relay")
        if not self._serving.acquire(blocking=False):
            raise RuntimeError("Relay.serve is already running in another thread")
        try:
            end = None if duration is None else time.monotonic() + duration
            while not self._halt.is_set() and not (stop is not None and stop.is_set()):
                now = time.monotonic()
                if end is not None and now >= end:
                    break
                self._deliver_due(now)
                wait = _IDLE_WAIT
                if self._heap:
                    wait = min(wait, max(0.0, self._heap[0][0] - now))
                if end is not None:
                    wait = min(wait, max(0.0, end - now))
                for key, _ in self._selector.select(wait):
                    self._drain(key.data)
        finally:
            self._serving.release()

    def _drain(self, direction: str) -> None:
        sock = self._listen if direction == "up" else self._forward
        impairment = self._impairment[direction]
        rng = self._rng[direction]
        counts = self._counts[direction]
        for _ in range(_DRAIN_MAX):
            try:
                if direction == "up":
                    data, source = sock.recvfrom(_RECV_BYTES)
                else:
                    data = sock.recv(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                # ICMP port unreachable from an earlier send to the onboard: it is not
                # listening (yet, or any more).  Already counted as a send error.
                continue
            now = time.monotonic()
            if direction == "up":
                self._master = source
            fate = impairment.draw(rng)
            with self._lock:
                counts["received"] += 1
                counts["bytes"] += len(data)
                if not fate:
                    counts["dropped"] += 1
                counts["duplicated"] += max(0, len(fate) - 1)
                counts["reordered"] += sum(1 for _, held in fate if held)
            for delay, _ in fate:
                heapq.heappush(self._heap, (now + delay, self._ticket, direction, data))
                self._ticket += 1

    def _deliver_due(self, now: float) -> None:
        heap = self._heap
        while heap and heap[0][0] <= now:
            _, _, direction, data = heapq.heappop(heap)
            counts = self._counts[direction]
            try:
                if direction == "up":
                    self._forward.send(data)
                elif self._master is None:
                    with self._lock:
                        counts["no_master"] += 1
                    continue
                else:
                    self._listen.sendto(data, self._master)
            except OSError:
                # Refused (ICMP from an earlier datagram), buffer full, unreachable: the
                # network loses the datagram, the relay counts it.
                with self._lock:
                    counts["send_errors"] += 1
                continue
            with self._lock:
                counts["delivered"] += 1
                counts["bytes_delivered"] += len(data)

    # ---- reporting and lifetime ----------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """Counters of both directions (see the class notes) and the configuration.

        Returns
        -------
        dict
            ``{"up": {...}, "down": {...}, "listen": "HOST:PORT", "onboard": "HOST:PORT",
            "seed": int, "impairment": {"up": {...}, "down": {...}}}``; the per-direction
            dicts hold the counters and ``pending``.
        """
        with self._lock:
            result: dict[str, Any] = {d: dict(self._counts[d]) for d in DIRECTIONS}
            heap = list(self._heap)
        for d in DIRECTIONS:
            result[d]["pending"] = sum(1 for item in heap if item[2] == d)
        result["listen"] = format_address(self.listen_address)
        result["onboard"] = format_address(self.onboard_address)
        result["seed"] = self.seed
        result["impairment"] = {"up": asdict(self.up), "down": asdict(self.down)}
        return result

    def close(self) -> None:
        """Stop a running :meth:`serve` (waiting for it to return) and close the sockets."""
        if self._closed:
            return
        self._halt.set()
        with self._serving:
            self._selector.close()
            self._listen.close()
            self._forward.close()
            self._closed = True

    def __enter__(self) -> Relay:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _resolve(address: tuple[str, int], what: str) -> tuple[int, tuple[Any, ...]]:
    """Family and socket address of a numeric or resolvable ``(host, port)``."""
    try:
        host, port = address
    except (TypeError, ValueError):
        raise ValueError(f"Relay {what} must be a (host, port) pair, got {address!r}") from None
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"Relay {what} port must be an int in 0..65535, got {port!r}")
    return resolve((host, port), f"Relay {what}")


# ---- command line -------------------------------------------------------------------------


def _listen_type(text: str) -> tuple[str, int]:
    try:
        return parse_address(text, allow_port_zero=True)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _onboard_type(text: str) -> tuple[str, int]:
    try:
        return parse_address(text, allow_port_zero=False)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    return value


def _probability(text: str) -> float:
    value = _number(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text} is a probability and must be in [0, 1]")
    return value


_milliseconds = finite_float(0.0, unit=" ms")
_seconds = finite_float(0.0, unit=" s")


_OPTION_HELP = {
    "delay_ms": ("base one-way delay [ms]", _milliseconds),
    "jitter_ms": ("extra delay uniform in [0, MS] [ms]", _milliseconds),
    "loss": ("loss probability in [0, 1]", _probability),
    "duplicate": ("duplication probability in [0, 1]", _probability),
    "reorder": ("probability in [0, 1] of an extra --reorder-ms hold-back", _probability),
    "reorder_ms": ("hold-back of reordered datagrams [ms]", _milliseconds),
}


def _metavar(kind: Any) -> str:
    return "P" if kind is _probability else "MS"


def _configure(parser: argparse.ArgumentParser) -> None:
    """Add the relay's options to ``parser``."""
    parser.add_argument(
        "--listen",
        required=True,
        type=_listen_type,
        metavar="HOST:PORT",
        help="address the master sends to (port 0: pick a free one, printed at start)",
    )
    parser.add_argument(
        "--onboard",
        required=True,
        type=_onboard_type,
        metavar="HOST:PORT",
        help="the onboard process's address",
    )
    both = parser.add_argument_group("impairments of both directions (default 0: none)")
    for name, (text, kind) in _OPTION_HELP.items():
        flag = "--" + name.replace("_", "-")
        both.add_argument(
            flag, dest=name, type=kind, default=0.0, metavar=_metavar(kind), help=text
        )
    for direction, what in (("up", "master -> onboard"), ("down", "onboard -> master")):
        group = parser.add_argument_group(f"overrides for {direction} ({what})")
        for name, (text, kind) in _OPTION_HELP.items():
            flag = f"--{direction}-" + name.replace("_", "-")
            group.add_argument(
                flag, dest=f"{direction}_{name}", type=kind, metavar=_metavar(kind), help=text
            )
    parser.add_argument(
        "--seed", type=SEED, default=0, help="seed of the impairment draws (default 0)"
    )
    parser.add_argument(
        "--duration", type=_seconds, default=None, metavar="S", help="stop after S seconds"
    )
    parser.add_argument(
        "--stats",
        default=None,
        metavar="FILE",
        help="write the counters as JSON at exit (also on SIGTERM/SIGINT)",
    )


def impairments_from_args(args: argparse.Namespace) -> tuple[Impairment, Impairment]:
    """The ``(up, down)`` impairments of parsed relay options.

    A per-direction option (``--up-loss``) overrides the common one (``--loss``) for its
    direction.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed by a parser configured by :func:`add_arguments` or :func:`main`.

    Returns
    -------
    tuple of (Impairment, Impairment)
        Up and down.
    """
    result = []
    for direction in DIRECTIONS:
        values = {}
        for name in _OPTION_HELP:
            override = getattr(args, f"{direction}_{name}")
            values[name] = getattr(args, name) if override is None else override
        result.append(Impairment(**values))
    return result[0], result[1]


def add_arguments(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``relay`` command to ``subparsers`` (those of ``quadstep teleop``).

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The object returned by ``add_subparsers()``.

    Returns
    -------
    argparse.ArgumentParser
        The ``relay`` parser (its default ``func`` is :func:`run`).
    """
    parser = subparsers.add_parser(
        "relay",
        help="UDP relay with delay, jitter, loss, reordering and duplication",
        description=__doc__.splitlines()[0],
    )
    _configure(parser)
    parser.set_defaults(func=run)
    return parser


def _error(message: str) -> int:
    print(f"relay: error: {message}", file=sys.stderr, flush=True)
    return 2


def _write_stats(path: Path, stats: dict[str, Any]) -> str | None:
    """Write ``stats`` to ``path`` atomically; the reason it failed (no file left), or None."""
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    try:
        tmp.write_text(json.dumps(stats, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        return f"--stats: cannot write {str(path)!r}: {e.strerror or e}"
    return None


def _stats_problem(path: Path) -> str | None:
    """Why ``--stats`` could not be written at the end of the run (checked at the start)."""
    if path.is_dir():
        return f"--stats: {str(path)!r} is a directory; give the name of the JSON file"
    if not path.parent.is_dir():
        return f"--stats: directory {str(path.parent)!r} does not exist"
    if not os.access(path.parent, os.W_OK | os.X_OK):
        return f"--stats: directory {str(path.parent)!r} is not writable"
    return None


def run(args: argparse.Namespace) -> int:
    """Run the relay of parsed options until ``--duration``, SIGTERM or SIGINT.

    Prints ``relay listening on HOST:PORT -> HOST:PORT`` (flushed) once bound; writes
    ``--stats`` at exit.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed by a parser configured by :func:`add_arguments` or :func:`main`.

    Returns
    -------
    int
        0 after a normal stop, 2 on bad input (message on stderr; also when ``--stats``
        cannot be written at the end, and when the sockets cannot be set up, e.g. an
        address already in use: nothing ran, as for the master and the onboard process).
    """
    try:
        up, down = impairments_from_args(args)
    except ValueError as e:
        return _error(str(e))
    stats_path = None if args.stats is None else Path(args.stats)
    problem = None if stats_path is None else _stats_problem(stats_path)
    if problem:
        return _error(problem)
    try:
        relay = Relay(args.listen, args.onboard, up, down, seed=args.seed)
    except ValueError as e:
        return _error(str(e))
    except OSError as e:
        where = f"--listen {format_address(args.listen)}, --onboard {format_address(args.onboard)}"
        return _error(f"cannot set up the sockets ({where}): {e}")
    stop = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGTERM, signal.SIGINT):
            previous[signum] = signal.signal(signum, _on_signal)
    try:
        with relay:
            say(
                f"relay listening on {format_address(relay.listen_address)}"
                f" -> {format_address(relay.onboard_address)}"
            )
            relay.serve(stop=stop, duration=args.duration)
            stats = relay.stats()
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    if stats_path is not None:
        failure = _write_stats(stats_path, stats)
        if failure:
            return _error(failure)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m quadstep.teleop.relay``.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Process exit code (see :func:`run`; argparse exits with 2 on bad options).
    """
    parser = argparse.ArgumentParser(
        prog="python -m quadstep.teleop.relay", description=__doc__.splitlines()[0]
    )
    _configure(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
