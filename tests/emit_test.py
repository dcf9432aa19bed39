"""Tests of quadstep.codegen.emit: post-pass units, strict compiles, symbols, numerics."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import casadi as ca
import cffi
import numpy as np
import pytest
import sympy as sp
from quadstep.codegen import emit
from quadstep.codegen.spec import Arg, FunctionSpec

HOST_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wdouble-promotion"]
FLOAT_FLAGS = [*HOST_FLAGS, "-Wfloat-conversion"]
ARM_FLAGS = [
    "-std=c99",
    "-O2",
    "-mcpu=cortex-m4",
    "-mthumb",
    "-mfloat-abi=hard",
    "-mfpu=fpv4-sp-d16",
    "-Wall",
    "-Wextra",
    "-Wpedantic",
    "-Werror",
    "-Wdouble-promotion",
    "-Wfloat-conversion",
]
DOUBLE_LIBM = {
    "sqrt", "exp", "pow", "fabs", "floor", "ceil", "sin", "cos", "tan", "asin", "acos", "atan",
    "atan2", "sinh", "cosh", "tanh", "asinh", "acosh", "atanh", "log", "log10", "log1p",
    "expm1", "fmod", "fmin", "fmax", "hypot", "erf", "erfc", "copysign", "remainder", "round",
    "trunc", "cbrt", "exp2", "log2",
}  # fmt: skip


# --------------------------------------------------------------------------------------
# toy specs
# --------------------------------------------------------------------------------------


def _build_vec() -> ca.Function:
    x = ca.SX.sym("x", 3)
    M = ca.SX.sym("M", 3, 3)
    y = (
        ca.sqrt(ca.dot(x, x))
        + 0.1 * ca.sin(x[0])
        + ca.exp(x[1]) ** 1.5
        + ca.fabs(x[2])
        + ca.power(ca.fabs(x[0]) + 1, x[1])
    )
    z = (
        ca.if_else(x[0] > 100, ca.inf, ca.if_else(x[0] < -100, -ca.inf, ca.fmin(x[0], x[1])))
        + ca.sign(x[2])
        + ca.floor(x[1])
        + ca.atan2(x[0], x[1])
        + ca.fmod(x[0], 0.3)
    )
    w = ca.mtimes(M, x) + 1e-3 * ca.tanh(x)
    MM = ca.mtimes(M, M.T) + ca.cos(M)
    return ca.Function("anything", [x, M], [y, z, w, MM], ["x", "M"], ["y", "z", "w", "MM"])


def _build_mat() -> ca.Function:
    # MX on purpose: emit keeps MX structure (sub-function calls, loops) as CasADi prints it.
    p = ca.MX.sym("p")
    A = ca.MX.sym("A", 2, 3)
    B = A.T * p + ca.hypot(A.T, 2.5) + ca.log1p(ca.fabs(A.T)) + 1e-7
    q = ca.sum1(ca.expm1(A / 10)) + ca.fmax(p, 12345.678) * 3.0e10 / 1e12
    return ca.Function("mat", [p, A], [B, q], ["p", "A"], ["B", "q"])


def _build_scalar() -> ca.Function:
    t = ca.SX.sym("t")
    u = ca.if_else(t > 0, ca.constpow(t, 2.5), -t) + ca.erf(t) + ca.ceil(t) / 7 + ca.log(1 + t**2)
    u += ca.if_else(t > 1e6, float("nan"), 0.0)  # casadi_nan must compile in both variants
    return ca.Function("s", [t], [u], ["t"], ["u"])


SPEC_VEC = FunctionSpec(
    name="qs_toy_vec",
    summary="Toy vector function exercising libm calls, constants and infinities.",
    equations="(1), (2)",
    inputs=(
        Arg("x", 3, 1, "m", "(1)", "toy position"),
        Arg("M", 3, 3, "-", "(2)", "toy matrix"),
    ),
    outputs=(
        Arg("y", 1, 1, "m", "(1)", "norm plus libm soup"),
        Arg("z", 1, 1, "-", "(1)", "branches, +-inf beyond |x0| > 100"),
        Arg("w", 3, 1, "m", "(2)", "M x + tanh(x)/1000"),
        Arg("MM", 3, 3, "-", "(2)", "M M^T + cos(M)"),
    ),
    build=_build_vec,
    sources=("tests/emit_test.py",),
    header_extra="/* toy index constants */\n#ifndef QS_TOY_X_Z\n#define QS_TOY_X_Z 2\n#endif\n",
)
SPEC_MAT = FunctionSpec(
    name="qs_toy_mat",
    summary="Toy matrix function (built from MX) with a non-square input.",
    equations="(3)",
    inputs=(Arg("p", 1, 1, "s", "(3)", "scalar"), Arg("A", 2, 3, "N", "(3)", "2x3 matrix")),
    outputs=(Arg("B", 3, 2, "N", "(3)", "A^T p + ..."), Arg("q", 1, 3, "-", "(3)", "row")),
    build=_build_mat,
    sources=("tests/emit_test.py", "symbolic/model.py"),
)
SPEC_SCALAR = FunctionSpec(
    name="qs_toy_scalar",
    summary="Scalar toy with constpow, erf, ceil, log and a NaN branch beyond t > 1e6.",
    equations="(4)",
    inputs=(Arg("t", 1, 1, "s", "(4)", "time"),),
    outputs=(Arg("u", 1, 1, "-", "(4)", "value"),),
    build=_build_scalar,
    sources=("tests/emit_test.py",),
)
SPECS = (SPEC_VEC, SPEC_MAT, SPEC_SCALAR)
C_NAMES = [s.name + suffix for s in SPECS for suffix in ("", "_f32")]


@pytest.fixture(scope="module")
def gen_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("generated")
    emit.generate(SPECS, out)
    return out


def _run(cmd: list[str], cwd: Path | None = None) -> str:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.fail(f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}")
    return proc.stdout


# --------------------------------------------------------------------------------------
# post-pass units
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (0.1, "0.1f"),
        (1.5, "1.5f"),
        (2.0, "2.0f"),
        (0.0, "0.0f"),
        (-0.0, "-0.0f"),
        (-1e-7, "-1.0e-7f"),
        (1e10, "1.0e10f"),
        (12345.678, "12345.678f"),
        (0.43429448190325176, "0.4342945f"),
        (3.4028234663852886e38, "3.4028235e38f"),
    ],
)
def test_float32_literal_examples(value, text):
    assert emit.format_float32_literal(value) == text


def test_float32_literal_round_trips_and_is_short():
    rng = np.random.default_rng(1)
    values = rng.standard_normal(3000) * 10.0 ** rng.integers(-30, 30, 3000)
    for v in values:
        text = emit.format_float32_literal(float(v))
        assert text.endswith("f")
        assert np.float32(float(text[:-1])) == np.float32(v), (v, text)
        # as short as NumPy's shortest round-trip representation (Dragon4)
        ours = _significant_digits(text[:-1])
        numpy_shortest = np.format_float_scientific(np.float32(v), unique=True)
        assert ours <= _significant_digits(numpy_shortest) <= 9, (v, text, numpy_shortest)


def _significant_digits(text: str) -> int:
    mantissa = re.sub(r"e.*", "", text).lstrip("-").replace(".", "").lstrip("0")
    return len(mantissa.rstrip("0")) or 1


@pytest.mark.parametrize("value", [1e39, -1e39, 1e-40, float("inf"), float("nan")])
def test_float32_literal_refuses_unrepresentable(value):
    with pytest.raises(emit.EmitError):
        emit.format_float32_literal(value)


def test_tokenize_is_lossless_and_finds_literals():
    code = (
        "/* sqrt(2.0) */\n#define X 1.5\n"
        'static double f(double x) { return 2.*x + .5e-3 + "1.0"[0]; }\n'
    )
    tokens = emit.tokenize(code)
    assert "".join(t.text for t in tokens) == code
    numbers = [t.text for t in tokens if t.kind == "number"]
    assert numbers == ["2.", ".5e-3", "0"]
    assert [t.kind for t in tokens[:3]] == ["comment", "ws", "pp"]


SNIPPET = """/* CasADi banner */
#include <math.h>

