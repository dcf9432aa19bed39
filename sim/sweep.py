"""A seeded Monte-Carlo sweep of network and disturbance conditions (``quadstep sim sweep``).

Run ``i`` of a sweep with seed ``S`` draws its conditions from child ``i`` of
``numpy.random.SeedSequence(S)`` (:func:`draw_cases`), independently in each direction of
the link: delay 0-0.5 s, jitter 0-0.1 s, loss 0-30 %, Gilbert-Elliott bursts (half the
runs), duplication 0-5 %, reordering 0-20 % by 0-0.1 s, a blackout of 0.2-1.5 s (half the
runs); wind 0-0.3 N horizontal and 0-0.1 N vertical, gusts 0-0.3 N RMS; the operator's push
towards the obstacle 3-12 cm (``q_max``).  Each run is three simulations with the same seed
(:func:`run_case`):

* Fig. 1's scenario with those conditions (PSPM on);
* the energy-extracting operator (:func:`~quadstep.sim.scenarios.adversarial_scenario`)
  over the same link, PSPM on;
* the same with PSPM off (the control experiment of Theorem 2.1).

and is judged on the claims of :data:`SWEEP_CLAIMS`: Prop. 1 (the VP outside every
``r_in``, ``phi_o`` within the level of errata E18), Theorem 2.1 (passivity with PSPM, both
runs), bounded tracking (``max |x - p| <=`` :func:`quadstep.sim.claims.tracking_error_bound`),
Theorem 1's ``lambda >= 0.5 m g``, no NaN and no onboard fault; and, for information, whether
the PSPM-off run violated the bound.  Runs are spread over worker processes (each loads the
cached core once); :func:`run_sweep` returns the counts and the per-run metrics, which the
CLI prints as a table and saves as JSON.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from quadstep.config import Config

from . import claims, network
from . import scenarios as sc
from .core import SimCore, SimError, load_core

if TYPE_CHECKING:
    from quadstep.symbolic.conditions import Prop1Result

__all__ = [
    "SWEEP_CLAIMS",
    "SweepCase",
    "draw_cases",
    "failed_runs",
    "format_table",
    "run_case",
    "run_sweep",
    "write_json",
]

SCHEMA = "quadstep.sim.sweep/1"

SWEEP_CLAIMS: dict[str, tuple[str, str, bool]] = {
    "prop1": ("(17), VP outside r_in, phi_o <= max(V_p(0), M_bar + F_r) (E18)", "Prop. 1", True),
    "passivity": ("int f'qdot >= -(E0+E_dev0), PSPM on", "Theorem 2.1", True),
    "bounded_tracking": ("max |x - p| <= L1 bound + 0.1 m", "Sec. 3, delta", True),
    "thrust_positive": ("lambda >= 0.5 m g", "Theorem 1", True),
    "no_nan_fault": ("finite, no onboard fault / invalid law", "-", True),
    "pspm_off_violates": ("control: PSPM off violates the bound", "Theorem 2.1", False),
}
"""Claim key -> (label, paper result, counts for the exit status)."""


@dataclass(frozen=True)
class SweepCase:
    """The conditions of one sweep run.

    Attributes
    ----------
    index : int
        Position in the sweep.
    seed : int
        Simulation seed (network schedules, gusts, mocap noise) of its three runs.
    uplink, downlink : LinkModel
        Master -> onboard and onboard -> master impairments.
    wind, gust_sigma : 3-vector
        Constant disturbance [N] and gust RMS [N].
    push : float
        The operator's push towards the obstacle [m] (Fig. 1's is 0.05).
    """

    index: int
    seed: int
    uplink: network.LinkModel
    downlink: network.LinkModel
    wind: tuple[float, float, float]
    gust_sigma: tuple[float, float, float]
    push: float

    def network(self) -> sc.NetworkModel:
        """Both directions as a :class:`~quadstep.sim.scenarios.NetworkModel`."""
        return sc.NetworkModel(uplink=self.uplink, downlink=self.downlink)

    def plant(self) -> sc.PlantModel:
        """Fig. 1's plant (30 ms rate lag) with this run's wind and gusts."""
        return sc.PlantModel(rate_tau=0.03, wind=self.wind, gust_sigma=self.gust_sigma)

    def human(self) -> sc.HumanModel:
        """Fig. 1's operator with the first push (towards the obstacle) scaled to ``push``."""
        segs = list(sc.fig1_scenario().human.segments)
        segs[1] = sc.HumanSegment(segs[1].t, segs[1].mode, (self.push, 0.0, 0.0))
        return sc.HumanModel(segments=tuple(segs))

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable parameters."""
        return claims._jsonable(asdict(self))


def _link(rng: np.random.Generator, duration: float) -> network.LinkModel:
    bursty = rng.random() < 0.5
    blackouts: tuple[tuple[float, float], ...] = ()
    if rng.random() < 0.5:
        start = float(rng.uniform(1.0, duration - 2.0))
        blackouts = ((start, start + float(rng.uniform(0.2, 1.5))),)
    return network.LinkModel(
        delay=float(rng.uniform(0.0, 0.5)),
        jitter=float(rng.uniform(0.0, 0.1)),
        loss=float(rng.uniform(0.0, 0.3)),
        burst_enter=float(rng.uniform(0.005, 0.03)) if bursty else 0.0,
        burst_exit=float(rng.uniform(0.1, 0.5)),
        burst_loss=float(rng.uniform(0.5, 1.0)),
        duplicate=float(rng.uniform(0.0, 0.05)),
        reorder=float(rng.uniform(0.0, 0.2)),
        reorder_delay=float(rng.uniform(0.0, 0.1)),
        blackouts=blackouts,
    )


def draw_cases(n_runs: int, seed: int = 0, q_max: float = 0.12) -> list[SweepCase]:
    """The sweep's conditions, reproducible from ``seed``.

    Parameters
    ----------
    n_runs : int
        Number of runs.
    seed : int
        Root of :class:`numpy.random.SeedSequence`; run ``i`` uses child ``i``.
    q_max : float
        Upper end of the push [m] (the configuration's ``q_max``: Prop. 1's bounded q(k)).

    Returns
    -------
    list of SweepCase
        One per run.
    """
    cases = []
    for i, child in enumerate(np.random.SeedSequence(seed).spawn(n_runs)):
        rng = np.random.default_rng(child)
        heading = rng.uniform(0.0, 2.0 * np.pi)
        w = rng.uniform(0.0, 0.3)
        wind = (w * math.cos(heading), w * math.sin(heading), float(rng.uniform(-0.1, 0.1)))
        g = rng.uniform(0.0, 0.3)
        cases.append(
            SweepCase(
                index=i,
                seed=int(child.generate_state(1, np.uint32)[0]),
                uplink=_link(rng, 15.0),
                downlink=_link(rng, 15.0),
                wind=(float(wind[0]), float(wind[1]), float(wind[2])),
                gust_sigma=(float(g), float(g), float(g / 2.0)),
                push=float(rng.uniform(0.03, q_max)),
            )
        )
    return cases


STATE_CHANNELS = (
    *("x", "xdot", "R", "lam", "w", "v_e", "p", "pdot", "phi", "y"),
    *("q", "qdot", "f_h", "tau", "ybar", "E", "work"),
)
"""Log channels that must stay finite (``vp_clear`` is ``inf`` without obstacles)."""


def _finite(log: dict[str, np.ndarray]) -> bool:
    return all(bool(np.all(np.isfinite(log[k]))) for k in STATE_CHANNELS)


def _summary(run: sc.TeleopRun) -> dict[str, Any]:
    keep = (
        "tracking_rms_m",
        "tracking_max_m",
        "min_obstacle_clearance_m",
        "min_uav_clearance_m",
        "passivity_min_J",
        "passivity_bound_J",
        "passivity_holds",
        "lambda_min_N",
        "lambda_max_N",
        "E_min_J",
        "pspm_projections",
        "perception_rel",
        "cmd_sent",
        "cmd_accepted",
        "cmd_stale",
        "fb_sent",
        "fb_accepted",
        "fb_stale",
        "onboard_faults",
        "law_invalid_steps",
        "link_timeout_steps",
        "tau_saturated_ticks",
        "onboard_flags_seen",
        "wall_s",
    )
    return {k: run.metrics[k] for k in keep}


def run_case(
    case: SweepCase,
    config: Config,
    core: SimCore,
    l1_gain: float | None = None,
    prop1: Prop1Result | None = None,
) -> dict[str, Any]:
    """Run the three simulations of one sweep case and judge its claims.

    Parameters
    ----------
    case : SweepCase
        Conditions.
    config : quadstep.config.Config
        Configuration.
    core : SimCore
        Loaded core.
    l1_gain : float, optional
        :func:`quadstep.sim.claims.error_l1_gain` of ``config`` (computed if omitted; a
        SymPy derivation of about 2 s, so the sweep passes it in).
    prop1 : Prop1Result, optional
        :func:`quadstep.sim.claims.prop1_hypothesis` of ``config`` (computed if omitted;
        SymPy as well, passed in by the sweep).

    Returns
    -------
    dict
        ``index``, ``seed``, ``params`` (:meth:`SweepCase.describe`), ``metrics`` (per
        simulation: ``fig1``, ``adversarial``, ``adversarial_pspm_off``, or ``error``),
        ``derived`` (clearance and ``phi_o`` recomputed from the VP path, the tracking bound)
        and ``claims`` (key of :data:`SWEEP_CLAIMS` -> bool).
    """
    t0 = time.perf_counter()
    net = case.network()
    specs = {
        "fig1": sc.fig1_scenario(network=net, plant=case.plant(), human=case.human()),
        "adversarial": sc.adversarial_scenario(network=net),
        "adversarial_pspm_off": sc.adversarial_scenario(network=net, pspm_off=True),
    }
    runs: dict[str, sc.TeleopRun | None] = {}
    metrics: dict[str, Any] = {}
    for name, scenario in specs.items():
        try:
            run = sc.run_teleop(config, scenario, case.seed, core=core)
        except SimError as exc:
            runs[name] = None
            metrics[name] = {"error": str(exc)}
            continue
        runs[name] = run
        metrics[name] = _summary(run)
        metrics[name]["finite"] = _finite(run.log)
    derived: dict[str, Any] = {}
    fig1, adv, off = runs["fig1"], runs["adversarial"], runs["adversarial_pspm_off"]
    prop1_holds = False  # the verdict; ``prop1`` is the evaluation of (17) passed in
    tracking = False
    if fig1 is not None:
        clear, phi, _ = claims.obstacle_levels(fig1.log["p"], config.obstacles)
        q_k = float(np.max(np.linalg.norm(fig1.log["q_used"], axis=1)))
        bound = claims.tracking_error_bound(config, case.plant(), l1_gain=l1_gain)
        derived = {
            "min_clearance_m": float(np.min(clear)) if config.obstacles else None,
            "phi_max": float(np.max(phi)),
            "q_k_max_m": q_k,
            "tracking_bound_m": bound,
        }
        checks, judged = claims.prop1_checks(
            config,
            prop1 or claims.prop1_hypothesis(config),  # (17), as check-gains evaluates it
            float(np.min(clear)) if config.obstacles else math.inf,
            phi,
            q_k,
        )
        derived.update(judged)
        prop1_holds = all(checks.values())
        tracking = bool(fig1.metrics["tracking_max_m"] <= bound)
    on_runs = [r for r in (fig1, adv) if r is not None]
    complete = fig1 is not None and adv is not None
    eps_lambda = claims.EPS_LAMBDA_FRACTION * config.m * config.g
    verdict = {
        "prop1": prop1_holds,
        "passivity": complete
        and all(
            r.metrics["passivity_min_J"] >= r.metrics["passivity_bound_J"] - claims.PASSIVITY_TOL_J
            for r in on_runs
        ),
        "bounded_tracking": tracking,
        "thrust_positive": complete
        and all(r.metrics["lambda_min_N"] >= eps_lambda for r in on_runs),
        "no_nan_fault": complete
        and all(
            metrics[n]["finite"]
            and metrics[n]["onboard_faults"] == 0
            and metrics[n]["law_invalid_steps"] == 0
            for n in ("fig1", "adversarial")
        ),
        # an errored PSPM-off run shows nothing (errored_runs reports it): not a violation
        "pspm_off_violates": off is not None
        and off.metrics["passivity_min_J"] < off.metrics["passivity_bound_J"],
    }
    return {
        "index": case.index,
        "seed": case.seed,
        "params": case.describe(),
        "metrics": metrics,
        "derived": derived,
        "claims": {k: bool(v) for k, v in verdict.items()},
        "wall_s": time.perf_counter() - t0,
    }


# ---- workers ----------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _init_worker(config: Config, precision: str, l1_gain: float, prop1: Prop1Result) -> None:
    """Process initializer: load the (cached) core once per worker."""
    _WORKER["config"] = config
    _WORKER["core"] = load_core(precision)
    _WORKER["l1_gain"] = l1_gain
    _WORKER["prop1"] = prop1
    claims.obstacle_levels(np.zeros((1, 3)), config.obstacles)  # lambdify the potential once


def _work(case: SweepCase) -> dict[str, Any]:
    return run_case(case, _WORKER["config"], _WORKER["core"], _WORKER["l1_gain"], _WORKER["prop1"])


def _as_completed(futures: Sequence[cf.Future[Any]]) -> Iterator[Any]:
    """The futures' results as they complete.  The first exception (a worker's bug, a
    KeyboardInterrupt) cancels the cases not started before it propagates: the pool's
    shutdown would otherwise run every one of them first, minutes later."""
    try:
        for fut in cf.as_completed(futures):
            yield fut.result()
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise


def _progress(stream: IO[str] | None, done: int, total: int, t0: float) -> None:
    if stream is None:
        return
    width = 30
    fill = int(round(width * done / max(total, 1)))
    bar = "#" * fill + "." * (width - fill)
    text = f"sweep [{bar}] {done}/{total} runs  {time.perf_counter() - t0:6.1f} s"
    if getattr(stream, "isatty", lambda: False)():
        stream.write("\r" + text + ("\n" if done == total else ""))
    else:
        stream.write(text + "\n")
    stream.flush()


def run_sweep(
    n_runs: int,
    *,
    jobs: int | None = None,
    seed: int = 0,
    config: Config | None = None,
    precision: str = "float",
    progress: bool | IO[str] = True,
) -> dict[str, Any]:
    """Run a sweep in parallel processes.

    Parameters
    ----------
    n_runs : int
        Number of runs (>= 1).
    jobs : int, optional
        Worker processes (default ``os.cpu_count()``); 1 runs in this process.
    seed : int
        Sweep seed (:func:`draw_cases`).
    config : quadstep.config.Config, optional
        Default ``examples/hummingbird.toml``.
    precision : {"float", "double"}
        Firmware build.
    progress : bool or text stream
        Progress bar on ``sys.stderr`` (``True``, resolved at call time), none (``False``)
        or on the given stream.

    Returns
    -------
    dict
        ``schema``, ``runs_requested``, ``seed``, ``jobs``, ``precision``, ``config``,
        ``wall_s``, ``claims`` (key -> ``label``, ``reference``, ``held``, ``failed``,
        ``runs``, ``counts_for_exit``), ``all_held`` (every claim that counts held in every
        run) and ``runs`` (per run, :func:`run_case`, sorted by index).
    """
    if n_runs < 1:
        raise ValueError(f"--runs must be >= 1, got {n_runs}")
    if config is None:
        from .experiments import default_config

        config = default_config()
    jobs = max(1, min(jobs or os.cpu_count() or 1, n_runs))
    cases = draw_cases(n_runs, seed, config.q_max)
    load_core(precision)  # build once here, so that workers only load the cached module
    l1_gain = claims.error_l1_gain(config)  # SymPy: once, not per worker
    prop1 = claims.prop1_hypothesis(config)  # SymPy too
    stream = sys.stderr if progress is True else (progress or None)
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []
    _progress(stream, 0, n_runs, t0)
    if jobs == 1:
        core = load_core(precision)
        for case in cases:
            results.append(run_case(case, config, core, l1_gain, prop1))
            _progress(stream, len(results), n_runs, t0)
    else:
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(
            max_workers=jobs,
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(config, precision, l1_gain, prop1),
        ) as pool:
            futures = [pool.submit(_work, case) for case in cases]
            for result in _as_completed(futures):
                results.append(result)
                _progress(stream, len(results), n_runs, t0)
    results.sort(key=lambda r: r["index"])
    table = {}
    for key, (label, ref, counts) in SWEEP_CLAIMS.items():
        held = sum(1 for r in results if r["claims"][key])
        table[key] = {
            "label": label,
            "reference": ref,
            "held": held,
            "failed": n_runs - held,
            "runs": n_runs,
            "counts_for_exit": counts,
        }
    return {
        "schema": SCHEMA,
        "runs_requested": n_runs,
        "seed": seed,
        "jobs": jobs,
        "precision": precision,
        "config": config.source,
        "wall_s": time.perf_counter() - t0,
        "claims": table,
        "all_held": all(v["failed"] == 0 for v in table.values() if v["counts_for_exit"]),
        "runs": results,
    }


def format_table(result: dict[str, Any]) -> str:
    """The claim table of a sweep as text.

    Parameters
    ----------
    result : dict
        :func:`run_sweep`'s return value.

    Returns
    -------
    str
        One line per claim (held / runs), ending in a newline.
    """
    n = result["runs_requested"]
    lines = [
        f"sweep: {n} runs, seed {result['seed']}, {result['jobs']} jobs, "
        f"{result['precision']} firmware, {result['wall_s']:.1f} s",
        f"  {'claim':42s} {'paper':14s} held / runs",
    ]
    for row in result["claims"].values():
        note = "" if row["counts_for_exit"] else "  (control experiment)"
        lines.append(f"  {row['label']:42s} {row['reference']:14s} {row['held']:4d} / {n}{note}")
    return "\n".join(lines) + "\n"


def write_json(result: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Save a sweep (table and per-run metrics) as JSON (non-finite numbers as ``null``).

    Parameters
    ----------
    result : dict
        :func:`run_sweep`'s return value.
    path : path-like
        Output file (parent directories are created).

    Returns
    -------
    pathlib.Path
        The file written.
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(claims._jsonable(result), indent=1, allow_nan=False) + "\n")
    return out


def errored_runs(result: dict[str, Any]) -> list[tuple[int, str, str]]:
    """``(index, scenario, error)`` of the runs whose simulation itself failed (a
    :class:`~quadstep.sim.core.SimError`: no claim could be judged on that scenario)."""
    return [
        (r["index"], name, m["error"])
        for r in result["runs"]
        for name, m in r["metrics"].items()
        if "error" in m
    ]


def failed_runs(result: dict[str, Any]) -> list[tuple[int, Sequence[str]]]:
    """``(index, failed claim keys)`` of the runs where a claim that counts failed."""
    counted = [k for k, (_, _, c) in SWEEP_CLAIMS.items() if c]
    out = []
    for r in result["runs"]:
        bad = [k for k in counted if not r["claims"][k]]
        if bad:
            out.append((r["index"], bad))
    return out
