"""The committed generated/ itself: strict builds, symbols, float purity, one translation unit.

tests/emit_test.py proves the emitter on toy specs; this file checks the real output that
users compile into flight code.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
from emit_test import (
    ARM_FLAGS,
    DOUBLE_LIBM,
    FLOAT_FLAGS,
    HOST_FLAGS,
    _defined_globals,
    _run,
    _undefined,
)

GENERATED = Path(__file__).resolve().parent.parent / "generated"
MANIFEST = json.loads((GENERATED / "manifest.json").read_text())
NAMES = [f["name"] for f in MANIFEST["functions"]]

CONTRACT = [
    "qs_controller",
    "qs_filter_step",
    "qs_vp",
    "qs_haptic",
    "qs_master",
    "qs_pspm",
    "qs_dmin",
    "qs_gain_margins",
    "qs_vp_obstacle_active",
    "qs_vp_obstacle",
    "qs_vp_obstacle_support",
    "qs_vp_obstacle_rate",
    "qs_vp_velocity",
    "qs_vp_derivatives",
    "qs_vp_free",
    "qs_filter_transition",
    "qs_filter_apply",
]


def test_every_contract_function_in_both_precisions():
    assert set(NAMES) == set(CONTRACT) | {n + "_f32" for n in CONTRACT}


def test_argument_order_is_the_contract():
    by_name = {f["name"]: f for f in MANIFEST["functions"]}
    expected = {
        "qs_controller": (
            ["x", "xdot", "R", "lam", "xd", "xd_dot", "xd_ddot", "xd_dddot", "w3", "gains"],
            ["lamdot", "w", "v_e"],
        ),
        "qs_filter_step": (
            ["qbar", "qbar_dot", "q", "bp", "dt"],
            ["qbar", "qbar_dot", "qbar_ddot"],
        ),
        "qs_vp": (
            ["p", "qbar", "qbar_dot", "qbar_ddot", "eta", "obstacles"],
            ["pdot", "pddot", "pdddot", "grad_phi", "phi", "hess", "hess_dot"],
        ),
        "qs_haptic": (["xdot", "grad_phi", "eta"], ["y"]),
        "qs_master": (["q", "qdot", "ybar", "B", "K1", "K"], ["tau"]),
        "qs_pspm": (
            ["E_prev", "Dmin_prev", "q_tk", "y_k", "ybar_prev", "K", "E_max"],
            ["ybar", "E", "projected", "discarded"],
        ),
        "qs_dmin": (["B", "q_hi", "q_lo", "T"], ["Dmin"]),
        "qs_gain_margins": (["gains", "eta", "bp", "epsbar"], ["margins"]),
        "qs_vp_obstacle_active": (["p", "obstacle"], ["active", "gap"]),
        "qs_vp_obstacle": (
            ["p", "obstacle", "phi_sum", "grad_phi_sum", "hess_sum"],
            ["phi_sum", "grad_phi_sum", "hess_sum", "rate_radial"],
        ),
        "qs_vp_obstacle_support": (
            ["p", "obstacle", "phi_sum", "grad_phi_sum", "hess_sum"],
            ["phi_sum", "grad_phi_sum", "hess_sum", "rate_radial"],
        ),
        "qs_vp_obstacle_rate": (
            ["hess_dot_pdot_sum", "rate_radial", "pdot"],
            ["hess_dot_pdot_sum"],
        ),
        "qs_vp_free": (
            ["qbar", "qbar_dot", "qbar_ddot", "eta"],
            ["pdot", "pddot", "pdddot"],
        ),
        "qs_filter_transition": (["bp", "dt"], ["transition"]),
        "qs_filter_apply": (["qbar", "qbar_dot", "q", "transition"], ["qbar", "qbar_dot"]),
        "qs_vp_velocity": (["qbar", "eta", "grad_phi"], ["pdot"]),
        "qs_vp_derivatives": (
            ["qbar", "qbar_dot", "qbar_ddot", "eta", "grad_phi", "hess", "hess_dot_pdot"],
            ["pddot", "pdddot"],
        ),
    }
    for name, (ins, outs) in expected.items():
        for variant in (name, name + "_f32"):
            f = by_name[variant]
            assert [a["name"] for a in f["inputs"]] == ins
            assert [a["name"] for a in f["outputs"]] == outs
    vp = by_name["qs_vp"]
    assert (vp["inputs"][5]["rows"], vp["inputs"][5]["cols"]) == (6, 4)
    assert (
        by_name["qs_controller"]["inputs"][2]["rows"],
        by_name["qs_controller"]["inputs"][9]["rows"],
    ) == (3, 7)


def test_banners_name_the_command_that_regenerates_them():
    """Every file says how to regenerate it; qs_vp's with the obstacle count it was
    generated for (its table's columns), so that re-running the command keeps them."""
    vp = next(f for f in MANIFEST["functions"] if f["name"] == "qs_vp")
    columns = next(a["cols"] for a in vp["inputs"] if a["name"] == "obstacles")
    for name in NAMES:
        for ext in (".c", ".h"):
            head = (GENERATED / f"{name}{ext}").read_text()[:800]
            want = (
                f"--obstacles {columns}`"
                if name in ("qs_vp", "qs_vp_f32")
                else "`quadstep generate`"
            )
            assert "DO NOT EDIT BY HAND" in head and want in head, (name, ext)


def test_transition_units_are_in_its_column_major_order():
    """The header's units of exp(A dt), in the column-major order it documents: scaling time
    by a (b' -> b'/a, dt -> a dt) keeps the state's [m, m/s] transfer dimensionless on the
    diagonal and scales T10 [1/s] by 1/a and T01 [s] by a (the closed form of the critically
    damped axis; the header said "-, s, 1/s, -", the row-major order)."""
    header = (GENERATED / "qs_filter_transition.h").read_text()
    row = re.search(r"res\[0\]\s+transition\s+2x2\s+4\s+(.+?)\s+\(12\)", header)
    assert row, "the transition's row of the argument table"
    exponent = {"-": 0, "s": 1, "1/s": -1}
    documented = [exponent[u.strip()] for u in row.group(1).split(",")]

    def column_major(bp: float, h: float) -> list[float]:
        e = math.exp(-bp * h)
        return [e * (1 + bp * h), -(bp**2) * h * e, h * e, e * (1 - bp * h)]

    a = 3.0
    base, scaled = column_major(2.0, 0.1), column_major(2.0 / a, 0.1 * a)
    ratios = [s / b for s, b in zip(scaled, base, strict=True)]
    assert [round(math.log(r) / math.log(a)) for r in ratios] == documented


@pytest.fixture(scope="module")
def host_objects(tmp_path_factory) -> list[Path]:
    out = tmp_path_factory.mktemp("gen_obj")
    objects = []
    for name in NAMES:
        flags = FLOAT_FLAGS if name.endswith("_f32") else HOST_FLAGS
        obj = out / f"{name}.o"
        _run(["gcc", *flags, "-O2", "-c", str(GENERATED / f"{name}.c"), "-o", str(obj)])
        objects.append(obj)
    return objects


def test_host_symbols_prefix_libm_only_no_malloc(host_objects):
    for obj in host_objects:
        exported = _defined_globals("nm", obj)
        assert obj.stem in exported and f"{obj.stem}_work" in exported
        assert not [s for s in exported if not s.startswith("qs_")], obj.name
        undefined = set(_undefined("nm", obj))
        assert undefined <= DOUBLE_LIBM | {f + "f" for f in DOUBLE_LIBM}, (obj.name, undefined)
        assert not {"malloc", "calloc", "realloc", "free"} & undefined
        if obj.stem.endswith("_f32"):
            assert not undefined & DOUBLE_LIBM, obj.name


def test_all_headers_in_one_translation_unit(host_objects, tmp_path):
    includes = "".join(f'#include "{n}.h"\n' for n in NAMES)
    src = tmp_path / "all.c"
    src.write_text(includes + "int main(void) { return QS_GAIN_MARGIN_COUNT == 15 ? 0 : 1; }\n")
    exe = tmp_path / "all"
    _run(
        [
            "gcc",
            *FLOAT_FLAGS,
            f"-I{GENERATED}",
            str(src),
            *map(str, host_objects),
            "-lm",
            "-o",
            str(exe),
        ]
    )
    _run([str(exe)])


@pytest.mark.arm
def test_cortex_m4f_float_objects_use_no_double(tmp_path, require_executable):
    cc = require_executable("arm-none-eabi-gcc", "the Cortex-M4F float-only check of generated/")
    nm = require_executable("arm-none-eabi-nm", "the Cortex-M4F float-only check of generated/")
    for name in [n for n in NAMES if n.endswith("_f32")]:
        obj = tmp_path / f"{name}.o"
        _run([cc, *ARM_FLAGS, "-c", str(GENERATED / f"{name}.c"), "-o", str(obj)])
        undefined = set(_undefined(nm, obj))
        assert not {s for s in undefined if s.startswith("__aeabi_d") or s == "__aeabi_f2d"}
        assert not undefined & DOUBLE_LIBM, (name, undefined & DOUBLE_LIBM)
        assert not [s for s in _defined_globals(nm, obj) if not s.startswith("qs_")]


NULL_CONVENTION_C = r"""
#include <stdio.h>
#include <string.h>
#include "qs_controller.h"
#include "qs_controller_f32.h"

/* CasADi's convention, kept by emit.resolve_null_arguments: a NULL input reads as zeros and a
   NULL output is not written. */
int main(void) {
  double x[3] = {0.1, -0.2, 0.3}, xd[3] = {0.2, 0.1, -0.1}, R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  double lam = 5.0, zero3[3] = {0, 0, 0}, zero1 = 0.0;
  double gains[7] = {0.5, 9.81, 2, 2, 10, 6, 2};
  double lamdot_a, w_a[3], ve_a[3], lamdot_b, w_b[3], lamdot_c, ve_c[3];
  const double* arg_a[10] = {x, zero3, R, &lam, xd, zero3, zero3, zero3, &zero1, gains};
  const double* arg_b[10] = {x, NULL, R, &lam, xd, NULL, NULL, NULL, NULL, gains};
  double* res_a[3] = {&lamdot_a, w_a, ve_a};
  double* res_b[3] = {&lamdot_b, w_b, NULL};  /* the last output skipped */
  double* res_c[3] = {&lamdot_c, NULL, ve_c}; /* a middle one: the others keep their slots */
  double* res_none[3] = {NULL, NULL, NULL};
  if (qs_controller(arg_a, res_a, 0, 0, 0) || qs_controller(arg_b, res_b, 0, 0, 0)) return 1;
  if (memcmp(&lamdot_a, &lamdot_b, sizeof lamdot_a) || memcmp(w_a, w_b, sizeof w_a)) return 2;
  if (qs_controller(arg_b, res_c, 0, 0, 0) || qs_controller(arg_b, res_none, 0, 0, 0)) return 3;
  if (memcmp(&lamdot_a, &lamdot_c, sizeof lamdot_a) || memcmp(ve_a, ve_c, sizeof ve_a)) return 4;
  puts("null convention ok");
  return 0;
}
"""


def _build_and_run(source: str, name: str, host_objects, tmp_path) -> str:
    """Compile ``source`` against the generated host objects, run it, return its stdout."""
    src = tmp_path / f"{name}.c"
    src.write_text(source)
    exe = tmp_path / name
    cmd = ["gcc", *HOST_FLAGS, f"-I{GENERATED}", str(src), *map(str, host_objects)]
    _run([*cmd, "-lm", "-o", str(exe)])
    return _run([str(exe)])


def test_casadi_null_argument_convention_is_kept(host_objects, tmp_path):
    assert "null convention ok" in _build_and_run(NULL_CONVENTION_C, "null", host_objects, tmp_path)


DIRECT_C = r"""
#include <stdio.h>
#include <string.h>
#include "qs_controller.h"
#include "qs_controller_f32.h"
#include "qs_vp_obstacle_f32.h"

/* NAME_direct (one pointer per argument) runs the same statements as NAME (pointer arrays). */
int main(void) {
  double x[3] = {0.1, -0.2, 0.3}, xdot[3] = {0.3, 0.2, -0.4}, R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  double xd[3] = {0.2, 0.1, -0.1}, xd1[3] = {0.5, -0.1, 0.2}, xd2[3] = {-0.3, 0.2, 0.1};
  double xd3[3] = {0.1, 0.4, -0.2}, lam = 5.0, w3 = 0.25;
  double gains[7] = {0.5, 9.81, 2, 2, 10, 6, 2};
  double lamdot_a, w_a[3], ve_a[3], lamdot_b, w_b[3], ve_b[3];
  const double* arg[10] = {x, xdot, R, &lam, xd, xd1, xd2, xd3, &w3, gains};
  double* res[3] = {&lamdot_a, w_a, ve_a};
  float p[3] = {0.9f, 0.2f, -0.1f}, ob[6] = {0.1f, 0.0f, 0.0f, 0.4f, 1.5f, 0.8f};
  float phi0 = 0.25f, g0[3] = {0.1f, -0.2f, 0.3f}, h0[9] = {1, 2, 3, 4, 5, 6, 7, 8, 9};
  float phi_a, g_a[3], h_a[9], r_a[5], phi_b, g_b[3], h_b[9], r_b[5];
  const float* farg[5] = {p, ob, &phi0, g0, h0};
  float* fres[4] = {&phi_a, g_a, h_a, r_a};
  if (qs_controller(arg, res, 0, 0, 0)) return 1;
  if (qs_controller_direct(x, xdot, R, &lam, xd, xd1, xd2, xd3, &w3, gains, &lamdot_b, w_b, ve_b))
    return 1;
  if (memcmp(&lamdot_a, &lamdot_b, sizeof lamdot_a) || memcmp(w_a, w_b, sizeof w_a) ||
      memcmp(ve_a, ve_b, sizeof ve_a))
    return 2;
  if (qs_vp_obstacle_f32(farg, fres, 0, 0, 0)) return 1;
  if (qs_vp_obstacle_f32_direct(p, ob, &phi0, g0, h0, &phi_b, g_b, h_b, r_b)) return 1;
  if (memcmp(&phi_a, &phi_b, sizeof phi_a) || memcmp(g_a, g_b, sizeof g_a) ||
      memcmp(h_a, h_b, sizeof h_a) || memcmp(r_a, r_b, sizeof r_a))
    return 3;
  if (!(phi_a > phi0)) return 4; /* the VP is inside r_out: a term was added */
  puts("direct ok");
  return 0;
}
"""


def test_direct_entry_points_compute_what_the_array_api_computes(host_objects, tmp_path):
    assert "direct ok" in _build_and_run(DIRECT_C, "direct", host_objects, tmp_path)


def _casadi_names(source: str, fname: str, kind: str) -> list[str]:
    """The argument names of CasADi's ``fname_name_in/out`` switch in a generated source."""
    body = re.search(rf"{fname}_name_{kind}\(casadi_int i\) \{{(.*?)\n\}}", source, re.S)
    assert body is not None, (fname, kind)
    return re.findall(r'case \d+: return "(\w+)";', body.group(1))


def test_direct_entry_point_declared_with_the_documented_arguments():
    """Every straight-line function has NAME_direct(inputs..., outputs..._out) in its header,
    in the order of CasADi's own argument list (its name_in/name_out in the .c file, the
    index order of the definition's qs_in<i>/qs_out<i>) and of the manifest; qs_vp (an MX
    function with work arrays) has none."""
    for f in MANIFEST["functions"]:
        name = f["name"]
        header = (GENERATED / f"{name}.h").read_text()
        source = (GENERATED / f"{name}.c").read_text()
        m = re.search(rf"int {name}_direct\(([^)]*)\);", header)
        if name in ("qs_vp", "qs_vp_f32"):
            assert m is None and f"{name}_direct" not in source
            continue
        assert m is not None, name
        declared = [p.split("*")[-1].strip() for p in m.group(1).split(",")]
        ins, outs = _casadi_names(source, name, "in"), _casadi_names(source, name, "out")
        assert declared == ins + [o + "_out" for o in outs], name
        assert ins == [a["name"] for a in f["inputs"]], name
        assert outs == [a["name"] for a in f["outputs"]], name
        definition = re.search(rf"int {name}_direct\(([^)]*)\) \{{", source)
        assert definition is not None, name
        params = [p.split("*")[-1].strip() for p in definition.group(1).split(",")]
        assert params == [f"qs_in{i}" for i in range(len(ins))] + [
            f"qs_out{i}" for i in range(len(outs))
        ], name
