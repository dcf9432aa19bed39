"""The firmware_c runtime (through cffi) against the independent reference, step by step.

``tests/firmware_reference.py`` re-implements docs/firmware.md in numpy on top of
:mod:`quadstep.paper_numpy`; here both are driven with *identical inputs* -- the same
measurements of one simulated UAV (a RK4 rigid-body plant flown by the C's output), the same
master packets (with out-of-order and duplicate sequence numbers, a link blackout, a
non-finite packet) and the same fault injections -- and every output and state field is
compared after every step.

Bounds (all relative to ``max(1, |reference|)``, normwise per vector field):

* double build: ``1e-12`` (``DOUBLE_TOL``); status, flags and counters exactly.  (Observed
  on the 15 s scenario: <= 1e-14.)  Near ``r_in`` (dense-approach test) a 1-ulp difference
  of the VP state is amplified by the potential's derivatives, so that test compares one
  step at a time from the C's state.
* float build, reference re-seeded with the C state before each step (``FLOAT_STEP_TOL =
  2e-5``): the rounding error of one step in single precision.  With ``u = 2^-24 = 6e-8``,
  the worst-conditioned output is ``w = c/lambda``: ``c`` is a difference of O(m g) terms
  (~ 20 u of m g) and ``lambda`` can sit at ``thrust_min = 0.1 m g`` (a factor 10), i.e.
  ~ 1e-5 at worst; observed 1.5e-6 (w, at the thrust floor after the gust).
* float build, free running (reference state never re-seeded, ``FLOAT_RUN_TOL = 2e-4``): the
  accumulation of those errors through the integrators p, qbar, lambda; during the saturated
  phases after the gusts ``w = c/lambda`` at ``lambda = thrust_min`` amplifies the state
  difference by ``m g / thrust_min = 10``.  Observed 2.4e-5 (w).  The clock is not among the
  sources: the float build keeps it compensated (docs/firmware.md "Clock"; ``time +
  time_lo`` equals the reference's clock exactly here), where a plain float sum was 3e-4 s
  off after 3000 steps and shifted the link-timeout ramp (6.5e-4 then).
* float flags: compared exactly, except where the reference shows the quantity behind the
  flag within ``FLIP_MARGIN = 1e-4`` (relative) of its threshold; such threshold flips are
  counted, at most ``MAX_FLIPS = 10`` are allowed, and in re-seeded runs that step is not
  scored.  Any other flag difference fails, free running included.  Observed: none
  re-seeded; free running one marginal flip (the link-timeout flag at step 1298, where the
  age is within 1e-4 of the timeout).

Further tests: the clock (the spec's compensated arithmetic in float32 and the C's, bit for
bit, against exact rational summation; the link timeout at 36 h and 48 h), the observed
discretisation orders (VP ~3, lambda ~1, against solve_ivp along
the same measured inputs), gain refusal (QS_ERR_GAIN(i) named by qs_status_string), range
checks, the initial state, the link-timeout ramp, stale/duplicate/non-finite packets, the
mailbox sequence lock held busy, every fault path (safe command, no NaN, state frozen), the
VP never entering r_in in a dense approach (sub-stepped and displacement-limited), heading
hold / external yaw rate, the master side (PSPM), and that the cffi declarations cover
every declaration of qs_runtime.h.  A missing runtime fails these tests (never skips).
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import firmware_reference as ref
import numpy as np
import pytest
from quadstep.codegen import firmware_bindings as fb
from scipy.integrate import solve_ivp

from quadstep import config as qconfig
from quadstep import paper_numpy as pn

REPO = Path(__file__).resolve().parent.parent
HEADER = REPO / "firmware_c" / "include" / "qs_runtime.h"
HUMMINGBIRD = REPO / "examples" / "hummingbird.toml"
E3 = np.array([0.0, 0.0, 1.0])

DOUBLE_TOL = 1e-12
FLOAT_STEP_TOL = 2e-5
FLOAT_RUN_TOL = 2e-4
FLIP_MARGIN = 1e-4
MAX_FLIPS = 10

DT = 0.005  # 200 Hz
STEPS = 3000  # 15 s


# ---------------------------------------------------------------------------------------
# fixtures: the runtime must exist (a missing runtime fails these tests, it never skips)
# ---------------------------------------------------------------------------------------


def _load(precision: str) -> fb.FirmwareLibrary:
    try:
        return fb.load(precision)
    except Exception as exc:  # noqa: BLE001 - report any build failure as a test failure
        pytest.fail(f"the firmware_c runtime ({precision}) could not be built: {exc}")


@pytest.fixture(scope="module")
def fw_double() -> fb.FirmwareLibrary:
    return _load("double")


@pytest.fixture(scope="module")
def fw_float() -> fb.FirmwareLibrary:
    return _load("float")


@pytest.fixture(scope="module", params=["double", "float"])
def fw(request) -> fb.FirmwareLibrary:
    return _load(request.param)


@pytest.fixture(scope="module")
def C() -> ref.HeaderConstants:
    return ref.parse_header()


def _epsilon(fw: fb.FirmwareLibrary) -> float:
    """Machine epsilon of the build under test (the reference's rounding bound, item 5)."""
    return float(np.finfo(fw.dtype).eps)


@pytest.fixture(scope="module")
def base_cfg() -> fb.OnboardConfig:
    return fb.OnboardConfig.from_config(qconfig.load(HUMMINGBIRD))


def test_from_config_splits_the_vp_step_only_below_200_hz():
    """docs/firmware.md item 5: at [link] control_rate_hz >= 200 Hz the VP step is limited
    (vp_max_substeps = 1, one VP evaluation per step), below it split (8); an explicit value
    wins."""
    hb = qconfig.load(HUMMINGBIRD)
    assert hb.link.control_rate_hz == fb.SUBSTEP_RATE_HZ == 200.0
    assert fb.OnboardConfig.from_config(hb).vp_max_substeps == 1
    slow = dataclasses.replace(
        hb,
        link=dataclasses.replace(
            hb.link, control_rate_hz=100.0, feedback_rate_hz=100.0, mavlink_rate_hz=100.0
        ),
    )
    assert fb.OnboardConfig.from_config(slow).vp_max_substeps == 8
    assert fb.OnboardConfig.from_config(slow, vp_max_substeps=1).vp_max_substeps == 1


# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def round_config(cfg: fb.OnboardConfig, dtype: np.dtype) -> fb.OnboardConfig:
    """The configuration values as the C struct holds them (rounded to qs_real)."""

    def r(v: float) -> float:
        return float(dtype.type(v))

    changes: dict[str, Any] = {}
    for f in (
        "m g b k gamma alpha eps eta bp epsbar thrust_min thrust_max command_timeout "
        "command_ramp command_norm_max heading_gain orthonormality_tol vp_step_fraction"
    ).split():
        changes[f] = r(getattr(cfg, f))
    changes["rate_max"] = tuple(r(v) for v in cfg.rate_max)
    changes["heading_ref"] = tuple(r(v) for v in cfg.heading_ref)
    changes["obstacles"] = tuple(
        qconfig.Obstacle(tuple(r(v) for v in o.position), r(o.r_in), r(o.r_out), r(o.gain))
        for o in cfg.obstacles
    )
    return cfg.replace(**changes)


class Plant:
    """Rigid-body UAV (1)-(2): m xddot = -lam R e3 + m g e3, R_dot = R S(w); RK4, ZOH inputs."""

    def __init__(self, m: float, g: float, x: Any, v: Any, R: np.ndarray) -> None:
        self.m, self.g = m, g
        self.x = np.array(x, dtype=float)
        self.v = np.array(v, dtype=float)
        self.R = np.array(R, dtype=float)

    def _f(self, s: tuple[np.ndarray, np.ndarray, np.ndarray], lam: float, w: np.ndarray):
        x, v, R = s
        return v, -lam / self.m * (R @ E3) + self.g * E3, R @ pn.skew(w)

    def step(self, lam: float, w: np.ndarray, dt: float) -> None:
        s0 = (self.x, self.v, self.R)

        def add(s, k, h):
            return tuple(a + h * b for a, b in zip(s, k, strict=True))

        k1 = self._f(s0, lam, w)
        k2 = self._f(add(s0, k1, dt / 2), lam, w)
        k3 = self._f(add(s0, k2, dt / 2), lam, w)
        k4 = self._f(add(s0, k3, dt), lam, w)
        x, v, R = (
            a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(s0, k1, k2, k3, k4, strict=True)
        )
        U, _, Vt = np.linalg.svd(R)  # back onto SO(3)
        self.x, self.v, self.R = x, v, U @ Vt


def rel_err(got: Any, want: Any) -> float:
    """``max |got - want| / max(1, max |want|)`` (normwise for a vector field)."""
    g = np.asarray(got, dtype=float)
    w = np.asarray(want, dtype=float)
    if not (np.all(np.isfinite(g)) and np.all(np.isfinite(w))):
        return 0.0 if np.array_equal(g, w, equal_nan=True) else math.inf
    return float(np.max(np.abs(g - w)) / max(1.0, float(np.max(np.abs(w)))))


OUT_FIELDS = ("lam", "w", "y", "v_e", "p", "pdot", "phi")
STATE_FIELDS = ("time", "time_lo", "lam", "qbar", "qbar_dot", "p", "q_used")
MAILBOX_FIELDS = ("seq", "accepted", "ignored", "has_command")


def c_snapshot(uav: fb.Onboard) -> dict[str, Any]:
    """``uav.snapshot()`` plus the clock's low part ``time_lo`` (docs/firmware.md "Clock")."""
    snap = uav.snapshot()
    snap["time_lo"] = float(uav.state.time_lo)
    return snap


def reference_for(
    fw: fb.FirmwareLibrary, C: ref.HeaderConstants, cfg: fb.OnboardConfig
) -> ref.OnboardReference:
    """The independent reference of the build under test: ``cfg`` as its struct holds it
    and its machine epsilon (item 5's rounding bound)."""
    rcfg = cfg if fw.precision == "double" else round_config(cfg, fw.dtype)
    return ref.OnboardReference(rcfg, C, epsilon=_epsilon(fw))


@dataclass
class Comparison:
    """Largest errors per field (with the step), flag and status mismatches."""

    worst: dict[str, tuple[float, int]] = field(default_factory=dict)
    flag_mismatch: list[tuple[int, int, int]] = field(default_factory=list)  # step, C, ref
    status_mismatch: list[tuple[int, int, int]] = field(default_factory=list)
    int_mismatch: list[tuple[int, str, Any, Any]] = field(default_factory=list)

    def add(self, name: str, err: float, step: int) -> None:
        if name not in self.worst or err > self.worst[name][0]:
            self.worst[name] = (err, step)

    def max_error(self) -> float:
        return max((e for e, _ in self.worst.values()), default=0.0)

    def report(self) -> str:
        rows = [f"  {n:>12}: {e:.3e} at step {s}" for n, (e, s) in sorted(self.worst.items())]
        return "\n".join(rows)


def compare_step(
    cmp: Comparison,
    n: int,
    out_c: fb.OnboardOutput,
    out_r: ref.OnboardOutputRef,
    snap_c: dict[str, Any],
    snap_r: dict[str, Any],
) -> None:
    for f in OUT_FIELDS:
        cmp.add("out." + f, rel_err(getattr(out_c, f), getattr(out_r, f)), n)
    for f in STATE_FIELDS:
        cmp.add("state." + f, rel_err(snap_c[f], snap_r[f]), n)
    clock_c = float(snap_c["time"]) + float(snap_c["time_lo"])  # the clock: time + time_lo
    cmp.add("state.clock", rel_err(clock_c, snap_r["time"] + snap_r["time_lo"]), n)
    cmp.add("mailbox.q", rel_err(snap_c["mailbox"]["q"], snap_r["mailbox"]["q"]), n)
    # the step's copy of the command (docs/firmware.md item 1) and the yaw rate given
    cmp.add("state.cmd_q", rel_err(snap_c["cmd_q"], snap_r["cmd_q"]), n)
    cmp.add("state.cmd_t", rel_err(snap_c["cmd_t"], snap_r["cmd_t"]), n)
    cmp.add("state.w3_external", rel_err(snap_c["w3_external"], snap_r["w3_external"]), n)
    cmp.add("mailbox.t", rel_err(snap_c["mailbox"]["t"], snap_r["mailbox"]["t"]), n)
    if out_c.status != out_r.status:
        cmp.status_mismatch.append((n, out_c.status, out_r.status))
    if out_c.flags != out_r.flags or snap_c["flags"] != snap_r["flags"]:
        cmp.flag_mismatch.append((n, out_c.flags, out_r.flags))
    # step item 5's provisional move (its fields mean something only while one is pending)
    if snap_c["vp_pending"] or snap_r["vp_pending"]:
        for f in ("vp_pending_floor", "vp_move_start"):
            cmp.add("state." + f, rel_err(snap_c[f], snap_r[f]), n)
        ev_c, ev_r = snap_c["vp_move_start_eval"], snap_r["vp_move_start_eval"]
        for f in ("pdot", "pddot", "pdddot", "grad_phi", "phi"):
            cmp.add("state.vp_move_start_eval." + f, rel_err(ev_c[f], ev_r[f]), n)
    for f in (
        "steps",
        "faults",
        "cmd_seq",
        "cmd_valid",
        "cmd_limited",
        "stamps_ahead",
        "vp_pending",
    ):
        if snap_c[f] != snap_r[f]:
            cmp.int_mismatch.append((n, f, snap_c[f], snap_r[f]))
    for f in MAILBOX_FIELDS:
        if snap_c["mailbox"][f] != snap_r["mailbox"][f]:
            cmp.int_mismatch.append((n, "mailbox." + f, snap_c["mailbox"][f], snap_r["mailbox"][f]))


# ---------------------------------------------------------------------------------------
# the closed-loop scenario
# ---------------------------------------------------------------------------------------

Q_TO_OBSTACLE = 0.05 * np.array([3.0, 0.0, -1.0]) / math.sqrt(10.0)  # straight at it
Q_LATERAL = np.array([0.0, 0.04, 0.0])
Q_BACK = np.array([-0.03, 0.0, 0.01])


def _smoothstep(t: float, t0: float, t1: float) -> float:
    s = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def q_profile(t: float) -> np.ndarray:
    """Master device position q(t) (m): ramp towards the obstacle, slide, back, hover."""
    q = _smoothstep(t, 0.5, 2.5) * Q_TO_OBSTACLE
    q = q + _smoothstep(t, 5.0, 5.8) * (Q_LATERAL - Q_TO_OBSTACLE)
    q = q + _smoothstep(t, 8.0, 9.0) * (Q_BACK - Q_LATERAL)
    return q + _smoothstep(t, 12.0, 13.0) * (-Q_BACK)


@dataclass
class Scenario:
    """Packets delivered before a step, injected measurement faults, a gust."""

    packets: dict[int, list[tuple[np.ndarray, int]]]
    faults: dict[int, str]
    gusts: dict[int, np.ndarray]  # velocity kicks of the plant (saturate rates and thrust)


def make_scenario(dt: float = DT, steps: int = STEPS) -> Scenario:
    send_every, latency = 4, 2  # 50 Hz packets, 10 ms latency
    packets: dict[int, list[tuple[np.ndarray, int]]] = {}
    swapped = {30, 77, 140, 400, 600}  # packet k delivered after k+1: stale
    duplicated = {50, 200, 500, 650}  # delivered twice: the second is stale
    seq = 0
    sends = []
    for s in range(0, steps, send_every):
        t = s * dt
        if t < 0.5 or 6.0 <= t < 8.0:  # nothing before 0.5 s; blackout 6-8 s
            continue
        seq += 1
        q = q_profile(t)
        if 10.0 <= t < 10.6:  # the device beyond its workspace (q_max = 0.12 m): scaled
            q = q + np.array([0.0, -0.2, 0.05])
        if seq == 300:
            q = np.array([np.nan, 0.0, 0.0])  # corrupt packet: QS_ERR_INPUT
        sends.append((s + latency, q, seq))
    for i, (at, q, k) in enumerate(sends):
        if k in swapped and i + 1 < len(sends):
            at = sends[i + 1][0] + 1
        packets.setdefault(at, []).append((q, k))
        if k in duplicated:
            packets.setdefault(at + 1, []).append((q, k))
    faults = {
        int(9.0 / dt): "x_nan",
        int(9.5 / dt): "R_not_orthonormal",
        int(10.0 / dt): "dt_nan",
        int(10.5 / dt): "R_reflection",
        int(11.0 / dt): "xdot_inf",
        int(11.25 / dt): "dt_zero",
    }
    gusts = {int(12.5 / dt): np.array([1.5, -1.0, 4.5]), int(13.5 / dt): np.array([0.0, 0.0, -3.5])}
    return Scenario(packets, faults, gusts)


def inject(kind: str | None, x, v, R, dt):
    if kind == "x_nan":
        x = x.copy()
        x[1] = np.nan
    elif kind == "R_not_orthonormal":
        R = R * 1.01
    elif kind == "R_reflection":
        R = R @ np.diag([1.0, 1.0, -1.0])
    elif kind == "xdot_inf":
        v = v.copy()
        v[2] = np.inf
    elif kind == "dt_nan":
        dt = np.nan
    elif kind == "dt_zero":
        dt = 0.0
    return x, v, R, dt


@dataclass
class RunResult:
    cmp: Comparison
    flips: list[tuple[int, int, int, str]]
    flag_counts: dict[str, int]
    statuses: dict[int, int]
    c_outputs: list[fb.OnboardOutput]
    elapsed_c: float


def flip_is_marginal(
    diff: int, C: ref.HeaderConstants, diag: dict[str, float], margin: float
) -> str | None:
    """Why a flag difference is a threshold flip (the quantity within margin), else None."""
    reasons = []
    for bit, key in (
        (C.QS_FLAG_RATE_SATURATED, "rate"),
        (C.QS_FLAG_THRUST_SATURATED, "thrust"),
        (C.QS_FLAG_LAMBDA_FLOOR, "thrust"),
        (C.QS_FLAG_VP_SUBSTEPPED, "vp_n"),
        (C.QS_FLAG_VP_STEP_LIMITED, "vp_limit"),
        (C.QS_FLAG_LINK_TIMEOUT, "timeout"),
    ):
        if diff & bit:
            if diag.get(key, math.inf) > margin:
                return None
            reasons.append(key)
            diff &= ~bit
    law = diff & C.QS_FLAG_LAW_INVALID  # follows the saturation flags
    if law and not reasons:
        sat = diag.get("rate", math.inf), diag.get("thrust", math.inf)
        if min(sat) > margin:
            return None
        reasons.append("law")
    diff &= ~C.QS_FLAG_LAW_INVALID
    return ",".join(reasons) if diff == 0 else None


def threshold_distances(
    r: ref.OnboardReference, x: np.ndarray, v: np.ndarray, R: np.ndarray, dt: float
) -> dict[str, float]:
    """Relative distances of the reference's step-(k) quantities to their flag thresholds.

    Re-evaluates items 1-6 on a copy of the reference state (before it steps).
    """
    c = r.cfg
    out: dict[str, float] = {}
    mb = r.mailbox
    q = np.zeros(3)
    if mb.has_command:
        age = ref.command_age(r.time, r.time_lo, mb.t)
        out["timeout"] = abs(age - c.command_timeout) / max(1.0, c.command_timeout)
        q = mb.q * (
            max(0.0, 1.0 - (age - c.command_timeout) / c.command_ramp)
            if age > c.command_timeout
            else 1.0
        )
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v)) and np.all(np.isfinite(R))):
        return out
    qdd = r._qbar_ddot(r.qbar, r.qbar_dot, q)
    pdot, pddot, pdddot, *_ = pn.vp(r.p, r.qbar, r.qbar_dot, qdd, c.eta, r.obs)
    lamdot, w, _ = pn.controller(x, v, R, r.lam, r.p, pdot, pddot, pdddot, r.heading_w3(R), r.gains)
    out["rate"] = min(abs(abs(w[i]) - c.rate_max[i]) / c.rate_max[i] for i in range(3))
    lam = r.lam + lamdot * dt
    out["thrust"] = min(abs(lam - c.thrust_max), abs(lam - c.thrust_min)) / c.thrust_max
    full = pdot * dt + pddot * dt**2 / 2 + pdddot * dt**3 / 6
    allowed = c.vp_step_fraction * r._gap(r.p)
    nrm = float(np.linalg.norm(full))
    if math.isfinite(allowed):
        out["vp_n"] = min(abs(nrm / k - allowed) / allowed for k in range(1, c.vp_max_substeps + 1))
        out["vp_limit"] = out["vp_n"]  # sub-step displacements are within this of allowed too
    return out


