"""Plumbing shared by the two link processes, ``quadstep teleop master`` and ``onboard``.

:mod:`quadstep.teleop.master_process` and :mod:`quadstep.teleop.onboard_process` run the
same kind of program: a fixed-rate loop around a firmware runtime that talks UDP with the
authenticated protocol of docs/protocol.md and logs one row per tick.  What they have in
common lives here, so that both behave alike (exit codes, messages, logs):

* the settings: the configuration's ``[link]`` table overridden by the command line, and
  the pre-shared key (:func:`resolve_settings`, :func:`read_key`; :func:`write_key` is
  ``quadstep teleop keygen``); bad input raises :class:`SetupError` (exit status 2);
* sockets and signals: :func:`resolve`, :func:`bind_udp`, :func:`datagrams` (drain a
  non-blocking socket), :func:`format_address`, :func:`install_stop_handlers`;
* the link end: :class:`LinkEndpoint`, the base of both loops (the protocol endpoint on its
  socket: datagrams in through :mod:`quadstep.teleop.protocol`, counted; packets out; the
  list of sessions, kept in the log's metadata);
* the firmware: :func:`load_firmware` (with the simulation core when something is
  simulated);
* the loop: :class:`FixedRate` (absolute deadlines, overruns counted, no burst after a
  stall) and :func:`run_loop`, the part of ``main()`` both processes share (readiness line,
  ticks until ``--duration`` or a stop request, runtime failures to exit status 1, the log
  closed, the summary line);
* the crash-safe log: :class:`Journal` (memory-mapped rows that survive SIGKILL, an
  ``.npz`` at exit) and :func:`read_log`, which reads either.

The relay (:mod:`quadstep.teleop.relay`), a third process, uses :func:`resolve`,
:func:`enlarge_buffers` and :func:`format_address`; :mod:`quadstep.teleop.cli` is the
argument parsing that calls into the processes.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import itertools
import json
import math
import mmap
import os
import queue
import secrets
import shutil
import signal
import socket
import stat
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TextIO

import numpy as np

from quadstep.config import Config, ConfigError, LinkConfig, check_link, load

from . import protocol

if TYPE_CHECKING:
    from quadstep.codegen.firmware_bindings import FirmwareLibrary

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_OK",
    "EXIT_RUNTIME",
    "KEY_BYTES",
    "FixedRate",
    "Journal",
    "JournalError",
    "LinkEndpoint",
    "LogData",
    "SetupError",
    "TickLoop",
    "bind_udp",
    "datagrams",
    "enlarge_buffers",
    "format_address",
    "install_stop_handlers",
    "journal_dir",
    "load_firmware",
    "read_key",
    "read_log",
    "resolve",
    "resolve_settings",
    "run_loop",
    "write_key",
]

KEY_BYTES = 32
SOCKET_BUFFER_BYTES = 1 << 20  # requested SO_RCVBUF / SO_SNDBUF

#: Datagrams a link process reads per tick (LinkEndpoint._accepted): a tick receives at most
#: one or two in normal operation and a few dozen after a stall; the rest of a flood stays
#: queued (and the kernel drops what its buffer cannot hold) instead of stopping the loop.
RX_PER_TICK = 32

#: Highest rate of a process's own timed loop (the master's haptic loop, the onboard control
#: loop): 0.1 ms periods, where sleeping to an absolute deadline still keeps time on a
#: general-purpose OS; above it every tick overran (a review's --rate-hz 1e6 logged
#: 999 999 overruns in a run reported as fine).
LOOP_RATE_MAX_HZ = 10_000.0

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_BAD_INPUT = 2


class SetupError(ValueError):
    """Bad input found before a process starts (exit status 2); the message names it."""


def apply_realtime_priority(priority: int | None) -> None:
    """Run this process (and the threads it starts later) under ``SCHED_FIFO`` at
    ``priority`` (``None``: leave the scheduling as it is).

    A loop that sleeps to absolute deadlines is then not preempted by ordinary processes:
    the priority a haptic or control loop is deployed with.

    Parameters
    ----------
    priority : int or None
        ``SCHED_FIFO`` priority, 1-99 (``--realtime-priority``).

    Raises
    ------
    SetupError
        If the system refuses it (naming why: without root or ``CAP_SYS_NICE``, or on a
        platform without ``SCHED_FIFO``).
    """
    if priority is None:
        return
    if not hasattr(os, "sched_setscheduler"):
        raise SetupError("--realtime-priority: this platform has no SCHED_FIFO")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        raise SetupError(
            f"--realtime-priority {priority}: cannot set SCHED_FIFO ({exc.strerror}; it needs "
            "root or CAP_SYS_NICE, and a container may withhold it)"
        ) from None


def say(text: str, stream: TextIO | None = None) -> None:
    """Print ``text`` as a line to ``stream`` (default ``sys.stdout``) and flush it.

    A reader that went away (``| head -1``, a supervisor that stopped reading) closes the
    pipe: the stream is then pointed at ``/dev/null`` for the rest of the process, instead
    of a ``BrokenPipeError`` ending the run (before the log is closed, or as a traceback
    after it).  The run, its log and its exit status do not depend on who reads the lines.
    """
    out = sys.stdout if stream is None else stream
    try:
        print(text, file=out, flush=True)
    except BrokenPipeError:
        with contextlib.suppress(OSError, ValueError):  # no descriptor: nothing to redirect
            devnull = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(devnull, out.fileno())  # also for the interpreter's flush at exit
            finally:
                os.close(devnull)


# --------------------------------------------------------------------------------------
# keys
# --------------------------------------------------------------------------------------


def read_key(path: str | os.PathLike[str], what: str = "key file") -> bytes:
    """Read a 32-byte pre-shared key.

    Parameters
    ----------
    path : path-like
        A file of exactly 32 raw bytes (as :func:`write_key` writes), or of 64 hexadecimal
        digits (surrounding whitespace ignored).
    what : str
        Name used in messages (e.g. ``"--mavlink-signing-key"``).

    Returns
    -------
    bytes
        The key.

    Raises
    ------
    SetupError
        The file is missing, unreadable or not a 32-byte key.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SetupError(f"{what} {p}: cannot read: {exc.strerror}") from None
    if len(data) == KEY_BYTES:
        key = data
    else:
        text = data.strip()
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = b""
        if len(key) != KEY_BYTES:
            raise SetupError(
                f"{what} {p} has {len(data)} bytes: it must hold exactly {KEY_BYTES} raw bytes "
                f"or {2 * KEY_BYTES} hexadecimal digits (quadstep teleop keygen FILE writes one)"
            )
    mode = p.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        print(
            f"warning: {what} {p} is accessible by group or others (mode {mode & 0o777:o}); "
            f"chmod 600 it",
            file=sys.stderr,
        )
    return key


