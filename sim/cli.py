"""``quadstep sim ...``: the software-in-the-loop experiments from the command line.

Subcommands::

    quadstep sim fig1 --out DIR [--config F] [--seed S] [--precision float|double] [--pspm-off]
    quadstep sim track --trajectory circle|figure8 [--out DIR] [--config F] [--seed S]
    quadstep sim adversarial [--out DIR] [--config F] [--seed S] [--push M]
    quadstep sim sweep --runs N [--jobs J] [--out FILE.json] [--seed S] [--config F]

The lead wires it into ``quadstep.cli`` with :func:`add_arguments` (on the top-level
subparsers) and :func:`run`; ``python -m quadstep.sim`` runs it standalone (:func:`main`).

Exit codes: 0 the run completed and its sanity checks hold (fig1: the VP never inside
``r_in``, ``int f_h' q_dot >= -(E0 + E_dev(0))``, no onboard fault, lambda > 0; track: the
measured V2 decay rate at least the guaranteed one; adversarial: the bound holds with PSPM;
sweep: every claim of :data:`quadstep.sim.sweep.SWEEP_CLAIMS` that counts held in every run);
1 a sanity check failed (named on stderr); 2 an unreadable configuration, a scenario the
simulation refuses (:class:`quadstep.sim.scenarios.ScenarioError`, e.g. ``[master] rate_hz``,
the tick rate, not a multiple of the 200 Hz control and 100 Hz command rates), an ``--out``
that cannot take the output (checked before the run) or a failed run.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from ..argtypes import SEED, finite_float, int_at_least, output_problem

__all__ = ["add_arguments", "main", "run"]


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config", default=None, help="TOML configuration (default examples/hummingbird.toml)"
    )
    p.add_argument("--seed", type=SEED, default=0, help="network, gust and mocap seed (>= 0)")
    p.add_argument(
        "--precision",
        choices=("float", "double"),
        default="float",
        help="firmware build (float: the flight build)",
    )


_positive_int = int_at_least(1)


#: Shortest ``sim track --duration`` [s]: the rate fit needs a few dozen control periods.
MIN_TRACK_DURATION_S = 0.5


_track_duration = finite_float(
    MIN_TRACK_DURATION_S, unit=" s", note=" (the rate fit needs a few dozen control periods)"
)


def add_arguments(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``sim`` command (with its subcommands) to ``subparsers``.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level ``add_subparsers()`` object of ``quadstep``.

    Returns
    -------
    argparse.ArgumentParser
        The ``sim`` parser (its default ``func`` is :func:`run`).
    """
    sim = subparsers.add_parser(
        "sim",
        help="software-in-the-loop closed loop (Fig. 1, Theorem 1, passivity attack)",
        description=__doc__.splitlines()[0],
    )
    sub = sim.add_subparsers(dest="sim_command", required=True)

    p = sub.add_parser("fig1", help="the paper's Fig. 1 teleoperation experiment")
    p.add_argument("--out", required=True, help="output directory (PNGs, CSV, metrics.json)")
    p.add_argument("--pspm-off", action="store_true", help="ybar = y(k): no PSPM")
    _common(p)

    p = sub.add_parser("track", help="Theorem 1: tracking convergence rate")
    p.add_argument("--trajectory", choices=("circle", "figure8"), default="circle")
    p.add_argument("--out", default=None, help="output directory (optional)")
    p.add_argument(
        "--duration", type=_track_duration, default=10.0, help=f"[s], >= {MIN_TRACK_DURATION_S:g}"
    )
    _common(p)

    p = sub.add_parser(
        "adversarial", help="energy-extracting operator, PSPM on and off (Theorem 2.1)"
    )
    p.add_argument("--out", default=None, help="output directory (optional)")
    p.add_argument(
        "--push", type=finite_float(0.0), default=0.0, help="scripted push amplitude [m], >= 0"
    )
    _common(p)

    p = sub.add_parser(
        "sweep",
        help="seeded network/disturbance sweep in parallel; table of the claims that held",
    )
    p.add_argument("--runs", type=_positive_int, required=True, help="number of runs N")
    p.add_argument(
        "--jobs", type=_positive_int, default=None, help="worker processes (default: CPUs)"
    )
    p.add_argument("--out", default=None, help="JSON file for the table and per-run metrics")
    _common(p)

    sim.set_defaults(func=run)
    return sim


