"""The paper's claims as executable checks on the software-in-the-loop simulation.

One function per claim; each runs the scenarios it needs (:mod:`quadstep.sim.scenarios`)
and returns a :class:`ClaimResult`: the measured value, the bound it is held to, the
tolerance (stated in the result and in the constants below), ``holds`` and an explanation,
plus one :class:`CaseResult` per scenario (trajectory, network condition, ...).

* :func:`theorem1_tracking` -- Theorem 1: ``(e, e_dot, v_e) -> 0`` exponentially at no less
  than the rate ``c`` that V2 guarantees, the fitted rate compared with the slowest
  eigenvalue of the linear error system (4)+(7), ``lambda`` bounded away from zero.
* :func:`prop1_obstacle_avoidance` -- Prop. 1: the VP never enters an obstacle and
  ``phi_o`` stays within the level of errata E18 (:func:`prop1_hypothesis`) for bounded
  ``q(k)`` and (17), under every network condition tested.
* :func:`theorem2_passivity` -- Theorem 2.1: ``int f' q_dot >= -c1^2`` with PSPM under delay,
  loss, jitter, bursts, reordering and blackouts; the same runs with ``ybar = y(k)`` (PSPM
  off, same seed) violate the bound.
* :func:`theorem2_perception` -- Theorem 2.2: at steady state ``f -> (K1/eta) x_dot`` in free
  flight and ``f -> (K1/eta) dphi/dp`` when stopped by the obstacle.
* :func:`disturbance_offset` -- the robustness analysis of Sec. 3 (``delta != 0``, cf.
  :func:`quadstep.symbolic.tracking_lyapunov.derive_disturbance_response`): with constant
  wind the error settles at ``e_ss = delta (alpha + b/m) / (alpha k + gamma eps)`` per axis.
* :func:`disturbance_gust_bound` -- under gusts the error stays within the peak-to-peak
  (L1) bound of the linear error system driven by ``delta``.

:func:`all_claims` runs them all (a few seconds).  The network conditions shared with the
sweep are :func:`network_conditions`; the a-priori tracking bound under a disturbance is
:func:`tracking_error_bound`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from quadstep.config import Config, Obstacle

from . import network
from . import scenarios as sc
from .core import SimCore, load_core

if TYPE_CHECKING:
    from quadstep.symbolic.conditions import Prop1Result

__all__ = [
    "CaseResult",
    "ClaimResult",
    "DISTURBANCE_OFFSET_ATOL_M",
    "DISTURBANCE_OFFSET_RTOL",
    "EPS_LAMBDA_FRACTION",
    "GUST_BOUND_RTOL",
    "GUST_LINEAR_AFTER_S",
    "GUST_LINEAR_ATOL_M",
    "PASSIVITY_TOL_J",
    "PERCEPTION_ATOL_N",
    "PERCEPTION_RTOL",
    "PROP1_CLEARANCE_TOL_M",
    "Q_MAX_FLOAT_ROUNDING",
    "STEADY_QDOT_MAX",
    "THEOREM1_FINAL_REL",
    "THEOREM1_RATE_RTOL",
    "THEOREM1_V2_ATOL_REL",
    "THEOREM1_V2_RTOL",
    "TRACKING_ALLOWANCE_M",
    "all_claims",
    "disturbance_bound",
    "disturbance_gust_bound",
    "disturbance_offset",
    "disturbance_steady_state",
    "error_l1_gain",
    "format_claim",
    "network_conditions",
    "obstacle_levels",
    "prop1_checks",
    "prop1_hypothesis",
    "prop1_obstacle_avoidance",
    "push_operator",
    "theorem1_tracking",
    "theorem2_passivity",
    "theorem2_perception",
    "tracking_error_bound",
]

# ---- stated tolerances ----------------------------------------------------------------

THEOREM1_V2_RTOL = 1e-3
"""Theorem 1: ``V2(t) <= V2(0) exp(-c t) (1 + rtol) + atol`` along the whole run."""
THEOREM1_V2_ATOL_REL = 1e-8
"""... with ``atol = 1e-8 V2(0)``: the float32 controller's noise floor (measured ~4e-10)."""
THEOREM1_RATE_RTOL = 0.10
"""Theorem 1: fitted V2 decay rate within 10 % of ``2 |Re lambda_slow(A)|`` of (4)+(7)."""
THEOREM1_FINAL_REL = 1e-3
"""Theorem 1: RMS ``|e|`` over the last quarter below 1e-3 of ``|e(0)|``."""
EPS_LAMBDA_FRACTION = 0.5
"""Theorem 1's ``lambda >= eps_lambda > 0`` checked with ``eps_lambda = 0.5 m g``."""
PROP1_CLEARANCE_TOL_M = 0.0
"""Prop. 1: the VP's clearance to every ``r_in`` surface must stay strictly above 0 m."""
PASSIVITY_TOL_J = 0.0
"""Theorem 2.1: ``min_T int_0^T f' q_dot dt >= -c1^2`` with no slack."""
STEADY_QDOT_MAX = 1e-4
"""Theorem 2.2's ``q_dot -> 0``: the window counts as steady if ``max |q_dot| < 1e-4 m/s``."""
PERCEPTION_RTOL = 0.01
"""Theorem 2.2: ``|f - f_pred| <= 1 % |f_pred| + 1 mN`` (window means)."""
PERCEPTION_ATOL_N = 1e-3
DISTURBANCE_OFFSET_RTOL = 0.02
"""Constant wind: per axis ``|e_ss - e_pred| <= 2 % |e_pred| + 0.5 mm``."""
DISTURBANCE_OFFSET_ATOL_M = 5e-4
GUST_BOUND_RTOL = 0.01
"""Gusts: ``|e_i(t) - e_i,hom(t)| <= (1 + 1 %) ||g||_1 sup |delta_i| + 0.1 mm``."""
GUST_LINEAR_ATOL_M = 1e-3
"""Gusts: the measured error within 1 mm of the linear (4)+(7)+B delta prediction once the
initial error has decayed (``t >=`` :data:`GUST_LINEAR_AFTER_S`; during the first second the
0.6 m initial error's transient deviates by up to ~3 mm, 0.5 %, reported)."""
GUST_LINEAR_AFTER_S = 2.0
Q_MAX_FLOAT_ROUNDING = 3 * float(np.finfo(np.float32).eps)
"""Relative rounding of the onboard's limit ``||q(k)|| <= q_max`` in the float build:
``command_norm_max`` is ``q_max`` rounded to float, and a scaled command's norm is within
``(1 + 1.5 eps)`` of it (docs/firmware.md "Command limit"): the hypothesis is judged to
within that, not against the double ``q_max`` exactly."""

TRACKING_ALLOWANCE_M = 0.1
"""Teleoperation: ``max |x - p| <= ||g||_1 ||sup delta|| + 0.1 m`` (rate lag, mocap latency
and noise, the VP's accelerations are outside the linear error model)."""


# ---- results --------------------------------------------------------------------------


