"""Independent Python reference of the firmware_c discrete-time loop.

Written from the specification ``docs/firmware.md`` (and the field comments of
``firmware_c/include/qs_runtime.h``), *not* from the C sources.  The mathematics of every
generated function comes from :mod:`quadstep.paper_numpy` (``controller``, ``filter_step``,
``vp``, ``haptic``, ``master``, ``pspm``, ``dmin``), which was itself written by hand from the
paper; the loop logic around it (command supervision, sub-stepping, limits, flags, fault
path, init, master bookkeeping) is re-implemented here in plain numpy, in double precision.

Status codes and flag bits are not re-typed: :func:`parse_header` reads them from the header
text (``QS_FLAG_*``, ``QS_ERR_*``, ``QS_ERR_GAIN(i)``, ...), and the gain-condition indices
from ``generated/qs_gain_margins.h``.

Configuration objects are duck-typed: anything with the attributes of
``quadstep.codegen.firmware_bindings.OnboardConfig`` / ``MasterConfig`` (plain data).

Interpretations where the specification leaves room (each one is marked ``SPEC:`` below):

* ``QS_FLAG_LAW_INVALID`` is set for a thrust clamp (item 6) or a clamp of ``w1`` or ``w2``
  (item 3), following the header: ``w3`` does not enter (7)-(9), so clamping it alone
  leaves (7) intact (``QS_FLAG_RATE_SATURATED`` still says it was clamped).
* The fault path outputs exactly the fault flag (no other bit), counts ``faults``, leaves
  ``lam``, filter, ``p`` and ``q_used`` untouched and advances ``time`` only for ``dt`` in
  ``(0, QS_DT_MAX]``; any other ``dt`` is a ``QS_FLAG_FAULT_INPUT`` (invalid input).
* A non-finite packet (``QS_ERR_INPUT``) is counted in ``mailbox.ignored``; the first packet is
  accepted whatever its sequence number (none was accepted before, so it is newer than all).
* Init sets ``flags`` to the thrust clamp flag of ``lambda(0)`` (0 when inside the limits).

(The header's later revision states the same for each of these; details that only the
header specifies -- the list of range checks, QS_ERR_INPUT/QS_ERR_NUMERIC at init, the
master's dt check -- are taken from its comments.)
"""

from __future__ import annotations

import ast
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadstep import paper_numpy as pn

REPO = Path(__file__).resolve().parent.parent
RUNTIME_HEADER = REPO / "firmware_c" / "include" / "qs_runtime.h"
MARGINS_HEADER = REPO / "generated" / "qs_gain_margins.h"

E3 = np.array([0.0, 0.0, 1.0])


# ---------------------------------------------------------------------------------------
# header constants
# ---------------------------------------------------------------------------------------


def _strip_comments(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def _eval_int(expr: str, names: Mapping[str, int]) -> int:
    expr = re.sub(r"\b(0[xX][0-9a-fA-F]+|\d+)[uUlL]+\b", r"\1", expr)
    tree = ast.parse(expr, mode="eval")

    def ev(node: ast.AST) -> int:
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, int):
            return node.value
        if isinstance(node, ast.Name):
            return names[node.id]
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            v = ev(node.operand)
            return -v if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.BinOp):
            a, b = ev(node.left), ev(node.right)
            ops: dict[type, Callable[[int, int], int]] = {
                ast.Add: lambda x, y: x + y,
                ast.Sub: lambda x, y: x - y,
                ast.Mult: lambda x, y: x * y,
                ast.LShift: lambda x, y: x << y,
                ast.BitOr: lambda x, y: x | y,
                ast.BitAnd: lambda x, y: x & y,
            }
            return ops[type(node.op)](a, b)
        raise ValueError(f"unsupported constant expression {expr!r}")

    return ev(tree)


def orthonormality_error(R: np.ndarray) -> float:
    """SPEC (qs_runtime.h, ``orthonormality_tol``): the Euclidean length of the upper triangle
    (6 values, the diagonal included) of ``R^T R - I``."""
    err = R.T @ R - np.eye(3)
    return float(np.linalg.norm(err[np.triu_indices(3)]))


@dataclass(frozen=True)
class HeaderConstants:
    """Integer macros of qs_runtime.h and the gain-condition table of qs_gain_margins.h."""

    values: dict[str, int]
    functions: dict[str, Callable[[int], int]]
    margin_keys: tuple[str, ...]
    margin_labels: tuple[str, ...]

    def __getattr__(self, name: str) -> int:
        try:
            return self.values[name]
        except KeyError:
            raise AttributeError(name) from None

    @property
    def flag_bits(self) -> dict[str, int]:
        """Single-bit ``QS_FLAG_*`` values (``QS_FLAG_FAULT``, a mask, excluded)."""
        return {
            n: v
            for n, v in self.values.items()
            if n.startswith("QS_FLAG_") and v > 0 and v & (v - 1) == 0
        }

    def err_gain(self, i: int) -> int:
        """``QS_ERR_GAIN(i)`` as the header defines it."""
        return self.functions["QS_ERR_GAIN"](i)

    def flag_names(self, flags: int) -> list[str]:
        """Names of the bits set in ``flags``."""
        return [n for n, v in sorted(self.flag_bits.items(), key=lambda kv: kv[1]) if flags & v]