def write_key(path: str | os.PathLike[str], force: bool = False) -> Path:
    """Write a fresh random 32-byte key (:func:`secrets.token_bytes`) with mode 0600.

    Parameters
    ----------
    path : path-like
        Destination.
    force : bool
        Replace an existing file (else refuse).

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    SetupError
        The file exists (without ``force``) or cannot be created.
    """
    p = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL
    if p.is_dir():
        raise SetupError(f"{p} is a directory, not a key file name")
    if force and p.exists():
        try:
            p.unlink()
        except OSError as exc:
            raise SetupError(f"cannot replace {p}: {exc.strerror}") from None
    try:
        fd = os.open(p, flags, 0o600)
    except FileExistsError:
        raise SetupError(f"{p} exists: refusing to overwrite a key (use --force)") from None
    except OSError as exc:
        raise SetupError(f"cannot create {p}: {exc.strerror}") from None
    try:
        os.fchmod(fd, 0o600)  # regardless of the umask
        os.write(fd, secrets.token_bytes(KEY_BYTES))
    finally:
        os.close(fd)
    return p


# --------------------------------------------------------------------------------------
# sockets, signals
# --------------------------------------------------------------------------------------


def format_address(address: tuple[Any, ...]) -> str:
    """``HOST:PORT`` (IPv6 hosts in brackets): what :func:`quadstep.config.parse_address` reads.

    ``address`` is ``(host, port)`` or a socket address (an IPv6 one has four items; the
    first two are used).
    """
    host, port = address[0], address[1]
    return f"[{host}]:{port}" if ":" in str(host) else f"{host}:{port}"


def resolve(address: tuple[str, int], what: str, family: int = 0) -> tuple[int, tuple[Any, ...]]:
    """Address family and socket address of ``(host, port)`` (the first of ``family``, if
    given, else the first the resolver returns).

    Raises
    ------
    SetupError
        If the host does not resolve (in ``family``).
    """
    try:
        infos = socket.getaddrinfo(address[0], address[1], family=family, type=socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise SetupError(f"{what} host {address[0]!r} does not resolve: {exc}") from None
    family, _, _, _, sockaddr = infos[0]
    return family, sockaddr


def resolve_peer(
    listen: tuple[str, int], peer: tuple[str, int], what: str = "--peer"
) -> tuple[Any, ...]:
    """Socket address of the destination ``peer`` in the family of the ``listen`` socket.

    A name with both A and AAAA records resolves in the listen socket's family; a literal
    address of the other family is refused (a UDP socket sends only in its own family).

    Raises
    ------
    SetupError
        Port 0 (not a destination), or no address of the listen socket's family, naming both.
    """
    if peer[1] == 0:
        raise SetupError(f"{what}: port 0 is not a destination")
    names = {socket.AF_INET: "IPv4", socket.AF_INET6: "IPv6"}
    listen_family, _ = resolve(listen, "--listen")
    try:
        return resolve(peer, what, family=listen_family)[1]
    except SetupError:
        peer_family, _ = resolve(peer, what)  # resolves at all? (else that error)
        raise SetupError(
            f"{what} {format_address(peer)} is {names.get(peer_family, peer_family)} but "
            f"--listen {format_address(listen)} is {names.get(listen_family, listen_family)}: "
            "a UDP socket sends in its own address family; give both in one family"
        ) from None


def bind_udp(address: tuple[str, int], what: str = "--listen") -> socket.socket:
    """A non-blocking UDP socket bound to ``address`` (port 0: any free port).

    Raises
    ------
    SetupError
        The host does not resolve or the address cannot be bound (in use, not local).
    """
    family, sockaddr = resolve(address, what)
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.bind(sockaddr)
    except OSError as exc:
        sock.close()
        raise SetupError(f"{what} {format_address(address)}: cannot bind: {exc.strerror}") from None
    sock.setblocking(False)
    enlarge_buffers(sock)
    return sock


def enlarge_buffers(sock: socket.socket, size: int = SOCKET_BUFFER_BYTES) -> None:
    """Ask for ``size``-byte receive and send buffers, so that bursts are not lost in the kernel.

    The kernel caps the size (``net.core.rmem_max``) rather than refusing; a refusal is
    ignored, the default buffers still work.
    """
    for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
        except OSError:  # pragma: no cover - a kernel limit; the default still works
            pass


def datagrams(
    sock: socket.socket, size: int, limit: int | None = None
) -> Iterator[tuple[bytes, Any]]:
    """The datagrams waiting on a non-blocking socket, and their sources, without blocking.

    Parameters
    ----------
    sock : socket.socket
        Non-blocking UDP socket.
    size : int
        Receive buffer [bytes] (one more than the largest valid datagram, so that an
        oversized one is seen as such).

    limit : int or None
        Most datagrams to read (the rest stay queued on the socket); None: no limit.

    Yields
    ------
    tuple of (bytes, address)
        ``sock.recvfrom(size)``, until the socket has nothing more or ``limit`` were read;
        an ICMP error of an earlier send (``ConnectionRefusedError``) is skipped.
    """
    for _ in itertools.count() if limit is None else range(limit):
        try:
            item = sock.recvfrom(size)
        except (BlockingIOError, InterruptedError):
            return
        except ConnectionRefusedError:  # an ICMP error of an earlier send
            continue
        yield item


def install_stop_handlers() -> threading.Event:
    """An event set by SIGTERM and SIGINT (installed when called from the main thread).

    Returns
    -------
    threading.Event
        Checked by the loops once per tick.
    """
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():

        def handler(signum: int, frame: object) -> None:
            stop.set()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)
    return stop


