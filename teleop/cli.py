"""``quadstep teleop ...``: the two link processes, the relay, and the key generator.

Subcommands (docs/teleop.md)::

    quadstep teleop keygen FILE [--force]
    quadstep teleop onboard [--config F] [--key FILE] [--listen HOST:PORT] [--peer HOST:PORT]
                            [--rate-hz HZ] [--feedback-rate-hz HZ] [--plant sim|none]
                            [--mavlink CONN [--mavlink-rate-hz HZ] [--mavlink-signing-key F]]
                            [--duration S] [--log FILE.npz] [--seed S] ...
    quadstep teleop master  [--config F] [--key FILE] [--listen HOST:PORT] [--peer HOST:PORT]
                            [--rate-hz HZ] [--command-rate-hz HZ] [--device sim|MOD:FACTORY]
                            [--human fig1|hold|FILE.json] [--duration S] [--log FILE.npz] ...
    quadstep teleop relay   --listen HOST:PORT --onboard HOST:PORT [--delay-ms MS] [--loss P] ...

Every option not given on the command line comes from the configuration's optional
``[link]`` table (:class:`quadstep.config.LinkConfig`), else from its default.  Each process
prints one readiness line once its socket is bound (``onboard ready: listening on
HOST:PORT ...``, ``master ready: listening on HOST:PORT, peer HOST:PORT ...``) and stops
cleanly on SIGTERM or SIGINT (the log is written).

Exit codes of ``master``, ``onboard`` and ``keygen``: 0 finished (``--duration`` elapsed, or
stopped by SIGTERM/SIGINT) with the log written; 1 a runtime failure (device fault, socket
error during the run; the log is still written); 2 bad input, nothing run (unreadable
configuration, bad key file, bad address, out-of-range option, firmware refusing the
configuration, address already in use).  ``relay``: see :mod:`quadstep.teleop.relay`.

This module also holds the plumbing both link processes share: key files, UDP sockets, the
fixed-rate deadline scheduler (:class:`FixedRate`), the crash-safe log (:class:`Journal`,
:func:`read_log`) and the stop flag set by the signal handlers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import secrets
import shutil
import signal
import socket
import stat
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quadstep.config import Config, ConfigError, LinkConfig, check_link, load, parse_address

__all__ = [
    "DEFAULT_CONFIG",
    "EXIT_BAD_INPUT",
    "EXIT_OK",
    "EXIT_RUNTIME",
    "FixedRate",
    "Journal",
    "LogData",
    "SetupError",
    "add_arguments",
    "bind_udp",
    "format_address",
    "install_stop_handlers",
    "main",
    "read_key",
    "read_log",
    "run",
    "write_key",
]

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = REPO_ROOT / "examples" / "hummingbird.toml"
KEY_BYTES = 32

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_BAD_INPUT = 2


class SetupError(ValueError):
    """Bad input found before a process starts (exit status 2); the message names it."""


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
    if force and p.exists():
        p.unlink()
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
    """``HOST:PORT`` (IPv6 hosts in brackets)."""
    host, port = address[0], address[1]
    return f"[{host}]:{port}" if ":" in str(host) else f"{host}:{port}"


def resolve(address: tuple[str, int], what: str) -> tuple[int, tuple[Any, ...]]:
    """Address family and socket address of ``(host, port)``.

    Raises
    ------
    SetupError
        If the host does not resolve.
    """
    try:
        infos = socket.getaddrinfo(address[0], address[1], type=socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise SetupError(f"{what} host {address[0]!r} does not resolve: {exc}") from None
    family, _, _, _, sockaddr = infos[0]
    return family, sockaddr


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
    for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, 1 << 20)
        except OSError:  # pragma: no cover - a kernel limit; the default still works
            pass
    return sock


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


class Journal:
    """Row log that survives SIGKILL, finalised to an ``.npz`` by :meth:`close`.

    Rows of ``float64`` channels are written straight into memory-mapped segment files
    (``<log>.journal/seg-NNNNNN.f64``, ``segment_rows`` rows each, created sparse) and a row
    counter (``<log>.journal/rows``, one int64) is bumped after each row: the kernel's page
    cache keeps what was written when the process is killed, so :func:`read_log` recovers
    every committed row.  :meth:`set_meta` rewrites ``<log>.journal/layout.json`` atomically
    (for rare events such as a new session).  :meth:`close` writes ``<log>`` (an ``.npz``
    with one array per channel and ``meta`` as a JSON string) and removes the journal.

    Parameters
    ----------
    path : path-like
        The final ``.npz``.
    channels : sequence of (str, int)
        Channel names and widths (columns).
    meta : dict
        JSON-serialisable metadata (configuration, rates, ...).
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
            raise SetupError(f"--log: directory {str(self.path.parent)!r} does not exist")
        self.dir = journal_dir(self.path)
        if self.dir.exists():
            shutil.rmtree(self.dir)
        self.dir.mkdir()
        self.channels = [(str(n), int(w)) for n, w in channels]
        self.slices: dict[str, slice] = {}
        col = 0
        for name, width in self.channels:
            self.slices[name] = slice(col, col + width)
            col += width
        self.ncols = col
        self.segment_rows = int(segment_rows)
        self.meta = dict(meta)
        self._write_layout()
        self._count = np.memmap(self.dir / "rows", dtype=np.int64, mode="w+", shape=(1,))
        self._segments: list[np.memmap] = []
        self._seg: np.ndarray | None = None
        self._i = self.segment_rows
        self.rows = 0
        self.closed = False

    def _write_layout(self) -> None:
        layout = {
            "channels": self.channels,
            "ncols": self.ncols,
            "segment_rows": self.segment_rows,
            "meta": self.meta,
        }
        tmp = self.dir / "layout.json.tmp"
        tmp.write_text(json.dumps(_jsonable(layout), indent=1))
        os.replace(tmp, self.dir / "layout.json")

    def set_meta(self, **items: Any) -> None:
        """Update metadata items (kept in the journal at once, atomically)."""
        self.meta.update(items)
        self._write_layout()

    def next_row(self) -> np.ndarray:
        """The writable row (``ncols`` float64) to fill; :meth:`commit` keeps it."""
        if self._i == self.segment_rows:
            seg = np.memmap(
                self.dir / f"seg-{len(self._segments):06d}.f64",
                dtype=np.float64,
                mode="w+",
                shape=(self.segment_rows, self.ncols),
            )
            self._segments.append(seg)
            self._seg, self._i = seg, 0
        assert self._seg is not None
        return self._seg[self._i]

    def commit(self) -> None:
        """Count the row filled since :meth:`next_row`."""
        self._i += 1
        self.rows += 1
        self._count[0] = self.rows

    def arrays(self) -> dict[str, np.ndarray]:
        """The committed rows per channel (copies; width-1 channels as 1-D arrays)."""
        return _split(self._segments, self.rows, self.channels, self.slices)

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
        np.savez(tmp, meta=np.array(json.dumps(_jsonable(self.meta))), **data)
        os.replace(tmp, self.path)
        self._segments.clear()
        self._seg = None
        del self._count
        shutil.rmtree(self.dir, ignore_errors=True)
        self.closed = True
        return self.path