def parse_header(
    runtime_header: Path = RUNTIME_HEADER, margins_header: Path = MARGINS_HEADER
) -> HeaderConstants:
    """Read every integer ``#define`` of the runtime header and the margin table.

    Returns
    -------
    HeaderConstants
        ``values`` (object-like integer macros), ``functions`` (one-parameter macros such as
        ``QS_ERR_GAIN``), ``margin_keys`` / ``margin_labels`` in index order.
    """
    values: dict[str, int] = {}
    conditional: set[str] = set()
    functions: dict[str, Callable[[int], int]] = {}
    text = _strip_comments(runtime_header.read_text(encoding="utf-8"))
    for line in text.splitlines():
        m = re.match(r"\s*#\s*define\s+(QS_\w+)\(\s*(\w+)\s*\)\s+(.+)$", line)
        if m:
            name, param, body = m.groups()

            def fn(i: int, body: str = body, param: str = param) -> int:
                return _eval_int(re.sub(rf"\b{param}\b", f"({int(i)})", body), values)

            functions[name] = fn
            continue
        m = re.match(r"\s*#\s*define\s+(QS_\w+)\s+(.+)$", line)
        if m:
            if m.group(1) in values or m.group(1) in conditional:
                # defined in several #if branches (e.g. QS_REAL_IS_DOUBLE): build-dependent
                values.pop(m.group(1), None)
                conditional.add(m.group(1))
                continue
            try:
                values[m.group(1)] = _eval_int(m.group(2).strip(), values)
            except (ValueError, KeyError, SyntaxError):
                pass
    mtext = margins_header.read_text(encoding="utf-8")
    index = {
        name: int(v)
        for name, v in re.findall(r"#define\s+(QS_GAIN_MARGIN_[A-Z0-9_]+)\s+(\d+)\b", mtext)
        if name != "QS_GAIN_MARGIN_COUNT"
    }
    keys = tuple(sorted(index, key=index.get))
    assert [index[k] for k in keys] == list(range(len(keys))), "margin indices not 0..n-1"
    labels_m = re.search(r"#define\s+QS_GAIN_MARGIN_LABELS\s+\{(.*)\}", mtext)
    labels = tuple(re.findall(r'"((?:[^"\\]|\\.)*)"', labels_m.group(1))) if labels_m else ()
    return HeaderConstants(values, functions, keys, labels)


# ---------------------------------------------------------------------------------------
# gain conditions (signs only), written from the labels of qs_gain_margins.h
# ---------------------------------------------------------------------------------------

MARGIN_FORMULAS: dict[str, Callable[[Any], float]] = {
    "QS_GAIN_MARGIN_M_POSITIVE": lambda c: c.m,
    "QS_GAIN_MARGIN_G_POSITIVE": lambda c: c.g,
    "QS_GAIN_MARGIN_B_POSITIVE": lambda c: c.b,
    "QS_GAIN_MARGIN_K_POSITIVE": lambda c: c.k,
    "QS_GAIN_MARGIN_GAMMA_POSITIVE": lambda c: c.gamma,
    "QS_GAIN_MARGIN_ALPHA_POSITIVE": lambda c: c.alpha,
    "QS_GAIN_MARGIN_EPS_POSITIVE": lambda c: c.eps,
    "QS_GAIN_MARGIN_ETA_POSITIVE": lambda c: c.eta,
    "QS_GAIN_MARGIN_BP_POSITIVE": lambda c: c.bp,
    "QS_GAIN_MARGIN_EPSBAR_POSITIVE": lambda c: c.epsbar,
    # P = [[m, eps m], [eps m, k + eps b]] > 0 (second minor / m)
    "QS_GAIN_MARGIN_P_MINOR2": lambda c: c.b * c.eps - c.eps**2 * c.m + c.k,
    # (6): Q > 0
    "QS_GAIN_MARGIN_Q_MINOR1": lambda c: c.b - c.eps * c.m,
    # V_p = [[k' + 2 epsbar b', epsbar], [epsbar, 1]] > 0
    "QS_GAIN_MARGIN_VP_MINOR2": lambda c: c.bp**2 + 2 * c.bp * c.epsbar - c.epsbar**2,
    # Q_bar > 0: second and third leading minors
    "QS_GAIN_MARGIN_QBAR_MINOR2": lambda c: 4 * c.bp**2 * c.epsbar - c.eta**2,
    "QS_GAIN_MARGIN_QBAR_MINOR3": lambda c: 2 * c.bp - c.epsbar,
}


def first_failing_margin(cfg: Any, keys: tuple[str, ...]) -> int | None:
    """Index of the first non-positive margin in header order, or ``None``."""
    for i, key in enumerate(keys):
        if not MARGIN_FORMULAS[key](cfg) > 0.0:
            return i
    return None


# ---------------------------------------------------------------------------------------
# the clock (docs/firmware.md "Clock")
# ---------------------------------------------------------------------------------------


def _dt_valid(dt: float, dt_max: float) -> bool:
    """``dt`` in ``(0, dt_max]`` (``QS_DT_MAX``, the header's bound on a step; false for
    NaN)."""
    return bool(0.0 < float(dt) <= dt_max)