@contextlib.contextmanager
def restored_stop_handlers() -> Iterator[None]:
    """Restore the SIGTERM / SIGINT handlers on exit (a process run in-process, e.g. by
    ``quadstep.cli.main`` from a test, must not leave its handlers behind)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


# --------------------------------------------------------------------------------------
# fixed-rate loop
# --------------------------------------------------------------------------------------


class FixedRate:
    """Deadline scheduler of a fixed-rate loop (absolute deadlines: no drift).

    Deadline ``k`` is ``t0 + k / rate_hz`` on ``clock`` (:func:`time.perf_counter`, i.e.
    CLOCK_MONOTONIC on Linux).  :meth:`wait` sleeps until the next deadline and returns the
    time the tick starts.  A tick that starts after its deadline has passed (the previous
    tick's work, or the sleep's wake-up, ran over by more than the period) counts as an
    **overrun**; if the loop is more than ``max_lag_periods`` periods behind, the missed
    deadlines are **skipped** (counted, not run in a burst) and the grid re-based, so the
    loop never tries to catch up with a stall.

    Parameters
    ----------
    rate_hz : float
        Loop rate [Hz], finite and > 0.
    max_lag_periods : int
        Lag beyond which deadlines are skipped (default 10).
    clock, sleep : callable, optional
        Time source [s] and sleep function (injectable for tests).

    Attributes
    ----------
    ticks : int
        Ticks started.
    overruns : int
        Ticks that started more than one period after their deadline.
    skipped : int
        Deadlines dropped after a stall.
    late_max_s : float
        Largest start delay after a deadline [s].
    """

    def __init__(
        self,
        rate_hz: float,
        max_lag_periods: int = 10,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.max_lag = max(1, int(max_lag_periods)) * self.period
        self._clock, self._sleep = clock, sleep
        self._t0: float | None = None
        self._k = 0
        self.ticks = 0
        self.overruns = 0
        self.skipped = 0
        self.late_max_s = 0.0

    def wait(self) -> float:
        """Sleep until the next deadline (the first call returns at once); the tick's start.

        Returns
        -------
        float
            ``clock()`` when the tick starts [s].
        """
        now = self._clock()
        if self._t0 is None:
            self._t0, self._k = now, 0
            self.ticks = 1
            return now
        self._k += 1
        deadline = self._t0 + self._k * self.period
        if now < deadline:
            self._sleep(deadline - now)
            now = self._clock()
        late = now - deadline
        if late > self.period:
            self.overruns += 1
        if late > self.max_lag:
            missed = int(late / self.period)
            self.skipped += missed
            self._k += missed
        if late > self.late_max_s:
            self.late_max_s = late
        self.ticks += 1
        return now

    def stats(self) -> dict[str, float | int]:
        """``rate_hz, ticks, overruns, skipped, late_max_ms``."""
        return {
            "rate_hz": self.rate_hz,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "skipped": self.skipped,
            "late_max_ms": 1e3 * self.late_max_s,
        }


# --------------------------------------------------------------------------------------
# crash-safe log
# --------------------------------------------------------------------------------------


def journal_dir(path: Path) -> Path:
    """Directory of the journal of the log ``path`` (``<path>.journal``)."""
    return path.with_name(path.name + ".journal")


class JournalError(RuntimeError):
    """A log segment could not be created during the run (:meth:`Journal.next_row`)."""


_Segment = tuple[np.ndarray, mmap.mmap]  # a segment's rows and their mapping
_Request = tuple[str, Any]  # ("make", index) or ("unmap", mapping)


class Journal:
    """Row log that survives SIGKILL, finalised to an ``.npz`` by :meth:`close`.

    Rows of ``float64`` channels are written straight into memory-mapped segment files
    (``<log>.journal/seg-NNNNNN.f64``, ``segment_rows`` rows each, created sparse) and a row
    counter (``<log>.journal/rows``, one int64) is bumped after each row: the kernel's page
    cache keeps what was written when the process is killed, so :func:`read_log` recovers
    every committed row.  Segment 0 is created here, before the caller's loop starts, and
    every segment is mapped with ``MADV_RANDOM`` where the platform has it: the first write
    fault on a default mapping of the sparse file makes the kernel read ahead (zero-fill) a
    window of pages, measured at 1.5-3 ms on an idle machine (bench/bench_journal.py) --
    a stall of several periods of a 1 kHz loop -- where a single page costs microseconds.
    The journal's own thread makes each next segment ahead (creates, maps and faults in its
    first page while the current one fills), so the row that crosses a segment boundary only
    switches mappings; creating a segment in the loop took ~0.4 ms, most of a 1 kHz tick.
    The same thread unmaps a segment written to its end (its rows stay in the page cache and
    the file, and :meth:`arrays` reads them back), so however long the run, the journal
    holds at most three mappings and their descriptors: the current segment, the next one
    and a full one being unmapped.
    :meth:`set_meta` rewrites ``<log>.journal/layout.json`` atomically (for rare events such
    as a new session).  :meth:`close` writes ``<log>`` (an ``.npz``
    with one array per channel and ``meta`` as a JSON string) and removes the journal.

    Parameters
    ----------
    path : path-like
        The final ``.npz``.
    channels : sequence of (str, int)
        Channel names and widths (columns).
    meta : dict
        Metadata (configuration, rates, ...): JSON types, tuples and numpy values (numpy
        to plain numbers, non-finite floats to ``null``); dataclasses converted by the
        caller (:func:`dataclasses.asdict`).
    segment_rows : int
        Rows per segment file.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        channels: Sequence[tuple[str, int]],
        meta: dict[str, Any],
        segment_rows: int = 65536,
    ) -> None:
        self.path = Path(path)
        if not self.path.parent.is_dir():
            parent = self.path.parent
            why = "is not a directory" if parent.exists() else "does not exist"
            raise SetupError(f"--log: directory {str(parent)!r} {why}")
        if self.path.is_dir():
            raise SetupError(f"--log: {str(self.path)!r} is a directory, not a file name")
        self.dir = journal_dir(self.path)
        self.kept: Path | None = None
        if self.dir.exists():  # an earlier run ended without closing it (killed): keep it
            self.kept = _free_name(self.dir)
            self.dir.rename(self.kept)
            print(
                f"--log: the unfinished journal of an earlier run was kept as {self.kept} "
                "(read it with quadstep.teleop.process_io.read_log on that path minus "
                "'.journal')",
                file=sys.stderr,
                flush=True,
            )
        try:
            self.dir.mkdir()
        except OSError as exc:
            raise SetupError(f"--log: cannot create the journal {str(self.dir)!r}: {exc}") from None
        self.channels = [(str(n), int(w)) for n, w in channels]
        self.slices = _slices(self.channels)
        self.ncols = sum(w for _, w in self.channels)
        self.segment_rows = int(segment_rows)
        self.meta = dict(meta)
        self._full = 0  # segments 0 .. _full - 1 are written to the end and unmapped
        try:
            self._write_layout()
            self._count = np.memmap(self.dir / "rows", dtype=np.int64, mode="w+", shape=(1,))
            self._seg, self._mapping = self._map_segment(0)
        except OSError as exc:  # disk full, quota, descriptors, no shared mmap: say so
            shutil.rmtree(self.dir, ignore_errors=True)
            raise SetupError(f"--log: cannot create the journal {str(self.dir)!r}: {exc}") from None
        self._i = 0
        self.rows = 0
        self.closed = False
        self._requests: queue.SimpleQueue[_Request | None] = queue.SimpleQueue()
        self._made: queue.SimpleQueue[_Segment | Exception] = queue.SimpleQueue()
        self._worker = threading.Thread(
            target=_journal_worker,
            args=(self._map_segment, self._requests, self._made),
            name="journal",
            daemon=True,
        )
        # Segment 1 is made here too, so that the thread's first work comes at the first
        # boundary (making it while the loop runs costs that loop GIL hand-overs).  Its
        # failure is the first boundary's, as for any later segment.
        try:
            self._made.put(self._map_segment(1))
        except OSError as exc:
            self._made.put(exc)
        self._next_requested = True  # a result for the next segment is (or will be) in _made
        self._worker.start()

    def _segment_path(self, index: int) -> Path:
        return _segment_file(self.dir, index)

    def _map_segment(self, index: int) -> _Segment:
        """Create and map segment ``index`` (sparse, ``MADV_RANDOM``): its rows and mapping.

        Its first page is faulted in (row 0 is written; it is not committed yet, so any value
        is fine there).  On failure the file is removed again (a retry then reports the real
        cause).
        """
        path = self._segment_path(index)
        nbytes = self.segment_rows * self.ncols * 8
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        try:
            os.ftruncate(fd, nbytes)
            mapping = mmap.mmap(fd, nbytes)  # holds a duplicate of fd until it is unmapped
        except OSError:
            path.unlink(missing_ok=True)
            raise
        finally:
            os.close(fd)
        if hasattr(mapping, "madvise") and hasattr(mmap, "MADV_RANDOM"):
            mapping.madvise(mmap.MADV_RANDOM)
        rows = np.frombuffer(mapping, dtype=np.float64).reshape(self.segment_rows, self.ncols)
        rows[0, 0] = 0.0
        return rows, mapping

    def _write_layout(self) -> None:
        layout = {
            "channels": self.channels,
            "ncols": self.ncols,
            "segment_rows": self.segment_rows,
            "meta": self.meta,
        }
        tmp = self.dir / "layout.json.tmp"
        tmp.write_text(_json(layout, indent=1))
        os.replace(tmp, self.dir / "layout.json")

    def set_meta(self, **items: Any) -> None:
        """Update metadata items (kept in the journal at once, atomically)."""
        self.meta.update(items)
        self._write_layout()

    def next_row(self) -> np.ndarray:
        """The writable row (``ncols`` float64) to fill; :meth:`commit` keeps it.

        Raises
        ------
        JournalError
            If the next segment file could not be created (every ``segment_rows`` rows).
        """
        if self._i == self.segment_rows:
            index = self._full + 1
            seg, mapping = self._next_segment(index)
            full, self._mapping = self._mapping, mapping
            self._full = index  # a count: building the path here took ~0.08 ms
            self._seg, self._i = seg, 0  # drops the last view of the full mapping
            # The unmap of a dirty 18 MB mapping takes ~0.7 ms (mmap.close releases the GIL
            # around munmap) and holds the address-space lock that page faults need; the new
            # segment's first page is already in, and its next one is 4 KiB of rows later.
            self._requests.put(("unmap", full))
            self._requests.put(("make", index + 1))
            self._next_requested = True
        return self._seg[self._i]

    def _next_segment(self, index: int) -> _Segment:
        """Segment ``index``: the one the thread made ahead, else (a retry after a failure)
        made here."""
        try:
            if self._next_requested:
                self._next_requested = False
                made = self._made.get()  # made long ago in a real run: it does not wait
                if isinstance(made, Exception):
                    raise made
                return made
            return self._map_segment(index)
        except OSError as exc:
            raise JournalError(f"cannot create {self._segment_path(index)}: {exc}") from None

    def commit(self) -> None:
        """Count the row filled since :meth:`next_row`."""
        self._i += 1
        self.rows += 1
        self._count[0] = self.rows

    def arrays(self) -> dict[str, np.ndarray]:
        """The committed rows per channel (copies; width-1 channels as 1-D arrays)."""
        # the files hold every committed row: the current segment's mapping is shared
        rows = _read_segments(self.dir, self.rows, self.segment_rows, self.ncols)
        return _split(rows, self.channels, self.slices)

    def close(self, **meta: Any) -> Path:
        """Write the ``.npz`` (channels and ``meta`` updated with ``meta``), drop the journal.

        Returns
        -------
        pathlib.Path
            The ``.npz``.
        """
        if self.closed:
            return self.path
        self.meta.update(meta)
        self.meta["complete"] = True
        data = self.arrays()
        tmp = self.path.with_name(self.path.name + ".tmp.npz")
        try:
            np.savez(tmp, meta=np.array(_json(self.meta)), **data)
            os.replace(tmp, self.path)
        except OSError:
            tmp.unlink(missing_ok=True)  # the journal stays: read_log reads it instead
            raise
        del self._seg
        self._requests.put(("unmap", self._mapping))
        self._requests.put(None)  # the thread ends after the pending requests
        self._worker.join()
        while not self._made.empty():  # the next segment made ahead, never used
            made = self._made.get()
            if not isinstance(made, Exception):
                mapping = made[1]
                del made  # its rows' view, so that the mapping can close
                with contextlib.suppress(BufferError):  # a view still held: unmapped with it
                    mapping.close()
        del self._mapping, self._count
        shutil.rmtree(self.dir, ignore_errors=True)
        self.closed = True
        return self.path