#ifndef casadi_real
#define casadi_real float
#endif

static casadi_real casadi_fabs(casadi_real x) {
/* Pre-c99 compatibility */
#if __STDC_VERSION__ < 199901L
  return x>0 ? x : -x;
#else
  return fabs(x);
#endif
}

static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw,
                     casadi_real* w, int mem) {
  casadi_real a0;
  a0=arg[0]? arg[0][0] : 0;
  a0=sqrt(a0)+1.0000000000000001e-01+casadi_fabs(a0)+pow(a0,2.);
  if (res[0]!=0) res[0][0]=a0;
  return 0;
}

const char* name(int i) { return "sqrt(1.0)"; }
"""


def test_postprocess_float_snippet():
    out = emit.postprocess(SNIPPET, variant=emit.FLOAT, header="h.h", banner="/* ours */")
    assert out.startswith('/* ours */\n#include <math.h>\n#include "h.h"\n')
    assert "CasADi banner" not in out and "__STDC_VERSION__" not in out
    assert "return x>0" not in out and "return QS_FABSF(x);" in out
    assert "a0=QS_SQRTF(a0)+0.1f+casadi_fabs(a0)+QS_POWF(a0,2.0f);" in out
    # Each float libm call goes through an overridable macro defaulting to libm.
    assert "#ifdef QS_MATH_F32_HEADER\n#include QS_MATH_F32_HEADER\n#endif\n" in out
    for name in ("FABS", "POW", "SQRT"):
        assert f"#ifndef QS_{name}F\n#define QS_{name}F {name.lower()}f\n#endif" in out
    assert "casadi_real" not in out and "#define float" not in out
    assert '"sqrt(1.0)"' in out  # strings untouched
    assert "  (void)iw;\n  (void)w;\n  (void)mem;\n  float a0;" in out
    assert "(void)arg" not in out and "(void)res" not in out
    assert '{\n  (void)i; return "sqrt(1.0)"; }' in out
    assert out.endswith("}\n") and "\n\n\n" not in out


STRAIGHT = """static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, \
casadi_real* w, int mem) {
  casadi_real a0, a1;
  a0=arg[0]? arg[0][1] : 0;
  a1=arg[2]? arg[2][0] : 0;
  a0=(a0*a1);
  if (res[0]!=0) res[0][0]=a0;
  if (res[1]!=0) res[1][2]=a1;
  return 0;
}

