"""Scenarios of the software-in-the-loop closed loop, their runs and metrics.

Two kinds of run, both one call of the C core (:mod:`quadstep.sim.core`):

* **teleoperation** (:func:`run_teleop`, :class:`TeleopScenario`): the paper's Sec. 4 loop --
  human -> master device -> master runtime ((19) + PSPM) -> network -> onboard runtime
  ((11)-(14), (8)-(10), (18)) -> UAV (1)-(2) -> motion capture -> onboard, and y(k) back
  over the network.  :func:`fig1_scenario` reproduces Fig. 1, :func:`adversarial_scenario`
  is an operator who tries to extract energy from the master (Theorem 2.1).
* **tracking** (:func:`run_track`, :class:`TrackScenario`): the generated controller on a
  smooth reference (Theorem 1), with the measured convergence rate of ``(e, e_dot, v_e)``
  compared with the rate the Lyapunov function V2 guarantees and with the slowest
  eigenvalue of the linear error system (4)+(7).

Every run function takes a configuration (:class:`quadstep.config.Config`), a scenario (a
frozen dataclass: use :func:`dataclasses.replace` to vary delay, loss, wind, ...) and a seed,
and returns an object whose ``metrics`` is a JSON-serialisable dict, so a sweep can call it
in a loop.  Randomness (network, gusts, mocap noise) comes from one
:class:`numpy.random.SeedSequence` per run: the same seed gives the same run.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from quadstep.codegen import firmware_bindings as fb

from quadstep.argtypes import is_integer, is_real
from quadstep.config import Config, Obstacle

from . import network
from .core import SIM_HEADER, CoreRun, SimCore, load_core

__all__ = [
    "DeviceModel",
    "HumanModel",
    "HumanSegment",
    "MocapModel",
    "NetworkModel",
    "PlantModel",
    "GainError",
    "ScenarioError",
    "TeleopRun",
    "TeleopScenario",
    "TrackRun",
    "TrackScenario",
    "adversarial_scenario",
    "fig1_scenario",
    "run_teleop",
    "run_track",
    "teleop_metrics",
    "track_metrics",
]

Vec3 = tuple[float, float, float]


MAX_GUSTS = int(fb.header_constants(SIM_HEADER)["QS_SIM_MAX_GUSTS"])
"""Gust sinusoids the core takes (``QS_SIM_MAX_GUSTS`` of sim/csrc/qs_sim.h)."""


class ScenarioError(ValueError):
    """A scenario the simulation refuses (a rate that is not a divisor of the tick rate, a
    mocap latency its buffer cannot hold, malformed operator segments, ...): the message
    names the field and the bound it breaks.  ``quadstep sim`` reports it with exit status 2.
    """


class GainError(ScenarioError):
    """Gains a run refuses because a derived condition fails (check-gains names which)."""


HUMAN_MODES = {"impedance": 0, "damper": 1, "free": 2}
TRAJECTORIES = {"circle": 0, "figure8": 1}


def _require_range(
    owner: str, name: str, value: Any, ok: Callable[[float], bool], bound: str
) -> None:
    """Refuse ``owner.name`` (every entry of a vector) unless finite and ``ok``: a
    ScenarioError naming the field and ``bound``."""
    for v in np.atleast_1d(np.asarray(value, dtype=float)):
        if not (math.isfinite(float(v)) and ok(float(v))):
            tail = f" and {bound}" if bound else ""
            raise ScenarioError(f"{owner}.{name} = {value!r} must be finite{tail}")


def _require_vec3(
    owner: str, name: str, value: Any, ok: Callable[[float], bool], bound: str
) -> None:
    """``owner.name`` is one number (for every axis) or 3, each finite and ``ok``."""
    if np.shape(value) not in ((), (3,)):
        raise ScenarioError(
            f"{owner}.{name} = {value!r} must be 3 numbers (or one for every axis), "
            f"got shape {np.shape(value)}"
        )
    _require_range(owner, name, value, ok, bound)


def _require_real(value: Any, what: str) -> None:
    """A scalar field is a real number (not a string, None or a bool)."""
    if not is_real(value):
        raise ScenarioError(f"{what} = {value!r} must be a real number")


def _vec3(value: float | Any) -> Vec3:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (3,))
    return (float(arr[0]), float(arr[1]), float(arr[2]))


# --------------------------------------------------------------------------------------
# models
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlantModel:
    """UAV (1)-(2) beyond the configuration's ``m``, ``g``: rate loop and disturbance.

    Attributes
    ----------
    rate_tau : float
        Time constant [s] of a first-order lag between the commanded and the actual body
        rate (the inner rate loop of a real "mixed" UAV); 0 is (2) exactly.
    wind : 3-vector
        Constant part of delta in (1) [N].
    gust_sigma : 3-vector
        RMS [N] per axis of the gusts: a sum of ``n_gusts`` sinusoids with log-uniform
        frequencies in ``gust_band_hz``, random phases, equal power.
    n_gusts : int
        Number of sinusoids (at most 16).
    gust_band_hz : (float, float)
        Frequency band [Hz].
    """

    rate_tau: float = 0.03
    wind: Vec3 = (0.0, 0.0, 0.0)
    gust_sigma: Vec3 = (0.0, 0.0, 0.0)
    n_gusts: int = 8
    gust_band_hz: tuple[float, float] = (0.1, 2.0)

    def __post_init__(self) -> None:
        _require_real(self.rate_tau, "PlantModel.rate_tau")
        _require_range("PlantModel", "rate_tau", self.rate_tau, lambda v: v >= 0.0, ">= 0")
        _require_vec3("PlantModel", "wind", self.wind, lambda v: True, "")
        _require_vec3("PlantModel", "gust_sigma", self.gust_sigma, lambda v: v >= 0.0, ">= 0")
        n = self.n_gusts
        if not (is_integer(n) and 0 <= n <= MAX_GUSTS):
            raise ScenarioError(
                f"PlantModel.n_gusts = {n!r} must be an integer in [0, {MAX_GUSTS}] "
                "(QS_SIM_MAX_GUSTS)"
            )
        band = self.gust_band_hz
        if np.shape(band) != (2,) or not all(is_real(f) and math.isfinite(f) for f in band):
            raise ScenarioError(f"PlantModel.gust_band_hz = {band!r} must be 2 finite numbers")
        if not 0.0 < band[0] <= band[1]:
            raise ScenarioError(
                f"PlantModel.gust_band_hz = {band!r} must have 0 < low <= high [Hz]"
            )

    def gusts(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Draw ``(omega (n,), amplitude (n, 3), phase (n, 3))`` of the gust sinusoids."""
        sigma = np.asarray(_vec3(self.gust_sigma))
        if not np.any(sigma > 0.0) or self.n_gusts == 0:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
        lo, hi = self.gust_band_hz
        omega = 2.0 * np.pi * np.exp(rng.uniform(np.log(lo), np.log(hi), self.n_gusts))
        phase = rng.uniform(0.0, 2.0 * np.pi, (self.n_gusts, 3))
        amp = np.tile(sigma * np.sqrt(2.0 / self.n_gusts), (self.n_gusts, 1))
        return omega, amp, phase