def _journal_worker(
    map_segment: Callable[[int], _Segment],
    requests: queue.SimpleQueue[_Request | None],
    made: queue.SimpleQueue[_Segment | Exception],
) -> None:
    """A Journal's thread: make the segments asked for (into ``made``: the segment, or the
    exception that stopped it) and close the mappings handed over, until ``None``."""
    while (request := requests.get()) is not None:
        kind, value = request
        if kind == "make":
            try:
                made.put(map_segment(value))
            except Exception as exc:  # given to the loop's thread, which raises it
                made.put(exc)
        else:
            with contextlib.suppress(BufferError):  # a row of it still held: unmapped with it
                value.close()


def _free_name(path: Path) -> Path:
    """``path`` with ``.1``, ``.2``, ... inserted before its last suffix, the first unused."""
    k = 1
    while True:
        candidate = path.with_name(f"{path.stem}.{k}{path.suffix}")
        if not candidate.exists():
            return candidate
        k += 1


def _json(value: Any, **kw: Any) -> str:
    """``json.dumps`` of metadata after the simulation's conversion of its reports.

    :func:`quadstep.sim.claims._jsonable`: numpy arrays and scalars to plain numbers and
    lists, non-finite floats to ``null``, mapping keys to strings.  Imported here, not at
    module level, so that the relay and ``keygen`` do not load the simulation.
    """
    from quadstep.sim.claims import _jsonable

    return json.dumps(_jsonable(value), **kw)


