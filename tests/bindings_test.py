"""Tests of quadstep.codegen.bindings over a toy generated/ directory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from quadstep.codegen import bindings, emit
from quadstep.codegen.spec import Arg, FunctionSpec


def _build_toy(gain: float = 0.5) -> ca.Function:
    q = ca.SX.sym("q", 3)
    A = ca.SX.sym("A", 2, 3)
    s = ca.SX.sym("s")
    r = ca.mtimes(A, ca.sin(q)) * s + gain  # 2x1
    S = A.T * ca.exp(-s) + ca.mtimes(q, q.T)[:, :2] * 1e-2  # 3x2
    n = ca.sqrt(ca.sumsqr(q) + 1.0) + ca.fabs(s)  # 1x1
    return ca.Function("toy", [q, A, s], [r, S, n], ["q", "A", "s"], ["r", "S", "n"])


def _spec(gain: float = 0.5) -> FunctionSpec:
    return FunctionSpec(
        name="qs_btoy",
        summary="Toy for the bindings tests.",
        equations="(0)",
        inputs=(
            Arg("q", 3, 1, "m", "(0)", "vector"),
            Arg("A", 2, 3, "-", "(0)", "non-square matrix"),
            Arg("s", 1, 1, "s", "(0)", "scalar"),
        ),
        outputs=(
            Arg("r", 2, 1, "-", "(0)", "A sin(q) s + gain"),
            Arg("S", 3, 2, "-", "(0)", "matrix output"),
            Arg("n", 1, 1, "m", "(0)", "norm"),
        ),
        build=lambda: _build_toy(gain),
        sources=("tests/bindings_test.py",),
    )


@pytest.fixture(scope="module")
def toy_dirs(tmp_path_factory) -> tuple[Path, Path]:
    gen = tmp_path_factory.mktemp("generated")
    emit.generate([_spec()], gen)
    cache = tmp_path_factory.mktemp("cache")
    return gen, cache


@pytest.fixture(scope="module")
def toy_lib(toy_dirs) -> bindings.Library:
    gen, cache = toy_dirs
    return bindings.load(gen, cache_dir=cache)


def _inputs(rng, dtype=np.float64):
    return (
        rng.uniform(-2, 2, 3).astype(dtype),
        rng.uniform(-2, 2, (2, 3)).astype(dtype),
        dtype(rng.uniform(0.1, 2.0)),
    )


def _reference(inputs) -> list[np.ndarray]:
    outs = _build_toy().call([ca.DM(np.asarray(v, dtype=float)) for v in inputs])
    return [np.array(o) for o in outs]


def test_metadata(toy_lib):
    assert toy_lib.names == ("qs_btoy", "qs_btoy_f32")
    f = toy_lib.function("qs_btoy")
    assert f.input_names == ("q", "A", "s") and f.output_names == ("r", "S", "n")
    assert f.input_shapes == ((3, 1), (2, 3), (1, 1))
    assert f.output_shapes == ((2, 1), (3, 2), (1, 1))
    assert f.dtype == np.float64 and toy_lib.function("qs_btoy_f32").dtype == np.float32
    assert f.in_buffer.shape == (3 + 6 + 1,) and f.out_buffer.shape == (2 + 6 + 1,)
    assert toy_lib.function("qs_btoy") is f
    with pytest.raises(KeyError, match="available: qs_btoy, qs_btoy_f32"):
        toy_lib.function("qs_nope")
    assert hasattr(toy_lib.lib, "qsw_btoy_batch") and hasattr(toy_lib.lib, "qs_btoy_work")


def test_double_matches_casadi(toy_lib):
    f = toy_lib.function("qs_btoy")
    rng = np.random.default_rng(3)
    for _ in range(100):
        inputs = _inputs(rng)
        got = f(*inputs)
        ref = _reference(inputs)
        assert got[0].shape == (2,) and got[1].shape == (3, 2) and got[2].shape == (1,)
        for g, r in zip(got, ref, strict=True):
            np.testing.assert_allclose(g, r.reshape(g.shape), rtol=1e-14, atol=1e-14)


def test_float_matches_casadi(toy_lib):
    f = toy_lib.function("qs_btoy_f32")
    rng = np.random.default_rng(4)
    for _ in range(100):
        inputs = _inputs(rng, np.float32)
        got = f(*inputs)
        assert all(g.dtype == np.float32 for g in got)
        for g, r in zip(got, _reference(inputs), strict=True):
            np.testing.assert_allclose(g, r.reshape(g.shape), rtol=2e-6, atol=1e-6)


def test_matrix_inputs_are_column_major(toy_lib):
    f = toy_lib.function("qs_btoy")
    q, A, s = _inputs(np.random.default_rng(5))
    a = f(q, A, s)
    b = f(q, A.ravel(order="F"), [s])
    c = f(q.reshape(3, 1), A, np.array([[s]]))
    for x, y, z in zip(a, b, c, strict=True):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    wrong = f(q, A.ravel(order="C"), s)  # row-major flattening is a different matrix
    assert not np.array_equal(wrong[0], a[0])


def test_fast_path(toy_lib):
    f = toy_lib.function("qs_btoy")
    q, A, s = _inputs(np.random.default_rng(6))
    f.input_view("q")[:] = q
    f.input_view("A")[:] = A
    f.input_view("s")[:] = s
    np.testing.assert_array_equal(f.in_buffer, np.concatenate([q, A.ravel(order="F"), [s]]))
    assert f.call_flat() == 0
    expected = f(q, A, s)
    np.testing.assert_array_equal(f.output_view("r"), expected[0])
    np.testing.assert_array_equal(f.output_view("S"), expected[1])
    np.testing.assert_array_equal(f.out_buffer[-1:], expected[2])
    with pytest.raises(KeyError, match="inputs are: q, A, s"):
        f.input_view("x")


def test_batch_equals_loop(toy_lib):
    rng = np.random.default_rng(8)
    for name, dtype in (("qs_btoy", np.float64), ("qs_btoy_f32", np.float32)):
        f = toy_lib.function(name)
        n = 37
        Q = rng.uniform(-2, 2, (n, 3)).astype(dtype)
        AA = rng.uniform(-2, 2, (n, 2, 3)).astype(dtype)
        S = rng.uniform(0.1, 2, n).astype(dtype)
        out = f.batch(Q, AA, S)
        assert [o.shape for o in out] == [(n, 2), (n, 3, 2), (n, 1)]
        for i in range(n):
            for b, single in zip(out, f(Q[i], AA[i], S[i]), strict=True):
                np.testing.assert_array_equal(b[i], single)
        flat = f.batch(Q[:, :, None], AA.transpose(0, 2, 1).reshape(n, 6), S[:, None])
        for x, y in zip(out, flat, strict=True):
            np.testing.assert_array_equal(x, y)
        empty = f.batch(Q[:0], AA[:0], S[:0])
        assert [o.shape for o in empty] == [(0, 2), (0, 3, 2), (0, 1)]


def test_size_errors_name_the_argument(toy_lib):
    f = toy_lib.function("qs_btoy")
    q, A, s = _inputs(np.random.default_rng(9))
    with pytest.raises(ValueError, match=r"input 'A' must have 6 elements \(2x3"):
        f(q, A[:, :2], s)
    with pytest.raises(ValueError, match="input 'A' must have 6 elements"):
        f(q, A.T, s)  # right size, transposed shape: refused rather than guessed
    with pytest.raises(ValueError, match="input 'q' must have 3 elements"):
        f(np.zeros(4), A, s)
    with pytest.raises(ValueError, match="input 's' must have 1 elements"):
        f(q, A, [1.0, 2.0])
    with pytest.raises(TypeError, match=r"takes 3 inputs \(q, A, s\), got 2"):
        f(q, A)
    with pytest.raises(ValueError, match="differ in their leading N: q 5, A 4, s 5"):
        f.batch(np.zeros((5, 3)), np.zeros((4, 2, 3)), np.zeros(5))
    # the first input the odd one: it was taken as N and the next one blamed
    with pytest.raises(ValueError, match="differ in their leading N: q 5, A 4, s 4"):
        f.batch(np.zeros((5, 3)), np.zeros((4, 2, 3)), np.zeros(4))
    with pytest.raises(ValueError, match=r"batched input 'A' must have shape \(N, 6\)"):
        f.batch(np.zeros((5, 3)), np.zeros((5, 2, 2)), np.zeros(5))
    with pytest.raises(ValueError, match="batched input 's' needs a leading N axis"):
        f.batch(np.zeros((5, 3)), np.zeros((5, 2, 3)), 1.0)
    # a column is taken as (3,), (3, 1) or (1, 3) only; no other 2-D shape is reordered
    for shape in ((3, 1), (1, 3)):
        np.testing.assert_array_equal(f(q.reshape(shape), A, s)[0], f(q, A, s)[0])
    f6 = np.arange(6.0)
    with pytest.raises(ValueError, match="input 'q' must have 3 elements"):
        f(f6[:3].reshape(1, 3, 1), A, s)
    with pytest.raises(ValueError, match=r"batched input 'q' must have shape \(N, 3\)"):
        f.batch(np.zeros((5, 3, 3))[:, :1, :1], np.zeros((5, 2, 3)), np.zeros(5))
    # not numbers: refused, not turned into NaN or parsed
    with pytest.raises(TypeError, match="input 's' must be numbers, got NoneType"):
        f(q, A, None)
    with pytest.raises(TypeError, match="input 's' must be numbers, got str"):
        f(q, A, "0.5")
    with pytest.raises(TypeError, match="batched input 'q' must be numbers"):
        f.batch([["a", "b", "c"]], np.zeros((1, 2, 3)), np.zeros(1))


def test_float_build_refuses_values_beyond_float32(toy_lib):
    f = toy_lib.function("qs_btoy_f32")
    q, A, s = _inputs(np.random.default_rng(9), np.float32)
    with pytest.raises(ValueError, match=r"input 's' has a finite value beyond the float32"):
        f(q, A, 1e39)
    with pytest.raises(ValueError, match=r"batched input 'q' has a finite value beyond"):
        f.batch(np.full((2, 3), -1e39), np.zeros((2, 2, 3)), np.zeros(2))
    f(q, A, np.inf)  # an infinity is the caller's value: passed on, not refused
    f(q, A, 3e38)  # and the largest floats are accepted


def test_cache_hit_in_process_and_on_disk(toy_dirs, toy_lib):
    gen, cache = toy_dirs
    again = bindings.load(gen, cache_dir=cache)
    assert not again.extension.built
    assert again.extension.path == toy_lib.extension.path
    mtime = toy_lib.extension.path.stat().st_mtime_ns
    code = textwrap.dedent(
        f"""
        from quadstep.codegen import bindings
        lib = bindings.load({str(gen)!r}, cache_dir=__import__("pathlib").Path({str(cache)!r}))
        print(lib.extension.built, lib.extension.path)
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out == ["False", str(toy_lib.extension.path)]
    assert toy_lib.extension.path.stat().st_mtime_ns == mtime