def run_closed_loop(
    fw: fb.FirmwareLibrary,
    C: ref.HeaderConstants,
    cfg: fb.OnboardConfig,
    *,
    resync: bool = False,
    steps: int = STEPS,
    dt: float = DT,
) -> RunResult:
    """Fly the plant with the C output; feed the reference the identical inputs."""
    dtype = fw.dtype
    cast = lambda a: np.asarray(a, dtype=float).astype(dtype).astype(float)  # noqa: E731
    ref_cfg = cfg if fw.precision == "double" else round_config(cfg, dtype)
    x0, v0, R0 = np.zeros(3), np.zeros(3), rot_z(0.3)
    uav = fw.onboard(cfg, cast(x0), cast(v0), cast(R0))
    r = ref.OnboardReference(ref_cfg, C, cast(x0), cast(v0), cast(R0), epsilon=_epsilon(fw))
    assert r.init_status == C.QS_OK
    plant = Plant(cfg.m, cfg.g, x0, v0, R0)
    sc = make_scenario(dt, steps)
    cmp = Comparison()
    compare_step(
        cmp, -1, fb.OnboardOutput(0, r.lam, *[np.zeros(3)] * 5, 0.0, 0),
        ref.OnboardOutputRef(0, r.lam, *[np.zeros(3)] * 5, 0.0, 0),
        c_snapshot(uav), r.snapshot(),
    )  # fmt: skip
    flips: list[tuple[int, int, int, str]] = []
    flag_counts: dict[str, int] = {}
    statuses: dict[int, int] = {}
    outs: list[fb.OnboardOutput] = []
    elapsed = 0.0
    for n in range(steps):
        for q, seq in sc.packets.get(n, []):
            t = uav.time  # reception time in the step clock
            qq = cast(q)
            sc_c = uav.on_command(qq, seq, t)
            # each side stamps with its own step clock: free running, the reference keeps the
            # float build's clock as the exact sum (docs/firmware.md "Clock") and the C's
            # float high part can lie above it by half an ulp: the C's stamp would then be
            # "ahead" of the reference's clock (stamps_ahead is compared)
            sc_r = r.on_command(qq, seq, r.time)
            if sc_c != sc_r:
                cmp.status_mismatch.append((n, sc_c, sc_r))
        if n in sc.gusts:
            plant.v = plant.v + sc.gusts[n]
        x, v, R, dt_n = inject(sc.faults.get(n), plant.x, plant.v, plant.R, dt)
        x, v, R, dt_n = cast(x), cast(v), cast(R), float(cast(dt_n))
        if resync:
            r.load_state(c_snapshot(uav))
        diag = threshold_distances(r, x, v, R, dt_n) if fw.precision == "float" else {}
        t0 = time.perf_counter()
        out_c = uav.step(x, v, R, dt_n)
        elapsed += time.perf_counter() - t0
        out_r = r.step(x, v, R, dt_n)
        outs.append(out_c)
        statuses[out_c.status] = statuses.get(out_c.status, 0) + 1
        for name in fw.flag_names(out_c.flags):
            flag_counts[name] = flag_counts.get(name, 0) + 1
        snap_c, snap_r = c_snapshot(uav), r.snapshot()
        flip = None
        if fw.precision == "float" and out_c.flags != out_r.flags:
            flip = flip_is_marginal(out_c.flags ^ out_r.flags, C, diag, FLIP_MARGIN)
            if flip is not None and out_c.status == out_r.status:
                flips.append((n, out_c.flags, out_r.flags, flip))
        # a threshold flip changes this step's outputs: not scored, unless the statuses
        # differ too (a flip does not explain that; compare_step records it)
        if flip is None or out_c.status != out_r.status:
            compare_step(cmp, n, out_c, out_r, snap_c, snap_r)
        plant.step(out_c.lam, out_c.w, dt)
    return RunResult(cmp, flips, flag_counts, statuses, outs, elapsed)


