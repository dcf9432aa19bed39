"""``quadstep check-gains``: every derived condition for a configuration, with margins.

The derived conditions come from :mod:`quadstep.symbolic.conditions` (the same margins that
``qs_gain_margins`` compiles); the printed (6), (16) and printed V_p condition are shown beside
them for comparison only: a printed form that fails while its derived condition holds is a
warning, not a failure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from .codegen.firmware_bindings import header_constants
from .config import Config
from .symbolic import conditions, tracking_lyapunov
from .symbolic import filter as filter_

__all__ = [
    "CheckRow",
    "CheckReport",
    "gain_failures",
    "gain_failure_detail",
    "run_checks",
    "format_report",
]


@dataclass(frozen=True)
class CheckRow:
    """One printed line of the report."""

    group: str
    name: str
    formula: str
    value: str
    holds: bool
    margin: float
    message: str = ""
    key: str = ""  # a derived gain margin's key (conditions.Margin.key), else ""


@dataclass
class CheckReport:
    """All rows, plus the guaranteed rate and warnings."""

    derived: list[CheckRow] = field(default_factory=list)
    printed: list[CheckRow] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    rate: float = 0.0
    rate_formula: str = ""

    @property
    def failures(self) -> list[CheckRow]:
        """Derived conditions that fail."""
        return [r for r in self.derived if not r.holds]


_EQUATION = {"P_": "P > 0", "Q_": "(6)", "VP": "V_p > 0", "QB": "(16)"}
_SUBJECT = {"P_": "eps", "Q_": "eps", "VP": "epsbar", "QB": "epsbar"}


def _margin_message(margin: conditions.Margin, values: dict[str, float], value: float) -> str:
    """Name the condition and the numbers, solving the margin for its subject symbolically."""
    s = conditions.margin_symbols()
    if margin.key.endswith("_POSITIVE"):
        name = margin.key[: -len("_POSITIVE")].lower()
        return f"{name} = {values[name]:g} is not positive"
    prefix = margin.key[:2]
    tag = _EQUATION.get(prefix, margin.key)
    subject = s[_SUBJECT[prefix]]
    numeric = {s[n]: v for n, v in values.items() if n in s and s[n] != subject}
    roots = sp.solve(sp.Eq(margin.expr, 0), subject)
    current = values[str(subject)]
    best, best_distance = None, math.inf
    for root in roots:
        root_value = complex(root.subs(numeric))
        if abs(root_value.imag) > 1e-12 or root_value.real <= 0:
            continue
        slope = float(sp.diff(margin.expr, subject).subs(numeric).subs(subject, root_value.real))
        relation = "below" if slope < 0 else "above"
        # name a bound the value breaks (of two roots, the nearer such one), never one it keeps
        broken = current >= root_value.real if slope < 0 else current <= root_value.real
        distance = abs(current - root_value.real)
        if broken and distance < best_distance:
            best_distance = distance
            best = (
                f"{subject} = {current:g} is not {relation} {sp.sstr(root)} = {root_value.real:g}"
            )
    if best is None:
        best = f"{sp.sstr(margin.expr)} = {value:g} is not positive"
    return f"{tag} fails: {best}"


#: The row of Prop. 1's hypothesis (17), evaluated or not.
_PROP1_FORMULA = "min ||grad Phi|| >= k' q_max sqrt(1 + epsbar^2) / sigma_min[Q_bar]"


def _prop1_message(prop1: conditions.Prop1Result) -> str:
    if prop1.bound == float("inf"):
        return "(17) cannot hold: Q_bar is not positive definite (see the (16) rows)"
    return (
        f"(17) fails: min ||grad Phi|| = {prop1.min_gradient:g} m/s "
        f"is below the bound {prop1.bound:g} m/s"
    )


def _float32_margin(expr: sp.Expr, values: dict[str, float]) -> float:
    """``expr`` evaluated in float32 arithmetic from float32 parameters: what the float
    flight build's ``qs_gain_margins_f32`` sees, up to its order of operations."""
    s = conditions.margin_symbols()
    names = sorted(n for n in values if n in s and s[n] in expr.free_symbols)
    fn = sp.lambdify([s[n] for n in names], expr, "numpy")
    with np.errstate(all="ignore"):
        return float(fn(*(np.float32(values[n]) for n in names)))