def _load_config(args: argparse.Namespace) -> Any:
    from quadstep.config import ConfigError

    from .experiments import default_config

    try:
        return default_config(args.config)
    except ConfigError as exc:
        print(f"quadstep sim: {exc}", file=sys.stderr)
        return None


def _fig1_failures(m: dict[str, Any], tracking_bound: float | None = None) -> list[str]:
    """What makes a Fig. 1 run a failure: the paper's claims for it (collision avoidance,
    passivity, no fault, positive thrust), Theorem 1's hypothesis that (7) holds (no thrust
    or rate saturation) and the sweep's tracking bound (``tracking_bound``, [m])."""
    bad = []
    clear = m["min_obstacle_clearance_m"]
    if clear is not None and not clear > 0.0:
        bad.append(f"the VP reached r_in (min clearance {clear:.4f} m)")
    if not m["passivity_holds"] and not m["pspm_off"]:
        bad.append(
            f"passivity: min int f'qdot = {m['passivity_min_J']:.4f} J < bound "
            f"{m['passivity_bound_J']:.4f} J"
        )
    if m["onboard_faults"]:
        bad.append(f"{m['onboard_faults']} onboard steps took the fault path")
    if not m["lambda_min_N"] > 0.0:
        bad.append(f"thrust reached {m['lambda_min_N']:.3f} N")
    if m["law_invalid_steps"]:
        bad.append(
            f"(7) did not hold on {m['law_invalid_steps']} of {m['onboard_steps']} onboard steps "
            "(thrust or body-rate limits saturated: Theorem 1 does not apply)"
        )
    if tracking_bound is not None and not m["tracking_max_m"] <= tracking_bound:
        bad.append(
            f"tracking: max |x - p| = {m['tracking_max_m']:.4f} m above the bound "
            f"{tracking_bound:.4f} m (the sweep's bounded_tracking: L1 bound + allowance)"
        )
    return bad


def _print(pairs: Sequence[tuple[str, Any]]) -> None:
    for key, value in pairs:
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        print(f"  {key:28s} {text}")


def _run_fig1(args: argparse.Namespace) -> int:
    from .experiments import run_fig1

    config = _load_config(args)
    if config is None:
        return 2
    run = run_fig1(
        config, args.seed, out=args.out, precision=args.precision, pspm_off=args.pspm_off
    )
    m = run.metrics
    print(f"fig1 ({args.precision} firmware, seed {args.seed}) -> {args.out}")
    _print(
        [
            (k, m[k])
            for k in (
                "tracking_rms_m",
                "min_obstacle_clearance_m",
                "min_uav_clearance_m",
                "passivity_min_J",
                "passivity_bound_J",
                "lambda_min_N",
                "pspm_projections",
                "cmd_stale",
                "fb_stale",
                "realtime_factor",
            )
        ]
    )
    from .claims import tracking_error_bound

    bad = _fig1_failures(m, tracking_error_bound(config, run.scenario.plant))
    for b in bad:
        print(f"quadstep sim fig1: {b}", file=sys.stderr)
    return 1 if bad else 0


def _run_track(args: argparse.Namespace) -> int:
    from .experiments import run_tracking

    config = _load_config(args)
    if config is None:
        return 2
    run = run_tracking(
        config,
        args.trajectory,
        args.seed,
        out=args.out,
        precision=args.precision,
        duration=args.duration,
    )
    m = run.metrics
    print(f"track {args.trajectory} ({args.precision} controller)")
    _print(
        [
            (k, m[k])
            for k in (
                "measured_rate_V2",
                "guaranteed_rate_V2",
                "eigen_rate_V2",
                "min_rate_V2",
                "slowest_eigenvalue",
                "fit_window_s",
                "initial_error_m",
                "final_error_m",
                "lambda_min_N",
                "realtime_factor",
            )
        ]
    )
    if not m["bound_holds"]:
        print(
            f"quadstep sim track: V2 decayed slower than guaranteed somewhere: min rate "
            f"{m['min_rate_V2']:.4f} < c = {m['guaranteed_rate_V2']:.4f}",
            file=sys.stderr,
        )
        return 1
    return 0


