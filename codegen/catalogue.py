"""The catalogue of generated ``qs_*`` functions: names, argument order, documentation.

Each entry builds its CasADi Function from the :mod:`quadstep.symbolic` derivations through
:func:`quadstep.codegen.translate.to_casadi`; nothing here restates an equation.  Inputs and
outputs are in exactly the order of the public C contract (matrices column-major).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable
from functools import cache
from pathlib import Path

import casadi
import sympy as sp

from ..symbolic import backstepping, conditions, haptics, pspm, virtual_point
from ..symbolic import filter as filter_
from ..symbolic import potential as potential_
from .spec import Arg, FunctionSpec
from .translate import to_casadi, to_casadi_matrix

_SYMBOLIC_DIR = Path(backstepping.__file__).resolve().parent


def _sources(*modules: str) -> tuple[str, ...]:
    """``symbolic/MODULE.py`` of each named module, then of every symbolic module they
    import, transitively (the banner's "expressions from"): a helper such as calculus.py,
    whose time derivatives the law and the VP are built from, is a source too."""
    found = list(modules)
    queue = list(modules)
    while queue:
        text = (_SYMBOLIC_DIR / f"{queue.pop(0)}.py").read_text()
        for name in re.findall(r"^from \.(\w+) import", text, re.MULTILINE):
            if name not in found:
                found.append(name)
                queue.append(name)
    listed = found[: len(modules)]
    return tuple(f"symbolic/{m}.py" for m in (*listed, *sorted(found[len(modules) :])))


__all__ = ["DEFAULT_OBSTACLES", "catalogue", "margin_names"]

#: Columns of the obstacle table of ``qs_vp`` (a generation option).
DEFAULT_OBSTACLES = 4

_GAINS_DOC = (
    "(m [kg], g [m/s^2], b [N s/m], k [N/m], gamma [N/m: N/s per m/s], alpha [1/s], eps [1/s])"
)


def _sym(arg: Arg) -> casadi.SX:
    return casadi.SX.sym(arg.name, arg.rows, arg.cols)


def _bind(symbols: sp.Matrix, values: casadi.SX) -> dict[sp.Symbol, casadi.SX]:
    """Map a SymPy vector/matrix of symbols onto an SX of the same shape."""
    out: dict[sp.Symbol, casadi.SX] = {}
    for i in range(symbols.rows):
        for j in range(symbols.cols):
            out[symbols[i, j]] = values[i, j]
    return out


def _vec(values: list[casadi.SX]) -> casadi.SX:
    return casadi.vertcat(*values)


def _function(
    spec_name: str,
    inputs: tuple[Arg, ...],
    outputs: tuple[Arg, ...],
    sx_in: list[casadi.SX],
    sx_out: list[casadi.SX],
) -> casadi.Function:
    return casadi.Function(
        spec_name,
        sx_in,
        [casadi.densify(o) for o in sx_out],
        [a.name for a in inputs],
        [a.name for a in outputs],
        {"cse": True, "allow_duplicate_io_names": True},
    )


# --- qs_controller: (3), (7)-(10) --------------------------------------------------------

_CONTROLLER_IN = (
    Arg("x", 3, 1, "m", "(1)", "measured position, NED"),
    Arg("xdot", 3, 1, "m/s", "(1)", "measured velocity, NED"),
    Arg("R", 3, 3, "-", "(2)", "attitude, body NED to inertial NED, column-major"),
    Arg("lam", 1, 1, "N", "(1)", "current thrust lambda (integrator state), > 0"),
    Arg("xd", 3, 1, "m", "(3)", "desired position x_d (the VP p in teleoperation)"),
    Arg("xd_dot", 3, 1, "m/s", "(3)", "first derivative of x_d"),
    Arg("xd_ddot", 3, 1, "m/s^2", "(3)", "second derivative of x_d"),
    Arg("xd_dddot", 3, 1, "m/s^3", "(10)", "third derivative of x_d"),
    Arg("w3", 1, 1, "rad/s", "(9)", "yaw rate command, passed through to w[2]"),
    Arg("gains", 7, 1, "mixed", "(3),(5),(7)", f"gains {_GAINS_DOC}"),
)
_CONTROLLER_OUT = (
    Arg("lamdot", 1, 1, "N/s", "(9)", "thrust rate: integrate to get lambda"),
    Arg("w", 3, 1, "rad/s", "(9)", "body-rate command (w1, w2, w3); needs lam != 0"),
    Arg("v_e", 3, 1, "N", "(3)", "control generation error lam R e3 - v"),
)


def _build_controller() -> casadi.Function:
    law = backstepping.build_tracking_law()
    sx = [_sym(a) for a in _CONTROLLER_IN]
    x, xdot, R, lam, xd, xd_dot, xd_ddot, xd_dddot, w3, gains = sx
    u = law.uav
    mapping = {
        **_bind(u.x, x),
        **_bind(u.xdot, xdot),
        **_bind(u.R, R),
        u.lam: lam,
        **_bind(law.xd, xd),
        **_bind(law.xd_dot, xd_dot),
        **_bind(law.xd_ddot, xd_ddot),
        **_bind(law.xd_dddot, xd_dddot),
        law.w3: w3,
    }
    mapping.update(dict(zip(law.gains(), [gains[i] for i in range(7)], strict=True)))
    exprs = [law.lamdot, law.w1, law.w2, law.w3, *law.v_e]
    out = to_casadi(exprs, mapping)
    return _function(
        "qs_controller",
        _CONTROLLER_IN,
        _CONTROLLER_OUT,
        sx,
        [out[0], _vec(out[1:4]), _vec(out[4:7])],
    )


# --- qs_filter_step: (12) -----------------------------------------------------------------

_FILTER_IN = (
    Arg("qbar", 3, 1, "q units", "(12)", "filter output qbar at t"),
    Arg("qbar_dot", 3, 1, "q units/s", "(12)", "qbar_dot at t"),
    Arg("q", 3, 1, "q units", "(12)", "received master command q(k), held over the step"),
    Arg("bp", 1, 1, "1/s", "(12)", "b' > 0; k' = b'^2 (critical damping)"),
    Arg("dt", 1, 1, "s", "(12)", "step length >= 0"),
)
_FILTER_OUT = (
    Arg("qbar", 3, 1, "q units", "(12)", "exact qbar at t + dt"),
    Arg("qbar_dot", 3, 1, "q units/s", "(12)", "exact qbar_dot at t + dt"),
    Arg("qbar_ddot", 3, 1, "q units/s^2", "(12)", "qbar_ddot of (12) at t + dt"),
)


def _filter_step_exprs(
    qbar: casadi.SX, qbar_dot: casadi.SX, q: casadi.SX, transition: casadi.SX
) -> list[casadi.SX]:
    """qbar, qbar_dot after the exact step (12), per axis, from exp(A dt)."""
    f = filter_.derive_filter()
    t_map = {f.transition_symbols[i, j]: transition[i, j] for i in range(2) for j in range(2)}
    outs: list[list[casadi.SX]] = [[], []]
    for i in range(3):
        mapping = {f.qbar: qbar[i], f.qbar_dot: qbar_dot[i], f.q: q[i], **t_map}
        for o, v in zip(outs, to_casadi([f.qbar_next_t, f.qbar_dot_next_t], mapping), strict=True):
            o.append(v)
    return [_vec(o) for o in outs]


def _filter_transition_expr(bp: casadi.SX, dt: casadi.SX) -> casadi.SX:
    f = filter_.derive_filter()
    return to_casadi_matrix(f.transition, {f.bp: bp, f.dt: dt})


def _build_filter() -> casadi.Function:
    """Exact step of (12), built from the same expressions as qs_filter_transition and
    qs_filter_apply (so a runtime that keeps the transition of a fixed dt and applies it
    computes exactly what this function does)."""
    sx = [_sym(a) for a in _FILTER_IN]
    qbar, qbar_dot, q, bp, dt = sx
    nxt, nxt_dot = _filter_step_exprs(qbar, qbar_dot, q, _filter_transition_expr(bp, dt))
    f = filter_.derive_filter()
    ddot = [
        to_casadi([f.qbar_ddot], {f.qbar: nxt[i], f.qbar_dot: nxt_dot[i], f.q: q[i], f.bp: bp})[0]
        for i in range(3)
    ]
    return _function("qs_filter_step", _FILTER_IN, _FILTER_OUT, sx, [nxt, nxt_dot, _vec(ddot)])


_FILTER_TRANSITION = Arg(
    "transition", 2, 2, "-, 1/s, s, -", "(12)", "exp(A dt) of one axis (column-major)"
)
_FILTER_TRANSITION_IN = (_FILTER_IN[3], _FILTER_IN[4])
_FILTER_APPLY_IN = (*_FILTER_IN[0:3], _FILTER_TRANSITION)
_FILTER_APPLY_OUT = _FILTER_OUT[0:2]


def _build_filter_transition() -> casadi.Function:
    """exp(A dt) of (12): the transcendental part of the exact step, for a fixed dt."""
    sx = [_sym(a) for a in _FILTER_TRANSITION_IN]
    return _function(
        "qs_filter_transition",
        _FILTER_TRANSITION_IN,
        (_FILTER_TRANSITION,),
        sx,
        [_filter_transition_expr(*sx)],
    )


def _build_filter_apply() -> casadi.Function:
    """The exact step of (12) (qbar, qbar_dot) from a transition of qs_filter_transition."""
    sx = [_sym(a) for a in _FILTER_APPLY_IN]
    outs = _filter_step_exprs(*sx)
    return _function("qs_filter_apply", _FILTER_APPLY_IN, _FILTER_APPLY_OUT, sx, outs)


# --- qs_vp: (11), (13), (14) --------------------------------------------------------------


_VP_P = Arg("p", 3, 1, "m", "(11)", "virtual point position")
_VP_QBAR = Arg("qbar", 3, 1, "q units", "(11)", "filter output (12)")
_VP_QBAR_DOT = Arg("qbar_dot", 3, 1, "q units/s", "(13)", "its first derivative")
_VP_QBAR_DDOT = Arg("qbar_ddot", 3, 1, "q units/s^2", "(14)", "its second derivative")
_VP_ETA = Arg("eta", 1, 1, "m/s per q unit", "(11)", "velocity scale eta > 0")


def _vp_inputs(n_obstacles: int) -> tuple[Arg, ...]:
    return (
        _VP_P,
        _VP_QBAR,
        _VP_QBAR_DOT,
        _VP_QBAR_DDOT,
        _VP_ETA,
        Arg(
            "obstacles",
            6,
            n_obstacles,
            "m, m, m, m, m, m^2/s",
            "(11)",
            "column j: p_o (3), r_in, r_out, gain; gain <= 0 means inactive",
        ),
    )


_VP_OUT = (
    Arg("pdot", 3, 1, "m/s", "(11)", "eta qbar - grad phi"),
    Arg("pddot", 3, 1, "m/s^2", "(13)", "eta qbar_dot - H pdot"),
    Arg("pdddot", 3, 1, "m/s^3", "(14)", "eta qbar_ddot - H pddot - (dH/dt) pdot"),
    Arg("grad_phi", 3, 1, "m/s", "(11)", "sum over obstacles of grad phi_o (NaN inside r_in)"),
    Arg("phi", 1, 1, "m^2/s", "(11)", "sum of phi_o (+inf inside an obstacle's r_in)"),
    Arg("hess", 3, 3, "1/s", "(13)", "sum of Hessians H"),
    Arg("hess_dot", 3, 3, "1/s^2", "(14)", "dH/dt along pdot"),
)


_OBSTACLE_COLUMN = Arg(
    "obstacle", 6, 1, "m, m, m, m, m, m^2/s", "(11)", "p_o (3), r_in, r_out, gain (as qs_vp)"
)
_VP_OBSTACLE_ACTIVE_OUT = (
    Arg("active", 1, 1, "-", "(11)", "1 unless gain <= 0 or ||p - p_o|| >= r_out, else 0"),
    Arg(
        "gap",
        1,
        1,
        "m",
        "(11)",
        "||p - p_o|| - r_in: clearance to the obstacle's r_in (<= 0 exactly where p is inside)",
    ),
)
_VP_OBSTACLE_IN = (_VP_P, _OBSTACLE_COLUMN)
_RATE_RADIAL = Arg(
    "rate_radial",
    potential_.RATE_RADIAL_SIZE,
    1,
    "-, -, -, 1/(m s), 1/(m s)",
    "(14)",
    "n = (p - p_o)/d (3), k_nn, k of dH/dt (0 when inactive, NaN inside r_in)",
)
_PHI_SUM = Arg("phi_sum", 1, 1, "m^2/s", "(11)", "sum of phi_o over the obstacles so far")
_GRAD_SUM = Arg("grad_phi_sum", 3, 1, "m/s", "(11)", "sum of grad phi_o so far")
_HESS_SUM = Arg("hess_sum", 3, 3, "1/s", "(13)", "sum of the Hessians so far")
_HESS_DOT_SUM = Arg("hess_dot_sum", 3, 3, "1/s^2", "(14)", "sum of dH/dt along pdot so far")
_VP_OBSTACLE_ACC_IN = (_VP_P, _OBSTACLE_COLUMN, _PHI_SUM, _GRAD_SUM, _HESS_SUM)
# The Hessian is symmetric (each obstacle's H = a n n' + b I, and so their sum): the pieces
# the runtime chains carry its lower triangle only, which saves the three duplicate sums per
# obstacle.  Column-major lower triangle: H00, H10, H20, H11, H21, H22.
HESS_PACKED_INDEX = ((0, 0), (1, 0), (2, 0), (1, 1), (2, 1), (2, 2))
"""(row, column) of the Hessian's entries in the packed ``hess_sum`` / ``hess`` inputs."""
_HESS_SUM_PACKED = Arg(
    "hess_sum",
    len(HESS_PACKED_INDEX),
    1,
    "1/s",
    "(13)",
    "sum of the Hessians so far, symmetric: its lower triangle H00, H10, H20, H11, H21, H22",
)
_VP_OBSTACLE_SUPPORT_IN = (_VP_P, _OBSTACLE_COLUMN, _PHI_SUM, _GRAD_SUM, _HESS_SUM_PACKED)
_VP_OBSTACLE_OUT = (
    Arg("phi_sum", 1, 1, "m^2/s", "(11)", "phi_sum + phi_o (+inf inside r_in)"),
    Arg("grad_phi_sum", 3, 1, "m/s", "(11)", "grad_phi_sum + grad phi_o (NaN inside r_in)"),
    Arg("hess_sum", 3, 3, "1/s", "(13)", "hess_sum + the Hessian of phi_o"),
    _RATE_RADIAL,
)
# The same outputs where the obstacle is in its support (no inactive or inside values), the
# Hessian sum packed as its input.
_VP_OBSTACLE_SUPPORT_OUT = (
    dataclasses.replace(_VP_OBSTACLE_OUT[0], doc="phi_sum + phi_o"),
    dataclasses.replace(_VP_OBSTACLE_OUT[1], doc="grad_phi_sum + grad phi_o"),
    dataclasses.replace(
        _HESS_SUM_PACKED, doc="hess_sum + the Hessian of phi_o (lower triangle, as hess_sum)"
    ),
    dataclasses.replace(_VP_OBSTACLE_OUT[3], doc="n = (p - p_o)/d (3), k_nn, k of dH/dt"),
)
_VP_PDOT = Arg("pdot", 3, 1, "m/s", "(14)", "VP velocity (qs_vp_velocity)")
_HESS_DOT_PDOT_SUM = Arg(
    "hess_dot_pdot_sum", 3, 1, "m/s^3", "(14)", "sum of (dH/dt) pdot over the obstacles so far"
)
_VP_OBSTACLE_RATE_IN = (_HESS_DOT_PDOT_SUM, _RATE_RADIAL, _VP_PDOT)
_VP_OBSTACLE_RATE_OUT = (
    Arg(
        "hess_dot_pdot_sum",
        3,
        1,
        "m/s^3",
        "(14)",
        "hess_dot_pdot_sum + (dH/dt) pdot of phi_o",
    ),
)
_VP_OBSTACLE_HESS_DOT_IN = (_HESS_DOT_SUM, _RATE_RADIAL, _VP_PDOT)
_VP_OBSTACLE_HESS_DOT_OUT = (
    Arg("hess_dot_sum", 3, 3, "1/s^2", "(14)", "hess_dot_sum + dH/dt of phi_o along pdot"),
)
_VP_SUMMED_GRAD = Arg("grad_phi", 3, 1, "m/s", "(11)", "sum over obstacles of grad phi_o")
_VP_VELOCITY_IN = (_VP_QBAR, _VP_ETA, _VP_SUMMED_GRAD)
_VP_VELOCITY_OUT = (Arg("pdot", 3, 1, "m/s", "(11)", "eta qbar - grad phi"),)
_VP_DERIVATIVES_IN = (
    _VP_QBAR,
    _VP_QBAR_DOT,
    _VP_QBAR_DDOT,
    _VP_ETA,
    _VP_SUMMED_GRAD,
    dataclasses.replace(
        _HESS_SUM_PACKED,
        name="hess",
        doc="sum over obstacles of the Hessians, symmetric: its lower triangle H00, H10, H20, "
        "H11, H21, H22",
    ),
    Arg("hess_dot_pdot", 3, 1, "m/s^3", "(14)", "sum over obstacles of (dH/dt) pdot"),
)
_VP_DERIVATIVES_OUT = (
    Arg("pddot", 3, 1, "m/s^2", "(13)", "eta qbar_dot - H pdot"),
    Arg("pdddot", 3, 1, "m/s^3", "(14)", "eta qbar_ddot - H pddot - (dH/dt) pdot"),
)


def _obstacle_mapping(
    p: casadi.SX, column: casadi.SX
) -> tuple[potential_.ObstaclePotential, dict[sp.Symbol, casadi.SX]]:
    """The potential of one obstacle with its symbols bound to (p, obstacle column[6])."""
    pot = potential_.derive_potential()
    mapping = {
        **_bind(pot.p, p),
        **_bind(pot.p_o, column[0:3]),
        pot.r_in: column[3],
        pot.r_out: column[4],
        pot.gain: column[5],
    }
    mapping[pot.d] = casadi.norm_2(p - column[0:3])
    mapping[pot.sigma] = to_casadi([pot.sigma_value], mapping)[0]
    return pot, mapping


def _build_vp_obstacle_active() -> casadi.Function:
    """Support of phi_o (the complement of the potential's ``inactive`` region) and d - r_in.

    ``d - r_in <= 0`` exactly where ``d <= r_in`` (the potential's ``inside`` region) on
    the same ``d``: with gradual underflow a floating-point difference is zero only for
    equal operands and has the sign of their order; under flush-to-zero a non-zero
    difference is flushed only when both operands are tiny (below about 2^-103 in float),
    and ``d``, the root of a sum of squares, is 0 or far above that.
    """
    sx = [_sym(a) for a in _VP_OBSTACLE_IN]
    pot, mapping = _obstacle_mapping(*sx)
    active, gap = to_casadi([sp.Piecewise((0, pot.inactive), (1, True)), pot.d - pot.r_in], mapping)
    return _function(
        "qs_vp_obstacle_active", _VP_OBSTACLE_IN, _VP_OBSTACLE_ACTIVE_OUT, sx, [active, gap]
    )


def _packed(hess: casadi.SX | casadi.MX) -> casadi.SX | casadi.MX:
    """The lower triangle of a symmetric 3 x 3 matrix as the packed column of
    :data:`HESS_PACKED_INDEX`."""
    return casadi.vertcat(*(hess[i, j] for i, j in HESS_PACKED_INDEX))


def _obstacle_terms(name: str, outputs: tuple[Arg, ...], regions: bool) -> casadi.Function:
    """phi_o, its gradient and Hessian (13) of one obstacle added to the sums so far, and
    its ``rate_radial`` (14), from the radial scalars of the potential's formula branch.

    With ``regions`` each scalar is wrapped in the potential's regions
    (:meth:`ObstaclePotential.region`) before the gradient and Hessian are assembled from
    them (:func:`radial_assembly`), so the region selects run per scalar, not per output
    entry; without, the formula branch alone is translated (valid in the support only).
    Accumulating inside the function (a NULL sum reads as zero) keeps the per-obstacle terms
    in registers instead of a caller's loop over stored terms.  Without ``regions`` (the
    runtime's piece) the Hessian sum is packed (:data:`HESS_PACKED_INDEX`).
    """
    inputs = _VP_OBSTACLE_ACC_IN if regions else _VP_OBSTACLE_SUPPORT_IN
    sx = [_sym(a) for a in inputs]
    p, column, phi_sum, grad_sum, hess_sum = sx
    pot, mapping = _obstacle_mapping(p, column)
    scalars = to_casadi(list(pot.radial_scalars), mapping)
    if regions:
        value = sp.Symbol("value")
        scalars = [to_casadi([pot.region(value)], {**mapping, value: s})[0] for s in scalars]
    names = sp.Matrix(sp.symbols(f"scalar_0:{len(scalars)}"))
    by_name = dict(zip(names, scalars, strict=True))
    n, (slope, a, b, k_nn, k) = names[0:3, 0], names[3:8]
    grad, hess = potential_.radial_assembly(n, slope, a, b)
    phi = to_casadi([pot.phi_radial if regions else pot.phi_radial_formula], mapping)[0]
    grad_sx, hess_sx, radial_sx = (
        to_casadi_matrix(m, by_name) for m in (grad, hess, sp.Matrix([*n, k_nn, k]))
    )
    hess_term = hess_sx if regions else _packed(hess_sx)
    return _function(
        name,
        inputs,
        outputs,
        sx,
        [phi_sum + phi, grad_sum + grad_sx, hess_sum + hess_term, radial_sx],
    )


def _build_vp_obstacle() -> casadi.Function:
    """One obstacle's terms (:func:`_obstacle_terms`) at any p: 0 where the obstacle is
    inactive, +inf phi and NaN derivatives inside r_in."""
    return _obstacle_terms("qs_vp_obstacle", _VP_OBSTACLE_OUT, regions=True)


def _build_vp_obstacle_support() -> casadi.Function:
    """One obstacle's terms (:func:`_obstacle_terms`) for a p in its support,
    ``r_in < ||p - p_o|| < r_out`` with gain > 0 (``qs_vp_obstacle_active``: active 1,
    gap > 0): the formula branch without the region selects, about a third of
    ``qs_vp_obstacle``'s operations.  There it computes what ``qs_vp_obstacle`` does, the
    same operations on the same values (equal values; the sign of an exact zero may
    differ); elsewhere its value is the formula's, which is not the potential's (the
    caller tests the support first)."""
    return _obstacle_terms("qs_vp_obstacle_support", _VP_OBSTACLE_SUPPORT_OUT, regions=False)


def _radial_rate_function(
    name: str,
    inputs: tuple[Arg, ...],
    outputs: tuple[Arg, ...],
    assembly: Callable[[sp.Matrix, sp.Matrix], sp.Matrix],
) -> casadi.Function:
    """``sum + assembly(rate_radial, pdot)`` for one obstacle, as an SX function."""
    sx = [_sym(a) for a in inputs]
    acc, radial, pdot = sx
    radial_sym = sp.Matrix(sp.symbols(f"rate_radial_0:{potential_.RATE_RADIAL_SIZE}"))
    pdot_sym = sp.Matrix(sp.symbols("pdot_0:3"))
    mapping = {**_bind(radial_sym, radial), **_bind(pdot_sym, pdot)}
    term = to_casadi_matrix(assembly(radial_sym, pdot_sym), mapping)
    return _function(name, inputs, outputs, sx, [acc + term])


def _build_vp_obstacle_rate() -> casadi.Function:
    """(dH/dt) pdot of one obstacle (the term of (14)), from its ``rate_radial``, added to
    the sum so far."""
    return _radial_rate_function(
        "qs_vp_obstacle_rate",
        _VP_OBSTACLE_RATE_IN,
        _VP_OBSTACLE_RATE_OUT,
        potential_.hess_dot_pdot_from_radial,
    )


def _build_vp_obstacle_hess_dot() -> casadi.Function:
    """dH/dt of one obstacle along pdot (the matrix qs_vp reports), added to the sum."""
    return _radial_rate_function(
        "qs_vp_obstacle_hess_dot",
        _VP_OBSTACLE_HESS_DOT_IN,
        _VP_OBSTACLE_HESS_DOT_OUT,
        potential_.hess_dot_from_radial,
    )


def _vp_bindings(vp: virtual_point.VirtualPoint, sx: dict[str, casadi.SX]) -> dict:
    names = {
        "qbar": vp.qbar,
        "qbar_dot": vp.qbar_dot,
        "qbar_ddot": vp.qbar_ddot,
        "grad_phi": vp.grad,
        "hess": vp.hess,
        "hess_dot": vp.hess_dot,
        "hess_dot_pdot": vp.hess_dot_pdot,
    }
    out: dict[sp.Symbol, casadi.SX] = {vp.eta: sx["eta"]}
    for name, value in sx.items():
        if name in names:
            out.update(_bind(names[name], value))
    return out


def _build_vp_velocity() -> casadi.Function:
    """(11): the VP velocity from the summed gradient."""
    vp = virtual_point.build_virtual_point()
    sx = [_sym(a) for a in _VP_VELOCITY_IN]
    base = _vp_bindings(vp, {a.name: v for a, v in zip(_VP_VELOCITY_IN, sx, strict=True)})
    pdot = to_casadi_matrix(vp.pdot, base)
    return _function("qs_vp_velocity", _VP_VELOCITY_IN, _VP_VELOCITY_OUT, sx, [pdot])


_VP_FREE_IN = (_VP_QBAR, _VP_QBAR_DOT, _VP_QBAR_DDOT, _VP_ETA)
_VP_FREE_OUT = _VP_OUT[0:3]


def _build_vp_free() -> casadi.Function:
    """(11), (13), (14) where no obstacle's potential is non-zero (grad, H, dH/dt = 0)."""
    vp = virtual_point.build_virtual_point()
    sx = [_sym(a) for a in _VP_FREE_IN]
    base = _vp_bindings(vp, {a.name: v for a, v in zip(_VP_FREE_IN, sx, strict=True)})
    zero = {s: 0 for m in (vp.grad, vp.hess, vp.hess_dot) for s in m}
    outs = [to_casadi_matrix(m.subs(zero), base) for m in (vp.pdot, vp.pddot, vp.pdddot)]
    return _function("qs_vp_free", _VP_FREE_IN, _VP_FREE_OUT, sx, outs)


def _build_vp_derivatives() -> casadi.Function:
    """(13), (14): pddot and pdddot from the summed potential derivatives (the Hessian
    packed, :data:`HESS_PACKED_INDEX`)."""
    vp = virtual_point.build_virtual_point()
    sx = [_sym(a) for a in _VP_DERIVATIVES_IN]
    named = {a.name: v for a, v in zip(_VP_DERIVATIVES_IN, sx, strict=True)}
    packed = named.pop("hess")
    base = _vp_bindings(vp, named)
    for k, (i, j) in enumerate(HESS_PACKED_INDEX):  # H is symmetric: both halves of a pair
        base[vp.hess[i, j]] = base[vp.hess[j, i]] = packed[k]
    outs = [to_casadi_matrix(vp.pddot, base), to_casadi_matrix(vp.pdddot_rate, base)]
    return _function("qs_vp_derivatives", _VP_DERIVATIVES_IN, _VP_DERIVATIVES_OUT, sx, outs)


def _chainable(f: casadi.Function) -> casadi.Function:
    """The same SX as ``f`` with its outputs renamed ``*_next`` (mapaccum needs distinct IO
    names; the accumulated inputs and outputs share theirs)."""
    sx = [casadi.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    return casadi.Function(
        f.name(),
        sx,
        f(*sx) if f.n_out() > 1 else [f(*sx)],
        [f.name_in(i) for i in range(f.n_in())],
        [f.name_out(i) + "_next" for i in range(f.n_out())],
    )


def _build_vp(n_obstacles: int) -> casadi.Function:
    """(11), (13), (14) with the potential summed over the obstacle table.

    The per-obstacle terms are the SX functions of ``qs_vp_obstacle`` and
    ``qs_vp_obstacle_rate``, chained over the table's columns in a C loop (CasADi
    ``mapaccum``: the sums start at zero and each column adds its terms, as the firmware
    runtime does over the active columns), so code size and stack do not grow with the
    number of obstacles.
    """
    inputs = _vp_inputs(n_obstacles)
    terms, rate = _chainable(_build_vp_obstacle()), _chainable(_build_vp_obstacle_rate())
    hess_rate = _chainable(_build_vp_obstacle_hess_dot())
    chained_terms = terms.mapaccum("qs_vp_obstacles", n_obstacles, [2, 3, 4], [0, 1, 2])
    chained_rate = rate.mapaccum("qs_vp_obstacles_rate", n_obstacles, [0], [0])
    chained_hess_dot = hess_rate.mapaccum("qs_vp_obstacles_hess_dot", n_obstacles, [0], [0])
    f_pdot, f_tail = _build_vp_velocity(), _build_vp_derivatives()

    mx = [casadi.MX.sym(a.name, a.rows, a.cols) for a in inputs]
    p, qb, qbd, qbdd, et, obstacles = mx
    phis, grads, hesses, radial = chained_terms(
        casadi.repmat(p, 1, n_obstacles), obstacles, 0, casadi.MX.zeros(3, 1), casadi.MX.zeros(3, 3)
    )
    last = n_obstacles - 1
    phi, grad = phis[:, last], grads[:, last]
    hess = hesses[:, 3 * last : 3 * n_obstacles]
    pdot = f_pdot(qb, et, grad)
    pdots = casadi.repmat(pdot, 1, n_obstacles)
    hess_dot_pdot = chained_rate(casadi.MX.zeros(3, 1), radial, pdots)[:, last]
    hess_dots = chained_hess_dot(casadi.MX.zeros(3, 3), radial, pdots)
    hess_dot = hess_dots[:, 3 * last : 3 * n_obstacles]
    pddot, pdddot = f_tail(qb, qbd, qbdd, et, grad, _packed(hess), hess_dot_pdot)
    return casadi.Function(
        "qs_vp",
        mx,
        [pdot, pddot, pdddot, grad, phi, hess, hess_dot],
        [a.name for a in inputs],
        [a.name for a in _VP_OUT],
        {"cse": True},
    )


# --- qs_haptic (18), qs_master (19) -------------------------------------------------------

_HAPTIC_IN = (
    Arg("xdot", 3, 1, "m/s", "(18)", "UAV velocity"),
    Arg("grad_phi", 3, 1, "m/s", "(18)", "summed potential gradient (qs_vp)"),
    Arg("eta", 1, 1, "m/s per q unit", "(18)", "velocity scale of (11)"),
)
_HAPTIC_OUT = (Arg("y", 3, 1, "q units", "(18)", "haptic feedback (x_dot + grad phi)/eta"),)

_MASTER_IN = (
    Arg("q", 3, 1, "m", "(19)", "master device position"),
    Arg("qdot", 3, 1, "m/s", "(19)", "master device velocity"),
    Arg("ybar", 3, 1, "m", "(19)", "PSPM-modulated set-position ybar(k)"),
    Arg("B", 3, 1, "N s/m", "(19)", "diagonal of the damping B > 0"),
    Arg("K1", 3, 1, "N/m", "(19)", "diagonal of the stiffness K1 > 0"),
    Arg("K", 3, 1, "N/m", "(19)", "diagonal of the coupling stiffness K > 0"),
)
_MASTER_OUT = (Arg("tau", 3, 1, "N", "(19)", "-B qdot - K1 q - K (q - ybar)"),)


def _build_haptic() -> casadi.Function:
    h = haptics.build_haptics()
    sx = [_sym(a) for a in _HAPTIC_IN]
    mapping = {**_bind(h.xdot, sx[0]), **_bind(h.grad, sx[1]), h.eta: sx[2]}
    return _function("qs_haptic", _HAPTIC_IN, _HAPTIC_OUT, sx, [to_casadi_matrix(h.y, mapping)])


def _build_master() -> casadi.Function:
    h = haptics.build_haptics()
    sx = [_sym(a) for a in _MASTER_IN]
    mapping: dict[sp.Symbol, casadi.SX] = {}
    for symbols, value in zip((h.q, h.qdot, h.ybar, h.B, h.K1, h.K), sx, strict=True):
        mapping.update(_bind(symbols, value))
    return _function("qs_master", _MASTER_IN, _MASTER_OUT, sx, [to_casadi_matrix(h.tau, mapping)])


# --- qs_pspm, qs_dmin ---------------------------------------------------------------------

_PSPM_IN = (
    Arg("E_prev", 1, 1, "J", "PSPM", "reservoir E(k-1) >= 0"),
    Arg("Dmin_prev", 1, 1, "J", "PSPM", "dissipation bound D_min(k-1) >= 0 (qs_dmin)"),
    Arg("q_tk", 3, 1, "m", "PSPM", "master position at the reception time t_k"),
    Arg("y_k", 3, 1, "m", "PSPM", "received feedback y(k)"),
    Arg("ybar_prev", 3, 1, "m", "PSPM", "previous modulated set-position ybar(k-1)"),
    Arg("K", 3, 1, "N/m", "(19)", "diagonal of K > 0"),
    Arg("E_max", 1, 1, "J", "PSPM", "reservoir ceiling E_bar >= 0"),
)
_PSPM_OUT = (
    Arg("ybar", 3, 1, "m", "PSPM", "ybar(k): closest point to y(k) keeping E(k) >= 0"),
    Arg("E", 1, 1, "J", "PSPM", "reservoir E(k) after the ceiling"),
    Arg("projected", 1, 1, "-", "PSPM", "1 if the passivity constraint was active, else 0"),
    Arg("discarded", 1, 1, "J", "PSPM", "energy cut by the ceiling E_max"),
)

_DMIN_IN = (
    Arg("B", 3, 1, "N s/m", "PSPM", "diagonal of B > 0"),
    Arg("q_hi", 3, 1, "m", "PSPM", "max of each coordinate of q over [t_k, t_k+1)"),
    Arg("q_lo", 3, 1, "m", "PSPM", "min of each coordinate of q over [t_k, t_k+1)"),
    Arg("T", 1, 1, "s", "PSPM", "interval length t_k+1 - t_k; T <= 0 gives 0"),
)
_DMIN_OUT = (Arg("Dmin", 1, 1, "J", "PSPM", "sum_i B_i (q_hi_i - q_lo_i)^2 / T"),)


def _build_pspm() -> casadi.Function:
    ps = pspm.derive_pspm()
    sx = [_sym(a) for a in _PSPM_IN]
    E_prev, Dmin_prev, q_tk, y_k, ybar_prev, K, E_max = sx
    mapping = {
        ps.E_prev: E_prev,
        ps.Dmin_prev: Dmin_prev,
        **_bind(ps.q, q_tk),
        **_bind(ps.y, y_k),
        **_bind(ps.ybar_prev, ybar_prev),
        **_bind(ps.K, K),
        ps.E_max: E_max,
    }
    rho = to_casadi([ps.rho_value], mapping)[0]
    mapping[ps.rho] = rho
    mu = casadi.SX(0.0)
    for _ in range(pspm.NEWTON_ITERATIONS):
        mu = to_casadi([ps.newton_step], {**mapping, ps.mu: mu})[0]
    mapping[ps.mu_final] = mu
    ybar = to_casadi_matrix(ps.ybar_selected, mapping)
    energy, projected = to_casadi([ps.energy_selected, ps.projected], mapping)
    ceiling = {**mapping, ps.E_unceiled: energy}
    E, discarded = to_casadi([ps.energy_ceiled, ps.discarded], ceiling)
    return _function("qs_pspm", _PSPM_IN, _PSPM_OUT, sx, [ybar, E, projected, discarded])


def _build_dmin() -> casadi.Function:
    ps = pspm.derive_pspm()
    sx = [_sym(a) for a in _DMIN_IN]
    mapping = {**_bind(ps.B, sx[0]), **_bind(ps.q_hi, sx[1]), **_bind(ps.q_lo, sx[2]), ps.T: sx[3]}
    return _function("qs_dmin", _DMIN_IN, _DMIN_OUT, sx, [to_casadi([ps.dmin], mapping)[0]])


# --- qs_gain_margins ----------------------------------------------------------------------

_MARGINS_IN = (
    Arg("gains", 7, 1, "mixed", "(3),(5),(7)", f"gains {_GAINS_DOC}"),
    Arg("eta", 1, 1, "m/s per q unit", "(11)", "velocity scale"),
    Arg("bp", 1, 1, "1/s", "(12)", "filter b' (k' = b'^2)"),
    Arg("epsbar", 1, 1, "1/s", "(15)", "V_p cross-term weight eps_bar"),
)


@cache
def margin_names() -> tuple[tuple[str, str], ...]:
    """``(key, label)`` of each entry of ``qs_gain_margins``' output, in order."""
    margins, _ = conditions.derive_margins()
    return tuple((m.key, m.label) for m in margins)


def _margins_header() -> str:
    names = margin_names()
    lines = [
        "/* Indices of qs_gain_margins' output: margin > 0 exactly when the condition holds. */",
        "#ifndef QS_GAIN_MARGIN_COUNT",
        f"#define QS_GAIN_MARGIN_COUNT {len(names)}",
    ]
    for i, (key, label) in enumerate(names):
        lines.append(f"#define QS_GAIN_MARGIN_{key} {i} /* {label} */")
    labels = ", ".join('"' + label.replace('"', "'") + '"' for _, label in names)
    lines.append("/* Initializer for a table of the labels above, in index order. */")
    lines.append(f"#define QS_GAIN_MARGIN_LABELS {{ {labels} }}")
    keys = ", ".join(f'"QS_GAIN_MARGIN_{key}"' for key, _ in names)
    lines.append(f"#define QS_GAIN_MARGIN_KEYS {{ {keys} }}")
    lines.append("#endif")
    return "\n".join(lines) + "\n"


def _build_margins() -> casadi.Function:
    margins, _ = conditions.derive_margins()
    s = conditions.margin_symbols()
    sx = [_sym(a) for a in _MARGINS_IN]
    gains, eta, bp, epsbar = sx
    names = ("m", "g", "b", "k", "gamma", "alpha", "eps")
    mapping = {s[n]: gains[i] for i, n in enumerate(names)}
    mapping.update({s["eta"]: eta, s["bp"]: bp, s["epsbar"]: epsbar})
    out = to_casadi([m.expr for m in margins], mapping)
    outputs = (
        Arg(
            "margins",
            len(margins),
            1,
            "mixed",
            "(6),(16)",
            "one entry per derived condition, > 0 exactly when it holds (QS_GAIN_MARGIN_*)",
        ),
    )
    return _function("qs_gain_margins", _MARGINS_IN, outputs, sx, [_vec(out)])


def catalogue(n_obstacles: int = DEFAULT_OBSTACLES) -> list[FunctionSpec]:
    """All generated functions, in the order of the public contract.

    Parameters
    ----------
    n_obstacles : int
        Columns of the obstacle table of ``qs_vp`` (>= 1).

    Returns
    -------
    list of FunctionSpec
        The specs; ``build()`` derives and translates on demand.
    """
    if n_obstacles < 1:
        raise ValueError(f"n_obstacles = {n_obstacles} must be at least 1")
    n_margins = len(margin_names())
    return [
        FunctionSpec(
            "qs_controller",
            "Backstepping tracking control: thrust rate and body rates.",
            "(3), (7)-(10)",
            _CONTROLLER_IN,
            _CONTROLLER_OUT,
            _build_controller,
            _sources("model", "backstepping"),
        ),
        FunctionSpec(
            "qs_filter_step",
            "Exact step of the critically damped filter (12) with q held constant.",
            "(12)",
            _FILTER_IN,
            _FILTER_OUT,
            _build_filter,
            _sources("filter"),
        ),
        # qs_filter_step in two parts, for a runtime that steps with a fixed dt: the
        # transition (exp) once per dt, the application every step.
        FunctionSpec(
            "qs_filter_transition",
            "Transition matrix exp(A dt) of the filter (12), one axis.",
            "(12)",
            _FILTER_TRANSITION_IN,
            (_FILTER_TRANSITION,),
            _build_filter_transition,
            _sources("filter"),
        ),
        FunctionSpec(
            "qs_filter_apply",
            "Exact step of the filter (12) from its transition matrix.",
            "(12)",
            _FILTER_APPLY_IN,
            _FILTER_APPLY_OUT,
            _build_filter_apply,
            _sources("filter"),
        ),
        FunctionSpec(
            "qs_vp",
            "Virtual point velocity and its derivatives with the obstacle "
            f"potential summed over {n_obstacles} obstacles.",
            "(11), (13), (14)",
            _vp_inputs(n_obstacles),
            _VP_OUT,
            lambda: _build_vp(n_obstacles),
            _sources("potential", "virtual_point"),
            regenerate=f"quadstep generate --obstacles {n_obstacles}",
        ),
        FunctionSpec(
            "qs_haptic",
            "Haptic feedback signal sent to the master.",
            "(18)",
            _HAPTIC_IN,
            _HAPTIC_OUT,
            _build_haptic,
            _sources("haptics"),
        ),
        FunctionSpec(
            "qs_master",
            "Master PD coupling torque.",
            "(19)",
            _MASTER_IN,
            _MASTER_OUT,
            _build_master,
            _sources("haptics"),
        ),
        FunctionSpec(
            "qs_pspm",
            "Passive set-position modulation: projection of y(k) onto the "
            "passivity ellipsoid, reservoir update and ceiling.",
            "PSPM (Sec. 4)",
            _PSPM_IN,
            _PSPM_OUT,
            _build_pspm,
            _sources("pspm"),
        ),
        FunctionSpec(
            "qs_dmin",
            "PSPM dissipation lower bound over one reception interval.",
            "PSPM (Sec. 4)",
            _DMIN_IN,
            _DMIN_OUT,
            _build_dmin,
            _sources("pspm"),
        ),
        FunctionSpec(
            "qs_gain_margins",
            "Signed margins of every derived gain condition.",
            "(6), (16), V_p, Q_bar",
            _MARGINS_IN,
            (
                Arg(
                    "margins",
                    n_margins,
                    1,
                    "mixed",
                    "(6),(16)",
                    "one entry per derived condition, > 0 exactly when it holds",
                ),
            ),
            _build_margins,
            _sources("conditions", "tracking_lyapunov", "teleop_lyapunov"),
            header_extra=_margins_header(),
        ),
        # The pieces of qs_vp, for a runtime that sums only the obstacles whose potential is
        # non-zero at p (the firmware_c onboard step): same derivation, same arithmetic.
        FunctionSpec(
            "qs_vp_obstacle_active",
            "Whether one obstacle's potential can be non-zero at p (its support); d - r_in.",
            "(11)",
            _VP_OBSTACLE_IN,
            _VP_OBSTACLE_ACTIVE_OUT,
            _build_vp_obstacle_active,
            _sources("potential"),
        ),
        FunctionSpec(
            "qs_vp_obstacle",
            "One obstacle's potential, gradient and Hessian added to the sums so far; its "
            "Hessian-rate coefficients.",
            "(11), (13)",
            _VP_OBSTACLE_ACC_IN,
            _VP_OBSTACLE_OUT,
            _build_vp_obstacle,
            _sources("potential"),
        ),
        FunctionSpec(
            "qs_vp_obstacle_support",
            "qs_vp_obstacle for a p in the obstacle's support (r_in < ||p - p_o|| < r_out, "
            "gain > 0; qs_vp_obstacle_active: active 1, gap > 0), without region selects; "
            "not defined elsewhere.",
            "(11), (13)",
            _VP_OBSTACLE_SUPPORT_IN,
            _VP_OBSTACLE_SUPPORT_OUT,
            _build_vp_obstacle_support,
            _sources("potential"),
        ),
        FunctionSpec(
            "qs_vp_obstacle_rate",
            "One obstacle's Hessian rate applied to the VP velocity, (dH/dt) pdot, from its "
            "coefficients, added to the sum so far.",
            "(14)",
            _VP_OBSTACLE_RATE_IN,
            _VP_OBSTACLE_RATE_OUT,
            _build_vp_obstacle_rate,
            _sources("potential"),
        ),
        FunctionSpec(
            "qs_vp_velocity",
            "Virtual point velocity from the summed potential gradient.",
            "(11)",
            _VP_VELOCITY_IN,
            _VP_VELOCITY_OUT,
            _build_vp_velocity,
            _sources("virtual_point"),
        ),
        FunctionSpec(
            "qs_vp_free",
            "Virtual point velocity and its derivatives where no obstacle is active.",
            "(11), (13), (14)",
            _VP_FREE_IN,
            _VP_FREE_OUT,
            _build_vp_free,
            _sources("virtual_point"),
        ),
        FunctionSpec(
            "qs_vp_derivatives",
            "Virtual point acceleration and jerk from the summed potential derivatives.",
            "(13), (14)",
            _VP_DERIVATIVES_IN,
            _VP_DERIVATIVES_OUT,
            _build_vp_derivatives,
            _sources("virtual_point"),
        ),
    ]