def _margin_rows(config: Config) -> list[CheckRow]:
    """The rows of the derived gain margins (what ``qs_gain_margins`` evaluates).  A margin
    that holds in double but not in float32 holds with a message: the float firmware, which
    evaluates it in float, may refuse the gains (e.g. ``eps = 3.9999999`` against ``b/m = 4``
    rounds to 4)."""
    values = config.parameter_values()
    margins, _ = conditions.derive_margins()
    rows = []
    for margin in margins:
        value = conditions.evaluate(margin.expr, values)
        holds = value > 0.0
        single = _float32_margin(margin.expr, values) if holds else value
        float_note = (
            ""
            if not holds or single > 0.0
            else f"holds in double ({value:.3g}) but not in float32 ({single:.3g}): the float "
            "flight build's init (qs_gain_margins_f32) may refuse these gains"
        )
        rows.append(
            CheckRow(
                group=margin.source,
                name=margin.label,
                formula=f"{sp.sstr(margin.expr)} > 0",
                value=f"{value:.6g}",
                holds=holds,
                margin=value,
                message=float_note if holds else _margin_message(margin, values, value),
                key=margin.key,
            )
        )
    return rows


def gain_failures(config: Config) -> list[str]:
    """Why the firmware's init refuses ``config``'s gains, as check-gains words it.

    The messages of the derived gain conditions that fail -- the margins of (6), (16), the
    Sylvester minors and the positivity hypotheses that ``qs_gain_margins`` evaluates and
    ``qs_onboard_init`` checks -- each naming the parameter and the bound it breaks (e.g.
    ``(6) fails: eps = 9 is not below b/m = 8``).

    Parameters
    ----------
    config : Config
        A validated configuration.

    Returns
    -------
    list of str
        One message per failing condition (empty when every one holds).
    """
    return [row.message or f"{row.name} fails" for row in _margin_rows(config) if not row.holds]


def gain_failure_detail(config: Config, separator: str) -> str:
    """:func:`gain_failures`, each message after ``separator``: the words for a refusal by the
    firmware's init, which names only the condition's index.  A courtesy: ``""`` when the
    conditions cannot be evaluated (the refusal stands without it, and must not become a
    traceback).

    Parameters
    ----------
    config : Config
        A validated configuration.
    separator : str
        Put before each message (e.g. ``"; "`` or ``"\\n  "``).

    Returns
    -------
    str
        The joined messages, or ``""``.
    """
    try:
        return "".join(f"{separator}{m}" for m in gain_failures(config))
    except Exception:  # noqa: BLE001 - see above: a courtesy never raises
        return ""