int qs_x(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem){
  return casadi_f0(arg, res, iw, w, mem);
}
"""


def test_direct_entry_point_split_and_wrapper():
    """One pointer per argument (all n_in inputs, used or not, then the outputs), the same
    statements, and the array entry point resolving the NULL convention around them."""
    out = emit.resolve_null_arguments(STRAIGHT, ("qs_x", 3, 2))
    assert (
        "int qs_x_direct(const casadi_real* qs_in0, const casadi_real* qs_in1, "
        "const casadi_real* qs_in2, casadi_real* qs_out0, casadi_real* qs_out1)" in out
    )
    assert "a0=qs_in0[1];" in out and "qs_out1[2]=a1;" in out
    assert "casadi_real qs_sink[3];" in out  # the largest output index written + 1
    assert "static const casadi_real qs_zeros_casadi_f0[2] = {0};" in out
    assert (
        "arg[1] ? arg[1] : qs_zeros_casadi_f0, arg[2] ? arg[2] : qs_zeros_casadi_f0, "
        "res[0] ? res[0] : qs_sink, res[1] ? res[1] : qs_sink" in out
    )
    # without `direct`, or with a body that needs w[], there is no split
    assert "_direct" not in emit.resolve_null_arguments(STRAIGHT)
    uses_w = STRAIGHT.replace("a0=(a0*a1);", "w[0]=a0; a0=w[0];")
    assert "_direct" not in emit.resolve_null_arguments(uses_w, ("qs_x", 3, 2))
    # nor when casadi_f0 is not the body behind the named entry point
    assert "_direct" not in emit.resolve_null_arguments(STRAIGHT, ("qs_y", 3, 2))


def test_postprocess_double_snippet_keeps_casadi_real():
    code = SNIPPET.replace("define casadi_real float", "define casadi_real double")
    out = emit.postprocess(code, variant=emit.DOUBLE, header="h.h", banner="/* ours */")
    assert "a0=sqrt(a0)+1.0000000000000001e-01+casadi_fabs(a0)+pow(a0,2.);" in out
    assert "#define casadi_real double" in out and "return fabs(x);" in out


def test_postprocess_rejects_erfinv_and_big_constants():
    bad = SNIPPET.replace("sqrt(a0)", "erfinv(a0)")
    with pytest.raises(emit.EmitError, match="erfinv"):
        emit.postprocess(bad, variant=emit.DOUBLE, header="h.h", banner="/* b */")
    big = SNIPPET.replace("1.0000000000000001e-01", "1.0000000000000000e+300")
    with pytest.raises(emit.EmitError, match="overflows single precision"):
        emit.postprocess(big, variant=emit.FLOAT, header="h.h", banner="/* b */")


def test_spec_mismatch_is_reported(tmp_path):
    wrong_shape = FunctionSpec(
        name="qs_bad",
        summary="",
        equations="",
        inputs=(Arg("x", 2, 1, "-", "", ""), Arg("M", 3, 3, "-", "", "")),
        outputs=SPEC_VEC.outputs,
        build=_build_vec,
        sources=(),
    )
    with pytest.raises(emit.EmitError, match="'x' is 3x1 in the Function, 2x1 in the spec"):
        emit.generate([wrong_shape], tmp_path)
    wrong_name = FunctionSpec(**{**SPEC_SCALAR.__dict__, "outputs": (Arg("v", 1, 1, "", "", ""),)})
    with pytest.raises(emit.EmitError, match="named 'u' in the Function, 'v' in the spec"):
        emit.generate([wrong_name], tmp_path)
    absolute = FunctionSpec(**{**SPEC_SCALAR.__dict__, "sources": ("/abs/path.py",)})
    with pytest.raises(emit.EmitError, match="repository-relative"):
        emit.generate([absolute], tmp_path)


@pytest.mark.parametrize(
    ("inputs", "outputs", "needle"),
    [
        (("int",), ("u",), "argument name 'int' is not a C identifier (or is a C keyword)"),
        (("y_out",), ("y",), "two parameters 'y_out'"),
        (("x", "x_numel"), ("u",), "both map to the macro suffix ARG_X_NUMEL"),
    ],
)
def test_argument_names_that_would_not_compile_are_refused(tmp_path, inputs, outputs, needle):
    """Names that give a header that does not compile (a C keyword; an input equal to an
    output's _direct parameter NAME_out; two arguments' NUMEL macros) are an EmitError, not
    a header that fails in the user's build."""

    def arg(name: str) -> Arg:
        return Arg(name, 1, 1, "-", "", "")

    spec = FunctionSpec(
        **{
            **SPEC_SCALAR.__dict__,
            "inputs": tuple(arg(n) for n in inputs),
            "outputs": tuple(arg(n) for n in outputs),
        }
    )
    with pytest.raises(emit.EmitError, match=re.escape(needle)):
        emit.generate([spec], tmp_path)


