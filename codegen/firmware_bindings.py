"""cffi bindings of the hand-written ``firmware_c`` runtime (onboard and master loops).

:func:`load` compiles ``firmware_c/src/*.c`` together with the generated functions of one
precision into a cffi API-mode extension, through the content-hash cache of
:func:`quadstep.codegen.bindings.ensure_extension` (a change in any source or header gives
a new key and a rebuild):

* ``"float"`` (the flight build): ``generated/*_f32.c``, compiled with
  ``-DQS_MATH_F32_HEADER="qs_math_f32.h"`` (firmware_c's portable float math) and
  ``-fno-math-errno``;
* ``"double"``: the double ``generated/qs_*.c``, compiled with ``-DQS_REAL_DOUBLE=1`` and
  ``-fno-math-errno`` (as firmware_c/Makefile).

Both add ``-ffp-contract=off`` (already in :data:`bindings.COMPILE_FLAGS`).  The include
path is ``firmware_c/include`` and ``generated/``.  The precision flags go to
``ensure_extension(extra_compile_args=...)``, which hashes them into the cache key, so float
and double builds are cached separately.

The cffi declarations are *derived* from ``firmware_c/include/qs_runtime.h``: the header
(minus its ``#include <...>`` lines) is run through the C preprocessor with the precision's
defines and the include path of the build, which expands the array sizes (also those taken
from the generated headers it includes, e.g. ``QS_CONTROLLER_F32_SZ_ARG``) and selects ``typedef
float/double qs_real``; only the header's own lines are kept (the preprocessor's line
markers tell them from those of the included headers); every
object-like ``QS_*`` integer macro becomes a cffi constant (``lib.QS_FLAG_...``), whose
value cffi reads from the compiled header.  Nothing is re-typed, so the bindings cannot
drift from the header.

Data flows one way, as in :mod:`~quadstep.codegen.bindings`: this module imports neither
the generator, the catalogue, :mod:`quadstep.symbolic` nor a simulator.

Examples
--------
>>> from quadstep import config
>>> from quadstep.codegen import firmware_bindings as fb
>>> fw = fb.load("double")                                        # doctest: +SKIP
>>> cfg = fb.OnboardConfig.from_config(config.load("examples/hummingbird.toml"))
>>> uav = fw.onboard(cfg, x0=[0, 0, 0], xdot0=[0, 0, 0], R0=np.eye(3))  # doctest: +SKIP
>>> uav.on_command([0.01, 0, 0], seq=1, t=0.0)                    # doctest: +SKIP
>>> out = uav.step(x, xdot, R, 0.005)                             # doctest: +SKIP
>>> out.lam, out.w, out.y, fw.flag_names(out.flags)               # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import os
import re
import shlex
import subprocess
import sysconfig
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from quadstep.argtypes import is_integer, is_real
from quadstep.config import Config, Obstacle

from . import bindings

__all__ = [
    "PRECISIONS",
    "SUBSTEP_RATE_HZ",
    "FirmwareError",
    "FirmwareLibrary",
    "Master",
    "MasterConfig",
    "MasterStep",
    "Onboard",
    "OnboardConfig",
    "OnboardOutput",
    "header_constants",
    "load",
    "runtime_cdef",
]

REPO_ROOT = bindings.REPO_ROOT
FIRMWARE_DIR = REPO_ROOT / "firmware_c"
"""``firmware_c/``: ``include/qs_runtime.h``, ``include/qs_math_f32.h``, ``src/*.c``."""
HEADER = FIRMWARE_DIR / "include" / "qs_runtime.h"

PRECISIONS = ("float", "double")

_PRECISION_FLAGS: dict[str, tuple[str, ...]] = {
    "float": ('-DQS_MATH_F32_HEADER="qs_math_f32.h"', "-fno-math-errno"),
    "double": ("-DQS_REAL_DOUBLE=1", "-fno-math-errno"),
}
_CPP_DEFINES: dict[str, tuple[str, ...]] = {"float": (), "double": ("-DQS_REAL_DOUBLE=1",)}
_REAL = {"float": "float", "double": "double"}
_DTYPE = {"float": np.dtype(np.float32), "double": np.dtype(np.float64)}

# ``#define QS_NAME value`` (object-like: no parenthesis glued to the name).
_DEFINE_RE = re.compile(r"^[ \t]*#[ \t]*define[ \t]+(QS_[A-Za-z0-9_]+)(?![A-Za-z0-9_(])[ \t]*(.*)$")


class FirmwareError(RuntimeError):
    """A runtime call returned an error status.

    Attributes
    ----------
    status : int
        The ``qs_status`` code.
    message : str
        ``qs_status_format(status)`` (plus the failing range check for ``QS_ERR_CONFIG``).
    """

    def __init__(self, what: str, status: int, message: str) -> None:
        super().__init__(f"{what} failed with status {status}: {message}")
        self.status = status
        self.message = message


# --------------------------------------------------------------------------------------
# cdef from the header
# --------------------------------------------------------------------------------------


def _strip_comments(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", lambda m: "\n" * m.group(0).count("\n"), text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def header_constants(header: Path = HEADER) -> dict[str, str]:
    """Object-like ``QS_*`` macros of the header with a non-empty value, as source text.

    Parameters
    ----------
    header : pathlib.Path
        Header to read (default ``firmware_c/include/qs_runtime.h``).

    Returns
    -------
    dict of str to str
        Name to the (comment-free) replacement text, in header order; the include guard
        (empty value) and function-like macros (``QS_ERR_GAIN(i)``) are left out.
    """
    out: dict[str, str] = {}
    for line in _strip_comments(header.read_text(encoding="utf-8")).splitlines():
        m = _DEFINE_RE.match(line)
        if m and m.group(2).strip():
            out[m.group(1)] = m.group(2).strip()
    return out


def _preprocessor() -> list[str]:
    cc = os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc"
    return shlex.split(cc)


def runtime_cdef(
    precision: str, header: Path = HEADER, include_dirs: Sequence[Path] | None = None
) -> str:
    """cffi declarations of ``qs_runtime.h`` for one precision.

    Parameters
    ----------
    precision : {"float", "double"}
        Selects ``typedef float/double qs_real`` through the header's own ``#if``.
    header : pathlib.Path
        Header to translate.
    include_dirs : sequence of pathlib.Path, optional
        Search path of its ``#include "..."`` (the generated headers that give the sizes of
        the work arrays); default: the header's directory, ``firmware_c/include`` and
        :func:`quadstep.codegen.bindings.resolve_generated_dir`.

    Returns
    -------
    str
        ``#define QS_NAME ...`` for every integer constant of :func:`header_constants`,
        followed by the preprocessed declarations (types, structs, prototypes).

    Raises
    ------
    RuntimeError
        If the C preprocessor fails (its message is included).
    """
    _check_precision(precision)
    text = header.read_text(encoding="utf-8")
    # <stdint.h> would pull in the C library's headers; cffi knows uint32_t/uint64_t.  The
    # quoted includes stay: they supply macros (array sizes, casadi_int), not declarations.
    text = re.sub(r"^[ \t]*#[ \t]*include[ \t]*<[^\n]*$", "", text, flags=re.M)
    if include_dirs is None:
        include_dirs = (header.parent, FIRMWARE_DIR / "include", bindings.resolve_generated_dir())
    incs = [f"-I{d}" for d in include_dirs]
    cmd = [*_preprocessor(), "-E", "-x", "c", "-std=c99", *_CPP_DEFINES[precision], *incs, "-"]
    try:
        proc = subprocess.run(cmd, input=text, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise RuntimeError(f"cannot run the C preprocessor {cmd[0]!r}: {exc}") from None
    if proc.returncode != 0:
        raise RuntimeError(f"preprocessing {header} failed ({' '.join(cmd)}):\n{proc.stderr}")
    decls = "\n".join(line for line in _own_lines(proc.stdout) if line.strip())
    defines = "\n".join(f"#define {name} ..." for name in header_constants(header))
    return f"{defines}\n{decls}\n"


# ``# 12 "file" 1``: a line marker of the preprocessor's output (the file of what follows).
_LINE_MARKER_RE = re.compile(r'^#\s*(?:line\s+)?\d+\s+"((?:[^"\\]|\\.)*)"')


def _own_lines(output: str) -> list[str]:
    """Lines of preprocessor output that come from the input itself (``<stdin>``)."""
    own, lines = True, []
    for line in output.splitlines():
        m = _LINE_MARKER_RE.match(line)
        if m:
            own = m.group(1) == "<stdin>"
        elif own:
            lines.append(line)
    return lines


# --------------------------------------------------------------------------------------
# build
# --------------------------------------------------------------------------------------


def _check_precision(precision: str) -> None:
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")


def _sources(precision: str, generated: Path) -> list[Path]:
    runtime = sorted((FIRMWARE_DIR / "src").glob("*.c"))
    if not runtime:
        raise FileNotFoundError(
            f"no C sources in {FIRMWARE_DIR / 'src'}: the firmware_c runtime is missing"
        )
    if not HEADER.is_file():
        raise FileNotFoundError(f"{HEADER} is missing")
    if precision == "float":
        gen = sorted(generated.glob("qs_*_f32.c"))
        math_header = FIRMWARE_DIR / "include" / "qs_math_f32.h"
        if not math_header.is_file():
            raise FileNotFoundError(f"{math_header} (float math of the float build) is missing")
    else:
        gen = sorted(p for p in generated.glob("qs_*.c") if not p.name.endswith("_f32.c"))
    if not gen:
        raise FileNotFoundError(f"no generated {precision} C files in {generated}")
    return runtime + gen


_WRAPPER = """\
/* quadstep.codegen.firmware_bindings: the firmware_c runtime, {precision} build. */
#include "qs_runtime.h"
typedef char qs_firmware_bindings_real_check[(sizeof(qs_real) == {size}) ? 1 : -1];
"""


def load(
    precision: str = "float",
    *,
    generated_dir: str | os.PathLike[str] | None = None,
    cache_dir: Path | None = None,
) -> FirmwareLibrary:
    """Compile (first time, then cached) and load the firmware runtime.

    Parameters
    ----------
    precision : {"float", "double"}
        ``"float"``: the flight build over ``generated/*_f32.c`` with firmware_c's float
        math; ``"double"``: ``-DQS_REAL_DOUBLE=1`` over the double ``generated/qs_*.c``.
    generated_dir : path-like, optional
        See :func:`quadstep.codegen.bindings.resolve_generated_dir`.
    cache_dir : pathlib.Path, optional
        See :func:`quadstep.codegen.bindings.default_cache_dir`.

    Returns
    -------
    FirmwareLibrary
        The loaded runtime.

    Raises
    ------
    FileNotFoundError
        If the runtime sources, ``qs_math_f32.h`` (float) or the generated files are missing.
    """
    _check_precision(precision)
    gen = bindings.resolve_generated_dir(generated_dir).resolve()
    sources = _sources(precision, gen)
    include_dirs = [FIRMWARE_DIR / "include", gen]
    cdef = runtime_cdef(precision, include_dirs=include_dirs)
    size = 4 if precision == "float" else 8
    wrapper = _WRAPPER.format(precision=precision, size=size)
    extra = tuple(_PRECISION_FLAGS[precision])
    flags = (*bindings.COMPILE_FLAGS, *extra)
    ext = bindings.ensure_extension(
        f"_quadstep_firmware_{precision}",
        sources,
        [*include_dirs, FIRMWARE_DIR / "src"],
        cdef,
        wrapper,
        cache_dir=cache_dir,
        extra_compile_args=extra,
    )
    return FirmwareLibrary(ext, precision, cdef, tuple(flags), sources)


# --------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------


def _numbers(value: Any, name: str, shapes: tuple[tuple[int, ...], ...]) -> np.ndarray:
    """``value`` as an array of one of ``shapes`` (not copied when it is one); anything else
    is refused naming ``name``: not numbers (``None`` would become NaN, a string would be
    parsed, a complex value would lose its imaginary part) or another shape (numpy would
    broadcast a scalar or a row into the C arrays).  On every step: kept to two tests."""
    raw = value if type(value) is np.ndarray else np.asarray(value)
    if raw.dtype.kind not in "biuf":
        raise TypeError(
            f"{name} must be real numbers, got {type(value).__name__} (dtype {raw.dtype})"
        )
    if raw.shape not in shapes:
        want = " or ".join(str(s) for s in shapes)
        raise ValueError(f"{name} must have shape {want}, got {raw.shape}")
    return raw


def _vec3(value: Any, name: str, per_axis: bool = True) -> tuple[float, float, float]:
    """A configuration 3-vector as floats: 3 numbers, or (``per_axis``: a gain or limit per
    axis) one number for all three axes; a position takes 3 numbers only."""
    arr = _numbers(value, name, ((), (3,)) if per_axis else _SHAPE3).astype(float)
    if arr.shape == ():
        arr = np.repeat(arr, 3)
    return (float(arr[0]), float(arr[1]), float(arr[2]))


_SHAPE3 = ((3,),)


def _real(value: Any, name: str) -> float:
    """A scalar argument or field as a float: a real number, not a bool, a string or
    ``None`` (``float()`` would parse a string, and a bool is no quantity).  Its range is
    the runtime's to check (it names the bound it breaks)."""
    if type(value) is float:  # the common case first: the ABC check below costs ~0.6 us
        return value
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        value = value.item()  # a 0-d array, as numpy reductions give
    if not is_real(value):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    return float(value)


def _integer(value: Any, name: str, lo: int, hi: int, bound: str = "its C type") -> int:
    """An integer argument or field in ``[lo, hi]`` (``bound``: the C type's range):
    ``int()`` would truncate 2.9 to 2 and parse "8"."""
    if type(value) is int and lo <= value <= hi:  # the common case, without the ABC check
        return value
    if not is_integer(value):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{name} = {int(value)} is outside [{lo}, {hi}] ({bound})")
    return int(value)


_INT_MIN, _INT_MAX = -(2**31), 2**31 - 1  # C int, of the targets quadstep builds for
_SEQ_MAX = 2**64 - 1  # uint64_t

_ONBOARD_REALS = (
    "m", "g", "b", "k", "gamma", "alpha", "eps", "eta", "bp", "epsbar", "thrust_min",
    "thrust_max", "command_norm_max", "command_timeout", "command_ramp", "heading_gain",
    "orthonormality_tol", "vp_step_fraction",
)  # fmt: skip


def _point3(value: Any, name: str) -> np.ndarray:
    """A 3-vector that is a point or a velocity (x, xdot, q, y): exactly 3 numbers."""
    return _numbers(value, name, _SHAPE3)


# Control rate (Hz) from which OnboardConfig.from_config limits the VP step near an
# obstacle instead of splitting it (docs/firmware.md item 5: at 200 Hz the limit alone
# follows the exact VP as closely as 8 sub-steps; at 100 Hz it lags by 2 cm, at 50 Hz 0.8 m).
SUBSTEP_RATE_HZ = 200.0


@dataclass(frozen=True)
class OnboardConfig:
    """Python twin of ``qs_onboard_config_t`` (SI units; see qs_runtime.h).

    Build it from a project configuration with :meth:`from_config`: ``command_norm_max``
    (the bound on ``||q(k)||`` the onboard enforces) is the configuration's ``[teleop]
    q_max``, the one Prop. 1 (17) was checked with; runtime-only fields default to:
    ``thrust_min = 0.1 m g``, ``thrust_max = 2.5 m g``, ``rate_max = 3 rad/s`` per axis,
    ``command_timeout = 0.5 s``, ``command_ramp = 1 s``, heading hold with gain ``1 /s``
    towards ``psi_ref = 0`` (``heading_ref = (1, 0)``), ``orthonormality_tol = 1e-3``,
    ``vp_step_fraction = 0.25``, ``vp_max_substeps = 1`` (the VP step near an obstacle is
    limited, never split: one VP evaluation per step; the README's default rows).
    :meth:`from_config` sets ``vp_max_substeps = 8`` where ``[link] control_rate_hz`` is
    below 200 Hz: there the limit alone lags the exact VP near an obstacle and sub-steps
    follow it (docs/firmware.md item 5, measured at 200, 100 and 50 Hz).

    ``heading_mode`` is ``"hold"`` or ``"external"`` (mapped to ``QS_HEADING_HOLD`` /
    ``QS_HEADING_EXTERNAL`` of the header), or a raw ``int`` passed through unchanged (to
    exercise the range check).  Unused obstacle slots are written with ``gain = 0``.

    Construction checks the types (the runtime's init checks the ranges, naming the bound):
    every scalar a real number, ``vp_max_substeps`` an integer, vectors of 3 numbers (a limit
    or gain per axis may be one number for all three), ``heading_ref`` 2 numbers, each
    obstacle ``(position, r_in, r_out, gain)``; a ``TypeError`` or ``ValueError`` names the
    field otherwise.
    """

    m: float
    g: float
    b: float
    k: float
    gamma: float
    alpha: float
    eps: float
    eta: float
    bp: float
    epsbar: float
    thrust_min: float
    thrust_max: float
    command_norm_max: float
    obstacles: tuple[Obstacle, ...] = ()
    rate_max: tuple[float, float, float] = (3.0, 3.0, 3.0)
    command_timeout: float = 0.5
    command_ramp: float = 1.0
    heading_mode: str | int = "hold"
    heading_gain: float = 1.0
    heading_ref: tuple[float, float] = (1.0, 0.0)
    orthonormality_tol: float = 1e-3
    vp_step_fraction: float = 0.25
    vp_max_substeps: int = 1

    @classmethod
    def from_config(cls, config: Config, **overrides: Any) -> OnboardConfig:
        """Gains, teleoperation parameters and obstacles of ``config`` plus defaults.

        Parameters
        ----------
        config : quadstep.config.Config
            E.g. ``quadstep.config.load("examples/hummingbird.toml")``.
        **overrides
            Any field of this class.

        Returns
        -------
        OnboardConfig
            The configuration.
        """
        mg = config.m * config.g
        values: dict[str, Any] = dict(
            m=config.m,
            g=config.g,
            b=config.b,
            k=config.k,
            gamma=config.gamma,
            alpha=config.alpha,
            eps=config.eps,
            eta=config.eta,
            bp=config.bp,
            epsbar=config.epsbar,
            thrust_min=0.1 * mg,
            thrust_max=2.5 * mg,
            command_norm_max=config.q_max,
            obstacles=tuple(config.obstacles),
            vp_max_substeps=1 if config.link.control_rate_hz >= SUBSTEP_RATE_HZ else 8,
        )
        values.update(overrides)
        return cls(**values)

    def __post_init__(self) -> None:
        """Check the field types and store scalars as floats, vectors as float tuples and
        obstacles as :class:`quadstep.config.Obstacle`."""
        put = object.__setattr__  # frozen
        for name in _ONBOARD_REALS:
            put(self, name, _real(getattr(self, name), f"OnboardConfig.{name}"))
        put(self, "obstacles", tuple(_obstacle(o, j) for j, o in enumerate(self.obstacles)))
        put(self, "rate_max", _vec3(self.rate_max, "OnboardConfig.rate_max"))
        ref = _numbers(self.heading_ref, "OnboardConfig.heading_ref (cos, sin)", ((2,),))
        put(self, "heading_ref", (float(ref[0]), float(ref[1])))
        if not isinstance(self.heading_mode, str):
            put(
                self,
                "heading_mode",
                _integer(self.heading_mode, "OnboardConfig.heading_mode", _INT_MIN, _INT_MAX),
            )
        put(
            self,
            "vp_max_substeps",
            _integer(self.vp_max_substeps, "OnboardConfig.vp_max_substeps", _INT_MIN, _INT_MAX),
        )

    def replace(self, **changes: Any) -> OnboardConfig:
        """A copy with some fields changed (see :func:`dataclasses.replace`)."""
        return dataclasses.replace(self, **changes)

    @property
    def gains(self) -> tuple[float, float, float, float, float, float, float]:
        """``(m, g, b, k, gamma, alpha, eps)`` as in ``qs_controller``."""
        return (self.m, self.g, self.b, self.k, self.gamma, self.alpha, self.eps)

    def obstacle_matrix(self, slots: int = 4) -> np.ndarray:
        """Obstacle columns ``(p_o, r_in, r_out, gain)`` as ``qs_vp`` takes them.

        Parameters
        ----------
        slots : int
            Number of columns (``QS_MAX_OBSTACLES``); unused ones have gain 0.

        Returns
        -------
        ndarray, shape (6, slots)
            Unused columns are ``(0, 0, 0, 1, 2, 0)``.
        """
        if len(self.obstacles) > slots:
            raise ValueError(
                f"{len(self.obstacles)} obstacles configured, more than the runtime's "
                f"QS_MAX_OBSTACLES = {slots} slots"
            )
        mat = np.zeros((6, slots))
        mat[3, :], mat[4, :] = 1.0, 2.0
        for j, o in enumerate(self.obstacles):
            mat[:, j] = (*o.position, o.r_in, o.r_out, o.gain)
        return mat


def _obstacle(o: Any, j: int) -> Obstacle:
    """Obstacle ``j`` of a configuration as :class:`quadstep.config.Obstacle`."""
    if isinstance(o, Obstacle):
        return o
    if isinstance(o, str) or not isinstance(o, Sequence) or len(o) != 4:
        raise ValueError(f"OnboardConfig.obstacles[{j}] must be (position, r_in, r_out, gain)")
    name = f"OnboardConfig.obstacles[{j}]"
    return Obstacle(
        _vec3(o[0], f"{name} position", per_axis=False),
        _real(o[1], f"{name} r_in"),
        _real(o[2], f"{name} r_out"),
        _real(o[3], f"{name} gain"),
    )


@dataclass(frozen=True)
class MasterConfig:
    """Python twin of ``qs_master_config_t`` (diagonal gains of (19), PSPM reservoir).

    Construction checks the types (``B``, ``K1``, ``K``: 3 numbers or one for every axis;
    ``q0``: 3 numbers; ``E0``, ``E_max``: real numbers); ``qs_master_init`` checks the ranges.
    """

    B: tuple[float, float, float]
    K1: tuple[float, float, float]
    K: tuple[float, float, float]
    E0: float
    E_max: float
    q0: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def from_config(cls, config: Config, **overrides: Any) -> MasterConfig:
        """``[master]`` gains and ``[pspm]`` reservoir of ``config``; ``q0`` defaults to 0."""
        values: dict[str, Any] = dict(
            B=config.B, K1=config.K1, K=config.K, E0=config.E0, E_max=config.E_max
        )
        values.update(overrides)
        return cls(**values)

    def __post_init__(self) -> None:
        """Check the field types; store vectors as float tuples."""
        put = object.__setattr__  # frozen
        for name in ("B", "K1", "K"):
            put(self, name, _vec3(getattr(self, name), f"MasterConfig.{name}"))
        put(self, "q0", _vec3(self.q0, "MasterConfig.q0", per_axis=False))
        put(self, "E0", _real(self.E0, "MasterConfig.E0"))
        put(self, "E_max", _real(self.E_max, "MasterConfig.E_max"))


# --------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------


class OnboardOutput(NamedTuple):
    """One ``qs_onboard_step``: its status and ``qs_onboard_output_t`` (fresh arrays)."""

    status: int
    lam: float
    w: np.ndarray
    y: np.ndarray
    v_e: np.ndarray
    p: np.ndarray
    pdot: np.ndarray
    phi: float
    flags: int


class MasterStep(NamedTuple):
    """One ``qs_master_step``: status and coupling torque ``tau`` of (19)."""

    status: int
    tau: np.ndarray


# --------------------------------------------------------------------------------------
# the library
# --------------------------------------------------------------------------------------


class FirmwareLibrary:
    """The compiled firmware runtime of one precision.

    Attributes
    ----------
    precision : str
        ``"float"`` or ``"double"``.
    dtype : numpy.dtype
        ``float32`` or ``float64`` (``qs_real``).
    ffi, lib
        cffi objects; ``lib`` has every ``qs_*`` function and ``QS_*`` constant of the header.
    cdef : str
        The declarations (derived from the header, see :func:`runtime_cdef`).
    compile_flags : tuple of str
        Flags the extension was compiled with.
    sources : tuple of pathlib.Path
        C files compiled in.
    extension : quadstep.codegen.bindings.BuiltExtension
        Build details (path, key, whether this load compiled it).
    constants : dict of str to int
        Every ``QS_*`` integer constant of the header, read from the compiled library.
    flag_bits : dict of str to int
        The ``QS_FLAG_*`` single bits (``QS_FLAG_FAULT``, a mask, excluded).
    """

    def __init__(
        self,
        extension: bindings.BuiltExtension,
        precision: str,
        cdef: str,
        compile_flags: tuple[str, ...],
        sources: Sequence[Path],
    ) -> None:
        self.extension = extension
        self.precision = precision
        self.dtype = _DTYPE[precision]
        self.real = _REAL[precision]
        self.ffi = extension.module.ffi
        self.lib = extension.module.lib
        self.cdef = cdef
        self.compile_flags = compile_flags
        self.sources = tuple(sources)
        self.constants = {name: int(getattr(self.lib, name)) for name in header_constants()}
        self.flag_bits = {
            n: v
            for n, v in self.constants.items()
            if n.startswith("QS_FLAG_") and v > 0 and v & (v - 1) == 0
        }
        self.max_obstacles = self.constants["QS_MAX_OBSTACLES"]

    def __repr__(self) -> str:
        return f"<FirmwareLibrary {self.precision} {self.extension.path.name}>"

    # ---- diagnostics ------------------------------------------------------------------

    def status_string(self, code: int) -> str:
        """``qs_status_string(code)`` (for ``QS_ERR_GAIN(i)``: the condition's key)."""
        return self.ffi.string(self.lib.qs_status_string(int(code))).decode()

    def status_format(self, code: int) -> str:
        """``qs_status_format(code, ...)``: the full sentence (key and label of a gain code)."""
        n = int(self.lib.qs_status_format(int(code), self.ffi.NULL, 0))
        buf = self.ffi.new("char[]", n + 1)
        self.lib.qs_status_format(int(code), buf, n + 1)
        return self.ffi.string(buf).decode()

    def gain_condition_label(self, i: int) -> str | None:
        """``qs_gain_condition_label(i)``, or ``None`` out of range."""
        label = self.lib.qs_gain_condition_label(int(i))
        return None if label == self.ffi.NULL else self.ffi.string(label).decode()

    def config_problem(self, config: OnboardConfig | MasterConfig) -> str | None:
        """``qs_onboard_config_problem`` / ``qs_master_config_problem``: the first failing
        range check, or ``None``."""
        if isinstance(config, MasterConfig):
            text = self.lib.qs_master_config_problem(self.master_config_struct(config))
        else:
            text = self.lib.qs_onboard_config_problem(self.onboard_config_struct(config))
        return None if text == self.ffi.NULL else self.ffi.string(text).decode()

    def flag_names(self, flags: int) -> tuple[str, ...]:
        """Names of the ``QS_FLAG_*`` bits set in ``flags`` (in bit order)."""
        return tuple(
            n for n, v in sorted(self.flag_bits.items(), key=lambda kv: kv[1]) if flags & v
        )

    def onboard_init_message(self, status: int, config: OnboardConfig | None = None) -> str:
        """Why ``qs_onboard_init`` returned ``status``, in init's terms.

        ``qs_status_format`` words ``QS_ERR_INPUT`` and ``QS_ERR_NUMERIC`` for the step
        ("safe command output"); init's causes are its initial state (qs_runtime.h).
        ``QS_ERR_CONFIG`` is followed by the failing range check of ``config`` if given.

        Parameters
        ----------
        status : int
            The return value of ``qs_onboard_init``.
        config : OnboardConfig, optional
            The configuration it was given.

        Returns
        -------
        str
            The message.
        """
        for code, cause in _INIT_CAUSES.items():
            if status == getattr(self.lib, code):
                return cause
        message = self.status_format(status)
        if status == self.lib.QS_ERR_CONFIG and config is not None:
            message += f" ({self.config_problem(config)})"
        return message

    def gain_condition(self, code: int) -> int | None:
        """``i`` if ``code == QS_ERR_GAIN(i)``, else ``None``."""
        return -100 - int(code) if int(code) <= -100 else None

    # ---- structs ----------------------------------------------------------------------

    def onboard_config_struct(self, config: OnboardConfig) -> Any:
        """A fresh ``qs_onboard_config_t*`` filled from ``config``."""
        c = self.ffi.new("qs_onboard_config_t*")
        for name in ("m", "g", "b", "k", "gamma", "alpha", "eps", "eta", "bp", "epsbar"):
            setattr(c, name, getattr(config, name))
        try:
            mat = config.obstacle_matrix(self.max_obstacles)
        except ValueError as exc:
            status = int(self.lib.QS_ERR_CONFIG)
            raise FirmwareError("the onboard configuration", status, str(exc)) from None
        for j in range(self.max_obstacles):
            o = c.obstacles[j]
            o.position[0], o.position[1], o.position[2] = mat[0:3, j]
            o.r_in, o.r_out, o.gain = mat[3, j], mat[4, j], mat[5, j]
        c.thrust_min, c.thrust_max = config.thrust_min, config.thrust_max
        for i in range(3):
            c.rate_max[i] = config.rate_max[i]
        c.command_timeout, c.command_ramp = config.command_timeout, config.command_ramp
        c.command_norm_max = config.command_norm_max
        mode = config.heading_mode
        if isinstance(mode, str):
            modes = {"hold": self.lib.QS_HEADING_HOLD, "external": self.lib.QS_HEADING_EXTERNAL}
            if mode not in modes:
                raise ValueError(f"heading_mode must be 'hold' or 'external', got {mode!r}")
            mode = modes[mode]
        c.heading_mode = int(mode)
        c.heading_gain = config.heading_gain
        c.heading_ref_cos, c.heading_ref_sin = config.heading_ref
        c.orthonormality_tol = config.orthonormality_tol
        c.vp_step_fraction = config.vp_step_fraction
        c.vp_max_substeps = int(config.vp_max_substeps)
        return c

    def master_config_struct(self, config: MasterConfig) -> Any:
        """A fresh ``qs_master_config_t*`` filled from ``config``."""
        c = self.ffi.new("qs_master_config_t*")
        for name in ("B", "K1", "K", "q0"):
            arr = getattr(c, name)
            for i, v in enumerate(getattr(config, name)):
                arr[i] = v
        c.E0, c.E_max = config.E0, config.E_max
        return c

    def array_view(self, cdata: Any, count: int) -> np.ndarray:
        """A writable numpy view of the first ``count`` ``qs_real`` of ``cdata``.

        ``cdata`` is a ``qs_real[N]`` array or a pointer to one (e.g. ``ffi.addressof(s,
        "p")``), so that its extent is known.

        Raises
        ------
        TypeError
            If ``cdata`` is neither (a bare ``qs_real*`` has no known extent).
        ValueError
            If ``count`` is not in ``[0, N]`` (a longer view would read past the array).
        """
        ctype = self.ffi.typeof(cdata)
        array = ctype.item if ctype.kind == "pointer" else ctype
        real = self.ffi.typeof("qs_real")
        if array.kind != "array" or array.item != real or array.length is None:
            raise TypeError(f"array_view needs a qs_real[N] array or a pointer to one, got {ctype}")
        count = _integer(count, "array_view count", 0, array.length, f"the extent of {array}")
        size = self.dtype.itemsize * count
        return np.frombuffer(self.ffi.buffer(cdata, size), dtype=self.dtype)

    # ---- objects ----------------------------------------------------------------------

    def onboard(
        self,
        config: OnboardConfig,
        x0: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        xdot0: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        R0: Sequence[float] | np.ndarray | None = None,
    ) -> Onboard:
        """``qs_onboard_init``; see :class:`Onboard`."""
        return Onboard(self, config, x0, xdot0, R0)

    def init_status(
        self,
        config: OnboardConfig,
        x0: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        xdot0: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        R0: Sequence[float] | np.ndarray | None = None,
    ) -> tuple[int, Any]:
        """Call ``qs_onboard_init`` without raising: ``(status, qs_onboard_t*)``."""
        state = self.ffi.new("qs_onboard_t*")
        cfg = self.onboard_config_struct(config)
        x = self.ffi.new("qs_real[3]", [float(v) for v in _point3(x0, "x0")])
        v = self.ffi.new("qs_real[3]", [float(u) for u in _point3(xdot0, "xdot0")])
        R = self.ffi.new("qs_real[9]", [float(u) for u in _column_major(R0, "R0")])
        return int(self.lib.qs_onboard_init(state, cfg, x, v, R)), state

    def master(self, config: MasterConfig) -> Master:
        """``qs_master_init``; see :class:`Master`."""
        return Master(self, config)


_R_SHAPES = ((3, 3), (9,))


def _column_major(R: Sequence[float] | np.ndarray | None, name: str = "R") -> np.ndarray:
    """``R`` (3x3, or 9 numbers already column-major) as 9 column-major floats."""
    if R is None:
        return np.eye(3).ravel()
    arr = _numbers(R, f"{name} (3x3, or 9 column-major numbers)", _R_SHAPES).astype(float)
    return arr.ravel(order="F") if arr.shape == (3, 3) else arr


_INIT_CAUSES = {  # qs_onboard_init's documented causes of these codes (qs_runtime.h)
    "QS_ERR_INPUT": "the initial state: x0, xdot0 or R0 not finite, or R0 not orthonormal within "
    "orthonormality_tol with det R0 > 0",
    "QS_ERR_NUMERIC": "the VP's derivatives or lambda(0) at the initial state are not "
    "finite (e.g. x0 on or inside an active obstacle's r_in)",
}


class Onboard:
    """A ``qs_onboard_t`` (the slave/UAV side) with ``qs_onboard_init`` done.

    Parameters
    ----------
    fw : FirmwareLibrary
        The runtime.
    config : OnboardConfig
        Configuration.
    x0, xdot0 : array_like, shape (3,)
        Initial measured position and velocity (NED).
    R0 : array_like, shape (3, 3), optional
        Initial attitude (identity by default); a flat 9-vector is taken as column-major.

    Raises
    ------
    FirmwareError
        If init refuses the configuration (``QS_ERR_CONFIG``, ``QS_ERR_GAIN(i)``, ...).

    Attributes
    ----------
    state : cdata ``qs_onboard_t*``
        The raw state (``state.cfg``, ``state.mailbox``, ...), live.
    """

    def __init__(
        self,
        fw: FirmwareLibrary,
        config: OnboardConfig,
        x0: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        xdot0: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        R0: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        self.fw, self.config = fw, config
        status, self.state = fw.init_status(config, x0, xdot0, R0)
        if status != fw.lib.QS_OK:
            raise FirmwareError("qs_onboard_init", status, fw.onboard_init_message(status, config))
        ffi = fw.ffi
        self._lib_step = fw.lib.qs_onboard_step
        self._lib_cmd = fw.lib.qs_onboard_on_command
        self._x, self._xdot = ffi.new("qs_real[3]"), ffi.new("qs_real[3]")
        self._R, self._q = ffi.new("qs_real[9]"), ffi.new("qs_real[3]")
        self._out = ffi.new("qs_onboard_output_t*")
        self._xv, self._xdotv = fw.array_view(self._x, 3), fw.array_view(self._xdot, 3)
        self._Rv, self._qv = fw.array_view(self._R, 9), fw.array_view(self._q, 3)
        self._Rm = self._Rv.reshape((3, 3), order="F")  # column-major view
        out = self._out
        view = fw.array_view
        self._ov = {n: view(ffi.addressof(out[0], n), 3) for n in ("w", "y", "v_e", "p", "pdot")}
        s = self.state
        self._sv = {n: view(ffi.addressof(s[0], n), 3) for n in ("qbar", "qbar_dot", "p", "q_used")}
        fields = {name for name, _ in ffi.typeof("qs_onboard_t").fields}
        self._has_reader_copy = {
            "cmd_q", "cmd_t", "cmd_seq", "cmd_valid", "cmd_limited", "stamps_ahead"
        } <= fields  # fmt: skip

    # ---- calls ------------------------------------------------------------------------

    def on_command(self, q: Sequence[float] | np.ndarray, seq: int, t: float) -> int:
        """``qs_onboard_on_command``: returns ``QS_OK``, ``QS_ERR_STALE`` or ``QS_ERR_INPUT``
        (``QS_ERR_CONFIG`` only for a state init refused, which this class never holds).

        Raises
        ------
        TypeError, ValueError
            If ``q`` is not 3 real numbers, ``seq`` not an integer in ``[0, 2**64 - 1]``
            (``uint64_t``) or ``t`` not a real number.
        """
        self._qv[:] = _point3(q, "q")
        seq = _integer(seq, "seq", 0, _SEQ_MAX)
        return int(self._lib_cmd(self.state, self._q, seq, _real(t, "t")))

    def set_yaw_rate(self, w3: float) -> int:
        """``qs_onboard_set_yaw_rate`` (used with ``heading_mode = "external"``).

        Raises
        ------
        TypeError
            If ``w3`` is not a real number.
        """
        return int(self.fw.lib.qs_onboard_set_yaw_rate(self.state, _real(w3, "w3")))

    def set_period(self, dt: float) -> int:
        """``qs_onboard_set_period``: keep the filter transition for steps of ``dt`` s.

        Optional, for a fixed-rate loop: no step of that length evaluates the exponential
        of the filter (12); results are bit for bit those without the call.

        Raises
        ------
        TypeError
            If ``dt`` is not a real number.
        """
        return int(self.fw.lib.qs_onboard_set_period(self.state, _real(dt, "dt")))

    def step(
        self,
        x: Sequence[float] | np.ndarray,
        xdot: Sequence[float] | np.ndarray,
        R: Sequence[float] | np.ndarray,
        dt: float,
    ) -> OnboardOutput:
        """``qs_onboard_step`` with measured ``x``, ``xdot`` and ``R`` (3x3, or 9 column-major).

        Returns
        -------
        OnboardOutput
            Status (``QS_OK``, ``QS_ERR_INPUT`` or ``QS_ERR_NUMERIC``) and the output struct.
            Faults do not raise: the output is then the safe command.

        Raises
        ------
        TypeError, ValueError
            If ``x`` or ``xdot`` is not 3 real numbers, ``R`` not 3x3 or 9 of them, or ``dt``
            not a real number.
        """
        self._xv[:] = _point3(x, "x")
        self._xdotv[:] = _point3(xdot, "xdot")
        R = _numbers(R, "R (3x3, or 9 column-major numbers)", _R_SHAPES)
        if R.ndim == 2:
            self._Rm[...] = R
        else:
            self._Rv[:] = R
        dt = _real(dt, "dt")
        status = int(self._lib_step(self.state, self._x, self._xdot, self._R, dt, self._out))
        o, ov = self._out, self._ov
        return OnboardOutput(
            status,
            float(o.lam),
            ov["w"].copy(),
            ov["y"].copy(),
            ov["v_e"].copy(),
            ov["p"].copy(),
            ov["pdot"].copy(),
            float(o.phi),
            int(o.flags),
        )

    # ---- state ------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """``s->time`` [s]."""
        return float(self.state.time)

    @property
    def lam(self) -> float:
        """Thrust integrator state ``lambda`` [N]."""
        return float(self.state.lam)

    @property
    def qbar(self) -> np.ndarray:
        """Filter output (12) (copy)."""
        return self._sv["qbar"].copy()

    @property
    def qbar_dot(self) -> np.ndarray:
        """Filter velocity (copy)."""
        return self._sv["qbar_dot"].copy()

    @property
    def p(self) -> np.ndarray:
        """VP position (11) (copy)."""
        return self._sv["p"].copy()

    @property
    def q_used(self) -> np.ndarray:
        """``q(k)`` fed to the filter in the last step (copy)."""
        return self._sv["q_used"].copy()

    @property
    def flags(self) -> int:
        """Flags of the last step."""
        return int(self.state.flags)

    @property
    def steps(self) -> int:
        """Completed steps without fault."""
        return int(self.state.steps)

    @property
    def faults(self) -> int:
        """Steps that returned a safe command."""
        return int(self.state.faults)

    @property
    def accepted(self) -> int:
        """Master packets accepted by the mailbox."""
        return int(self.state.mailbox.accepted)

    @property
    def ignored(self) -> int:
        """Master packets ignored (stale, duplicate or non-finite)."""
        return int(self.state.mailbox.ignored)

    def snapshot(self) -> dict[str, Any]:
        """The whole state as Python numbers and fresh arrays.

        Keys: ``time lam qbar qbar_dot p q_used w3_external flags steps faults`` and
        ``mailbox`` (a dict of its fields); the reader's copy of the last command
        (``cmd_q``, ``cmd_t``, ``cmd_seq``, ``cmd_valid``, ``cmd_limited``,
        ``stamps_ahead``) when the struct has it; step item 5's provisional move
        (``vp_pending``, ``vp_pending_floor``, ``vp_move_start`` and ``vp_move_start_eval``,
        a dict ``pdot pddot pdddot grad_phi phi`` of the evaluation at its start).
        """
        s, mb = self.state, self.state.mailbox
        ev = s.vp_move_start_eval

        def vec(v: Any) -> np.ndarray:
            return np.array([v[0], v[1], v[2]], dtype=self.fw.dtype)

        extra: dict[str, Any] = {}
        if self._has_reader_copy:
            extra = {
                "cmd_q": np.array([s.cmd_q[0], s.cmd_q[1], s.cmd_q[2]], dtype=self.fw.dtype),
                "cmd_t": float(s.cmd_t),
                "cmd_seq": int(s.cmd_seq),
                "cmd_valid": int(s.cmd_valid),
                "cmd_limited": int(s.cmd_limited),
                "stamps_ahead": int(s.stamps_ahead),
            }
        return {
            **extra,
            "time": float(s.time),
            "lam": float(s.lam),
            "qbar": self.qbar,
            "qbar_dot": self.qbar_dot,
            "p": self.p,
            "q_used": self.q_used,
            "w3_external": float(s.w3_external),
            "flags": int(s.flags),
            "steps": int(s.steps),
            "faults": int(s.faults),
            "vp_pending": int(s.vp_pending),
            "vp_pending_floor": float(s.vp_pending_floor),
            "vp_move_start": vec(s.vp_move_start),
            "vp_move_start_eval": {
                "pdot": vec(ev.pdot),
                "pddot": vec(ev.pddot),
                "pdddot": vec(ev.pdddot),
                "grad_phi": vec(ev.grad_phi),
                "phi": float(ev.phi),
            },
            "mailbox": {
                "generation": int(mb.generation),
                "q": np.array([mb.q[0], mb.q[1], mb.q[2]], dtype=self.fw.dtype),
                "t": float(mb.t),
                "seq": int(mb.seq),
                "accepted": int(mb.accepted),
                "ignored": int(mb.ignored),
                "has_command": int(mb.has_command),
            },
        }


class Master:
    """A ``qs_master_t`` (haptic-device side) with ``qs_master_init`` done.

    Raises
    ------
    FirmwareError
        If init refuses the configuration.
    """

    def __init__(self, fw: FirmwareLibrary, config: MasterConfig) -> None:
        self.fw, self.config = fw, config
        ffi = fw.ffi
        self.state = ffi.new("qs_master_t*")
        self._cfg = fw.master_config_struct(config)
        status = int(fw.lib.qs_master_init(self.state, self._cfg))
        if status != fw.lib.QS_OK:
            message = fw.status_format(status)
            if status == fw.lib.QS_ERR_CONFIG:
                message += f" ({fw.config_problem(config)})"
            raise FirmwareError("qs_master_init", status, message)
        self._q, self._qdot = ffi.new("qs_real[3]"), ffi.new("qs_real[3]")
        self._y, self._tau = ffi.new("qs_real[3]"), ffi.new("qs_real[3]")
        view = fw.array_view
        self._qv, self._qdotv = view(self._q, 3), view(self._qdot, 3)
        self._yv, self._tauv = view(self._y, 3), view(self._tau, 3)
        s = self.state
        self._sv = {n: view(ffi.addressof(s[0], n), 3) for n in ("ybar", "q_last", "q_hi", "q_lo")}

    def step(
        self, q: Sequence[float] | np.ndarray, qdot: Sequence[float] | np.ndarray, dt: float
    ) -> MasterStep:
        """``qs_master_step``: records ``q`` and returns ``tau`` of (19).

        Raises
        ------
        TypeError, ValueError
            If ``q`` or ``qdot`` is not 3 real numbers, or ``dt`` not a real number.
        """
        self._qv[:] = _point3(q, "q")
        self._qdotv[:] = _point3(qdot, "qdot")
        dt = _real(dt, "dt")
        status = int(self.fw.lib.qs_master_step(self.state, self._q, self._qdot, dt, self._tau))
        return MasterStep(status, self._tauv.copy())

    def on_feedback(self, y: Sequence[float] | np.ndarray, t_k: float) -> int:
        """``qs_master_on_feedback``: PSPM over the interval closed at ``t_k``.

        Raises
        ------
        TypeError, ValueError
            If ``y`` is not 3 real numbers, or ``t_k`` not a real number.
        """
        self._yv[:] = _point3(y, "y")
        return int(self.fw.lib.qs_master_on_feedback(self.state, self._y, _real(t_k, "t_k")))

    @property
    def E(self) -> float:
        """Reservoir ``E(k)`` [J]."""
        return float(self.state.E)

    @property
    def ybar(self) -> np.ndarray:
        """Modulated set-position (copy)."""
        return self._sv["ybar"].copy()

    def snapshot(self) -> dict[str, Any]:
        """The whole state as Python numbers and fresh arrays."""
        s = self.state
        out: dict[str, Any] = {n: v.copy() for n, v in self._sv.items()}
        for n in ("time", "E", "t_last", "Dmin_last", "discarded"):
            out[n] = float(getattr(s, n))
        for n in ("feedbacks", "projections", "flags", "stamps_ahead"):
            out[n] = int(getattr(s, n))
        return out