def _split(
    segments: Sequence[np.ndarray],
    rows: int,
    channels: Sequence[tuple[str, int]],
    slices: dict[str, slice],
) -> dict[str, np.ndarray]:
    if segments:
        full = np.concatenate([np.asarray(s) for s in segments], axis=0)[:rows]
    else:
        full = np.zeros((0, sum(w for _, w in channels)))
    out = {}
    for name, width in channels:
        block = np.array(full[:, slices[name]])
        out[name] = block[:, 0] if width == 1 else block
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _jsonable(dataclasses.asdict(value))
    if isinstance(value, Path):
        return str(value)
    return value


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
    ncols = int(layout["ncols"])
    seg_rows = int(layout["segment_rows"])
    rows = int(np.fromfile(d / "rows", dtype=np.int64, count=1)[0])
    slices, col = {}, 0
    for name, width in channels:
        slices[name] = slice(col, col + width)
        col += width
    segs = []
    k = 0
    while (d / f"seg-{k:06d}.f64").exists() and k * seg_rows < rows:
        segs.append(np.fromfile(d / f"seg-{k:06d}.f64", dtype=np.float64).reshape(-1, ncols))
        k += 1
    meta = dict(layout["meta"])
    meta["complete"] = False
    return LogData(_split(segs, rows, channels, slices), meta)


