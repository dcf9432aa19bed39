"""Nanoseconds per call of every generated function, four ways.

Usage::

    python bench/bench_calls.py [NAME ...] [--batch N]

For each function (default: all of them, double variants):

* cffi single: the fast path -- inputs written into the preallocated ``in_buffer``
  (one slice assignment), ``call_flat()``, outputs read from the ``out_buffer`` view
  (target <= 500 ns; a copy of the outputs adds about 150 ns here);
* cffi batched: ``batch()`` over N records in one C loop, per element;
* casadi.Function: the same expressions evaluated by CasADi from Python;
* numpy: the independent reference :mod:`quadstep.paper_numpy` (per record).

Numbers are the best of repeated timings on this machine; they print, they do not assert.
"""

from __future__ import annotations

import argparse
import sys
import timeit

import numpy as np
from quadstep.codegen import bindings
from quadstep.codegen.catalogue import catalogue

from quadstep import verify as random_inputs
from quadstep.argtypes import int_at_least


def _ns(fn, budget_s: float = 0.4) -> float:
    timer = timeit.Timer(fn)
    n, t = timer.autorange()
    reps = max(1, int(budget_s / max(t, 1e-9) * n / 3))
    return min(timer.repeat(3, reps)) / reps * 1e9


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "names",
        nargs="*",
        metavar="NAME",
        help=f"functions to time (default all): {', '.join(random_inputs.GENERATORS)}",
    )
    parser.add_argument("--batch", type=int_at_least(1), default=20000)
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in random_inputs.GENERATORS]
    if unknown:  # the double variants (the README's table)
        parser.error(f"unknown function(s) {unknown}: choose from {list(random_inputs.GENERATORS)}")
    library = bindings.load()
    specs = {s.name: s for s in catalogue()}
    names = args.names or list(random_inputs.GENERATORS)
    rng = np.random.default_rng(0)
    print(
        f"{'function':18} {'cffi single':>12} {'cffi batch/el':>14} {'casadi.Function':>16} "
        f"{'numpy':>10}   (ns per call)"
    )
    for name in names:
        fn = library.function(name)
        inputs = random_inputs.GENERATORS[name](rng, args.batch)
        arrays = [np.asarray(inputs[a], dtype=float) for a in fn.input_names]
        # cffi single: one record's flat inputs written into the preallocated buffer.
        flat = np.concatenate([np.ravel(a[0], order="F") for a in arrays])
        in_buf, out_buf = fn.in_buffer, fn.out_buffer

        call = fn.call_flat

        def single(in_buf=in_buf, out_buf=out_buf, flat=flat, call=call):
            in_buf[:] = flat
            call()
            return out_buf

        t_single = _ns(single)
        t_batch = _ns(lambda fn=fn, arrays=arrays: fn.batch(*arrays), budget_s=1.0) / args.batch
        casadi_fn = specs[name].build()
        record = [np.asarray(a[0]) for a in arrays]
        t_casadi = _ns(lambda f=casadi_fn, r=record: f(*r))
        numpy_fn = random_inputs.numpy_twin(name, {k: v[0] for k, v in inputs.items()})
        t_numpy = _ns(numpy_fn) if numpy_fn else float("nan")
        print(f"{name:18} {t_single:12.0f} {t_batch:14.1f} {t_casadi:16.0f} {t_numpy:10.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