def _describe(cmp: Comparison, C: ref.HeaderConstants) -> str:
    lines = [cmp.report()]
    for n, fc, fr in cmp.flag_mismatch[:10]:
        lines.append(f"  flags step {n}: C {C.flag_names(fc)} ref {C.flag_names(fr)}")
    for n, sc, sr in cmp.status_mismatch[:10]:
        lines.append(f"  status step {n}: C {sc} ref {sr}")
    for item in cmp.int_mismatch[:10]:
        lines.append(f"  counter step {item[0]}: {item[1]} C {item[2]} ref {item[3]}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# bindings vs header
# ---------------------------------------------------------------------------------------


def _header_decls() -> tuple[dict[str, list[str]], dict[str, list[str]]]:
    """Struct fields and prototype parameters of qs_runtime.h, by an independent regex."""
    text = re.sub(r"/\*.*?\*/", " ", HEADER.read_text(encoding="utf-8"), flags=re.S)
    structs = {}
    for body, name in re.findall(r"typedef\s+struct\s*\{(.*?)\}\s*(\w+)\s*;", text, re.S):
        fields = []
        for decl in body.split(";"):
            decl = decl.strip()
            if decl:
                fields.append(re.match(r".*?(\w+)\s*(\[[^\]]*\])?$", decl, re.S).group(1))
        structs[name] = fields
    protos = {}
    for name, params in re.findall(r"\b(qs_\w+)\s*\(([^;{]*?)\)\s*;", text, re.S):
        protos[name] = [
            re.match(r".*?(\w+)\s*(\[[^\]]*\])?$", p.strip(), re.S).group(1)
            for p in params.split(",")
            if p.strip() and p.strip() != "void"
        ]
    return structs, protos


def test_cdef_covers_every_header_declaration(fw):
    structs, protos = _header_decls()
    assert {"qs_onboard_config_t", "qs_onboard_t", "qs_master_t"} <= set(structs)
    assert {"qs_onboard_step", "qs_master_on_feedback", "qs_status_string"} <= set(protos)
    for name, fields in structs.items():
        ctype = fw.ffi.typeof(name)
        assert [f for f, _ in ctype.fields] == fields, name
    for name, params in protos.items():
        fn = getattr(fw.lib, name)
        assert len(fw.ffi.typeof(fn).args) == len(params), name
    real = fw.ffi.typeof("qs_real").cname
    assert real == ("double" if fw.precision == "double" else "float")
    assert fw.ffi.sizeof("qs_real") == fw.dtype.itemsize


def test_wrappers_refuse_inputs_that_are_not_their_numbers(fw, base_cfg):
    """Each array goes to C as exactly its shape of real numbers: numpy would broadcast a
    scalar position to (x, x, x) or a 1x3 R by rows, parse strings, turn None into NaN and
    drop imaginary parts, and a (1, 3, 3) R0 was flattened row-major (transposed)."""
    uav = fw.onboard(base_cfg)
    master = fw.master(fb.MasterConfig.from_config(qconfig.load(HUMMINGBIRD)))
    eye, zero = np.eye(3), np.zeros(3)
    refused = [
        (lambda: uav.step(0.3, zero, eye, 0.005), ValueError, r"x must have shape \(3,\)"),
        (lambda: uav.step(zero, zero, eye[:1], 0.005), ValueError, r"R .* got \(1, 3\)"),
        (lambda: uav.step(["0", "0", "0"], zero, eye, 0.005), TypeError, "x must be real"),
        (lambda: uav.step(None, zero, eye, 0.005), TypeError, "x must be real numbers"),
        (lambda: uav.step(zero, zero[:2], eye, 0.005), ValueError, "xdot must have shape"),
        (lambda: uav.on_command(0.01, 1, 0.0), ValueError, r"q must have shape \(3,\)"),
        (lambda: uav.on_command(np.array([1j, 0, 0]), 1, 0.0), TypeError, "complex128"),
        (lambda: fw.onboard(base_cfg, 2.0), ValueError, r"x0 must have shape \(3,\)"),
        (lambda: fw.onboard(base_cfg, zero, zero, eye[None]), ValueError, r"\(1, 3, 3\)"),
        (lambda: master.step(0.01, zero, 1e-3), ValueError, r"q must have shape \(3,\)"),
        (lambda: master.step(zero, "abc", 1e-3), TypeError, "qdot must be real"),
        (lambda: master.on_feedback([0.0, 0.0], 0.0), ValueError, "y must have shape"),
        # scalars: int() truncated 2.7 to 2 and parsed "5", float() parsed "0.005"
        (lambda: uav.on_command(zero, 2.7, 0.0), TypeError, "seq must be an integer"),
        (lambda: uav.on_command(zero, True, 0.0), TypeError, "seq must be an integer, got bool"),
        (lambda: uav.on_command(zero, -1, 0.0), ValueError, r"seq = -1 is outside \[0, 1844"),
        (lambda: uav.on_command(zero, 2**64, 0.0), ValueError, "seq = 18446744073709551616"),
        (lambda: uav.on_command(zero, 1, "1.0"), TypeError, "t must be a real number"),
        (lambda: uav.step(zero, zero, eye, "0.005"), TypeError, "dt must be a real number"),
        (lambda: uav.step(zero, zero, eye, None), TypeError, "dt must be a real number"),
        (lambda: uav.set_yaw_rate(np.zeros(2)), TypeError, "w3 must be a real number"),
        (lambda: master.step(zero, zero, None), TypeError, "dt must be a real number"),
        (lambda: master.on_feedback(zero, "0"), TypeError, "t_k must be a real number"),
        # configurations, also when built directly (not through from_config)
        (lambda: base_cfg.replace(vp_max_substeps=2.9), TypeError, "vp_max_substeps must be an"),
        (lambda: base_cfg.replace(vp_max_substeps="8"), TypeError, "vp_max_substeps must be an"),
        (lambda: base_cfg.replace(heading_mode=1.5), TypeError, "heading_mode must be an int"),
        (lambda: base_cfg.replace(heading_mode=True), TypeError, "heading_mode must be an int"),
        (lambda: base_cfg.replace(m="0.5"), TypeError, "OnboardConfig.m must be a real number"),
        (lambda: base_cfg.replace(eta=None), TypeError, "OnboardConfig.eta must be a real"),
        (lambda: base_cfg.replace(heading_ref=(1.0, 0.0, 0.0)), ValueError, "heading_ref"),
        (lambda: base_cfg.replace(obstacles=((0, 0, 0),)), ValueError, r"obstacles\[0\] must be"),
        (lambda: dataclasses.replace(master.config, B=(1.0, 1.0)), ValueError, "MasterConfig.B"),
        (lambda: fb.MasterConfig((1, 1, 1, 1), 1.0, 1.0, 0.1, 1.0), ValueError, "MasterConfig.B"),
        (lambda: dataclasses.replace(master.config, E0="0.1"), TypeError, "MasterConfig.E0"),
        # a view longer than its array read past it (a segfault, not an error)
        (lambda: fw.array_view(fw.ffi.new("qs_real[3]"), 4), ValueError, r"outside \[0, 3\]"),
        (lambda: fw.array_view(fw.ffi.new("qs_real*"), 1), TypeError, "qs_real\\[N\\] array"),
    ]
    for call, kind, message in refused:
        with pytest.raises(kind, match=message):
            call()
    assert uav.state.steps == 0 and uav.state.mailbox.accepted == 0  # nothing reached C
    # what they take: 3 numbers (lists, ints, arrays), R as 3x3 or 9 column-major numbers
    tilted = np.array([[1.0, 0, 0], [0, 0.8, -0.6], [0, 0.6, 0.8]])
    a = fw.onboard(base_cfg).step([0, 0, 0], (0, 0, 0), tilted, 0.005)
    b = fw.onboard(base_cfg).step(zero, zero, tilted.ravel(order="F"), 0.005)
    assert a.status == b.status == fw.lib.QS_OK
    np.testing.assert_array_equal(a.w, b.w)
    assert uav.on_command([0, 0, 0], 1, 0.0) == fw.lib.QS_OK


def test_constants_match_header_text(fw, C):
    for name, value in C.values.items():
        if hasattr(fw.lib, name):
            assert int(getattr(fw.lib, name)) == value, name
    assert {n: v for n, v in fw.constants.items() if n in C.values} == {
        n: C.values[n] for n in fw.constants if n in C.values
    }
    if "QS_REAL_IS_DOUBLE" in fw.constants:  # build-dependent, not in C.values
        assert fw.constants["QS_REAL_IS_DOUBLE"] == (fw.precision == "double")
    assert set(C.flag_bits) == set(fw.flag_bits)
    assert C.QS_FLAG_FAULT == (
        C.QS_FLAG_FAULT_INPUT | C.QS_FLAG_FAULT_ATTITUDE | C.QS_FLAG_FAULT_NUMERIC
    )
    assert C.err_gain(11) == -111


def test_margin_formulas_cover_generated_table(C):
    assert set(C.margin_keys) == set(ref.MARGIN_FORMULAS)
    assert len(C.margin_labels) == len(C.margin_keys)


def test_float_build_flags(fw_float, fw_double):
    assert '-DQS_MATH_F32_HEADER="qs_math_f32.h"' in fw_float.compile_flags
    assert "-fno-math-errno" in fw_float.compile_flags
    assert "-ffp-contract=off" in fw_float.compile_flags
    assert "-DQS_REAL_DOUBLE=1" in fw_double.compile_flags
    assert all(p.name.endswith("_f32.c") for p in fw_float.sources if p.parent.name == "generated")
    assert not any(
        p.name.endswith("_f32.c") for p in fw_double.sources if p.parent.name == "generated"
    )


# ---------------------------------------------------------------------------------------
# closed loop, step by step
# ---------------------------------------------------------------------------------------


def _scenario_coverage(res: RunResult, C: ref.HeaderConstants) -> None:
    for name in (
        "QS_FLAG_NO_COMMAND", "QS_FLAG_LINK_TIMEOUT", "QS_FLAG_FAULT_INPUT",
        "QS_FLAG_FAULT_ATTITUDE", "QS_FLAG_RATE_SATURATED", "QS_FLAG_LAW_INVALID",
        "QS_FLAG_COMMAND_LIMITED",
    ):  # fmt: skip
        assert res.flag_counts.get(name, 0) > 0, f"scenario never raised {name}"
    assert res.statuses.get(C.QS_ERR_INPUT, 0) == 6


def test_closed_loop_double_matches_reference(fw_double, C, base_cfg):
    res = run_closed_loop(fw_double, C, base_cfg)
    msg = _describe(res.cmp, C)
    print(msg)
    assert not res.cmp.status_mismatch, msg
    assert not res.cmp.flag_mismatch, msg
    assert not res.cmp.int_mismatch, msg
    assert res.cmp.max_error() <= DOUBLE_TOL, msg
    _scenario_coverage(res, C)
    for out in res.c_outputs:
        assert np.all(np.isfinite(np.r_[out.lam, out.w, out.y, out.v_e, out.p, out.pdot, out.phi]))


def test_closed_loop_float_one_step(fw_float, C, base_cfg):
    res = run_closed_loop(fw_float, C, base_cfg, resync=True)
    msg = _describe(res.cmp, C) + f"\n  flips: {res.flips}"
    print(msg)
    assert not res.cmp.status_mismatch, msg
    assert not res.cmp.flag_mismatch, msg
    assert not res.cmp.int_mismatch, msg
    assert len(res.flips) <= MAX_FLIPS, msg
    assert res.cmp.max_error() <= FLOAT_STEP_TOL, msg
    _scenario_coverage(res, C)


def test_closed_loop_float_free_running(fw_float, C, base_cfg):
    res = run_closed_loop(fw_float, C, base_cfg, resync=False)
    msg = _describe(res.cmp, C) + f"\n  flips: {res.flips}"
    print(msg)
    assert not res.cmp.status_mismatch, msg
    assert not res.cmp.int_mismatch, msg
    assert not res.cmp.flag_mismatch, msg  # only flips at a threshold are allowed
    assert len(res.flips) <= MAX_FLIPS, msg
    assert res.cmp.max_error() <= FLOAT_RUN_TOL, msg


# ---------------------------------------------------------------------------------------
# discretisation orders
# ---------------------------------------------------------------------------------------

ORDER_T = 3.0
# 50 to 400 Hz.  With the start of docs/firmware.md "Init" (the VP starts with the
# vehicle's velocity, v_e(0) = 0) lambda's observed order from 25 Hz (dt = 0.04) to 50 Hz is
# 0.78: not yet asymptotic there (0.94, 0.98, 0.99 over these steps).
ORDER_DTS = (0.02, 0.01, 0.005, 0.0025)
ORDER_Q = np.array([0.05, 0.0, -0.01])
ORDER_OBSTACLE = qconfig.Obstacle((1.6, 0.45, -0.3), 0.4, 1.2, 1.0)


def measured(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth prescribed UAV motion (the same measured inputs for every dt)."""
    x = np.array([0.3 * math.sin(0.8 * t), 0.2 * (1.0 - math.cos(0.6 * t)), -0.1 * t])
    xdot = np.array([0.24 * math.cos(0.8 * t), 0.12 * math.sin(0.6 * t), -0.1])
    R = rot_z(0.3 + 0.2 * math.sin(0.5 * t)) @ rot_y(0.1 * math.sin(0.7 * t)) @ rot_x(0.05 * t)
    return x, xdot, R


def order_config(base: fb.OnboardConfig) -> fb.OnboardConfig:
    # rate limits out of the way (the clamp feeds neither p nor lambda, but keeps the test
    # free of any saturation), link timeout never reached
    return base.replace(obstacles=(ORDER_OBSTACLE,), command_timeout=1e6, rate_max=(50.0,) * 3)


def order_runtime_final(fw: fb.FirmwareLibrary, cfg: fb.OnboardConfig, dt: float):
    """p(T) and lambda(T) of the runtime (and every flag seen)."""
    x0, v0, R0 = measured(0.0)
    uav = fw.onboard(cfg, x0, v0, R0)
    assert uav.on_command(ORDER_Q, 1, 0.0) == fw.lib.QS_OK
    n = round(ORDER_T / dt)
    seen = 0
    for i in range(n):
        x, v, R = measured(i * dt)
        out = uav.step(x, v, R, dt)
        assert out.status == fw.lib.QS_OK
        seen |= out.flags
    return uav.p, uav.lam, seen


def order_fine_reference(cfg: fb.OnboardConfig) -> tuple[np.ndarray, float, float]:
    """solve_ivp of (11)+(12) for p and of lambda_dot of (9) along the same measurements."""
    obs = ref.obstacle_matrix(cfg, 4)
    bp, eta, kp = cfg.bp, cfg.eta, cfg.bp**2
    x0, v0, R0 = measured(0.0)
    # the start docs/firmware.md "Init" defines: lambda(0) = m g (e3 . R0 e3) (no clamp on
    # this path), the filter state with pdot(0) = xdot0 (11), m pddot(0) = m g e3 -
    # lambda(0) R0 e3 (13) (firmware_reference.start_filter_state)
    lam0 = float(cfg.m * cfg.g * (R0 @ E3)[2])
    assert cfg.thrust_min < lam0 < cfg.thrust_max
    qb0, qbd0 = ref.start_filter_state(cfg, obs, x0, v0, R0, lam0)

    def rhs(t, s):
        qb, qbd, p, lam = s[0:3], s[3:6], s[6:9], s[9]
        qbdd = kp * (ORDER_Q - qb) - 2 * bp * qbd
        pdot, pddot, pdddot, *_ = pn.vp(p, qb, qbd, qbdd, eta, obs)
        x, v, R = measured(t)
        lamdot, _, _ = pn.controller(x, v, R, lam, p, pdot, pddot, pdddot, 0.0, cfg.gains)
        return np.concatenate([qbd, qbdd, pdot, [lamdot]])

    s0 = np.concatenate([qb0, qbd0, x0, [lam0]])
    sol = solve_ivp(rhs, (0.0, ORDER_T), s0, method="DOP853", rtol=1e-13, atol=1e-13)
    assert sol.success
    closest = float(np.min(np.linalg.norm(sol.y[6:9].T - ORDER_OBSTACLE.position, axis=1)))
    return sol.y[6:9, -1], float(sol.y[9, -1]), closest


def observed_orders(errors: list[float]) -> np.ndarray:
    e = np.asarray(errors)
    return np.log2(e[:-1] / e[1:])


def test_discretisation_orders(fw_double, C, base_cfg):
    """docs/firmware.md: VP global error O(dt^3), lambda (forward Euler) O(dt)."""
    cfg = order_config(base_cfg)
    p_ref, lam_ref, closest = order_fine_reference(cfg)
    # the obstacle acts along this path (else (11) would be linear in q)
    assert ORDER_OBSTACLE.r_in < closest < ORDER_OBSTACLE.r_out - 0.2
    ep, el = [], []
    for dt in ORDER_DTS:
        p, lam, seen = order_runtime_final(fw_double, cfg, dt)
        # smooth motion: no sub-stepping, limiting or saturation in this test
        assert seen & ~C.QS_FLAG_NO_COMMAND == 0, C.flag_names(seen)
        ep.append(float(np.linalg.norm(p - p_ref)))
        el.append(abs(lam - lam_ref))
    op, ol = observed_orders(ep), observed_orders(el)
    msg = f"p errors {ep} orders {op}; lambda errors {el} orders {ol}"
    print(msg)
    assert np.all(np.abs(op - 3.0) < 0.3), msg
    assert np.all(np.abs(ol - 1.0) < 0.15), msg


# ---------------------------------------------------------------------------------------
# init: gain refusal, range checks, initial state
# ---------------------------------------------------------------------------------------

GAIN_CASES = {
    "Q_MINOR1": dict(eps=4.4),  # eps > b/m = 4: (6) fails, P still > 0
    "QBAR_MINOR3": dict(epsbar=8.8),  # epsbar > 2 b' = 8, V_p still > 0
    "QBAR_MINOR2": dict(eta=30.0),  # 4 b'^2 epsbar = 192 < eta^2
    "VP_MINOR2": dict(epsbar=10.0),  # b'^2 + 2 b' epsbar - epsbar^2 < 0
    "GAMMA_POSITIVE": dict(gamma=0.0),
}


@pytest.mark.parametrize("case", list(GAIN_CASES))
def test_gain_refusal_names_condition(fw, C, base_cfg, case):
    cfg = base_cfg.replace(**GAIN_CASES[case])
    r = ref.OnboardReference(cfg, C)
    i = C.margin_keys.index("QS_GAIN_MARGIN_" + case)
    assert r.init_status == C.err_gain(i)  # the reference agrees which condition is first
    status, state = fw.init_status(cfg)
    assert status == C.err_gain(i), (status, fw.status_string(status))
    assert fw.gain_condition(status) == i
    key = "QS_GAIN_MARGIN_" + case
    assert key in fw.status_string(status), fw.status_string(status)  # names the condition
    text = fw.status_format(status)  # the full sentence: key and label
    assert key in text and C.margin_labels[i] in text, text
    assert fw.gain_condition_label(i) == C.margin_labels[i]
    assert bytes(fw.ffi.buffer(state)) == bytes(fw.ffi.sizeof("qs_onboard_t"))  # zeroed
    with pytest.raises(fb.FirmwareError) as info:
        fw.onboard(cfg)
    assert info.value.status == status


CONFIG_CASES = {
    "thrust_min_zero": dict(thrust_min=0.0),
    "thrust_max_below_mg": dict(thrust_max=4.0),
    "rate_max_zero": dict(rate_max=(3.0, 0.0, 3.0)),
    "command_timeout_negative": dict(command_timeout=-0.1),
    "command_ramp_zero": dict(command_ramp=0.0),
    "heading_mode_unknown": dict(heading_mode=7),
    "heading_gain_negative": dict(heading_gain=-1.0),
    "heading_ref_not_unit": dict(heading_ref=(2.0, 0.0)),
    "orthonormality_tol_zero": dict(orthonormality_tol=0.0),
    "orthonormality_tol_large": dict(orthonormality_tol=0.2),
    "vp_step_fraction_one": dict(vp_step_fraction=1.0),
    "vp_max_substeps_zero": dict(vp_max_substeps=0),
    "vp_max_substeps_too_many": dict(vp_max_substeps=17),
    "obstacle_r_out_below_r_in": dict(obstacles=(qconfig.Obstacle((3.0, 0, 0), 0.5, 0.4, 1.0),)),
    "obstacle_gain_negative": dict(obstacles=(qconfig.Obstacle((3.0, 0, 0), 0.5, 1.0, -1.0),)),
    "gain_not_finite": dict(k=math.nan),
}


@pytest.mark.parametrize("case", list(CONFIG_CASES))
def test_config_range_refusal(fw, C, base_cfg, case):
    cfg = base_cfg.replace(**CONFIG_CASES[case])
    if case == "heading_mode_unknown":
        r_status = C.QS_ERR_CONFIG  # the reference only knows "hold"/"external"
    else:
        r_status = ref.OnboardReference(cfg, C).init_status
    assert r_status == C.QS_ERR_CONFIG
    status, state = fw.init_status(cfg)
    assert status == C.QS_ERR_CONFIG, (status, fw.status_string(status))
    assert fw.status_string(status) != fw.status_string(C.QS_OK)
    assert fw.config_problem(cfg), "qs_onboard_config_problem names no check"
    assert fw.config_problem(base_cfg) is None
    assert bytes(fw.ffi.buffer(state)) == bytes(fw.ffi.sizeof("qs_onboard_t"))


def test_init_state_matches_reference(fw, C, base_cfg):
    """docs/firmware.md "Init": p = x0, lambda(0) = m g (e3 . R0 e3) clamped with its flag,
    the filter state that gives pdot(0) = xdot0 and v_e(0) = 0."""
    tol = DOUBLE_TOL if fw.precision == "double" else 1e-5
    cfg = base_cfg if fw.precision == "double" else round_config(base_cfg, fw.dtype)
    tilted = rot_z(0.4) @ rot_x(0.2)
    for x0, v0, R0 in (
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), np.eye(3)),  # at rest, level: lambda = m g, qbar = 0
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), tilted),
        ((2.0, 0.3, -0.4), (0.5, -0.2, 0.1), tilted),  # inside r_out: grad phi, H enter
        ((0.0, 0.0, 0.0), (0.0, 0.0, 30.0), tilted),  # fast: the filter takes the velocity
        ((0.0, 0.0, 0.0), (0.0, 0.0, -30.0), rot_x(2.0)),  # e3 . R0 e3 < 0: the thrust floor
    ):
        x0 = np.asarray(x0, dtype=fw.dtype).astype(float)
        v0 = np.asarray(v0, dtype=fw.dtype).astype(float)
        R = np.asarray(R0, dtype=fw.dtype).astype(float)
        uav = fw.onboard(base_cfg, x0, v0, R)
        r = ref.OnboardReference(cfg, C, x0, v0, R)
        snap, rs = uav.snapshot(), r.snapshot()
        for f in ("time", "lam", "qbar", "qbar_dot", "p", "q_used"):
            assert rel_err(snap[f], rs[f]) <= tol, (f, snap[f], rs[f])
        assert snap["flags"] == rs["flags"], (fw.flag_names(snap["flags"]), rs["flags"])
        assert snap["mailbox"]["has_command"] == 0 and snap["steps"] == snap["faults"] == 0


# ---------------------------------------------------------------------------------------
# link supervision and the mailbox
# ---------------------------------------------------------------------------------------


def _lockstep(fw, C, cfg, events, steps, dt, x=None, v=None, R=None):
    """Run C and reference on constant measurements; events[n] = callables(uav, r)."""
    ref_cfg = cfg if fw.precision == "double" else round_config(cfg, fw.dtype)
    x = np.zeros(3) if x is None else x
    v = np.zeros(3) if v is None else v
    R = np.eye(3) if R is None else R
    uav = fw.onboard(cfg, x, v, R)
    r = ref.OnboardReference(ref_cfg, C, x, v, R, epsilon=_epsilon(fw))
    rows = []
    dt = float(fw.dtype.type(dt))
    for n in range(steps):
        for ev in events.get(n, []):
            ev(uav, r)
        out_c, out_r = uav.step(x, v, R, dt), r.step(x, v, R, dt)
        rows.append((out_c, out_r, uav.snapshot(), r.snapshot()))
    return rows


def test_link_timeout_ramp_and_flag(fw, C, base_cfg):
    cfg = base_cfg.replace(command_timeout=0.5, command_ramp=1.0)
    q1, q2 = np.array([0.02, -0.01, 0.005]), np.array([-0.01, 0.0, 0.0])
    dt = 0.01
    # Stamped 7 ms before the first step's clock (a stamp ahead of it would be aged from the
    # step instead) and away from the threshold: age never equals the timeout exactly.
    t_cmd = -0.007
    fresh_at = 180  # 1.8 s: after the ramp reached 0 (0.5 + 1 s of ramp)

    def send(q, seq):
        def ev(uav, r):
            t = float(fw.dtype.type(t_cmd if seq == 1 else uav.time))
            assert (
                uav.on_command(q, seq, t)
                == r.on_command(np.asarray(q, fw.dtype).astype(float), seq, t)
                == C.QS_OK
            )

        return ev

    rows = _lockstep(fw, C, cfg, {0: [send(q1, 1)], fresh_at: [send(q2, 2)]}, 220, dt)
    tol = DOUBLE_TOL if fw.precision == "double" else 1e-5
    timeout_steps = []
    for n, (out_c, out_r, sc, sr) in enumerate(rows):
        t_n = n * dt
        age = t_n - t_cmd
        timed_out = C.QS_FLAG_LINK_TIMEOUT & out_c.flags
        assert (C.QS_FLAG_LINK_TIMEOUT & out_r.flags) == timed_out, n
        if n < fresh_at:
            expect = q1 * (np.clip(1.0 - (age - 0.5) / 1.0, 0.0, 1.0) if age > 0.5 else 1.0)
            assert bool(timed_out) == (age > 0.5), (n, fw.flag_names(out_c.flags))
        else:
            expect = q2
            assert not timed_out, n  # the flag clears with the fresh packet
        assert rel_err(sc["q_used"], expect) <= tol, (n, sc["q_used"], expect)
        assert rel_err(sc["q_used"], sr["q_used"]) <= tol, n
        assert out_c.flags == out_r.flags, (n, fw.flag_names(out_c.flags), out_r.flags)
        if timed_out:
            timeout_steps.append(n)
    assert timeout_steps[0] == 50 and timeout_steps[-1] == fresh_at - 1
    # after the ramp q(k) = 0 exactly, and the VP has come to rest (no obstacle near)
    assert np.all(rows[fresh_at - 1][2]["q_used"] == 0.0)


def test_command_stamped_ahead_is_aged_from_its_step(fw, C, base_cfg):
    """A stamp far ahead of the clock would never age: the command is aged from the step
    that reads it (counted in stamps_ahead), so the timeout fires 0.5 s after that step."""
    cfg = base_cfg.replace(command_timeout=0.5, command_ramp=1.0)
    q1 = np.array([0.02, -0.01, 0.005])
    dt, read_at = 0.01, 5

    def send(uav, r):
        assert uav.on_command(q1, 1, 1e6) == r.on_command(q1.astype(fw.dtype), 1, 1e6) == C.QS_OK

    rows = _lockstep(fw, C, cfg, {read_at: [send]}, 120, dt)
    timed_out = [n for n, (out_c, *_) in enumerate(rows) if out_c.flags & C.QS_FLAG_LINK_TIMEOUT]
    for out_c, out_r, sc, sr in rows:
        assert out_c.flags == out_r.flags
        assert rel_err(sc["q_used"], sr["q_used"]) <= (
            DOUBLE_TOL if fw.precision == "double" else 1e-5
        )
    assert timed_out[0] == read_at + 51  # age (n - read_at) dt > 0.5 first at 51 steps
    assert rows[-1][2]["stamps_ahead"] == 1


def test_command_limit_matches_reference_at_the_bound_and_beyond(fw, C, base_cfg):
    """qs_onboard_on_command against the reference (which decides in the build's precision,
    as the header specifies): commands within a few ulps of command_norm_max either side,
    far beyond it and beyond q . q overflow; status, flag and stored q agree exactly, and a
    stored norm stays within command_norm_max (1 + 3 eps)."""
    dtype = fw.dtype.type
    cfg = base_cfg if fw.precision == "double" else round_config(base_cfg, fw.dtype)
    uav = fw.onboard(cfg, np.zeros(3), np.zeros(3), np.eye(3))
    r = ref.OnboardReference(cfg, C, np.zeros(3), np.zeros(3), np.eye(3), epsilon=_epsilon(fw))
    rng = np.random.default_rng(17)
    bound = float(dtype(cfg.command_norm_max))
    eps = float(np.finfo(dtype).eps)
    limited = 0
    for k in range(3000):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        if k % 3 == 0:
            scale = bound * (1.0 + eps * rng.integers(-8, 9))  # at the bound
        elif k % 3 == 1:
            scale = bound * 10.0 ** rng.uniform(-2.0, 6.0)
        else:
            scale = 10.0 ** rng.uniform(18.0, 30.0) if fw.precision == "float" else 1e200
        q = (d * scale).astype(dtype).astype(float)
        sc_c, sc_r = uav.on_command(q, k + 1, 0.0), r.on_command(q, k + 1, 0.0)
        assert sc_c == sc_r, (k, q)
        mb = uav.snapshot()["mailbox"]
        assert mb["has_command"] == r.mailbox.has_command, (k, q)
        assert np.array_equal(mb["q"].astype(float), r.mailbox.q), (k, q)
        if sc_c == C.QS_OK:
            assert np.linalg.norm(mb["q"].astype(float)) <= bound * (1 + 3 * eps)
            limited += bool(mb["has_command"] & C.QS_FLAG_COMMAND_LIMITED)
    assert 1200 < limited < 3000  # both sides of the bound, and refusals, were exercised
    assert uav.snapshot()["mailbox"]["ignored"] > 0 or fw.precision == "double"


def test_stale_packets_ignored_and_counted(fw, C, base_cfg):
    uav = fw.onboard(base_cfg)
    r = ref.OnboardReference(base_cfg, C)
    sequence = [
        ((0.01, 0.0, 0.0), 0, 0.00, "QS_OK"),  # the first packet: accepted whatever its seq
        ((0.02, 0.0, 0.0), 0, 0.01, "QS_ERR_STALE"),  # duplicate sequence number
        ((0.03, 0.0, 0.0), 5, 0.02, "QS_OK"),
        ((0.04, 0.0, 0.0), 3, 0.03, "QS_ERR_STALE"),  # older
        ((0.05, 0.0, 0.0), 5, 0.04, "QS_ERR_STALE"),  # duplicate
        ((math.nan, 0.0, 0.0), 9, 0.05, "QS_ERR_INPUT"),  # non-finite q
        ((0.06, 0.0, 0.0), 10, math.inf, "QS_ERR_INPUT"),  # non-finite t
        ((0.07, 0.0, 0.0), 2**40, 0.06, "QS_OK"),  # 64-bit sequence numbers
        ((0.08, 0.0, 0.0), 2**40 - 1, 0.07, "QS_ERR_STALE"),
    ]
    for q, seq, t, expect in sequence:
        st_c = uav.on_command(q, seq, t)
        st_r = r.on_command(q, seq, t)
        assert st_r == getattr(C, expect)
        assert st_c == st_r, (q, seq, t, st_c, fw.status_string(st_c))
    snap = uav.snapshot()["mailbox"]
    assert (snap["accepted"], snap["ignored"]) == (r.mailbox.accepted, r.mailbox.ignored) == (3, 6)
    assert snap["seq"] == 2**40 and snap["generation"] % 2 == 0
    out = uav.step(np.zeros(3), np.zeros(3), np.eye(3), 0.005)
    assert np.allclose(uav.q_used, (0.07, 0.0, 0.0), rtol=1e-6)
    assert not out.flags & (C.QS_FLAG_NO_COMMAND | C.QS_FLAG_LINK_TIMEOUT)


# ---------------------------------------------------------------------------------------
# the clock (docs/firmware.md "Clock"): compensated, against exact summation
# ---------------------------------------------------------------------------------------

CLOCK_STEPS = 120_000  # 10 min at 200 Hz


def _exact_clock(start: float, n: int, dt: float) -> Fraction:
    """``start + n dt`` in exact rational arithmetic (the sum of n equal qs_real steps)."""
    return Fraction(start) + n * Fraction(dt)


def _clock_bound(start: float, n: int, dt: float, u: float = 2.0**-24) -> Fraction:
    """The clock's rigorous error bound: ``2 u^2 (time + dt)`` per advance (docs/firmware.md)."""
    return n * 2 * Fraction(u) ** 2 * (Fraction(start) + n * Fraction(dt))


def test_clock_reference_float32_against_exact_sum():
    """The spec's clock in float32 arithmetic follows the exact sum; a plain sum does not."""
    dt = np.float32(0.005)
    hi, lo = np.float32(0.0), np.float32(0.0)
    worst = Fraction(0)
    for n in range(1, CLOCK_STEPS + 1):
        hi, lo = ref.clock_advance(hi, lo, dt)
        assert type(hi) is np.float32 and type(lo) is np.float32  # no double on the way
        if n % 1000 == 0:
            clock = Fraction(float(hi)) + Fraction(float(lo))
            worst = max(worst, abs(clock - _exact_clock(0, n, float(dt))))
            assert abs(float(lo)) <= 0.5 * float(np.spacing(hi))  # hi is the clock rounded
    naive = np.add.accumulate(np.full(CLOCK_STEPS, dt, dtype=np.float32))  # sequential float sum
    naive_err = abs(Fraction(float(naive[-1])) - _exact_clock(0, CLOCK_STEPS, float(dt)))
    print(f"10 min at 200 Hz: compensated {float(worst):.3g} s, plain {float(naive_err):.3g} s")
    assert worst == 0  # the partial sums n dt fit two floats: exact
    assert naive_err > 0.4  # the drift that the compensated clock removes (0.43 s)
    # Late starts, 5 ms and 1 ms steps: within the bound; from 2^17 s a plain float sum no
    # longer moves (half an ulp of the time exceeds the step).
    for start in (36 * 3600.0, 2.0**17, 48 * 3600.0, 72 * 3600.0):
        for dt in (np.float32(0.005), np.float32(0.001)):
            hi, lo = np.float32(start), np.float32(0.0)
            assert float(hi) == start
            for _ in range(2000):
                hi, lo = ref.clock_advance(hi, lo, dt)
            clock = Fraction(float(hi)) + Fraction(float(lo))
            err = abs(clock - _exact_clock(start, 2000, float(dt)))
            assert err <= _clock_bound(start, 2000, float(dt)), (start, dt, float(err))
            if start >= 2.0**17:
                assert np.float32(start) + dt == np.float32(start)  # plain float: stuck


def test_clock_c_matches_spec_and_exact_sum(fw):
    """The C clock equals the spec's arithmetic in qs_real bit for bit, and the exact sum."""
    real = fw.dtype.type
    u = 2.0**-24 if fw.precision == "float" else 2.0**-53
    dt = real(0.005)
    uav = fw.onboard(fb.OnboardConfig.from_config(qconfig.load(HUMMINGBIRD)))
    ffi, st = fw.ffi, uav.state
    x, v = ffi.new("qs_real[3]"), ffi.new("qs_real[3]")
    R, out = ffi.new("qs_real[9]", [1, 0, 0, 0, 1, 0, 0, 0, 1]), ffi.new("qs_onboard_output_t*")
    step = fw.lib.qs_onboard_step
    for start in (0.0, 48 * 3600.0):
        st.time, st.time_lo = start, 0.0
        hi, lo = real(start), real(0.0)
        for n in range(1, CLOCK_STEPS // 2 + 1):
            assert step(st, x, v, R, float(dt), out) == fw.lib.QS_OK
            hi, lo = ref.clock_advance(hi, lo, dt)
            if n % 500 == 0:
                assert (real(st.time), real(st.time_lo)) == (hi, lo), (start, n)
        exact = _exact_clock(start, CLOCK_STEPS // 2, float(dt))
        err = abs(Fraction(float(st.time)) + Fraction(float(st.time_lo)) - exact)
        assert err <= _clock_bound(start, CLOCK_STEPS // 2, float(dt), u), (start, float(err))
        half_ulp = Fraction(float(np.spacing(real(st.time)))) / 2
        assert abs(Fraction(float(st.time)) - exact) <= half_ulp  # time: the clock rounded


@pytest.mark.parametrize("hours", [36, 48])
def test_link_timeout_fires_after_hours(fw, C, base_cfg, hours):
    """At 36 h and 48 h (a plain float clock would run 1.56x fast / stand still): the link
    timeout fires at its nominal age, the ramp reaches 0, C and reference agree."""
    cfg = base_cfg.replace(command_timeout=0.5025, command_ramp=1.0)  # between two steps
    rcfg = cfg if fw.precision == "double" else round_config(cfg, fw.dtype)
    uav = fw.onboard(cfg)
    r = ref.OnboardReference(rcfg, C)
    start = hours * 3600.0
    uav.state.time, uav.state.time_lo = start, 0.0
    r.load_state(c_snapshot(uav))
    dt = float(fw.dtype.type(0.005))
    q = np.array([0.02, -0.01, 0.005])
    stamp = uav.time  # the clock rounded to qs_real: here exactly the start
    assert uav.on_command(q, 1, stamp) == r.on_command(q.astype(fw.dtype).astype(float), 1, stamp)
    tol = DOUBLE_TOL if fw.precision == "double" else 1e-5
    first = None
    x, v, R = np.zeros(3), np.zeros(3), np.eye(3)
    for k in range(330):
        oc, orf = uav.step(x, v, R, dt), r.step(x, v, R, dt)
        assert oc.status == orf.status == C.QS_OK
        assert oc.flags == orf.flags, (k, fw.flag_names(oc.flags), C.flag_names(orf.flags))
        assert rel_err(uav.q_used, r.q_used) <= tol, k
        if oc.flags & C.QS_FLAG_LINK_TIMEOUT and first is None:
            first = k
    assert first == 101  # the first k with k dt > 0.5025 s
    assert np.all(uav.q_used == 0.0)  # ramp over at k dt > 1.5025 s
    clock = Fraction(uav.time) + Fraction(float(uav.state.time_lo))
    u = 2.0**-24 if fw.precision == "float" else 2.0**-53
    assert abs(clock - _exact_clock(start, 330, dt)) <= _clock_bound(start, 330, dt, u)
    if fw.precision == "float" and hours == 48:
        assert np.float32(start) + np.float32(dt) == np.float32(start)  # plain float: stuck


# ---------------------------------------------------------------------------------------
# faults: safe command, no NaN, state frozen
# ---------------------------------------------------------------------------------------


def _fault_cases(dtype: np.dtype) -> dict[str, tuple[Callable, str, str]]:
    huge = float(np.finfo(dtype).max) / 1.5  # finite, but b * huge overflows

    def mod(i, value):
        def f(x, v, R, dt):
            arrs = [x.copy(), v.copy(), R.copy()]
            arrs[i].flat[0] = value
            return (*arrs, dt)

        return f

    return {
        "x_nan": (mod(0, math.nan), "QS_FLAG_FAULT_INPUT", "QS_ERR_INPUT"),
        "x_inf": (mod(0, math.inf), "QS_FLAG_FAULT_INPUT", "QS_ERR_INPUT"),
        "xdot_nan": (mod(1, math.nan), "QS_FLAG_FAULT_INPUT", "QS_ERR_INPUT"),
        "R_nan": (mod(2, math.nan), "QS_FLAG_FAULT_INPUT", "QS_ERR_INPUT"),
        "R_scaled": (
            lambda x, v, R, dt: (x, v, 1.01 * R, dt),
            "QS_FLAG_FAULT_ATTITUDE",
            "QS_ERR_INPUT",
        ),
        "R_reflection": (
            lambda x, v, R, dt: (x, v, R @ np.diag([1.0, -1.0, 1.0]), dt),
            "QS_FLAG_FAULT_ATTITUDE",
            "QS_ERR_INPUT",
        ),
        "dt_zero": (lambda x, v, R, dt: (x, v, R, 0.0), "QS_FLAG_FAULT_INPUT", "QS_ERR_INPUT"),
        "dt_negative": (lambda x, v, R, dt: (x, v, R, -dt), "QS_FLAG_FAULT_INPUT", "QS_ERR_INPUT"),
        "dt_nan": (lambda x, v, R, dt: (x, v, R, math.nan), "QS_FLAG_FAULT_INPUT", "QS_ERR_INPUT"),
        "dt_inf": (lambda x, v, R, dt: (x, v, R, math.inf), "QS_FLAG_FAULT_INPUT", "QS_ERR_INPUT"),
        "xdot_overflow": (mod(1, huge), "QS_FLAG_FAULT_NUMERIC", "QS_ERR_NUMERIC"),
    }


@pytest.mark.parametrize("case", list(_fault_cases(np.dtype(np.float64))))
def test_fault_gives_safe_command(fw, C, base_cfg, case):
    inject_fn, flag, status = _fault_cases(fw.dtype)[case]
    cfg = base_cfg
    uav = fw.onboard(cfg, R0=rot_z(0.2))
    uav.on_command([0.02, 0.0, 0.0], 1, 0.0)
    x, v, R, dt = np.array([0.01, 0.0, 0.0]), np.zeros(3), rot_z(0.2), 0.005
    for _ in range(20):  # move away from the initial state first
        uav.step(x, v, R, dt)
    before = uav.snapshot()
    out = uav.step(*inject_fn(x, v, R, dt))
    after = uav.snapshot()
    assert out.status == getattr(C, status), (out.status, fw.status_string(out.status))
    assert out.flags == getattr(C, flag), fw.flag_names(out.flags)
    assert after["flags"] == out.flags
    values = np.r_[out.lam, out.w, out.y, out.v_e, out.p, out.pdot, out.phi]
    assert np.all(np.isfinite(values))
    mg = float(fw.dtype.type(cfg.m * cfg.g))
    assert out.lam == pytest.approx(min(max(mg, cfg.thrust_min), cfg.thrust_max), rel=1e-6)
    assert np.all(out.w == 0) and np.all(out.y == 0) and np.all(out.v_e == 0)
    assert np.all(out.pdot == 0) and out.phi == 0
    assert np.array_equal(out.p, before["p"])
    for f in ("lam", "qbar", "qbar_dot", "p", "q_used"):
        assert np.array_equal(after[f], before[f]), f  # not advanced
    dt_used = inject_fn(x, v, R, dt)[3]
    advanced = math.isfinite(dt_used) and dt_used > 0
    expect_time = before["time"] + (float(fw.dtype.type(dt_used)) if advanced else 0.0)
    assert after["time"] == pytest.approx(expect_time, rel=1e-6)
    assert (after["steps"], after["faults"]) == (before["steps"], before["faults"] + 1)
    nxt = uav.step(x, v, R, dt)  # recovers at once
    assert nxt.status == C.QS_OK and not nxt.flags & C.QS_FLAG_FAULT


# ---------------------------------------------------------------------------------------
# the VP never enters r_in
# ---------------------------------------------------------------------------------------

DENSE_OBSTACLES = (
    qconfig.Obstacle((2.0, 0.75, 0.0), 0.5, 1.0, 0.002),
    qconfig.Obstacle((2.0, -0.75, 0.0), 0.5, 1.0, 0.002),
    qconfig.Obstacle((3.6, 0.0, 0.0), 0.6, 1.3, 0.002),
    qconfig.Obstacle((3.0, 0.2, -0.9), 0.4, 0.9, 0.002),
)


@pytest.mark.parametrize("variant", ["substeps", "limited"])
def test_vp_never_enters_r_in_dense_approach(fw, C, base_cfg, variant):
    """A fast VP (eta q = 1.2 m/s) pushed through a gap and into an obstacle at 50 Hz."""
    if variant == "substeps":
        cfg = base_cfg.replace(obstacles=DENSE_OBSTACLES, vp_max_substeps=8)
        dt = 0.02
    else:  # no sub-steps allowed at 20 Hz: the displacement limit must hold the VP off
        cfg = base_cfg.replace(obstacles=DENSE_OBSTACLES, vp_max_substeps=1)
        dt = 0.05
    cfg = cfg.replace(rate_max=(50.0,) * 3, thrust_max=100.0, command_timeout=1e6)
    steps = round(8.0 / dt)
    obs = ref.obstacle_matrix(cfg, 4)
    uav = fw.onboard(cfg)
    r = reference_for(fw, C, cfg)
    q = np.array([0.12, 0.0, 0.0])
    uav.on_command(q, 1, 0.0)
    r.on_command(q.astype(fw.dtype).astype(float), 1, 0.0)
    seen = 0
    min_gap, ref_min_gap = math.inf, math.inf
    cmp = Comparison()
    x, v = np.zeros(3), np.zeros(3)
    for n in range(steps):
        if n == steps // 2:  # turn towards the obstacle above the gap
            q2 = np.array([0.06, 0.02, -0.1])
            t = uav.time
            uav.on_command(q2, 2, t)
            r.on_command(q2.astype(fw.dtype).astype(float), 2, t)
        if fw.precision == "double":
            # near r_in a 1-ulp difference of p is amplified by the potential's derivatives
            # (~ (r_in/gap)^n, see test_vp_very_near_r_in_within_conditioning): compare one
            # step at a time from the C's state
            r.load_state(c_snapshot(uav))
        out = uav.step(x, v, np.eye(3), dt)
        if fw.precision == "double":
            out_r = r.step(x, v, np.eye(3), dt)
            compare_step(cmp, n, out, out_r, c_snapshot(uav), r.snapshot())
            ref_min_gap = min(ref_min_gap, out_r.min_gap)
        assert out.status == C.QS_OK, (n, fw.flag_names(out.flags))
        seen |= out.flags
        gaps = np.linalg.norm(uav.p[:, None] - obs[0:3], axis=0) - obs[3]
        min_gap = min(min_gap, float(gaps.min()))
        x, v = out.p, out.pdot  # the UAV follows its reference (x = p)
    assert min_gap > 0.0
    expected = C.QS_FLAG_VP_SUBSTEPPED if variant == "substeps" else C.QS_FLAG_VP_STEP_LIMITED
    assert seen & expected, fw.flag_names(seen)
    assert min_gap < 0.05, min_gap  # the approach is really dense
    if fw.precision == "double":
        assert ref_min_gap > 0.0
        msg = _describe(cmp, C)
        assert not cmp.flag_mismatch and not cmp.status_mismatch, msg
        assert cmp.max_error() <= DOUBLE_TOL, msg


@pytest.mark.parametrize("refuse_every", [0, 3])
def test_rounding_band_moves_are_checked_by_the_next_step(fw, C, base_cfg, refuse_every):
    """Item 5 within rounding of r_in (vp_step_fraction so near 1 that the whole approach is
    in the band): every move is provisional and checked by the next step's evaluation at its
    end.  With refuse_every = 3, every third step after a provisional move runs with obstacle
    0's gain at the largest qs_real in the packed table (the C's and the reference's), so
    that evaluation overflows: the step refuses the move (QS_FLAG_VP_MOVE_REFUSED), tracks the
    move's start with the evaluation made there, and the VP holds.  C and the independent
    reference agree step by step (double build, from the C's state), and the VP never enters
    r_in."""
    fraction = 1.0 - 4.0 * _epsilon(fw)  # the largest few qs_real below 1: all in the band
    cfg = base_cfg.replace(
        obstacles=(qconfig.Obstacle((1.0, 0.0, 0.0), 0.5, 1.0, 0.002),),
        vp_step_fraction=fraction,
        rate_max=(50.0,) * 3,
        thrust_max=100.0,
        command_timeout=1e6,
    )
    dt = 0.02
    uav = fw.onboard(cfg)
    r = reference_for(fw, C, cfg)
    q = np.array([0.05, 0.0, 0.0])  # eta q = 0.5 m/s straight at the obstacle
    uav.on_command(q, 1, 0.0)
    r.on_command(q.astype(fw.dtype).astype(float), 1, 0.0)
    huge = float(np.finfo(fw.dtype).max)
    cmp = Comparison()
    x, v = np.zeros(3), np.zeros(3)
    refused = pending_steps = 0
    min_gap = math.inf
    for n in range(300):
        poison = refuse_every and uav.snapshot()["vp_pending"] and n % refuse_every == 0
        if fw.precision == "double":
            r.load_state(c_snapshot(uav))
        gain = float(uav.state.obstacle_table[5])
        if poison:
            uav.state.obstacle_table[5] = huge
            r.obs[5, 0] = huge
        start = uav.snapshot()
        out = uav.step(x, v, np.eye(3), dt)
        if fw.precision == "double":
            with np.errstate(over="ignore", invalid="ignore"):  # the poisoned evaluation
                out_r = r.step(x, v, np.eye(3), dt)
            compare_step(cmp, n, out, out_r, c_snapshot(uav), r.snapshot())
        uav.state.obstacle_table[5] = gain
        r.obs[5, 0] = gain
        assert out.status == C.QS_OK, (n, fw.flag_names(out.flags))
        if out.flags & C.QS_FLAG_VP_MOVE_REFUSED:
            refused += 1
            assert poison, n  # only a poisoned evaluation is refused here
            # the reference is the move's start with the evaluation made there; the VP holds
            assert np.array_equal(out.p, start["vp_move_start"])
            assert np.array_equal(out.pdot, start["vp_move_start_eval"]["pdot"])
            assert np.array_equal(uav.p, start["vp_move_start"])
            assert not uav.snapshot()["vp_pending"]
        else:
            assert not poison, n
        pending_steps += uav.snapshot()["vp_pending"]
        gaps = np.linalg.norm(uav.p - np.array([1.0, 0.0, 0.0])) - 0.5
        min_gap = min(min_gap, float(gaps))
        x, v = out.p, out.pdot  # the UAV follows its reference (x = p)
    assert min_gap > 0.0
    assert min_gap < 0.05, min_gap  # it approached the obstacle
    assert pending_steps > 200, pending_steps  # the moves were in the band
    assert (refused > 20) == bool(refuse_every), refused
    if fw.precision == "double":
        msg = _describe(cmp, C)
        assert not cmp.flag_mismatch and not cmp.status_mismatch, msg
        assert not cmp.int_mismatch, msg
        assert cmp.max_error() <= DOUBLE_TOL, msg


SLIDE_OBSTACLE = qconfig.Obstacle((2.0, 0.05, 0.0), 0.5, 1.0, 0.002)
SLIDE_Q = np.array([0.12, 0.0, 0.0])  # eta q = 1.2 m/s straight at the obstacle
SLIDE_T = 8.0
SLIDE_DT = 0.02  # 50 Hz


def slide_exact_path(cfg: fb.OnboardConfig, dt: float, T: float) -> np.ndarray:
    """p(n dt), n = 1 .. T/dt, of (11)+(12) under the constant command (solve_ivp, DOP853)."""
    obs = ref.obstacle_matrix(cfg, 4)
    bp, eta = cfg.bp, cfg.eta

    def rhs(t, s):
        qb, qbd, p = s[0:3], s[3:6], s[6:9]
        qbdd = bp**2 * (SLIDE_Q - qb) - 2.0 * bp * qbd
        return np.concatenate([qbd, qbdd, pn.vp(p, qb, qbd, qbdd, eta, obs)[0]])

    ts = dt * np.arange(1, round(T / dt) + 1)
    sol = solve_ivp(rhs, (0.0, T), np.zeros(9), method="DOP853", rtol=1e-12, atol=1e-12, t_eval=ts)
    assert sol.success
    return sol.y[6:9].T


def slide_runtime_path(fw: fb.FirmwareLibrary, cfg: fb.OnboardConfig, dt: float, T: float):
    """p after each step of the runtime (UAV on its reference) and every flag seen."""
    uav = fw.onboard(cfg)
    assert uav.on_command(SLIDE_Q, 1, 0.0) == fw.lib.QS_OK
    x, v = np.zeros(3), np.zeros(3)
    path, seen = [], 0
    for _ in range(round(T / dt)):
        out = uav.step(x, v, np.eye(3), dt)
        assert out.status == fw.lib.QS_OK, fw.flag_names(out.flags)
        seen |= out.flags
        path.append(uav.p.copy())
        x, v = out.p, out.pdot
    return np.array(path), seen


def test_substeps_follow_exact_vp_where_limiting_alone_does_not(fw_double, C, base_cfg):
    """Item 5's trade-off (docs/firmware.md): near r_in a step that is only limited lags the
    VP of (11), and sub-steps restore it.

    At 50 Hz the VP slides around an obstacle 3 cm from its r_in (exact path: solve_ivp of
    (11)+(12)).  With sub-steps the runtime stays within 1 mm of it; limited to one step per
    dt, the VP is held back every step near the obstacle and ends tens of cm away.
    """
    cfg = base_cfg.replace(
        obstacles=(SLIDE_OBSTACLE,), rate_max=(50.0,) * 3, thrust_max=100.0, command_timeout=1e6
    )
    exact = slide_exact_path(cfg, SLIDE_DT, SLIDE_T)
    gap = np.linalg.norm(exact - SLIDE_OBSTACLE.position, axis=1) - SLIDE_OBSTACLE.r_in
    assert 0.0 < gap.min() < 0.05  # the exact path really passes close to r_in
    sub, seen_sub = slide_runtime_path(fw_double, cfg.replace(vp_max_substeps=8), SLIDE_DT, SLIDE_T)
    lim, seen_lim = slide_runtime_path(fw_double, cfg.replace(vp_max_substeps=1), SLIDE_DT, SLIDE_T)
    err_sub = float(np.max(np.linalg.norm(sub - exact, axis=1)))
    err_lim = float(np.max(np.linalg.norm(lim - exact, axis=1)))
    assert seen_sub & C.QS_FLAG_VP_SUBSTEPPED, C.flag_names(seen_sub)
    assert seen_lim & C.QS_FLAG_VP_STEP_LIMITED, C.flag_names(seen_lim)
    assert err_sub < 1e-3, (err_sub, err_lim)  # observed 2.8e-4
    assert err_lim > 100.0 * err_sub, (err_sub, err_lim)  # observed 0.80 m


# ---------------------------------------------------------------------------------------
# master side
# ---------------------------------------------------------------------------------------


def test_master_matches_reference(fw, C):
    hb = qconfig.load(HUMMINGBIRD)
    mcfg = fb.MasterConfig.from_config(hb, q0=(0.01, -0.02, 0.0))
    dtype = fw.dtype
    cast = lambda a: np.asarray(a, dtype=float).astype(dtype).astype(float)  # noqa: E731
    rcfg = fb.MasterConfig(
        *(tuple(cast(getattr(mcfg, f))) for f in ("B", "K1", "K")),
        float(cast(mcfg.E0)), float(cast(mcfg.E_max)), tuple(cast(mcfg.q0)),
    )  # fmt: skip
    m = fw.master(mcfg)
    r = ref.MasterReference(rcfg, C)
    assert r.init_status == C.QS_OK
    tol = DOUBLE_TOL if fw.precision == "double" else 1e-4
    dt = float(cast(0.001))
    cmp = Comparison()
    flips = 0
    t_feedback = 0.0
    for n in range(5000):  # 5 s at 1 kHz, feedback at 50 Hz with jitter
        t = n * 0.001
        q = cast(0.05 * np.array([math.sin(3 * t), math.sin(5 * t + 1), 0.5 * math.cos(2 * t)]))
        qd = cast(0.05 * np.array([3 * math.cos(3 * t), 5 * math.cos(5 * t + 1), -math.sin(2 * t)]))
        (st_c, tau_c), (st_r, tau_r) = m.step(q, qd, dt), r.step(q, qd, dt)
        assert st_c == st_r == C.QS_OK
        cmp.add("tau", rel_err(tau_c, tau_r), n)
        if n % 20 == 7:
            t_feedback += 0.02 + (0.003 if n % 60 == 7 else -0.002)
            tk = float(cast(t_feedback))
            # y jumps around: a large set-position change needs energy -> projections
            y = cast(0.08 * np.array([math.sin(7 * t), math.cos(11 * t), math.sin(13 * t)]))
            assert m.on_feedback(y, tk) == r.on_feedback(y, tk) == C.QS_OK
            sc, sr = m.snapshot(), r.snapshot()
            for f in ("ybar", "E", "q_hi", "q_lo", "q_last", "t_last", "Dmin_last", "discarded"):
                cmp.add(f, rel_err(sc[f], sr[f]), n)
            if (sc["flags"], sc["projections"]) != (sr["flags"], sr["projections"]):
                flips += 1
                r.projections, r.flags = sc["projections"], sc["flags"]
                r.ybar, r.E = sc["ybar"].astype(float), sc["E"]  # continue from the C
            assert sc["feedbacks"] == sr["feedbacks"]
        sc = m.snapshot()
        for f in ("q_hi", "q_lo", "q_last", "time"):
            cmp.add(f, rel_err(sc[f], r.snapshot()[f]), n)
    msg = cmp.report() + f"\n  projection flips {flips}, projections {r.projections}"
    print(msg)
    assert r.projections > 10  # PSPM was active
    assert cmp.max_error() <= tol, msg
    assert flips == 0 if fw.precision == "double" else flips <= 2, msg
    # bad feedback: ignored
    before = m.snapshot()
    assert m.on_feedback([math.nan, 0, 0], t_feedback + 1) == C.QS_ERR_INPUT
    assert m.on_feedback([0, 0, 0], t_feedback - 1) == C.QS_ERR_INPUT
    st, tau = m.step([math.inf, 0, 0], [0, 0, 0], dt)
    assert st == C.QS_ERR_INPUT and np.all(tau == 0)
    after = m.snapshot()
    for f in ("ybar", "E", "feedbacks", "t_last"):
        assert np.array_equal(after[f], before[f]), f


def test_mailbox_busy_keeps_previous_command(fw, C, base_cfg):
    """A writer holding the sequence lock (generation odd) during all the reader's attempts."""
    cfg = base_cfg
    uav = fw.onboard(cfg)
    r = reference_for(fw, C, cfg)
    x, v, R, dt = np.zeros(3), np.zeros(3), np.eye(3), float(fw.dtype.type(0.005))
    q1, q2 = np.array([0.02, 0.0, 0.0]), np.array([0.0, -0.03, 0.0])
    tol = DOUBLE_TOL if fw.precision == "double" else 1e-5

    def both(busy: bool):
        r.mailbox_busy = busy
        oc, orf = uav.step(x, v, R, dt), r.step(x, v, R, dt)
        assert oc.flags == orf.flags, (fw.flag_names(oc.flags), C.flag_names(orf.flags))
        assert rel_err(uav.q_used, r.q_used) <= tol
        return oc

    uav.state.mailbox.generation += 1  # busy before any command was read: q = 0
    out = both(True)
    assert out.flags & C.QS_FLAG_MAILBOX_BUSY and out.flags & C.QS_FLAG_NO_COMMAND
    uav.state.mailbox.generation += 1
    for q, seq in ((q1, 1),):
        uav.on_command(q, seq, uav.time)
        r.on_command(q.astype(fw.dtype).astype(float), seq, uav.time)
    out = both(False)
    assert not out.flags & (C.QS_FLAG_MAILBOX_BUSY | C.QS_FLAG_NO_COMMAND)
    assert np.allclose(uav.q_used, q1, rtol=1e-6)
    uav.on_command(q2, 2, uav.time)
    r.on_command(q2.astype(fw.dtype).astype(float), 2, uav.time)
    uav.state.mailbox.generation += 1  # a write "in progress"
    for _ in range(3):
        out = both(True)
        assert out.flags & C.QS_FLAG_MAILBOX_BUSY and out.status == C.QS_OK
        assert np.allclose(uav.q_used, q1, rtol=1e-6)  # the previous command
    uav.state.mailbox.generation += 1  # the write completes
    out = both(False)
    assert not out.flags & C.QS_FLAG_MAILBOX_BUSY
    assert np.allclose(uav.q_used, q2, rtol=1e-6)
    # a command scaled to command_norm_max: a busy step still uses it, and reports its limit
    far = np.array([0.0, 0.0, 3.0 * cfg.command_norm_max])
    uav.on_command(far, 3, uav.time)
    r.on_command(far.astype(fw.dtype).astype(float), 3, uav.time)
    out = both(False)
    assert out.flags & C.QS_FLAG_COMMAND_LIMITED and not out.flags & C.QS_FLAG_MAILBOX_BUSY
    uav.state.mailbox.generation += 1
    out = both(True)
    assert out.flags & C.QS_FLAG_MAILBOX_BUSY and out.flags & C.QS_FLAG_COMMAND_LIMITED
    assert abs(np.linalg.norm(uav.q_used) - cfg.command_norm_max) <= 4 * np.finfo(fw.dtype).eps
    uav.state.mailbox.generation += 1
    uav.on_command(q1, 4, uav.time)
    r.on_command(q1.astype(fw.dtype).astype(float), 4, uav.time)
    out = both(False)
    assert not out.flags & (C.QS_FLAG_COMMAND_LIMITED | C.QS_FLAG_MAILBOX_BUSY)


def test_external_heading_and_yaw_rate_clamp(fw, C, base_cfg):
    cfg = base_cfg.replace(heading_mode="external")
    rcfg = cfg if fw.precision == "double" else round_config(cfg, fw.dtype)
    R = rot_z(0.7)  # heading hold would act; external mode must not
    uav = fw.onboard(cfg, R0=R)
    r = ref.OnboardReference(rcfg, C, R0=R.astype(fw.dtype).astype(float))
    R = R.astype(fw.dtype).astype(float)
    dt = float(fw.dtype.type(0.005))
    tol = DOUBLE_TOL if fw.precision == "double" else 1e-5
    for w3, status, w_expect in (
        (0.5, "QS_OK", 0.5),
        (10.0, "QS_OK", 3.0),  # clamped to rate_max[2]
        (-10.0, "QS_OK", -3.0),
        (math.nan, "QS_ERR_INPUT", -3.0),  # refused, previous value kept
    ):
        assert uav.set_yaw_rate(w3) == r.set_yaw_rate(w3) == getattr(C, status)
        oc, orf = uav.step(np.zeros(3), np.zeros(3), R, dt), r.step(np.zeros(3), np.zeros(3), R, dt)
        assert oc.w[2] == pytest.approx(w_expect, rel=1e-6)
        assert rel_err(oc.w, orf.w) <= tol
        assert oc.flags == orf.flags
        assert bool(oc.flags & C.QS_FLAG_RATE_SATURATED) == (abs(w_expect) == 3.0)


def test_set_period_keeps_results_and_checks_dt(fw, C, base_cfg):
    """qs_onboard_set_period: a loop that set its period steps bit for bit as one that did
    not (the transition it keeps is the one the first step would compute), and a step of
    another length still recomputes; dt outside (0, QS_DT_MAX] or NaN, and an uninitialised
    state, are refused as the reference refuses them."""
    cfg = base_cfg.replace(command_timeout=1e6)
    plain, fixed = fw.onboard(cfg), fw.onboard(cfg)
    r = reference_for(fw, C, cfg)
    dt = float(fw.dtype.type(0.005))
    assert fixed.set_period(dt) == r.set_period(dt) == C.QS_OK
    assert int(fixed.state.filter_valid) == 1 and float(fixed.state.filter_h) == dt
    q = np.array([0.05, -0.02, 0.01])
    for uav in (plain, fixed):
        uav.on_command(q, 1, 0.0)
    x, v = np.array([0.01, 0.0, -0.02]), np.array([0.1, 0.0, 0.0])
    for n in range(60):
        h = dt if n % 20 else float(fw.dtype.type(0.004))  # now and then another length
        a, b = plain.step(x, v, np.eye(3), h), fixed.step(x, v, np.eye(3), h)
        assert a.status == b.status == C.QS_OK
        for f in ("lam", "w", "y", "v_e", "p", "pdot", "phi", "flags"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), (n, f)
        assert np.array_equal(plain.qbar, fixed.qbar) and np.array_equal(plain.p, fixed.p)
    for bad in (0.0, -dt, math.nan, math.inf, C.QS_DT_MAX * 1.5):
        assert fixed.set_period(bad) == r.set_period(bad) == C.QS_ERR_INPUT, bad
    zeroed = ref.OnboardReference(cfg.replace(m=-1.0), C, epsilon=_epsilon(fw))
    status, state = fw.init_status(cfg.replace(m=-1.0))
    assert status != C.QS_OK
    assert fw.lib.qs_onboard_set_period(state, dt) == zeroed.set_period(dt) == C.QS_ERR_CONFIG
    assert fw.lib.qs_onboard_set_period(fw.ffi.NULL, dt) == C.QS_ERR_NULL
    # a packet for the refused state is refused too, and leaves the zeroed state as it was
    before = bytes(fw.ffi.buffer(state))
    q_zeroed = fw.ffi.new("qs_real[3]", [0.01, 0.0, 0.0])
    assert fw.lib.qs_onboard_on_command(state, q_zeroed, 1, 0.0) == C.QS_ERR_CONFIG
    assert zeroed.on_command(np.array([0.01, 0.0, 0.0]), 1, 0.0) == C.QS_ERR_CONFIG
    assert bytes(fw.ffi.buffer(state)) == before == bytes(len(before))


def test_init_refuses_bad_initial_state(fw, C, base_cfg):
    cases = {
        "x0_nan": (dict(x0=(math.nan, 0, 0)), "QS_ERR_INPUT"),
        "R0_not_orthonormal": (dict(R0=1.01 * np.eye(3)), "QS_ERR_INPUT"),
        "R0_reflection": (dict(R0=np.diag([1.0, 1.0, -1.0])), "QS_ERR_INPUT"),
        "x0_inside_r_in": (dict(x0=(3.0, 0.0, -1.2)), "QS_ERR_NUMERIC"),  # obstacle 0
    }
    for name, (kw, status) in cases.items():
        r = ref.OnboardReference(base_cfg, C, **kw)
        assert r.init_status == getattr(C, status), name
        st, state = fw.init_status(base_cfg, **kw)
        assert st == r.init_status, (name, st, fw.status_string(st))
        assert bytes(fw.ffi.buffer(state)) == bytes(fw.ffi.sizeof("qs_onboard_t")), name
        # the wrapper names the initial state, not the step's "safe command output"
        with pytest.raises(fb.FirmwareError, match="initial state") as info:
            fw.onboard(base_cfg, **kw)
        assert "safe command" not in str(info.value), name


@pytest.mark.parametrize("yaw", [0.0, 0.3, -2.5, 3.1])
def test_heading_hold(fw, C, base_cfg, yaw):
    """w3 = -heading_gain sin(psi - psi_ref), from R without trigonometry; 0 when singular."""
    ref_yaw = 0.4
    cfg = base_cfg.replace(heading_gain=0.8, heading_ref=(math.cos(ref_yaw), math.sin(ref_yaw)))
    rcfg = cfg if fw.precision == "double" else round_config(cfg, fw.dtype)
    dt = float(fw.dtype.type(0.005))
    for R, expect in (
        (rot_z(yaw) @ rot_y(0.2), -0.8 * math.sin(yaw - ref_yaw)),
        (rot_z(yaw) @ rot_y(math.pi / 2), 0.0),  # body x axis vertical: heading undefined
    ):
        R = R.astype(fw.dtype).astype(float)
        uav = fw.onboard(cfg, R0=R)
        r = ref.OnboardReference(rcfg, C, R0=R)
        oc, orf = uav.step(np.zeros(3), np.zeros(3), R, dt), r.step(np.zeros(3), np.zeros(3), R, dt)
        tol = 1e-12 if fw.precision == "double" else 1e-6  # float: R, psi_ref rounded
        assert orf.w[2] == pytest.approx(expect, abs=tol)
        assert oc.w[2] == pytest.approx(orf.w[2], abs=tol)


def test_bindings_do_not_import_generator_or_models():
    import subprocess
    import sys

    code = (
        "import sys; import quadstep.codegen.firmware_bindings\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('sympy', 'casadi', 'sim') or "
        "m.startswith(('quadstep.symbolic', 'quadstep.codegen.emit', "
        "'quadstep.codegen.catalogue', 'quadstep.sim'))]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