# --------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be finite and > 0, got {text}")
    return value


def _nonnegative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"must be finite and >= 0, got {text}")
    return value


def _address(text: str) -> tuple[str, int]:
    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def vec3_arg(text: str) -> tuple[float, float, float]:
    """``"X,Y,Z"`` (or one number for all three) as three finite floats."""
    parts = [p for p in text.replace(" ", "").split(",") if p]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not X,Y,Z") from None
    if len(values) == 1:
        values *= 3
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} must be 3 finite numbers X,Y,Z")
    return (values[0], values[1], values[2])


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        default=str(DEFAULT_CONFIG),
        help="TOML configuration (default examples/hummingbird.toml); its optional [link] "
        "table gives the defaults of the link options",
    )
    p.add_argument("--key", default=None, help="32-byte pre-shared key file ([link] key_file)")
    p.add_argument("--listen", type=_address, default=None, help="HOST:PORT to bind")
    p.add_argument(
        "--duration", type=_positive_float, default=None, help="stop after S seconds [s]"
    )
    p.add_argument("--log", default=None, help="log file (.npz), written at exit")
    p.add_argument(
        "--precision",
        choices=("float", "double"),
        default="float",
        help="firmware runtime build (float: the flight build)",
    )
    p.add_argument("--quiet", action="store_true", help="only the readiness and final lines")