def test_erfinv_expression_is_refused(tmp_path):
    def build():
        t = ca.SX.sym("t")
        return ca.Function("e", [t], [ca.erfinv(t)], ["t"], ["u"])

    spec = FunctionSpec(**{**SPEC_SCALAR.__dict__, "build": build})
    with pytest.raises(emit.EmitError, match="erfinv"):
        emit.generate([spec], tmp_path)


# --------------------------------------------------------------------------------------
# generated files
# --------------------------------------------------------------------------------------


def test_file_set(gen_dir):
    expected = {f"{n}.{ext}" for n in C_NAMES for ext in ("c", "h")} | {
        "manifest.json",
        "README.md",
    }
    assert {p.name for p in gen_dir.iterdir()} == expected
    readme = (gen_dir / "README.md").read_text()
    for name in expected - {"README.md"}:
        assert f"`{name}`" in readme


def test_banner_and_no_paths_or_timestamps(gen_dir):
    for path in gen_dir.iterdir():
        text = path.read_text()
        head = text[:1500]
        assert "DO NOT EDIT BY HAND" in head, path.name
        assert f"CasADi {ca.__version__}" in head, path.name
        assert f"SymPy {sp.__version__}" in head, path.name
        assert str(gen_dir) not in text and "/tmp" not in text and "/work" not in text
        assert not re.search(r"\b20\d\d-\d\d-\d\d\b|\b\d\d:\d\d:\d\d\b", text), path.name
    for spec in SPECS:
        for suffix in ("", "_f32"):
            for ext in ("c", "h"):
                head = (gen_dir / f"{spec.name}{suffix}.{ext}").read_text()[:1500]
                assert f"spec {spec.name}" in head
                assert all(src in head for src in spec.sources)
                assert "quadstep.codegen.emit" in head


def test_reproducible_across_directories(tmp_path, gen_dir):
    other = tmp_path / "deeper" / "elsewhere"
    emit.generate(SPECS, other)
    names = sorted(p.name for p in gen_dir.iterdir())
    assert names == sorted(p.name for p in other.iterdir())
    for name in names:
        assert (gen_dir / name).read_bytes() == (other / name).read_bytes(), name


def test_reproducible_across_processes(tmp_path, gen_dir):
    """Another process, hash seed and working directory give the same bytes."""
    out = tmp_path / "from_subprocess"
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); import emit_test; "
        "from pathlib import Path; from quadstep.codegen import emit; "
        "emit.generate(emit_test.SPECS, Path(sys.argv[2]))"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    tests_dir = str(Path(__file__).resolve().parent)
    subprocess.run(
        [sys.executable, "-c", code, tests_dir, str(out)], cwd=tmp_path, env=env, check=True
    )
    for path in gen_dir.iterdir():
        assert (out / path.name).read_bytes() == path.read_bytes(), path.name


def test_check_reports_edits_and_stale_files(tmp_path):
    out = tmp_path / "generated"
    emit.generate(SPECS[:1], out)
    assert emit.check(SPECS[:1], out) == ""
    path = out / "qs_toy_vec_f32.c"
    path.write_text(path.read_text().replace("QS_SQRTF(", "sqrt("))
    diff = emit.check(SPECS[:1], out)
    assert "--- a/generated/qs_toy_vec_f32.c" in diff and "+++ b/generated/qs_toy_vec_f32.c" in diff
    assert re.search(r"^-.*sqrt\(", diff, re.M) and re.search(r"^\+.*QS_SQRTF\(", diff, re.M)
    stale = out / "qs_gone.c"
    stale.write_text("/* generated by quadstep.codegen.emit, then the spec was removed */\n")
    keep = out / "qs_hand_written.c"
    keep.write_text("/* not ours */\n")
    empty = out / "helper.c"
    empty.write_text("")
    diff = emit.check(SPECS[:1], out)
    assert "--- a/generated/qs_gone.c" in diff and "+++ /dev/null" in diff
    # the bindings and firmware_c compile every *.c of generated/: nothing may sit there
    # unchecked, generated by us or not, empty or not
    assert "Only in generated: qs_hand_written.c (not generated: remove it)" in diff
    assert "-/* not ours */" in diff
    assert "Only in generated: helper.c (not generated: remove it)" in diff
    emit.generate(SPECS[:1], out)  # deletes only what it generated
    assert not stale.exists() and keep.exists() and empty.exists()
    assert "qs_hand_written.c" in emit.check(SPECS[:1], out)
    keep.unlink()
    empty.unlink()
    (out / "sub").mkdir()
    assert "Only in generated: sub (not a regular file" in emit.check(SPECS[:1], out)
    (out / "sub").rmdir()
    assert emit.check(SPECS[:1], out) == ""