def clock_advance(hi: Any, lo: Any, dt: Any) -> tuple[Any, Any]:
    """``(time, time_lo)`` advanced by ``dt``: the compensated clock, in the spec's order.

    Plain arithmetic on the argument type: Python floats give the double clock, numpy
    ``float32`` scalars reproduce the float build's operations one for one.
    """
    s = hi + dt
    b = s - hi
    e = (hi - (s - b)) + (dt - b)  # two-sum: s + e = hi + dt exactly
    low = lo + e
    new_hi = s + low
    return new_hi, low - (new_hi - s)  # fast two-sum


def command_age(time: Any, time_lo: Any, t_cmd: Any) -> Any:
    """Item 1: ``age = (time - t_cmd) + time_lo``."""
    return (time - t_cmd) + time_lo


# ---------------------------------------------------------------------------------------
# onboard
# ---------------------------------------------------------------------------------------


def obstacle_matrix(cfg: Any, slots: int) -> np.ndarray:
    """``(6, slots)`` obstacle columns; unused slots have gain 0."""
    mat = np.zeros((6, slots))
    mat[3, :], mat[4, :] = 1.0, 2.0
    for j, o in enumerate(cfg.obstacles):
        mat[:, j] = (*o.position, o.r_in, o.r_out, o.gain)
    return mat


def start_filter_state(
    cfg: Any, obs: np.ndarray, x0: np.ndarray, xdot0: np.ndarray, R0: np.ndarray, lam0: float
) -> tuple[np.ndarray, np.ndarray]:
    """docs/firmware.md "Init": the filter state (qbar, qbar_dot) with pdot(0) = xdot0 by (11)
    and m pddot(0) = m g e3 - lam0 R0 e3 by (13) at p = x0, grad phi and H xdot0 from
    paper_numpy's (11)/(13) (a non-finite one makes the state non-finite).

    Returns
    -------
    qbar0, qbar_dot0 : numpy.ndarray
    """
    zero = np.zeros(3)
    pdot_rest, *_ = pn.vp(x0, zero, zero, zero, cfg.eta, obs)  # -grad phi
    qbar0 = (xdot0 - pdot_rest) / cfg.eta
    _pdot, pddot_h, *_ = pn.vp(x0, qbar0, zero, zero, cfg.eta, obs)  # -H xdot0
    pddot0 = (cfg.m * cfg.g * E3 - lam0 * (R0 @ E3)) / cfg.m  # 0 when level and unclamped
    return qbar0, (pddot0 - pddot_h) / cfg.eta


def _finite(*arrays: Any) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(a, dtype=float)))) for a in arrays)


@dataclass
class Mailbox:
    """Reference of ``qs_command_mailbox_t`` (no concurrency here)."""

    q: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t: float = 0.0
    seq: int = 0
    accepted: int = 0
    ignored: int = 0
    has_command: int = 0


@dataclass
class OnboardOutputRef:
    """Reference of ``qs_onboard_output_t`` plus the status."""

    status: int
    lam: float
    w: np.ndarray
    y: np.ndarray
    v_e: np.ndarray
    p: np.ndarray
    pdot: np.ndarray
    phi: float
    flags: int
    substeps: int = 0  # diagnostic: number of VP sub-steps used (0 on the fault path)
    min_gap: float = math.inf  # diagnostic: min over sub-step ends of ||p - p_o|| - r_in