@dataclass(frozen=True)
class MocapModel:
    """Motion capture (VICON-like) feeding the onboard runtime.

    Attributes
    ----------
    rate_hz : float
        Sample rate; the tick rate must be an integer multiple of it (else ValueError).
    latency_s : float
        Latency [s] (rounded to ticks).
    sigma_x, sigma_v : float
        Gaussian noise [m], [m/s] per axis on x and xdot.
    sigma_att : float
        Gaussian noise [rad] per axis of a small body-frame rotation applied to R.
    """

    rate_hz: float = 200.0
    latency_s: float = 0.01
    sigma_x: float = 5e-4
    sigma_v: float = 5e-3
    sigma_att: float = math.radians(0.2)

    def __post_init__(self) -> None:
        for name in ("sigma_x", "sigma_v", "sigma_att"):
            _require_range("MocapModel", name, getattr(self, name), lambda v: v >= 0.0, ">= 0")


@dataclass(frozen=True)
class DeviceModel:
    """A 3-DOF PHANToM-Omni-like master: ``M q_ddot + D q_dot = tau + f_h`` per axis.

    Attributes
    ----------
    M : 3-vector
        Apparent mass [kg].
    D : 3-vector or None
        Physical damping [N s/m]; ``None`` takes ``[master] D_device`` of the config.
    q_lim : 3-vector
        Workspace half-widths [m]; beyond them a passive spring-damper wall acts.
    wall_k, wall_b : float
        Wall stiffness [N/m] and damping [N s/m].
    tau_max : 3-vector
        Force saturation of the motors [N] (the Omni's peak force is about 3.3 N).
    """

    M: Vec3 = (0.08, 0.08, 0.08)
    D: Vec3 | None = None
    q_lim: Vec3 = (0.08, 0.06, 0.035)
    wall_k: float = 2000.0
    wall_b: float = 5.0
    tau_max: Vec3 = (3.3, 3.3, 3.3)

    def __post_init__(self) -> None:
        for name in ("M", "q_lim", "tau_max"):
            _require_vec3("DeviceModel", name, getattr(self, name), lambda v: v > 0.0, "> 0")
        if self.D is not None:
            _require_vec3("DeviceModel", "D", self.D, lambda v: v >= 0.0, ">= 0")
        for name in ("wall_k", "wall_b"):  # a negative wall would push outwards
            _require_range("DeviceModel", name, getattr(self, name), lambda v: v >= 0.0, ">= 0")


@dataclass(frozen=True)
class HumanSegment:
    """From time ``t`` [s] on, the operator behaves as ``mode`` with intended position ``q``.

    ``mode``: ``"impedance"`` (``f_h = K_h (q - q_dev) - B_h q_dot``: a hand holding the
    stylus towards ``q``), ``"damper"`` (``f_h = -B_adv q_dot``: absorbs energy) or ``"free"``
    (hands off).
    """

    t: float
    mode: str = "impedance"
    q: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _require_real(self.t, "HumanSegment.t")
        _require_range("HumanSegment", "t", self.t, lambda v: v >= 0.0, ">= 0 [s]")
        _require_vec3("HumanSegment", "q", self.q, lambda v: True, "")


@dataclass(frozen=True)
class HumanModel:
    """Operator: impedance gains and a piecewise-constant schedule.

    Attributes
    ----------
    K_h, B_h : 3-vector
        Arm stiffness [N/m] and damping [N s/m] of the impedance mode.
    B_adv : 3-vector
        Damping [N s/m] of the damper mode.
    move_time : float
        [s] the intended position moves to a segment's ``q`` along a minimum-jerk profile
        of this duration (a hand does not step); 0 steps.
    segments : tuple of HumanSegment
        Sorted by ``t``; the first starts at 0.
    """

    K_h: Vec3 = (200.0, 200.0, 200.0)
    B_h: Vec3 = (2.0, 2.0, 2.0)
    B_adv: Vec3 = (20.0, 20.0, 20.0)
    move_time: float = 0.4
    segments: tuple[HumanSegment, ...] = (HumanSegment(0.0),)

    def __post_init__(self) -> None:
        for name in ("K_h", "B_h", "B_adv"):  # a negative gain would feed energy in
            _require_vec3("HumanModel", name, getattr(self, name), lambda v: v >= 0.0, ">= 0")
        _require_real(self.move_time, "HumanModel.move_time")
        _require_range("HumanModel", "move_time", self.move_time, lambda v: v >= 0.0, ">= 0")


@dataclass(frozen=True)
class NetworkModel:
    """Both directions of the Internet link (:class:`quadstep.sim.network.LinkModel`).

    Attributes
    ----------
    uplink : LinkModel
        Master -> onboard (q(t) packets).
    downlink : LinkModel
        Onboard -> master (y(k) packets, one per onboard step).
    cmd_rate_hz : float
        Rate of the q(t) packets; the tick rate must be an integer multiple of it (else
        ValueError).
    """

    uplink: network.LinkModel = field(default_factory=network.LinkModel)
    downlink: network.LinkModel = field(default_factory=network.LinkModel)
    cmd_rate_hz: float = 100.0

    def __post_init__(self) -> None:
        _require_real(self.cmd_rate_hz, "NetworkModel.cmd_rate_hz")
        _require_range("NetworkModel", "cmd_rate_hz", self.cmd_rate_hz, lambda v: v > 0.0, "> 0")

    @classmethod
    def internet(
        cls,
        delay: float = 0.04,
        jitter: float = 0.02,
        loss: float = 0.02,
        duplicate: float = 0.01,
        reorder: float = 0.02,
        reorder_delay: float = 0.03,
        cmd_rate_hz: float = 100.0,
    ) -> NetworkModel:
        """The same impairments both ways (delay and jitter in s, probabilities in [0, 1])."""
        link = network.LinkModel(
            delay=delay,
            jitter=jitter,
            loss=loss,
            duplicate=duplicate,
            reorder=reorder,
            reorder_delay=reorder_delay,
        )
        return cls(uplink=link, downlink=link, cmd_rate_hz=cmd_rate_hz)


