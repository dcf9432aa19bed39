"""Configuration loading: every missing or invalid key is named, nothing crashes."""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from pathlib import Path

import pytest
from quadstep.teleop.process_io import format_address

from quadstep.config import ConfigError, LinkConfig, check_link, load, parse, parse_address

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "hummingbird.toml"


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


# ---- the optional [link] table ------------------------------------------------------------


def test_link_table_is_optional_with_defaults():
    data = _example()
    del data["link"]
    link = parse(data).link
    assert link.onboard_listen == "0.0.0.0:47600" and link.key_file is None
    assert (link.command_timeout_s, link.command_ramp_s, link.hello_period_s) == (0.5, 1.0, 0.5)
    assert load(EXAMPLE).link == link  # the example spells out the defaults


def test_link_key_file_is_relative_to_the_config(tmp_path):
    text = EXAMPLE.read_text().replace('# key_file = "link.key"', 'key_file = "keys/l.key"')
    path = tmp_path / "c.toml"
    path.write_text(text)
    assert load(path).link.key_file == str(tmp_path / "keys" / "l.key")


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("control_rate_hz", 0.0, r"\[link\] control_rate_hz = 0.0 must be > 0"),
        ("command_timeout_s", -1.0, r"\[link\] command_timeout_s = -1 s must exceed one"),
        # 0 (or below one command period) made every gap between two COMMANDs a timeout
        ("command_timeout_s", 0.0, r"command_timeout_s = 0 s must exceed one command period"),
        ("command_timeout_s", 0.01, r"= 0.01 s must exceed one command period, 1 / \[link\]"),
        ("feedback_rate_hz", 400.0, r"feedback_rate_hz = 400.0 must not exceed"),
        ("command_rate_hz", 2000.0, r"command_rate_hz = 2000.0 must not exceed the haptic rate"),
        ("hello_period_s", "1", r"\[link\] hello_period_s must be a number"),
        ("master_peer", "localhost", r"\[link\] master_peer must be HOST:PORT"),
        ("onboard_listen", "h:70000", r"port 70000 is outside 0 .. 65535"),
        ("key_file", "", r"key_file must be a non-empty path"),
        ("colour", 1, r"\[link\] has unknown key\(s\) \['colour'\]"),
    ],
)
def test_link_invalid_values_are_named(key, value, message):
    data = _example()
    data["link"][key] = value
    with pytest.raises(ConfigError, match=message):
        parse(data)


def test_plant_rate_is_checked_only_where_a_plant_runs():
    """A file for an autopilot or the master may leave plant_rate_hz off the control rate's
    multiples; check_link refuses it for a simulated plant (teleop onboard --plant sim)."""
    data = _example()
    data["link"]["plant_rate_hz"] = 1100.0
    link = parse(data).link
    check_link(link, 1000.0, simulated_plant=False)
    with pytest.raises(ConfigError, match=r"plant_rate_hz = 1100.0 must be an integer multiple"):
        check_link(link, 1000.0)


def test_mavlink_rate_is_checked_only_where_mavlink_runs():
    """A slow control loop needs no mavlink_rate_hz of its own unless MAVLink is sent
    (teleop onboard --mavlink); there it must be >= 50 and at most the control rate."""
    data = _example()
    data["link"].update(control_rate_hz=40.0, feedback_rate_hz=40.0, plant_rate_hz=400.0)
    link = parse(data).link  # the default 100 Hz MAVLink rate is not in use here
    check_link(link, 1000.0)
    with pytest.raises(ConfigError, match=r"mavlink_rate_hz = 100.0 must not exceed .*40.0"):
        check_link(link, 1000.0, mavlink=True)
    slow = dataclasses.replace(link, mavlink_rate_hz=20.0)
    with pytest.raises(ConfigError, match=r"mavlink_rate_hz = 20.0 must be >= 50"):
        check_link(slow, 1000.0, mavlink=True)


def test_haptic_rate_and_document_that_are_not_numbers_or_tables_are_named():
    """A NaN haptic rate passed every comparison with it; a str document was read as the
    keys 'a', 'b', 'c' and None gave an AttributeError (a review's probes)."""
    link = parse(_example()).link
    for rate in (math.nan, 0.0, -1000.0):
        with pytest.raises(ConfigError, match="the haptic rate .* Hz must be finite and > 0"):
            check_link(link, rate)
    for data in ("abc", None, [1, 2]):
        with pytest.raises(ConfigError, match="a configuration is a table of tables, got"):
            parse(data)  # type: ignore[arg-type]


def test_feedback_must_come_more_often_than_the_master_rehandshakes():
    """A FEEDBACK interval of rehandshake_after_s or more (e.g. --feedback-rate-hz 1e-300,
    which ran without ever sending one) makes the master re-handshake between any two."""
    link = parse(_example()).link
    for rate, ok in ((1.0, False), (1e-300, False), (1.5, True)):
        candidate = dataclasses.replace(link, feedback_rate_hz=rate, rehandshake_after_s=1.0)
        if ok:
            check_link(candidate, 1000.0)
        else:
            with pytest.raises(ConfigError, match=r"the master would re-handshake between"):
                check_link(candidate, 1000.0)