def _segment_file(directory: Path, index: int) -> Path:
    """Segment ``index`` of the journal in ``directory``."""
    return directory / f"seg-{index:06d}.f64"


def _read_segments(directory: Path, rows: int, segment_rows: int, ncols: int) -> np.ndarray:
    """The first ``rows`` rows of the journal in ``directory``, read from its segment files
    into one array (a single copy of the log); the rows up to a missing segment file, if
    one is missing."""
    out = np.empty((rows, ncols))
    for k, start in enumerate(range(0, rows, segment_rows)):
        path = _segment_file(directory, k)
        if not path.exists():
            return out[:start]
        with path.open("rb") as f:
            f.readinto(memoryview(out[start : start + segment_rows]))
    return out


def _slices(channels: Sequence[tuple[str, int]]) -> dict[str, slice]:
    """Each channel's columns in a row, in order."""
    slices, col = {}, 0
    for name, width in channels:
        slices[name] = slice(col, col + width)
        col += width
    return slices


def _split(
    full: np.ndarray, channels: Sequence[tuple[str, int]], slices: dict[str, slice]
) -> dict[str, np.ndarray]:
    """The committed rows ``full`` (rows x columns) as one copied array per channel."""
    out = {}
    for name, width in channels:
        block = np.array(full[:, slices[name]])
        out[name] = block[:, 0] if width == 1 else block
    return out


