"""``quadstep build``: the main job, end to end.

1. derive every function of the catalogue from :mod:`quadstep.symbolic` (SymPy -> CasADi);
2. check the configuration's gains (every derived condition, :mod:`quadstep.check`);
3. generate C99 into ``generated/`` (double and float);
4. compile the cffi bindings over it;
5. evaluate every compiled function that has a twin in the independent numpy
   implementation :mod:`quadstep.paper_numpy` (controller, filter, VP, haptic feedback,
   master coupling, PSPM, D_min) on :mod:`quadstep.verify`'s random admissible inputs with
   their hard cases: the double against numpy to 1e-12, the float variant against the
   double within the bound stated for it in advance (``verify.FLOAT_BOUNDS``);
6. print a short report of what was verified.  Exit 0 when everything holds.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from . import verify
from .argtypes import is_integer
from .check import run_checks
from .config import ConfigError, load

__all__ = ["run_build", "controller_agreement", "function_agreement"]

#: Double: per-element error relative to max(1, |reference|); the float variant against
#: the double within its bound stated in advance (:data:`quadstep.verify.FLOAT_BOUNDS`).
DOUBLE_TOLERANCE = 1e-12


def controller_agreement(library: object, n: int = 2000, seed: int = 0) -> dict[str, float]:
    """:func:`function_agreement` of ``qs_controller`` (its bound: ``FLOAT_BOUNDS``).

    Parameters
    ----------
    library : quadstep.codegen.bindings.Library
        Loaded bindings.
    n : int
        Number of random admissible inputs (:func:`quadstep.verify.controller`: random
        rotations, gains inside (6), ``lambda > 0``, a fifth of them small).
    seed : int
        Random seed.

    Returns
    -------
    dict
        ``double`` (vs :func:`quadstep.paper_numpy.controller`) and ``float`` (vs the
        double): the largest error relative to ``max(1, |reference|)``.
    """
    return function_agreement(library, "qs_controller", n, seed)


#: The generated functions :func:`function_agreement` checks (qs_gain_margins, which has no
#: numpy twin, is checked against SymPy and eigenvalues by tests/equivalence_test.py, and the
#: VP's pieces against qs_vp there).
CHECKED_FUNCTIONS = (
    "qs_controller", "qs_filter_step", "qs_vp", "qs_haptic", "qs_master", "qs_pspm", "qs_dmin"
)  # fmt: skip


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

    Raises
    ------
    ValueError
        If ``name`` is not in :data:`CHECKED_FUNCTIONS` (without a numpy twin the result
        would be NaN), or ``n < 1``.
    """
    if name not in CHECKED_FUNCTIONS:
        raise ValueError(
            f"{name!r} has no numpy twin to be checked against; one of {CHECKED_FUNCTIONS}"
        )
    if not is_integer(n) or n < 1:
        raise ValueError(f"n = {n!r} must be an integer >= 1 (random inputs)")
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

    for name in CHECKED_FUNCTIONS:
        got = function_agreement(library, name, n=2000 if name == "qs_controller" else 1000)
        bound = verify.FLOAT_BOUNDS[name]
        d_ok, f_ok = got["double"] <= DOUBLE_TOLERANCE, got["float"] <= bound
        ok = ok and d_ok and f_ok
        lines.append(
            f"[verified]  {name} vs independent numpy (quadstep.paper_numpy), "
            f"{2000 if name == 'qs_controller' else 1000} random admissible inputs: double "
            f"{got['double']:.2e} (<= {DOUBLE_TOLERANCE:g}: {'ok' if d_ok else 'FAIL'}), float "
            f"vs double {got['float']:.2e} (<= {bound:g}: {'ok' if f_ok else 'FAIL'})"
        )
    lines += ["", "RESULT: " + ("verified" if ok else "FAILED")]
    print("\n".join(lines))
    return 0 if ok else 1