def test_link_defaults_are_checked_with_or_without_the_table():
    """[master] rate_hz = 50 against the default command rate (100 Hz): refused whether the
    [link] table is absent or empty (it used to pass without the table)."""
    for link_table in (None, {}):
        data = _example()
        data["master"]["rate_hz"] = 50.0
        if link_table is None:
            del data["link"]
        else:
            data["link"] = link_table
        with pytest.raises(
            ConfigError, match=r"command_rate_hz = 100.0 must not exceed the haptic"
        ):
            parse(data)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d.__setitem__("obstacles", d.pop("obstacle")),
            r"unknown table\(s\) or key\(s\) \['obstacles'\]",
        ),
        (lambda d: d["uav"].__setitem__("radius", 9), r"\[uav\] has unknown key\(s\) \['radius'\]"),
        (
            lambda d: d["pspm"].__setitem__("E_bar", 0.2),
            r"\[pspm\] has unknown key\(s\) \['E_bar'\]",
        ),
        (
            lambda d: d["obstacle"][0].__setitem__("radius", 1),
            r"\[\[obstacle\]\] entry 0 has unknown key",
        ),
        (
            lambda d: d["uav"].__setitem__("m", 10**400),
            r"\[uav\] m must be finite, got 10000000000000000000\.\.\. \(401 digits\)",
        ),
        (
            lambda d: d["master"].__setitem__("B", [1, 10**400, 1]),
            r"\[master\] B\[1\] must be finite",
        ),
        (
            lambda d: d["link"].__setitem__("master_peer", "127.0.0.1:0"),
            r"\[link\] master_peer: port 0 is outside 1 \.\. 65535 \(port 0 is not a destination\)",
        ),
        (
            lambda d: d["link"].__setitem__("key_file", "~nosuchuser42/k"),
            r"\[link\] key_file = '~nosuchuser42/k'",
        ),
    ],
)
def test_unknown_keys_and_unrepresentable_values_are_named(edit, message):
    data = _example()
    edit(data)
    with pytest.raises(ConfigError, match=message):
        parse(data, source="/tmp/c.toml")


def test_a_file_that_is_not_utf8_is_named(tmp_path):
    path = tmp_path / "c.toml"
    path.write_bytes(EXAMPLE.read_bytes().replace(b"# kg", b"# \xff kg", 1))
    with pytest.raises(ConfigError, match=r"is not UTF-8 text \(byte \d+\)"):
        load(path)


def test_parse_address():
    """One parser for [link], the link processes' and the relay's HOST:PORT options."""
    assert parse_address("127.0.0.1:0") == ("127.0.0.1", 0)
    assert parse_address(" localhost:47600\n") == ("localhost", 47600)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for text in ("127.0.0.1:47600", "[::1]:9000", "vehicle.local:1"):
        assert format_address(parse_address(text)) == text
    for bad, why in [
        ("127.0.0.1", "must be HOST:PORT"),
        (":80", "must be HOST:PORT"),
        ("[]:80", "must be HOST:PORT"),
        ("h:x", "port 'x' is not an integer"),
        ("h:+80", "not an integer"),
        ("h:\u0668", "not an integer"),  # a non-ASCII digit
        ("h:65536", r"port 65536 is outside 0 \.\. 65535"),
        ("::1:80", "IPv6 address in brackets"),
        (80, "must be a string"),
    ]:
        with pytest.raises(ValueError, match=why):
            parse_address(bad)
    assert parse_address("h:1", allow_port_zero=False) == ("h", 1)
    with pytest.raises(ValueError, match=r"--onboard: port 0 is outside 1 \.\. 65535"):
        parse_address("h:0", "--onboard", allow_port_zero=False)


def test_protocol_doc_session_timers_are_the_link_defaults():
    """docs/protocol.md's table of session timers gives LinkConfig's defaults and options."""
    doc = (ROOT / "docs" / "protocol.md").read_text()
    section = doc.split("## Session timers of the link processes")[1].split("\n## ")[0]
    row = r"^\|[^|]+\|[^|]+\| ([0-9.]+) s \| `(--[a-z-]+)` \| `(\w+)` \|"
    rows = re.findall(row, section, re.M)
    timers = ("hello_period_s", "rehandshake_after_s", "command_timeout_s", "command_ramp_s")
    assert sorted(key for *_, key in rows) == sorted(timers)
    defaults = LinkConfig()
    for default, option, key in rows:
        assert float(default) == getattr(defaults, key), key
        assert option == "--" + key.replace("_", "-")


def test_values_beyond_the_float_range_of_the_flight_build_are_refused(tmp_path):
    """|x| > FLT_MAX is finite in double but infinite in the float firmware, which refused
    it with "finite" in its message (e.g. E_max = 1e39): the file is refused, naming it."""
    text = EXAMPLE.read_text()
    for old, new, key in (
        ("E_max = 0.2 ", "E_max = 1e39 ", "[pspm] E_max = 1e+39"),
        ("command_ramp_s = 1.0 ", "command_ramp_s = -3.5e38 ", "command_ramp_s = -3.5e+38"),
    ):
        path = tmp_path / "f.toml"
        path.write_text(text.replace(old, new, 1))
        with pytest.raises(ConfigError, match=re.escape(key) + " is beyond the float"):
            load(path)
    path.write_text(text.replace("E_max = 0.2 ", "E_max = 3.4e38 ", 1))  # FLT_MAX itself: ok
    assert load(path).E_max == 3.4e38
