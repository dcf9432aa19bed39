"""The TOML configuration of a quadstep UAV/teleoperation setup.

Tables and keys (all required unless marked optional; SI units)::

    [uav]         m [kg], g [m/s^2]
    [controller]  b [N s/m], k [N/m], gamma, alpha [1/s], eps [1/s]          -- (3), (5), (7)
    [teleop]      eta, bp [1/s], epsbar [1/s], q_max [m], M_bar [m^2/s]       -- (11)-(17)
    [master]      B, K1, K (3-vectors), D_device (3-vector or scalar) [N s/m], rate_hz [Hz]
    [pspm]        E0 [J], E_max [J]
    [[obstacle]]  position (3-vector) [m], r_in [m], r_out [m], gain [m^2/s]  (zero or more)

:func:`load` raises :class:`ConfigError` naming the table and key for anything missing,
mistyped or out of its physical range (e.g. a negative mass); gain *conditions* are not
checked here but by ``quadstep check-gains``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "Obstacle", "Config", "load", "parse"]


class ConfigError(ValueError):
    """An unreadable or incomplete configuration; the message names the key."""


@dataclass(frozen=True)
class Obstacle:
    """One ``[[obstacle]]`` entry."""

    position: tuple[float, float, float]
    r_in: float
    r_out: float
    gain: float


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


def _number(table: dict[str, Any], name: str, key: str) -> float:
    if key not in table:
        raise ConfigError(f"[{name}] is missing key '{key}'")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"[{name}] {key} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"[{name}] {key} must be finite, got {value}")
    return value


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
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
            raise ConfigError(f"[{name}] {key}[{i}] must be a finite number, got {v!r}")
        out.append(float(v))
    return (out[0], out[1], out[2])


def _table(data: dict[str, Any], name: str) -> dict[str, Any]:
    if name not in data:
        raise ConfigError(f"missing table [{name}]")
    table = data[name]
    if not isinstance(table, dict):
        raise ConfigError(f"[{name}] must be a table")
    return table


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
        Naming the table and key that is missing, mistyped or out of range.
    """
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
    return Config(**values, obstacles=tuple(obstacles), source=source)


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
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path} is not valid TOML: {exc}") from None
    return parse(data, source=str(path))