@dataclass(frozen=True)
class TeleopScenario:
    """A teleoperation run.

    Attributes
    ----------
    duration : float
        [s].
    tick_hz : float or None
        Plant and haptic-loop rate; ``None`` takes ``[master] rate_hz`` (1 kHz).
    control_rate_hz : float
        Onboard rate (a divisor of the tick rate).
    x0 : 3-vector
        Initial UAV position (at rest, level, NED).
    plant, mocap, device, human, network
        The models.
    pspm_off : bool
        The control experiment: the master uses ``ybar = y(k)`` directly.
    obstacles : tuple of Obstacle or None
        ``None`` takes the config's.
    onboard : dict
        Overrides of :class:`quadstep.codegen.firmware_bindings.OnboardConfig` (e.g.
        ``{"command_timeout": 0.3}``).
    log_div : int
        Log every ``log_div`` ticks.
    """

    duration: float = 15.0
    tick_hz: float | None = None
    control_rate_hz: float = 200.0
    x0: Vec3 = (0.0, 0.0, -1.0)
    plant: PlantModel = field(default_factory=PlantModel)
    mocap: MocapModel = field(default_factory=MocapModel)
    device: DeviceModel = field(default_factory=DeviceModel)
    human: HumanModel = field(default_factory=HumanModel)
    network: NetworkModel = field(default_factory=NetworkModel)
    pspm_off: bool = False
    obstacles: tuple[Obstacle, ...] | None = None
    onboard: dict[str, Any] = field(default_factory=dict)
    log_div: int = 1

    def __post_init__(self) -> None:
        if self.tick_hz is not None:  # None: [master] rate_hz; 0 is not "unset"
            _require_real(self.tick_hz, "TeleopScenario.tick_hz")
            _require_range("TeleopScenario", "tick_hz", self.tick_hz, lambda v: v > 0.0, "> 0")
        _require_vec3("TeleopScenario", "x0", self.x0, lambda v: True, "")

    def replace(self, **changes: Any) -> TeleopScenario:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------------------
# shared setup
# --------------------------------------------------------------------------------------


def _divisor(tick_hz: float, rate_hz: float, what: str, tick: str = "the tick rate") -> int:
    """Ticks per period of ``rate_hz`` (``what``); ``tick`` names where the tick rate comes
    from, for the message."""
    if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= tick_hz):
        raise ScenarioError(
            f"{what} = {rate_hz:g} Hz must be finite, > 0 and <= {tick} = {tick_hz:g} Hz"
        )
    div = max(1, int(round(tick_hz / rate_hz)))
    if abs(tick_hz / div - rate_hz) > 1e-6 * rate_hz:
        raise ScenarioError(
            f"{tick} = {tick_hz:g} Hz is not an integer multiple of the {what} {rate_hz:g} Hz "
            "(the simulation steps every model on one tick grid)"
        )
    return div


#: The most a run may log [bytes] (its log is one array in memory): a longer run is refused,
#: naming the duration and rate, instead of failing in the allocation.
MAX_LOG_BYTES = 2 * 1024**3
#: The C core counts ticks in int32.
MAX_TICKS = 2**31 - 1


def _n_ticks(duration: float, tick_hz: float, control_div: int) -> int:
    """Ticks of a run of ``duration`` s; refused unless finite and at least one control
    step (no step: no metric to compute), and at most :data:`MAX_TICKS`."""
    ticks = duration * tick_hz if math.isfinite(duration) else -1.0
    if not ticks <= MAX_TICKS:
        raise ScenarioError(
            f"duration = {duration:g} s at {tick_hz:g} Hz is {ticks:.3g} ticks, more than the "
            f"simulation counts ({MAX_TICKS})"
        )
    n_ticks = int(round(ticks))
    if n_ticks < control_div:
        raise ScenarioError(
            f"duration = {duration!r} s must be finite and at least one control step "
            f"({control_div / tick_hz:g} s)"
        )
    return n_ticks


