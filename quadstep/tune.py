"""``quadstep tune``: gains proposed from physical time constants, analysed and checked.

The proposal has three parts, each traceable to the paper's equations.

**Tracking law (4)-(7).**  Per axis the linear error system (4)+(7) is
``d/dt (e, e_dot, v_e) = A (e, e_dot, v_e)`` with ``A`` from
:func:`quadstep.symbolic.tracking_lyapunov.derive_tracking_lyapunov`; its characteristic
polynomial (computed here from that ``A`` by SymPy) is

    det(sI - A) = (s^2 + (b/m) s + k/m)(s + alpha) + (gamma/m)(s + eps).

The requested closed-loop eigenvalues are the pair of the position error,
``-zeta omega_n +- j omega_n sqrt(1 - zeta^2)`` (real ``-zeta omega_n +- omega_n
sqrt(zeta^2 - 1)`` for ``zeta >= 1``), and ``-1/tau_ve`` for the backstepping error ``v_e``;
their polynomial is ``s^3 + c2 s^2 + c1 s + c0``.  With ``eps = b/(2m)`` (the midpoint of the
derived interval ``0 < eps < b/m`` of (6)) coefficient matching gives, for any ``b``,

    beta  = b/m,
    alpha = c2 - beta,
    gamma = m (c0 - alpha c1 + alpha^2 beta) / (3 beta/2 - c2)
          = m (beta - 2 zeta omega_n) [(beta - zeta omega_n - 1/tau_ve)^2
                                        + omega_n^2 (1 - zeta^2)] / (3 beta/2 - c2),
    k     = m (beta^3 - c2 beta^2 + c1 beta - 2 c0) / (3 beta - 2 c2),

a one-parameter family of exact placements (the closed forms are solved by SymPy at run time;
the display is for reading).  Taking (4) alone (``b = 2 zeta omega_n m``, ``k = omega_n^2 m``)
is the end point ``gamma -> 0`` of this family and is not admissible: at an eigenvalue
``lambda`` of ``m s^2 + b s + k`` the polynomial equals ``(gamma/m)(lambda + eps) != 0``, so
with ``gamma > 0`` the coupling of (7) always moves the pair.  Along ``0 < b < b_max`` (the
first positive zero or pole of ``alpha(b)``, ``k(b)``, ``gamma(b)``) all three keep the signs
they have at ``b -> 0+``, where ``alpha = c2``, ``k = m c0/c2`` and
``gamma = m (c1 c2 - c0)/c2`` are positive (Hurwitz).  The remaining degree of freedom is the
*coupling* ``rho`` in ``(0, 1)``: ``b = (1 - rho) b_max``.  For ``zeta < 1`` and
``1/tau_ve > zeta omega_n`` (``v_e`` faster than the envelope of ``e``),
``b_max = 2 zeta omega_n m``, so ``rho`` is the share of the damping of (4) that the
backstepping coupling ``gamma`` takes over; ``rho -> 0`` is the decoupled limit above.

**Filter and virtual point (11)-(17).**  ``b'`` comes from the filter time constant
(``b' = 1/tau_f``, the double pole of the critically damped (12), ``k' = b'^2`` from
:func:`quadstep.symbolic.filter.derive_filter`) or from its -3 dB bandwidth
(``omega_bw = b' sqrt(10^(3/20) - 1)``); ``eta = v_max / q_max`` (full device deflection
commands the maximum VP speed, (11)).  ``eps_bar`` is the geometric mean of the interval
obtained by solving the derived margins of :func:`quadstep.symbolic.conditions.derive_margins`
for it (``eta^2/(4k') < eps_bar < 2b'`` for the current derivation); when that interval is
empty or narrower than a factor :data:`EPSBAR_MIN_RATIO`, ``b'`` is raised until it is not,
and the output says so.  The obstacle gain ``G`` and ``M_bar`` put the level set
``phi_o = M_bar`` at the depth ``sigma_M`` into every influence shell
(``d_M = r_out - sigma_M (r_out - r_in)``; phi_o depends on ``d`` only through ``sigma``) and
make ``min ||grad phi_o||`` on ``phi_o >= M_bar`` equal ``safety`` times the bound of (17);
:func:`quadstep.symbolic.conditions.prop1_evaluation` then confirms (17).

**Master (19).**  ``B``, ``K1``, ``K``, ``D_device`` and the haptic rate are taken as given and
checked against Colgate-Schenkel's sampled-data passivity condition
(:func:`quadstep.symbolic.conditions.sampled_coupling_passivity`).

The linear analysis uses python-control: the poles of (4)+(7), the step response and -3 dB
bandwidth of (12), and the exact discrete step of (12) against ``control.c2d`` (zero-order
hold, ``q`` is held between receptions) at the VP loop period.  Finally the proposed TOML is
validated by :func:`quadstep.config.parse` and checked by
:func:`quadstep.check.run_checks`: exit 0 when every derived condition (and every cross-check)
holds, 1 otherwise, 2 for an invalid option (named, with its bound).
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.optimize
import sympy as sp

from .argtypes import is_real, output_problem
from .check import CheckReport, format_report, run_checks
from .config import Config, ConfigError, LinkConfig, parse
from .symbolic import conditions, potential, teleop_lyapunov, tracking_lyapunov
from .symbolic import filter as filter_

__all__ = [
    "EPSBAR_MIN_RATIO",
    "C2D_TOLERANCE",
    "TuneError",
    "TuneRequest",
    "TrackingDesign",
    "TeleopDesign",
    "ErrorSystemAnalysis",
    "FilterAnalysis",
    "Proposal",
    "requested_eigenvalues",
    "propose_tracking",
    "derived_interval",
    "propose_teleop",
    "eigenvalue_tolerance",
    "analyse_error_system",
    "filter_discretisation",
    "analyse_filter",
    "propose",
    "to_toml",
    "format_analysis",
    "request_from_args",
    "add_arguments",
    "run",
]

#: ``eps_bar``'s derived interval must span at least this factor (``hi/lo``), so that its
#: geometric mean keeps a factor ``sqrt(EPSBAR_MIN_RATIO)`` from either bound.
EPSBAR_MIN_RATIO = 4.0

#: Required agreement of the exact step of (12) with ``control.c2d`` (max difference, see
#: :func:`filter_discretisation`).
C2D_TOLERANCE = 1e-12
#: Largest b' dt of the discretisation analysed (exp(-700) ~ 1e-304, near the double range).
_BP_DT_MAX = 700.0

#: Relative tolerance of the placed eigenvalues for simple and double eigenvalues (a double
#: eigenvalue, ``zeta = 1``, is defective and numerically only known to about
#: ``sqrt(machine epsilon)``); see :func:`eigenvalue_tolerance`.
EIGENVALUE_RTOL = 1e-6

_BANDWIDTH_FACTOR = math.sqrt(10.0 ** (3.0 / 20.0) - 1.0)  # omega_-3dB / b' of (12)


class TuneError(ValueError):
    """An invalid ``quadstep tune`` option; the message names the option and its bound."""


# --------------------------------------------------------------------------------------------
# Request


@dataclass(frozen=True)
class TuneRequest:
    """Physical inputs of the proposal (SI units).

    Attributes
    ----------
    m, g : float
        Mass [kg] and gravity [m/s^2] of (1).
    omega_n, zeta : float
        Natural frequency [rad/s] and damping ratio of the position-error pair of (4)+(7).
    tau_ve : float
        Time constant [s] of the ``v_e`` eigenvalue ``-1/tau_ve`` of (4)+(7).
    coupling : float
        ``rho`` in (0, 1): ``b = (1 - rho) b_max`` (module docstring).
    bp : float
        Requested ``b'`` [1/s] of (12) (may be raised, see :func:`propose_teleop`).
    q_max, v_max : float
        Device workspace bound ``||q|| <= q_max`` [m] and VP speed it commands [m/s].
    obstacles : tuple
        ``(position, r_in, r_out)`` per obstacle [m].
    level_depth : float
        ``sigma_M`` in (0, 1): depth of the level set ``phi_o = M_bar`` in the shell.
    safety : float
        Factor (> 1) by which ``min ||grad phi_o||`` exceeds the bound of (17).
    B, K1, K, D_device : tuple of float
        Master gains of (19) [N s/m, N/m, N/m] and device damping [N s/m], per axis.
    rate_hz : float
        Haptic loop rate [Hz].
    E0, E_max : float
        PSPM reservoir start and ceiling [J].
    vp_rate_hz : float
        VP/filter loop rate [Hz] (step of (12); used for the c2d cross-check).
    """

    m: float = 0.5
    g: float = 9.81
    omega_n: float = 2.0
    zeta: float = 0.9
    tau_ve: float = 0.2
    coupling: float = 0.25
    bp: float = 4.0
    q_max: float = 0.12
    v_max: float = 1.2
    obstacles: tuple[tuple[tuple[float, float, float], float, float], ...] = (
        ((3.0, 0.0, -1.0), 0.5, 1.5),
    )
    level_depth: float = 0.5
    safety: float = 2.0
    B: tuple[float, float, float] = (1.0, 1.0, 1.0)
    K1: tuple[float, float, float] = (10.0, 10.0, 10.0)
    K: tuple[float, float, float] = (30.0, 30.0, 30.0)
    D_device: tuple[float, float, float] = (1.2, 1.2, 1.2)
    rate_hz: float = 1000.0
    E0: float = 0.05
    E_max: float = 0.2
    vp_rate_hz: float = 100.0

    def validate(self) -> None:
        """Check every input against its physical range.

        Raises
        ------
        TuneError
            Naming the command-line option, its value and the bound it violates.
        """
        scalars = {
            "--coupling": self.coupling,
            "--level-depth": self.level_depth,
            "--prop1-safety": self.safety,
            "--E0": self.E0,
            "--E-max": self.E_max,
        }
        vectors = {
            "--master-B": self.B,
            "--master-K1": self.K1,
            "--master-K": self.K,
            "--device-damping": self.D_device,
        }
        for option, vector in vectors.items():
            _require(len(vector) == 3, f"{option} = {vector!r} must have 3 components")
            scalars.update({f"{option}[{i}]": v for i, v in enumerate(vector)})
        for j, obstacle in enumerate(self.obstacles):
            _require(
                len(obstacle) == 3 and len(obstacle[0]) == 3,
                f"--obstacle {j} = {obstacle!r} must be (position (3), R_IN, R_OUT)",
            )
        for j, (position, r_in, r_out) in enumerate(self.obstacles):
            scalars.update({f"--obstacle {j}: R_IN": r_in, f"--obstacle {j}: R_OUT": r_out})
            scalars.update({f"--obstacle {j}: position[{i}]": x for i, x in enumerate(position)})
        positive = {
            "--mass": self.m,
            "--gravity": self.g,
            "--omega-n": self.omega_n,
            "--zeta": self.zeta,
            "--tau-ve": self.tau_ve,
            "b' (--filter-tau, --filter-bandwidth)": self.bp,
            "--q-max": self.q_max,
            "--v-max": self.v_max,
            "--haptic-rate": self.rate_hz,
            "--vp-rate": self.vp_rate_hz,
        }
        for option, value in {**scalars, **positive}.items():
            _require(is_real(value), f"{option} = {value!r} must be a real number")
            _require(math.isfinite(value), f"{option} = {value} must be finite")
        for option, value in positive.items():
            _require(value > 0.0, f"{option} = {value:g} must be > 0")
        for option, value in (("--coupling", self.coupling), ("--level-depth", self.level_depth)):
            _require(0.0 < value < 1.0, f"{option} = {value:g} must lie in (0, 1)")
        _require(self.safety > 1.0, f"--prop1-safety = {self.safety:g} must be > 1")
        for option, vector in list(vectors.items())[:3]:  # B, K1, K > 0 (19)
            for i, v in enumerate(vector):
                _require(v > 0.0, f"{option}[{i}] = {v:g} must be > 0")
        for i, v in enumerate(self.D_device):
            _require(v >= 0.0, f"--device-damping[{i}] = {v:g} must be >= 0")
        _require(self.E0 >= 0.0, f"--E0 = {self.E0:g} must be >= 0")
        eta = self.v_max / self.q_max  # (11): VP speed per metre of master displacement
        _require(
            math.isfinite(eta) and eta > 0.0,
            f"eta = --v-max / --q-max = {self.v_max:g} / {self.q_max:g} = {eta:g} must be "
            f"finite and > 0",
        )
        _require(self.E_max >= self.E0, f"--E-max = {self.E_max:g} must be >= --E0 = {self.E0:g}")
        bp_dt = self.bp / self.vp_rate_hz
        _require(
            bp_dt <= _BP_DT_MAX,
            f"--vp-rate = {self.vp_rate_hz:g} Hz: b' dt = {bp_dt:g} must be <= {_BP_DT_MAX:g} "
            f"(the filter's exact step exp(-b' dt) underflows beyond; b' = {self.bp:g} 1/s)",
        )
        for j, (_, r_in, r_out) in enumerate(self.obstacles):
            _require(r_in > 0.0, f"--obstacle {j}: R_IN = {r_in:g} must be > 0")
            _require(r_out > r_in, f"--obstacle {j}: R_OUT = {r_out:g} must exceed R_IN = {r_in:g}")


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise TuneError(message)


def _positive_real_roots(coefficients: Sequence[float]) -> list[float]:
    """Positive real roots of a polynomial (highest power first).

    A multiple real root comes out of :func:`numpy.roots` with an imaginary part of order
    ``sqrt(machine epsilon)``, so roots within ``1e-6`` (relative) of the real axis count as
    real; a spurious cut only shortens an interval that is probed segment by segment anyway.
    """
    coefficients = np.trim_zeros(np.asarray(coefficients, dtype=float), "f")
    if len(coefficients) < 2:
        return []
    roots = np.roots(coefficients)
    near_real = np.abs(roots.imag) <= 1e-6 * np.maximum(1.0, np.abs(roots))
    return [float(r.real) for r in roots[near_real] if r.real > 0.0]


# --------------------------------------------------------------------------------------------
# Tracking law (4)-(7)


@dataclass(frozen=True)
class TrackingDesign:
    """Gains of (3), (5), (7) placing the eigenvalues of (4)+(7).

    Attributes
    ----------
    b, k, gamma, alpha, eps : float
        Proposed gains (``eps = b/(2m)``).
    requested : numpy.ndarray
        The three requested eigenvalues (complex).
    b_max : float
        End of the admissible family ``0 < b < b_max`` [N s/m].
    b_decoupled, k_decoupled : float
        ``2 zeta omega_n m`` and ``omega_n^2 m``: (4) taken alone (``gamma -> 0``).
    eps_interval : tuple of float
        The derived interval of (6) at ``(m, b, k)`` (``eps`` is its midpoint).
    """

    b: float
    k: float
    gamma: float
    alpha: float
    eps: float
    requested: np.ndarray
    b_max: float
    b_decoupled: float
    k_decoupled: float
    eps_interval: tuple[float, float]


def requested_eigenvalues(omega_n: float, zeta: float, tau_ve: float) -> np.ndarray:
    """The closed-loop eigenvalues requested of (4)+(7).

    Parameters
    ----------
    omega_n, zeta : float
        Natural frequency [rad/s] and damping ratio of the position-error pair.
    tau_ve : float
        Time constant [s] of the ``v_e`` eigenvalue.

    Returns
    -------
    numpy.ndarray
        ``[-zeta omega_n + j omega_n sqrt(1 - zeta^2), conjugate, -1/tau_ve]`` (complex; the
        pair is real, ``-zeta omega_n +- omega_n sqrt(zeta^2 - 1)``, for ``zeta >= 1``).
    """
    root = np.sqrt(complex(zeta * zeta - 1.0))
    return np.array(
        [omega_n * (-zeta + root), omega_n * (-zeta - root), -1.0 / tau_ve], dtype=complex
    )


@dataclass(frozen=True)
class _Placement:
    """Coefficient-matching solution of det(sI - A) = s^3 + c2 s^2 + c1 s + c0, eps = b/(2m)."""

    symbols: tuple[sp.Symbol, ...]  # (m, b, c2, c1, c0)
    alpha: Callable[..., float]
    k: Callable[..., float]
    gamma: Callable[..., float]
    critical: Callable[..., list[float]]  # polynomial coefficients in b of all num/den


_PLACEMENT: list[_Placement] = []


def _placement() -> _Placement:
    if _PLACEMENT:
        return _PLACEMENT[0]
    trk = tracking_lyapunov.cached()
    s = sp.Symbol("s")
    c2, c1, c0 = sp.symbols("c2 c1 c0", positive=True)
    A = trk.A.subs(trk.eps, trk.b / (2 * trk.m))
    coeffs = sp.Poly((s * sp.eye(3) - A).det(), s).all_coeffs()
    if len(coeffs) != 4 or sp.simplify(coeffs[0] - 1) != 0:
        raise RuntimeError(f"(4)+(7) is expected to be monic of degree 3, got {coeffs}")
    equations = [sp.Eq(coeffs[1], c2), sp.Eq(coeffs[2], c1), sp.Eq(coeffs[3], c0)]
    solutions = sp.solve(equations, [trk.alpha, trk.k, trk.gamma], dict=True)
    if len(solutions) != 1:
        raise RuntimeError(f"eigenvalue placement expected one solution, got {solutions}")
    solution = solutions[0]
    args = (trk.m, trk.b, c2, c1, c0)
    exprs = [sp.factor(solution[x]) for x in (trk.alpha, trk.k, trk.gamma)]
    polys = []
    for expr in exprs:
        num, den = sp.fraction(sp.together(expr))
        polys += [sp.Poly(num, trk.b).all_coeffs(), sp.Poly(den, trk.b).all_coeffs()]
    critical = sp.lambdify(args, polys, "math")
    placement = _Placement(
        symbols=args,
        alpha=sp.lambdify(args, exprs[0], "math"),
        k=sp.lambdify(args, exprs[1], "math"),
        gamma=sp.lambdify(args, exprs[2], "math"),
        critical=critical,
    )
    _PLACEMENT.append(placement)
    return placement


def propose_tracking(
    m: float, omega_n: float, zeta: float, tau_ve: float, coupling: float
) -> TrackingDesign:
    """Gains ``b, k, gamma, alpha, eps`` placing the eigenvalues of (4)+(7) exactly.

    Parameters
    ----------
    m : float
        Mass [kg].
    omega_n, zeta : float
        Requested position-error pair (natural frequency [rad/s], damping ratio).
    tau_ve : float
        Requested ``v_e`` time constant [s] (eigenvalue ``-1/tau_ve``).
    coupling : float
        ``rho`` in (0, 1), ``b = (1 - rho) b_max``.

    Returns
    -------
    TrackingDesign
        The gains; ``eps = b/(2m)`` is the midpoint of the derived (6).

    Raises
    ------
    TuneError
        If an input is out of range.

    Notes
    -----
    The method is described in the module docstring: coefficient matching of
    ``det(sI - A)`` of (4)+(7) with the requested polynomial.

    Examples
    --------
    >>> d = propose_tracking(0.5, 2.0, 0.9, 0.2, 0.25)
    >>> round(d.b, 6), round(d.eps, 6)
    (1.35, 1.35)
    """
    for option, value in (("--mass", m), ("--omega-n", omega_n), ("--zeta", zeta)):
        _require(value > 0.0, f"{option} = {value:g} must be > 0")
    _require(tau_ve > 0.0, f"--tau-ve = {tau_ve:g} must be > 0")
    _require(0.0 < coupling < 1.0, f"--coupling = {coupling:g} must lie in (0, 1)")
    requested = requested_eigenvalues(omega_n, zeta, tau_ve)
    c2, c1, c0 = (float(c.real) for c in np.poly(requested)[1:])
    place = _placement()
    # Proof obligation of the family: at b -> 0+ alpha, k, gamma are positive (Hurwitz).
    at_zero = [place.alpha(m, 0.0, c2, c1, c0), place.k(m, 0.0, c2, c1, c0)]
    at_zero.append(place.gamma(m, 0.0, c2, c1, c0))
    if min(at_zero) <= 0.0:
        raise RuntimeError(f"placement family not positive at b -> 0+: {at_zero}")
    b_max = math.inf
    for coefficients in place.critical(m, 0.0, c2, c1, c0):  # coefficients do not involve b
        for root in _positive_real_roots(coefficients):
            b_max = min(b_max, root)
    if not math.isfinite(b_max):
        raise RuntimeError("placement family is unbounded: alpha = c2 - b/m must vanish")
    b = (1.0 - coupling) * b_max
    eps = b / (2.0 * m)
    alpha = place.alpha(m, b, c2, c1, c0)
    k = place.k(m, b, c2, c1, c0)
    gamma = place.gamma(m, b, c2, c1, c0)
    if min(alpha, k, gamma) <= 0.0:
        raise RuntimeError(f"placement gave non-positive gains alpha={alpha}, k={k}, gamma={gamma}")
    interval = derived_interval("eps", {"m": m, "b": b, "k": k, "gamma": gamma, "alpha": alpha})
    if interval is None or interval[0] != 0.0 or abs(interval[1] - 2.0 * eps) > 1e-12 * eps:
        raise RuntimeError(f"derived (6) interval {interval} no longer has midpoint b/(2m)")
    return TrackingDesign(
        b=b,
        k=k,
        gamma=gamma,
        alpha=alpha,
        eps=eps,
        requested=requested,
        b_max=b_max,
        b_decoupled=2.0 * zeta * omega_n * m,
        k_decoupled=omega_n * omega_n * m,
        eps_interval=interval,
    )


# --------------------------------------------------------------------------------------------
# Derived intervals


_MARGINS: list[list[conditions.Margin]] = []


def _margins() -> list[conditions.Margin]:
    if not _MARGINS:
        _MARGINS.append(conditions.derive_margins()[0])
    return _MARGINS[0]


_Coefficients = Callable[..., list[float]]
_INTERVAL_CACHE: dict[tuple[str, frozenset[str]], tuple[tuple[str, ...], list[_Coefficients]]] = {}


def _interval_polynomials(
    subject: str, known: frozenset[str]
) -> tuple[tuple[str, ...], list[_Coefficients]]:
    """Derived margins in ``subject`` as numeric polynomial-coefficient functions (cached)."""
    key = (subject, known)
    if key not in _INTERVAL_CACHE:
        symbols = conditions.margin_symbols()
        x = symbols[subject]
        involving = [mg.expr for mg in _margins() if x in mg.expr.free_symbols]
        missing = set().union(*({str(v) for v in e.free_symbols} for e in involving)) - known
        if missing:  # a margin left out would widen the interval (epsbar alone: (0, inf))
            raise ValueError(
                f"the derived margins in {subject} also involve {sorted(missing)}: give their "
                "values"
            )
        relevant = involving
        if not relevant:
            raise RuntimeError(f"no derived margin constrains {subject}")
        others = tuple(sorted(known - {subject}))
        args = [symbols[n] for n in others]
        functions = [sp.lambdify(args, sp.Poly(expr, x).all_coeffs(), "math") for expr in relevant]
        _INTERVAL_CACHE[key] = (others, functions)
    return _INTERVAL_CACHE[key]


def derived_interval(subject: str, values: Mapping[str, float]) -> tuple[float, float] | None:
    """Where one parameter satisfies every derived margin, the others fixed.

    The margins of :func:`quadstep.symbolic.conditions.derive_margins` that involve
    ``subject`` (every other parameter in them given in ``values``) are polynomials in it;
    their positive real
    roots split ``(0, inf)`` into segments, each tested at an interior point.

    Parameters
    ----------
    subject : str
        A name of :func:`quadstep.symbolic.conditions.margin_symbols`, e.g. ``"epsbar"``.
    values : mapping
        Values of the other parameters the relevant margins contain.

    Returns
    -------
    tuple of float or None
        ``(lo, hi)`` (``hi`` may be ``inf``), the single feasible segment, or ``None`` when
        no segment is feasible.

    Raises
    ------
    ValueError
        If ``subject`` is not a margin parameter, a value is not finite and > 0, or a
        margin in ``subject`` involves a parameter ``values`` does not give.
    RuntimeError
        If the feasible set is not one interval (the derivation changed shape).

    Examples
    --------
    >>> lo, hi = derived_interval("epsbar", {"eta": 10.0, "bp": 4.0})
    >>> round(lo, 6), round(hi, 6)
    (1.5625, 8.0)
    """
    symbols = conditions.margin_symbols()
    if subject not in symbols:
        raise ValueError(f"{subject!r} is not a margin parameter")
    for name, value in values.items():
        if not (is_real(value) and math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} = {value!r} must be a finite number > 0")
    known = frozenset(n for n in values if n in symbols) | {subject}
    others, functions = _interval_polynomials(subject, known)
    polys = [
        np.asarray(function(*(values[n] for n in others)), dtype=float) for function in functions
    ]
    cuts = {0.0}
    for poly in polys:
        cuts.update(_positive_real_roots(poly))
    edges = sorted(cuts) + [math.inf]
    feasible = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        probe = 2.0 * lo + 1.0 if math.isinf(hi) else 0.5 * (lo + hi)
        if all(float(np.polyval(poly, probe)) > 0.0 for poly in polys):
            if feasible and feasible[-1][1] == lo:
                feasible[-1] = (feasible[-1][0], hi)
            else:
                feasible.append((lo, hi))
    if not feasible:
        return None
    if len(feasible) > 1:
        raise RuntimeError(f"derived margins leave {subject} in {feasible}, not one interval")
    return feasible[0]


# --------------------------------------------------------------------------------------------
# Teleoperation (11)-(17)


@dataclass(frozen=True)
class TeleopDesign:
    """Parameters of (11), (12), V_p and Prop. 1 (17).

    Attributes
    ----------
    eta, bp, kp, epsbar : float
        ``eta = v_max/q_max``, ``b'``, ``k' = b'^2``, ``eps_bar``.
    bp_requested : float
        ``b'`` asked for; ``bp`` differs when the interval forced a raise.
    epsbar_interval : tuple of float
        The derived interval of ``eps_bar`` at ``(eta, b')``.
    notes : tuple of str
        What was changed and why.
    gain, M_bar : float
        Obstacle gain ``G`` [m^2/s] and level ``M_bar`` [m^2/s].
    bound : float
        Right-hand side of (17) [m/s].
    levels : tuple of float
        ``d_M`` per obstacle [m].
    """

    eta: float
    bp: float
    kp: float
    epsbar: float
    bp_requested: float
    epsbar_interval: tuple[float, float]
    notes: tuple[str, ...]
    gain: float
    M_bar: float
    bound: float
    levels: tuple[float, ...]


def _epsbar_ratio(eta: float, bp: float) -> float:
    interval = derived_interval("epsbar", {"eta": eta, "bp": bp})
    if interval is None:
        return 0.0
    lo, hi = interval
    return math.inf if lo <= 0.0 else hi / lo


_POTENTIAL: list[tuple[Callable[..., float], Callable[..., float]]] = []


def _potential() -> tuple[Callable[..., float], Callable[..., float]]:
    if not _POTENTIAL:
        pot = potential.derive_profile()
        _POTENTIAL.append((pot.lambdify_profile(), pot.lambdify_slope()))
    return _POTENTIAL[0]


def propose_teleop(
    bp: float,
    q_max: float,
    v_max: float,
    obstacles: Sequence[tuple[Sequence[float], float, float]],
    level_depth: float = 0.5,
    safety: float = 2.0,
) -> TeleopDesign:
    """``eta``, ``b'``, ``eps_bar``, obstacle gain and ``M_bar`` for (11)-(17).

    Parameters
    ----------
    bp : float
        Requested ``b'`` [1/s] of (12).
    q_max, v_max : float
        Device workspace [m] and the VP speed [m/s] full deflection commands in (11).
    obstacles : sequence
        ``(position, r_in, r_out)`` per obstacle.
    level_depth : float
        ``sigma_M`` in (0, 1).
    safety : float
        ``min ||grad phi_o|| / bound`` of (17) on ``phi_o >= M_bar``.

    Returns
    -------
    TeleopDesign
        The parameters (``b'`` possibly raised, recorded in ``notes``).

    Examples
    --------
    >>> t = propose_teleop(4.0, 0.12, 1.2, [((3.0, 0.0, -1.0), 0.5, 1.5)])
    >>> round(t.eta, 6), round(t.epsbar, 6)
    (10.0, 3.535534)
    """
    eta = v_max / q_max
    notes = []
    bp_requested = bp
    ratio = _epsbar_ratio(eta, bp)
    if ratio < EPSBAR_MIN_RATIO:
        interval = derived_interval("epsbar", {"eta": eta, "bp": bp})
        what = (
            "is empty"
            if interval is None
            else f"({interval[0]:.6g}, {interval[1]:.6g}) spans only a factor {ratio:.4g}"
        )
        lo_bp, hi_bp = bp, 2.0 * bp
        while _epsbar_ratio(eta, hi_bp) < EPSBAR_MIN_RATIO:
            lo_bp, hi_bp = hi_bp, 2.0 * hi_bp
        for _ in range(50):  # geometric bisection: 2^-50 of an octave
            mid = math.sqrt(lo_bp * hi_bp)
            if _epsbar_ratio(eta, mid) < EPSBAR_MIN_RATIO:
                lo_bp = mid
            else:
                hi_bp = mid
        bp = hi_bp
        notes.append(
            f"b' raised from {bp_requested:.6g} to {bp:.6g} 1/s: at eta = {eta:.6g} the derived "
            f"eps_bar interval {what} (need a factor {EPSBAR_MIN_RATIO:g})"
        )
    f = filter_.derive_filter()
    kp = float(f.critical_kp.subs(f.bp, bp))
    interval = derived_interval("epsbar", {"eta": eta, "bp": bp})
    if interval is None or not (interval[0] > 0.0 and math.isfinite(interval[1])):
        raise RuntimeError(f"eps_bar interval {interval} is not a bounded positive interval")
    epsbar = math.sqrt(interval[0] * interval[1])

    bound = teleop_lyapunov.prop1_gradient_bound(eta, bp, epsbar, q_max)
    phi, slope = _potential()
    levels = []
    unit_slopes = []
    unit_phis = []
    for _, r_in, r_out in obstacles:
        d_M = r_out - level_depth * (r_out - r_in)
        levels.append(d_M)
        unit_phis.append(phi(d_M, r_in, r_out, 1.0))  # depends on sigma_M only
        unit_slopes.append(abs(slope(d_M, r_in, r_out, 1.0)))
    if obstacles:
        gain = safety * bound / min(unit_slopes)
        # Equal up to rounding; the largest keeps every level set at or inside d_M, where
        # the slope is at least its value at d_M (monotone slope, Prop. 1 in conditions).
        M_bar = gain * max(unit_phis)
    else:
        # No obstacle: (17) holds vacuously; M_bar keeps the level it would have for a unit
        # shell so that the configuration stays complete.
        gain = safety * bound
        M_bar = gain * phi(1.0 - level_depth, 0.0, 1.0, 1.0)
        notes.append("no obstacle: Prop. 1 (17) holds vacuously")
    return TeleopDesign(
        eta=eta,
        bp=bp,
        kp=kp,
        epsbar=epsbar,
        bp_requested=bp_requested,
        epsbar_interval=interval,
        notes=tuple(notes),
        gain=gain,
        M_bar=M_bar,
        bound=bound,
        levels=tuple(levels),
    )


# --------------------------------------------------------------------------------------------
# Linear analysis (python-control)


@dataclass(frozen=True)
class ErrorSystemAnalysis:
    """Poles of (4)+(7) per axis.

    Attributes
    ----------
    A : numpy.ndarray
        ``error_system_matrix`` at the proposed gains.
    poles : numpy.ndarray
        ``control.poles`` of ``ss(A, [0, 1/m, 0]^T, [1, 0, 0], 0)`` (force disturbance on
        (4) to position error).
    wn, damping : numpy.ndarray
        ``control.damp``: natural frequency and damping ratio per pole.
    eigvals : numpy.ndarray
        ``numpy.linalg.eigvals(A)`` (independent of python-control).
    max_error : float
        Largest distance between requested and placed eigenvalues (matched pairwise).
    tolerance : float
        :func:`eigenvalue_tolerance` of the requested eigenvalues.
    dc_gain : float
        Static position error per unit force disturbance [m/N].
    rate : float
        Theorem 1's guaranteed ``c`` (``V2(t) <= V2(0) exp(-c t)``) [1/s].
    """

    A: np.ndarray
    poles: np.ndarray
    wn: np.ndarray
    damping: np.ndarray
    eigvals: np.ndarray
    max_error: float
    tolerance: float
    dc_gain: float
    rate: float

    @property
    def placed(self) -> bool:
        """Whether the placed eigenvalues equal the requested ones within tolerance."""
        return self.max_error <= self.tolerance


def eigenvalue_tolerance(requested: np.ndarray) -> float:
    """How closely computed eigenvalues can match ``requested``.

    An eigenvalue of multiplicity ``nu`` of a defective matrix is perturbed by about
    ``(machine epsilon)^(1/nu)`` relative to the matrix scale, so the tolerance is
    ``max |requested| * max(EIGENVALUE_RTOL, 100 eps^(1/nu))``.

    Parameters
    ----------
    requested : numpy.ndarray
        Requested eigenvalues.

    Returns
    -------
    float
        Absolute tolerance.
    """
    scale = float(np.abs(requested).max())
    close = np.abs(requested[:, None] - requested[None, :]) <= 1e-9 * scale
    nu = int(close.sum(axis=1).max())
    return scale * max(EIGENVALUE_RTOL, 100.0 * float(np.finfo(float).eps) ** (1.0 / nu))


def _matched_distance(a: np.ndarray, b: np.ndarray) -> float:
    cost = np.abs(np.asarray(a)[:, None] - np.asarray(b)[None, :])
    rows, cols = scipy.optimize.linear_sum_assignment(cost)
    return float(cost[rows, cols].max())


def analyse_error_system(m: float, design: TrackingDesign) -> ErrorSystemAnalysis:
    """Closed-loop eigenvalues of the linear error system (4)+(7).

    Parameters
    ----------
    m : float
        Mass [kg].
    design : TrackingDesign
        Output of :func:`propose_tracking`.

    Returns
    -------
    ErrorSystemAnalysis
        Poles (python-control and numpy), their frequencies/dampings and the placement error.
    """
    import control

    A = tracking_lyapunov.error_system_matrix(
        m, design.b, design.k, design.gamma, design.alpha, design.eps
    )
    sys_e = control.ss(A, [[0.0], [1.0 / m], [0.0]], [[1.0, 0.0, 0.0]], [[0.0]])
    poles = np.asarray(control.poles(sys_e))
    wn, damping, _ = control.damp(sys_e, doprint=False)
    eigvals = np.linalg.eigvals(A)
    error = max(
        _matched_distance(poles, design.requested), _matched_distance(eigvals, design.requested)
    )
    return ErrorSystemAnalysis(
        A=A,
        poles=poles,
        wn=np.asarray(wn),
        damping=np.asarray(damping),
        eigvals=eigvals,
        max_error=error,
        tolerance=eigenvalue_tolerance(design.requested),
        dc_gain=float(np.real(control.dcgain(sys_e))),
        rate=tracking_lyapunov.guaranteed_rate(
            m, design.b, design.k, design.gamma, design.alpha, design.eps
        ),
    )


def filter_discretisation(bp: float, dt: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Exact step of (12) against ``control.c2d(..., 'zoh')``.

    The exact step of :func:`quadstep.symbolic.filter.derive_filter` (``qbar_next``,
    ``qbar_dot_next`` in ``qbar, qbar_dot, q, b', dt``, ``q`` held) is linear in
    ``(qbar, qbar_dot, q)``: the columns of ``A_d`` are the step of the unit states with
    ``q = 0``, ``B_d`` the step of ``q = 1`` from rest.  Its ``transition`` matrix must equal
    ``A_d`` too (the state ``qbar - q`` has the same dynamics).

    Parameters
    ----------
    bp : float
        ``b'`` [1/s] (``k' = b'^2``).
    dt : float
        Step [s].

    Returns
    -------
    A_d, B_d : numpy.ndarray
        Exact discrete matrices (state ``(qbar, qbar_dot)``, input ``q``).
    max_difference : float
        Largest difference to ``control.c2d`` (and of ``transition`` to ``A_d``), each matrix
        scaled by ``max(1, its largest |entry|)``: absolute for entries up to 1, relative for
        the ``k' dt``-sized entries of a fast filter.

    Examples
    --------
    >>> _, _, diff = filter_discretisation(4.0, 0.01)
    >>> diff < 1e-12
    True
    """
    import control

    f = filter_.derive_filter()
    step = sp.lambdify((f.qbar, f.qbar_dot, f.q, f.bp, f.dt), [f.qbar_next, f.qbar_dot_next])
    A_d = np.column_stack([step(1.0, 0.0, 0.0, bp, dt), step(0.0, 1.0, 0.0, bp, dt)])
    B_d = np.array(step(0.0, 0.0, 1.0, bp, dt), dtype=float).reshape(2, 1)
    transition = np.array(f.transition.subs({f.bp: bp, f.dt: dt}), dtype=float)
    A, B, C = filter_.state_space(bp)
    sys_d = control.c2d(control.ss(A, B, C, [[0.0]]), dt, method="zoh")

    def scaled(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.abs(a - b).max()) / max(1.0, float(np.abs(b).max()))

    difference = max(scaled(A_d, sys_d.A), scaled(B_d, sys_d.B), scaled(transition, A_d))
    return A_d, B_d, difference


@dataclass(frozen=True)
class FilterAnalysis:
    """Step response, bandwidth and discretisation check of (12).

    Attributes
    ----------
    poles : numpy.ndarray
        ``control.poles`` (double at ``-b'``).
    step : dict
        ``control.step_info`` of ``qbar`` for a unit step of ``q``.
    bandwidth : float
        ``control.bandwidth`` (-3 dB) [rad/s].
    bandwidth_closed_form : float
        ``b' sqrt(10^(3/20) - 1)`` [rad/s].
    dt : float
        VP loop period [s].
    A_d, B_d : numpy.ndarray
        Exact discrete step.
    c2d_difference : float
        Max (scaled) difference to ``control.c2d`` (zoh), see :func:`filter_discretisation`.
    """

    poles: np.ndarray
    step: dict[str, float]
    bandwidth: float
    bandwidth_closed_form: float
    dt: float
    A_d: np.ndarray
    B_d: np.ndarray
    c2d_difference: float


def analyse_filter(bp: float, dt: float) -> FilterAnalysis:
    """Linear analysis of the critically damped filter (12).

    Parameters
    ----------
    bp : float
        ``b'`` [1/s].
    dt : float
        VP loop period [s].

    Returns
    -------
    FilterAnalysis
        Poles, step response, -3 dB bandwidth and the c2d cross-check.
    """
    import control

    A, B, C = filter_.state_space(bp)
    sys_f = control.ss(A, B, C, [[0.0]])
    info = control.step_info(sys_f)
    A_d, B_d, difference = filter_discretisation(bp, dt)
    return FilterAnalysis(
        poles=np.asarray(control.poles(sys_f)),
        step={key: float(value) for key, value in info.items()},
        bandwidth=float(control.bandwidth(sys_f)),
        bandwidth_closed_form=bp * _BANDWIDTH_FACTOR,
        dt=dt,
        A_d=A_d,
        B_d=B_d,
        c2d_difference=difference,
    )


# --------------------------------------------------------------------------------------------
# Proposal, TOML, checks


@dataclass
class Proposal:
    """Everything ``quadstep tune`` computes.

    Attributes
    ----------
    request : TuneRequest
        The inputs.
    tracking : TrackingDesign
        Gains of (3)-(7).
    teleop : TeleopDesign
        Parameters of (11)-(17).
    toml : str
        The proposed configuration (tables and keys of ``examples/hummingbird.toml``).
    config : Config
        ``toml`` parsed by :func:`quadstep.config.parse`.
    error_system : ErrorSystemAnalysis
        Poles of (4)+(7).
    filter : FilterAnalysis
        Analysis of (12).
    report : CheckReport
        :func:`quadstep.check.run_checks` of ``config``.
    problems : list of str
        Failed cross-checks (placement, c2d) besides the derived conditions.
    """

    request: TuneRequest
    tracking: TrackingDesign
    teleop: TeleopDesign
    toml: str
    config: Config
    error_system: ErrorSystemAnalysis
    filter: FilterAnalysis
    report: CheckReport
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every derived condition holds and every cross-check passes."""
        return not self.report.failures and not self.problems


def _num(value: float) -> str:
    return repr(float(value))


def _vec(values: Sequence[float]) -> str:
    return "[" + ", ".join(_num(v) for v in values) + "]"


def to_toml(request: TuneRequest, tracking: TrackingDesign, teleop: TeleopDesign) -> str:
    """The proposed configuration as a TOML document.

    Parameters
    ----------
    request : TuneRequest
        Inputs (mass, master, PSPM, obstacles).
    tracking : TrackingDesign
        Gains of (3)-(7).
    teleop : TeleopDesign
        Parameters of (11)-(17).

    Returns
    -------
    str
        A document with the tables and keys of ``examples/hummingbird.toml``.
    """
    r, t, p = request, tracking, teleop
    lam = ", ".join(f"{z.real:.6g}{z.imag:+.6g}j" for z in t.requested)
    lines = [
        "# Proposed by `quadstep tune` from physical time constants; SI units, NED frame.",
        f"# (4)+(7) eigenvalues per axis: {lam}",
        f"#   (omega_n = {r.omega_n:g} rad/s, zeta = {r.zeta:g}, tau_ve = {r.tau_ve:g} s, "
        f"coupling rho = {r.coupling:g})",
        f"# filter (12): b' = {p.bp:g} 1/s (time constant {1.0 / p.bp:.6g} s), "
        f"eta = v_max/q_max = {r.v_max:g}/{r.q_max:g}",
        *[f"# note: {note}" for note in p.notes],
        "",
        "[uav]",
        f"m = {_num(r.m)}  # kg",
        f"g = {_num(r.g)}  # m/s^2",
        "",
        "[controller]  # (3), (5), (7)",
        f"b = {_num(t.b)}  # N s/m, (1 - rho) b_max, b_max = {t.b_max:.6g}",
        f"k = {_num(t.k)}  # N/m, eigenvalue placement of (4)+(7)",
        f"gamma = {_num(t.gamma)}  # backstepping coupling of (7)",
        f"alpha = {_num(t.alpha)}  # 1/s, decay of v_e in (7)",
        f"eps = {_num(t.eps)}  # 1/s, midpoint b/(2m) of (6): 0 < eps < b/m",
        "",
        "[teleop]  # (11)-(17)",
        f"eta = {_num(p.eta)}  # 1/s, v_max / q_max",
        f"bp = {_num(p.bp)}  # 1/s, filter (12): k' = bp^2, double pole at -bp",
        f"epsbar = {_num(p.epsbar)}  # 1/s, geometric mean of the derived "
        f"({p.epsbar_interval[0]:.6g}, {p.epsbar_interval[1]:.6g})",
        f"q_max = {_num(r.q_max)}  # m",
        f"M_bar = {_num(p.M_bar)}  # m^2/s, "
        + (
            f"level at depth {r.level_depth:g} into each shell"
            if r.obstacles
            else f"level at depth {r.level_depth:g} of a unit shell (no obstacle)"
        ),
        "",
        "[master]  # (19), device and haptic loop",
        f"B = {_vec(r.B)}  # N s/m",
        f"K1 = {_vec(r.K1)}  # N/m",
        f"K = {_vec(r.K)}  # N/m",
        f"D_device = {_vec(r.D_device)}  # N s/m",
        f"rate_hz = {_num(r.rate_hz)}  # Hz",
        "",
        "[pspm]",
        f"E0 = {_num(r.E0)}  # J",
        f"E_max = {_num(r.E_max)}  # J",
    ]
    if r.rate_hz < LinkConfig().command_rate_hz:  # one COMMAND per haptic tick at most
        lines += [
            "",
            "[link]",
            f"command_rate_hz = {_num(r.rate_hz)}  # Hz, the haptic rate (default "
            f"{LinkConfig().command_rate_hz:g} Hz is above it)",
        ]
    for (position, r_in, r_out), d_M in zip(r.obstacles, p.levels, strict=True):
        lines += [
            "",
            "[[obstacle]]",
            f"position = {_vec(position)}  # m",
            f"r_in = {_num(r_in)}  # m",
            f"r_out = {_num(r_out)}  # m",
            f"gain = {_num(p.gain)}  # m^2/s, {r.safety:g} x the bound of (17); "
            f"phi_o = M_bar at d = {d_M:.6g} m",
        ]
    return "\n".join(lines) + "\n"


def _design_options(r: TuneRequest) -> str:
    """The options the design is computed from, for a refusal's message."""
    return (
        f"--mass = {r.m:g}, --omega-n = {r.omega_n:g}, --zeta = {r.zeta:g}, --tau-ve = "
        f"{r.tau_ve:g}, --coupling = {r.coupling:g}, b' (--filter-tau, --filter-bandwidth) = "
        f"{r.bp:g}, --q-max = {r.q_max:g}, --v-max = {r.v_max:g}, --level-depth = "
        f"{r.level_depth:g}, --prop1-safety = {r.safety:g}"
    )


def propose(request: TuneRequest, source: str = "<quadstep tune>") -> Proposal:
    """Propose, analyse and check a configuration.

    Parameters
    ----------
    request : TuneRequest
        Inputs.
    source : str
        Name of the configuration in the check-gains report.

    Returns
    -------
    Proposal
        Gains, TOML, analysis and the check-gains report.

    Raises
    ------
    TuneError
        For an input out of range (named).
    """
    request.validate()
    try:
        # numpy's overflow is raised (FloatingPointError, an ArithmeticError) rather than
        # warned on the way to the refusal below
        with np.errstate(over="raise"):
            tracking = propose_tracking(
                request.m, request.omega_n, request.zeta, request.tau_ve, request.coupling
            )
            teleop = propose_teleop(
                request.bp,
                request.q_max,
                request.v_max,
                request.obstacles,
                request.level_depth,
                request.safety,
            )
    except (ArithmeticError, np.linalg.LinAlgError, RuntimeError) as exc:
        # every input is finite and in range (validate), but so extreme that the design's
        # arithmetic over- or underflows, or its own consistency checks fail (e.g. --mass
        # 1e-300, --zeta 1e-300, --coupling 1e-16): a named refusal, not a crash
        raise TuneError(
            f"the request is numerically out of reach ({type(exc).__name__}: {exc}): "
            f"{_design_options(request)}; use values of a physical quadrotor"
        ) from None
    text = to_toml(request, tracking, teleop)
    try:
        config = parse(tomllib.loads(text), source=source)
    except ConfigError as exc:  # options each in range whose design is no configuration
        raise TuneError(
            f"the options give no valid configuration ({exc}): {_design_options(request)}"
        ) from None
    error_system = analyse_error_system(request.m, tracking)
    filter_analysis = analyse_filter(teleop.bp, 1.0 / request.vp_rate_hz)
    report = run_checks(config)
    problems = []
    if not error_system.placed:
        problems.append(
            f"eigenvalue placement: max |lambda - requested| = {error_system.max_error:.3g} "
            f"exceeds {error_system.tolerance:.3g}"
        )
    if not filter_analysis.c2d_difference < C2D_TOLERANCE:
        problems.append(
            f"filter (12) exact step differs from control.c2d by "
            f"{filter_analysis.c2d_difference:.3g} >= {C2D_TOLERANCE:g}"
        )
    return Proposal(
        request=request,
        tracking=tracking,
        teleop=teleop,
        toml=text,
        config=config,
        error_system=error_system,
        filter=filter_analysis,
        report=report,
        problems=problems,
    )


def _complex(z: complex) -> str:
    return f"{z.real:.6g}{z.imag:+.6g}j"


def format_analysis(proposal: Proposal) -> str:
    """The analysis numbers as text.

    Parameters
    ----------
    proposal : Proposal
        Output of :func:`propose`.

    Returns
    -------
    str
        Text ending in a newline.
    """
    r, t, p = proposal.request, proposal.tracking, proposal.teleop
    es, fa = proposal.error_system, proposal.filter
    order = np.argsort(np.abs(es.poles), kind="stable")
    by_wn = np.argsort(es.wn, kind="stable")
    lines = [
        "Linear analysis (python-control)",
        "",
        "Error system (4)+(7), per axis, state (e, e_dot, v_e), input a force on (4), output e:",
        f"  requested eigenvalues: {', '.join(_complex(z) for z in t.requested)}",
        f"  control.poles:         {', '.join(_complex(z) for z in es.poles[order])}",
        "  control.damp:          "
        + ", ".join(f"wn {es.wn[i]:.6g} rad/s zeta {es.damping[i]:.6g}" for i in by_wn),
        f"  max |placed - requested| = {es.max_error:.3g} (numpy.linalg.eigvals and "
        f"control.poles; tolerance {es.tolerance:.3g})",
        f"  family 0 < b < b_max = {t.b_max:.6g} N s/m, b = (1 - rho) b_max = {t.b:.6g}; "
        f"(4) alone at these gains: sqrt(k/m) = {math.sqrt(t.k / r.m):.6g} rad/s, "
        f"b/(2 sqrt(k m)) = {t.b / (2.0 * math.sqrt(t.k * r.m)):.6g}",
        f"  (4) taken alone would need b = 2 zeta omega_n m = {t.b_decoupled:.6g}, "
        f"k = omega_n^2 m = {t.k_decoupled:.6g} and gamma = 0 (not admissible: gamma > 0 moves "
        "the pair)",
        f"  static error per unit force: {es.dc_gain:.6g} m/N;"
        f" Theorem 1 rate c = {es.rate:.6g} 1/s",
        f"  eps = {t.eps:.6g}: midpoint of the derived (6) interval "
        f"({t.eps_interval[0]:.6g}, {t.eps_interval[1]:.6g})",
        "",
        "Filter (12), critically damped, k' = b'^2:",
        f"  b' = {p.bp:.6g} 1/s (requested {p.bp_requested:.6g}), k' = {p.kp:.6g}, "
        f"control.poles: {', '.join(_complex(z) for z in fa.poles)}",
        f"  step: rise time {fa.step['RiseTime']:.6g} s, settling time (2%) "
        f"{fa.step['SettlingTime']:.6g} s, overshoot {fa.step['Overshoot']:.3g} %",
        f"  -3 dB bandwidth: control.bandwidth {fa.bandwidth:.6g} rad/s, "
        f"closed form b' sqrt(10^(3/20) - 1) = {fa.bandwidth_closed_form:.6g} rad/s",
        f"  exact step vs control.c2d (zoh) at dt = {fa.dt:.6g} s: max difference "
        f"{fa.c2d_difference:.3g} (required < {C2D_TOLERANCE:g}; A_d, B_d scaled by "
        "max(1, max |entry|))",
        "",
        "Virtual point (11), V_p and Prop. 1 (17):",
        f"  eta = v_max/q_max = {p.eta:.6g} 1/s; derived eps_bar interval "
        f"({p.epsbar_interval[0]:.6g}, {p.epsbar_interval[1]:.6g}), eps_bar = {p.epsbar:.6g} "
        "(geometric mean)",
        f"  (17) bound k' q_max sqrt(1 + eps_bar^2)/sigma_min[Q_bar] = {p.bound:.6g} m/s; "
        f"G = {p.gain:.6g} m^2/s, M_bar = {p.M_bar:.6g} m^2/s",
    ]
    lines += [f"  note: {note}" for note in p.notes]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# Command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``quadstep tune`` options to ``parser``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The ``tune`` subparser.
    """
    d = TuneRequest()
    parser.description = (
        "Propose gains from physical time constants (eigenvalues of (4)+(7), filter (12) "
        "time constant or bandwidth, device workspace and VP speed), analyse them with "
        "python-control and run every check-gains condition.  Exit 0 all hold, 1 one fails, "
        "2 invalid option."
    )
    uav = parser.add_argument_group("UAV (1)")
    uav.add_argument("--mass", type=float, default=d.m, help="m [kg] (default %(default)s)")
    uav.add_argument("--gravity", type=float, default=d.g, help="g [m/s^2] (default %(default)s)")
    trk = parser.add_argument_group("tracking law (4)-(7)")
    trk.add_argument(
        "--omega-n",
        type=float,
        default=d.omega_n,
        help="natural frequency of the position-error pair [rad/s] (default %(default)s)",
    )
    trk.add_argument(
        "--zeta", type=float, default=d.zeta, help="its damping ratio (default %(default)s)"
    )
    ve = trk.add_mutually_exclusive_group()
    ve.add_argument(
        "--tau-ve",
        type=float,
        default=None,
        help=f"time constant of the v_e eigenvalue -1/tau_ve [s] (default {d.tau_ve})",
    )
    ve.add_argument("--ve-rate", type=float, default=None, help="or its rate 1/tau_ve [1/s]")
    trk.add_argument(
        "--coupling",
        type=float,
        default=d.coupling,
        help="rho in (0, 1): b = (1 - rho) b_max; share of the damping of (4) taken over "
        "by the coupling gamma (default %(default)s)",
    )
    tel = parser.add_argument_group("teleoperation (11)-(17)")
    flt = tel.add_mutually_exclusive_group()
    flt.add_argument(
        "--filter-tau",
        type=float,
        default=None,
        help=f"time constant 1/b' of the filter (12) [s] (default {1.0 / d.bp:g})",
    )
    flt.add_argument(
        "--filter-bandwidth", type=float, default=None, help="or its -3 dB bandwidth [rad/s]"
    )
    tel.add_argument(
        "--q-max", type=float, default=d.q_max, help="device workspace [m] (default %(default)s)"
    )
    tel.add_argument(
        "--v-max",
        type=float,
        default=d.v_max,
        help="VP speed at full deflection [m/s] (default %(default)s)",
    )
    obs = tel.add_mutually_exclusive_group()
    obs.add_argument(
        "--obstacle",
        type=float,
        nargs=5,
        action="append",
        metavar=("X", "Y", "Z", "R_IN", "R_OUT"),
        help="obstacle centre [m], radius and influence radius [m]; repeatable "
        "(default: one at 3 0 -1, 0.5, 1.5)",
    )
    obs.add_argument(
        "--no-obstacles", action="store_true", help="no obstacle ((17) holds vacuously)"
    )
    tel.add_argument(
        "--level-depth",
        type=float,
        default=d.level_depth,
        help="depth sigma_M in (0, 1) of the level phi_o = M_bar in each shell "
        "(default %(default)s)",
    )
    tel.add_argument(
        "--prop1-safety",
        type=float,
        default=d.safety,
        help="min ||grad phi_o|| / bound of (17) (default %(default)s)",
    )
    mst = parser.add_argument_group("master (19) and PSPM (1 or 3 values per vector)")
    for flag, value, unit in (
        ("--master-B", d.B, "N s/m"),
        ("--master-K1", d.K1, "N/m"),
        ("--master-K", d.K, "N/m"),
        ("--device-damping", d.D_device, "N s/m"),
    ):
        mst.add_argument(
            flag, type=float, nargs="+", default=None, help=f"[{unit}] (default {value[0]:g})"
        )
    mst.add_argument(
        "--haptic-rate",
        type=float,
        default=d.rate_hz,
        help="haptic loop [Hz] (default %(default)s)",
    )
    mst.add_argument(
        "--E0", type=float, default=d.E0, help="initial reservoir [J] (default %(default)s)"
    )
    mst.add_argument(
        "--E-max", type=float, default=d.E_max, help="reservoir ceiling [J] (default %(default)s)"
    )
    parser.add_argument(
        "--vp-rate",
        type=float,
        default=d.vp_rate_hz,
        help="VP/filter loop rate [Hz] for the c2d cross-check (default %(default)s)",
    )
    parser.add_argument("--out", default=None, help="write the proposed TOML to this file")


def _vector_option(
    flag: str, values: Sequence[float] | None, default: tuple[float, ...]
) -> tuple[float, float, float]:
    if values is None:
        return (default[0], default[1], default[2])
    if len(values) == 1:
        return (values[0], values[0], values[0])
    if len(values) == 3:
        return (values[0], values[1], values[2])
    raise TuneError(f"{flag} takes 1 or 3 values, got {len(values)}")


def request_from_args(args: argparse.Namespace) -> TuneRequest:
    """Build a :class:`TuneRequest` from parsed options.

    Parameters
    ----------
    args : argparse.Namespace
        Options of :func:`add_arguments`.

    Returns
    -------
    TuneRequest
        The validated request.

    Raises
    ------
    TuneError
        For an option out of range (named).
    """
    d = TuneRequest()
    if args.ve_rate is not None:
        _require(
            math.isfinite(args.ve_rate) and args.ve_rate > 0.0,
            f"--ve-rate = {args.ve_rate:g} must be finite and > 0",
        )
        tau_ve = 1.0 / args.ve_rate
    else:
        tau_ve = d.tau_ve if args.tau_ve is None else args.tau_ve
    if args.filter_bandwidth is not None:
        w = args.filter_bandwidth
        _require(math.isfinite(w) and w > 0.0, f"--filter-bandwidth = {w:g} must be finite and > 0")
        bp = w / _BANDWIDTH_FACTOR
    elif args.filter_tau is not None:
        _require(
            math.isfinite(args.filter_tau) and args.filter_tau > 0.0,
            f"--filter-tau = {args.filter_tau:g} must be finite and > 0",
        )
        bp = 1.0 / args.filter_tau
    else:
        bp = d.bp
    if args.no_obstacles:
        obstacles: tuple[tuple[tuple[float, float, float], float, float], ...] = ()
    elif args.obstacle is None:
        obstacles = d.obstacles
    else:
        obstacles = tuple(((o[0], o[1], o[2]), o[3], o[4]) for o in args.obstacle)
    request = TuneRequest(
        m=args.mass,
        g=args.gravity,
        omega_n=args.omega_n,
        zeta=args.zeta,
        tau_ve=tau_ve,
        coupling=args.coupling,
        bp=bp,
        q_max=args.q_max,
        v_max=args.v_max,
        obstacles=obstacles,
        level_depth=args.level_depth,
        safety=args.prop1_safety,
        B=_vector_option("--master-B", args.master_B, d.B),
        K1=_vector_option("--master-K1", args.master_K1, d.K1),
        K=_vector_option("--master-K", args.master_K, d.K),
        D_device=_vector_option("--device-damping", args.device_damping, d.D_device),
        rate_hz=args.haptic_rate,
        E0=args.E0,
        E_max=args.E_max,
        vp_rate_hz=args.vp_rate,
    )
    request.validate()
    return request


def run(args: argparse.Namespace) -> int:
    """Run ``quadstep tune``.

    Parameters
    ----------
    args : argparse.Namespace
        Options of :func:`add_arguments`.

    Returns
    -------
    int
        0 every derived condition and cross-check holds, 1 one fails (named), 2 an invalid
        option (named, with its bound) or an unwritable ``--out``.
    """
    if args.out is not None:  # before the work: the report must not end in a write error
        problem = output_problem(args.out, is_file=True)
        if problem:
            print(f"quadstep tune: --out {args.out}: {problem}", file=sys.stderr)
            return 2
    try:
        request = request_from_args(args)
        proposal = propose(request, source=args.out or "<quadstep tune>")
    except TuneError as exc:
        print(f"quadstep tune: {exc}", file=sys.stderr)
        return 2
    out = sys.stdout
    out.write("# ---- proposed configuration " + "-" * 62 + "\n")
    out.write(proposal.toml)
    out.write("# ---- end of configuration " + "-" * 64 + "\n\n")
    out.write(format_analysis(proposal))
    out.write("\n")
    out.write(format_report(proposal.report, proposal.config))
    for problem in proposal.problems:
        out.write(f"CROSS-CHECK FAILS: {problem}\n")
    if args.out:
        try:
            Path(args.out).write_text(proposal.toml, encoding="utf-8")
        except OSError as exc:
            print(f"quadstep tune: cannot write --out {args.out}: {exc.strerror}", file=sys.stderr)
            return 2
        out.write(f"wrote {args.out}\n")
    return 0 if proposal.ok else 1