def test_check_compares_bytes(tmp_path):
    """Line endings and invalid UTF-8 are differences (the files are compared as bytes)."""
    out = tmp_path / "generated"
    emit.generate(SPECS[:1], out)
    path = out / "qs_toy_vec.h"
    original = path.read_bytes()
    path.write_bytes(original.replace(b"\n", b"\r\n"))
    diff = emit.check(SPECS[:1], out)
    assert "qs_toy_vec.h" in diff and diff.count("\n") > 2
    path.write_bytes(original + b"\xff")
    assert "qs_toy_vec.h" in emit.check(SPECS[:1], out)  # no UnicodeDecodeError
    path.write_bytes(original)
    assert emit.check(SPECS[:1], out) == ""


def test_manifest(gen_dir):
    text = (gen_dir / "manifest.json").read_text()
    data = json.loads(text)
    assert text == json.dumps(data, indent=2, sort_keys=True) + "\n"
    assert data["casadi_version"] == ca.__version__
    assert [f["name"] for f in data["functions"]] == C_NAMES
    for spec in SPECS:
        built = spec.build()
        for entry in (f for f in data["functions"] if f["spec"] == spec.name):
            assert entry["inputs"] == [
                {"name": a.name, "rows": a.rows, "cols": a.cols} for a in spec.inputs
            ]
            assert entry["outputs"] == [
                {"name": a.name, "rows": a.rows, "cols": a.cols} for a in spec.outputs
            ]
            assert entry["sz_arg"] <= built.sz_arg() and entry["sz_res"] <= built.sz_res()
            assert entry["sz_arg"] >= len(spec.inputs) and entry["sz_res"] >= len(spec.outputs)
            if built.is_a("SXFunction"):  # straight-line code: temporaries are C locals
                assert entry["sz_iw"] == 0 and entry["sz_w"] == 0
            assert entry["files"] == [f"{entry['name']}.c", f"{entry['name']}.h"]
            assert entry["real"] == ("float" if entry["name"].endswith("_f32") else "double")


def test_avoid_stack_sizes_match_function(tmp_path):
    out = tmp_path / "g"
    emit.generate([SPEC_VEC], out, emit.EmitConfig(avoid_stack=True))
    entry = json.loads((out / "manifest.json").read_text())["functions"][0]
    assert entry["sz_w"] == SPEC_VEC.build().sz_w() > 0
    assert f"#define QS_TOY_VEC_SZ_W         {entry['sz_w']}" in (out / "qs_toy_vec.h").read_text()


def test_headers_document_every_argument(gen_dir):
    for spec in SPECS:
        for suffix, real in (("", "casadi_real"), ("_f32", "float")):
            name = spec.name + suffix
            up = name.upper()
            h = (gen_dir / f"{name}.h").read_text()
            assert f"#ifndef {up}_H\n#define {up}_H" in h and h.endswith(f"#endif /* {up}_H */\n")
            assert 'extern "C" {' in h
            assert spec.equations in h
            for i, a in enumerate(spec.inputs):
                row = re.search(rf"arg\[{i}\]\s+{a.name}\s+{a.rows}x{a.cols}\s+{a.size}\s+(.*)", h)
                assert row, (name, a.name)
                assert a.units in row.group(1) and a.equation in row.group(1)
                assert a.doc in row.group(1)
                assert re.search(rf"#define {up}_ARG_{a.name.upper()}\s+{i}\b", h)
            for i, a in enumerate(spec.outputs):
                row = re.search(rf"res\[{i}\]\s+{a.name}\s+{a.rows}x{a.cols}\s+{a.size}\s+(.*)", h)
                assert row and a.doc in row.group(1), (name, a.name)
            for key in ("SZ_ARG", "SZ_RES", "SZ_IW", "SZ_W", "N_IN", "N_OUT"):
                assert re.search(rf"#define {up}_{key}\s+\d+", h)
            assert f"int {name}(const {real}** arg, {real}** res, casadi_int* iw, {real}* w," in h
            assert f"int {name}_work(casadi_int *sz_arg" in h
            assert "dense" in h and "column-major" in h


def test_header_extra_is_placed_in_both_headers(gen_dir):
    extra = SPEC_VEC.header_extra.strip("\n")
    for name in ("qs_toy_vec", "qs_toy_vec_f32"):
        h = (gen_dir / f"{name}.h").read_text()
        assert h.count(extra) == 1
        assert h.index(f"#define {name.upper()}_H") < h.index(extra)
        assert h.index(extra) < h.index("/* CasADi entry points */")
    assert "QS_TOY_X_Z" not in (gen_dir / "qs_toy_mat.h").read_text()


def test_float_files_have_no_double(gen_dir):
    for name in C_NAMES[1::2]:
        for ext in ("c", "h"):
            text = (gen_dir / f"{name}.{ext}").read_text()
            code = re.sub(r"/\*.*?\*/", "", text, flags=re.DOTALL)
            assert not re.search(r"\bdouble\b|\bcasadi_real\b", code), name
            for fn in DOUBLE_LIBM:
                assert not re.search(rf"\b{fn}\s*\(", code), (name, fn)
            for lit in re.findall(r"(?<![\w.])(\d+\.\d*(?:e[+-]?\d+)?\w*)", code):
                assert lit.endswith("f"), (name, lit)


