"""C generation for the ``qs_*`` functions: CasADi's code generator plus a post-pass.

For every :class:`~quadstep.codegen.spec.FunctionSpec` four files are written into the
output directory (normally ``generated/``)::

    qs_NAME.c      qs_NAME.h        double precision (casadi_real = double)
    qs_NAME_f32.c  qs_NAME_f32.h    single precision (every real is float)

plus ``manifest.json`` (machine-readable shapes and work sizes, the only thing
:mod:`quadstep.codegen.bindings` reads besides the C files) and ``README.md``.

The pipeline is

1. ``spec.build()`` gives a ``casadi.Function``; it is checked against the spec (names,
   shapes, dense inputs), MX functions keep their call structure, outputs are densified, and the
   expression is wrapped into one Function per precision named ``qs_NAME`` and
   ``qs_NAME_f32`` (the C symbol is the Function name).
2. ``casadi.CodeGenerator`` writes the C source with the options in :func:`casadi_options`.
3. :func:`postprocess` -- a deterministic, token-based pass owned by this module -- swaps
   CasADi's banner for ours, keeps only the C99 branch of CasADi's compatibility
   ``#if``\\ s, includes the function's own header, marks unused parameters ``(void)``
   and, for the float variant, replaces ``casadi_real`` by ``float``, prints every
   floating literal as the nearest single-precision value (``0.1f``) and calls the float
   libm functions (``sqrtf``, ``powf``, ...).  It refuses constants that do not fit a
   normal float and calls that C99 does not provide (CasADi prints ``erfinv(x)``).
4. The header is written from a template (``_render_header``): banner, guards,
   ``extern "C"``, a datasheet comment documenting every argument, ``#define`` constants
   for the work sizes and argument indices, and CasADi's prototypes.

Output is a pure function of the specs, the CasADi/SymPy versions and
:class:`EmitConfig`: no timestamps, no absolute paths, byte-for-byte reproducible.

Notes
-----
CasADi quirks handled here:

* ``Function.sz_w()`` is the size of the virtual machine's work vector, not that of the
  generated code: with ``avoid_stack=False`` the C code keeps temporaries in locals and
  its ``_work`` function reports ``sz_w = 0``.  The sizes written to headers and the
  manifest are parsed from the generated ``_work`` function.
* Helpers such as ``casadi_sq``/``casadi_fmin`` have external linkage unless
  ``static_aux`` is set; ``qs_NAME_casadi_version`` and friends are named after the
  *file*, not the function, so the file is named like the function.
* ``unroll_args`` collides with an output named ``w`` (the work pointer); not used.
* An input and an output may not share a name unless ``allow_duplicate_io_names`` is
  set (a filter state in and out); the per-precision Functions set it.
* CasADi prints ``erfinv(x)`` although C99 has no such function; refused with a message.
* The ``prefix`` option only renames the static helpers; exported symbols are the
  Function name plus CasADi's suffixes, hence the ``qs_`` names.
* Infinity and NaN are printed as ``casadi_inf``/``casadi_nan``, defined from the
  ``infinity``/``nan`` options; for the double variant these are explicit casts of the
  float-typed C99 macros ``INFINITY``/``NAN``.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import tempfile
import textwrap
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import NamedTuple

import casadi
import numpy as np
import sympy
from quadstep.codegen.spec import Arg, FunctionSpec

__all__ = [
    "DOUBLE",
    "FLOAT",
    "EmitConfig",
    "EmitError",
    "Token",
    "Variant",
    "casadi_options",
    "check",
    "format_float32_literal",
    "generate",
    "postprocess",
    "render",
    "tokenize",
]

GENERATOR = "quadstep.codegen.emit"
"""Name written into every banner; also how stale generated files are recognised."""

MANIFEST = "manifest.json"
README = "README.md"

# C99 <math.h> functions that have a float twin named with an ``f`` suffix.
_C99_MATH = frozenset(
    """acos acosh asin asinh atan atan2 atanh cbrt ceil copysign cos cosh erf erfc exp exp2
    expm1 fabs fdim floor fma fmax fmin fmod frexp hypot ilogb ldexp lgamma llrint llround
    log log10 log1p log2 logb lrint lround modf nearbyint nextafter pow remainder remquo
    rint round scalbln scalbn sin sinh sqrt tan tanh tgamma trunc""".split()
)
# Names CasADi may print as calls although C99 has no such function.
_NOT_C99 = frozenset({"erfinv", "casadi_erfinv"})


class EmitError(ValueError):
    """A spec or a generated expression cannot be turned into the promised C code."""


# --------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Variant:
    """One precision of the generated C code.

    Parameters
    ----------
    suffix : str
        Appended to the function name: ``""`` or ``"_f32"``.
    real : str
        C type of every real: ``"double"`` or ``"float"``.
    infinity, nan : str
        C expressions CasADi's ``casadi_inf``/``casadi_nan`` are defined as.
    """

    suffix: str
    real: str
    infinity: str
    nan: str

    @property
    def is_float(self) -> bool:
        """Whether this is the single-precision variant."""
        return self.real == "float"


DOUBLE = Variant(suffix="", real="double", infinity="((double)INFINITY)", nan="((double)NAN)")
"""Double precision; ``casadi_real`` stays a macro for ``double``."""

FLOAT = Variant(suffix="_f32", real="float", infinity="INFINITY", nan="NAN")
"""Single precision; ``casadi_real`` is replaced by ``float`` everywhere."""

VARIANTS: tuple[Variant, ...] = (DOUBLE, FLOAT)


@dataclass(frozen=True)
class EmitConfig:
    """Options of the C backend.

    Parameters
    ----------
    casadi_int : str
        C type of ``casadi_int``.  It is shared by every generated header (guarded by
        ``#ifndef casadi_int``), so it is one choice for all functions and both precisions.
        CasADi's default ``long long int`` keeps the double files loadable by
        ``casadi.external``.
    avoid_stack : bool
        ``False``: temporaries are C locals (``sz_w = 0``, best code).  ``True``: they live
        in the caller's ``w`` array, so stack use does not grow with the expression.
    max_declarations_per_line : int
        Layout of the local declarations.
    """

    casadi_int: str = "long long int"
    avoid_stack: bool = False
    max_declarations_per_line: int = 12


def casadi_options(variant: Variant, config: EmitConfig) -> dict[str, object]:
    """Options passed to ``casadi.CodeGenerator``.

    Parameters
    ----------
    variant : Variant
        Precision being generated.
    config : EmitConfig
        Backend options.

    Returns
    -------
    dict
        The option dictionary; see :mod:`quadstep.codegen.emit` for why each is set.
    """
    return {
        "with_header": True,  # only its prototypes are used, see _render_header
        "with_export": False,  # no CASADI_SYMBOL_EXPORT / dllexport machinery
        "with_import": False,
        "with_mem": False,  # no alloc_mem/init_mem: no malloc, nothing to initialise
        "static_aux": True,  # casadi_sq, casadi_fmin, ... get internal linkage
        "main": False,
        "mex": False,
        "cpp": False,
        "include_math": True,
        "codegen_scalars": False,
        "force_canonical": False,  # dense sparsity in CasADi's compact {nrow, ncol, 1}
        "avoid_stack": config.avoid_stack,
        "casadi_real": variant.real,
        "casadi_int": config.casadi_int,
        "infinity": variant.infinity,
        "nan": variant.nan,
        "indent": 2,
        "max_declarations_per_line": config.max_declarations_per_line,
        "verbose": False,
    }


# --------------------------------------------------------------------------------------
# lexer and printer
# --------------------------------------------------------------------------------------


class Token(NamedTuple):
    """One lexical token of C source; concatenating the texts gives the source back.

    ``kind`` is one of ``"comment"``, ``"string"``, ``"pp"`` (a whole preprocessor
    directive), ``"number"``, ``"ident"``, ``"ws"`` or ``"punct"``.
    """

    kind: str
    text: str


_TOKEN_RE = re.compile(
    r"""
    (?P<comment>/\*.*?\*/|//[^\n]*)
  | (?P<string>"(?:\\.|[^"\\\n])*"|'(?:\\.|[^'\\\n])*')
  | (?P<pp>(?:(?<=\n)|(?<=\A))[ \t]*\#(?:\\\n|[^\n])*)
  | (?P<number>\.?[0-9](?:[eEpP][+-]|[0-9A-Za-z_.])*)
  | (?P<ident>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<ws>\s+)
  | (?P<punct>.)
    """,
    re.VERBOSE | re.DOTALL,
)


def tokenize(code: str) -> list[Token]:
    """Split C source into tokens (lossless).

    Parameters
    ----------
    code : str
        C source.

    Returns
    -------
    list of Token
        ``"".join(t.text for t in tokens) == code``.

    Examples
    --------
    >>> [t.text for t in tokenize("a=1.5*sqrt(b);") if t.kind != "ws"]
    ['a', '=', '1.5', '*', 'sqrt', '(', 'b', ')', ';']
    """
    tokens = []
    for m in _TOKEN_RE.finditer(code):
        kind = m.lastgroup
        assert kind is not None
        tokens.append(Token(kind, m.group()))
    return tokens


def _is_float_literal(text: str) -> bool:
    low = text.lower()
    if low.startswith("0x"):
        return False
    return "." in low or "e" in low


def format_float32_literal(value: float) -> str:
    """Print ``value`` rounded to single precision as the shortest exact C float literal.

    The literal has the fewest significant digits that a C compiler converts back to
    exactly ``numpy.float32(value)`` (checked in exact rational arithmetic, so the
    result does not depend on double rounding) and carries the ``f`` suffix.

    Parameters
    ----------
    value : float
        The double-precision constant printed by CasADi.

    Returns
    -------
    str
        E.g. ``"0.1f"``, ``"1.5f"``, ``"2.0f"``, ``"1.0e-7f"``.

    Raises
    ------
    EmitError
        If the value is not finite, overflows single precision or is non-zero but
        rounds to zero or to a subnormal float.

    Examples
    --------
    >>> format_float32_literal(0.1), format_float32_literal(2.0), format_float32_literal(-1e-7)
    ('0.1f', '2.0f', '-1.0e-7f')
    """
    if not math.isfinite(value):
        raise EmitError(f"constant {value!r} is not finite; CasADi prints inf/nan as macros")
    with np.errstate(over="ignore"):
        v32 = np.float32(value)
    if not np.isfinite(v32):
        raise EmitError(
            f"constant {value!r} overflows single precision (max {np.finfo(np.float32).max})"
        )
    tiny = float(np.finfo(np.float32).tiny)
    if value != 0.0 and abs(float(v32)) < tiny:
        raise EmitError(
            f"constant {value!r} is below the smallest normal float {tiny!r} "
            "and would flush to zero or lose precision"
        )
    sign = "-" if math.copysign(1.0, float(v32)) < 0 else ""
    a32 = np.abs(v32)
    x = float(a32)
    if x == 0.0:
        return sign + "0.0f"
    lo = float(np.nextafter(a32, np.float32(0.0)))
    with np.errstate(over="ignore"):
        hi_f = np.nextafter(a32, np.float32(np.inf))
    hi = float(hi_f) if np.isfinite(hi_f) else x + (x - lo)
    fx = Fraction(x)
    mid_lo = (fx + Fraction(lo)) / 2
    mid_hi = (fx + Fraction(hi)) / 2
    even = int(a32.view(np.uint32)) % 2 == 0
    text = f"{x:.8e}"
    for digits in range(1, 10):
        candidate = f"{x:.{digits - 1}e}"
        q = Fraction(candidate)
        if mid_lo < q < mid_hi or (even and q in (mid_lo, mid_hi)):
            text = candidate
            break
    mantissa, exp_text = text.split("e")
    exponent = int(exp_text)
    ds = mantissa.replace(".", "")
    if -5 <= exponent < 8:
        if exponent >= 0:
            int_part = ds[: exponent + 1].ljust(exponent + 1, "0")
            frac = ds[exponent + 1 :] or "0"
        else:
            int_part, frac = "0", "0" * (-exponent - 1) + ds
        body = f"{int_part}.{frac}"
    else:
        body = f"{ds[0]}.{ds[1:] or '0'}e{exponent}"
    return f"{sign}{body}f"


# --------------------------------------------------------------------------------------
# post-pass
# --------------------------------------------------------------------------------------


def _replace_banner(code: str, banner: str) -> str:
    stripped = code.lstrip()
    if stripped.startswith("/*"):
        end = stripped.index("*/") + 2
        stripped = stripped[end:].lstrip("\n")
    return banner + "\n" + stripped


_PRE_C99_IF = "#if __STDC_VERSION__ < 199901L"
_PRE_C99_COMMENT = "/* Pre-c99 compatibility */"


def _keep_c99_branches(code: str) -> str:
    """Resolve CasADi's ``#if __STDC_VERSION__ < 199901L`` blocks to their C99 branch."""
    out: list[str] = []
    lines = code.split("\n")
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.strip() != _PRE_C99_IF:
            out.append(line)
            i += 1
            continue
        if out and out[-1].strip() == _PRE_C99_COMMENT:
            out.pop()
        depth, keep, i = 0, False, i + 1
        while i < len(lines):
            s = lines[i].strip()
            if s.startswith(("#if", "#ifdef", "#ifndef")):
                depth += 1
            elif s.startswith("#endif"):
                if depth == 0:
                    break
                depth -= 1
            elif s.startswith("#else") and depth == 0:
                keep = True
                i += 1
                continue
            elif s.startswith("#elif") and depth == 0:
                raise EmitError("unexpected #elif in a CasADi pre-C99 compatibility block")
            if keep:
                out.append(lines[i])
            i += 1
        else:
            raise EmitError("unterminated CasADi pre-C99 compatibility block")
        i += 1  # the closing #endif
    return "\n".join(out)


def _remove_real_define(code: str, real: str) -> str:
    block = f"#ifndef casadi_real\n#define casadi_real {real}\n#endif\n"
    if block not in code:
        raise EmitError("CasADi's casadi_real definition block was not found")
    return code.replace(block, "", 1)


def _add_own_include(code: str, header: str) -> str:
    anchor = "#include <math.h>\n"
    if anchor not in code:
        raise EmitError("CasADi output lacks #include <math.h>")
    return code.replace(anchor, f'{anchor}#include "{header}"\n', 1)


def _next_significant(tokens: Sequence[Token], i: int) -> Token | None:
    for tok in tokens[i:]:
        if tok.kind not in ("ws", "comment"):
            return tok
    return None


def float_math_macro(name: str) -> str:
    """The macro a float variant calls for the C99 function ``name``: ``sqrt`` -> ``QS_SQRTF``.

    Each defaults to the float libm function (``sqrtf``); a runtime that needs bit-identical
    results across targets defines ``QS_MATH_F32_HEADER`` (a header defining the macros) when
    compiling the generated file -- firmware_c does, with its portable implementations.
    """
    return f"QS_{name.upper()}F"


def _float_math_hooks(tokens: Sequence[Token]) -> str:
    used = sorted(
        {
            t.text
            for t in tokens
            if t.kind == "ident"
            and t.text.startswith("QS_")
            and t.text.endswith("F")
            and t.text[3:-1].lower() in _C99_MATH
        }
    )
    if not used:
        return ""
    lines = [
        "/* Float math: libm by default; define QS_MATH_F32_HEADER to supply replacements */",
        "#ifdef QS_MATH_F32_HEADER",
        "#include QS_MATH_F32_HEADER",
        "#endif",
    ]
    for macro in used:
        lines += [f"#ifndef {macro}", f"#define {macro} {macro[3:-1].lower()}f", "#endif"]
    return "\n".join(lines) + "\n"


def _float_tokens(tokens: list[Token], where: str) -> list[Token]:
    out = []
    for i, tok in enumerate(tokens):
        if tok.kind == "ident":
            if tok.text == "casadi_real":
                tok = Token("ident", "float")
            elif tok.text in _C99_MATH:
                nxt = _next_significant(tokens, i + 1)
                if nxt is not None and nxt.text == "(":
                    tok = Token("ident", float_math_macro(tok.text))
        elif tok.kind == "number" and _is_float_literal(tok.text):
            text = tok.text
            if text[-1] in "fF":
                pass
            elif text[-1] in "lL":
                raise EmitError(f"{where}: long double literal {text} in generated code")
            else:
                try:
                    tok = Token("number", format_float32_literal(float(text)))
                except EmitError as exc:
                    raise EmitError(f"{where}: {exc}") from None
        out.append(tok)
    return out


def _matching(tokens: Sequence[Token], i: int, open_: str, close: str, step: int) -> int:
    depth = 0
    j = i
    while 0 <= j < len(tokens):
        if tokens[j].text == open_:
            depth += 1
        elif tokens[j].text == close:
            depth -= 1
            if depth == 0:
                return j
        j += step
    raise EmitError(f"unbalanced {open_}{close} in generated code")


def _void_unused_parameters(tokens: list[Token]) -> list[Token]:
    """Insert ``(void)p;`` for every unused parameter of every function definition."""
    out = list(tokens)
    insertions: list[tuple[int, list[str]]] = []
    i = 0
    while i < len(out):
        tok = out[i]
        if tok.text == "{":
            j = i - 1
            while j >= 0 and out[j].kind in ("ws", "comment"):
                j -= 1
            if j >= 0 and out[j].text == ")":  # a function body (not extern "C" { or = {)
                end = _matching(out, i, "{", "}", 1)
                start = _matching(out, j, ")", "(", -1)
                params = _parameter_names(out[start + 1 : j])
                used = {t.text for t in out[i + 1 : end] if t.kind == "ident"}
                unused = [p for p in params if p not in used]
                if unused:
                    insertions.append((i + 1, unused))
                i = end + 1
                continue
        i += 1
    for pos, names in reversed(insertions):
        out[pos:pos] = [Token("ws", "".join(f"\n  (void){n};" for n in names))]
    return out


def _parameter_names(tokens: Sequence[Token]) -> list[str]:
    names: list[str] = []
    current: list[Token] = []
    for tok in [*tokens, Token("punct", ",")]:
        if tok.text == ",":
            idents = [t.text for t in current if t.kind == "ident"]
            if idents and idents != ["void"]:
                names.append(idents[-1])
            current = []
        else:
            current.append(tok)
    return names


def _check_clean(tokens: Sequence[Token], variant: Variant, where: str) -> None:
    for i, tok in enumerate(tokens):
        if tok.kind != "ident":
            continue
        nxt = _next_significant(tokens, i + 1)
        is_call = nxt is not None and nxt.text == "("
        if tok.text in _NOT_C99 and is_call:
            raise EmitError(
                f"{where}: CasADi printed a call to {tok.text}(), which C99 <math.h> lacks; "
                "rewrite the expression without it"
            )
        if variant.is_float:
            if tok.text == "double":
                raise EmitError(f"{where}: 'double' survived the float post-pass")
            if tok.text in _C99_MATH and is_call:
                raise EmitError(f"{where}: double libm call {tok.text}() in float code")
    if variant.is_float:
        for tok in tokens:
            if tok.kind == "number" and _is_float_literal(tok.text) and tok.text[-1] not in "fF":
                raise EmitError(f"{where}: double literal {tok.text} in float code")


_ARG_READ = re.compile(r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0")
_RES_WRITE = re.compile(r"if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=")
_BODY_START = re.compile(
    r"static int (casadi_f\d+)\(const casadi_real\*\* arg, casadi_real\*\* res, "
    r"casadi_int\* iw, casadi_real\* w, int mem\) \{\n"
)


_NOT_DIRECT = re.compile(r"\b(arg|res|w|iw|mem)\b")


def _entry_calls_f0(code: str, name: str) -> bool:
    pattern = (
        rf"int {re.escape(name)}\(const casadi_real\*\* arg, casadi_real\*\* res, "
        r"casadi_int\* iw, casadi_real\* w, int mem\)\s*\{\s*"
        r"return casadi_f0\(arg, res, iw, w, mem\);"
    )
    return re.search(pattern, code) is not None


def _direct_split(fname: str, body: str, direct: tuple[str, int, int], sink: int) -> str | None:
    """``body`` as a pointer-per-argument function ``NAME_direct`` plus a ``fname`` wrapper
    that resolves the NULL convention and calls it, or None if the body needs more than its
    arguments (w[], iw[], calls into arg[]/res[])."""
    name, n_in, n_out = direct
    if _NOT_DIRECT.search(body):
        return None
    params = [f"const casadi_real* qs_in{i}" for i in range(n_in)]
    params += [f"casadi_real* qs_out{i}" for i in range(n_out)]
    names = [f"qs_in{i}" for i in range(n_in)] + [f"qs_out{i}" for i in range(n_out)]
    zeros = f"qs_zeros_{fname}"
    call = [f"arg[{i}] ? arg[{i}] : {zeros}" for i in range(n_in)]
    call += [f"res[{i}] ? res[{i}] : qs_sink" for i in range(n_out)]
    body_fn = f"qs_body_{fname}"
    # The statements once, inlined into both entry points (each keeps the cost of a single
    # call; an image that links one of them gets one copy, with -ffunction-sections).
    return (
        "#if defined(__GNUC__)\n"
        f"static inline __attribute__((always_inline)) int {body_fn}({', '.join(params)});\n"
        "#endif\n"
        f"static inline int {body_fn}({', '.join(params)}) {{\n{body}\n}}\n\n"
        f"int {name}_direct({', '.join(params)}) {{\n"
        f"  return {body_fn}({', '.join(names)});\n}}\n\n"
        f"static int {fname}(const casadi_real** arg, casadi_real** res, casadi_int* iw, "
        "casadi_real* w, int mem) {\n"
        "  /* NULL input = zeros, NULL output = not written (CasADi's convention); NULL */\n"
        "  /* outputs share one sink: the statements write outputs, never read them. */\n"
        f"  casadi_real qs_sink[{sink}];\n"
        f"  return {body_fn}({', '.join(call)});"
    )


def resolve_null_arguments(code: str, direct: tuple[str, int, int] | None = None) -> str:
    """Resolve CasADi's NULL-argument convention once per argument instead of per element.

    CasADi reads every input element as ``arg[i]? arg[i][j] : 0`` and guards every output
    element with ``if (res[i]!=0)``: a compare and branch per scalar.  This pass keeps the
    convention exactly (a NULL input reads as zeros, a NULL output is not written) but decides
    it once per argument: ``qs_in_i = arg[i] ? arg[i] : zeros`` (a static const zero array)
    and ``qs_out_i = res[i] ? res[i] : sink`` (a local scratch array), then reads and writes
    plain ``qs_in_i[j]``, ``qs_out_i[j]``.  Only straight-line SX bodies are rewritten.

    With ``direct = (name, n_in, n_out)``, the body of ``casadi_f0`` (when it uses nothing but
    its arguments) becomes ``int name_direct(in_0, ..., in_{n_in-1}, out_0, ...)``, one
    pointer per argument and no NULL convention, and ``casadi_f0`` resolves the convention
    and calls it: same statements, so bit for bit the same results, without the pointer
    arrays for a caller that has every argument.

    Parameters
    ----------
    code : str
        C source from CasADi (before the float conversion).
    direct : tuple of (str, int, int), optional
        Name, number of inputs and outputs of the function, to split out ``name_direct``.

    Returns
    -------
    str
        The source with those bodies rewritten.
    """
    out: list[str] = []
    pos = 0
    for match in _BODY_START.finditer(code):
        end = code.index("\n}\n", match.end())
        body = code[match.end() : end]
        reads = [(int(i), int(j)) for i, j in _ARG_READ.findall(body)]
        writes = [(int(i), int(j)) for i, j in _RES_WRITE.findall(body)]
        if not reads and not writes:
            continue
        fname = match.group(1)
        body = _ARG_READ.sub(lambda m: f"qs_in{m.group(1)}[{m.group(2)}]", body)
        body = _RES_WRITE.sub(lambda m: f"qs_out{m.group(1)}[{m.group(2)}]=", body)
        prologue = [
            "  /* NULL input = zeros, NULL output = not written (CasADi's convention), */",
            "  /* resolved once per argument. */",
        ]
        zeros = f"qs_zeros_{fname}"
        sink = max((j for _, j in writes), default=0) + 1  # scratch for NULL outputs
        if reads:
            for i in sorted({i for i, _ in reads}):
                prologue.append(f"  const casadi_real* qs_in{i} = arg[{i}] ? arg[{i}] : {zeros};")
        if writes:
            prologue.append(f"  casadi_real qs_sink[{sink}];")
            for i in sorted({i for i, _ in writes}):
                prologue.append(f"  casadi_real* qs_out{i} = res[{i}] ? res[{i}] : qs_sink;")
        split = None
        # Only the body behind the public entry point (CasADi's `int NAME(...) { return
        # casadi_f0(...); }`), so the split's arity is the function's.
        if direct is not None and fname == "casadi_f0" and _entry_calls_f0(code, direct[0]):
            split = _direct_split(fname, body, direct, sink)
        out.append(code[pos : match.start()])
        if reads or split is not None:
            size = max((j for _, j in reads), default=0) + 1
            out.append(f"static const casadi_real {zeros}[{size}] = {{0}};\n\n")
        if split is not None:
            out.append(split)
        else:
            out.append(code[match.start() : match.end()])
            out.append("\n".join(prologue) + "\n")
            out.append(body)
        pos = end
    out.append(code[pos:])
    return "".join(out)


def postprocess(
    code: str,
    *,
    variant: Variant,
    header: str,
    banner: str,
    direct: tuple[str, int, int] | None = None,
) -> str:
    """Deterministic post-pass over one CasADi-generated C source.

    Parameters
    ----------
    code : str
        Source written by ``casadi.CodeGenerator`` with :func:`casadi_options`.
    variant : Variant
        :data:`DOUBLE` or :data:`FLOAT`.
    header : str
        File name of the function's own header, ``#include``\\ d after ``<math.h>`` so
        the compiler checks the definitions against the documented prototypes.
    banner : str
        C comment that replaces CasADi's leading comment.
    direct : tuple of (str, int, int), optional
        Passed to :func:`resolve_null_arguments` (the ``name_direct`` entry point).

    Returns
    -------
    str
        The final source (trailing whitespace stripped, one trailing newline).

    Raises
    ------
    EmitError
        If the source does not have the expected CasADi structure, or the float variant
        would contain constants that do not fit a normal float, or C99 lacks a called
        function.
    """
    code = _replace_banner(code, banner)
    code = _keep_c99_branches(code)
    if variant.is_float:
        code = _remove_real_define(code, variant.real)
    code = _add_own_include(code, header)
    code = resolve_null_arguments(code, direct)
    tokens = tokenize(code)
    if variant.is_float:
        tokens = _float_tokens(tokens, header)
    tokens = _void_unused_parameters(tokens)
    _check_clean(tokens, variant, header)
    code = "".join(t.text for t in tokens)
    if variant.is_float:
        own = f'#include "{header}"\n'
        code = code.replace(own, own + _float_math_hooks(tokens), 1)
    lines = [line.rstrip() for line in code.split("\n")]
    code = "\n".join(lines).strip("\n") + "\n"
    return re.sub(r"\n{3,}", "\n\n", code)


# --------------------------------------------------------------------------------------
# CasADi interface
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Generated:
    """What CasADi produced for one function and precision, after the post-pass."""

    name: str
    variant: Variant
    source: str
    prototypes: tuple[str, ...]
    sz_arg: int
    sz_res: int
    sz_iw: int
    sz_w: int
    n_locals: int
    sink: int = 0
    direct: bool = False


_WORK_RE = re.compile(r"if \((sz_arg|sz_res|sz_iw|sz_w)\) \*\1 = (\d+);")


def _check_against_spec(spec: FunctionSpec, fun: casadi.Function) -> casadi.Function:
    where = spec.name
    if not isinstance(fun, casadi.Function):
        raise EmitError(f"{where}: build() returned {type(fun).__name__}, not casadi.Function")
    if not (fun.is_a("SXFunction") or fun.is_a("MXFunction")):
        fun = fun.expand()
    for kind, args, n, name_of, size_of, sp_of in (
        ("input", spec.inputs, fun.n_in(), fun.name_in, fun.size_in, fun.sparsity_in),
        ("output", spec.outputs, fun.n_out(), fun.name_out, fun.size_out, fun.sparsity_out),
    ):
        if n != len(args):
            raise EmitError(f"{where}: the Function has {n} {kind}s, the spec lists {len(args)}")
        for i, arg in enumerate(args):
            if name_of(i) != arg.name:
                raise EmitError(
                    f"{where}: {kind} {i} is named {name_of(i)!r} in the Function, "
                    f"{arg.name!r} in the spec"
                )
            shape = tuple(size_of(i))
            if shape != (arg.rows, arg.cols):
                raise EmitError(
                    f"{where}: {kind} {arg.name!r} is {shape[0]}x{shape[1]} in the Function, "
                    f"{arg.rows}x{arg.cols} in the spec"
                )
            if kind == "input" and not sp_of(i).is_dense():
                raise EmitError(f"{where}: input {arg.name!r} is not dense")
    return fun


#: C99's keywords (6.4.1): not usable as the parameter names of the _direct prototype.
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto "
    "if inline int long register restrict return short signed sizeof static struct switch "
    "typedef union unsigned void volatile while _Bool _Complex _Imaginary".split()
)


def _validate_spec(spec: FunctionSpec) -> None:
    ident = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
    if not ident.fullmatch(spec.name) or not spec.name.startswith("qs_"):
        raise EmitError(f"spec name {spec.name!r} is not a C identifier starting with 'qs_'")
    seen: dict[str, str] = {}  # every macro suffix of the header -> the argument it names
    params: dict[str, str] = {}  # every parameter name of the _direct prototype
    for kind, args in (("ARG", spec.inputs), ("RES", spec.outputs)):
        for arg in args:
            if not ident.fullmatch(arg.name) or arg.name in _C_KEYWORDS:
                raise EmitError(
                    f"{spec.name}: argument name {arg.name!r} is not a C identifier (or is a "
                    f"C keyword)"
                )
            if arg.rows < 0 or arg.cols < 0:
                raise EmitError(f"{spec.name}: {arg.name!r} has a negative dimension")
            macro = f"{kind}_{arg.name.upper()}"
            for suffix in (macro, f"{macro}_NUMEL"):
                if suffix in seen:
                    raise EmitError(
                        f"{spec.name}: arguments {seen[suffix]!r} and {arg.name!r} "
                        f"both map to the macro suffix {suffix}"
                    )
                seen[suffix] = arg.name
            param = arg.name if kind == "ARG" else f"{arg.name}_out"
            if param in params:
                raise EmitError(
                    f"{spec.name}: the _direct prototype would have two parameters {param!r} "
                    f"({params[param]!r} and {arg.name!r}; outputs are named NAME_out)"
                )
            params[param] = arg.name
    for src in spec.sources:
        if Path(src).is_absolute() or "\\" in src:
            raise EmitError(f"{spec.name}: source {src!r} must be a repository-relative path")


def _functions_for(spec: FunctionSpec) -> dict[Variant, casadi.Function]:
    fun = _check_against_spec(spec, spec.build())
    # MX functions keep their structure (calls of sub-functions in C loops, e.g. the
    # per-obstacle terms of qs_vp); SX functions become straight-line code.
    ins = fun.mx_in() if fun.is_a("MXFunction") else fun.sx_in()
    outs = [casadi.densify(o) for o in fun.call(ins)]
    names_in = [a.name for a in spec.inputs]
    names_out = [a.name for a in spec.outputs]
    # An input and an output may share a name (a state in, its update out); the spec check
    # above already refuses duplicates among the inputs or among the outputs.
    opts = {"allow_duplicate_io_names": True}
    return {
        v: casadi.Function(spec.name + v.suffix, ins, outs, names_in, names_out, opts)
        for v in VARIANTS
    }


def _run_casadi(fun: casadi.Function, variant: Variant, config: EmitConfig) -> tuple[str, str]:
    name = fun.name()
    with tempfile.TemporaryDirectory(prefix="quadstep-emit-") as tmp:
        cg = casadi.CodeGenerator(f"{name}.c", casadi_options(variant, config))
        cg.add(fun)
        cg.generate(str(Path(tmp)) + "/")
        source = (Path(tmp) / f"{name}.c").read_text(encoding="utf-8")
        header = (Path(tmp) / f"{name}.h").read_text(encoding="utf-8")
    return source, header


def _prototypes(casadi_header: str, name: str, variant: Variant) -> tuple[str, ...]:
    protos = []
    for line in casadi_header.splitlines():
        s = line.strip()
        if s.startswith("#") or not s.endswith(");") or not s.startswith(("int", "void", "c")):
            continue
        if f" {name}(" not in s and f" {name}_" not in s and f"*{name}" not in s:
            raise EmitError(f"{name}: unexpected declaration in CasADi's header: {s}")
        if variant.is_float:
            s = "".join("float" if t.text == "casadi_real" else t.text for t in tokenize(s))
        protos.append(s)
    if not any(p.startswith(f"int {name}(") for p in protos):
        raise EmitError(f"{name}: CasADi's header does not declare {name}()")
    return tuple(protos)


def _generate_one(
    spec: FunctionSpec, fun: casadi.Function, variant: Variant, config: EmitConfig
) -> _Generated:
    name = fun.name()
    raw_source, raw_header = _run_casadi(fun, variant, config)
    source = postprocess(
        raw_source,
        variant=variant,
        header=f"{name}.h",
        banner=_banner(spec, name, variant, f"{name}.c"),
        direct=(name, fun.n_in(), fun.n_out()),
    )
    prototypes = _prototypes(raw_header, name, variant)
    has_direct = f"int {name}_direct(" in source
    if has_direct:
        real = "float" if variant.is_float else "casadi_real"
        params = [f"const {real}* {a.name}" for a in spec.inputs]
        params += [f"{real}* {a.name}_out" for a in spec.outputs]
        prototypes = (*prototypes, f"int {name}_direct({', '.join(params)});")
    sizes = {k: int(v) for k, v in _WORK_RE.findall(source)}
    if set(sizes) != {"sz_arg", "sz_res", "sz_iw", "sz_w"}:
        raise EmitError(f"{name}: could not read the work sizes from {name}_work()")
    for key, vm_size in (
        ("sz_arg", fun.sz_arg()),
        ("sz_res", fun.sz_res()),
        ("sz_iw", fun.sz_iw()),
        ("sz_w", fun.sz_w()),
    ):
        if sizes[key] > vm_size:
            raise EmitError(
                f"{name}: generated {key} = {sizes[key]} exceeds the Function's {vm_size}"
            )
    return _Generated(
        name=name,
        variant=variant,
        source=source,
        prototypes=prototypes,
        direct=has_direct,
        n_locals=_count_locals(source),
        sink=_sink_size(source),
        **sizes,
    )


_BODY_RE = re.compile(r"^static (?:inline )?int (\w+)\([^)]*\) \{\n(.*?)\n\}$", re.M | re.S)


def _scalar_locals(body: str) -> int:
    """Scalar real locals declared in a function body (pointers and arrays excluded)."""
    count = 0
    for line in body.splitlines():
        s = line.strip()
        if s.startswith(("casadi_real ", "float ", "const casadi_real ", "const float ")):
            decl = s.removeprefix("const ").split(None, 1)[1].rstrip(";")
            for d in decl.split(","):
                d = d.strip()
                if d and not d.startswith("*") and "[" not in d.split("=")[0]:
                    count += 1
    return count


def _count_locals(source: str) -> int:
    """Scalar real temporaries: of the shared statement body where the post-pass split one
    out (``qs_body_casadi_f0``), else the most of any function body (an MX function's
    sub-functions, which call each other but never recursively)."""
    bodies = {m.group(1): m.group(2) for m in _BODY_RE.finditer(source)}
    if "casadi_f0" not in bodies:
        raise EmitError("the generated source has no casadi_f0 body")
    if "qs_body_casadi_f0" in bodies:
        return _scalar_locals(bodies["qs_body_casadi_f0"])
    return max(_scalar_locals(b) for b in bodies.values())


def _sink_size(source: str) -> int:
    """Reals of the NULL-output sink of the pointer-array entry point (0 if none)."""
    m = re.search(r"^\s*(?:casadi_real|float) qs_sink\[(\d+)\];", source, re.M)
    return int(m.group(1)) if m else 0


# --------------------------------------------------------------------------------------
# templates
# --------------------------------------------------------------------------------------


def _versions() -> tuple[str, str]:
    return casadi.__version__, sympy.__version__


def _banner_lines(spec: FunctionSpec, name: str, variant: Variant, filename: str) -> list[str]:
    cas, sym = _versions()
    precision = (
        f"single-precision variant of {spec.name}" if variant.is_float else "double precision"
    )
    sources = ", ".join(spec.sources) if spec.sources else "(none listed)"
    return [
        f"{filename} -- {name} ({precision})",
        f"Generated by {GENERATOR} with CasADi {cas} and SymPy {sym}",
        *textwrap.wrap(
            f"from spec {spec.name}; expressions from: {sources}.",
            width=84,
            break_on_hyphens=False,
        ),
        f"DO NOT EDIT BY HAND: change the sources and run `{spec.regenerate}`.",
        "",
        "CasADi's code generator wrote the function body; its notice: the file consists of",
        "  1) content generated by CasADi runtime: not copyrighted",
        "  2) template code copied from CasADi source: permissively licensed (MIT-0)",
        "  3) user code: owned by the user",
    ]


def _comment(lines: Iterable[str]) -> str:
    body = [(" * " + _safe(line)).rstrip() for line in lines]
    return "\n".join(["/*", *body, " */"])


def _safe(text: str) -> str:
    return text.replace("*/", "* /")


def _banner(spec: FunctionSpec, name: str, variant: Variant, filename: str) -> str:
    return _comment(_banner_lines(spec, name, variant, filename))


def _table(rows: Sequence[Sequence[str]]) -> list[str]:
    widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
    lines = []
    for r in rows:
        cells = [cell.ljust(widths[c]) for c, cell in enumerate(r[:-1])]
        lines.append("  ".join([*cells, r[-1]]).rstrip())
    return lines


def _arg_table(args: Sequence[Arg], array: str) -> list[str]:
    rows = [["", "name", "size", "numel", "units", "eq.", "meaning"]]
    for i, a in enumerate(args):
        rows.append(
            [f"{array}[{i}]", a.name, f"{a.rows}x{a.cols}", str(a.size), a.units, a.equation, a.doc]
        )
    return ["  " + line for line in _table(rows)]


def _render_header(spec: FunctionSpec, gen: _Generated, config: EmitConfig) -> str:
    """Write the documented header of one generated function.

    Parameters
    ----------
    spec : FunctionSpec
        Documentation source.
    gen : _Generated
        The post-processed CasADi output (prototypes and work sizes).
    config : EmitConfig
        Backend options (``casadi_int``).

    Returns
    -------
    str
        Header text with banner, include guard, ``extern "C"``, a datasheet comment, the
        size/index macros, ``spec.header_extra`` (verbatim, leading and trailing blank
        lines dropped) and the prototypes.
    """
    name = gen.name
    up = name.upper()
    real = "float" if gen.variant.is_float else "casadi_real"
    real_doc = (
        "float (single precision: float literals and float libm calls only)"
        if gen.variant.is_float
        else "casadi_real = double"
    )
    doc: list[str] = [f"{name} -- {spec.summary.strip()}".strip()]
    doc = textwrap.wrap(" ".join(doc), width=90, break_on_hyphens=False)
    if config.avoid_stack:
        stack = f"temporaries live in w[] ({up}_SZ_W reals), not in locals"
    elif gen.direct:
        sink = f" ({name} adds a {gen.sink}-real sink for NULL outputs)" if gen.sink else ""
        stack = (
            f"{gen.n_locals} local {gen.variant.real} temporaries in the function body"
            f"{sink}; w[] is unused"
        )
    else:
        stack = (
            f"temporaries in w[] ({up}_SZ_W reals) and, in each of the sub-functions the "
            f"body calls, at most {gen.n_locals} local {gen.variant.real} temporaries"
        )
    doc += [
        "",
        f"Paper equations: {spec.equations}.",
        f"Precision: {real_doc}.",
        "",
        f"int {name}(const {real}** arg, {real}** res, casadi_int* iw, {real}* w, int mem)",
        "",
        "Inputs: arg[i] points to a dense, column-major array of numel reals; a NULL",
        "arg[i] reads as all zeros.",
        *_arg_table(spec.inputs, "arg"),
        "",
        "Outputs: res[i] receives a dense, column-major array of numel reals (every entry",
        "is written, structural zeros included); a NULL res[i] is skipped.",
        *_arg_table(spec.outputs, "res"),
        "",
        f"Work arrays: arg[] and res[] need {up}_SZ_ARG and {up}_SZ_RES pointers,",
        f"iw[] {up}_SZ_IW casadi_ints and w[] {up}_SZ_W reals; a size of 0 allows NULL.",
        *textwrap.wrap(f"Stack: {stack}.", width=84, break_on_hyphens=False),
        "Memory: no dynamic allocation, no static mutable state; needs only libm.",
        "Thread-safety: re-entrant; mem is ignored (pass 0); checkout/release/incref/decref",
        "are no-ops kept for CasADi compatibility.",
        "Return value: 0 on success; CasADi's convention reserves non-zero for evaluation",
        "failure, which these arithmetic statements never report.",
        f"Sparsity: {name}_sparsity_in/out return CasADi's compact dense pattern",
        "{nrow, ncol, 1}.",
        "",
        "The other entry points below are CasADi's standard ones: _n_in/_n_out (the",
        "argument counts), _name_in/_name_out(i) and _sparsity_in/_sparsity_out(i) (NULL",
        "for i out of range), _default_in(i) (0 for every input), _work(sz_arg, sz_res,",
        "sz_iw, sz_w) and _work_bytes (the work lengths above, in elements and in bytes;",
        "NULL pointers are skipped), _checkout/_release/_incref/_decref (no-ops),",
        "_casadi_version(major, minor, patch) (the CasADi that wrote the body) and",
        "_casadi_int_size/_casadi_real_size (sizeof casadi_int and of the real type).",
    ]
    if gen.direct:
        doc += [
            "",
            f"{name}_direct(in..., out...): the same statements with one pointer per",
            "argument, the inputs then the outputs in the order of the tables above (output",
            "names end in _out); none may be NULL, and an output must not overlap an input",
            "or another output.  For a caller that has every argument: no pointer arrays, no",
            "NULL tests.  Returns 0.",
        ]
    defines = [
        ("N_IN", len(spec.inputs), "number of inputs"),
        ("N_OUT", len(spec.outputs), "number of outputs"),
        ("SZ_ARG", gen.sz_arg, "length of arg[]"),
        ("SZ_RES", gen.sz_res, "length of res[]"),
        ("SZ_IW", gen.sz_iw, "length of iw[]"),
        ("SZ_W", gen.sz_w, "length of w[]"),
    ]
    for kind, args in (("ARG", spec.inputs), ("RES", spec.outputs)):
        for i, a in enumerate(args):
            an = a.name.upper()
            defines.append((f"{kind}_{an}", i, f"index of {a.name} in {kind.lower()}[]"))
            defines.append((f"{kind}_{an}_NUMEL", a.size, f"{a.rows}x{a.cols} {a.name}"))
    width = max(len(f"{up}_{d[0]}") for d in defines)
    macro_lines = []
    for suffix, value, what in defines:
        macro = f"{up}_{suffix}"
        macro_lines.append(f"#define {macro.ljust(width)} {value}  /* {_safe(what)} */")
    guard = f"{up}_H"
    types = ["#ifndef casadi_int", f"#define casadi_int {config.casadi_int}", "#endif"]
    if not gen.variant.is_float:
        types = ["#ifndef casadi_real", "#define casadi_real double", "#endif", *types]
    parts = [
        _comment(_banner_lines(spec, name, gen.variant, f"{name}.h")),
        f"#ifndef {guard}\n#define {guard}",
        '#ifdef __cplusplus\nextern "C" {\n#endif',
        "/* casadi_int is the same in every generated header, so the headers coexist. */\n"
        + "\n".join(types),
        _comment(doc),
        "\n".join(macro_lines),
        *([extra] if (extra := spec.header_extra.strip("\n")) else []),
        "/* CasADi entry points */\n" + "\n".join(gen.prototypes),
        '#ifdef __cplusplus\n} /* extern "C" */\n#endif',
        f"#endif /* {guard} */",
    ]
    return "\n\n".join(parts) + "\n"


def _manifest(config: EmitConfig, entries: list[dict[str, object]]) -> str:
    cas, sym = _versions()
    specs = sorted({str(e["spec"]) for e in entries})
    doc = {
        # "_banner" sorts first, so the banner opens the file like every other one
        "_banner": (
            f"Generated by {GENERATOR} with CasADi {cas} and SymPy {sym} from specs "
            f"{', '.join(specs)}. DO NOT EDIT BY HAND: run `quadstep generate`."
        ),
        "generator": GENERATOR,
        "casadi_version": cas,
        "sympy_version": sym,
        "casadi_int": config.casadi_int,
        "functions": entries,
    }
    return json.dumps(doc, indent=2, sort_keys=True) + "\n"


def _readme(
    specs: Sequence[FunctionSpec], files: Sequence[str], without_direct: Sequence[str]
) -> str:
    cas, sym = _versions()
    lines = [
        "# generated/",
        "",
        f"Generated by `{GENERATOR}` with CasADi {cas} and SymPy {sym}.",
        "DO NOT EDIT BY HAND: change `symbolic/` or `codegen/catalogue.py` and run",
        "`quadstep generate`; CI runs `quadstep generate --check`.",
        "",
        "Each function comes in double (`qs_NAME`) and single precision (`qs_NAME_f32`);",
        "its header documents every argument (size, units, paper equation) and the",
        "work sizes. `manifest.json` lists shapes and work sizes for the bindings.",
        "Every function whose body needs no work arrays ("
        + (
            "all but " + ", ".join(f"`{n}`" for n in without_direct)
            if without_direct
            else "all of them"
        )
        + ") also has",
        "`qs_NAME_direct(inputs..., outputs..._out)`: the same statements with one pointer",
        "per argument (none NULL), which firmware_c calls.",
        "",
        "| function | equations | files | summary |",
        "|---|---|---|---|",
    ]
    for spec in specs:
        names = [spec.name + v.suffix for v in VARIANTS]
        fl = ", ".join(f"`{n}.c`, `{n}.h`" for n in names)
        summary = " ".join(spec.summary.split()).replace("|", "\\|")
        lines.append(f"| `{spec.name}` | {spec.equations} | {fl} | {summary} |")
    lines += ["", "All files:", ""]
    lines += [f"- `{f}`" for f in files]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# public entry points
# --------------------------------------------------------------------------------------


def render(specs: Sequence[FunctionSpec], config: EmitConfig | None = None) -> dict[str, str]:
    """Produce every generated file in memory.

    Parameters
    ----------
    specs : sequence of FunctionSpec
        Functions to generate, in manifest order.
    config : EmitConfig, optional
        Backend options; defaults to ``EmitConfig()``.

    Returns
    -------
    dict
        File name (relative to the output directory) -> text.

    Raises
    ------
    EmitError
        If a spec is inconsistent with its Function or the C cannot be made clean.
    """
    config = config or EmitConfig()
    files: dict[str, str] = {}
    entries: list[dict[str, object]] = []
    taken: set[str] = set()
    without_direct: set[str] = set()
    for spec in specs:
        _validate_spec(spec)
        funs = _functions_for(spec)
        for variant in VARIANTS:
            fun = funs[variant]
            name = fun.name()
            if name in taken:
                raise EmitError(f"two specs produce the C function {name}")
            taken.add(name)
            gen = _generate_one(spec, fun, variant, config)
            if not gen.direct:
                without_direct.add(spec.name)
            c_file, h_file = f"{name}.c", f"{name}.h"
            files[c_file] = gen.source
            files[h_file] = _render_header(spec, gen, config)
            entries.append(
                {
                    "name": name,
                    "spec": spec.name,
                    "real": variant.real,
                    "inputs": [
                        {"name": a.name, "rows": a.rows, "cols": a.cols} for a in spec.inputs
                    ],
                    "outputs": [
                        {"name": a.name, "rows": a.rows, "cols": a.cols} for a in spec.outputs
                    ],
                    "sz_arg": gen.sz_arg,
                    "sz_res": gen.sz_res,
                    "sz_iw": gen.sz_iw,
                    "sz_w": gen.sz_w,
                    "files": [c_file, h_file],
                }
            )
    files[MANIFEST] = _manifest(config, entries)
    files[README] = _readme(specs, sorted([*files, README]), sorted(without_direct))
    return dict(sorted(files.items()))


def _shape_entry(arg: Arg) -> dict[str, object]:
    return {"name": arg.name, "rows": arg.rows, "cols": arg.cols}


def _is_ours(path: Path) -> bool:
    try:
        head = path.read_text(encoding="utf-8", errors="replace")[:600]
    except OSError:
        return False
    return GENERATOR in head


def _stale(outdir: Path, keep: Iterable[str]) -> list[Path]:
    keep = set(keep)
    if not outdir.is_dir():
        return []
    candidates = [
        *outdir.glob("qs_*.c"),
        *outdir.glob("qs_*.h"),
        outdir / MANIFEST,
        outdir / README,
    ]
    return sorted(p for p in candidates if p.name not in keep and p.is_file() and _is_ours(p))


def generate(
    specs: Sequence[FunctionSpec], outdir: Path, config: EmitConfig | None = None
) -> list[Path]:
    """Write the C sources, headers, ``manifest.json`` and ``README.md``.

    Files whose content is unchanged are not rewritten; files in ``outdir`` that this
    module generated earlier but no spec produces any more are deleted.

    Parameters
    ----------
    specs : sequence of FunctionSpec
        Functions to generate.
    outdir : pathlib.Path
        Output directory (created if missing), normally ``generated/``.
    config : EmitConfig, optional
        Backend options.

    Returns
    -------
    list of pathlib.Path
        Every file of the generated set, sorted by name.
    """
    outdir = Path(outdir)
    files = render(specs, config)
    outdir.mkdir(parents=True, exist_ok=True)
    for stale in _stale(outdir, files):
        stale.unlink()
    written = []
    for fname, text in files.items():
        path = outdir / fname
        data = text.encode()
        if not path.is_file() or path.read_bytes() != data:
            path.write_bytes(data)
        written.append(path)
    return written


def check(specs: Sequence[FunctionSpec], outdir: Path, config: EmitConfig | None = None) -> str:
    """Regenerate into a temporary directory and diff against ``outdir``.

    Parameters
    ----------
    specs : sequence of FunctionSpec
        Functions to generate.
    outdir : pathlib.Path
        Directory holding the committed generated files.
    config : EmitConfig, optional
        Backend options.

    Returns
    -------
    str
        Unified diff (``a/`` = committed, ``b/`` = regenerated); ``""`` if every file is
        byte-for-byte what :func:`generate` writes and ``outdir`` holds nothing else.
        Missing files diff against nothing.  Every other entry of ``outdir`` diffs to
        nothing -- a stale generated file, and also a file :func:`generate` would not
        delete (no banner): the bindings and firmware_c compile every ``*.c`` there, so
        nothing may sit in ``outdir`` unchecked.  A difference invisible as text (line
        endings, invalid UTF-8) is reported as such.
    """
    outdir = Path(outdir)
    label = outdir.name or "generated"
    chunks: list[str] = []
    with tempfile.TemporaryDirectory(prefix="quadstep-check-") as tmp:
        fresh = {p.name: p.read_bytes() for p in generate(specs, Path(tmp), config)}
    present = sorted(p.name for p in outdir.iterdir()) if outdir.is_dir() else []
    for fname in sorted(set(fresh) | set(present)):
        path = outdir / fname
        if path.exists() and not path.is_file():
            chunks.append(f"Only in {label}: {fname} (not a regular file; generate writes none)\n")
            continue
        old_bytes = path.read_bytes() if path.is_file() else b""
        new_bytes = fresh.get(fname, b"")
        if fname not in fresh:
            chunks.append(f"Only in {label}: {fname} (not generated: remove it)\n")
            if not old_bytes:
                continue
        elif old_bytes == new_bytes:
            continue
        old = old_bytes.decode("utf-8", errors="replace")
        new = new_bytes.decode("utf-8", errors="replace")
        diff = list(
            difflib.unified_diff(
                old.splitlines(keepends=True),
                new.splitlines(keepends=True),
                fromfile=f"a/{label}/{fname}" if path.is_file() else "/dev/null",
                tofile=f"b/{label}/{fname}" if fname in fresh else "/dev/null",
            )
        )
        if not diff or old == new:  # e.g. CRLF line ends, or bytes that are not UTF-8
            diff = [f"Files a/{label}/{fname} and b/{label}/{fname} differ in their bytes\n"]
        chunks.extend(diff)
        if chunks and not chunks[-1].endswith("\n"):
            chunks[-1] += "\n\\ No newline at end of file\n"
    return "".join(chunks)