class OnboardReference:
    """The onboard loop of docs/firmware.md, item by item.

    Parameters
    ----------
    cfg : OnboardConfig-like
        Configuration (attributes as ``firmware_bindings.OnboardConfig``; ``heading_mode``
        ``"hold"``/``"external"``).
    constants : HeaderConstants
        From :func:`parse_header`.
    x0, xdot0 : array_like
        Initial measurements.
    R0 : ndarray, shape (3, 3)
        Initial attitude.

    Attributes
    ----------
    init_status : int
        What ``qs_onboard_init`` must return; on error the state is zeroed.
    """

    def __init__(
        self,
        cfg: Any,
        constants: HeaderConstants,
        x0: Any = (0.0, 0.0, 0.0),
        xdot0: Any = (0.0, 0.0, 0.0),
        R0: Any = None,
        epsilon: float = float(np.finfo(float).eps),
    ) -> None:
        self.cfg, self.C = cfg, constants
        self.epsilon = epsilon  # of the build mirrored: step item 5's rounding bound
        # qs_real of that build, for the decisions the C makes in it (on_command's limit)
        self.real = np.float32 if epsilon > 1e-10 else np.float64
        self.slots = constants.QS_MAX_OBSTACLES
        self.obs = obstacle_matrix(cfg, self.slots)
        # step item 5's check near r_in, as init precomputes it: slope D > offset, with
        # S = max over used slots of ||p_o||_1 + r_in (B = 2 F eps D + offset, F = 16)
        used = [j for j in range(self.slots) if self.obs[5, j] > 0]
        scale = max(
            (float(np.abs(self.obs[0:3, j]).sum()) + self.obs[3, j] for j in used), default=0.0
        )
        self.vp_check_slope = (1.0 - 32 * epsilon) - float(cfg.vp_step_fraction)
        self.vp_check_offset = 48 * epsilon * scale
        self.gains = (cfg.m, cfg.g, cfg.b, cfg.k, cfg.gamma, cfg.alpha, cfg.eps)
        self._zero()
        self.init_status = self._init(np.asarray(x0, float), np.asarray(xdot0, float), _matrix(R0))
        if self.init_status != constants.QS_OK:
            self._zero()

    def _zero(self) -> None:
        self.time = 0.0
        self.time_lo = 0.0  # the clock is time + time_lo (docs/firmware.md "Clock")
        self.lam = 0.0
        self.qbar = np.zeros(3)
        self.qbar_dot = np.zeros(3)
        self.p = np.zeros(3)
        self.q_used = np.zeros(3)
        self.w3_external = 0.0
        self.flags = 0
        self.steps = 0
        self.faults = 0
        self.mailbox = Mailbox()
        self.mailbox_busy = False
        # reader's copy
        self.cmd_q, self.cmd_t, self.cmd_valid = np.zeros(3), 0.0, False
        self.cmd_limited = 0  # QS_FLAG_COMMAND_LIMITED of the command in cmd_q, else 0
        self.cmd_seq, self.stamps_ahead = 0, 0
        # item 5's provisional move: p is its end until the next step's evaluation checks it
        self.vp_pending = False
        self.vp_pending_floor = 0.0
        self.vp_move_start = np.zeros(3)
        self.vp_move_start_eval: tuple[Any, ...] = (np.zeros(3),) * 4 + (0.0,)

    # ---- init --------------------------------------------------------------------------

    def config_error(self) -> str | None:
        """Why the configuration is out of range (``QS_ERR_CONFIG``), or ``None``."""
        c = self.cfg
        reals = [
            c.m, c.g, c.b, c.k, c.gamma, c.alpha, c.eps, c.eta, c.bp, c.epsbar,
            c.thrust_min, c.thrust_max, *c.rate_max, c.command_timeout, c.command_ramp,
            c.command_norm_max,
            c.heading_gain, *c.heading_ref, c.orthonormality_tol, c.vp_step_fraction,
        ]  # fmt: skip
        if not _finite(reals, self.obs):
            return "non-finite value"
        if len(c.obstacles) > self.slots:
            return "too many obstacles"
        for o in c.obstacles:  # qs_runtime.h: radii only checked for an active slot
            if not (o.gain >= 0 and (o.gain == 0 or (o.r_in > 0 and o.r_out > o.r_in))):
                return "obstacle radii/gain"
        if not c.thrust_min > 0:
            return "thrust_min"
        if not c.thrust_max > max(c.thrust_min, c.m * c.g):
            return "thrust_max"
        if not all(r > 0 for r in c.rate_max):
            return "rate_max"
        if not (c.command_timeout >= 0 and c.command_ramp > 0):
            return "command_timeout/ramp"
        if not 1e-3 <= c.command_norm_max <= self.C.QS_COMMAND_MAX:
            return "command_norm_max"
        if c.heading_mode not in ("hold", "external"):
            return "heading_mode"
        if not c.heading_gain >= 0:
            return "heading_gain"
        # qs_runtime.h: |cos^2 + sin^2 - 1| <= 1e-3 (checked in both modes)
        if not abs(c.heading_ref[0] ** 2 + c.heading_ref[1] ** 2 - 1.0) <= 1e-3:
            return "heading_ref"
        if not 0 < c.orthonormality_tol <= 0.1:
            return "orthonormality_tol"
        if not 0 < c.vp_step_fraction < 1:
            return "vp_step_fraction"
        if not 1 <= int(c.vp_max_substeps) <= self.C.QS_VP_MAX_SUBSTEPS:
            return "vp_max_substeps"
        return None

    def _init(self, x0: np.ndarray, xdot0: np.ndarray, R0: np.ndarray) -> int:
        C, c = self.C, self.cfg
        if self.config_error() is not None:
            return C.QS_ERR_CONFIG
        i = first_failing_margin(c, C.margin_keys)
        if i is not None:
            return C.err_gain(i)
        # qs_runtime.h: invalid initial measurements are QS_ERR_INPUT (the checks of item 0)
        if not _finite(x0, xdot0, R0):
            return C.QS_ERR_INPUT
        if not (orthonormality_error(R0) <= c.orthonormality_tol and np.linalg.det(R0) > 0.0):
            return C.QS_ERR_INPUT
        # docs/firmware.md "Init": e(0) = 0, e_dot(0) = 0, v_e(0) = 0.  lambda(0) = m g (e3 .
        # R0 e3), clamped; the filter state of start_filter_state.
        lam0, flags = self._clamp_thrust(float(c.m * c.g * (R0 @ E3)[2]))
        qbar0, qbar_dot0 = start_filter_state(c, self.obs, x0, xdot0, R0, lam0)
        qbar_ddot0 = self._qbar_ddot(qbar0, qbar_dot0, np.zeros(3))
        pdot, pddot, pdddot, *_ = pn.vp(x0, qbar0, qbar_dot0, qbar_ddot0, c.eta, self.obs)
        if not _finite(qbar0, qbar_dot0, pdot, pddot, pdddot):
            return C.QS_ERR_NUMERIC  # e.g. x0 inside an active r_in
        self.p = x0.copy()
        self.qbar, self.qbar_dot = qbar0, qbar_dot0
        self.lam, self.flags = lam0, flags
        return C.QS_OK

    def _clamp_thrust(self, lam: float) -> tuple[float, int]:
        c, C = self.cfg, self.C
        if lam > c.thrust_max:
            return float(c.thrust_max), C.QS_FLAG_THRUST_SATURATED
        if lam < c.thrust_min:
            return float(c.thrust_min), C.QS_FLAG_LAMBDA_FLOOR
        return float(lam), 0

    # ---- command mailbox ----------------------------------------------------------------

    def on_command(self, q: Any, seq: int, t: float) -> int:
        """``qs_onboard_on_command``."""
        C, mb = self.C, self.mailbox
        if self.init_status != C.QS_OK:  # zeroed: the C reads cfg.m = 0, stores nothing
            return C.QS_ERR_CONFIG
        # SPEC (qs_runtime.h): the decisions are made in qs_real, as the C makes them:
        # n2 = (q0 q0 + q1 q1) + q2 q2; refused if not finite (a NaN or an infinity in q, or
        # q . q overflowing: ||q|| above ~1.8e19 in float); limited if n2 > bound * bound,
        # then q * (bound / sqrt(n2)), each operation rounded to qs_real
        real = self.real
        qr = [real(v) for v in np.asarray(q, dtype=float)]
        with np.errstate(over="ignore", invalid="ignore"):
            n2 = (qr[0] * qr[0] + qr[1] * qr[1]) + qr[2] * qr[2]
        if not (math.isfinite(t) and math.isfinite(float(n2))):
            mb.ignored += 1  # SPEC: "ignored and counted"
            return C.QS_ERR_INPUT
        if mb.has_command and not int(seq) > mb.seq:
            mb.ignored += 1
            return C.QS_ERR_STALE
        bound = real(self.cfg.command_norm_max)
        limited = bool(n2 > bound * bound)
        scale = bound / np.sqrt(n2) if limited else real(1.0)
        q = np.array([float(v * scale) for v in qr])
        mb.q, mb.t, mb.seq = q.copy(), float(t), int(seq)
        mb.accepted += 1
        mb.has_command = 1 | (C.QS_FLAG_COMMAND_LIMITED if limited else 0)
        return C.QS_OK

    def set_yaw_rate(self, w3: float) -> int:
        """``qs_onboard_set_yaw_rate`` (non-finite: refused, previous value kept)."""
        if not math.isfinite(w3):
            return self.C.QS_ERR_INPUT
        self.w3_external = float(w3)
        return self.C.QS_OK

    def set_period(self, dt: float) -> int:
        """``qs_onboard_set_period`` (the reference keeps no transition: its checks only)."""
        if self.init_status != self.C.QS_OK:  # zeroed: the C reads cfg.m = 0
            return self.C.QS_ERR_CONFIG
        return self.C.QS_OK if _dt_valid(dt, self.C.QS_DT_MAX) else self.C.QS_ERR_INPUT

    # ---- step ---------------------------------------------------------------------------

    def _gap(self, p: np.ndarray) -> float:
        """``D = min_j (||p - p_o,j|| - r_in,j)`` over active obstacles (inf if none)."""
        D = math.inf
        for j in range(self.slots):
            if self.obs[5, j] > 0:
                D = min(D, float(np.linalg.norm(p - self.obs[0:3, j])) - self.obs[3, j])
        return D

    def _qbar_ddot(self, qbar: np.ndarray, qbar_dot: np.ndarray, q: np.ndarray) -> np.ndarray:
        bp = self.cfg.bp
        return bp * bp * (q - qbar) - 2.0 * bp * qbar_dot  # (12), k' = b'^2

    def _fault(self, flag: int, status: int, dt: float) -> OnboardOutputRef:
        c = self.cfg
        safe = min(max(c.m * c.g, c.thrust_min), c.thrust_max)
        if _dt_valid(dt, self.C.QS_DT_MAX):
            self.time, self.time_lo = clock_advance(self.time, self.time_lo, dt)
        self.faults += 1
        self.flags = flag
        z = np.zeros(3)
        p = self.vp_move_start if self.vp_pending else self.p  # a pending move: its start
        return OnboardOutputRef(status, safe, z, z.copy(), z.copy(), p.copy(), z.copy(), 0.0, flag)

    def heading_w3(self, R: np.ndarray) -> float:
        """Item 3: heading hold or the external yaw rate."""
        c = self.cfg
        if c.heading_mode == "external":
            return self.w3_external
        cr, sr = c.heading_ref
        nrm = math.sqrt(R[0, 0] ** 2 + R[1, 0] ** 2)
        s = (R[1, 0] * cr - R[0, 0] * sr) / nrm if nrm >= 1e-6 else 0.0
        return -c.heading_gain * s

    def step(self, x: Any, xdot: Any, R: Any, dt: float) -> OnboardOutputRef:
        """``qs_onboard_step`` (items 0-8 of docs/firmware.md)."""
        C, c = self.C, self.cfg
        x = np.asarray(x, dtype=float)
        xdot = np.asarray(xdot, dtype=float)
        R = _matrix(R)
        dt = float(dt)

        # 0. validate
        if not _dt_valid(dt, self.C.QS_DT_MAX) or not _finite(x, xdot, R):
            return self._fault(C.QS_FLAG_FAULT_INPUT, C.QS_ERR_INPUT, dt)
        ortho = orthonormality_error(R)
        if not (ortho <= c.orthonormality_tol and np.linalg.det(R) > 0.0):
            return self._fault(C.QS_FLAG_FAULT_ATTITUDE, C.QS_ERR_INPUT, dt)

        # 1. command (the mailbox read; a test sets mailbox_busy to model a writer that
        # kept the sequence lock busy for all the reader's attempts)
        flags = 0
        mb = self.mailbox
        if self.mailbox_busy:
            flags |= C.QS_FLAG_MAILBOX_BUSY  # keep the previous command
        elif mb.has_command and not (self.cmd_valid and mb.seq == self.cmd_seq):
            # a new command; one stamped ahead of the clock is aged from this step, counted
            self.cmd_q, self.cmd_seq, self.cmd_valid = mb.q.copy(), mb.seq, True
            self.cmd_limited = mb.has_command & C.QS_FLAG_COMMAND_LIMITED
            self.cmd_t = mb.t
            if mb.t > self.time:
                self.cmd_t = self.time
                self.stamps_ahead += 1
        # SPEC: every step reports the limit of the command it uses (read now, or kept
        # while the mailbox is busy)
        flags |= self.cmd_limited
        if not self.cmd_valid:
            q_used = np.zeros(3)
            flags |= C.QS_FLAG_NO_COMMAND
        else:
            age = command_age(self.time, self.time_lo, self.cmd_t)
            if age > c.command_timeout:
                scale = max(0.0, 1.0 - (age - c.command_timeout) / c.command_ramp)
                q_used = scale * self.cmd_q
                flags |= C.QS_FLAG_LINK_TIMEOUT
            else:
                q_used = self.cmd_q.copy()

        # 2. reference at t_n
        qbar_ddot = self._qbar_ddot(self.qbar, self.qbar_dot, q_used)
        pdot, pddot, pdddot, grad, phi, _, _ = pn.vp(
            self.p, self.qbar, self.qbar_dot, qbar_ddot, c.eta, self.obs
        )
        p_ref, holds = self.p, False
        # SPEC: a provisional move (item 5) is refused where the evaluation at its end is not
        # finite or leaves less clearance than it had to; then the reference is the moving
        # step's evaluation at its start, and the VP holds
        if self.vp_pending and not (
            _finite(pdot, pddot, pdddot, grad, phi) and self._gap(self.p) >= self.vp_pending_floor
        ):
            p_ref, holds = self.vp_move_start, True
            pdot, pddot, pdddot, grad, phi = (np.array(v, float) for v in self.vp_move_start_eval)
            phi = float(phi)
            flags |= C.QS_FLAG_VP_MOVE_REFUSED | C.QS_FLAG_VP_STEP_LIMITED

        # 3. controller
        w3 = self.heading_w3(R)
        lamdot, w, v_e = pn.controller(
            x, xdot, R, self.lam, p_ref, pdot, pddot, pdddot, w3, self.gains
        )
        w = np.array(w, dtype=float)
        for i in range(3):
            r = c.rate_max[i]
            if abs(w[i]) > r:
                w[i] = math.copysign(r, w[i])
                flags |= C.QS_FLAG_RATE_SATURATED
                if i < 2:  # SPEC: w1, w2 enter (8)-(9); w3 does not
                    flags |= C.QS_FLAG_LAW_INVALID

        # 4. haptic feedback
        y = pn.haptic(xdot, grad, c.eta)

        # 5. VP (third-order Taylor, sub-stepped) and the exact filter
        frac = c.vp_step_fraction
        finite = _finite(pdot, pddot, pdddot, grad, phi, lamdot, w, v_e, y)
        full = pdot * dt + pddot * dt**2 / 2.0 + pdddot * dt**3 / 6.0
        allowed = max(0.0, frac * self._gap(p_ref))
        nrm = float(np.linalg.norm(full))
        n = 1 if holds else int(c.vp_max_substeps)  # SPEC: a VP that holds is not split
        for cand in range(1, n + 1):
            if nrm / cand <= allowed:
                n = cand
                break
        if n > 1:
            flags |= C.QS_FLAG_VP_SUBSTEPPED
        h = dt / n
        p, qb, qbd = p_ref.copy(), self.qbar.copy(), self.qbar_dot.copy()
        d1, d2, d3 = pdot, pddot, pdddot
        min_gap = math.inf
        provisional = None  # (start, floor, evaluation there) of a provisional move
        for i in range(n):
            if not finite:
                break
            if not holds:
                if i > 0:
                    d1, d2, d3, g1, ph1, _, _ = pn.vp(
                        p, qb, qbd, self._qbar_ddot(qb, qbd, q_used), c.eta, self.obs
                    )
                    finite = _finite(d1, d2, d3)
                    if not finite:
                        break
                else:
                    g1, ph1 = grad, phi
                gap_i = self._gap(p)
                allowed_i = max(0.0, frac * gap_i)
                delta = d1 * h + d2 * h**2 / 2.0 + d3 * h**3 / 6.0
                nd = float(np.linalg.norm(delta))
                # within rounding of r_in (B with the mirrored build's epsilon): also cut to
                # D - 2B where that is positive; the move is provisional (the next step's
                # evaluation checks its end), and where D <= 2B taken only if it keeps min(D, B)
                near = (
                    math.isfinite(gap_i)
                    and not self.vp_check_slope * gap_i > self.vp_check_offset
                    and math.isfinite(nd)
                )
                bound = 32 * self.epsilon * gap_i + self.vp_check_offset
                cap = gap_i - 2.0 * bound
                limit = min(allowed_i, cap) if near and cap > 0 else allowed_i
                if nd > limit:
                    delta = delta * (limit / nd)
                    flags |= C.QS_FLAG_VP_STEP_LIMITED
                if near:
                    flags |= C.QS_FLAG_VP_STEP_LIMITED
                    floor = min(gap_i, bound)
                    moved = p + delta
                    if cap > 0 or self._gap(moved) >= floor:
                        provisional = (p.copy(), floor, (d1, d2, d3, g1, ph1))
                        p = moved
                    holds = True  # for the rest of the step
                else:
                    p = p + delta
                min_gap = min(min_gap, self._gap(p))
            qb, qbd, _ = pn.filter_step(qb, qbd, q_used, c.bp, h)
            finite = _finite(p, qb, qbd)

        # 6. thrust: forward Euler, clamped (anti-windup)
        lam_next, clamp_flag = self._clamp_thrust(self.lam + lamdot * dt)
        flags |= clamp_flag
        # SPEC: a thrust clamp invalidates (7) for this step (as a w1/w2 clamp, above)
        if flags & (C.QS_FLAG_THRUST_SATURATED | C.QS_FLAG_LAMBDA_FLOOR):
            flags |= C.QS_FLAG_LAW_INVALID
        if not (finite and _finite(lam_next, p, qb, qbd)):
            return self._fault(C.QS_FLAG_FAULT_NUMERIC, C.QS_ERR_NUMERIC, dt)

        # 7. output and commit
        out = OnboardOutputRef(
            C.QS_OK, self.lam, w, y, np.asarray(v_e, float), p_ref.copy(), pdot.copy(),
            float(phi), flags, n, min_gap,
        )  # fmt: skip
        self.lam, self.p, self.qbar, self.qbar_dot = lam_next, p, qb, qbd
        self.vp_pending = provisional is not None
        if provisional is not None:
            self.vp_move_start, self.vp_pending_floor, self.vp_move_start_eval = provisional
        self.q_used = q_used
        self.flags = flags
        self.steps += 1
        self.time, self.time_lo = clock_advance(self.time, self.time_lo, dt)
        return out

    def load_state(self, snap: Mapping[str, Any]) -> None:
        """Overwrite the state with a snapshot (e.g. the C's, for one-step comparisons).

        ``time_lo`` (the clock's low part) is read when the snapshot has it, else 0.
        """
        self.time = float(snap["time"])
        self.time_lo = float(snap.get("time_lo", 0.0))
        self.lam = float(snap["lam"])
        for name in ("qbar", "qbar_dot", "p", "q_used"):
            setattr(self, name, np.asarray(snap[name], dtype=float).copy())
        self.w3_external = float(snap["w3_external"])
        self.flags, self.steps, self.faults = snap["flags"], snap["steps"], snap["faults"]
        if "cmd_valid" in snap:
            self.cmd_q = np.asarray(snap["cmd_q"], dtype=float).copy()
            self.cmd_t, self.cmd_valid = float(snap["cmd_t"]), bool(snap["cmd_valid"])
            self.cmd_seq = int(snap["cmd_seq"])
            self.cmd_limited = int(snap["cmd_limited"])
            self.stamps_ahead = int(snap["stamps_ahead"])
        self.vp_pending = False  # a snapshot without the fields has no pending move
        if "vp_pending" in snap:
            ev = snap["vp_move_start_eval"]
            self.vp_pending = bool(snap["vp_pending"])
            self.vp_pending_floor = float(snap["vp_pending_floor"])
            self.vp_move_start = np.asarray(snap["vp_move_start"], dtype=float).copy()
            vectors = ("pdot", "pddot", "pdddot", "grad_phi")
            self.vp_move_start_eval = tuple(np.asarray(ev[k], float).copy() for k in vectors) + (
                float(ev["phi"]),
            )
        mb = snap["mailbox"]
        self.mailbox = Mailbox(
            np.asarray(mb["q"], dtype=float).copy(), float(mb["t"]), int(mb["seq"]),
            int(mb["accepted"]), int(mb["ignored"]), int(mb["has_command"]),
        )  # fmt: skip

    def snapshot(self) -> dict[str, Any]:
        """The state in the layout of ``firmware_bindings.Onboard.snapshot``, plus
        ``time_lo``."""
        mb = self.mailbox
        return {
            "time": self.time,
            "time_lo": self.time_lo,
            "lam": self.lam,
            "qbar": self.qbar.copy(),
            "qbar_dot": self.qbar_dot.copy(),
            "p": self.p.copy(),
            "q_used": self.q_used.copy(),
            "w3_external": self.w3_external,
            "flags": self.flags,
            "steps": self.steps,
            "faults": self.faults,
            "cmd_q": self.cmd_q.copy(),
            "cmd_t": self.cmd_t,
            "cmd_seq": self.cmd_seq,
            "cmd_valid": self.cmd_valid,
            "cmd_limited": self.cmd_limited,
            "stamps_ahead": self.stamps_ahead,
            "vp_pending": int(self.vp_pending),
            "vp_pending_floor": self.vp_pending_floor,
            "vp_move_start": self.vp_move_start.copy(),
            "vp_move_start_eval": dict(
                zip(
                    ("pdot", "pddot", "pdddot", "grad_phi", "phi"),
                    self.vp_move_start_eval,
                    strict=True,
                )
            ),
            "mailbox": {
                "q": mb.q.copy(),
                "t": mb.t,
                "seq": mb.seq,
                "accepted": mb.accepted,
                "ignored": mb.ignored,
                "has_command": mb.has_command,
            },
        }