# --------------------------------------------------------------------------------------
# compilers and symbols
# --------------------------------------------------------------------------------------


def _compile_all(gen_dir: Path, out: Path, cc: str, extra: list[str]) -> list[Path]:
    objects = []
    for name in C_NAMES:
        flags = FLOAT_FLAGS if name.endswith("_f32") else HOST_FLAGS
        obj = out / f"{name}.o"
        _run([cc, *flags, *extra, "-c", str(gen_dir / f"{name}.c"), "-o", str(obj)])
        objects.append(obj)
    return objects


@pytest.fixture(scope="module")
def host_objects(gen_dir, tmp_path_factory) -> list[Path]:
    out = tmp_path_factory.mktemp("obj")
    return _compile_all(gen_dir, out, "gcc", ["-O2"])


def test_strict_host_compile_also_at_O0(gen_dir, tmp_path):
    _compile_all(gen_dir, tmp_path, "gcc", ["-O0"])


def _defined_globals(nm: str, obj: Path) -> list[str]:
    out = _run([nm, "-g", "--defined-only", str(obj)])
    return [line.split()[-1] for line in out.splitlines() if line.strip()]


def _undefined(nm: str, obj: Path) -> list[str]:
    out = _run([nm, "-u", str(obj)])
    return [line.split()[-1] for line in out.splitlines() if line.strip()]


def test_exported_symbols_have_prefix(host_objects):
    for obj in host_objects:
        symbols = _defined_globals("nm", obj)
        assert f"{obj.stem}" in symbols and f"{obj.stem}_work" in symbols
        bad = [s for s in symbols if not s.startswith("qs_")]
        assert not bad, f"{obj.name} exports {bad}"
        undefined = set(_undefined("nm", obj))
        assert undefined <= DOUBLE_LIBM | {f + "f" for f in DOUBLE_LIBM}, undefined
        assert not {"malloc", "calloc", "free", "realloc"} & undefined


def test_float_objects_call_only_float_libm(host_objects):
    for obj in host_objects:
        if obj.stem.endswith("_f32"):
            assert not set(_undefined("nm", obj)) & DOUBLE_LIBM, obj.name


@pytest.mark.arm
def test_arm_float_objects_have_no_double_arithmetic(gen_dir, tmp_path, require_executable):
    cc = require_executable("arm-none-eabi-gcc", "the Cortex-M4 float-only object check")
    nm = require_executable("arm-none-eabi-nm", "the Cortex-M4 float-only object check")
    for name in C_NAMES[1::2]:
        obj = tmp_path / f"{name}.o"
        _run([cc, *ARM_FLAGS, "-c", str(gen_dir / f"{name}.c"), "-o", str(obj)])
        undefined = set(_undefined(nm, obj))
        soft_double = {s for s in undefined if s.startswith("__aeabi_d") or s == "__aeabi_f2d"}
        assert not soft_double, f"{name}: double-precision helpers {soft_double}"
        assert not undefined & DOUBLE_LIBM, f"{name}: double libm {undefined & DOUBLE_LIBM}"
        assert not [s for s in _defined_globals(nm, obj) if not s.startswith("qs_")]


MAIN_C = r"""
#include <stdio.h>
#include "qs_toy_vec.h"
#include "qs_toy_vec_f32.h"
#include "qs_toy_mat.h"
#include "qs_toy_mat_f32.h"
#include "qs_toy_scalar.h"
#include "qs_toy_scalar_f32.h"

int main(void) {
  const casadi_real x[3] = {0.3, -0.7, 1.1};
  const casadi_real M[9] = {1, 2, 3, 4, 5, 6, 7, 8, 9.5};
  casadi_real y, z, w[3], MM[9];
  const casadi_real* arg[QS_TOY_VEC_SZ_ARG];
  casadi_real* res[QS_TOY_VEC_SZ_RES];
  const float xf[3] = {0.3f, -0.7f, 1.1f};
  const float Mf[9] = {1, 2, 3, 4, 5, 6, 7, 8, 9.5f};
  float yf, zf, wf[3], MMf[9];
  const float* argf[QS_TOY_VEC_F32_SZ_ARG];
  float* resf[QS_TOY_VEC_F32_SZ_RES];
  casadi_int sz_w = -1;
  int i;
  arg[QS_TOY_VEC_ARG_X] = x; arg[QS_TOY_VEC_ARG_M] = M;
  res[QS_TOY_VEC_RES_Y] = &y; res[QS_TOY_VEC_RES_Z] = &z;
  res[QS_TOY_VEC_RES_W] = w; res[QS_TOY_VEC_RES_MM] = MM;
  argf[0] = xf; argf[1] = Mf; resf[0] = &yf; resf[1] = &zf; resf[2] = wf; resf[3] = MMf;
  if (qs_toy_vec(arg, res, 0, 0, 0) || qs_toy_vec_f32(argf, resf, 0, 0, 0)) return 1;
  if (qs_toy_vec_work(0, 0, 0, &sz_w) || sz_w != QS_TOY_VEC_SZ_W) return 2;
  if (qs_toy_mat_n_in() != QS_TOY_MAT_N_IN || qs_toy_scalar_f32_n_out() != 1) return 3;
  if (QS_TOY_X_Z != 2) return 4;
  printf("%.17g %.17g", y, z);
  for (i = 0; i < 3; ++i) printf(" %.17g", w[i]);
  for (i = 0; i < 9; ++i) printf(" %.17g", MM[i]);
  printf("\n%.9g %.9g", (double)yf, (double)zf);
  for (i = 0; i < 3; ++i) printf(" %.9g", (double)wf[i]);
  for (i = 0; i < 9; ++i) printf(" %.9g", (double)MMf[i]);
  printf("\n");
  return 0;
}
"""


