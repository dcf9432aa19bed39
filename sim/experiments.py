"""The named experiments: Fig. 1, the passivity attack and Theorem 1's tracking.

Each function runs one scenario (a seed and any scenario field can be varied, so a sweep
can call it in a loop and read ``.metrics``) and optionally writes its figures, CSV and
``metrics.json`` into a directory.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from quadstep.config import Config, load

from . import scenarios as sc
from .core import REPO_CONFIG

__all__ = ["default_config", "run_adversarial", "run_fig1", "run_tracking"]


def default_config(path: str | Path | None = None) -> Config:
    """``path`` loaded with :func:`quadstep.config.load`, default ``examples/hummingbird.toml``."""
    return load(Path(path) if path is not None else REPO_CONFIG)


def run_fig1(
    config: Config | None = None,
    seed: int = 0,
    *,
    out: str | Path | None = None,
    precision: str = "float",
    **changes: Any,
) -> sc.TeleopRun:
    """Fig. 1 (:func:`quadstep.sim.scenarios.fig1_scenario`), optionally written to ``out``.

    Parameters
    ----------
    config : quadstep.config.Config, optional
        Default :func:`default_config`.
    seed : int
        Network, gust and mocap seed.
    out : path-like, optional
        Directory for ``fig1_*.png``, ``fig1_signals.csv`` and ``metrics.json``.
    precision : {"float", "double"}
        Firmware build.
    **changes
        :class:`~quadstep.sim.scenarios.TeleopScenario` fields (``network=...``,
        ``plant=...``, ``pspm_off=True``, ...).

    Returns
    -------
    TeleopRun
        The run (``.metrics``).
    """
    config = config or default_config()
    run = sc.run_teleop(config, sc.fig1_scenario(**changes), seed, precision=precision)
    if out is not None:
        from .plots import write_teleop

        write_teleop(run, Path(out), "fig1", extra={"precision": precision})
    return run


def run_adversarial(
    config: Config | None = None,
    seed: int = 0,
    *,
    out: str | Path | None = None,
    precision: str = "float",
    push_amplitude: float = 0.0,
    **changes: Any,
) -> dict[str, sc.TeleopRun]:
    """The energy-extracting operator (:func:`~quadstep.sim.scenarios.adversarial_scenario`)
    with PSPM on and off (Theorem 2.1).

    Parameters
    ----------
    config : quadstep.config.Config, optional
        Default :func:`default_config`.
    seed : int
        Seed (the same for both runs).
    out : path-like, optional
        Directory: ``pspm_on/`` and ``pspm_off/`` with figures, CSV and metrics.
    precision : {"float", "double"}
        Firmware build.
    push_amplitude : float
        Scripted pushes [m] (0: none).
    **changes
        Scenario fields.

    Returns
    -------
    dict
        ``{"pspm_on": run, "pspm_off": run}``.
    """
    config = config or default_config()
    runs = {}
    for name, off in (("pspm_on", False), ("pspm_off", True)):
        scenario = sc.adversarial_scenario(push_amplitude=push_amplitude, pspm_off=off, **changes)
        runs[name] = sc.run_teleop(config, scenario, seed, precision=precision)
    if out is not None:
        from .plots import write_teleop

        for name, run in runs.items():
            write_teleop(run, Path(out) / name, "adversarial", extra={"precision": precision})
    return runs


def run_tracking(
    config: Config | None = None,
    trajectory: str = "circle",
    seed: int = 0,
    *,
    out: str | Path | None = None,
    precision: str = "float",
    **changes: Any,
) -> sc.TrackRun:
    """Theorem 1 on a circle or figure-8 (:class:`~quadstep.sim.scenarios.TrackScenario`).

    Parameters
    ----------
    config : quadstep.config.Config, optional
        Default :func:`default_config`.
    trajectory : {"circle", "figure8"}
        Reference.
    seed : int
        Seed (gusts, mocap noise: off by default).
    out : path-like, optional
        Directory for ``track_*.png``, ``track_signals.csv`` and ``metrics.json``.
    precision : {"float", "double"}
        ``qs_controller_f32`` or ``qs_controller``.
    **changes
        :class:`~quadstep.sim.scenarios.TrackScenario` fields.

    Returns
    -------
    TrackRun
        The run (``.metrics``).
    """
    config = config or default_config()
    scenario = sc.TrackScenario(trajectory=trajectory).replace(**changes)
    run = sc.run_track(config, scenario, seed, precision=precision)
    if out is not None:
        from .plots import write_track

        write_track(run, Path(out), "track", extra={"precision": precision})
    return run
