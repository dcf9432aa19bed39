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

This module is the argument parsing and the dispatch; the plumbing both link processes
share (settings and keys, sockets, the fixed-rate loop, the crash-safe log) is
:mod:`quadstep.teleop.process_io`.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from quadstep.argtypes import SEED, finite_float, int_at_least
from quadstep.config import parse_address

from .process_io import (
    EXIT_BAD_INPUT,
    EXIT_OK,
    KEY_BYTES,
    SetupError,
    restored_stop_handlers,
    write_key,
)

__all__ = ["DEFAULT_CONFIG", "add_arguments", "main", "run", "vec3_arg"]

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = REPO_ROOT / "examples" / "hummingbird.toml"


# --------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------


_positive_float = finite_float(0.0, strict=True)
_nonnegative_float = finite_float(0.0)
_priority_at_least_1 = int_at_least(1)


def _realtime_priority(text: str) -> int:
    value = _priority_at_least_1(text)
    if value > 99:
        raise argparse.ArgumentTypeError(f"must be <= 99 (SCHED_FIFO priorities), got {value}")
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
    p.add_argument(
        "--quiet",
        action="store_true",
        help="no summary line after a clean run (the readiness line and errors still print)",
    )
    p.add_argument(
        "--realtime-priority",
        type=_realtime_priority,
        default=None,
        help="run the loop under SCHED_FIFO at this priority (1-99; needs root or "
        "CAP_SYS_NICE), as a deployed control or haptic loop runs",
    )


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
    p.add_argument("--seed", type=SEED, default=0, help="sim plant: gust seed (>= 0)")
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


def _keygen(args: argparse.Namespace) -> int:
    try:
        path = write_key(args.file, force=args.force)
    except SetupError as exc:
        return _fail(str(exc))
    print(f"wrote a {KEY_BYTES}-byte key to {path} (mode 0600)")
    return EXIT_OK


def _onboard(args: argparse.Namespace) -> int:
    from . import onboard_process

    with restored_stop_handlers():
        try:
            return onboard_process.main(args)
        except SetupError as exc:
            return _fail(str(exc))


def _master(args: argparse.Namespace) -> int:
    from . import master_process

    with restored_stop_handlers():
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
