"""``quadstep build``: the main job, end to end.

1. derive every function of the catalogue from :mod:`quadstep.symbolic` (SymPy -> CasADi);
2. check the configuration's gains (every derived condition, :mod:`quadstep.check`);
3. generate C99 into ``generated/`` (double and float);
4. compile the cffi bindings over it;
5. evaluate the compiled controller (double and float) on random admissible inputs against
   the independent numpy implementation :mod:`quadstep.paper_numpy`, and every other
   generated function that has one there (filter, VP, haptic feedback, master coupling, PSPM,
   D_min: :mod:`quadstep.verify`'s inputs with their hard cases), the double to 1e-12 and
   the float variant within the bound stated for it;
6. print a short report of what was verified.  Exit 0 when everything holds.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from . import paper_numpy, verify
from .check import run_checks
from .config import ConfigError, load

__all__ = ["run_build", "controller_agreement", "function_agreement"]

#: Double: per-element error relative to max(1, |reference|); float: stated bound.
DOUBLE_TOLERANCE = 1e-12
FLOAT_TOLERANCE = 2e-4


def _random_controller_inputs(rng: np.random.Generator, n: int) -> tuple[list[np.ndarray], list]:
    """Random admissible controller inputs: random rotations, gains inside (6), lambda > 0."""
    gains = np.array([paper_numpy.random_gains(rng) for _ in range(n)])
    R = np.array([paper_numpy.random_rotation(rng) for _ in range(n)])
    lam = rng.uniform(0.2, 3.0, n) * gains[:, 0] * gains[:, 1]
    vecs = [rng.normal(size=(n, 3)) for _ in range(6)]
    x, xdot, xd, xd_dot, xd_ddot, xd_dddot = vecs
    w3 = rng.normal(size=n)
    c_inputs = [
        x,
        xdot,
        R.transpose(0, 2, 1).reshape(n, 9),
        lam,
        xd,
        xd_dot,
        xd_ddot,
        xd_dddot,
        w3,
        gains,
    ]
    records = [
        (
            x[i],
            xdot[i],
            R[i],
            lam[i],
            xd[i],
            xd_dot[i],
            xd_ddot[i],
            xd_dddot[i],
            w3[i],
            tuple(gains[i]),
        )
        for i in range(n)
    ]
    return c_inputs, records


def controller_agreement(library: object, n: int = 2000, seed: int = 0) -> dict[str, float]:
    """Compare compiled ``qs_controller`` (and ``_f32``) with :func:`paper_numpy.controller`.

    Parameters
    ----------
    library : quadstep.codegen.bindings.Library
        Loaded bindings.
    n : int
        Number of random inputs.
    seed : int
        Random seed.

    Returns
    -------
    dict
        ``double`` and ``float``: the largest error relative to ``max(1, |reference|)``.
    """
    rng = np.random.default_rng(seed)
    c_inputs, records = _random_controller_inputs(rng, n)
    reference = np.array(
        [
            np.concatenate([[r[0]], r[1], r[2]])
            for r in (paper_numpy.controller(*rec) for rec in records)
        ]
    )
    result = {}
    for name, key in (("qs_controller", "double"), ("qs_controller_f32", "float")):
        out = library.function(name).batch(*c_inputs)  # type: ignore[attr-defined]
        got = np.concatenate([np.asarray(o, dtype=float).reshape(n, -1) for o in out], axis=1)
        result[key] = float(np.max(np.abs(got - reference) / np.maximum(1.0, np.abs(reference))))
    return result


#: The generated functions :func:`function_agreement` checks (qs_controller has its own check;
#: qs_gain_margins, which has no numpy twin, is checked against SymPy and eigenvalues by
#: tests/equivalence_test.py, and the VP's pieces against qs_vp there).
CHECKED_FUNCTIONS = ("qs_filter_step", "qs_vp", "qs_haptic", "qs_master", "qs_pspm", "qs_dmin")


def function_agreement(library: object, name: str, n: int = 1000, seed: int = 1) -> dict:
    """Compiled ``name`` (double) against :func:`quadstep.verify.numpy_reference`, and its
    ``_f32`` variant against the double.

    Parameters
    ----------
    library : quadstep.codegen.bindings.Library
        Loaded bindings.
    name : str
        One of :data:`CHECKED_FUNCTIONS`.
    n : int
        Number of random inputs (:data:`quadstep.verify.GENERATORS`).
    seed : int
        Random seed.

    Returns
    -------
    dict
        ``double`` (vs numpy) and ``float`` (vs the double): the largest error relative to
        ``max(1, |reference|)`` (normwise in :data:`quadstep.verify.NORMWISE_BLOCKS`).
    """
    inputs = verify.GENERATORS[name](np.random.default_rng(seed), n)
    double = verify.flat_outputs(verify.c_batch(library, name, inputs))
    single = verify.flat_outputs(verify.c_batch(library, name + "_f32", inputs))
    return {
        "double": verify.relative_error(double, verify.numpy_reference(name, inputs), name),
        "float": verify.relative_error(single, double, name),
    }


def run_build(config_path: Path, out: Path) -> int:
    """Run the main job and print its report.

    Parameters
    ----------
    config_path : Path
        Configuration whose gains are checked.
    out : Path
        Where to generate the C code.

    Returns
    -------
    int
        0 when every step verified, 1 when a check failed, 2 for a bad configuration.
    """
    from .codegen import bindings, emit
    from .codegen.catalogue import catalogue

    lines: list[str] = ["quadstep build", ""]
    ok = True
    try:
        config = load(config_path)
    except ConfigError as exc:
        print(f"quadstep build: {exc}", file=sys.stderr)
        return 2

    t0 = time.perf_counter()
    specs = catalogue()
    functions = {s.name: s.build() for s in specs}
    sizes = ", ".join(f"{n} ({f.n_instructions()} SX ops)" for n, f in functions.items())
    lines.append(
        f"[derived]   {len(functions)} functions from quadstep.symbolic in "
        f"{time.perf_counter() - t0:.1f} s: {sizes}"
    )

    report = run_checks(config)
    if report.failures:
        ok = False
        lines.append(
            f"[gains]     {config.source}: {len(report.failures)} derived condition(s) "
            "FAIL: " + "; ".join(r.message or r.name for r in report.failures)
        )
    else:
        lines.append(
            f"[gains]     {config.source}: all {len(report.derived)} derived conditions "
            f"hold; Theorem 1 rate c = {report.rate:.4g} 1/s"
            + (f"; {len(report.warnings)} warning(s)" if report.warnings else "")
        )
    for warning in report.warnings:
        lines.append(f"            warning: {warning}")

    t0 = time.perf_counter()
    written = emit.generate(specs, out)
    lines.append(f"[generated] {len(written)} files in {out} ({time.perf_counter() - t0:.1f} s)")

    t0 = time.perf_counter()
    library = bindings.load(out)
    lines.append(f"[compiled]  cffi extension over {out} ({time.perf_counter() - t0:.1f} s)")

    agreement = controller_agreement(library)
    double_ok = agreement["double"] <= DOUBLE_TOLERANCE
    float_ok = agreement["float"] <= FLOAT_TOLERANCE
    ok = ok and double_ok and float_ok
    lines.append(
        f"[verified]  qs_controller vs independent numpy (quadstep.paper_numpy), 2000 random "
        f"admissible inputs: double max rel err {agreement['double']:.2e} "
        f"(<= {DOUBLE_TOLERANCE:g}: {'ok' if double_ok else 'FAIL'}), float "
        f"{agreement['float']:.2e} (<= {FLOAT_TOLERANCE:g}: {'ok' if float_ok else 'FAIL'})"
    )
    for name in CHECKED_FUNCTIONS:
        got = function_agreement(library, name)
        bound = verify.FLOAT_BOUNDS[name]
        d_ok, f_ok = got["double"] <= DOUBLE_TOLERANCE, got["float"] <= bound
        ok = ok and d_ok and f_ok
        lines.append(
            f"[verified]  {name} vs independent numpy, 1000 random admissible inputs: double "
            f"{got['double']:.2e} (<= {DOUBLE_TOLERANCE:g}: {'ok' if d_ok else 'FAIL'}), float "
            f"vs double {got['float']:.2e} (<= {bound:g}: {'ok' if f_ok else 'FAIL'})"
        )
    lines += ["", "RESULT: " + ("verified" if ok else "FAILED")]
    print("\n".join(lines))
    return 0 if ok else 1