def _run_adversarial(args: argparse.Namespace) -> int:
    from .experiments import run_adversarial

    config = _load_config(args)
    if config is None:
        return 2
    runs = run_adversarial(
        config, args.seed, out=args.out, precision=args.precision, push_amplitude=args.push
    )
    for name, run in runs.items():
        m = run.metrics
        print(name)
        # with PSPM off the master still runs PSPM in the shadow (ybar = y(k) is applied):
        # its counts say what PSPM would have done, not what was applied
        shadow = " (shadow)" if m["pspm_off"] else ""
        _print(
            [
                ("passivity_min_J", m["passivity_min_J"]),
                ("passivity_bound_J", m["passivity_bound_J"]),
                ("passivity_holds", m["passivity_holds"]),
                (f"pspm_projections{shadow}", m["pspm_projections"]),
                (f"E_min_J{shadow}", m["E_min_J"]),
            ]
        )
    if not runs["pspm_on"].metrics["passivity_holds"]:
        print("quadstep sim adversarial: the bound fails with PSPM on", file=sys.stderr)
        return 1
    return 0


def _run_sweep(args: argparse.Namespace) -> int:
    from .sweep import errored_runs, failed_runs, format_table, run_sweep, write_json

    config = _load_config(args)
    if config is None:
        return 2
    result = run_sweep(
        args.runs, jobs=args.jobs, seed=args.seed, config=config, precision=args.precision
    )
    sys.stdout.write(format_table(result))
    if args.out is not None:
        print(f"  -> {write_json(result, args.out)}")
    bad = failed_runs(result)
    for index, keys in bad:
        print(f"quadstep sim sweep: run {index} failed: {', '.join(keys)}", file=sys.stderr)
    errors = errored_runs(result)
    for index, scenario, error in errors:
        print(f"quadstep sim sweep: run {index} ({scenario}) did not run: {error}", file=sys.stderr)
    return 2 if errors else 1 if bad else 0


def run(args: argparse.Namespace) -> int:
    """Execute a parsed ``quadstep sim ...`` command.

    Parameters
    ----------
    args : argparse.Namespace
        From a parser built with :func:`add_arguments`.

    Returns
    -------
    int
        Exit code (0 ok, 1 a sanity check failed, 2 unreadable configuration, a scenario
        the simulation refuses (e.g. ``[master] rate_hz`` not a multiple of the control and
        command rates), unwritable ``--out`` or a failed run).
    """
    from ..codegen.firmware_bindings import FirmwareError
    from .core import SimError
    from .scenarios import ScenarioError

    handlers = {
        "fig1": _run_fig1,
        "track": _run_track,
        "adversarial": _run_adversarial,
        "sweep": _run_sweep,
    }
    out = getattr(args, "out", None)
    if out is not None:  # before the run: a run of minutes must not end in a write error
        problem = output_problem(out, is_file=args.sim_command == "sweep")
        if problem:
            print(f"quadstep sim {args.sim_command}: --out {out}: {problem}", file=sys.stderr)
            return 2
    try:
        return handlers[args.sim_command](args)
    except (SimError, FirmwareError, ScenarioError) as exc:  # a failed run, or input refused
        print(f"quadstep sim {args.sim_command}: {exc}{_gain_detail(args, exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # the output could still fail (disk full, removed meanwhile)
        print(f"quadstep sim {args.sim_command}: writing the output: {exc}", file=sys.stderr)
        return 2


def _gain_detail(args: argparse.Namespace, exc: Exception) -> str:
    """For an onboard init that refused the gains: check-gains' words for why (the firmware
    names only the condition's index)."""
    from .core import SimError
    from .scenarios import GainError

    if not (isinstance(exc, SimError) and exc.status == -2) and not isinstance(exc, GainError):
        return ""
    from quadstep.check import gain_failure_detail

    from .experiments import default_config

    try:
        config = default_config(args.config)
    except Exception:  # noqa: BLE001 - the detail is a courtesy; the error stands without it
        return ""
    return gain_failure_detail(config, "\n  ")


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone entry point: ``python -m quadstep.sim [fig1|track|adversarial|sweep] ...``."""
    parser = argparse.ArgumentParser(prog="quadstep")
    add_arguments(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["sim", *(argv if argv is not None else sys.argv[1:])])
    return int(args.func(args))