def _require_log_fits(columns: int, n_ticks: int, log_div: int, duration: float, hz: float) -> None:
    """Refuse a run whose log would exceed :data:`MAX_LOG_BYTES` (named, before allocating)."""
    size = (n_ticks // log_div + 1) * columns * 8
    if size > MAX_LOG_BYTES:
        raise ScenarioError(
            f"duration = {duration:g} s at {hz:g} Hz (a log row every {log_div} ticks) needs a "
            f"{size / 1024**3:.3g} GiB log, more than {MAX_LOG_BYTES / 1024**3:g} GiB: shorten "
            "the run"
        )


def _log_div(value: Any) -> int:
    """A scenario's ``log_div``, refused unless an integer >= 1 (the metrics index rows by it)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ScenarioError(f"log_div = {value!r} must be an integer >= 1 (ticks per log row)")
    return int(value)


def gust_rng(seed: int) -> np.random.Generator:
    """The generator the gusts of a run with ``seed`` are drawn from (:meth:`PlantModel.gusts`).

    The simulation and ``quadstep teleop onboard --plant sim --seed`` both use it, so the
    same seed gives the same gusts in both.
    """
    return _seeds(seed)[2]


def _seeds(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator, int]:
    if not is_integer(seed) or seed < 0:
        raise ScenarioError(f"seed = {seed!r} must be an integer >= 0")
    up, down, gust, mocap = np.random.SeedSequence(seed).spawn(4)
    return (
        np.random.default_rng(up),
        np.random.default_rng(down),
        np.random.default_rng(gust),
        int(mocap.generate_state(1, np.uint64)[0]),
    )


def _fill_plant(
    core: SimCore, cfg: Any, config: Config, plant: PlantModel, rng: np.random.Generator
) -> None:
    omega, amp, phase = plant.gusts(rng)
    params = core.plant_params(
        config.m, config.g, plant.rate_tau, _vec3(plant.wind), omega, amp, phase
    )
    cfg.plant = params[0]


def _fill_timing_mocap(
    cfg: Any,
    dt: float,
    n_ticks: int,
    control_div: int,
    mocap: MocapModel,
    tick_hz: float,
    seed: int,
    ring: int,
) -> None:
    cfg.dt, cfg.n_ticks, cfg.control_div = dt, n_ticks, control_div
    cfg.mocap_div = _divisor(tick_hz, mocap.rate_hz, "mocap rate")
    # samples in flight: latency ticks // mocap_div + 2 <= ring (qs_sim.c check_config)
    longest = ((ring - 1) * cfg.mocap_div - 1) / tick_hz
    ticks = round(mocap.latency_s * tick_hz) if math.isfinite(mocap.latency_s) else -1
    if not (mocap.latency_s >= 0.0 and 0 <= ticks and ticks // cfg.mocap_div + 2 <= ring):
        raise ScenarioError(
            f"mocap latency = {mocap.latency_s} s must be in [0, {longest:g}] s (the latency "
            f"buffer holds {ring} samples of {1.0 / mocap.rate_hz:g} s)"
        )
    cfg.mocap_latency = int(round(mocap.latency_s * tick_hz))
    cfg.mocap_sigma_x, cfg.mocap_sigma_v = mocap.sigma_x, mocap.sigma_v
    cfg.mocap_sigma_att = mocap.sigma_att
    cfg.seed = seed


def _initial_state(cfg: Any, x0: Vec3, v0: Vec3 = (0.0, 0.0, 0.0)) -> None:
    R0 = np.eye(3).ravel(order="F")
    for i in range(3):
        cfg.x0[i], cfg.v0[i] = x0[i], v0[i]
    for i in range(9):
        cfg.R0[i] = R0[i]


#: Arrival ticks beyond this are "never" (a delay of ~1e17 s at 1 kHz wrapped int64 and was
#: delivered one tick after the send); every run ends long before it.
_NEVER_TICK = np.int64(2**62)


def _arrivals(sched: network.Schedule, send_div: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Arrival ticks: the first tick at or after the arrival, at least one after the send.

    "At" allows for the rounding of ``arrival / dt``, which grows with the time: 1e-9 ticks
    plus 4 ulps of the quotient (an absolute 1e-9 alone made a 40 ms delay at 1 kHz arrive
    one tick late after 2.3 h).  Arrivals beyond ``_NEVER_TICK`` ticks never arrive."""
    pkt = sched.packet
    at = sched.arrival / dt
    tick_f = np.ceil(at - (1e-9 + 4.0 * np.finfo(float).eps * np.abs(at)))
    tick = np.where(tick_f < _NEVER_TICK, tick_f, _NEVER_TICK).astype(np.int64)
    tick = np.maximum(tick, pkt * send_div + 1)
    order = np.argsort(tick, kind="stable")
    return pkt[order], tick[order]


# --------------------------------------------------------------------------------------
# teleoperation
# --------------------------------------------------------------------------------------


@dataclass
class TeleopRun:
    """A teleoperation run: log, counters and metrics.

    Attributes
    ----------
    scenario : TeleopScenario
    config : quadstep.config.Config
    seed : int
    log : dict of str to numpy.ndarray
        Channels of the C core (see :attr:`quadstep.sim.core.SimCore.channels`), plus
        ``grad_phi`` = ``eta y - xdot_meas`` (the gradient the onboard used in (18)).
    result : dict
        ``qs_sim_result_t`` counters.
    core_run : CoreRun
        Raw output (per-arrival statuses, packets as sent).
    schedules : dict of str to Schedule
        ``"uplink"``, ``"downlink"``.
    onboard_config, master_config
        The firmware configurations used.
    dt : float
        Tick [s].
    control_div : int
    firmware : FirmwareLibrary
        The runtime wrapper of the core (flag names).
    wall_s : float
        Wall time of the run (schedules, setup, C core, metrics; not compilation).
    metrics : dict
        :func:`teleop_metrics`.
    """

    scenario: TeleopScenario
    config: Config
    seed: int
    log: dict[str, np.ndarray]
    result: dict[str, Any]
    core_run: CoreRun
    schedules: dict[str, network.Schedule]
    onboard_config: fb.OnboardConfig
    master_config: fb.MasterConfig
    dt: float
    control_div: int
    firmware: fb.FirmwareLibrary | None = None
    wall_s: float = 0.0
    metrics: dict[str, Any] = field(default_factory=dict)


def run_teleop(
    config: Config,
    scenario: TeleopScenario,
    seed: int = 0,
    *,
    precision: str = "float",
    core: SimCore | None = None,
) -> TeleopRun:
    """Simulate the teleoperation loop of Sec. 4 (one C call) and compute its metrics.

    Parameters
    ----------
    config : quadstep.config.Config
        Gains, teleoperation parameters, master gains (19), PSPM reservoir, obstacles.
    scenario : TeleopScenario
        Models and schedule.
    seed : int
        Seeds the network schedules (uplink, downlink), gusts and mocap noise.
    precision : {"float", "double"}
        Firmware build (``"float"`` flies).
    core : SimCore, optional
        A loaded core (default :func:`quadstep.sim.core.load_core` of ``precision``).

    Returns
    -------
    TeleopRun
        With ``metrics`` (see :func:`teleop_metrics`).
    """
    core = core or load_core(precision)
    t_start = time.perf_counter()
    sc = scenario
    tick_hz = float(config.rate_hz if sc.tick_hz is None else sc.tick_hz)
    tick = "[master] rate_hz (the tick rate)" if sc.tick_hz is None else "the tick rate"
    dt = 1.0 / tick_hz
    control_div = _divisor(tick_hz, sc.control_rate_hz, "control rate", tick)
    cmd_div = _divisor(tick_hz, sc.network.cmd_rate_hz, "command rate", tick)
    n_ticks = _n_ticks(sc.duration, tick_hz, control_div)
    rng_up, rng_down, rng_gust, mocap_seed = _seeds(seed)

    obstacles = tuple(config.obstacles if sc.obstacles is None else sc.obstacles)
    ob_cfg = fb.OnboardConfig.from_config(config, obstacles=obstacles, **sc.onboard)
    m_cfg = fb.MasterConfig.from_config(config)
    for side, runtime_cfg in (("onboard", ob_cfg), ("master", m_cfg)):
        # the runtime's own words for a range it refuses (its init in C gives only a code)
        problem = core.firmware.config_problem(runtime_cfg)
        if problem:
            raise ScenarioError(f"the {side} runtime refuses the configuration: {problem}")

    cfg = core.new_config()
    _fill_timing_mocap(
        cfg, dt, n_ticks, control_div, sc.mocap, tick_hz, mocap_seed, core.lib.QS_SIM_MOCAP_RING
    )
    cfg.cmd_div, cfg.log_div = cmd_div, _log_div(sc.log_div)
    _require_log_fits(core.ncols, n_ticks, cfg.log_div, sc.duration, tick_hz)
    cfg.mode = int(core.lib.QS_SIM_MODE_TELEOP)
    cfg.pspm_off = int(bool(sc.pspm_off))
    _fill_plant(core, cfg, config, sc.plant, rng_gust)
    _initial_state(cfg, _vec3(sc.x0))
    cfg.onboard = core.firmware.onboard_config_struct(ob_cfg)[0]
    cfg.n_obstacles = len(obstacles)  # the clearances count inactive ones too
    cfg.master = core.firmware.master_config_struct(m_cfg)[0]
    dev = sc.device
    D = config.D_device if dev.D is None else dev.D
    for i in range(3):
        cfg.device.M[i] = _vec3(dev.M)[i]
        cfg.device.D[i] = _vec3(D)[i]
        cfg.device.q_lim[i] = _vec3(dev.q_lim)[i]
        cfg.tau_max[i] = _vec3(dev.tau_max)[i]
        cfg.K_h[i] = _vec3(sc.human.K_h)[i]
        cfg.B_h[i] = _vec3(sc.human.B_h)[i]
        cfg.B_adv[i] = _vec3(sc.human.B_adv)[i]
    cfg.device.wall_k, cfg.device.wall_b = dev.wall_k, dev.wall_b
    cfg.move_time = float(sc.human.move_time)

    segs = sorted(sc.human.segments, key=lambda s: s.t)
    seg_ticks = np.array([int(round(s.t * tick_hz)) for s in segs], dtype=np.int64)
    if len(segs) == 0 or seg_ticks[0] != 0 or np.any(np.diff(seg_ticks) <= 0):
        raise ScenarioError("human segments must start at t = 0 with increasing times")
    try:
        seg_modes = np.array([HUMAN_MODES[s.mode] for s in segs], dtype=np.int32)
    except KeyError as exc:
        raise ScenarioError(f"human mode {exc} is not one of {sorted(HUMAN_MODES)}") from None
    seg_q = np.array([_vec3(s.q) for s in segs])

    n_cmd = -(-n_ticks // cmd_div)
    n_fb = -(-n_ticks // control_div)
    up = network.schedule(np.arange(n_cmd) * cmd_div * dt, sc.network.uplink, rng_up)
    down = network.schedule(np.arange(n_fb) * control_div * dt, sc.network.downlink, rng_down)
    cmd_arr = _arrivals(up, cmd_div, dt)
    fb_arr = _arrivals(down, control_div, dt)
    keep = cmd_arr[1] < n_ticks
    cmd_arr = (cmd_arr[0][keep], cmd_arr[1][keep])
    keep = fb_arr[1] < n_ticks
    fb_arr = (fb_arr[0][keep], fb_arr[1][keep])

    cr = core.run(
        cfg,
        n_cmd=n_cmd,
        n_fb=n_fb,
        cmd_arrivals=cmd_arr,
        fb_arrivals=fb_arr,
        segments=(seg_ticks, seg_modes, seg_q),
        log_rows=-(-n_ticks // cfg.log_div),
    )
    # grad(phi) as the onboard used it: y = (xdot_meas + grad phi)/eta (18)
    cr.log["grad_phi"] = config.eta * cr.log["y"] - cr.log["xdot_meas"]
    run = TeleopRun(
        sc,
        config,
        seed,
        cr.log,
        cr.result,
        cr,
        {"uplink": up, "downlink": down},
        ob_cfg,
        m_cfg,
        dt,
        control_div,
        core.firmware,
    )
    run.metrics = teleop_metrics(run)
    run.wall_s = time.perf_counter() - t_start
    run.metrics["wall_s"] = run.wall_s
    run.metrics["core_wall_s"] = cr.wall_s
    run.metrics["realtime_factor"] = sc.duration / run.wall_s
    run.metrics["core_realtime_factor"] = sc.duration / max(cr.wall_s, 1e-12)
    return run


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over ``n`` rows (shorter windows at the edges), O(rows)."""
    n = min(n, len(x))
    if n <= 1:
        return x
    rows = len(x)
    c = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(x, axis=0)])
    lo = np.clip(np.arange(rows) - n // 2, 0, rows)
    hi = np.clip(np.arange(rows) - n // 2 + n, 0, rows)
    width = (hi - lo).reshape(-1, *([1] * (x.ndim - 1)))
    return (c[hi] - c[lo]) / width


def _perception(log: dict[str, np.ndarray], K1: np.ndarray, rows_per_s: float) -> dict[str, Any]:
    """Theorem 2.2: with q_dot, q_ddot ~ 0 the human force approaches K1 y (K1 xdot/eta in
    free flight, K1 grad(phi)/eta against an obstacle).  Compared on 0.5 s moving averages
    (y carries the gust and mocap noise of xdot) where the stylus is still."""
    n = max(1, int(round(0.5 * rows_per_s)))
    f = _moving_average(log["f_h"], n)
    ref = K1 * _moving_average(log["y_recv"], n)
    still = np.all(np.abs(_moving_average(log["qdot"], n)) < 2e-3, axis=1)
    still &= log["human_mode"] == 0
    if not np.any(still):
        return {"perception_samples": 0, "perception_rms_N": None, "perception_rel": None}
    rms = float(np.sqrt(np.mean(np.sum((f[still] - ref[still]) ** 2, axis=1))))
    scale = float(np.sqrt(np.mean(np.sum(ref[still] ** 2, axis=1))))
    return {
        "perception_samples": int(np.count_nonzero(still)),
        "perception_rms_N": rms,
        "perception_rel": rms / scale if scale > 0 else None,
    }


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def teleop_metrics(run: TeleopRun) -> dict[str, Any]:
    """Metrics of a teleoperation run.

    Parameters
    ----------
    run : TeleopRun
        The run (its log at every ``log_div``-th tick).

    Returns
    -------
    dict
        ``tracking_rms_m`` (RMS of ``|x - p|`` at the onboard steps: UAV vs VP),
        ``tracking_max_m``; ``min_obstacle_clearance_m`` (min over the run of the VP's
        distance to the nearest ``r_in`` surface; ``None`` without obstacles) and
        ``min_uav_clearance_m`` (the UAV's); ``passivity_min_J`` (min over T of
        ``int_0^T f_h' q_dot dt``, integrated in the core at every tick as the exact work
        ``f_h . delta q`` of the held human force), ``passivity_final_J``,
        ``passivity_bound_J`` = ``-(E(0) + E_dev(0))`` (Theorem 2.1's ``-c1^2``: the
        reservoir's initial energy plus the initial kinetic energy of the device, the
        potential of the couplings ``q'K1q/2 + |q - ybar|_K^2/2`` and of the walls),
        ``passivity_holds``; ``lambda_min_N``, ``lambda_max_N``; ``perception_rms_N`` and
        ``perception_rel`` (Theorem 2.2: RMS of ``f_h - K1 y(k)`` on 0.5 s averages where
        the stylus is still, absolute and relative to ``K1 y``); PSPM and network counters;
        the onboard flags seen.
    """
    log, res, sc = run.log, run.result, run.scenario
    on_step = np.arange(len(log["t"])) * sc.log_div % run.control_div == 0
    err = np.linalg.norm(log["x"][on_step] - log["p"][on_step], axis=1)
    E0 = float(run.master_config.E0)
    bound = -(E0 + float(res["E_dev0"]))
    flags_seen = 0
    for f in np.unique(log["ob_flags"].astype(np.int64)):
        flags_seen |= int(f)
    K1 = np.asarray(run.master_config.K1)
    return {
        "duration_s": float(sc.duration),
        "seed": int(run.seed),
        "pspm_off": bool(sc.pspm_off),
        "tracking_rms_m": float(np.sqrt(np.mean(err**2))),
        "tracking_max_m": float(err.max()),
        "min_obstacle_clearance_m": _finite_or_none(res["vp_clear_min"]),
        "min_uav_clearance_m": _finite_or_none(res["uav_clear_min"]),
        "passivity_min_J": float(res["work_min"]),
        "passivity_final_J": float(res["work_final"]),
        "passivity_bound_J": bound,
        "passivity_bound_formula": "-(E0 + E_dev(0)), E_dev = sum_i M_i qdot_i^2/2 + "
        "K1_i q_i^2/2 + K_i (q_i - ybar_i)^2/2 + wall potential, at t = 0",
        "passivity_holds": bool(res["work_min"] >= bound),
        "lambda_min_N": float(res["lam_min"]),
        "lambda_max_N": float(res["lam_max"]),
        "E_min_J": float(np.min(log["E"])),
        "E_final_J": float(res["E_final"]),
        "pspm_feedbacks": int(res["pspm_feedbacks"]),
        "pspm_projections": int(res["pspm_projections"]),
        "pspm_discarded_J": float(res["pspm_discarded"]),
        **_perception(log, K1, 1.0 / (run.dt * sc.log_div)),
        "cmd_sent": int(res["cmd_sent"]),
        "cmd_delivered": int(res["cmd_delivered"]),
        "cmd_accepted": int(res["cmd_accepted"]),
        "cmd_stale": int(res["cmd_stale"]),
        "fb_sent": int(res["fb_sent"]),
        "fb_delivered": int(res["fb_delivered"]),
        "fb_accepted": int(res["fb_accepted"]),
        "fb_stale": int(res["fb_stale"]),
        "onboard_steps": int(res["onboard_steps"]),
        "onboard_faults": int(res["onboard_faults"]),
        "law_invalid_steps": int(res["law_invalid_steps"]),
        "vp_step_limited_steps": int(res["vp_limited_steps"]),
        "link_timeout_steps": int(res["timeout_steps"]),
        "tau_saturated_ticks": int(res["tau_saturated_ticks"]),
        "wall_contact_ticks": int(res["wall_ticks"]),
        "onboard_flags_seen": list(run.firmware.flag_names(flags_seen))
        if run.firmware
        else [hex(flags_seen)],
    }


# --------------------------------------------------------------------------------------
# scenarios
# --------------------------------------------------------------------------------------


def fig1_scenario(**changes: Any) -> TeleopScenario:
    """The scenario of the paper's Fig. 1 (0-15 s) over a realistic Internet link.

    The UAV hovers 1 m up, 0.5 m north of the origin (NED ``x0 = (0.5, 0, -1)``); the
    configured obstacle (``examples/hummingbird.toml``: centre (3, 0, -1), ``r_in`` 0.5 m,
    ``r_out`` 1.5 m) lies 2.5 m further north at the same height.  The operator (impedance
    ``K_h`` 200 N/m, ``B_h`` 2 N s/m, moves of 0.4 s along minimum-jerk profiles):

    * 0-0.5 s: holds the stylus at the centre (hover);
    * 0.5-8 s: pushes it 5 cm north: the VP accelerates through the filter (12) towards
      ``eta q = 0.5 m/s`` and the UAV follows -- velocity perception (2-4 s: ``y ~ xdot/eta``);
      from about 4 s the VP enters ``r_out`` and the potential's gradient stops it and the
      UAV short of ``r_in`` -- obstacle perception (``y ~ grad phi / eta``) until 8 s;
    * 8-15 s: steers east-south-east (5 cm east, 2 cm south): the VP leaves the obstacle's
      influence and cruises, then north-east past the obstacle from 11 s -- velocity
      perception again.

    Link both ways: 40 ms delay + 20 ms jitter, 2 % loss, 1 % duplicates, 2 % reordered by
    30 ms; q(t) packets at 100 Hz, y(k) at the onboard rate (200 Hz).  Wind 0.06 N north,
    0.04 N east with gusts of 0.04, 0.04, 0.02 N RMS (north, east, down); body-rate lag
    30 ms; mocap 200 Hz, 10 ms latency.

    Parameters
    ----------
    **changes
        Fields of :class:`TeleopScenario` to override.

    Returns
    -------
    TeleopScenario
        The scenario.
    """
    human = HumanModel(
        segments=(
            HumanSegment(0.0, "impedance", (0.0, 0.0, 0.0)),
            HumanSegment(0.5, "impedance", (0.05, 0.0, 0.0)),
            HumanSegment(8.0, "impedance", (-0.02, 0.05, 0.0)),
            HumanSegment(11.0, "impedance", (0.035, 0.035, 0.0)),
        )
    )
    sc = TeleopScenario(
        duration=15.0,
        x0=(0.5, 0.0, -1.0),
        plant=PlantModel(rate_tau=0.03, wind=(0.06, 0.04, 0.0), gust_sigma=(0.04, 0.04, 0.02)),
        mocap=MocapModel(),
        human=human,
        network=NetworkModel.internet(),
    )
    return sc.replace(**changes) if changes else sc


_PUSH_S = 0.3  # [s] an adversarial scenario's push


def adversarial_scenario(
    *,
    push_amplitude: float = 0.0,
    push_every: float = 2.0,
    **changes: Any,
) -> TeleopScenario:
    """An operator who tries to extract energy from the master (Theorem 2.1's test).

    The operator is a strong damper on the stylus, ``f_h = -B_adv q_dot`` with ``B_adv =
    10 N s/m`` (the passive termination that absorbs the most of whatever the device
    delivers), from ``t = 0`` to the end.  The energy to extract comes from the UAV's side:
    strong gusts (0.5 N RMS north and east, 0.3-3 Hz) shake the UAV, so ``y(k) = (xdot +
    grad phi)/eta`` (18) moves independently of ``q``, and the link is bad (80 ms delay, 60 ms
    jitter, 5 % loss plus Gilbert-Elliott bursts, 5 % reordered by 50 ms, 2 % duplicates), so
    ``y(k)`` arrives in jumps.  With ``ybar = y(k)`` (PSPM off) the spring ``K`` of (19)
    pumps that energy into the device and the damper takes it out: ``int f_h' q_dot`` falls
    without bound (about -0.3 J in 10 s).  With PSPM the reservoir runs dry, ``ybar`` is
    projected, and the integral stays above ``-(E(0) + E_dev(0))``.  Optional scripted
    pushes (``push_amplitude > 0``): every ``push_every`` s the operator drives the stylus
    for 0.3 s to alternately +-``push_amplitude`` north (impedance 400 N/m) to excite the
    loop; they inject energy and so weaken the attack (measured), hence off by default.
    No obstacle.

    Parameters
    ----------
    push_amplitude : float
        [m], 0 for none.
    push_every : float
        [s] between pushes' starts, above their 0.3 s.
    **changes
        Fields of :class:`TeleopScenario` to override.

    Returns
    -------
    TeleopScenario
        The scenario (10 s).

    Raises
    ------
    ScenarioError
        If ``push_amplitude`` is negative, not finite or beyond the device's workspace
        (``q_lim[0]``), or pushes are asked for with ``push_every`` not above 0.3 s (they
        would overlap, or never end).
    """
    duration = float(changes.get("duration", 10.0))
    if not math.isfinite(duration):  # the pushes are laid out up to it
        raise ScenarioError(f"duration = {duration!r} s must be finite")
    if not (math.isfinite(push_amplitude) and push_amplitude >= 0.0):
        raise ScenarioError(f"push_amplitude = {push_amplitude!r} m must be finite and >= 0")
    wall = _vec3(changes.get("device", DeviceModel()).q_lim)[0]
    if push_amplitude > wall:
        # beyond the wall the intent only presses the stylus into it, with forces (K_h times
        # the distance) that nothing bounds: at 1e9 m the energies reached 6e19 J
        raise ScenarioError(
            f"push_amplitude = {push_amplitude!r} m must be at most the device's workspace "
            f"half-width north, DeviceModel.q_lim[0] = {wall:g} m"
        )
    if push_amplitude > 0.0 and not (math.isfinite(push_every) and push_every > _PUSH_S):
        raise ScenarioError(
            f"push_every = {push_every!r} s must be finite and above the push's {_PUSH_S} s"
        )
    segs = [HumanSegment(0.0, "damper")]
    t, sign = 1.0, 1.0
    while push_amplitude > 0.0 and t < duration:
        segs.append(HumanSegment(t, "impedance", (push_amplitude * sign, 0.0, 0.0)))
        segs.append(HumanSegment(t + _PUSH_S, "damper"))
        t += push_every
        sign = -sign
    link = network.LinkModel(
        delay=0.08,
        jitter=0.06,
        loss=0.05,
        burst_enter=0.02,
        burst_exit=0.3,
        burst_loss=0.8,
        reorder=0.05,
        reorder_delay=0.05,
        duplicate=0.02,
    )
    sc = TeleopScenario(
        duration=duration,
        plant=PlantModel(rate_tau=0.03, gust_sigma=(0.5, 0.5, 0.05), gust_band_hz=(0.3, 3.0)),
        human=HumanModel(
            K_h=(400.0, 400.0, 400.0),
            B_h=(1.0, 1.0, 1.0),
            B_adv=(10.0, 10.0, 10.0),
            move_time=0.2,
            segments=tuple(segs),
        ),
        network=NetworkModel(uplink=link, downlink=link),
        obstacles=(),
    )
    return sc.replace(**changes) if changes else sc


# --------------------------------------------------------------------------------------
# tracking (Theorem 1)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackScenario:
    """Tracking of an analytic reference by the generated controller (Theorem 1).

    Attributes
    ----------
    trajectory : {"circle", "figure8"}
        ``c + r (cos wt, sin wt, 0)`` or ``c + r (sin wt, sin(2wt)/2, 0)``.
    radius : float
        [m].
    period : float
        [s], ``w = 2 pi / period``.
    center : 3-vector
        [m] (NED).
    offset : 3-vector
        Initial position error ``x(0) - x_d(0)`` [m] (the UAV starts at rest, level).
    duration : float
        [s].
    tick_hz, control_rate_hz : float
        Plant tick and controller rate.
    plant : PlantModel
        Default: no lag, no disturbance (Theorem 1's setting).
    mocap : MocapModel
        Default: at the control rate, no latency, no noise.
    log_div : int or None
        ``None``: a log row per controller step.
    """

    trajectory: str = "circle"
    radius: float = 1.0
    period: float = 8.0
    center: Vec3 = (0.0, 0.0, -1.5)
    offset: Vec3 = (0.5, -0.3, 0.2)
    duration: float = 10.0
    tick_hz: float = 1000.0
    control_rate_hz: float = 200.0
    plant: PlantModel = field(default_factory=lambda: PlantModel(rate_tau=0.0))
    mocap: MocapModel = field(
        default_factory=lambda: MocapModel(
            rate_hz=200.0, latency_s=0.0, sigma_x=0.0, sigma_v=0.0, sigma_att=0.0
        )
    )
    log_div: int | None = None

    def __post_init__(self) -> None:
        for name in ("radius", "period", "tick_hz"):
            _require_real(getattr(self, name), f"TrackScenario.{name}")
        _require_range("TrackScenario", "radius", self.radius, lambda v: v >= 0.0, ">= 0 [m]")
        _require_range("TrackScenario", "period", self.period, lambda v: v > 0.0, "> 0 [s]")
        _require_range("TrackScenario", "tick_hz", self.tick_hz, lambda v: v > 0.0, "> 0")
        for name in ("center", "offset"):
            _require_vec3("TrackScenario", name, getattr(self, name), lambda v: True, "")

    def replace(self, **changes: Any) -> TrackScenario:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


@dataclass
class TrackRun:
    """A tracking run: log, counters, metrics and the error signals at the controller steps.

    Attributes
    ----------
    scenario : TrackScenario
    config : quadstep.config.Config
    seed : int
    log : dict of str to numpy.ndarray
        Channels of the C core, one row per controller step by default (``p``, ``pdot``
        hold ``x_d``, ``xd_dot``).
    result : dict
        ``qs_sim_result_t`` counters.
    t : numpy.ndarray
        Controller step times [s].
    e, e_dot, v_e : numpy.ndarray
        ``(n, 3)``: ``x - x_d``, ``xdot - xd_dot``, ``v_e`` of (3) at those steps.
    V2 : numpy.ndarray
        ``V2 = sum over axes of z' P2 z / 2``, ``z = (e, e_dot, v_e)``.
    wall_s : float
        Wall time of the simulation (not the symbolic metrics).
    metrics : dict
        :func:`track_metrics`.
    """

    scenario: TrackScenario
    config: Config
    seed: int
    log: dict[str, np.ndarray]
    result: dict[str, Any]
    t: np.ndarray
    e: np.ndarray
    e_dot: np.ndarray
    v_e: np.ndarray
    V2: np.ndarray
    wall_s: float = 0.0
    metrics: dict[str, Any] = field(default_factory=dict)


def _p2_matrix(config: Config) -> np.ndarray:
    """``P2`` of ``V2 = z' P2 z / 2``, ``z = (e, e_dot, v_e)`` per axis (derived in SymPy)."""
    from quadstep.symbolic import tracking_lyapunov as tl

    ly = tl.cached()
    values = {
        ly.m: config.m,
        ly.b: config.b,
        ly.k: config.k,
        ly.gamma: config.gamma,
        ly.alpha: config.alpha,
        ly.eps: config.eps,
    }
    return np.array(ly.P2.subs(values), dtype=float)


def run_track(
    config: Config,
    scenario: TrackScenario | None = None,
    seed: int = 0,
    *,
    precision: str = "float",
    core: SimCore | None = None,
) -> TrackRun:
    """Fly the generated controller (3), (7)-(10) on a smooth reference (Theorem 1).

    Parameters
    ----------
    config : quadstep.config.Config
        Gains ``(m, g, b, k, gamma, alpha, eps)``.
    scenario : TrackScenario, optional
        Default :class:`TrackScenario` (circle).
    seed : int
        Seeds gusts and mocap noise (none by default).
    precision : {"float", "double"}
        ``qs_controller_f32`` (default) or ``qs_controller``.
    core : SimCore, optional
        A loaded core.

    Returns
    -------
    TrackRun
        With ``metrics`` (:func:`track_metrics`).

    Raises
    ------
    GainError
        If the gains admit no guaranteed rate of Theorem 1 (V2 not positive definite or
        V2_dot not negative definite: a derived condition fails; the onboard runtime, which
        this run does not go through, would refuse them).
    ScenarioError
        For a scenario out of range.
    """
    sc = scenario or TrackScenario()
    if sc.trajectory not in TRAJECTORIES:
        raise ScenarioError(
            f"trajectory must be one of {sorted(TRAJECTORIES)}, got {sc.trajectory!r}"
        )
    from quadstep.symbolic import tracking_lyapunov as tl

    try:  # what the metrics measure against; refused before flying, not after
        c = tl.guaranteed_rate(config.m, config.b, config.k, config.gamma, config.alpha, config.eps)
    except ValueError as exc:
        raise GainError(f"the gains admit no guaranteed rate of Theorem 1: {exc}") from None
    if not c > 0.0:  # Q2 not positive definite: V2 need not decay, the bound means nothing
        raise GainError(
            f"the gains admit no guaranteed rate of Theorem 1: c = {c:.4g} 1/s is not positive "
            "(V2_dot is not negative definite)"
        )
    core = core or load_core(precision)
    t_start = time.perf_counter()
    tick_hz = float(sc.tick_hz)
    dt = 1.0 / tick_hz
    control_div = _divisor(tick_hz, sc.control_rate_hz, "control rate")
    n_ticks = _n_ticks(sc.duration, tick_hz, control_div)
    log_div = control_div if sc.log_div is None else _log_div(sc.log_div)
    _, _, rng_gust, mocap_seed = _seeds(seed)

    cfg = core.new_config()
    _fill_timing_mocap(
        cfg, dt, n_ticks, control_div, sc.mocap, tick_hz, mocap_seed, core.lib.QS_SIM_MOCAP_RING
    )
    cfg.cmd_div, cfg.log_div = 1, log_div
    _require_log_fits(core.ncols, n_ticks, log_div, sc.duration, tick_hz)
    cfg.mode = int(core.lib.QS_SIM_MODE_TRACK)
    _fill_plant(core, cfg, config, sc.plant, rng_gust)
    cfg.traj = TRAJECTORIES[sc.trajectory]
    center = _vec3(sc.center)
    omega = 2.0 * np.pi / sc.period
    for i in range(3):
        cfg.traj_center[i] = center[i]
    cfg.traj_radius, cfg.traj_omega = sc.radius, omega
    for i, g in enumerate(config.gains):
        cfg.gains[i] = g
    xd0 = np.empty(3)
    zeros = [core.ffi.new("double[3]") for _ in range(4)]
    core.lib.qs_sim_reference(cfg.traj, cfg.traj_center, sc.radius, omega, 0.0, *zeros)
    xd0[:] = list(zeros[0])
    _initial_state(cfg, _vec3(xd0 + np.asarray(_vec3(sc.offset))))
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    cr = core.run(
        cfg,
        n_cmd=0,
        n_fb=0,
        cmd_arrivals=empty,
        fb_arrivals=empty,
        segments=None,
        log_rows=-(-n_ticks // log_div),
    )
    log = cr.log
    on_step = np.arange(len(log["t"])) * log_div % control_div == 0
    e = log["x"][on_step] - log["p"][on_step]
    e_dot = log["xdot"][on_step] - log["pdot"][on_step]
    v_e = log["v_e"][on_step]
    wall = time.perf_counter() - t_start
    P2 = _p2_matrix(config)
    z = np.stack([e, e_dot, v_e], axis=2)  # (n, axis, 3)
    V2 = 0.5 * np.einsum("nai,ij,naj->n", z, P2, z)
    run = TrackRun(sc, config, seed, log, cr.result, log["t"][on_step], e, e_dot, v_e, V2)
    run.metrics = track_metrics(run)
    run.wall_s = wall
    run.metrics["wall_s"] = wall
    run.metrics["realtime_factor"] = sc.duration / wall
    return run


def _decay_rate(t: np.ndarray, V: np.ndarray) -> float:
    """Slope of ``-ln V`` fitted over ``(t, V)`` [1/s] (``inf`` for fewer than 3 samples or a
    zero in ``V``: nothing levelled off is known)."""
    if len(t) < 3 or not np.all(V > 0.0):
        return math.inf
    return float(-np.polyfit(t, np.log(V), 1)[0])


def track_metrics(run: TrackRun) -> dict[str, Any]:
    """Theorem 1's exponential convergence, measured and predicted.

    Parameters
    ----------
    run : TrackRun
        The run.

    Returns
    -------
    dict
        ``measured_rate_V2`` [1/s]: slope of ``-ln V2`` fitted over the decay (from t = 0 to
        where ``V2`` reaches 20 times its floor, the median of the last quarter, or 1e-9
        ``V2(0)``; the last quarter is a floor, ``floor_reached``, only where ``V2`` decays
        there at less than ``c/10``, else the decay runs to the end of the run);
        ``guaranteed_rate_V2`` = ``c = 2 lambda_min(P2^-1 Q2)`` of
        :func:`quadstep.symbolic.tracking_lyapunov.guaranteed_rate` (``V2(t) <= V2(0)
        exp(-c t)``); ``eigen_rate_V2`` = ``2 |max Re eig(A)|`` of the error system (4)+(7)
        (:func:`~quadstep.symbolic.tracking_lyapunov.error_system_matrix`), the asymptotic
        rate of V2; ``slowest_eigenvalue`` (real, imaginary part); ``min_rate_V2``:
        ``min_t -ln(V2(t)/V2(0))/t`` over the decay window (the bound holds iff it is
        ``>= c``); ``bound_holds``; the norm rates (half of the V2 rates); ``V2_floor``;
        ``final_error_m`` (RMS of ``|e|`` over the last quarter), ``lambda_min_N``.
    """
    from quadstep.symbolic import tracking_lyapunov as tl

    cfg = run.config
    gains = (cfg.m, cfg.b, cfg.k, cfg.gamma, cfg.alpha, cfg.eps)
    c = tl.guaranteed_rate(*gains)
    eig = np.linalg.eigvals(tl.error_system_matrix(*gains))
    slow = eig[np.argmax(eig.real)]
    t, V2 = run.t, run.V2
    n = len(t)
    quarter = slice(int(0.75 * n), n)
    floor = float(np.median(V2[quarter])) if n else float("nan")
    # The last quarter is a floor only if V2 has levelled off there (decays at less than a
    # tenth of c); a run too short for that is decay to its end, and a "floor" taken from
    # it would stop the fit after a few samples.
    tail_rate = _decay_rate(t[quarter], V2[quarter])
    floor_reached = bool(tail_rate < 0.1 * c)
    stop_level = max(20.0 * floor, 1e-9 * V2[0]) if floor_reached else 1e-9 * V2[0]
    below = np.flatnonzero(V2 < stop_level)
    end = int(below[0]) if below.size else n
    window = slice(0, max(end, 3))
    tw, Vw = t[window], V2[window]
    slope = float(np.polyfit(tw, np.log(Vw), 1)[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        inst = -np.log(Vw[1:] / Vw[0]) / tw[1:]
    min_rate = float(np.min(inst)) if inst.size else float("nan")
    tail = slice(int(0.75 * n), n)
    return {
        "trajectory": run.scenario.trajectory,
        "duration_s": float(run.scenario.duration),
        "measured_rate_V2": -slope,
        "guaranteed_rate_V2": float(c),
        "eigen_rate_V2": float(-2.0 * slow.real),
        "slowest_eigenvalue": [float(slow.real), float(slow.imag)],
        "eigenvalues": [[float(v.real), float(v.imag)] for v in eig],
        "min_rate_V2": min_rate,
        "bound_holds": bool(min_rate >= c),
        "measured_rate_norm": -slope / 2.0,
        "guaranteed_rate_norm": float(c) / 2.0,
        "eigen_rate_norm": float(-slow.real),
        "fit_window_s": [float(tw[0]), float(tw[-1])],
        "V2_initial": float(V2[0]),
        "V2_floor": floor,
        "floor_reached": floor_reached,
        "final_error_m": float(np.sqrt(np.mean(np.sum(run.e[tail] ** 2, axis=1)))),
        "initial_error_m": float(np.linalg.norm(run.e[0])),
        "lambda_min_N": float(run.result["lam_min"]),
        "lambda_max_N": float(run.result["lam_max"]),
        "controller_faults": int(run.result["onboard_faults"]),
    }