def run_checks(config: Config) -> CheckReport:
    """Evaluate every condition for ``config``.

    Parameters
    ----------
    config : Config
        A validated configuration.

    Returns
    -------
    CheckReport
        Derived rows (failures are errors), printed rows (comparison), warnings, and the
        guaranteed rate of Theorem 1.
    """
    values = config.parameter_values()
    report = CheckReport()
    report.derived.extend(_margin_rows(config))
    report.warnings.extend(
        f"{r.name}: {r.message}" for r in report.derived if r.message and r.holds
    )

    f = filter_.derive_filter()
    kp = float(f.critical_kp.subs(f.bp, config.bp))
    discriminant = sp.discriminant(f.characteristic, f.s)
    report.derived.append(
        CheckRow(
            group="filter (12)",
            name="critical damping of (12)",
            formula=f"discriminant {sp.sstr(discriminant)} = 0 <=> k' = {sp.sstr(f.critical_kp)}",
            value=f"k' = {kp:g}, double pole at -{config.bp:g}",
            holds=True,
            margin=0.0,
        )
    )

    # Prop. 1, the printed forms and Theorem 1's rate assume the positivity hypotheses (they
    # divide by, or take roots of, the gains): with one failing (a derived row above, an
    # error) they are not evaluated.
    not_positive = [n for n in conditions.margin_symbols() if not values[n] > 0.0]
    prop1: conditions.Prop1Result | None = None
    header = header_constants()
    slots = int(header["QS_MAX_OBSTACLES"])
    if len(config.obstacles) > slots:
        report.warnings.append(
            f"{len(config.obstacles)} obstacles configured, more than the firmware runtime's "
            f"QS_MAX_OBSTACLES = {slots} slots: `quadstep sim` and `quadstep teleop onboard` "
            "refuse this configuration (the conditions below hold for any number)"
        )
    q_low = float(header["QS_COMMAND_NORM_MIN_MM"]) / 1000.0
    q_high = float(header["QS_COMMAND_MAX"])
    if not q_low <= config.q_max <= q_high:
        report.warnings.append(
            f"[teleop] q_max = {config.q_max:g} m is outside the firmware runtime's range "
            f"[{q_low:g}, QS_COMMAND_MAX = {q_high:g}] m of command_norm_max, the bound it "
            "enforces on ||q(k)||: `quadstep sim` and `quadstep teleop onboard` refuse this "
            "configuration"
        )
    if not_positive:
        report.warnings.append(
            "Prop. 1 (17), the printed conditions and Theorem 1's rate assume positive "
            "parameters and were not evaluated: "
            + ", ".join(f"{n} = {values[n]:g}" for n in not_positive)
            + " is not positive"
        )
    else:
        obstacles = [(o.position, o.r_in, o.r_out, o.gain) for o in config.obstacles]
        try:
            prop1 = conditions.prop1_evaluation(
                obstacles, config.eta, config.bp, config.epsbar, config.q_max, config.M_bar
            )
        except (ArithmeticError, np.linalg.LinAlgError) as exc:
            # values so extreme that the evaluation over- or underflows (e.g. bp = 1e155:
            # k' = bp^2 is inf): what cannot be evaluated is not shown to hold
            prop1 = None
            report.derived.append(
                CheckRow(
                    group="Prop. 1 (17)",
                    name="min ||grad Phi|| on Phi >= M_bar",
                    formula=_PROP1_FORMULA,
                    value="not evaluable",
                    holds=False,
                    margin=float("nan"),
                    message=(
                        f"(17) could not be evaluated ({type(exc).__name__}: {exc}): the "
                        f"values (eta = {config.eta:g}, bp = {config.bp:g}, epsbar = "
                        f"{config.epsbar:g}, q_max = {config.q_max:g}, M_bar = "
                        f"{config.M_bar:g}, the obstacles) are beyond double precision's reach"
                    ),
                )
            )
    if prop1 is not None:
        holds = prop1.margin >= 0.0
        report.derived.append(
            CheckRow(
                group="Prop. 1 (17)",
                name=f"min ||grad Phi|| on Phi >= M_bar ({prop1.method})",
                formula=_PROP1_FORMULA,
                value=f"{prop1.min_gradient:.6g} vs {prop1.bound:.6g} m/s",
                holds=holds,
                margin=prop1.margin,
                message="" if holds else _prop1_message(prop1),
            )
        )
        if prop1.method == "sampled":
            report.warnings.append(
                "Prop. 1: influence regions overlap; (17) was evaluated by sampling, not proved"
            )
        if holds:
            report.warnings.append(
                f"Prop. 1 (errata E18): with (17), phi_o(t) <= max(V_p(0), M_bar + F_r) = "
                f"max(V_p(0), {prop1.level_bound:.6g}) m^2/s for all t (F_r: the filter energy "
                f"V_p may still hold where it grows), not phi_o <= M_bar = {config.M_bar:g} as "
                f"printed"
            )

    passivity = conditions.sampled_coupling_passivity(
        config.B, config.K1, config.K, config.D_device, config.rate_hz
    )
    for i, axis in enumerate("xyz"):
        ok = passivity.margin[i] > 0.0
        report.derived.append(
            CheckRow(
                group="master sampling (Colgate-Schenkel)",
                name=f"axis {axis}",
                formula="D_device > (K1 + K) T / 2 + |B|",
                value=f"{config.D_device[i]:g} vs {passivity.required[i]:g} N s/m",
                holds=ok,
                margin=passivity.margin[i],
                message=""
                if ok
                else f"sampled passivity fails on axis {axis}: {passivity.shortfall(i)}",
            )
        )

    rate = config.link.control_rate_hz
    sampled = None
    group = "control sampling ((4)+(7) held for a step, linearised)"
    if not not_positive:  # the sampled error system needs positive parameters
        try:
            sampled = tracking_lyapunov.sampled_tracking(
                config.m, config.b, config.k, config.gamma, config.alpha, config.eps, rate
            )
        except (ArithmeticError, ValueError) as exc:  # overflow; expm of an absurd dt
            report.derived.append(  # not shown to hold: a failure, as Prop. 1's
                CheckRow(
                    group=group,
                    name=f"at {rate:g} Hz",
                    formula="spectral radius of the one-step map < 1",
                    value="not evaluable",
                    holds=False,
                    margin=float("nan"),
                    message=f"the error system sampled at {rate:g} Hz could not be evaluated "
                    f"({exc}): its stability is not shown",
                )
            )
    if sampled is not None:
        for axis, radius in sampled.axes:
            ok = radius < 1.0
            report.derived.append(
                CheckRow(
                    group=group,
                    name=f"{axis} axis at {rate:g} Hz",
                    formula="spectral radius of the one-step map < 1",
                    value=f"{radius:.6g} (per step; decay {-math.log(radius) * rate:.4g} 1/s)"
                    if 0.0 < radius < 1.0
                    else f"{radius:.6g}",
                    holds=ok,
                    margin=1.0 - radius,
                    message=""
                    if ok
                    else tracking_lyapunov.sampled_tracking_failure(
                        axis,
                        radius,
                        rate,
                        config.alpha,
                        config.k,
                        config.m,
                        "[link] control_rate_hz = ",
                    ),  # fmt: skip
                )
            )

    trk = tracking_lyapunov.cached()
    report.rate_formula = (
        f"c = 2 lambda_min(P2^-1 Q2), V2 = z'P2 z/2, V2_dot = -z'Q2 z, "
        f"P2 = {sp.sstr(trk.P2.tolist())}, Q2 = {sp.sstr(trk.Q2.tolist())}"
    )
    if not_positive:
        report.rate = float("nan")
        return report
    # The derived margins that fail (their rows above), by equation: the printed forms of (6)
    # and (16) are compared with Q > 0 (and P > 0) and with V_p > 0, Q_bar > 0, and Theorem
    # 1's rate needs P2 > 0 and Q2 > 0, i.e. the derived P > 0 and (6).
    failing = {row.key[:2] for row in report.derived if row.key and not row.holds}
    counterparts = {"P6": {"P_", "Q_"}, "P1": {"VP", "QB"}, "PV": {"VP", "QB"}}
    for printed in conditions.PRINTED:
        value = conditions.evaluate(printed.expr, values)
        ok = value > 0.0
        report.printed.append(
            CheckRow(
                group="printed",
                name=printed.label,
                formula=f"{sp.sstr(printed.expr)} > 0",
                value=f"{value:.6g}",
                holds=ok,
                margin=value,
            )
        )
        if not ok and not counterparts.get(printed.key[:2], set()) & failing:
            report.warnings.append(
                f"printed {printed.label} fails (margin {value:.4g}) while the derived "
                "conditions hold, and decide admissibility; see docs/errata.md"
            )

    if failing & {"P_", "Q_"}:  # a failing derived row says why; c < 0 would mean nothing
        report.rate = float("nan")
        report.warnings.append(
            "Theorem 1's rate is not evaluated: it needs P > 0 and (6) (Q > 0), and a derived "
            "row of theirs fails"
        )
        return report
    try:
        report.rate = tracking_lyapunov.guaranteed_rate(
            config.m, config.b, config.k, config.gamma, config.alpha, config.eps
        )
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        report.rate = float("nan")
        report.warnings.append(str(exc))
    else:
        if not (math.isfinite(report.rate) and report.rate > 0.0):
            report.warnings.append(
                f"Theorem 1's rate c = {report.rate:g} 1/s is not a positive number: the gains "
                f"(m = {config.m:g}, b = {config.b:g}, k = {config.k:g}, gamma = "
                f"{config.gamma:g}, alpha = {config.alpha:g}, eps = {config.eps:g}) are "
                f"beyond double precision's reach of P2 and Q2"
            )
    return report