def _matrix(R: Any) -> np.ndarray:
    if R is None:
        return np.eye(3)
    arr = np.asarray(R, dtype=float)
    if arr.shape == (3, 3):
        return arr
    return arr.reshape(9).reshape((3, 3), order="F")  # 9 numbers: column-major


# ---------------------------------------------------------------------------------------
# master
# ---------------------------------------------------------------------------------------


class MasterReference:
    """The master side of docs/firmware.md (``qs_master_*``)."""

    def __init__(self, cfg: Any, constants: HeaderConstants) -> None:
        self.cfg, self.C = cfg, constants
        self.B = np.asarray(cfg.B, dtype=float)
        self.K1 = np.asarray(cfg.K1, dtype=float)
        self.K = np.asarray(cfg.K, dtype=float)
        ok = (
            _finite(self.B, self.K1, self.K, cfg.E0, cfg.E_max, cfg.q0)
            and np.all(self.B > 0)
            and np.all(self.K1 > 0)
            and np.all(self.K > 0)
            and cfg.E0 >= 0
            and cfg.E_max >= cfg.E0
        )
        self.init_status = constants.QS_OK if ok else constants.QS_ERR_CONFIG
        q0 = np.asarray(cfg.q0, dtype=float)
        self.time, self.time_lo = 0.0, 0.0
        self.E = float(cfg.E0)
        self.ybar, self.q_last, self.q_hi, self.q_lo = q0.copy(), q0.copy(), q0.copy(), q0.copy()
        self.t_last = 0.0
        self.Dmin_last = 0.0
        self.discarded = 0.0
        self.feedbacks = 0
        self.projections = 0
        self.flags = 0
        self.stamps_ahead = 0

    def step(self, q: Any, qdot: Any, dt: float) -> tuple[int, np.ndarray]:
        """``qs_master_step``: ``(status, tau)``."""
        q = np.asarray(q, dtype=float)
        qdot = np.asarray(qdot, dtype=float)
        if not (_finite(q, qdot, dt) and _dt_valid(dt, self.C.QS_DT_MAX)):
            return self.C.QS_ERR_INPUT, np.zeros(3)
        self.q_hi = np.maximum(self.q_hi, q)
        self.q_lo = np.minimum(self.q_lo, q)
        self.q_last = q.copy()
        self.time, self.time_lo = clock_advance(self.time, self.time_lo, float(dt))
        tau = pn.master(q, qdot, self.ybar, self.B, self.K1, self.K)
        if not _finite(tau):
            return self.C.QS_ERR_NUMERIC, np.zeros(3)
        return self.C.QS_OK, tau

    def on_feedback(self, y: Any, t_k: float) -> int:
        """``qs_master_on_feedback``: D_min of the closed interval, then PSPM."""
        y = np.asarray(y, dtype=float)
        if not _finite(y, t_k) or t_k < self.t_last:
            return self.C.QS_ERR_INPUT
        ahead = t_k > self.time  # a stamp ahead of the clock: taken at the clock, counted
        t_k = self.time if ahead else t_k
        Dmin = pn.dmin(self.B, self.q_hi, self.q_lo, t_k - self.t_last)
        ybar, E, projected, discarded = pn.pspm(
            self.E, Dmin, self.q_last, y, self.ybar, self.K, self.cfg.E_max
        )
        if not _finite(ybar, E, discarded, Dmin):
            return self.C.QS_ERR_NUMERIC
        self.ybar, self.E = np.asarray(ybar, dtype=float), float(E)
        self.Dmin_last = float(Dmin)
        self.discarded += float(discarded)
        self.feedbacks += 1
        self.projections += int(projected)
        self.flags = self.C.QS_FLAG_PSPM_PROJECTED if projected else 0
        self.t_last = float(t_k)
        self.stamps_ahead += int(ahead)
        self.q_hi, self.q_lo = self.q_last.copy(), self.q_last.copy()
        return self.C.QS_OK

    def snapshot(self) -> dict[str, Any]:
        """State in the layout of ``firmware_bindings.Master.snapshot``, plus ``time_lo``."""
        return {
            "ybar": self.ybar.copy(),
            "q_last": self.q_last.copy(),
            "q_hi": self.q_hi.copy(),
            "q_lo": self.q_lo.copy(),
            "time": self.time,
            "time_lo": self.time_lo,
            "E": self.E,
            "t_last": self.t_last,
            "Dmin_last": self.Dmin_last,
            "discarded": self.discarded,
            "feedbacks": self.feedbacks,
            "projections": self.projections,
            "flags": self.flags,
            "stamps_ahead": self.stamps_ahead,
        }