@dataclass
class LogData:
    """A log read back by :func:`read_log`.

    Attributes
    ----------
    channels : dict of str to numpy.ndarray
        One array per channel, one row per logged tick.
    meta : dict
        Metadata (``complete`` is False for a journal recovered after a kill).
    """

    channels: dict[str, np.ndarray]
    meta: dict[str, Any]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.channels[name]

    @property
    def complete(self) -> bool:
        """Whether the process closed the log itself (not recovered from the journal)."""
        return bool(self.meta.get("complete", False))


def read_log(path: str | os.PathLike[str]) -> LogData:
    """Read a master or onboard log: the ``.npz``, or the journal a killed process left.

    Parameters
    ----------
    path : path-like
        The ``--log`` path.

    Returns
    -------
    LogData
        Channels and metadata.

    Raises
    ------
    FileNotFoundError
        If neither the ``.npz`` nor its journal exists.
    """
    p = Path(path)
    if p.exists():
        with np.load(p) as z:
            meta = json.loads(str(z["meta"]))
            channels = {k: z[k] for k in z.files if k != "meta"}
        return LogData(channels, meta)
    d = journal_dir(p)
    if not (d / "layout.json").exists():
        raise FileNotFoundError(f"no log {p} and no journal {d}")
    layout = json.loads((d / "layout.json").read_text())
    channels = [(str(n), int(w)) for n, w in layout["channels"]]
    rows = int(np.fromfile(d / "rows", dtype=np.int64, count=1)[0])
    full = _read_segments(d, rows, int(layout["segment_rows"]), int(layout["ncols"]))
    meta = dict(layout["meta"])
    meta["complete"] = False
    return LogData(_split(full, channels, _slices(channels)), meta)


# --------------------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------------------

_LINK_OPTIONS = {
    "control_rate_hz": "--rate-hz",
    "plant_rate_hz": "--plant-rate-hz",
    "command_rate_hz": "--command-rate-hz",
    "feedback_rate_hz": "--feedback-rate-hz",
    "mavlink_rate_hz": "--mavlink-rate-hz",
    "hello_period_s": "--hello-period-s",
    "rehandshake_after_s": "--rehandshake-after-s",
    "command_timeout_s": "--command-timeout-s",
    "command_ramp_s": "--command-ramp-s",
}