def add_arguments(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``teleop`` command (subcommands keygen, onboard, master, relay).

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level ``add_subparsers()`` object of ``quadstep``.

    Returns
    -------
    argparse.ArgumentParser
        The ``teleop`` parser.
    """
    teleop = subparsers.add_parser(
        "teleop",
        help="the real Internet link: master and onboard processes over UDP, relay, keys",
        description=__doc__.splitlines()[0],
    )
    sub = teleop.add_subparsers(dest="teleop_command", required=True)

    p = sub.add_parser("keygen", help="write a random 32-byte pre-shared key (mode 0600)")
    p.add_argument("file", help="key file to create")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.set_defaults(func=_keygen)

    p = sub.add_parser("onboard", help="onboard process: firmware runtime, plant or autopilot")
    _common(p)
    p.add_argument(
        "--peer",
        type=_address,
        default=None,
        help="fixed HOST:PORT for FEEDBACK (default: the source of the newest accepted COMMAND)",
    )
    p.add_argument("--rate-hz", type=_positive_float, default=None, help="control rate [Hz]")
    p.add_argument("--feedback-rate-hz", type=_positive_float, default=None, help="[Hz]")
    p.add_argument("--plant-rate-hz", type=_positive_float, default=None, help="plant tick [Hz]")
    p.add_argument(
        "--plant",
        choices=("sim", "none"),
        default="sim",
        help="sim: the simulation's UAV (1)-(2); none: an autopilot flies (needs --mavlink; "
        "its state comes from LOCAL_POSITION_NED and ATTITUDE_QUATERNION)",
    )
    p.add_argument("--x0", type=vec3_arg, default=(0.5, 0.0, -1.0), help="initial x [m] NED")
    p.add_argument("--wind", type=vec3_arg, default=None, help="sim plant: constant delta [N]")
    p.add_argument("--gust-sigma", type=vec3_arg, default=None, help="sim plant: gust RMS [N]")
    p.add_argument(
        "--rate-tau", type=_nonnegative_float, default=None, help="sim plant: rate lag [s]"
    )
    p.add_argument("--seed", type=int, default=0, help="sim plant: gust seed")
    p.add_argument("--command-timeout-s", type=_nonnegative_float, default=None, help="[s]")
    p.add_argument("--command-ramp-s", type=_positive_float, default=None, help="[s]")
    p.add_argument(
        "--mavlink",
        default=None,
        help="pymavlink connection string of the autopilot, e.g. udpout:127.0.0.1:14540",
    )
    p.add_argument("--mavlink-rate-hz", type=_positive_float, default=None, help=">= 50 Hz")
    p.add_argument("--mavlink-signing-key", default=None, help="32-byte MAVLink 2 signing key")
    p.add_argument("--mavlink-link-id", type=int, default=0, help="signing link id 0..255")
    p.add_argument("--mavlink-target-system", type=int, default=1)
    p.add_argument("--mavlink-target-component", type=int, default=1)
    p.add_argument(
        "--hover-thrust",
        type=float,
        default=0.5,
        help="normalised thrust that holds hover (PX4 MPC_THR_HOVER), in (0, 1)",
    )
    p.add_argument("--thrust-model", choices=("linear", "quadratic"), default="linear")
    p.add_argument(
        "--state-timeout-s",
        type=_positive_float,
        default=0.2,
        help="--plant none: autopilot state older than this is a fault (safe command)",
    )
    p.set_defaults(func=_onboard)

    p = sub.add_parser("master", help="master process: haptic loop (19) with PSPM")
    _common(p)
    p.add_argument("--peer", type=_address, default=None, help="onboard (or relay) HOST:PORT")
    p.add_argument("--rate-hz", type=_positive_float, default=None, help="haptic rate [Hz]")
    p.add_argument("--command-rate-hz", type=_positive_float, default=None, help="[Hz]")
    p.add_argument("--hello-period-s", type=_positive_float, default=None, help="[s]")
    p.add_argument("--rehandshake-after-s", type=_positive_float, default=None, help="[s]")
    p.add_argument(
        "--device",
        default="sim",
        help="sim (the simulated device and operator) or MODULE:FACTORY returning a "
        "HapticDevice (quadstep.teleop.device)",
    )
    p.add_argument(
        "--human",
        default="fig1",
        help="simulated operator: fig1, hold, or a JSON file (docs/teleop.md)",
    )
    p.set_defaults(func=_master)

    try:
        from . import relay
    except ImportError as exc:  # pragma: no cover - the relay module ships with the package
        reason = str(exc)
        p = sub.add_parser("relay", help=f"(unavailable: {reason})")
        p.set_defaults(func=lambda args: _fail(f"the relay is unavailable: {reason}"))
    else:
        relay.add_arguments(sub)
    return teleop


def _fail(message: str, code: int = EXIT_BAD_INPUT) -> int:
    print(f"quadstep teleop: error: {message}", file=sys.stderr, flush=True)
    return code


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
    if role == "master":
        if args.listen is not None:
            changes["master_listen"] = format_address(args.listen)
        if args.peer is not None:
            changes["master_peer"] = format_address(args.peer)
    link = dataclasses.replace(link, **changes)
    try:
        check_link(link, haptic, names)
    except ConfigError as exc:
        raise SetupError(str(exc)) from None
    key_path = args.key if args.key is not None else link.key_file
    if key_path is None:
        raise SetupError("no key: give --key FILE or [link] key_file (quadstep teleop keygen FILE)")
    key = read_key(key_path, "--key" if args.key is not None else "[link] key_file")
    return config, link, key, haptic


def _keygen(args: argparse.Namespace) -> int:
    try:
        path = write_key(args.file, force=args.force)
    except SetupError as exc:
        return _fail(str(exc))
    print(f"wrote a {KEY_BYTES}-byte key to {path} (mode 0600)")
    return EXIT_OK


def _onboard(args: argparse.Namespace) -> int:
    from . import onboard_process

    try:
        return onboard_process.main(args)
    except SetupError as exc:
        return _fail(str(exc))


def _master(args: argparse.Namespace) -> int:
    from . import master_process

    try:
        return master_process.main(args)
    except SetupError as exc:
        return _fail(str(exc))


def run(args: argparse.Namespace) -> int:
    """Run the parsed ``teleop`` subcommand.

    Parameters
    ----------
    args : argparse.Namespace
        From a parser set up by :func:`add_arguments`.

    Returns
    -------
    int
        Exit code (module docstring).
    """
    return int(args.func(args))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m quadstep.teleop.cli``: the ``teleop`` command alone.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments after ``teleop`` (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit code.
    """
    parser = argparse.ArgumentParser(prog="quadstep")
    add_arguments(parser.add_subparsers(dest="command", required=True))
    return run(parser.parse_args(["teleop", *(sys.argv[1:] if argv is None else argv)]))


if __name__ == "__main__":
    sys.exit(main())
