"""Figures, CSV and JSON of simulation runs (matplotlib, Agg: no display needed).

:func:`write_teleop` writes the Fig. 1 set of a teleoperation run, :func:`write_track` the
Theorem 1 set of a tracking run.  Figures are built on :class:`matplotlib.figure.Figure`
directly (no pyplot global state), which renders with the Agg backend.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from .scenarios import TeleopRun, TrackRun

__all__ = ["CSV_CHANNELS", "write_csv", "write_json", "write_teleop", "write_track"]

CSV_CHANNELS: tuple[str, ...] = (
    "t",
    "x",
    "xdot",
    "p",
    "pdot",
    "vp_clear",
    "uav_clear",
    "phi",
    "y",
    "y_recv",
    "ybar",
    "q",
    "qdot",
    "f_h",
    "tau",
    "E",
    "work",
    "E_dev",
    "lam",
    "w",
    "w_act",
    "v_e",
    "q_intent",
    "q_used",
    "grad_phi",
    "delta",
    "ob_flags",
    "m_flags",
)
"""Channels written to the CSV (3-vectors as ``name_0..name_2``)."""

_AXES = ("north", "east", "down")
_SHADE = "|grad phi| > |xdot|"


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def write_json(path: Path, data: dict[str, Any]) -> Path:
    """Write ``data`` (dataclasses, numpy scalars, non-finite floats as ``null``) as JSON."""
    path.write_text(json.dumps(_jsonable(data), indent=2, sort_keys=False) + "\n", encoding="utf-8")
    return path


def write_csv(
    path: Path, log: dict[str, np.ndarray], channels: Sequence[str], every: int = 1
) -> Path:
    """Write the ``channels`` of ``log`` (every ``every``-th row) as CSV with a header row.

    Parameters
    ----------
    path : pathlib.Path
        Output file.
    log : dict of str to numpy.ndarray
        Channels (1-D, or 2-D with 3 columns).
    channels : sequence of str
        Names to write (missing ones are skipped).
    every : int
        Decimation.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    cols, names = [], []
    for name in channels:
        if name not in log:
            continue
        arr = log[name][::every]
        if arr.ndim == 1:
            cols.append(arr[:, None])
            names.append(name)
        else:
            flat = arr.reshape(len(arr), -1)
            cols.append(flat)
            names += [f"{name}_{i}" for i in range(flat.shape[1])]
    data = np.hstack(cols)
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    return path


def _phases(ax: Axes, t: np.ndarray, near: np.ndarray, label: str) -> None:
    """Shade the intervals where ``near`` holds (e.g. the VP inside an obstacle's r_out)."""
    if not np.any(near):
        return
    edges = np.flatnonzero(np.diff(np.concatenate([[0], near.astype(int), [0]])))
    for k, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
        ax.axvspan(
            t[a], t[min(b, len(t) - 1)], color="0.85", zorder=0, label=label if k == 0 else None
        )


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _teleop_panels(run: TeleopRun) -> dict[str, Any]:
    log = run.log
    obstacles = run.onboard_config.obstacles
    width = min((o.r_out - o.r_in for o in obstacles if o.gain > 0), default=np.inf)
    # obstacle perception: grad(phi) dominates y (18) over the UAV velocity
    near = np.linalg.norm(log["grad_phi"], axis=1) > np.linalg.norm(log["xdot_meas"], axis=1)
    return {"t": log["t"], "near": near, "width": width}


def _plot_positions(
    ax_list: Sequence[Axes], run: TeleopRun, t: np.ndarray, near: np.ndarray
) -> None:
    log = run.log
    for i, ax in enumerate(ax_list):
        _phases(ax, t, near, _SHADE)
        ax.plot(t, log["x"][:, i], label="UAV x")
        ax.plot(t, log["p"][:, i], "--", label="VP p")
        ax.set_ylabel(f"{_AXES[i]} [m]")
        ax.grid(True, alpha=0.3)
    ax_list[0].legend(loc="best", fontsize=8)
    ax_list[-1].set_xlabel("t [s]")