def _reference(fun: ca.Function, inputs) -> np.ndarray:
    """Outputs of ``fun`` concatenated column-major (``call`` always returns a list)."""
    outs = fun.call([ca.DM(np.asarray(v, dtype=float)) for v in inputs])
    return np.concatenate([np.ravel(np.array(v), order="F") for v in outs])


def test_both_headers_in_one_translation_unit_and_run(gen_dir, host_objects, tmp_path):
    main = tmp_path / "main.c"
    main.write_text(MAIN_C)
    exe = tmp_path / "main"
    _run(["gcc", *FLOAT_FLAGS, "-O2", "-I", str(gen_dir), str(main), *map(str, host_objects),
          "-lm", "-o", str(exe)])  # fmt: skip
    lines = _run([str(exe)]).splitlines()
    x = np.array([0.3, -0.7, 1.1])
    M = np.array([1, 2, 3, 4, 5, 6, 7, 8, 9.5]).reshape(3, 3, order="F")
    ref = _reference(SPEC_VEC.build(), [x, M])
    np.testing.assert_allclose(np.array(lines[0].split(), float), ref, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(np.array(lines[1].split(), float), ref, rtol=2e-6, atol=1e-6)


def test_headers_are_cxx_safe(gen_dir, host_objects, tmp_path, require_executable):
    cxx = require_executable("g++", "the C++ header check")
    main = tmp_path / "main.cpp"
    lines = MAIN_C.replace("#include <stdio.h>", "#include <cstdio>").split("\n")
    includes = [line for line in lines if line.startswith('#include "')]
    first = lines.index(includes[0])
    lines[first : first + len(includes)] = includes[::-1]  # float headers first this time
    main.write_text("\n".join(lines))
    exe = tmp_path / "main_cpp"
    flags = ["-std=c++11", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]
    objects = [str(o) for o in host_objects]
    _run([cxx, *flags, "-I", str(gen_dir), str(main), *objects, "-lm", "-o", str(exe)])
    assert len(_run([str(exe)]).splitlines()) == 2


# --------------------------------------------------------------------------------------
# numerics through cffi (ABI mode, independent of quadstep.codegen.bindings)
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def shared_lib(gen_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("so")
    so = out / "libtoy.so"
    sources = [str(gen_dir / f"{n}.c") for n in C_NAMES]
    _run(["gcc", "-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", *sources,
          "-lm", "-o", str(so)])  # fmt: skip
    _GEN_DIR_FOR_SIZES[:] = [gen_dir]
    ffi = cffi.FFI()
    for name in C_NAMES:
        t = "float" if name.endswith("_f32") else "double"
        ffi.cdef(f"int {name}(const {t}** arg, {t}** res, long long* iw, {t}* w, int mem);")
    return ffi, ffi.dlopen(str(so))


def _work_sizes(spec, suffix):
    """sz_arg, sz_res, sz_iw, sz_w from the C function's own qs_NAME_work (via its manifest)."""
    manifest = json.loads((_GEN_DIR_FOR_SIZES[0] / "manifest.json").read_text())
    entry = next(f for f in manifest["functions"] if f["name"] == spec.name + suffix)
    return entry["sz_arg"], entry["sz_res"], entry["sz_iw"], entry["sz_w"]


_GEN_DIR_FOR_SIZES: list[Path] = []


def _call_c(ffi, lib, spec, suffix, inputs):
    t = "float" if suffix else "double"
    dtype = np.float32 if suffix else np.float64
    keep = []
    sz_arg, sz_res, sz_iw, sz_w = _work_sizes(spec, suffix)
    arg = ffi.new(f"const {t}*[]", max(sz_arg, len(spec.inputs)))
    for i, v in enumerate(inputs):
        flat = np.ascontiguousarray(np.ravel(v, order="F"), dtype=dtype)
        keep.append(flat)
        arg[i] = ffi.cast(f"{t}*", ffi.from_buffer(flat))
    outs = [np.zeros(a.size, dtype=dtype) for a in spec.outputs]
    res = ffi.new(f"{t}*[]", max(sz_res, len(spec.outputs)))
    for i, o in enumerate(outs):
        res[i] = ffi.cast(f"{t}*", ffi.from_buffer(o))
    iw = ffi.new("long long[]", sz_iw) if sz_iw else ffi.NULL
    w = ffi.new(f"{t}[]", sz_w) if sz_w else ffi.NULL
    assert getattr(lib, spec.name + suffix)(arg, res, iw, w, 0) == 0
    return np.concatenate(outs)


def _random_inputs(spec, rng):
    return [rng.uniform(-2, 2, (a.rows, a.cols)) for a in spec.inputs]


@pytest.mark.parametrize("spec", SPECS, ids=[s.name for s in SPECS])
def test_c_matches_casadi(shared_lib, spec):
    ffi, lib = shared_lib
    fun = spec.build()
    rng = np.random.default_rng(7)
    for trial in range(50):
        inputs = _random_inputs(spec, rng)
        if spec is SPEC_VEC and trial in (0, 1):
            inputs[0][0, 0] = 200.0 if trial == 0 else -200.0  # the +-inf branches
        ref = _reference(fun, inputs)
        got = _call_c(ffi, lib, spec, "", inputs)
        np.testing.assert_allclose(got, ref, rtol=1e-15, atol=1e-15)
        inputs32 = [np.float32(v).astype(np.float64) for v in inputs]
        ref32 = _reference(fun, inputs32)
        got32 = _call_c(ffi, lib, spec, "_f32", inputs32).astype(np.float64)
        np.testing.assert_allclose(got32, ref32, rtol=2e-6, atol=1e-6)
        if spec is SPEC_SCALAR and trial == 0:
            nan_in = [np.array([[2e6]])]
            assert np.isnan(_call_c(ffi, lib, spec, "", nan_in)).all()
            assert np.isnan(_call_c(ffi, lib, spec, "_f32", nan_in)).all()
            assert np.isnan(_reference(fun, nan_in)).all()
        if spec is SPEC_VEC and trial in (0, 1):
            assert np.isinf(got[1]) and np.isinf(got32[1]) and np.sign(got32[1]) == np.sign(ref[1])


def _undocumented(module) -> list[str]:
    import inspect

    missing = []
    for name in module.__all__:
        obj = getattr(module, name)
        targets = [obj] if inspect.isfunction(obj) else []
        if inspect.isclass(obj):
            targets = [m for k, m in vars(obj).items() if inspect.isfunction(m) and k[0] != "_"]
        for fn in targets:
            doc = inspect.getdoc(fn) or ""
            for param in inspect.signature(fn).parameters:
                if param in ("self", "cls"):
                    continue
                if not re.search(rf"^\s*\*{{0,2}}{param}\b.*:", doc, re.MULTILINE):
                    missing.append(f"{fn.__qualname__}({param})")
    return missing


def test_public_api_documents_every_argument():
    assert _undocumented(emit) == []


def test_header_stack_line_counts_the_body_temporaries():
    """The datasheet's "Stack:" figure is the number of distinct temporaries (``aNN``) the
    statement body uses, for every straight-line function of generated/ (counted here from
    the identifiers, not from the declarations the emitter reads)."""
    generated = Path(__file__).resolve().parent.parent / "generated"
    checked = 0
    for header in sorted(generated.glob("qs_*.h")):
        text = header.read_text()
        comment = " ".join(line.lstrip(" *") for line in text.splitlines())
        m = re.search(r"Stack: (\d+) local (?:double|float) temporaries", comment)
        if m is None:
            continue  # the MX qs_vp: its temporaries are in w[]
        source = header.with_suffix(".c").read_text()
        body = source[source.index("static inline int qs_body_casadi_f0") :]
        body = body[: body.index("\n}\n")]
        assert int(m.group(1)) == len(set(re.findall(r"\ba\d+\b", body))), header.name
        checked += 1
    assert checked >= 30


def test_no_generated_constant_is_rounded_twice_to_float():
    """The f32 literals are rounded from the double constant, not from the exact SymPy
    number.  That equals rounding the exact number unless the double lies exactly halfway
    between two floats (a float midpoint has 25 significant bits, so the double nearest a
    number that close to it is the midpoint itself): no double literal of generated/ is one."""
    generated = Path(__file__).resolve().parent.parent / "generated"
    number = re.compile(r"(?<![\w.])(\d+\.\d*(?:[eE][-+]?\d+)?|\d+[eE][-+]?\d+)(?![\w.])")
    seen = set()
    for source in sorted(generated.glob("qs_*.c")):
        if not source.name.endswith("_f32.c"):
            seen |= {float(t) for t in number.findall(source.read_text())}
    assert {1.0, 2.0, 3.0} <= seen  # the literals are found (today: small integers only)
    for d in sorted(seen):
        if d == 0.0 or not np.isfinite(d):
            continue
        f = np.float32(d)
        for a, b in (
            (np.nextafter(f, np.float32(-np.inf)), f),
            (f, np.nextafter(f, np.float32(np.inf))),
        ):
            assert (float(a) + float(b)) / 2 != d, d