def resolve_settings(
    args: argparse.Namespace, role: str
) -> tuple[Config, LinkConfig, bytes, float]:
    """Configuration, link settings (command line over ``[link]``), key and haptic rate.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``master`` or ``onboard`` options.
    role : {"master", "onboard"}
        Which process (``--rate-hz`` is the haptic rate of the master, the control rate of
        the onboard side).

    Returns
    -------
    tuple
        ``(config, link, key, haptic_rate_hz)``.

    Raises
    ------
    SetupError
        Naming the option, key or file that is wrong.
    """
    try:
        config = load(args.config)
    except ConfigError as exc:
        raise SetupError(f"--config: {exc}") from None
    link = config.link
    haptic = config.rate_hz
    changes: dict[str, Any] = {}
    names = {k: f"[link] {k}" for k in _LINK_OPTIONS}
    for field, option in _LINK_OPTIONS.items():
        attr = option[2:].replace("-", "_")
        if role == "master" and field == "control_rate_hz":
            continue
        value = getattr(args, attr, None)
        if value is not None:
            changes[field] = value
            names[field] = option
    if role == "master" and args.rate_hz is not None:
        haptic = args.rate_hz
    if role == "onboard" and args.listen is not None:
        changes["onboard_listen"] = format_address(args.listen)
        names["onboard_listen"] = "--listen"
    if role == "master":
        if args.listen is not None:
            changes["master_listen"] = format_address(args.listen)
            names["master_listen"] = "--listen"
        if args.peer is not None:
            changes["master_peer"] = format_address(args.peer)
            names["master_peer"] = "--peer"
    link = dataclasses.replace(link, **changes)
    if role == "master":
        loop_rate = haptic
        loop_name = "--rate-hz" if args.rate_hz is not None else "[master] rate_hz"
    else:
        loop_rate = link.control_rate_hz
        loop_name = names.get("control_rate_hz", "[link] control_rate_hz")
    if loop_rate > LOOP_RATE_MAX_HZ:
        raise SetupError(
            f"{loop_name} = {loop_rate:g} Hz is above {LOOP_RATE_MAX_HZ:g} Hz, the fastest loop "
            "this process keeps time for"
        )
    simulated_plant = role == "onboard" and getattr(args, "plant", "sim") != "none"
    mavlink = role == "onboard" and getattr(args, "mavlink", None) is not None
    try:
        check_link(link, haptic, names, simulated_plant=simulated_plant, mavlink=mavlink)
    except ConfigError as exc:
        raise SetupError(str(exc)) from None
    key_path = args.key if args.key is not None else link.key_file
    if key_path is None:
        raise SetupError("no key: give --key FILE or [link] key_file (quadstep teleop keygen FILE)")
    key = read_key(key_path, "--key" if args.key is not None else "[link] key_file")
    return config, link, key, haptic


# --------------------------------------------------------------------------------------
# the link end both loops are
# --------------------------------------------------------------------------------------


class LinkEndpoint:
    """A protocol endpoint on a UDP socket, with its counters and its sessions.

    The base of ``MasterLoop`` and ``OnboardLoop``: what their receiving and sending have in
    common.  Subclasses act on the packets :meth:`_accepted` yields.

    Parameters
    ----------
    sock : socket.socket
        Bound, non-blocking UDP socket.
    proto : quadstep.teleop.protocol.Master or quadstep.teleop.protocol.Onboard
        The protocol endpoint (keys, session, replay windows, per-reason counters).
    journal : Journal, optional
        Log; its metadata gets the list of sessions whenever one starts.

    Attributes
    ----------
    rx : int
        Datagrams received.
    rejected : int
        Datagrams the protocol refused (per reason in ``proto.counters``).
    send_errors : int
        Datagrams the kernel refused to send (buffer full, unreachable).
    session_index : int
        Sessions started (0 before the first).
    sessions : list of dict
        One entry per session: ``index``, ``session_id`` (16 hex digits) and where it
        started (as given to :meth:`_session_started`).
    """

    def __init__(
        self,
        sock: socket.socket,
        proto: protocol.Master | protocol.Onboard,
        journal: Journal | None = None,
    ) -> None:
        self.sock, self.proto, self.journal = sock, proto, journal
        self.rx = self.rejected = self.send_errors = 0
        self.session_index = 0
        self.sessions: list[dict[str, Any]] = []

    def _send(self, data: bytes, address: tuple[Any, ...]) -> None:
        try:
            self.sock.sendto(data, address)
        except OSError:  # buffer full, unreachable: the link is lossy anyway; counted
            self.send_errors += 1

    def _accepted(self) -> Iterator[tuple[protocol.Packet, bytes, Any]]:
        """The packets waiting on the socket that the protocol accepts, without blocking.

        Yields
        ------
        tuple of (Packet, bytes, address)
            The packet, the reply to send (a HELLO's HELLO_ACK, else empty) and the
            datagram's source.  Every datagram is counted in ``rx``, a refused one in
            ``rejected`` and not yielded.  At most :data:`RX_PER_TICK` datagrams are read
            per call: a flood (no key needed: a refused datagram costs ~4.5 us) would
            otherwise hold the tick for as long as it lasts.
        """
        proto = self.proto
        for data, addr in datagrams(self.sock, protocol.MAX_SIZE + 1, RX_PER_TICK):
            self.rx += 1
            rx = proto.receive(data)
            if rx.reason != protocol.Reason.OK:
                self.rejected += 1
                continue
            assert rx.packet is not None
            yield rx.packet, rx.reply, addr

    def _session_started(self, session_id: int, **where: Any) -> None:
        """Count a new session and record it (also in the journal's metadata, at once)."""
        self.session_index += 1
        self.sessions.append(
            {"index": self.session_index, "session_id": f"{session_id:016x}", **where}
        )
        if self.journal is not None:
            self.journal.set_meta(sessions=self.sessions)


# --------------------------------------------------------------------------------------
# the process: firmware, loop, exit
# --------------------------------------------------------------------------------------