def _plot_topview(ax: Axes, run: TeleopRun) -> None:
    log = run.log
    for o in run.onboard_config.obstacles:
        if o.gain <= 0:
            continue
        ax.add_patch(
            Circle(
                (o.position[1], o.position[0]),
                o.r_in,
                color="tab:red",
                alpha=0.5,
                label="obstacle r_in",
            )
        )
        ax.add_patch(
            Circle(
                (o.position[1], o.position[0]),
                o.r_out,
                fill=False,
                ls="--",
                color="tab:red",
                label="r_out",
            )
        )
    ax.plot(log["x"][:, 1], log["x"][:, 0], label="UAV x")
    ax.plot(log["p"][:, 1], log["p"][:, 0], "--", label="VP p")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)


def _plot_clearance(
    ax: Axes, run: TeleopRun, t: np.ndarray, near: np.ndarray, width: float
) -> None:
    log = run.log
    _phases(ax, t, near, _SHADE)
    ax.plot(t, log["vp_clear"], label="VP: |p - p_o| - r_in")
    ax.plot(t, log["uav_clear"], label="UAV: |x - p_o| - r_in")
    ax.axhline(0.0, color="tab:red", lw=1, label="r_in surface")
    if np.isfinite(width):
        ax.axhline(width, color="tab:red", lw=1, ls="--", label="r_out")
    ax.set_ylabel("distance to r_in [m]")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)


def _plot_haptics(ax_y: Axes, ax_f: Axes, run: TeleopRun, t: np.ndarray, near: np.ndarray) -> None:
    log = run.log
    K1 = np.asarray(run.master_config.K1)
    for ax in (ax_y, ax_f):
        _phases(ax, t, near, _SHADE)
        ax.grid(True, alpha=0.3)
    for i in range(2):
        ax_y.plot(t, log["y_recv"][:, i], label=f"y(k) {_AXES[i]}")
        ax_y.plot(t, log["ybar"][:, i], ":", label=f"ybar(k) {_AXES[i]}")
    ax_y.set_ylabel("y(k) [m]")
    ax_y.legend(loc="best", fontsize=7, ncol=2)
    for i in range(2):
        ax_f.plot(t, log["f_h"][:, i], label=f"human force f {_AXES[i]}")
        ax_f.plot(
            t, K1[i] * log["y_recv"][:, i], "--", lw=0.8, label=f"K1 y(k) {_AXES[i]} (Th. 2.2)"
        )
    ax_f.set_ylabel("force [N]")
    ax_f.set_xlabel("t [s]")
    ax_f.legend(loc="best", fontsize=7, ncol=2)


def _plot_reservoir(ax_e: Axes, ax_w: Axes, run: TeleopRun, t: np.ndarray) -> None:
    log, m = run.log, run.metrics
    label = "E(k) (shadow: PSPM not applied)" if run.scenario.pspm_off else "E(k)"
    ax_e.plot(t, log["E"], label=label)
    ax_e.axhline(run.master_config.E_max, color="k", ls="--", lw=1, label="E_max")
    ax_e.set_ylabel("PSPM reservoir [J]")
    ax_e.grid(True, alpha=0.3)
    ax_e.legend(loc="best", fontsize=8)
    ax_w.plot(t, log["work"], label="int f' qdot dt")
    ax_w.axhline(
        m["passivity_bound_J"], color="tab:red", ls="--", lw=1, label="-c1^2 = -(E0 + E_dev(0))"
    )
    ax_w.set_ylabel("human energy [J]")
    ax_w.set_xlabel("t [s]")
    ax_w.grid(True, alpha=0.3)
    ax_w.legend(loc="best", fontsize=8)


