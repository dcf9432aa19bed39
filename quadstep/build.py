"""``quadstep build``: the main job, end to end.

1. derive every function of the catalogue from :mod:`quadstep.symbolic` (SymPy -> CasADi);
2. check the configuration's gains (every derived condition, :mod:`quadstep.check`);
3. generate C99 into ``generated/`` (double and float);
4. compile the cffi bindings over it;
5. evaluate the compiled controller (double and float) on random admissible inputs against
   the independent numpy implementation :mod:`quadstep.paper_numpy`;
6. print a short report of what was verified.  Exit 0 when everything holds.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import paper_numpy
from .check import run_checks
from .config import ConfigError, load

__all__ = ["run_build", "controller_agreement"]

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
        print(f"quadstep build: {exc}")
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
    lines += ["", "RESULT: " + ("verified" if ok else "FAILED")]
    print("\n".join(lines))
    return 0 if ok else 1