def load_firmware(precision: str, simulated: bool) -> tuple[Any, FirmwareLibrary]:
    """The firmware runtime, and the simulation core when something is simulated.

    Parameters
    ----------
    precision : {"float", "double"}
        Build of the firmware runtime.
    simulated : bool
        Whether the process simulates its device or plant: then the runtime is the one the
        simulation core links (:func:`quadstep.sim.core.load_core`), so that the process
        runs the same C code as the closed-loop simulation.

    Returns
    -------
    tuple
        ``(core, firmware)``: the :class:`quadstep.sim.core.SimCore` (None unless
        ``simulated``) and the :class:`quadstep.codegen.firmware_bindings.FirmwareLibrary`.
    """
    if simulated:
        from quadstep.sim.core import load_core

        core = load_core(precision)
        return core, core.firmware
    from quadstep.codegen import firmware_bindings as fb

    return None, fb.load(precision)


class TickLoop(Protocol):
    """What :func:`run_loop` drives: ``MasterLoop`` and ``OnboardLoop``."""

    n: int
    journal: Journal | None

    def tick(self, wall: float = 0.0) -> None:
        """One tick; ``wall`` is its start [s] from the first tick's."""

    def stats(self) -> dict[str, Any]:
        """Counters of the run (the log's ``meta``)."""


def run_loop(
    loop: TickLoop,
    role: str,
    rate_hz: float,
    stop: threading.Event,
    *,
    duration: float | None,
    log: str | os.PathLike[str] | None,
    quiet: bool,
    channels: Sequence[tuple[str, int]],
    meta: dict[str, Any],
    ready: str,
    summary: Callable[[FixedRate], str],
    failures: Sequence[tuple[type[BaseException], str]] = ((OSError, "socket error"),),
    release: Callable[[], None] | None = None,
) -> int:
    """Run a link process's loop from its readiness line to its exit status.

    Opens the log (``log``: a :class:`Journal` with ``channels`` and ``meta``, given to
    ``loop.journal``), prints ``ready``, then ticks ``loop`` at ``rate_hz`` on a
    :class:`FixedRate` until ``duration`` has elapsed (``round(duration * rate_hz)`` ticks)
    or ``stop`` is set.  A failure of a kind in ``failures`` ends the run with exit status 1
    and the message ``"<what>: <exception>"``; then, also on any other exception,
    ``release`` runs, the log is closed with ``loop.stats()``, the scheduler's ``loop``
    statistics, ``failure`` and ``exit_code`` in its metadata.  The failure goes to stderr
    (``quadstep teleop ROLE: error: ...``), the ``summary`` line to stdout unless ``quiet``
    (always after a failure).

    Parameters
    ----------
    loop : TickLoop
        The process's loop, set up.
    role : str
        ``"master"`` or ``"onboard"`` (in the error message).
    rate_hz : float
        Tick rate [Hz].
    stop : threading.Event
        Stop request (:func:`install_stop_handlers`), checked before every tick.
    duration : float or None
        Run length [s]; None: until ``stop``.
    log : path-like or None
        ``--log``.
    quiet : bool
        ``--quiet``: no summary line after a clean run.
    channels : sequence of (str, int)
        Log channels.
    meta : dict
        Log metadata known before the run.
    ready : str
        Readiness line.
    summary : callable
        The final line, from the finished scheduler.
    failures : sequence of (exception type, str)
        Runtime failures and what they are called, first match wins (default: socket
        errors); a :class:`JournalError` (a log segment that cannot be created) is always
        one, ``"log"``.
    release : callable, optional
        Called first when the loop ends (e.g. the haptic device's ``stop``).

    Returns
    -------
    int
        :data:`EXIT_OK` or :data:`EXIT_RUNTIME`.

    Raises
    ------
    SetupError
        When the log cannot be created (before the readiness line).
    """
    failures = ((JournalError, "log"), *failures)
    if log is not None:
        loop.journal = Journal(log, channels, meta)
    journal = loop.journal
    n_ticks = None if duration is None else int(round(duration * rate_hz))
    # Everything set up so far (SymPy, NumPy, the loaded runtimes: a large heap) goes to the
    # permanent generation, so that the cyclic collector's full passes during the run scan
    # only what the loop allocates; a full pass over the set-up heap stalls a 1 kHz tick
    # for several periods.
    gc.collect()
    gc.freeze()
    say(ready)
    rate = FixedRate(rate_hz)
    code, failure = EXIT_OK, ""
    try:
        t0: float | None = None
        while not stop.is_set() and (n_ticks is None or loop.n < n_ticks):
            now = rate.wait()
            t0 = now if t0 is None else t0
            loop.tick(now - t0)
    except tuple(kind for kind, _ in failures) as exc:
        what = next(name for kind, name in failures if isinstance(exc, kind))
        code, failure = EXIT_RUNTIME, f"{what}: {exc}"
    except BaseException as exc:  # not a known failure: the log says so, then it propagates
        code, failure = EXIT_RUNTIME, f"unexpected {type(exc).__name__}: {exc!r}"
        raise
    finally:
        if release is not None:
            release()
        stats = {**loop.stats(), "loop": rate.stats(), "failure": failure, "exit_code": code}
        if journal is not None:
            try:
                journal.close(**stats)
            except OSError as exc:  # e.g. disk full: the journal keeps the run
                code = EXIT_RUNTIME
                failure = failure or (
                    f"--log: cannot write {str(journal.path)!r}: {exc} (the journal "
                    f"{str(journal.dir)!r} keeps the run; read_log reads it)"
                )
    if failure:
        say(f"quadstep teleop {role}: error: {failure}", sys.stderr)
    if not quiet or failure:
        say(summary(rate))
    return code