def _plot_inputs(ax_l: Axes, ax_w: Axes, run: TeleopRun | TrackRun, t: np.ndarray) -> None:
    log = run.log
    ax_l.plot(t, log["lam"], label="lambda")
    ax_l.set_ylabel("thrust [N]")
    ax_l.grid(True, alpha=0.3)
    for i in range(3):
        ax_w.plot(t, log["w"][:, i], label=f"w{i + 1}")
    ax_w.set_ylabel("body rate [rad/s]")
    ax_w.set_xlabel("t [s]")
    ax_w.grid(True, alpha=0.3)
    ax_w.legend(loc="best", fontsize=8)


def write_teleop(
    run: TeleopRun,
    out: Path,
    prefix: str = "fig1",
    extra: dict[str, Any] | None = None,
    csv_every: int = 10,
) -> list[Path]:
    """Write the Fig. 1 figures, the CSV of the signals and ``metrics.json``.

    Parameters
    ----------
    run : TeleopRun
        The run.
    out : pathlib.Path
        Directory (created).
    prefix : str
        File-name prefix.
    extra : dict, optional
        Further entries of ``metrics.json``.
    csv_every : int
        CSV decimation in log rows (10: 100 Hz at a 1 kHz tick).

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    out.mkdir(parents=True, exist_ok=True)
    panels = _teleop_panels(run)
    t, near, width = panels["t"], panels["near"], panels["width"]
    files = []

    fig = Figure(figsize=(8, 6.5))
    _plot_positions(fig.subplots(3, 1, sharex=True), run, t, near)
    fig.suptitle("UAV and virtual point positions (NED)")
    files.append(_save(fig, out / f"{prefix}_positions.png"))

    fig = Figure(figsize=(6.5, 6))
    _plot_topview(fig.subplots(), run)
    files.append(_save(fig, out / f"{prefix}_topview.png"))

    fig = Figure(figsize=(8, 3.5))
    _plot_clearance(fig.subplots(), run, t, near, width)
    files.append(_save(fig, out / f"{prefix}_obstacle_distance.png"))

    fig = Figure(figsize=(8, 6))
    ax_y, ax_f = fig.subplots(2, 1, sharex=True)
    _plot_haptics(ax_y, ax_f, run, t, near)
    fig.suptitle("haptic feedback y(k) (18) and human force")
    files.append(_save(fig, out / f"{prefix}_haptics.png"))

    fig = Figure(figsize=(8, 5.5))
    ax_e, ax_w = fig.subplots(2, 1, sharex=True)
    _plot_reservoir(ax_e, ax_w, run, t)
    fig.suptitle("PSPM reservoir E(k) and master passivity (Theorem 2.1)")
    files.append(_save(fig, out / f"{prefix}_reservoir.png"))

    fig = Figure(figsize=(8, 5.5))
    ax_l, ax_w = fig.subplots(2, 1, sharex=True)
    _plot_inputs(ax_l, ax_w, run, t)
    fig.suptitle("onboard commands: thrust lambda and body rates w")
    files.append(_save(fig, out / f"{prefix}_inputs.png"))

    fig = Figure(figsize=(14, 10))
    grid = fig.add_gridspec(3, 3)
    ax_pos = [fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[1, 0])]
    _plot_positions(ax_pos, run, t, near)
    _plot_clearance(fig.add_subplot(grid[2, 0]), run, t, near, width)
    _plot_haptics(fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, 1]), run, t, near)
    _plot_topview(fig.add_subplot(grid[2, 1]), run)
    _plot_reservoir(fig.add_subplot(grid[0, 2]), fig.add_subplot(grid[1, 2]), run, t)
    ax_l = fig.add_subplot(grid[2, 2])
    ax_l.plot(t, run.log["lam"], label="lambda [N]")
    ax_r = ax_l.twinx()
    for i in range(3):
        ax_r.plot(t, run.log["w"][:, i], lw=0.7, label=f"w{i + 1} [rad/s]")
    ax_l.set_xlabel("t [s]")
    ax_l.legend(loc="upper left", fontsize=7)
    ax_r.legend(loc="upper right", fontsize=7)
    fig.suptitle(
        "Fig. 1: teleoperation with haptic perception of obstacle avoidance and flying velocity"
    )
    files.append(_save(fig, out / f"{prefix}_overview.png"))

    files.append(write_csv(out / f"{prefix}_signals.csv", run.log, CSV_CHANNELS, csv_every))
    data: dict[str, Any] = dict(run.metrics)
    data["config"] = run.config.source
    data["scenario"] = run.scenario
    data["onboard_config"] = run.onboard_config
    data["master_config"] = run.master_config
    data["network_schedule"] = {
        k: {"sent": s.sent, "lost": s.lost, "duplicated": s.duplicated}
        for k, s in run.schedules.items()
    }
    if extra:
        data.update(extra)
    files.append(write_json(out / "metrics.json", data))
    return files


def write_track(
    run: TrackRun, out: Path, prefix: str = "track", extra: dict[str, Any] | None = None
) -> list[Path]:
    """Write the Theorem 1 figures (errors, V2 against its bound), CSV and ``metrics.json``.

    Parameters
    ----------
    run : TrackRun
        The run.
    out : pathlib.Path
        Directory (created).
    prefix : str
        File-name prefix.
    extra : dict, optional
        Further entries of ``metrics.json``.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    out.mkdir(parents=True, exist_ok=True)
    m = run.metrics
    files = []
    fig = Figure(figsize=(8, 7))
    ax_v, ax_e = fig.subplots(2, 1, sharex=True)
    t, V2 = run.t, run.V2
    ax_v.semilogy(t, V2, label="V2 (measured)")
    ax_v.semilogy(
        t,
        V2[0] * np.exp(-m["guaranteed_rate_V2"] * t),
        "--",
        label=f"V2(0) exp(-c t), c = {m['guaranteed_rate_V2']:.3f} (guaranteed)",
    )
    ax_v.semilogy(
        t,
        V2[0] * np.exp(-m["eigen_rate_V2"] * t),
        ":",
        label=f"V2(0) exp(-2|Re s| t) = {m['eigen_rate_V2']:.3f} (slowest eig.)",
    )
    w0, w1 = m["fit_window_s"]
    ax_v.axvspan(w0, w1, color="0.9", zorder=0, label=f"fit: {m['measured_rate_V2']:.3f} /s")
    ax_v.set_ylabel("V2")
    ax_v.grid(True, which="both", alpha=0.3)
    ax_v.legend(loc="best", fontsize=8)
    ax_e.semilogy(t, np.linalg.norm(run.e, axis=1), label="|e|")
    ax_e.semilogy(t, np.linalg.norm(run.e_dot, axis=1), label="|e_dot|")
    ax_e.semilogy(t, np.linalg.norm(run.v_e, axis=1), label="|v_e|")
    ax_e.set_xlabel("t [s]")
    ax_e.grid(True, which="both", alpha=0.3)
    ax_e.legend(loc="best", fontsize=8)
    fig.suptitle(f"Theorem 1: exponential convergence ({run.scenario.trajectory})")
    files.append(_save(fig, out / f"{prefix}_convergence.png"))

    fig = Figure(figsize=(6.5, 6))
    ax = fig.subplots()
    ax.plot(run.log["p"][:, 1], run.log["p"][:, 0], "--", label="x_d")
    ax.plot(run.log["x"][:, 1], run.log["x"][:, 0], label="x")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    files.append(_save(fig, out / f"{prefix}_path.png"))

    fig = Figure(figsize=(8, 5.5))
    ax_l, ax_w = fig.subplots(2, 1, sharex=True)
    _plot_inputs(ax_l, ax_w, run, run.log["t"])
    files.append(_save(fig, out / f"{prefix}_inputs.png"))

    files.append(
        write_csv(
            out / f"{prefix}_signals.csv",
            run.log,
            ("t", "x", "xdot", "p", "pdot", "v_e", "lam", "w"),
            1,
        )
    )
    data: dict[str, Any] = dict(m)
    data["config"] = run.config.source
    data["scenario"] = run.scenario
    if extra:
        data.update(extra)
    files.append(write_json(out / "metrics.json", data))
    return files