def format_report(report: CheckReport, config: Config) -> str:
    """Human-readable report.

    Parameters
    ----------
    report : CheckReport
        Output of :func:`run_checks`.
    config : Config
        The configuration (for its name).

    Returns
    -------
    str
        Text ending in a newline.
    """
    lines = [f"quadstep check-gains {config.source}", "", "Derived conditions:"]
    for row in report.derived:
        status = "holds" if row.holds else "FAILS"
        lines.append(f"  [{status:5}] {row.group}: {row.name}")
        lines.append(f"          formula: {row.formula}")
        lines.append(f"          value:   {row.value}   margin {row.margin:.6g}")
        if row.message:
            lines.append(f"          {row.message}")
    lines += ["", "Printed conditions (transcribed from the paper, for comparison only):"]
    for row in report.printed:
        status = "holds" if row.holds else "fails"
        lines.append(f"  [{status:5}] {row.name}   ({row.formula}; value {row.value})")
    lines += [
        "",
        "Theorem 1 guaranteed rate: V2(t) <= V2(0) exp(-c t)",
        f"  {report.rate_formula}",
        f"  c = {report.rate:.6g} 1/s"
        if math.isfinite(report.rate)
        else "  c: not evaluated (see the warnings)",
    ]
    if report.warnings:
        lines += ["", "Warnings:"] + [f"  - {w}" for w in report.warnings]
    failures = report.failures
    lines.append("")
    if failures:
        lines.append(f"RESULT: {len(failures)} derived condition(s) fail:")
        lines += [f"  {r.message or r.name}" for r in failures]
    else:
        lines.append("RESULT: every derived condition holds")
    return "\n".join(lines) + "\n"