def test_rebuild_when_generated_changes(tmp_path, monkeypatch):
    gen, cache = tmp_path / "generated", tmp_path / "cache"
    emit.generate([_spec(gain=0.75)], gen)  # content unlike the other tests': a fresh key
    monkeypatch.setenv("QUADSTEP_GENERATED_DIR", str(gen))
    monkeypatch.setenv("QUADSTEP_CACHE_DIR", str(cache))
    first = bindings.load()
    assert first.extension.built and first.generated_dir == gen.resolve()
    assert first.extension.path.parent.parent == cache
    inputs = _inputs(np.random.default_rng(10))
    r1 = first.function("qs_btoy")(*inputs)[0]
    emit.generate([_spec(gain=1.75)], gen)  # a constant changes in the C files
    second = bindings.load()
    assert second.extension.built and second.extension.key != first.extension.key
    r2 = second.function("qs_btoy")(*inputs)[0]
    np.testing.assert_allclose(r2 - r1, 1.0, rtol=1e-12)
    (gen / "qs_btoy.h").write_text((gen / "qs_btoy.h").read_text() + "/* touched */\n")
    third = bindings.load()
    assert third.extension.built and third.extension.key != second.extension.key


def test_manifest_inconsistent_with_c_is_caught(tmp_path):
    gen = tmp_path / "generated"
    emit.generate([_spec()], gen)
    manifest = json.loads((gen / "manifest.json").read_text())
    manifest["functions"][0]["sz_arg"] = 1
    (gen / "manifest.json").write_text(json.dumps(manifest))
    lib = bindings.load(gen, cache_dir=tmp_path / "cache")
    with pytest.raises(RuntimeError, match=r"qs_btoy_work\(\) reports .* the manifest"):
        lib.function("qs_btoy")


