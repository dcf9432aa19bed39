"""Configuration loading: every missing or invalid key is named, nothing crashes."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from quadstep.config import ConfigError, load, parse

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "hummingbird.toml"


def _example() -> dict:
    return tomllib.loads(EXAMPLE.read_text())


def test_example_loads():
    c = load(EXAMPLE)
    assert c.m == 0.5 and c.gains == (0.5, 9.81, 2.0, 2.0, 10.0, 6.0, 2.0)
    assert len(c.obstacles) == 1 and c.obstacles[0].r_out == 1.5
    assert c.D_device == (1.2, 1.2, 1.2)


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ("uav", "m"),
        ("controller", "eps"),
        ("teleop", "M_bar"),
        ("master", "rate_hz"),
        ("pspm", "E_max"),
        ("master", "K"),
    ],
)
def test_missing_key_is_named(table, key):
    data = _example()
    del data[table][key]
    with pytest.raises(ConfigError, match=rf"\[{table}\] is missing key '{key}'"):
        parse(data)


def test_missing_table_is_named():
    data = _example()
    del data["teleop"]
    with pytest.raises(ConfigError, match=r"missing table \[teleop\]"):
        parse(data)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d["uav"].__setitem__("m", -1.0), r"\[uav\] m = -1.0 must be > 0"),
        (lambda d: d["uav"].__setitem__("m", "heavy"), r"\[uav\] m must be a number"),
        (lambda d: d["master"].__setitem__("B", [1, 2]), r"\[master\] B must be a list of 3"),
        (lambda d: d["master"].__setitem__("K1", [1, 0, 1]), r"K1\[1\] = 0.0 must be > 0"),
        (lambda d: d["pspm"].__setitem__("E0", 5.0), r"E0 = 5.0 must not exceed E_max"),
        (lambda d: d["obstacle"][0].__setitem__("r_out", 0.1), r"r_out = 0.1 must exceed r_in"),
        (lambda d: d["obstacle"][0].__setitem__("gain", -2), r"gain = -2.0 must be >= 0"),
        (lambda d: d["uav"].__setitem__("g", True), r"\[uav\] g must be a number"),
    ],
)
def test_invalid_values_are_named(mutate, message):
    data = _example()
    mutate(data)
    with pytest.raises(ConfigError, match=message):
        parse(data)


def test_unreadable_and_invalid_toml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[uav\nm = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load(bad)