@dataclass(frozen=True)
class CaseResult:
    """One scenario of a claim.

    Attributes
    ----------
    name : str
        E.g. ``"circle"``, ``"delay 0.5 s / push"``.
    measured : float
        The case's headline value (same quantity as its claim's).
    bound : float
        What it is compared with.
    holds : bool
        Every check of the case passed.
    details : dict
        Every number of the case (JSON-serialisable).
    """

    name: str
    measured: float
    bound: float
    holds: bool
    details: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ClaimResult:
    """The outcome of one claim.

    Attributes
    ----------
    key : str
        Identifier, e.g. ``"theorem1"``.
    reference : str
        The paper's result, e.g. ``"Theorem 1"``.
    statement : str
        What is checked.
    quantity : str
        What ``measured`` and ``bound`` are.
    measured : float
        Worst case over the cases.
    bound : float
        The bound of that worst case.
    tolerance : str
        The stated tolerance.
    holds : bool
        Every case holds.
    explanation : str
        Why it holds or which case failed and how.
    cases : tuple of CaseResult
        Per scenario.
    wall_s : float
        Wall time of the check.
    """

    key: str
    reference: str
    statement: str
    quantity: str
    measured: float
    bound: float
    tolerance: str
    holds: bool
    explanation: str
    cases: tuple[CaseResult, ...] = ()
    wall_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (numpy scalars and arrays converted)."""
        return _jsonable(dataclasses.asdict(self))


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def format_claim(result: ClaimResult) -> str:
    """A few lines of text: verdict, measured vs bound, tolerance, per-case verdicts.

    Parameters
    ----------
    result : ClaimResult
        The claim.

    Returns
    -------
    str
        Text ending in a newline.
    """
    verdict = "HOLDS" if result.holds else "FAILS"
    lines = [
        f"{result.reference} [{verdict}] {result.statement}",
        f"  {result.quantity}: measured {result.measured:.6g}, bound {result.bound:.6g}",
        f"  tolerance: {result.tolerance}",
        f"  {result.explanation}",
    ]
    for case in result.cases:
        mark = "ok  " if case.holds else "FAIL"
        lines.append(
            f"    {mark} {case.name:32s} measured {case.measured:12.6g}  bound {case.bound:12.6g}"
        )
    return "\n".join(lines) + "\n"


def _claim(
    key: str,
    reference: str,
    statement: str,
    quantity: str,
    tolerance: str,
    cases: Sequence[CaseResult],
    worst: Callable[[CaseResult], float],
    ok_text: str,
    t0: float,
) -> ClaimResult:
    """Assemble a claim from its cases; ``worst`` ranks them (largest = worst)."""
    cases = tuple(cases)
    worst_case = max(cases, key=worst)
    failed = [c for c in cases if not c.holds]
    holds = not failed
    if holds:
        explanation = ok_text
    else:
        explanation = "failed in: " + "; ".join(
            f"{c.name} ({c.details.get('failed_checks', 'measured')}: {c.measured:.6g} vs "
            f"{c.bound:.6g})"
            for c in failed
        )
    return ClaimResult(
        key=key,
        reference=reference,
        statement=statement,
        quantity=quantity,
        measured=float(worst_case.measured),
        bound=float(worst_case.bound),
        tolerance=tolerance,
        holds=holds,
        explanation=explanation,
        cases=cases,
        wall_s=time.perf_counter() - t0,
    )


def _case(
    name: str, measured: float, bound: float, checks: Mapping[str, bool], **details: Any
) -> CaseResult:
    """A case that holds iff every named check does (failed ones listed in details)."""
    failed = [k for k, ok in checks.items() if not ok]
    details = {**details, "checks": {k: bool(v) for k, v in checks.items()}}
    if failed:
        details["failed_checks"] = ", ".join(failed)
    return CaseResult(name, float(measured), float(bound), not failed, _jsonable(details))


def _setup(config: Config | None, core: SimCore | None, precision: str) -> tuple[Config, SimCore]:
    if config is None:
        from .experiments import default_config

        config = default_config()
    return config, core or load_core(precision)


# ---- shared models ----------------------------------------------------------------------


def network_conditions() -> dict[str, sc.NetworkModel]:
    """The network conditions every claim is tested under (both directions impaired).

    Returns
    -------
    dict of str to NetworkModel
        ``ideal`` (no impairment); ``internet`` (Fig. 1's link: 40 ms + 20 ms jitter, 2 %
        loss, 1 % duplicates, 2 % reordered); ``delay 0.5 s`` (500 ms + 50 ms jitter, 2 %
        loss); ``loss 30 %``; ``bursts`` (Gilbert-Elliott: 5 % loss, 90 % in bursts entered
        with 2 %, left with 20 % per packet); ``reorder + duplicate`` (100 ms jitter, 30 %
        held back 100 ms, 10 % duplicated); ``blackout`` (uplink dead 3-4.5 s and 7-7.8 s,
        downlink 2.5-5 s: the onboard's command timeout fires); ``worst`` (500 ms + 100 ms
        jitter, 30 % loss plus bursts, 20 % reordered, 5 % duplicated).
    """
    link = network.LinkModel
    bursts = link(
        delay=0.08, jitter=0.04, loss=0.05, burst_enter=0.02, burst_exit=0.2, burst_loss=0.9
    )
    worst = link(
        delay=0.5,
        jitter=0.1,
        loss=0.3,
        burst_enter=0.01,
        burst_exit=0.3,
        burst_loss=0.9,
        duplicate=0.05,
        reorder=0.2,
        reorder_delay=0.1,
    )
    return {
        "ideal": sc.NetworkModel(),
        "internet": sc.NetworkModel.internet(),
        "delay 0.5 s": sc.NetworkModel.internet(delay=0.5, jitter=0.05, loss=0.02),
        "loss 30 %": sc.NetworkModel.internet(delay=0.05, jitter=0.02, loss=0.30),
        "bursts": sc.NetworkModel(uplink=bursts, downlink=bursts),
        "reorder + duplicate": sc.NetworkModel.internet(
            delay=0.1, jitter=0.1, loss=0.05, duplicate=0.1, reorder=0.3, reorder_delay=0.1
        ),
        "blackout": sc.NetworkModel(
            uplink=link(delay=0.05, jitter=0.02, blackouts=((3.0, 4.5), (7.0, 7.8))),
            downlink=link(delay=0.05, jitter=0.02, blackouts=((2.5, 5.0),)),
        ),
        "worst": sc.NetworkModel(uplink=worst, downlink=worst),
    }


def push_operator(amplitude: float, direction: Sequence[float] = (1.0, 0.0, 0.0)) -> sc.HumanModel:
    """An operator who holds the stylus at ``amplitude`` along ``direction`` from 0.5 s on.

    With the default direction (north) and the configured obstacle 2.5 m north of Fig. 1's
    start, the VP is driven into the obstacle for the whole run (Prop. 1's worst case for a
    bounded ``q(k)``; the device's workspace wall caps ``|q|`` at about 8 cm).

    Parameters
    ----------
    amplitude : float
        Intended stylus displacement [m].
    direction : 3-vector
        Normalised internally.

    Returns
    -------
    HumanModel
        Impedance operator (Fig. 1's gains).
    """
    d = np.asarray(direction, dtype=float)
    q = tuple(float(v) for v in amplitude * d / np.linalg.norm(d))
    return sc.HumanModel(
        segments=(sc.HumanSegment(0.0, "impedance", (0.0, 0.0, 0.0)), sc.HumanSegment(0.5, q=q))
    )


@functools.lru_cache(maxsize=1)
def _profile() -> tuple[Callable[..., Any], Callable[..., Any]]:
    """``phi_o(d)`` and ``d phi_o / d d`` of :func:`quadstep.symbolic.potential.radial_profile`."""
    import sympy as sp
    from quadstep.symbolic import potential

    d, r_in, r_out, gain = sp.symbols("d r_in r_out gain", positive=True)
    phi = potential.radial_profile(d, r_in, r_out, gain)
    args = (d, r_in, r_out, gain)
    return sp.lambdify(args, phi, "numpy"), sp.lambdify(args, sp.diff(phi, d), "numpy")


def obstacle_levels(
    p: np.ndarray, obstacles: Sequence[Obstacle]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Clearance, potential and its gradient at VP positions, independent of the firmware.

    Parameters
    ----------
    p : numpy.ndarray, shape (n, 3)
        VP positions [m].
    obstacles : sequence of Obstacle
        Every obstacle, active or not (an inactive one, ``gain <= 0``, still has a surface
        that the VP must not cross for Prop. 1).

    Returns
    -------
    clearance : numpy.ndarray, shape (n,)
        ``min_j (|p - p_o,j| - r_in,j)`` [m] (``inf`` without obstacles).
    phi : numpy.ndarray, shape (n,)
        ``sum_j phi_o,j`` [m^2/s] (``inf`` inside an active obstacle).
    grad : numpy.ndarray, shape (n, 3)
        ``sum_j d phi_o,j / d p`` [m/s] (NaN inside an active obstacle).
    """
    p = np.atleast_2d(np.asarray(p, dtype=float))
    n = len(p)
    clearance = np.full(n, np.inf)
    phi = np.zeros(n)
    grad = np.zeros((n, 3))
    phi_f, slope_f = _profile()
    for ob in obstacles:
        r = p - np.asarray(ob.position, dtype=float)
        d = np.linalg.norm(r, axis=1)
        clearance = np.minimum(clearance, d - ob.r_in)
        if ob.gain <= 0.0:
            continue
        inside = d <= ob.r_in
        band = (d > ob.r_in) & (d < ob.r_out)
        phi[inside] = np.inf
        grad[inside] = np.nan
        db = d[band]
        phi[band] += phi_f(db, ob.r_in, ob.r_out, ob.gain)
        grad[band] += (slope_f(db, ob.r_in, ob.r_out, ob.gain) / db)[:, None] * r[band]
    return clearance, phi, grad


# ---- linear error system with a disturbance ---------------------------------------------


@functools.lru_cache(maxsize=8)
def _error_system(gains: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, z_ss per unit delta)`` of (4)+(7) with ``delta`` (derived in SymPy)."""
    from quadstep.symbolic import tracking_lyapunov as tl

    dr = tl.derive_disturbance_response()
    ly = tl.cached()
    m, b, k, gamma, alpha, eps = gains
    values = {ly.m: m, ly.b: b, ly.k: k, ly.gamma: gamma, ly.alpha: alpha, ly.eps: eps}
    A = tl.error_system_matrix(*gains)
    B = np.array(dr.B.subs(values), dtype=float).ravel()
    z_ss = np.array(dr.steady_state.subs(values).subs(dr.delta, 1.0), dtype=float).ravel()
    return A, B, z_ss


def _gains(config: Config) -> tuple[float, float, float, float, float, float]:
    return (config.m, config.b, config.k, config.gamma, config.alpha, config.eps)


def disturbance_steady_state(config: Config) -> np.ndarray:
    """``(e, e_dot, v_e)`` at rest per newton of constant ``delta`` (one axis).

    The first entry is ``(alpha + b/m) / (alpha k + gamma eps)`` of
    :func:`quadstep.symbolic.tracking_lyapunov.derive_disturbance_response`.

    Parameters
    ----------
    config : quadstep.config.Config
        Gains.

    Returns
    -------
    numpy.ndarray, shape (3,)
        ``[m/N, m/(s N), 1]``-scaled steady state.
    """
    return _error_system(_gains(config))[2].copy()


@functools.lru_cache(maxsize=8)
def _l1_gain(gains: tuple[float, ...]) -> float:
    from scipy import integrate, signal

    A, B, _ = _error_system(gains)
    slow = -float(np.max(np.linalg.eigvals(A).real))
    t = np.linspace(0.0, 40.0 / slow, 40001)
    _, g = signal.impulse(signal.StateSpace(A, B[:, None], [[1.0, 0.0, 0.0]], [[0.0]]), T=t)
    return float(integrate.trapezoid(np.abs(g), t))


def error_l1_gain(config: Config) -> float:
    """Peak-to-peak gain ``||g||_1`` [m/N] from ``delta`` to ``e`` of (4)+(7) (one axis).

    ``g(t) = [1 0 0] exp(A t) B`` with ``B`` from
    :func:`~quadstep.symbolic.tracking_lyapunov.derive_disturbance_response`; then
    ``|e(t) - e_hom(t)| <= ||g||_1 sup |delta|`` for any disturbance, ``e_hom`` the response
    to the initial error alone.

    Parameters
    ----------
    config : quadstep.config.Config
        Gains.

    Returns
    -------
    float
        ``int_0^inf |g(t)| dt`` (trapezoid over 40 slowest time constants).
    """
    return _l1_gain(_gains(config))


def disturbance_bound(plant: sc.PlantModel) -> np.ndarray:
    """A-priori ``sup_t |delta_i(t)|`` of :class:`~quadstep.sim.scenarios.PlantModel`.

    Each of the ``n`` gust sinusoids has amplitude ``sigma_i sqrt(2/n)``, so
    ``|delta_i| <= |wind_i| + sigma_i sqrt(2 n)``.

    Parameters
    ----------
    plant : PlantModel
        Wind and gusts.

    Returns
    -------
    numpy.ndarray, shape (3,)
        [N] per axis.
    """
    wind = np.abs(np.asarray(sc._vec3(plant.wind)))
    sigma = np.asarray(sc._vec3(plant.gust_sigma))
    n = plant.n_gusts if np.any(sigma > 0.0) else 0
    return wind + sigma * math.sqrt(2.0 * n)


def tracking_error_bound(
    config: Config,
    plant: sc.PlantModel,
    allowance: float = TRACKING_ALLOWANCE_M,
    *,
    l1_gain: float | None = None,
) -> float:
    """Bound on the teleoperation tracking error ``max_t |x - p|`` used by the sweep.

    ``||g||_1 ||sup delta||_2`` (:func:`error_l1_gain`, :func:`disturbance_bound`: the
    linear error system's worst case for that disturbance) plus ``allowance`` for what the
    linear model leaves out (the rate loop's lag, mocap latency and noise, float).

    Parameters
    ----------
    config : quadstep.config.Config
        Gains.
    plant : PlantModel
        Disturbance.
    allowance : float
        [m], default :data:`TRACKING_ALLOWANCE_M`.
    l1_gain : float, optional
        :func:`error_l1_gain` of ``config`` if already known.

    Returns
    -------
    float
        [m].
    """
    gain = error_l1_gain(config) if l1_gain is None else l1_gain
    return gain * float(np.linalg.norm(disturbance_bound(plant))) + allowance


# ---- Theorem 1 --------------------------------------------------------------------------


def _theorem1_case(name: str, run: sc.TrackRun, config: Config) -> CaseResult:
    m = run.metrics
    c = m["guaranteed_rate_V2"]
    t, V2 = run.t, run.V2
    atol = THEOREM1_V2_ATOL_REL * V2[0]
    envelope = V2[0] * np.exp(-c * t) * (1.0 + THEOREM1_V2_RTOL) + atol
    v2_ratio = float(np.max((V2 - atol) / (V2[0] * np.exp(-c * t))))
    P2 = sc._p2_matrix(config)
    lam_P = np.linalg.eigvalsh(P2)
    z = np.concatenate([run.e, run.e_dot, run.v_e], axis=1)
    zn = np.linalg.norm(z, axis=1)
    z_env = math.sqrt(lam_P[-1] / lam_P[0]) * zn[0] * np.exp(-c * t / 2.0) * (
        1.0 + THEOREM1_V2_RTOL
    ) + math.sqrt(2.0 * atol / lam_P[0])
    eps_lambda = EPS_LAMBDA_FRACTION * config.m * config.g
    rate_err = abs(m["measured_rate_V2"] - m["eigen_rate_V2"]) / m["eigen_rate_V2"]
    checks = {
        "V2 <= V2(0) exp(-ct)": bool(np.all(V2 <= envelope)),
        "|z| <= sqrt(cond P2) |z(0)| exp(-ct/2)": bool(np.all(zn <= z_env)),
        "fitted rate >= c": m["measured_rate_V2"] >= c,
        "fitted rate ~ slowest eigenvalue": rate_err <= THEOREM1_RATE_RTOL,
        "final error -> 0": m["final_error_m"] <= THEOREM1_FINAL_REL * m["initial_error_m"],
        "lambda >= eps_lambda": m["lambda_min_N"] >= eps_lambda,
        "no controller fault": m["controller_faults"] == 0,
    }
    return _case(
        name,
        m["measured_rate_V2"],
        c,
        checks,
        guaranteed_rate_V2=c,
        measured_rate_V2=m["measured_rate_V2"],
        eigen_rate_V2=m["eigen_rate_V2"],
        slowest_eigenvalue=m["slowest_eigenvalue"],
        rate_rel_error_vs_eigen=rate_err,
        min_rate_V2_over_decay=m["min_rate_V2"],
        max_V2_over_envelope=v2_ratio,
        max_norm_over_envelope=float(np.max(zn / z_env)),
        measured_rate_norm=m["measured_rate_norm"],
        guaranteed_rate_norm=m["guaranteed_rate_norm"],
        fit_window_s=m["fit_window_s"],
        V2_initial=m["V2_initial"],
        V2_floor=m["V2_floor"],
        initial_error_m=m["initial_error_m"],
        final_error_m=m["final_error_m"],
        lambda_min_N=m["lambda_min_N"],
        lambda_max_N=m["lambda_max_N"],
        eps_lambda_N=eps_lambda,
        max_body_rate_rad_s=float(np.max(np.abs(run.log["w"]))),
        max_speed_m_s=float(np.max(np.linalg.norm(run.log["xdot"], axis=1))),
    )


def theorem1_tracking(
    config: Config | None = None,
    *,
    trajectories: Sequence[str] = ("circle", "figure8"),
    duration: float = 10.0,
    plant: sc.PlantModel | None = None,
    core: SimCore | None = None,
    precision: str = "float",
) -> ClaimResult:
    """Theorem 1: exponential convergence of ``(e, e_dot, v_e)`` at no less than ``c``.

    Flies the generated (float) controller (3), (7)-(10) on each reference from a 0.62 m
    initial error (:class:`~quadstep.sim.scenarios.TrackScenario`: no rate lag, no
    disturbance, noise-free mocap at the control rate -- Theorem 1's setting) and checks,
    per trajectory: ``V2(t) <= V2(0) exp(-c t)`` along the whole run, with ``c =
    2 lambda_min(P2^-1 Q2)`` (:func:`quadstep.symbolic.tracking_lyapunov.guaranteed_rate`);
    the resulting ``|z(t)| <= sqrt(cond P2) |z(0)| exp(-c t/2)``; the fitted decay rate of V2
    at least ``c`` and within :data:`THEOREM1_RATE_RTOL` of ``2 |Re lambda_slow|`` of the
    error system (4)+(7) (:func:`~quadstep.symbolic.tracking_lyapunov.error_system_matrix`);
    the error gone (:data:`THEOREM1_FINAL_REL`); ``lambda >= 0.5 m g`` throughout
    (the theorem's ``eps_lambda``); no controller fault.

    Parameters
    ----------
    config : quadstep.config.Config, optional
        Default ``examples/hummingbird.toml``.
    trajectories : sequence of {"circle", "figure8"}
        References.
    duration : float
        [s] per run.
    plant : PlantModel, optional
        Override Theorem 1's disturbance-free plant (e.g. with wind, where the claim must
        fail: ``delta != 0`` leaves an offset).
    core : SimCore, optional
        Loaded core.
    precision : {"float", "double"}
        Controller build.

    Returns
    -------
    ClaimResult
        ``measured``: the smallest fitted V2 rate [1/s]; ``bound``: ``c``.
    """
    t0 = time.perf_counter()
    config, core = _setup(config, core, precision)
    cases = []
    for traj in trajectories:
        scenario = sc.TrackScenario(trajectory=traj, duration=duration)
        if plant is not None:
            scenario = scenario.replace(plant=plant)
        run = sc.run_track(config, scenario, 0, core=core)
        cases.append(_theorem1_case(traj, run, config))
    c = cases[0].bound
    return _claim(
        "theorem1",
        "Theorem 1",
        "(e, e_dot, v_e) -> 0 exponentially at >= c; lambda >= eps_lambda > 0",
        "fitted V2 decay rate [1/s] vs guaranteed c",
        f"V2 <= V2(0) e^(-ct) (1 + {THEOREM1_V2_RTOL:g}) + {THEOREM1_V2_ATOL_REL:g} V2(0) over "
        f"the run; fitted rate >= c and within {THEOREM1_RATE_RTOL:.0%} of 2|Re lambda_slow|; "
        f"final RMS |e| <= {THEOREM1_FINAL_REL:g} |e(0)|; lambda >= {EPS_LAMBDA_FRACTION} m g",
        cases,
        lambda cs: -cs.measured,
        f"V2 stayed under V2(0) e^(-ct), c = {c:.4f} 1/s, on every reference; the fitted "
        f"rates match the slowest eigenvalue of (4)+(7)",
        t0,
    )


# ---- Prop. 1 ----------------------------------------------------------------------------


def prop1_hypothesis(config: Config, obstacles: Sequence[Obstacle] | None = None) -> Prop1Result:
    """Prop. 1's hypothesis (17) and its guaranteed level, as ``quadstep check-gains`` has them.

    :func:`quadstep.symbolic.conditions.prop1_evaluation` on ``obstacles`` (default the
    configured ones): ``margin >= 0`` when (17) holds; then ``phi_o(t) <= V_p(t) <=
    max(V_p(0), level_bound)`` with ``level_bound = M_bar + F_r`` (docs/errata.md E18), and a
    run that starts at rest outside every obstacle's influence has ``V_p(0) = phi_o(p(0))``
    (the onboard's init leaves the filter at rest there, docs/firmware.md "Init"; elsewhere
    its filter state adds to ``V_p(0)``, and ``phi_o(p(0))`` is a stricter level).  Where (17)
    fails, Prop. 1 says nothing.

    Parameters
    ----------
    config : quadstep.config.Config
        ``eta``, ``bp``, ``epsbar``, ``q_max``, ``M_bar``, ``obstacles``.
    obstacles : sequence of Obstacle, optional
        In place of the configured ones.

    Returns
    -------
    quadstep.symbolic.conditions.Prop1Result
        ``margin``, ``level_bound``, ``method`` and the rest.
    """
    from quadstep.symbolic import conditions  # SymPy: loaded by the Prop. 1 checks only

    obs = config.obstacles if obstacles is None else obstacles
    return conditions.prop1_evaluation(  # ~3 s the first time (derivation), then ~6 ms
        [(o.position, o.r_in, o.r_out, o.gain) for o in obs],
        config.eta,
        config.bp,
        config.epsbar,
        config.q_max,
        config.M_bar,
    )


def prop1_checks(
    config: Config, hypothesis: Prop1Result, min_clearance: float, phi: np.ndarray, q_k_max: float
) -> tuple[dict[str, bool], dict[str, Any]]:
    """Prop. 1 judged on one run that starts at rest (the claim's and the sweep's verdict).

    Parameters
    ----------
    config : quadstep.config.Config
        ``q_max``, ``M_bar``.
    hypothesis : Prop1Result
        :func:`prop1_hypothesis` of the obstacles flown.
    min_clearance : float
        Smallest VP clearance to any ``r_in`` over the run [m] (``inf`` without obstacles).
    phi : numpy.ndarray
        phi_o of the logged VP at every tick (``phi[0]`` at the start: ``V_p(0) =
        phi_o(p(0))`` where the run starts at rest outside every ``r_out``: the filter at
        rest; elsewhere ``phi[0]`` is a stricter level).
    q_k_max : float
        Largest ``|q(k)|`` the onboard used [m].

    Returns
    -------
    checks : dict of str to bool
        Clearance > :data:`PROP1_CLEARANCE_TOL_M`; ``max phi_o <= max(V_p(0), M_bar + F_r)``
        (errata E18); the hypotheses ``|q(k)| <= q_max`` and (17).
    details : dict
        ``phi_level_e18`` (that level), ``condition_17_margin_m_s``, and ``phi_le_M_bar``
        (the printed conclusion, reported, not judged).
    """
    level = max(float(phi[0]), hypothesis.level_bound)
    phi_max = float(np.max(phi))
    checks = {
        "clearance > 0": min_clearance > PROP1_CLEARANCE_TOL_M,
        "phi_o <= max(V_p(0), M_bar + F_r) (E18)": phi_max <= level,
        "hypothesis |q(k)| <= q_max": q_k_max <= config.q_max * (1.0 + Q_MAX_FLOAT_ROUNDING),
        "hypothesis (17)": hypothesis.margin >= 0.0,
    }
    details = {
        "phi_level_e18": level,
        "condition_17_margin_m_s": hypothesis.margin,
        "phi_le_M_bar": phi_max <= config.M_bar,
    }
    return checks, details


def prop1_obstacle_avoidance(
    config: Config | None = None,
    *,
    networks: Mapping[str, sc.NetworkModel] | None = None,
    obstacles: Sequence[Obstacle] | None = None,
    push_amplitude: float | None = None,
    seed: int = 0,
    core: SimCore | None = None,
    precision: str = "float",
) -> ClaimResult:
    """Prop. 1: for bounded ``q(k)`` the VP never enters an obstacle, ``phi_o`` is bounded.

    Two operators -- Fig. 1's (:func:`~quadstep.sim.scenarios.fig1_scenario`) and one who
    drives the VP straight into the obstacle for 14.5 s (:func:`push_operator` with
    ``q_max``: the device wall caps it at ~8 cm, ``eta |q| ~ 0.8 m/s``) -- under every
    condition of :func:`network_conditions`, with Fig. 1's wind, gusts and mocap noise.
    Per run, from the logged VP position at every tick (independently of the firmware's own
    ``phi``): min clearance to ``r_in`` > :data:`PROP1_CLEARANCE_TOL_M`, ``max phi_o <=
    max(V_p(0), M_bar + F_r)`` -- Prop. 1's level as corrected by docs/errata.md E18
    (:func:`prop1_hypothesis`; ``V_p(0) = phi_o(p(0))``: every run starts at rest outside
    the obstacle's influence, where init leaves the filter at rest) -- and the
    hypotheses, (17) on the obstacles flown (as check-gains evaluates it) and
    ``max |q(k)| <= q_max`` (the onboard's ``q_used``).  The printed conclusion ``phi_o <=
    M_bar``, which E18 shows does not follow, is reported per run (``phi_le_M_bar``), not
    part of the verdict.

    Parameters
    ----------
    config : quadstep.config.Config, optional
        Default ``examples/hummingbird.toml`` (``M_bar``, ``q_max``, the obstacle).
    networks : mapping, optional
        Default :func:`network_conditions`.
    obstacles : sequence of Obstacle, optional
        Override the configured ones (e.g. gain 0: no repulsion, where the claim must fail).
    push_amplitude : float, optional
        Of the pushing operator [m]; default ``q_max``.
    seed : int
        Network, gust and mocap seed.
    core : SimCore, optional
        Loaded core.
    precision : {"float", "double"}
        Firmware build.

    Returns
    -------
    ClaimResult
        ``measured``: the smallest clearance [m]; ``bound``: 0.
    """
    t0 = time.perf_counter()
    config, core = _setup(config, core, precision)
    networks = network_conditions() if networks is None else networks
    obs = tuple(config.obstacles if obstacles is None else obstacles)
    amp = config.q_max if push_amplitude is None else push_amplitude
    operators = {"fig1": sc.fig1_scenario().human, "push": push_operator(amp)}
    hypothesis = prop1_hypothesis(config, obs)
    level_e18 = hypothesis.level_bound
    cases = []
    for net_name, net in networks.items():
        for op_name, human in operators.items():
            scenario = sc.fig1_scenario(network=net, human=human, obstacles=obs)
            run = sc.run_teleop(config, scenario, seed, core=core)
            clear, phi, _ = obstacle_levels(run.log["p"], obs)
            q_max_seen = float(np.max(np.linalg.norm(run.log["q_used"], axis=1)))
            min_clear = float(np.min(clear)) if obs else math.inf
            phi_max = float(np.max(phi))
            checks, judged = prop1_checks(config, hypothesis, min_clear, phi, q_max_seen)
            m = run.metrics
            cases.append(
                _case(
                    f"{net_name} / {op_name}",
                    min_clear,
                    PROP1_CLEARANCE_TOL_M,
                    checks,
                    min_clearance_m=min_clear,
                    phi_max=phi_max,
                    phi_max_onboard=float(np.max(run.log["phi"])),
                    **judged,
                    condition_17_method=hypothesis.method,
                    M_bar=config.M_bar,
                    q_k_max_m=q_max_seen,
                    q_max=config.q_max,
                    min_uav_clearance_m=m["min_uav_clearance_m"],
                    vp_speed_max_m_s=float(np.max(np.linalg.norm(run.log["pdot"], axis=1))),
                    link_timeout_steps=m["link_timeout_steps"],
                    cmd_accepted=m["cmd_accepted"],
                    cmd_sent=m["cmd_sent"],
                    onboard_faults=m["onboard_faults"],
                )
            )
    return _claim(
        "prop1",
        "Prop. 1",
        "bounded q(k) => the VP never enters an obstacle and phi_o <= max(V_p(0), M_bar + F_r) "
        "(errata E18; phi_o <= M_bar as printed does not follow)",
        "min VP clearance to r_in [m] vs 0",
        f"clearance > {PROP1_CLEARANCE_TOL_M:g} m and max phi_o <= max(V_p(0), M_bar + F_r) = "
        f"max(V_p(0), {level_e18:.6g}) (no slack), at every 1 ms tick",
        cases,
        lambda cs: -cs.measured,
        f"the VP stayed outside r_in with phi_o within the E18 level in all {len(cases)} runs "
        f"({len(networks)} network conditions x 2 operators; phi_o <= M_bar = "
        f"{config.M_bar:g} in {sum(bool(c.details['phi_le_M_bar']) for c in cases)})",
        t0,
    )


# ---- Theorem 2.1 ------------------------------------------------------------------------


def theorem2_passivity(
    config: Config | None = None,
    *,
    networks: Mapping[str, sc.NetworkModel] | None = None,
    seed: int = 1,
    core: SimCore | None = None,
    precision: str = "float",
) -> ClaimResult:
    """Theorem 2.1: the master with PSPM is passive; without PSPM it is not.

    Per condition of :func:`network_conditions` (delay up to 0.5 s, 30 % loss, jitter,
    bursts, reordering, duplicates, blackouts), three runs with the same seed: the
    energy-extracting operator (:func:`~quadstep.sim.scenarios.adversarial_scenario`) with
    PSPM, the same with ``ybar = y(k)`` (only ``pspm_off`` differs), and Fig. 1's operator
    with PSPM.  With PSPM ``min_T int_0^T f' q_dot dt >= -(E(0) + E_dev(0))`` (the bound
    ``-c1^2``, :func:`~quadstep.sim.scenarios.teleop_metrics`) must hold, with tolerance
    :data:`PASSIVITY_TOL_J`; without PSPM the bound must be violated (or the run go
    unstable) -- so PSPM is what makes the difference.  Also reported: ``max |q|``,
    ``max |q - ybar|``, ``max |p_dot|`` (bounded by the theorem's second sentence).

    Parameters
    ----------
    config : quadstep.config.Config, optional
        Default ``examples/hummingbird.toml``.
    networks : mapping, optional
        Default :func:`network_conditions`.
    seed : int
        Seed shared by the PSPM-on and -off runs.
    core : SimCore, optional
        Loaded core.
    precision : {"float", "double"}
        Firmware build.

    Returns
    -------
    ClaimResult
        ``measured``: the smallest ``min int f' q_dot - bound`` with PSPM [J]; ``bound``: 0.
    """
    from .core import SimError

    t0 = time.perf_counter()
    config, core = _setup(config, core, precision)
    networks = network_conditions() if networks is None else networks
    cases = []
    for name, net in networks.items():
        runs: dict[str, Any] = {}
        for label, scenario in (
            ("adversarial", sc.adversarial_scenario(network=net)),
            ("adversarial_pspm_off", sc.adversarial_scenario(network=net, pspm_off=True)),
            ("fig1", sc.fig1_scenario(network=net)),
        ):
            try:
                runs[label] = sc.run_teleop(config, scenario, seed, core=core)
            except SimError as exc:  # unstable: the state blew up
                runs[label] = exc
        details: dict[str, Any] = {}
        margins = []
        for label in ("adversarial", "fig1"):
            r = runs[label]
            if isinstance(r, Exception):
                details[label] = {"error": str(r)}
                margins.append(-math.inf)
                continue
            m = r.metrics
            margins.append(m["passivity_min_J"] - m["passivity_bound_J"])
            details[label] = {
                "passivity_min_J": m["passivity_min_J"],
                "passivity_bound_J": m["passivity_bound_J"],
                "pspm_projections": m["pspm_projections"],
                "E_min_J": m["E_min_J"],
                "q_max_m": float(np.max(np.abs(r.log["q"]))),
                "q_minus_ybar_max_m": float(np.max(np.abs(r.log["q"] - r.log["ybar"]))),
                "pdot_max_m_s": float(np.max(np.linalg.norm(r.log["pdot"], axis=1))),
            }
        off = runs["adversarial_pspm_off"]
        if isinstance(off, Exception):
            off_violates, off_ratio = True, math.inf
            details["adversarial_pspm_off"] = {"error": str(off), "unstable": True}
        else:
            m = off.metrics
            off_violates = m["passivity_min_J"] < m["passivity_bound_J"] - PASSIVITY_TOL_J
            off_ratio = m["passivity_min_J"] / m["passivity_bound_J"]
            details["adversarial_pspm_off"] = {
                "passivity_min_J": m["passivity_min_J"],
                "passivity_bound_J": m["passivity_bound_J"],
                "extracted_over_bound": off_ratio,
            }
        margin = min(margins)
        checks = {
            "PSPM on: adversarial >= bound": margins[0] >= -PASSIVITY_TOL_J,
            "PSPM on: fig1 >= bound": margins[1] >= -PASSIVITY_TOL_J,
            "PSPM off: adversarial < bound": off_violates,
        }
        cases.append(_case(name, margin, -PASSIVITY_TOL_J, checks, **details))
    worst_off = min(
        (c.details["adversarial_pspm_off"].get("extracted_over_bound", math.inf) for c in cases),
        default=math.nan,
    )
    return _claim(
        "theorem2_1",
        "Theorem 2.1",
        "PSPM => int_0^T f' q_dot >= -c1^2 for all T; the same runs with ybar = y(k) violate it",
        "min over T of int f' q_dot minus the bound -(E0 + E_dev(0)) [J], PSPM on",
        f"PSPM on: >= -{PASSIVITY_TOL_J:g} J; PSPM off (same seed and settings): strictly "
        f"below the bound (or non-finite)",
        cases,
        lambda cs: -cs.measured,
        f"with PSPM the bound held under all {len(cases)} network conditions; without it the "
        f"same operator extracted at least {worst_off:.1f} x the bound",
        t0,
    )


# ---- Theorem 2.2 ------------------------------------------------------------------------


def _steady_scenario(intent: Sequence[float], obstacles: Any, duration: float) -> Any:
    return sc.fig1_scenario(
        human=sc.HumanModel(
            segments=(
                sc.HumanSegment(0.0, "impedance", (0.0, 0.0, 0.0)),
                sc.HumanSegment(0.5, "impedance", tuple(float(v) for v in intent)),
            )
        ),
        mocap=sc.MocapModel(sigma_x=0.0, sigma_v=0.0, sigma_att=0.0),
        plant=sc.PlantModel(rate_tau=0.03),
        obstacles=obstacles,
        duration=duration,
    )


def theorem2_perception(
    config: Config | None = None,
    *,
    free_intent: Sequence[float] = (0.03, 0.02, 0.0),
    obstacle_intent: Sequence[float] = (0.05, 0.0, 0.0),
    duration: float = 12.0,
    window_s: float = 3.0,
    seed: int = 0,
    core: SimCore | None = None,
    precision: str = "float",
) -> ClaimResult:
    """Theorem 2.2: at steady state the human force is ``K1 x_dot/eta`` or ``K1 grad phi/eta``.

    Two runs over Fig. 1's Internet link with the intended stylus position held constant
    from 0.5 s to the end (``duration``) and the last ``window_s`` averaged: (a) free flight
    (no obstacle, ``free_intent``): ``f -> (K1/eta) x_dot``; (b) pushing north into the
    configured obstacle (``obstacle_intent``): the VP is stopped, ``f -> (K1/eta) dphi/dp``.
    Noise-free mocap and no wind or gust (the theorem's ``q_dot, q_ddot -> 0`` needs a still
    stylus); body-rate lag 30 ms and 10 ms mocap latency kept.  ``x_dot`` is the true UAV
    velocity; ``dphi/dp`` is evaluated at the logged VP position with the symbolic potential
    (:func:`obstacle_levels`), not taken from the firmware.  Steady state is checked
    (``max |q_dot| <`` :data:`STEADY_QDOT_MAX`, ``E(k) > 0``); the other mode's prediction
    is reported (``cross_rel_error``) to show the two are distinguished.

    Parameters
    ----------
    config : quadstep.config.Config, optional
        Default ``examples/hummingbird.toml``.
    free_intent, obstacle_intent : 3-vector
        Intended stylus positions [m].
    duration, window_s : float
        Run length and averaging window at its end [s].
    seed : int
        Network seed.
    core : SimCore, optional
        Loaded core.
    precision : {"float", "double"}
        Firmware build.

    Returns
    -------
    ClaimResult
        ``measured``: the largest ``|f - f_pred| / |f_pred|``; ``bound``: the tolerance.
    """
    t0 = time.perf_counter()
    config, core = _setup(config, core, precision)
    K1 = np.asarray(config.K1, dtype=float)
    eta = config.eta
    cases = []
    for name, intent, obs in (
        ("(a) free flight", free_intent, ()),
        ("(b) stopped by obstacle", obstacle_intent, None),
    ):
        run = sc.run_teleop(config, _steady_scenario(intent, obs, duration), seed, core=core)
        log = run.log
        w = log["t"] >= duration - window_s
        obstacles = tuple(config.obstacles if obs is None else obs)
        f = log["f_h"][w].mean(axis=0)
        velocity = K1 * log["xdot"][w].mean(axis=0) / eta
        _, _, grad = obstacle_levels(log["p"][w], obstacles)
        gradient = K1 * grad.mean(axis=0) / eta
        pred, other = (velocity, gradient) if obs == () else (gradient, velocity)
        err = float(np.linalg.norm(f - pred))
        scale = max(float(np.linalg.norm(pred)), PERCEPTION_ATOL_N)  # no 0/0 off the obstacle
        tol = PERCEPTION_RTOL * scale + PERCEPTION_ATOL_N
        qdot_max = float(np.max(np.abs(log["qdot"][w])))
        E_min = float(np.min(log["E"][w]))
        checks = {
            "steady: max |q_dot| small": qdot_max < STEADY_QDOT_MAX,
            "E(k) > 0": E_min > 0.0,
            "|f - f_pred| <= tol": err <= tol,
        }
        cases.append(
            _case(
                name,
                err / scale,
                tol / scale,
                checks,
                f_N=f,
                f_pred_N=pred,
                error_N=err,
                tolerance_N=tol,
                cross_prediction_N=other,
                cross_rel_error=float(np.linalg.norm(f - other)) / scale,
                qdot_max_m_s=qdot_max,
                E_min_J=E_min,
                x_minus_p_max_m=float(np.max(np.abs(log["x"][w] - log["p"][w]))),
                xdot_minus_pdot_max_m_s=float(np.max(np.abs(log["xdot"][w] - log["pdot"][w]))),
                speed_m_s=float(np.linalg.norm(log["xdot"][w].mean(axis=0))),
                window_s=[float(duration - window_s), float(duration)],
            )
        )
    return _claim(
        "theorem2_2",
        "Theorem 2.2",
        "steady state: f -> (K1/eta) x_dot in free flight, (K1/eta) dphi/dp when stopped",
        "|f - f_pred| / |f_pred| (window means)",
        f"|f - f_pred| <= {PERCEPTION_RTOL:.0%} |f_pred| + {PERCEPTION_ATOL_N * 1e3:g} mN over "
        f"the last {window_s:g} s of a {duration:g} s run with constant intent; steady if "
        f"max |q_dot| < {STEADY_QDOT_MAX:g} m/s; noise-free mocap, no wind or gust",
        cases,
        lambda cs: cs.measured,
        "the human force matched velocity perception in free flight and obstacle perception "
        "against the obstacle",
        t0,
    )


# ---- delta != 0 -------------------------------------------------------------------------


def disturbance_offset(
    config: Config | None = None,
    *,
    wind: Sequence[float] = (0.2, -0.1, 0.15),
    trajectories: Sequence[str] = ("circle", "figure8"),
    duration: float = 12.0,
    core: SimCore | None = None,
    precision: str = "float",
) -> ClaimResult:
    """Constant ``delta``: the error settles at the offset derived for (4)+(7) with ``delta``.

    :func:`quadstep.symbolic.tracking_lyapunov.derive_disturbance_response` gives, per axis,
    ``e_ss = delta (alpha + b/m) / (alpha k + gamma eps)`` (and ``v_e,ss``); each reference is
    flown with a constant wind ``delta = wind`` (no gust, no rate lag, noise-free mocap) and
    the mean of ``e`` over the last quarter compared per axis with it (tolerance
    :data:`DISTURBANCE_OFFSET_RTOL`, :data:`DISTURBANCE_OFFSET_ATOL_M`); ``e_dot`` must have
    settled (``max |e_dot| < 1e-3 m/s``).

    Parameters
    ----------
    config : quadstep.config.Config, optional
        Default ``examples/hummingbird.toml``.
    wind : 3-vector
        ``delta`` [N].
    trajectories : sequence of str
        References.
    duration : float
        [s].
    core : SimCore, optional
        Loaded core.
    precision : {"float", "double"}
        Controller build.

    Returns
    -------
    ClaimResult
        ``measured``: the largest per-axis ``|e_ss - e_pred|`` [m]; ``bound``: its tolerance.
    """
    t0 = time.perf_counter()
    config, core = _setup(config, core, precision)
    z_ss = disturbance_steady_state(config)
    delta = np.asarray(sc._vec3(wind))
    e_pred = z_ss[0] * delta
    ve_pred = z_ss[2] * delta
    tol = DISTURBANCE_OFFSET_RTOL * np.abs(e_pred) + DISTURBANCE_OFFSET_ATOL_M
    cases = []
    for traj in trajectories:
        scenario = sc.TrackScenario(
            trajectory=traj, duration=duration, plant=sc.PlantModel(rate_tau=0.0, wind=wind)
        )
        run = sc.run_track(config, scenario, 0, core=core)
        tail = slice(int(0.75 * len(run.t)), len(run.t))
        e_ss = run.e[tail].mean(axis=0)
        err = np.abs(e_ss - e_pred)
        edot_max = float(np.max(np.abs(run.e_dot[tail])))
        worst = int(np.argmax(err - tol))
        checks = {
            "per-axis |e_ss - e_pred| <= tol": bool(np.all(err <= tol)),
            "settled: max |e_dot| < 1e-3 m/s": edot_max < 1e-3,
        }
        cases.append(
            _case(
                traj,
                err[worst],
                tol[worst],
                checks,
                delta_N=delta,
                e_ss_m=e_ss,
                e_pred_m=e_pred,
                abs_error_m=err,
                tolerance_m=tol,
                e_ss_std_m=run.e[tail].std(axis=0),
                v_e_ss=run.v_e[tail].mean(axis=0),
                v_e_pred=ve_pred,
                e_dot_max_m_s=edot_max,
                offset_per_newton_m_N=float(z_ss[0]),
            )
        )
    return _claim(
        "disturbance_offset",
        "Sec. 3, delta != 0",
        "constant delta: e -> delta (alpha + b/m) / (alpha k + gamma eps) per axis",
        "per-axis |e_ss - e_pred| [m]",
        f"|e_ss - e_pred| <= {DISTURBANCE_OFFSET_RTOL:.0%} |e_pred| + "
        f"{DISTURBANCE_OFFSET_ATOL_M * 1e3:g} mm per axis (last quarter of {duration:g} s); "
        f"noise off, no gust, no rate lag",
        cases,
        lambda cs: cs.measured - cs.bound,
        f"e_ss matched {z_ss[0]:.4f} m/N x delta on every axis and reference",
        t0,
    )


def disturbance_gust_bound(
    config: Config | None = None,
    *,
    wind: Sequence[float] = (0.1, -0.05, 0.05),
    gust_sigma: Sequence[float] = (0.3, 0.3, 0.15),
    trajectories: Sequence[str] = ("circle", "figure8"),
    seeds: Sequence[int] = (0, 1),
    duration: float = 12.0,
    core: SimCore | None = None,
    precision: str = "float",
) -> ClaimResult:
    """Gusts: the tracking error stays within the L1 bound of the linear error system.

    With ``delta(t)`` = wind + gusts (:class:`~quadstep.sim.scenarios.PlantModel`, 8
    sinusoids in 0.1-2 Hz), the error system is ``z_dot = A z + B delta`` (4)+(7) with ``B``
    from :func:`~quadstep.symbolic.tracking_lyapunov.derive_disturbance_response`, so per axis
    ``|e_i(t) - e_i,hom(t)| <= ||g||_1 sup |delta_i|`` (:func:`error_l1_gain`,
    :func:`disturbance_bound`), ``e_hom`` the decay of the initial error (``expm(A t) z(0)``).
    Checked with :data:`GUST_BOUND_RTOL`; also the measured ``e`` against the linear
    prediction driven by the logged ``delta`` (``scipy.signal.lsim``), within
    :data:`GUST_LINEAR_ATOL_M` from :data:`GUST_LINEAR_AFTER_S` on.  No rate lag, noise-free
    mocap.

    Parameters
    ----------
    config : quadstep.config.Config, optional
        Default ``examples/hummingbird.toml``.
    wind, gust_sigma : 3-vector
        [N].
    trajectories : sequence of str
        References.
    seeds : sequence of int
        Gust seeds.
    duration : float
        [s].
    core : SimCore, optional
        Loaded core.
    precision : {"float", "double"}
        Controller build.

    Returns
    -------
    ClaimResult
        ``measured``: the largest ``max |e - e_hom| / bound`` over axes; ``bound``: 1.
    """
    from scipy import signal

    t0 = time.perf_counter()
    config, core = _setup(config, core, precision)
    A, B, _ = _error_system(_gains(config))
    gain = error_l1_gain(config)
    plant = sc.PlantModel(rate_tau=0.0, wind=sc._vec3(wind), gust_sigma=sc._vec3(gust_sigma))
    dmax = disturbance_bound(plant)
    bound = gain * dmax * (1.0 + GUST_BOUND_RTOL) + 1e-4
    sys = signal.StateSpace(A, B[:, None], np.eye(3), np.zeros((3, 1)))
    cases = []
    for traj in trajectories:
        for seed in seeds:
            scenario = sc.TrackScenario(trajectory=traj, duration=duration, plant=plant)
            run = sc.run_track(config, scenario, seed, core=core)
            t = run.t - run.t[0]
            delta = run.log["delta"]
            forced = np.empty_like(run.e)
            linear = np.empty_like(run.e)
            for i in range(3):
                z0 = np.array([run.e[0, i], run.e_dot[0, i], run.v_e[0, i]])
                _, y_full, _ = signal.lsim(sys, delta[:, i], t, X0=z0)
                _, y_hom, _ = signal.lsim(sys, np.zeros_like(t), t, X0=z0)
                linear[:, i] = y_full[:, 0]
                forced[:, i] = run.e[:, i] - y_hom[:, 0]
            peak = np.max(np.abs(forced), axis=0)
            ratio = peak / bound
            dev = np.max(np.abs(run.e - linear), axis=1)
            lin_err = float(np.max(dev[t >= GUST_LINEAR_AFTER_S]))
            checks = {
                "|e - e_hom| <= ||g||_1 sup|delta|": bool(np.all(peak <= bound)),
                "e ~ linear prediction": lin_err <= GUST_LINEAR_ATOL_M,
                "finite": bool(np.all(np.isfinite(run.e))),
            }
            cases.append(
                _case(
                    f"{traj} seed {seed}",
                    float(np.max(ratio)),
                    1.0,
                    checks,
                    forced_peak_m=peak,
                    bound_m=bound,
                    l1_gain_m_N=gain,
                    delta_sup_bound_N=dmax,
                    delta_sup_seen_N=np.max(np.abs(delta), axis=0),
                    max_abs_error_m=np.max(np.abs(run.e), axis=0),
                    linear_prediction_max_dev_m=lin_err,
                    linear_prediction_max_dev_whole_run_m=float(np.max(dev)),
                    lambda_min_N=run.metrics["lambda_min_N"],
                )
            )
    return _claim(
        "disturbance_gusts",
        "Sec. 3, delta != 0",
        "gusts: |e - e_hom| <= ||g||_1 sup|delta| per axis (bounded tracking)",
        "max over axes of max_t |e - e_hom| / bound",
        f"<= (1 + {GUST_BOUND_RTOL:.0%}) ||g||_1 sup|delta_i| + 0.1 mm per axis, "
        f"||g||_1 = {gain:.4f} m/N, sup|delta| <= {np.round(dmax, 3).tolist()} N; "
        f"e within {GUST_LINEAR_ATOL_M * 1e3:g} mm of the linear prediction for t >= "
        f"{GUST_LINEAR_AFTER_S:g} s",
        cases,
        lambda cs: cs.measured,
        f"the error stayed within the L1 bound ({np.round(gain * dmax, 4).tolist()} m) and "
        f"followed the linear error system driven by delta",
        t0,
    )


# ---- all --------------------------------------------------------------------------------


def all_claims(
    config: Config | None = None,
    *,
    core: SimCore | None = None,
    precision: str = "float",
) -> list[ClaimResult]:
    """Run every claim check with its defaults.

    Parameters
    ----------
    config : quadstep.config.Config, optional
        Default ``examples/hummingbird.toml``.
    core : SimCore, optional
        Loaded core.
    precision : {"float", "double"}
        Build.

    Returns
    -------
    list of ClaimResult
        Theorem 1, Prop. 1, Theorem 2.1, Theorem 2.2, the constant-wind offset, the gust
        bound.
    """
    config, core = _setup(config, core, precision)
    kw: dict[str, Any] = {"core": core, "precision": precision}
    return [
        theorem1_tracking(config, **kw),
        prop1_obstacle_avoidance(config, **kw),
        theorem2_passivity(config, **kw),
        theorem2_perception(config, **kw),
        disturbance_offset(config, **kw),
        disturbance_gust_bound(config, **kw),
    ]