@pytest.mark.parametrize(
    ("kind", "index", "rows", "cols", "message"),
    [
        ("inputs", 0, 2, 1, r"C input 'q' is 3x1, the manifest says 2x1"),
        ("outputs", 1, 1, 2, r"C output 'S' is 3x2, the manifest says 1x2"),
        ("inputs", 1, 3, 2, r"C input 'A' is 2x3, the manifest says 3x2"),  # same numel
    ],
)
def test_manifest_shape_unlike_the_c_is_caught(tmp_path, kind, index, rows, cols, message):
    """A shape the C does not have would size the buffers wrongly (the C would read or
    write past them): refused when the function is first used."""
    gen = tmp_path / "generated"
    emit.generate([_spec()], gen)
    manifest = json.loads((gen / "manifest.json").read_text())
    manifest["functions"][0][kind][index].update(rows=rows, cols=cols)
    (gen / "manifest.json").write_text(json.dumps(manifest))
    lib = bindings.load(gen, cache_dir=tmp_path / "cache")
    with pytest.raises(RuntimeError, match=message):
        lib.function("qs_btoy")


def test_missing_manifest(tmp_path):
    with pytest.raises(FileNotFoundError, match="run `quadstep generate`"):
        bindings.load(tmp_path, cache_dir=tmp_path / "cache")


