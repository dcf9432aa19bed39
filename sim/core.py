"""Build and drive the C simulation core ``sim/csrc/qs_sim.c`` (one call per run).

The extension links, in one cffi module, the firmware runtime (``firmware_c/src/*.c``), the
generated functions of one precision (``generated/*_f32.c`` for ``"float"``, the flight
build, compiled with ``-DQS_MATH_F32_HEADER="qs_math_f32.h"`` and ``-fno-math-errno``; the
double ``generated/qs_*.c`` with ``-DQS_REAL_DOUBLE=1`` for ``"double"``) and the
simulation core.  It is built and cached by
:func:`quadstep.codegen.bindings.ensure_extension` (content-hash key: any change of a source
or header rebuilds).  Its cffi declarations are the firmware header's (derived by
:func:`quadstep.codegen.firmware_bindings.runtime_cdef`) followed by ``qs_sim.h``'s, derived
the same way, so that :class:`quadstep.codegen.firmware_bindings.FirmwareLibrary` wraps the
same module (configuration structs, flag names).

:func:`run_core` fills one ``qs_sim_config_t`` from numpy arrays and returns the log as a
dict of channels.  Scenario-level code is in :mod:`quadstep.sim.scenarios`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from quadstep.codegen import bindings
from quadstep.codegen import firmware_bindings as fb

__all__ = [
    "CSRC_DIR",
    "REPO_CONFIG",
    "PRECISIONS",
    "SIM_HEADER",
    "CoreRun",
    "SimCore",
    "SimError",
    "load_core",
]

CSRC_DIR = Path(__file__).resolve().parent / "csrc"
"""``sim/csrc``: ``qs_sim.c`` and ``qs_sim.h``."""
REPO_CONFIG = bindings.REPO_ROOT / "examples" / "hummingbird.toml"
"""The example configuration (the paper's AscTec Hummingbird)."""
SIM_HEADER = CSRC_DIR / "qs_sim.h"
PRECISIONS = fb.PRECISIONS

_FLAGS: dict[str, tuple[str, ...]] = {
    "float": ('-DQS_MATH_F32_HEADER="qs_math_f32.h"', "-fno-math-errno"),
    "double": ("-DQS_REAL_DOUBLE=1", "-fno-math-errno"),
}
_CORES: dict[str, SimCore] = {}

_STATUS = {
    0: "ok",
    -1: "invalid configuration or buffer",
    -2: "qs_onboard_init refused the configuration or the initial state",
    -3: "qs_master_init refused the configuration",
    -4: "arrival schedule inconsistent (arrival before send, unsorted or out of range)",
    -5: "the plant or device state became non-finite",
}


class SimError(RuntimeError):
    """``qs_sim_run`` returned an error status.

    Attributes
    ----------
    status : int
        ``QS_SIM_ERR_*``.
    init_status : int
        The firmware's ``qs_status`` when an init refused (else 0).
    """

    def __init__(self, status: int, init_status: int, detail: str = "") -> None:
        msg = f"qs_sim_run failed with status {status}: {_STATUS.get(status, 'unknown')}"
        if detail:
            msg += f" ({detail})"
        super().__init__(msg)
        self.status = status
        self.init_status = init_status


def _sources(precision: str, generated: Path) -> list[Path]:
    runtime = sorted((fb.FIRMWARE_DIR / "src").glob("*.c"))
    if not runtime:
        raise FileNotFoundError(f"no C sources in {fb.FIRMWARE_DIR / 'src'}")
    if precision == "float":
        gen = sorted(generated.glob("qs_*_f32.c"))
    else:
        gen = sorted(p for p in generated.glob("qs_*.c") if not p.name.endswith("_f32.c"))
    if not gen:
        raise FileNotFoundError(f"no generated {precision} C files in {generated}")
    return [*runtime, *gen, CSRC_DIR / "qs_sim.c"]


@dataclass
class CoreRun:
    """Output of one :meth:`SimCore.run`.

    Attributes
    ----------
    log : dict of str to numpy.ndarray
        Channel name to ``(rows,)`` or ``(rows, width)`` arrays (``R``, ``R_meas``:
        ``(rows, 3, 3)``): views into one row-major log buffer (copy to modify).
    result : dict of str to float or int
        Every field of ``qs_sim_result_t``.
    cmd_status, fb_status : numpy.ndarray
        Per arrival: ``qs_onboard_on_command``'s status (onboard side) and the master
        receiver's (0 accepted, 1 stale, else the ``qs_master_on_feedback`` error).
    cmd_q, fb_y : numpy.ndarray
        The packets as sent, ``(n, 3)`` (packet ``i`` has sequence number ``i + 1``).
    cmd_send_tick, fb_send_tick : numpy.ndarray
        Their send ticks (``-1``: not sent, e.g. after an early stop).
    wall_s : float
        Wall-clock time of the C call.
    """

    log: dict[str, np.ndarray]
    result: dict[str, Any]
    cmd_status: np.ndarray
    fb_status: np.ndarray
    cmd_q: np.ndarray
    fb_y: np.ndarray
    cmd_send_tick: np.ndarray
    fb_send_tick: np.ndarray
    wall_s: float


class SimCore:
    """The compiled simulation core of one precision.

    Attributes
    ----------
    precision : str
        ``"float"`` (flight build) or ``"double"``.
    ffi, lib
        cffi objects (``lib.qs_sim_run``, every ``qs_*`` runtime function, ``QS_*``
        constants).
    firmware : quadstep.codegen.firmware_bindings.FirmwareLibrary
        The runtime wrapper over the same module (config structs, flag names).
    channels : dict of str to tuple of (int, int)
        Log channel name to (column offset, width), read from the C core.
    ncols : int
        Columns of a log row.
    extension : quadstep.codegen.bindings.BuiltExtension
        Build details.
    """

    def __init__(
        self,
        extension: bindings.BuiltExtension,
        precision: str,
        cdef: str,
        flags: tuple[str, ...],
        sources: Sequence[Path],
    ) -> None:
        self.extension = extension
        self.precision = precision
        self.ffi = extension.module.ffi
        self.lib = extension.module.lib
        self.firmware = fb.FirmwareLibrary(extension, precision, cdef, flags, sources)
        lib, ffi = self.lib, self.ffi
        self.ncols = int(lib.qs_sim_log_ncols())
        self.channels: dict[str, tuple[int, int]] = {}
        for i in range(int(lib.qs_sim_log_nchannels())):
            name = ffi.string(lib.qs_sim_log_channel_name(i)).decode()
            self.channels[name] = (
                int(lib.qs_sim_log_channel_offset(i)),
                int(lib.qs_sim_log_channel_width(i)),
            )
        self._result_fields = [f for f, _ in ffi.typeof("qs_sim_result_t").fields]

    def __repr__(self) -> str:
        return f"<SimCore {self.precision} {self.extension.path.name}>"

    # ---- small numeric entry points (tests) --------------------------------------------

    def _dbl(self, arr: np.ndarray) -> Any:
        return self.ffi.from_buffer("double[]", arr)

    def plant_params(
        self,
        m: float,
        g: float,
        rate_tau: float = 0.0,
        wind: Sequence[float] = (0.0, 0.0, 0.0),
        gust_omega: Sequence[float] = (),
        gust_amp: np.ndarray | None = None,
        gust_phase: np.ndarray | None = None,
    ) -> Any:
        """A ``qs_sim_plant_params_t*`` for (1)-(2).

        Parameters
        ----------
        m, g : float
            Mass [kg] and gravity [m/s^2] of (1).
        rate_tau : float
            Time constant [s] of the body-rate lag (0: off).
        wind : sequence of float
            Constant part of delta [N].
        gust_omega : sequence of float
            Gust angular frequencies [rad/s] (at most ``QS_SIM_MAX_GUSTS``).
        gust_amp, gust_phase : numpy.ndarray, shape (n_gusts, 3), optional
            Amplitudes [N] and phases [rad] per component and axis.

        Returns
        -------
        cdata
            The struct (owned by the returned object).
        """
        p = self.ffi.new("qs_sim_plant_params_t*")
        p.m, p.g, p.rate_tau = float(m), float(g), float(rate_tau)
        for i in range(3):
            p.wind[i] = float(wind[i])
        n = len(gust_omega)
        if n > int(self.lib.QS_SIM_MAX_GUSTS):
            raise ValueError(f"{n} gust components, at most {int(self.lib.QS_SIM_MAX_GUSTS)}")
        p.n_gusts = n
        amp = np.zeros((n, 3)) if gust_amp is None else np.asarray(gust_amp, float)
        phase = np.zeros((n, 3)) if gust_phase is None else np.asarray(gust_phase, float)
        for j in range(n):
            p.gust_omega[j] = float(gust_omega[j])
            for i in range(3):
                p.gust_amp[3 * j + i] = float(amp[j, i])
                p.gust_phase[3 * j + i] = float(phase[j, i])
        return p

    def plant_steps(
        self,
        params: Any,
        x0: Sequence[float],
        v0: Sequence[float],
        R0: np.ndarray,
        lam: np.ndarray,
        w: np.ndarray,
        dt: float,
        w_act0: Sequence[float] | None = None,
    ) -> dict[str, np.ndarray]:
        """Integrate (1)-(2) with ``qs_sim_plant_step`` over ``len(lam)`` ticks.

        Parameters
        ----------
        params : cdata
            From :meth:`plant_params`.
        x0, v0 : sequence of float
            Initial position [m] and velocity [m/s].
        R0 : numpy.ndarray, shape (3, 3)
            Initial attitude.
        lam : numpy.ndarray, shape (n,)
            Thrust [N] held over each tick.
        w : numpy.ndarray, shape (n, 3)
            Body-rate command [rad/s] held over each tick.
        dt : float
            Tick [s].
        w_act0 : sequence of float, optional
            Initial actual rate (lag state); default 0.

        Returns
        -------
        dict
            ``x``, ``v`` ``(n+1, 3)``, ``R`` ``(n+1, 3, 3)``, ``w_act`` ``(n+1, 3)``.
        """
        s = self.ffi.new("qs_sim_plant_t*")
        for i in range(3):
            s.x[i], s.v[i] = float(x0[i]), float(v0[i])
            s.w_act[i] = 0.0 if w_act0 is None else float(w_act0[i])
        flat = np.asarray(R0, float).ravel(order="F")
        for i in range(9):
            s.R[i] = flat[i]
        n = len(lam)
        out = {k: np.empty((n + 1, 3)) for k in ("x", "v", "w_act")}
        Rs = np.empty((n + 1, 3, 3))
        wc = self.ffi.new("double[3]")

        def record(k: int) -> None:
            out["x"][k] = list(s.x)
            out["v"][k] = list(s.v)
            out["w_act"][k] = list(s.w_act)
            Rs[k] = np.array(list(s.R)).reshape(3, 3, order="F")

        record(0)
        for k in range(n):
            wc[0], wc[1], wc[2] = (float(v) for v in w[k])
            self.lib.qs_sim_plant_step(s, params, float(lam[k]), wc, k * dt, dt)
            record(k + 1)
        out["R"] = Rs
        return out

    def device_steps(
        self,
        M: Sequence[float],
        D: Sequence[float],
        q_lim: Sequence[float],
        wall_k: float,
        wall_b: float,
        force: np.ndarray,
        dt: float,
        q0: Sequence[float] = (0.0, 0.0, 0.0),
        qd0: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> tuple[np.ndarray, np.ndarray]:
        """Integrate the device ``M qdd + D qd = force + wall`` with ``qs_sim_device_step``.

        Parameters
        ----------
        M, D, q_lim : sequence of float
            Per-axis mass [kg], damping [N s/m], workspace half-width [m].
        wall_k, wall_b : float
            Wall spring [N/m] and damper [N s/m].
        force : numpy.ndarray, shape (n, 3)
            External force held over each tick [N].
        dt : float
            Tick [s].
        q0, qd0 : sequence of float
            Initial state.

        Returns
        -------
        tuple of numpy.ndarray
            ``q`` and ``qd``, each ``(n+1, 3)``.
        """
        p = self.ffi.new("qs_sim_device_params_t*")
        for i in range(3):
            p.M[i], p.D[i], p.q_lim[i] = float(M[i]), float(D[i]), float(q_lim[i])
        p.wall_k, p.wall_b = float(wall_k), float(wall_b)
        s = self.ffi.new("qs_sim_device_t*")
        for i in range(3):
            s.q[i], s.qd[i] = float(q0[i]), float(qd0[i])
        f = self.ffi.new("double[3]")
        n = len(force)
        q, qd = np.empty((n + 1, 3)), np.empty((n + 1, 3))
        q[0], qd[0] = list(s.q), list(s.qd)
        for k in range(n):
            f[0], f[1], f[2] = (float(v) for v in force[k])
            self.lib.qs_sim_device_step(s, p, f, dt)
            q[k + 1], qd[k + 1] = list(s.q), list(s.qd)
        return q, qd

    def randn(self, seed: int, n: int) -> np.ndarray:
        """``n`` standard normal draws of the core's generator (seeded by ``seed``)."""
        out = np.empty(n)
        self.lib.qs_sim_randn(int(seed) & (2**64 - 1), self._dbl(out), n)
        return out

    # ---- the run ---------------------------------------------------------------------

    def new_config(self) -> Any:
        """A zeroed ``qs_sim_config_t*``."""
        return self.ffi.new("qs_sim_config_t*")

    def run(
        self,
        cfg: Any,
        *,
        n_cmd: int,
        n_fb: int,
        cmd_arrivals: tuple[np.ndarray, np.ndarray],
        fb_arrivals: tuple[np.ndarray, np.ndarray],
        segments: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
        log_rows: int,
    ) -> CoreRun:
        """Run ``qs_sim_run`` on ``cfg`` (scalars and structs already set).

        Parameters
        ----------
        cfg : cdata ``qs_sim_config_t*``
            Timing, plant, mocap, firmware configs, device, human gains, tracking fields.
        n_cmd, n_fb : int
            Packets master -> onboard and onboard -> master (buffers allocated here).
        cmd_arrivals, fb_arrivals : tuple of numpy.ndarray
            ``(packet index, arrival tick)`` per arrival, sorted by tick.
        segments : tuple of numpy.ndarray or None
            Human ``(start tick, mode, intended q (n, 3))``; ``None`` in tracking mode.
        log_rows : int
            Rows to allocate for the log.

        Returns
        -------
        CoreRun
            Log, counters and per-arrival statuses.

        Raises
        ------
        SimError
            If the core returns an error status.
        """
        import time

        ffi = self.ffi
        keep: list[Any] = []
        # C reads n entries of each paired array: a shorter one would be read past its end
        for what, (packets, ticks) in (("cmd", cmd_arrivals), ("fb", fb_arrivals)):
            if np.shape(packets) != np.shape(ticks) or np.ndim(packets) != 1:
                raise ValueError(
                    f"{what}_arrivals: packet and tick arrays must be 1-D of one length, got "
                    f"shapes {np.shape(packets)} and {np.shape(ticks)}"
                )

        def i64(a: np.ndarray) -> Any:
            arr = np.ascontiguousarray(a, dtype=np.int64)
            keep.append(arr)
            return ffi.from_buffer("int64_t[]", arr)

        cmd_q = np.zeros((max(n_cmd, 1), 3))
        fb_y = np.zeros((max(n_fb, 1), 3))
        cmd_tick = np.full(max(n_cmd, 1), -1, dtype=np.int64)
        fb_tick = np.full(max(n_fb, 1), -1, dtype=np.int64)
        cmd_status = np.full(len(cmd_arrivals[0]), -999, dtype=np.int32)
        fb_status = np.full(len(fb_arrivals[0]), -999, dtype=np.int32)
        log = np.empty((max(log_rows, 1), self.ncols))  # rows written by C
        keep += [cmd_q, fb_y, cmd_tick, fb_tick, cmd_status, fb_status, log]
        cfg.n_cmd, cfg.cmd_q = n_cmd, self._dbl(cmd_q)
        cfg.cmd_send_tick = ffi.from_buffer("int64_t[]", cmd_tick)
        cfg.n_cmd_arr = len(cmd_arrivals[0])
        cfg.cmd_arr_packet, cfg.cmd_arr_tick = i64(cmd_arrivals[0]), i64(cmd_arrivals[1])
        cfg.cmd_arr_status = ffi.from_buffer("int32_t[]", cmd_status)
        cfg.n_fb, cfg.fb_y = n_fb, self._dbl(fb_y)
        cfg.fb_send_tick = ffi.from_buffer("int64_t[]", fb_tick)
        cfg.n_fb_arr = len(fb_arrivals[0])
        cfg.fb_arr_packet, cfg.fb_arr_tick = i64(fb_arrivals[0]), i64(fb_arrivals[1])
        cfg.fb_arr_status = ffi.from_buffer("int32_t[]", fb_status)
        if segments is not None:
            ticks, modes, qs = segments
            n_seg = np.shape(ticks)[0] if np.ndim(ticks) == 1 else -1
            if np.shape(modes) != (n_seg,) or np.shape(qs) != (n_seg, 3):
                raise ValueError(
                    f"segments: start ticks (n,), modes (n,) and intended q (n, 3) must agree, "
                    f"got shapes {np.shape(ticks)}, {np.shape(modes)}, {np.shape(qs)}"
                )
            mode_arr = np.ascontiguousarray(modes, dtype=np.int32)
            q_arr = np.ascontiguousarray(qs, dtype=float).reshape(-1)
            keep += [mode_arr, q_arr]
            cfg.n_segments = len(ticks)
            cfg.seg_tick = i64(ticks)
            cfg.seg_mode = ffi.from_buffer("int32_t[]", mode_arr)
            cfg.seg_q = self._dbl(q_arr)
        else:  # no pointer of an earlier call's (freed) arrays stays in cfg
            cfg.n_segments = 0
            cfg.seg_tick, cfg.seg_mode, cfg.seg_q = ffi.NULL, ffi.NULL, ffi.NULL
        cfg.log_rows, cfg.log = log_rows, self._dbl(log)
        # `keep` holds every buffer the config points to until the call returns
        res = ffi.new("qs_sim_result_t*")
        t0 = time.perf_counter()
        status = int(self.lib.qs_sim_run(cfg, res))
        wall = time.perf_counter() - t0
        result = {f: getattr(res, f) for f in self._result_fields}
        if status != 0:
            detail = ""
            if result["init_status"]:
                detail = self.firmware.onboard_init_message(result["init_status"])
            raise SimError(status, int(result["init_status"]), detail)
        rows = int(result["log_rows_written"])
        channels: dict[str, np.ndarray] = {}
        for name, (off, width) in self.channels.items():
            block = log[:rows, off : off + width]
            if width == 1:
                channels[name] = block[:, 0]
            elif width == 9:
                channels[name] = block.reshape(rows, 3, 3).transpose(0, 2, 1)
            else:
                channels[name] = block
        return CoreRun(
            channels,
            result,
            cmd_status,
            fb_status,
            cmd_q[:n_cmd].copy(),
            fb_y[:n_fb].copy(),
            cmd_tick[:n_cmd].copy(),
            fb_tick[:n_fb].copy(),
            wall,
        )


def load_core(
    precision: str = "float",
    *,
    generated_dir: str | Path | None = None,
    cache_dir: Path | None = None,
) -> SimCore:
    """Compile (first time, then cached) and load the simulation core.

    Parameters
    ----------
    precision : {"float", "double"}
        Precision of the firmware runtime and generated code (``"float"``: the flight build).
    generated_dir : path-like, optional
        See :func:`quadstep.codegen.bindings.resolve_generated_dir`.
    cache_dir : pathlib.Path, optional
        See :func:`quadstep.codegen.bindings.default_cache_dir`.

    Returns
    -------
    SimCore
        The loaded core (memoised per precision for the default directories).
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    memo = generated_dir is None and cache_dir is None
    if memo and precision in _CORES:
        return _CORES[precision]
    gen = bindings.resolve_generated_dir(generated_dir).resolve()
    sources = _sources(precision, gen)
    cdef = fb.runtime_cdef(precision) + fb.runtime_cdef(precision, header=SIM_HEADER)
    include_dirs = [fb.FIRMWARE_DIR / "include", fb.FIRMWARE_DIR / "src", gen, CSRC_DIR]
    extra = _FLAGS[precision]
    flags = (*bindings.COMPILE_FLAGS, *extra)
    ext = bindings.ensure_extension(
        f"_quadstep_sim_{precision}",
        sources,
        include_dirs,
        cdef,
        '#include "qs_sim.h"\n',
        cache_dir=cache_dir,
        extra_compile_args=extra,
    )
    core = SimCore(ext, precision, cdef, tuple(flags), sources)
    if memo:
        _CORES[precision] = core
    return core
