"""Per-call cost of the cffi bindings versus calling the casadi.Function from Python.

Usage::

    python bench/bench_bindings_overhead.py [NAME] [--generated DIR] [--batch N]

``NAME`` defaults to ``qs_controller``; ``NAME_f32`` benchmarks the float variant.  If
``generated/manifest.json`` (or ``--generated``) lacks the function, a toy function is
generated into a temporary directory instead.  Prints nanoseconds per call for

* the cffi fast path (write ``in_buffer``, ``call_flat()``, read ``out_buffer``),
* the raw cffi call of ``qsw_NAME`` with preallocated cdata buffers,
* ``CompiledFunction.__call__`` (NumPy in, fresh NumPy arrays out),
* ``CompiledFunction.batch`` per element (the C loop; approximately the C time itself),
* the ``casadi.Function`` (from the catalogue, or the toy) called from Python,

and the fast-path overhead estimated as fast path minus batched per element.  Takes
well under 20 s.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import timeit
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np
from quadstep.codegen import bindings


def _toy_spec():
    from quadstep.codegen.spec import Arg, FunctionSpec

    def build() -> ca.Function:
        x = ca.SX.sym("x", 3)
        v = ca.SX.sym("v", 3)
        k = ca.SX.sym("k", 2)
        u = -k[0] * x - k[1] * v + 0.1 * ca.sin(x)
        return ca.Function("toy", [x, v, k], [u, ca.dot(u, u)], ["x", "v", "k"], ["u", "e"])

    return FunctionSpec(
        name="qs_bench_toy",
        summary="PD-like toy for the bindings benchmark.",
        equations="-",
        inputs=(
            Arg("x", 3, 1, "m", "-", "position"),
            Arg("v", 3, 1, "m/s", "-", "velocity"),
            Arg("k", 2, 1, "-", "-", "gains"),
        ),
        outputs=(Arg("u", 3, 1, "N", "-", "force"), Arg("e", 1, 1, "N^2", "-", "|u|^2")),
        build=build,
        sources=("bench/bench_bindings_overhead.py",),
    )


def _casadi_function(name: str) -> ca.Function | None:
    base = name.removesuffix("_f32")
    try:
        from quadstep.codegen.catalogue import catalogue
    except ImportError:
        return None
    for spec in catalogue():
        if spec.name == base:
            return spec.build()
    return None


def _per_call_ns(fn: Callable[[], object], budget_s: float = 1.0) -> float:
    number = 1
    while True:  # calibrate to ~0.1 s per repeat
        t = timeit.timeit(fn, number=number)
        if t > 0.1 or number >= 10_000_000:
            break
        number *= 4
    repeats = max(3, min(10, int(budget_s / max(t, 1e-9))))
    best = min(timeit.repeat(fn, number=number, repeat=repeats))
    return best / number * 1e9


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name", nargs="?", default="qs_controller")
    parser.add_argument("--generated", type=Path, default=None, help="generated/ directory")
    parser.add_argument("--batch", type=int, default=10_000, help="records per batch call")
    args = parser.parse_args(argv)

    gen = bindings.resolve_generated_dir(args.generated)
    manifest = gen / "manifest.json"
    names = (
        [f["name"] for f in json.loads(manifest.read_text(encoding="utf-8"))["functions"]]
        if manifest.is_file()
        else []
    )
    tmp: tempfile.TemporaryDirectory[str] | None = None
    name = args.name
    if name in names:
        reference = _casadi_function(name)
    else:
        from quadstep.codegen import emit

        spec = _toy_spec()
        print(f"{name} is not in {manifest}; benchmarking the toy {spec.name} instead")
        tmp = tempfile.TemporaryDirectory(prefix="quadstep-bench-")
        gen = Path(tmp.name)
        emit.generate([spec], gen)
        name = spec.name + ("_f32" if args.name.endswith("_f32") else "")
        reference = spec.build()

    lib = bindings.load(gen)
    f = lib.function(name)
    rng = np.random.default_rng(0)
    inputs = [rng.uniform(0.5, 1.5, shape).astype(f.dtype) for shape in f.input_shapes]
    flat = np.concatenate([np.ravel(v, order="F") for v in inputs])
    n = args.batch
    batched = [np.broadcast_to(v, (n, *v.shape)).copy() for v in inputs]

    f.in_buffer[:] = flat
    raw, cin, cout = f.raw, f._cin, f._cout  # the cdata buffers behind in/out_buffer
    results = {
        "cffi fast path (call_flat)": _per_call_ns(f.call_flat),
        "cffi raw qsw_ call": _per_call_ns(lambda: raw(cin, cout)),
        "cffi __call__": _per_call_ns(lambda: f(*inputs)),
        f"cffi batch, per element (N={n})": _per_call_ns(lambda: f.batch(*batched)) / n,
    }
    if reference is not None:
        dm_inputs = [ca.DM(np.asarray(v, dtype=float)) for v in inputs]
        results["casadi.Function from Python"] = _per_call_ns(lambda: reference(*dm_inputs))
    else:
        print("(catalogue not importable: casadi.Function timing skipped)")

    print(f"{name}: {len(f.input_names)} inputs ({flat.size} reals), dtype {f.dtype}")
    width = max(map(len, results))
    for label, ns in results.items():
        print(f"  {label.ljust(width)}  {ns:10.1f} ns/call")
    overhead = results["cffi fast path (call_flat)"] - results[f"cffi batch, per element (N={n})"]
    print(f"  {'fast-path overhead (fast - batched)'.ljust(width)}  {overhead:10.1f} ns/call")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