def test_default_locations(monkeypatch, tmp_path):
    monkeypatch.delenv("QUADSTEP_GENERATED_DIR", raising=False)
    monkeypatch.delenv("QUADSTEP_CACHE_DIR", raising=False)
    assert bindings.resolve_generated_dir() == bindings.REPO_ROOT / "generated"
    assert bindings.resolve_generated_dir(tmp_path) == tmp_path
    monkeypatch.setattr(bindings, "REPO_ROOT", tmp_path / "repo")
    assert bindings.resolve_generated_dir() == tmp_path / "repo" / "generated"
    assert bindings.default_cache_dir() == tmp_path / "repo" / "build" / "cffi"
    assert (tmp_path / "repo" / "build" / "cffi").is_dir()
    monkeypatch.setattr(bindings, "_usable_dir", lambda path: False)  # read-only checkout
    assert bindings.default_cache_dir() == Path.home() / ".cache" / "quadstep"
    monkeypatch.setenv("QUADSTEP_CACHE_DIR", str(tmp_path / "c"))
    assert bindings.default_cache_dir() == tmp_path / "c"
    monkeypatch.setenv("QUADSTEP_GENERATED_DIR", str(tmp_path / "g"))
    assert bindings.resolve_generated_dir() == tmp_path / "g"
    assert bindings.resolve_generated_dir(tmp_path / "explicit") == tmp_path / "explicit"


def test_bindings_import_nothing_upstream():
    code = (
        "import sys; import quadstep.codegen.bindings as b; "
        "bad = [m for m in sys.modules if m.startswith(('quadstep.symbolic', "
        "'quadstep.codegen.emit', 'quadstep.codegen.catalogue', 'quadstep.codegen.translate'))"
        " or m in ('casadi', 'sympy')]; print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


HAND_C = """
#include "hand.h"
double hand_twice(double x) { return 2.0 * x + HAND_OFFSET; }
"""


def test_build_extension_for_other_sources(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "hand.c").write_text(HAND_C)
    (src / "hand.h").write_text("#define HAND_OFFSET 0.25\ndouble hand_twice(double x);\n")
    built = bindings.ensure_extension(
        "_hand",
        [src / "hand.c"],
        [src],
        "double hand_twice(double x);",
        '#include "hand.h"\n',
        cache_dir=tmp_path / "cache",
    )
    assert built.built and built.module.lib.hand_twice(1.5) == 3.25
    (src / "hand.h").write_text("#define HAND_OFFSET 0.5\ndouble hand_twice(double x);\n")
    rebuilt = bindings.ensure_extension(
        "_hand",
        [src / "hand.c"],
        [src],
        "double hand_twice(double x);",
        '#include "hand.h"\n',
        cache_dir=tmp_path / "cache",
    )
    assert rebuilt.built and rebuilt.module.lib.hand_twice(1.5) == 3.5


def test_concurrent_builds_share_one_cache_entry(tmp_path):
    gen, cache = tmp_path / "generated", tmp_path / "cache"
    emit.generate([_spec(gain=2.5)], gen)
    code = textwrap.dedent(
        f"""
        import numpy as np
        from quadstep.codegen import bindings
        lib = bindings.load({str(gen)!r}, cache_dir=__import__("pathlib").Path({str(cache)!r}))
        f = lib.function("qs_btoy")
        print(lib.extension.built, float(f(np.ones(3), np.ones((2, 3)), 1.0)[2][0]))
        """
    )
    env = {**os.environ}
    procs = [
        subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
        for _ in range(2)
    ]
    results = [p.communicate(timeout=120)[0].split() for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert {r[1] for r in results} == {repr(float(np.sqrt(4.0) + 1.0))}
    entries = [p for p in cache.iterdir() if not p.name.startswith(".")]
    assert len(entries) == 1 and not [p for p in cache.iterdir() if p.name.startswith(".")]


def test_public_api_documents_every_argument():
    import inspect
    import re

    missing = []
    for name in bindings.__all__:
        obj = getattr(bindings, name)
        targets = [obj] if inspect.isfunction(obj) else []
        if inspect.isclass(obj):
            targets = [m for k, m in vars(obj).items() if inspect.isfunction(m) and k[0] != "_"]
            targets += [obj.__call__] if "__call__" in vars(obj) else []
        for fn in targets:
            doc = inspect.getdoc(fn) or ""
            for param in inspect.signature(fn).parameters:
                if param not in ("self", "cls") and not re.search(
                    rf"^\s*\*{{0,2}}{param}\b.*:", doc, re.MULTILINE
                ):
                    missing.append(f"{fn.__qualname__}({param})")
    assert missing == []
