"""The TOML configuration of a quadstep UAV/teleoperation setup.

Tables and keys (all required unless marked optional; SI units)::

    [uav]         m [kg], g [m/s^2]
    [controller]  b [N s/m], k [N/m], gamma, alpha [1/s], eps [1/s]          -- (3), (5), (7)
    [teleop]      eta, bp [1/s], epsbar [1/s], q_max [m], M_bar [m^2/s]       -- (11)-(17)
    [master]      B, K1, K (3-vectors), D_device (3-vector or scalar) [N s/m], rate_hz [Hz]
    [pspm]        E0 [J], E_max [J]
    [[obstacle]]  position (3-vector) [m], r_in [m], r_out [m], gain [m^2/s]  (zero or more)
    [link]        (optional table, every key optional) the real Internet link's processes:
                  onboard_listen, master_listen, master_peer ("HOST:PORT" strings),
                  key_file (path, relative to the configuration file), control_rate_hz,
                  plant_rate_hz, command_rate_hz, feedback_rate_hz, mavlink_rate_hz [Hz],
                  hello_period_s, rehandshake_after_s, command_timeout_s,
                  command_ramp_s [s] -- see :class:`LinkConfig` for defaults and ranges

:func:`load` raises :class:`ConfigError` naming the table and key for anything missing,
mistyped or out of its physical range (e.g. a negative mass); gain *conditions* are not
checked here but by ``quadstep check-gains``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "ConfigError",
    "Obstacle",
    "Config",
    "LinkConfig",
    "check_link",
    "load",
    "parse",
    "parse_address",
]


class ConfigError(ValueError):
    """An unreadable or incomplete configuration; the message names the key."""


@dataclass(frozen=True)
class Obstacle:
    """One ``[[obstacle]]`` entry."""

    position: tuple[float, float, float]
    r_in: float
    r_out: float
    gain: float


def parse_address(
    text: str, what: str = "address", allow_port_zero: bool = True
) -> tuple[str, int]:
    """Split ``"HOST:PORT"`` into ``(host, port)``.

    The one parser of ``HOST:PORT`` addresses: the ``[link]`` table, the ``--listen`` and
    ``--peer`` options of ``quadstep teleop master/onboard`` and the relay's ``--listen``
    and ``--onboard``.

    Parameters
    ----------
    text : str
        E.g. ``"127.0.0.1:47600"`` or ``"[::1]:47600"`` (an IPv6 host must be in brackets:
        its colons would make the port ambiguous); surrounding white space is ignored.
        Port 0 asks the operating system for a free port when binding.
    what : str
        Name used in the error message (e.g. ``"[link] onboard_listen"``).
    allow_port_zero : bool
        Whether port 0 is allowed (True for an address to bind, False for a destination).

    Returns
    -------
    tuple of (str, int)
        Host (without brackets) and port.

    Raises
    ------
    ValueError
        If ``text`` is not ``HOST:PORT`` with a non-empty host (an IPv6 one in brackets) and
        a decimal port in 0 .. 65535 (1 .. 65535 without ``allow_port_zero``).
    """
    if not isinstance(text, str):
        raise ValueError(f"{what} must be a string HOST:PORT, got {text!r}")
    usage = f"{what} must be HOST:PORT (e.g. 127.0.0.1:47600), got {text!r}"
    host, sep, port = text.strip().rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise ValueError(f"{what} {text!r}: write an IPv6 address in brackets, [ADDR]:PORT")
    if not sep or not host:
        raise ValueError(usage)
    if not (port.isascii() and port.isdigit()):
        raise ValueError(f"{usage}: port {port!r} is not an integer")
    value = int(port)
    low = 0 if allow_port_zero else 1
    if not low <= value <= 65535:
        why = " (port 0 is not a destination)" if value == 0 else ""
        raise ValueError(f"{what}: port {value} is outside {low} .. 65535{why}")
    return host, value


@dataclass(frozen=True)
class LinkConfig:
    """The optional ``[link]`` table: addresses, key file, rates and timeouts of the link.

    Every key is optional; the command line of ``quadstep teleop`` overrides each of them.

    Attributes
    ----------
    onboard_listen : str
        ``HOST:PORT`` the onboard process binds (default ``"0.0.0.0:47600"``).
    master_listen : str
        ``HOST:PORT`` the master process binds (default ``"0.0.0.0:0"``: any free port).
    master_peer : str
        ``HOST:PORT`` the master sends to: the onboard process or a relay in front of it
        (default ``"127.0.0.1:47600"``).
    key_file : str or None
        The 32-byte pre-shared key (docs/protocol.md); a relative path is relative to the
        configuration file's directory.  Default: none (``--key`` is then required).
    control_rate_hz : float
        Onboard control loop rate (default 200 Hz), > 0.
    plant_rate_hz : float
        Tick of the simulated plant (default 1000 Hz), an integer multiple of
        ``control_rate_hz``.
    command_rate_hz : float
        Rate of the master's COMMAND packets q(k) (default 100 Hz), > 0 and at most the
        haptic rate ``[master] rate_hz``.
    feedback_rate_hz : float
        Rate of the onboard FEEDBACK packets y(k) (default 200 Hz), > 0 and at most
        ``control_rate_hz``.
    mavlink_rate_hz : float
        SET_ATTITUDE_TARGET rate (default 100 Hz), >= 50 Hz.
    hello_period_s : float
        Period of the master's HELLO resend until a HELLO_ACK arrives (default 0.5 s), > 0.
        It must exceed the worst round-trip time: a resend replaces the outstanding nonce,
        so the answer to an earlier HELLO is refused as ``unsolicited``.
    rehandshake_after_s : float
        The master starts a new handshake after this long without an accepted FEEDBACK
        (default 1 s), > 0 (docs/protocol.md: a rebooted onboard computer has no session).
    command_timeout_s : float
        Onboard ``command_timeout`` (qs_runtime.h; this table's default 0.5 s), above one
        command period
        ``1 / command_rate_hz``: after this silence q(k) ramps to zero and
        QS_FLAG_LINK_TIMEOUT is raised.
    command_ramp_s : float
        Onboard ``command_ramp`` (default 1 s), > 0: duration of that ramp.
    """

    onboard_listen: str = "0.0.0.0:47600"
    master_listen: str = "0.0.0.0:0"
    master_peer: str = "127.0.0.1:47600"
    key_file: str | None = None
    control_rate_hz: float = 200.0
    plant_rate_hz: float = 1000.0
    command_rate_hz: float = 100.0
    feedback_rate_hz: float = 200.0
    mavlink_rate_hz: float = 100.0
    hello_period_s: float = 0.5
    rehandshake_after_s: float = 1.0
    command_timeout_s: float = 0.5
    command_ramp_s: float = 1.0


@dataclass(frozen=True)
class Config:
    """A validated configuration (see the module docstring for units)."""

    m: float
    g: float
    b: float
    k: float
    gamma: float
    alpha: float
    eps: float
    eta: float
    bp: float
    epsbar: float
    q_max: float
    M_bar: float
    B: tuple[float, float, float]
    K1: tuple[float, float, float]
    K: tuple[float, float, float]
    D_device: tuple[float, float, float]
    rate_hz: float
    E0: float
    E_max: float
    obstacles: tuple[Obstacle, ...] = field(default_factory=tuple)
    source: str = "<memory>"
    link: LinkConfig = field(default_factory=LinkConfig)

    @property
    def gains(self) -> tuple[float, float, float, float, float, float, float]:
        """Controller gain vector ``(m, g, b, k, gamma, alpha, eps)`` of ``qs_controller``."""
        return (self.m, self.g, self.b, self.k, self.gamma, self.alpha, self.eps)

    def parameter_values(self) -> dict[str, float]:
        """Scalar parameters by name, as used by :mod:`quadstep.symbolic.conditions`."""
        return {
            "m": self.m,
            "g": self.g,
            "b": self.b,
            "k": self.k,
            "gamma": self.gamma,
            "alpha": self.alpha,
            "eps": self.eps,
            "eta": self.eta,
            "bp": self.bp,
            "epsbar": self.epsbar,
        }


#: The largest finite float32 (FLT_MAX): the flight build's qs_real holds no larger value.
FLOAT32_MAX = 3.4028234663852886e38


def _finite_float(value: int | float, what: str) -> float:
    """A TOML number as a finite float (a huge integer overflows: named, not a traceback),
    and within the float range of the flight build (``|value| <= FLT_MAX``: a larger one is
    infinite there, and the firmware refuses it as not finite)."""
    try:
        out = float(value)
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        text = str(value)
        if len(text) > 24:
            text = f"{text[:20]}... ({len(text)} digits)"
        raise ConfigError(f"{what} must be finite, got {text}")
    if abs(out) > FLOAT32_MAX:
        raise ConfigError(
            f"{what} = {out:g} is beyond the float range (|x| <= {FLOAT32_MAX:.8g}) of the "
            "flight build, where it would be infinite"
        )
    return out


def _number(table: dict[str, Any], name: str, key: str) -> float:
    if key not in table:
        raise ConfigError(f"[{name}] is missing key '{key}'")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"[{name}] {key} must be a number, got {value!r}")
    return _finite_float(value, f"[{name}] {key}")


def _vector(
    table: dict[str, Any], name: str, key: str, allow_scalar: bool = False
) -> tuple[float, float, float]:
    if key not in table:
        raise ConfigError(f"[{name}] is missing key '{key}'")
    value = table[key]
    if allow_scalar and isinstance(value, int | float) and not isinstance(value, bool):
        value = [value] * 3
    if not isinstance(value, list) or len(value) != 3:
        raise ConfigError(f"[{name}] {key} must be a list of 3 numbers, got {value!r}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ConfigError(f"[{name}] {key}[{i}] must be a finite number, got {v!r}")
        out.append(_finite_float(v, f"[{name}] {key}[{i}]"))
    return (out[0], out[1], out[2])


def _table(data: dict[str, Any], name: str) -> dict[str, Any]:
    if name not in data:
        raise ConfigError(f"missing table [{name}]")
    table = data[name]
    if not isinstance(table, dict):
        raise ConfigError(f"[{name}] must be a table")
    return table


#: The keys of each table (``[link]``'s: :data:`_LINK_ADDRESSES`, :data:`_LINK_NUMBERS`).
_TABLE_KEYS = {
    "uav": ("m", "g"),
    "controller": ("b", "k", "gamma", "alpha", "eps"),
    "teleop": ("eta", "bp", "epsbar", "q_max", "M_bar"),
    "master": ("B", "K1", "K", "D_device", "rate_hz"),
    "pspm": ("E0", "E_max"),
    "obstacle": ("position", "r_in", "r_out", "gain"),
}


def _refuse_unknown(data: dict[str, Any]) -> None:
    """A table or key this format does not have is an error, not ignored: a typo such as
    ``[[obstacles]]`` would silently drop the obstacle (and Prop. 1 would hold trivially)."""
    known = sorted([*_TABLE_KEYS, "link"])
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"unknown table(s) or key(s) {unknown} at the top level; known: {known}")
    for name, keys in _TABLE_KEYS.items():
        entries = data.get(name, [])
        if name != "obstacle":
            entries = [entries]
        for j, table in enumerate(entries if isinstance(entries, list) else []):
            if isinstance(table, dict) and (extra := sorted(set(table) - set(keys))):
                where = f"[[obstacle]] entry {j}" if name == "obstacle" else f"[{name}]"
                raise ConfigError(f"{where} has unknown key(s) {extra}; known: {list(keys)}")


def _positive(name: str, key: str, value: float) -> None:
    if not value > 0.0:
        raise ConfigError(f"[{name}] {key} = {value} must be > 0")


def parse(data: dict[str, Any], source: str = "<memory>") -> Config:
    """Validate a parsed TOML document.

    Parameters
    ----------
    data : dict
        Output of :func:`tomllib.loads`.
    source : str
        Name used in messages.

    Returns
    -------
    Config
        The configuration.

    Raises
    ------
    ConfigError
        Naming the table and key that is missing, mistyped or out of range (or that
        ``data`` is not a table at all).
    """
    if not isinstance(data, Mapping):  # a str would be "unknown keys ['a', 'b', 'c']"
        raise ConfigError(
            f"{source}: a configuration is a table of tables, got {type(data).__name__}"
        )
    _refuse_unknown(data)
    uav, ctl = _table(data, "uav"), _table(data, "controller")
    tel, mst, psp = _table(data, "teleop"), _table(data, "master"), _table(data, "pspm")
    values: dict[str, Any] = {}
    for name, table, keys in (
        ("uav", uav, ("m", "g")),
        ("controller", ctl, ("b", "k", "gamma", "alpha", "eps")),
        ("teleop", tel, ("eta", "bp", "epsbar", "q_max", "M_bar")),
        ("pspm", psp, ("E0", "E_max")),
    ):
        for key in keys:
            values[key] = _number(table, name, key)
    _positive("uav", "m", values["m"])
    _positive("uav", "g", values["g"])
    for key in ("q_max", "M_bar"):
        _positive("teleop", key, values[key])
    for key in ("E0", "E_max"):
        if values[key] < 0.0:
            raise ConfigError(f"[pspm] {key} = {values[key]} must be >= 0")
    if values["E0"] > values["E_max"]:
        raise ConfigError(f"[pspm] E0 = {values['E0']} must not exceed E_max = {values['E_max']}")
    for key in ("B", "K1", "K"):
        values[key] = _vector(mst, "master", key)
        for i, v in enumerate(values[key]):
            _positive("master", f"{key}[{i}]", v)
    values["D_device"] = _vector(mst, "master", "D_device", allow_scalar=True)
    for i, v in enumerate(values["D_device"]):
        if v < 0.0:
            raise ConfigError(f"[master] D_device[{i}] = {v} must be >= 0")
    values["rate_hz"] = _number(mst, "master", "rate_hz")
    _positive("master", "rate_hz", values["rate_hz"])

    obstacles = []
    raw = data.get("obstacle", [])
    if not isinstance(raw, list):
        raise ConfigError("[[obstacle]] must be an array of tables")
    for j, entry in enumerate(raw):
        name = f"obstacle {j}"
        if not isinstance(entry, dict):
            raise ConfigError(f"[[obstacle]] entry {j} must be a table")
        position = _vector(entry, name, "position")
        r_in, r_out = _number(entry, name, "r_in"), _number(entry, name, "r_out")
        gain = _number(entry, name, "gain")
        _positive(name, "r_in", r_in)
        if not r_out > r_in:
            raise ConfigError(f"[{name}] r_out = {r_out} must exceed r_in = {r_in}")
        if gain < 0.0:
            raise ConfigError(f"[{name}] gain = {gain} must be >= 0 (0 means inactive)")
        obstacles.append(Obstacle(position, r_in, r_out, gain))
    link = _link(data, values["rate_hz"], source)
    return Config(**values, obstacles=tuple(obstacles), source=source, link=link)


_LINK_ADDRESSES = ("onboard_listen", "master_listen", "master_peer")
_LINK_NUMBERS = (
    "control_rate_hz",
    "plant_rate_hz",
    "command_rate_hz",
    "feedback_rate_hz",
    "mavlink_rate_hz",
    "hello_period_s",
    "rehandshake_after_s",
    "command_timeout_s",
    "command_ramp_s",
)


def check_link(
    link: LinkConfig,
    haptic_rate_hz: float,
    names: Mapping[str, str] | None = None,
    *,
    simulated_plant: bool = True,
    mavlink: bool = False,
) -> None:
    """Range checks of a :class:`LinkConfig` (also after command-line overrides).

    Parameters
    ----------
    link : LinkConfig
        The settings.
    haptic_rate_hz : float
        ``[master] rate_hz`` (or its override), the bound of ``command_rate_hz``.
    names : mapping of str to str, optional
        Label of each field in the messages (default ``"[link] <field>"``), e.g. the
        command-line option that set it.
    simulated_plant : bool, optional
        Whether a simulated plant runs at ``plant_rate_hz`` (then an integer multiple of
        ``control_rate_hz`` is required); ``False`` for a process without one (an autopilot
        flies, or the master).
    mavlink : bool, optional
        Whether MAVLink setpoints are sent at ``mavlink_rate_hz`` (then ``>= 50`` and at most
        ``control_rate_hz``: they are sent from the control loop); ``False`` elsewhere, so a
        file for a slow loop or for the master need not set it.

    Raises
    ------
    ConfigError
        Naming the setting and the bound it breaks.
    """

    def name(key: str) -> str:
        return (names or {}).get(key, f"[link] {key}")

    if not (math.isfinite(haptic_rate_hz) and haptic_rate_hz > 0.0):  # NaN compares false
        raise ConfigError(f"the haptic rate {haptic_rate_hz} Hz must be finite and > 0")
    for key in _LINK_NUMBERS:
        value = getattr(link, key)
        if not math.isfinite(value):
            raise ConfigError(f"{name(key)} must be finite, got {value}")
        if key != "command_timeout_s" and not value > 0.0:
            raise ConfigError(f"{name(key)} = {value} must be > 0")
    if not link.command_timeout_s > 1.0 / link.command_rate_hz:
        # else every gap between two COMMANDs is a timeout: the flag flickers and q(k) dips
        raise ConfigError(
            f"{name('command_timeout_s')} = {link.command_timeout_s:g} s must exceed one command "
            f"period, 1 / {name('command_rate_hz')} = {1.0 / link.command_rate_hz:g} s"
        )
    for key in _LINK_ADDRESSES:
        try:
            # a destination needs a port; a listen address may take any free one (0)
            parse_address(getattr(link, key), name(key), allow_port_zero=key != "master_peer")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    ratio = link.plant_rate_hz / link.control_rate_hz
    if simulated_plant and (abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1):
        raise ConfigError(
            f"{name('plant_rate_hz')} = {link.plant_rate_hz} must be an integer multiple of "
            f"{name('control_rate_hz')} = {link.control_rate_hz}"
        )
    if link.feedback_rate_hz > link.control_rate_hz:
        raise ConfigError(
            f"{name('feedback_rate_hz')} = {link.feedback_rate_hz} must not exceed "
            f"{name('control_rate_hz')} = {link.control_rate_hz} (one FEEDBACK per control "
            f"step at most)"
        )
    if not link.feedback_rate_hz * link.rehandshake_after_s > 1.0:
        raise ConfigError(
            f"{name('feedback_rate_hz')} = {link.feedback_rate_hz:g}: one FEEDBACK every "
            f"{1.0 / link.feedback_rate_hz:g} s, not within {name('rehandshake_after_s')} = "
            f"{link.rehandshake_after_s:g} s: the master would re-handshake between any two"
        )
    if link.command_rate_hz > haptic_rate_hz:
        raise ConfigError(
            f"{name('command_rate_hz')} = {link.command_rate_hz} must not exceed the haptic "
            f"rate {haptic_rate_hz} Hz (one COMMAND per haptic tick at most)"
        )
    if mavlink and link.mavlink_rate_hz < 50.0:
        raise ConfigError(f"{name('mavlink_rate_hz')} = {link.mavlink_rate_hz} must be >= 50")
    if mavlink and link.mavlink_rate_hz > link.control_rate_hz:
        raise ConfigError(
            f"{name('mavlink_rate_hz')} = {link.mavlink_rate_hz} must not exceed "
            f"{name('control_rate_hz')} = {link.control_rate_hz} (the setpoints are sent from "
            f"the control loop, one per step at most)"
        )


def _link(data: dict[str, Any], haptic_rate_hz: float, source: str) -> LinkConfig:
    """Validate the optional ``[link]`` table (see :class:`LinkConfig`)."""
    if "link" not in data:
        # the defaults are checked as a table's values would be (against [master] rate_hz)
        try:
            check_link(LinkConfig(), haptic_rate_hz, simulated_plant=False)
        except ConfigError as exc:
            raise ConfigError(
                f"{exc} -- the value is [link]'s default (the configuration has no [link] "
                f"table): add one that sets it"
            ) from None
        return LinkConfig()
    table = data["link"]
    if not isinstance(table, dict):
        raise ConfigError("[link] must be a table")
    known = {*_LINK_ADDRESSES, *_LINK_NUMBERS, "key_file"}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"[link] has unknown key(s) {unknown}; known: {sorted(known)}")
    values: dict[str, Any] = {}
    for key in _LINK_ADDRESSES:
        if key in table:
            try:
                parse_address(table[key], f"[link] {key}", allow_port_zero=key != "master_peer")
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
            values[key] = table[key].strip()
    if "key_file" in table:
        key_file = table["key_file"]
        if not isinstance(key_file, str) or not key_file.strip():
            raise ConfigError(f"[link] key_file must be a non-empty path string, got {key_file!r}")
        try:
            path = Path(key_file).expanduser()
        except RuntimeError as exc:  # "~user" of an unknown user, or no home directory
            raise ConfigError(f"[link] key_file = {key_file!r}: {exc}") from None
        if not path.is_absolute() and source != "<memory>":
            path = Path(source).resolve().parent / path
        values["key_file"] = str(path)
    for key in _LINK_NUMBERS:
        if key in table:
            values[key] = _number(table, "link", key)
    link = LinkConfig(**values)
    # The plant rate is checked where a simulated plant runs (teleop onboard with --plant
    # sim): a file for an autopilot or for the master may leave it at its default.
    check_link(link, haptic_rate_hz, simulated_plant=False)
    return link


def load(path: str | Path) -> Config:
    """Read and validate a TOML configuration file.

    Parameters
    ----------
    path : str or Path
        File to read.

    Returns
    -------
    Config
        The configuration.

    Raises
    ------
    ConfigError
        For an unreadable file, invalid TOML, or a missing/invalid key (named).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path} is not UTF-8 text (byte {exc.start}): not a TOML file") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path} is not valid TOML: {exc}") from None
    return parse(data, source=str(path))
