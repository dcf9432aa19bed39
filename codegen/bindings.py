"""cffi bindings of ``generated/``: compile the C once, call it from NumPy.

Data flows one way: this module reads only ``generated/manifest.json`` and the C files
next to it; it never imports :mod:`~quadstep.codegen.emit`, the catalogue or
:mod:`quadstep.symbolic`, so the C that is tested from Python is exactly the C that goes
into the firmware.

For every function ``qs_NAME`` of the manifest (both the double and the ``_f32``
variant) a small wrapper, written here as C source, adds two flat entry points::

    int qsw_NAME(const T* in, T* out);                 /* one evaluation */
    int qsw_NAME_batch(const T* in, T* out, long n);   /* n contiguous records */

where ``T`` is ``double`` or ``float``, ``in`` holds all inputs concatenated in argument
order (each matrix column-major) and ``out`` likewise all outputs.  The wrapper sets up
the ``arg``/``res`` pointer arrays and static-size work arrays on the stack (sizes from
the manifest; when a function is first used they are verified against ``qs_NAME_work()``,
and every argument's name and shape against ``qs_NAME_name_in/out`` and
``qs_NAME_sparsity_in/out``).

The extension is built on first use by :func:`ensure_extension`, cached under a key that
hashes every input of the build (sources, headers, wrapper, cdef, flags, cffi and Python
versions) and imported from the cache with :mod:`importlib`; a change in ``generated/``
gives a new key and hence a rebuild.  Builds go to a private temporary directory that is
renamed into place atomically, so concurrent processes do not step on each other.  The
same machinery serves any other C library (e.g. the hand-written ``firmware_c`` runtime)
through :func:`build_extension`.

Examples
--------
>>> from quadstep.codegen import bindings
>>> lib = bindings.load()                                   # doctest: +SKIP
>>> f = lib.function("qs_controller")                       # doctest: +SKIP
>>> outputs = f(*inputs)                                    # doctest: +SKIP
>>> f.in_buffer[:] = flat_inputs; status = f.call_flat(); f.out_buffer  # doctest: +SKIP
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import os
import platform
import re
import shutil
import sys
import sysconfig
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, NamedTuple

import cffi
import numpy as np

__all__ = [
    "COMPILE_FLAGS",
    "BuiltExtension",
    "CompiledFunction",
    "Library",
    "build_extension",
    "default_cache_dir",
    "ensure_extension",
    "load",
    "resolve_generated_dir",
]

REPO_ROOT = Path(__file__).resolve().parent.parent
"""The repository (the folder holding ``codegen/`` and ``generated/``)."""

COMPILE_FLAGS: tuple[str, ...] = ("-O2", "-std=c99", "-ffp-contract=off")
"""Extra compiler flags; ``-ffp-contract=off`` forbids FMA contraction so that results
match CasADi's evaluation to the last bit wherever libm agrees."""

_NAME_RE = re.compile(r"qs_[A-Za-z0-9_]+")
_LOADED: dict[str, ModuleType] = {}


# --------------------------------------------------------------------------------------
# locations
# --------------------------------------------------------------------------------------


def resolve_generated_dir(path: str | os.PathLike[str] | None = None) -> Path:
    """Directory of the generated C files.

    Parameters
    ----------
    path : path-like, optional
        Explicit directory; wins over everything else.

    Returns
    -------
    pathlib.Path
        ``path``, else ``$QUADSTEP_GENERATED_DIR``, else ``<repo>/generated``.
    """
    if path is not None:
        return Path(path)
    env = os.environ.get("QUADSTEP_GENERATED_DIR")
    if env:
        return Path(env)
    return REPO_ROOT / "generated"


def _usable_dir(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK | os.X_OK)


def default_cache_dir() -> Path:
    """Directory where compiled extensions are cached.

    Returns
    -------
    pathlib.Path
        ``$QUADSTEP_CACHE_DIR`` if set, else ``<repo>/build/cffi`` if it can be created
        and written, else ``~/.cache/quadstep``.
    """
    env = os.environ.get("QUADSTEP_CACHE_DIR")
    if env:
        return Path(env)
    repo_cache = REPO_ROOT / "build" / "cffi"
    if _usable_dir(repo_cache):
        return repo_cache
    return Path.home() / ".cache" / "quadstep"


# --------------------------------------------------------------------------------------
# generic build-and-cache machinery
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BuiltExtension:
    """A compiled and imported cffi extension.

    Attributes
    ----------
    module : module
        The imported extension, with ``.ffi`` and ``.lib``.
    path : pathlib.Path
        The shared object in the cache.
    key : str
        Hex digest of every build input; part of the module name.
    built : bool
        Whether this call compiled it (``False``: cache hit on disk or in memory).
    """

    module: ModuleType
    path: Path
    key: str
    built: bool


def _digest_inputs(
    module_name: str,
    sources: Sequence[Path],
    include_dirs: Sequence[Path],
    cdef: str,
    wrapper_source: str,
    extra_files: Sequence[Path],
    flags: Sequence[str] = COMPILE_FLAGS,
) -> str:
    h = hashlib.sha256()

    def feed(label: str, data: bytes) -> None:
        h.update(f"{label}:{len(data)}:".encode())
        h.update(data)

    feed("module", module_name.encode())
    feed("cdef", cdef.encode())
    feed("wrapper", wrapper_source.encode())
    feed("flags", "\0".join(flags).encode())
    feed("cffi", cffi.__version__.encode())
    feed("python", sys.version.encode())
    feed("abi", str(sysconfig.get_config_var("EXT_SUFFIX")).encode())
    feed("platform", platform.platform().encode())
    for var in ("CC", "CFLAGS", "CPPFLAGS", "LDFLAGS"):
        feed(f"env {var}", os.environ.get(var, "").encode())
    headers = sorted({p for d in include_dirs for p in Path(d).glob("*.h")})
    for kind, paths in (("source", sources), ("header", headers), ("extra", extra_files)):
        for p in paths:
            feed(f"{kind} {Path(p).name}", Path(p).read_bytes())
    return h.hexdigest()


def _shared_object(directory: Path, full_name: str) -> Path | None:
    suffix = sysconfig.get_config_var("EXT_SUFFIX") or ".so"
    candidate = directory / f"{full_name}{suffix}"
    return candidate if candidate.is_file() else None


def _import(full_name: str, so_path: Path) -> ModuleType:
    if full_name in _LOADED:
        return _LOADED[full_name]
    spec = importlib.util.spec_from_file_location(full_name, so_path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import the extension {so_path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules[full_name] = module
    _LOADED[full_name] = module
    return module


def _compile_into(
    final: Path,
    full_name: str,
    sources: Sequence[Path],
    include_dirs: Sequence[Path],
    cdef: str,
    wrapper_source: str,
    info: dict[str, Any],
    flags: Sequence[str] = COMPILE_FLAGS,
) -> None:
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{full_name}-", dir=final.parent))
    try:
        ffi = cffi.FFI()
        ffi.cdef(cdef)
        ffi.set_source(
            full_name,
            wrapper_source,
            sources=[str(Path(s).resolve()) for s in sources],
            include_dirs=[str(Path(d).resolve()) for d in include_dirs],
            extra_compile_args=list(flags),
            libraries=["m"],
        )
        work = tmp / "work"
        so = Path(ffi.compile(tmpdir=str(work), verbose=False))
        so.rename(tmp / so.name)
        shutil.rmtree(work)
        (tmp / "build_info.json").write_text(
            json.dumps(info, indent=2, sort_keys=True) + "\n", encoding="utf-8"
        )
        try:
            os.rename(tmp, final)
        except OSError:
            if _shared_object(final, full_name) is None:  # not a concurrent winner: real error
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def ensure_extension(
    module_name: str,
    sources: Sequence[Path],
    include_dirs: Sequence[Path],
    cdef: str,
    wrapper_source: str,
    *,
    extra_hash_files: Sequence[Path] = (),
    cache_dir: Path | None = None,
    extra_compile_args: Sequence[str] = (),
) -> BuiltExtension:
    """Build (if needed), cache and import a cffi API-mode extension.

    Parameters
    ----------
    module_name : str
        Base name; the imported module is ``<module_name>_<key[:16]>`` so that different
        builds can be loaded side by side in one process.
    sources : sequence of pathlib.Path
        C files compiled into the extension next to ``wrapper_source``.
    include_dirs : sequence of pathlib.Path
        Header directories; every ``*.h`` in them is part of the cache key.
    cdef : str
        cffi declarations of what Python may call.
    wrapper_source : str
        C source of the extension's own translation unit.
    extra_hash_files : sequence of pathlib.Path, optional
        Further files whose content must invalidate the cache (e.g. a manifest).
    cache_dir : pathlib.Path, optional
        Defaults to :func:`default_cache_dir`.
    extra_compile_args : sequence of str, optional
        Flags after :data:`COMPILE_FLAGS` for this build only (e.g. ``-DQS_REAL_DOUBLE=1``);
        part of the cache key.

    Returns
    -------
    BuiltExtension
        Module, shared-object path, key and whether it was compiled now.

    Notes
    -----
    The key hashes the module name, cdef, wrapper source, :data:`COMPILE_FLAGS`, the cffi
    and Python versions, the ABI suffix, the platform, ``CC``/``CFLAGS``/``CPPFLAGS``/
    ``LDFLAGS`` and the content of every source, header and extra file.
    """
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", module_name):
        raise ValueError(f"module name {module_name!r} is not a Python identifier")
    flags = (*COMPILE_FLAGS, *extra_compile_args)
    key = _digest_inputs(
        module_name, sources, include_dirs, cdef, wrapper_source, extra_hash_files, flags
    )
    full_name = f"{module_name}_{key[:16]}"
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    final = cache / full_name
    if full_name in _LOADED:
        so = _shared_object(final, full_name) or Path(_LOADED[full_name].__file__ or "")
        return BuiltExtension(_LOADED[full_name], so, key, built=False)
    so = _shared_object(final, full_name)
    built = False
    if so is None:
        if final.exists():  # a broken entry (e.g. an interrupted manual copy)
            shutil.rmtree(final, ignore_errors=True)
        info = {
            "module": full_name,
            "key": key,
            "sources": [Path(s).name for s in sources],
            "flags": list(flags),
            "cffi": cffi.__version__,
            "python": sys.version.split()[0],
        }
        _compile_into(final, full_name, sources, include_dirs, cdef, wrapper_source, info, flags)
        so = _shared_object(final, full_name)
        if so is None:
            raise RuntimeError(f"building {full_name} left no shared object in {final}")
        built = True
    return BuiltExtension(_import(full_name, so), so, key, built)


def build_extension(
    module_name: str,
    sources: Sequence[Path],
    include_dirs: Sequence[Path],
    cdef: str,
    wrapper_source: str,
) -> ModuleType:
    """Build (if needed) and import a cffi extension; see :func:`ensure_extension`.

    Parameters
    ----------
    module_name : str
        Base module name.
    sources : sequence of pathlib.Path
        C files to compile.
    include_dirs : sequence of pathlib.Path
        Header directories.
    cdef : str
        cffi declarations.
    wrapper_source : str
        C source of the extension's own translation unit.

    Returns
    -------
    module
        The imported extension (``.ffi``, ``.lib``).
    """
    return ensure_extension(module_name, sources, include_dirs, cdef, wrapper_source).module


# --------------------------------------------------------------------------------------
# the generated/ library
# --------------------------------------------------------------------------------------


class _ArgInfo(NamedTuple):
    name: str
    rows: int
    cols: int
    offset: int  # first element in the flat record
    stop: int  # offset + rows * cols
    size: int
    shape: tuple[int, ...]  # returned shape: (rows,) for a column, else (rows, cols)


class _FunctionInfo(NamedTuple):
    name: str
    real: str
    inputs: tuple[_ArgInfo, ...]
    outputs: tuple[_ArgInfo, ...]
    sz_arg: int
    sz_res: int
    sz_iw: int
    sz_w: int
    n_in: int  # scalars in one flat input record
    n_out: int

    @property
    def wrapper(self) -> str:
        return "qsw_" + self.name[3:]


def _arg_infos(entries: Sequence[dict[str, Any]], where: str) -> tuple[_ArgInfo, ...]:
    out, offset = [], 0
    for e in entries:
        rows, cols = int(e["rows"]), int(e["cols"])
        if rows < 0 or cols < 0:
            raise ValueError(f"{where}: argument {e['name']!r} has shape {rows}x{cols}")
        size = rows * cols
        shape = (rows,) if cols == 1 else (rows, cols)
        out.append(_ArgInfo(str(e["name"]), rows, cols, offset, offset + size, size, shape))
        offset += size
    return tuple(out)


def _parse_manifest(manifest: dict[str, Any], where: Path) -> tuple[_FunctionInfo, ...]:
    infos = []
    for e in manifest.get("functions", []):
        name = str(e["name"])
        if not _NAME_RE.fullmatch(name):
            raise ValueError(f"{where}: function name {name!r} does not match qs_[A-Za-z0-9_]+")
        real = str(e["real"])
        if real not in ("double", "float"):
            raise ValueError(f"{where}: {name} has real type {real!r}, not double or float")
        inputs = _arg_infos(e["inputs"], f"{where}: {name}")
        outputs = _arg_infos(e["outputs"], f"{where}: {name}")
        infos.append(
            _FunctionInfo(
                name=name,
                real=real,
                inputs=inputs,
                outputs=outputs,
                sz_arg=int(e["sz_arg"]),
                sz_res=int(e["sz_res"]),
                sz_iw=int(e["sz_iw"]),
                sz_w=int(e["sz_w"]),
                n_in=sum(a.size for a in inputs),
                n_out=sum(a.size for a in outputs),
            )
        )
    return tuple(infos)


def _wrapper_function(f: _FunctionInfo) -> str:
    t = f.real
    n_arg = max(f.sz_arg, len(f.inputs), 1)
    n_res = max(f.sz_res, len(f.outputs), 1)
    set_ptrs = [f"    arg[{i}] = x + {a.offset};" for i, a in enumerate(f.inputs)]
    set_ptrs += [f"    res[{i}] = y + {a.offset};" for i, a in enumerate(f.outputs)]
    decls = (
        f"  const {t}* arg[{n_arg}] = {{0}};\n"
        f"  {t}* res[{n_res}] = {{0}};\n"
        f"  casadi_int iw[{max(f.sz_iw, 1)}];\n"
        f"  {t} w[{max(f.sz_w, 1)}];\n"
    )
    body = "\n".join(set_ptrs)
    return (
        f"int {f.wrapper}(const {t}* in, {t}* out) {{\n"
        f"{decls}"
        f"  const {t}* x = in;\n"
        f"  {t}* y = out;\n"
        f"  {{\n{body}\n  }}\n"
        f"  return {f.name}(arg, res, iw, w, 0);\n"
        f"}}\n\n"
        f"int {f.wrapper}_batch(const {t}* in, {t}* out, long n) {{\n"
        f"{decls}"
        f"  long i;\n"
        f"  for (i = 0; i < n; ++i) {{\n"
        f"    const {t}* x = in + i * {f.n_in}L;\n"
        f"    {t}* y = out + i * {f.n_out}L;\n"
        f"    int flag;\n"
        f"{body}\n"
        f"    flag = {f.name}(arg, res, iw, w, 0);\n"
        f"    if (flag) return flag;\n"
        f"  }}\n"
        f"  return 0;\n"
        f"}}\n"
    )


def _wrapper_source(infos: Sequence[_FunctionInfo]) -> str:
    parts = ["/* quadstep.codegen.bindings: flat entry points over generated/. */"]
    parts += [f'#include "{f.name}.h"' for f in infos]
    parts.append("")
    parts += [_wrapper_function(f) for f in infos]
    return "\n".join(parts)


def _cdef(infos: Sequence[_FunctionInfo], casadi_int: str) -> str:
    ci = casadi_int
    lines = []
    for f in infos:
        t, n, w = f.real, f.name, f.wrapper
        lines += [
            f"int {w}(const {t}* in, {t}* out);",
            f"int {w}_batch(const {t}* in, {t}* out, long n);",
            f"int {n}(const {t}** arg, {t}** res, {ci}* iw, {t}* w, int mem);",
            f"int {n}_work({ci}* sz_arg, {ci}* sz_res, {ci}* sz_iw, {ci}* sz_w);",
            f"{ci} {n}_n_in(void);",
            f"{ci} {n}_n_out(void);",
            f"const char* {n}_name_in({ci} i);",
            f"const char* {n}_name_out({ci} i);",
            f"const {ci}* {n}_sparsity_in({ci} i);",
            f"const {ci}* {n}_sparsity_out({ci} i);",
        ]
    return "\n".join(lines) + "\n"


class CompiledFunction:
    """One generated C function, callable from NumPy.

    Obtain it from :meth:`Library.function`.

    Attributes
    ----------
    name : str
        C name, e.g. ``"qs_controller"`` or ``"qs_controller_f32"``.
    dtype : numpy.dtype
        ``float64`` or ``float32``.
    input_names, output_names : tuple of str
        In C argument order.
    input_shapes, output_shapes : tuple of tuple of int
        ``(rows, cols)`` as in the manifest.
    in_buffer, out_buffer : numpy.ndarray
        Flat views of C buffers used by :meth:`call_flat` (all inputs, resp. outputs,
        concatenated in order, each matrix column-major).
    raw : cffi function
        ``qsw_NAME(const T* in, T* out)``.
    """

    def __init__(self, library: Library, info: _FunctionInfo) -> None:
        self._info = info
        self._ffi = library.ffi
        self._casadi_int = library.casadi_int
        ffi, lib = library.ffi, library.lib
        self.name = info.name
        self.dtype = np.dtype(np.float64 if info.real == "double" else np.float32)
        self.input_names = tuple(a.name for a in info.inputs)
        self.output_names = tuple(a.name for a in info.outputs)
        self.input_shapes = tuple((a.rows, a.cols) for a in info.inputs)
        self.output_shapes = tuple((a.rows, a.cols) for a in info.outputs)
        self._ctype = f"{info.real}[]"
        self._inputs, self._outputs = info.inputs, info.outputs
        self._n_args, self._n_in, self._n_out = len(info.inputs), info.n_in, info.n_out
        self.raw = getattr(lib, info.wrapper)
        self._batch = getattr(lib, info.wrapper + "_batch")
        self._check_against_c(ffi, lib)
        self._cin = ffi.new(self._ctype, max(info.n_in, 1))
        self._cout = ffi.new(self._ctype, max(info.n_out, 1))
        self.in_buffer = np.frombuffer(ffi.buffer(self._cin), dtype=self.dtype)[: info.n_in]
        self.out_buffer = np.frombuffer(ffi.buffer(self._cout), dtype=self.dtype)[: info.n_out]
        self.call_flat = functools.partial(self.raw, self._cin, self._cout)  # type: ignore[method-assign]

    def _check_against_c(self, ffi: Any, lib: Any) -> None:
        info = self._info
        n_in, n_out = getattr(lib, f"{info.name}_n_in")(), getattr(lib, f"{info.name}_n_out")()
        if (n_in, n_out) != (len(info.inputs), len(info.outputs)):
            raise RuntimeError(
                f"{info.name}: C has {n_in} inputs/{n_out} outputs, the manifest "
                f"{len(info.inputs)}/{len(info.outputs)}; regenerate generated/"
            )
        sizes = [ffi.new(f"{self._casadi_int}*") for _ in range(4)]
        getattr(lib, f"{info.name}_work")(*sizes)
        c_sizes = tuple(int(s[0]) for s in sizes)
        m_sizes = (info.sz_arg, info.sz_res, info.sz_iw, info.sz_w)
        if c_sizes != m_sizes:
            raise RuntimeError(
                f"{info.name}: {info.name}_work() reports (sz_arg, sz_res, sz_iw, sz_w) = "
                f"{c_sizes}, the manifest {m_sizes}; regenerate generated/"
            )
        for kind, args, name_of, sparsity_of in (
            (
                "input",
                info.inputs,
                getattr(lib, f"{info.name}_name_in"),
                getattr(lib, f"{info.name}_sparsity_in"),
            ),
            (
                "output",
                info.outputs,
                getattr(lib, f"{info.name}_name_out"),
                getattr(lib, f"{info.name}_sparsity_out"),
            ),
        ):
            for i, a in enumerate(args):
                c_name = ffi.string(name_of(i)).decode()
                if c_name != a.name:
                    raise RuntimeError(
                        f"{info.name}: C {kind} {i} is {c_name!r}, the manifest says {a.name!r}"
                    )
                # the C reads and writes nrow x ncol reals: a manifest shape that differs
                # would let it run past the buffers sized from the manifest
                sp = sparsity_of(i)
                nrow, ncol = int(sp[0]), int(sp[1])
                if (nrow, ncol) != (a.rows, a.cols) or int(sp[2]) != 1:
                    raise RuntimeError(
                        f"{info.name}: C {kind} {a.name!r} is {nrow}x{ncol}"
                        f"{'' if int(sp[2]) == 1 else ' (not dense)'}, the manifest says "
                        f"{a.rows}x{a.cols}; regenerate generated/"
                    )

    def __repr__(self) -> str:
        ins = ", ".join(f"{a.name}[{a.rows}x{a.cols}]" for a in self._info.inputs)
        outs = ", ".join(f"{a.name}[{a.rows}x{a.cols}]" for a in self._info.outputs)
        return f"<CompiledFunction {self.name}({ins}) -> ({outs}), {self._info.real}>"

    # ---- fast path ------------------------------------------------------------------

    def call_flat(self) -> int:
        """Evaluate on :attr:`in_buffer`, writing :attr:`out_buffer` (no allocation).

        Replaced per instance by a ``functools.partial`` of the raw cffi function bound to
        the two buffers (no Python frame of its own: about 150 ns here), so it returns the
        C status instead of raising: 0 on success.  The buffers belong to this object: the
        fast path is not thread-safe, and :attr:`out_buffer` is overwritten by the next call
        (copy what you keep).  :meth:`__call__` and :meth:`batch` allocate per call, check
        the status and are re-entrant.

        Returns
        -------
        int
            The C function's status (0 = success).
        """
        return int(self.raw(self._cin, self._cout))

    def input_view(self, name: str) -> np.ndarray:
        """Writable view of one input inside :attr:`in_buffer`, shaped like ``__call__``'s.

        Parameters
        ----------
        name : str
            Input name.

        Returns
        -------
        numpy.ndarray
            ``(rows,)`` for a column, ``(rows, cols)`` (column-major view) otherwise.
        """
        return self._view(self.in_buffer, self._info.inputs, name, "input")

    def output_view(self, name: str) -> np.ndarray:
        """View of one output inside :attr:`out_buffer`; see :meth:`input_view`.

        Parameters
        ----------
        name : str
            Output name.

        Returns
        -------
        numpy.ndarray
            The view.
        """
        return self._view(self.out_buffer, self._info.outputs, name, "output")

    def _view(self, buf: np.ndarray, args: Sequence[_ArgInfo], name: str, kind: str) -> np.ndarray:
        for a in args:
            if a.name == name:
                return buf[a.offset : a.offset + a.size].reshape(a.shape, order="F")
        names = ", ".join(x.name for x in args)
        raise KeyError(f"{self.name} has no {kind} {name!r}; {kind}s are: {names}")

    # ---- convenient path ------------------------------------------------------------

    def _check_count(self, inputs: Sequence[object]) -> None:
        if len(inputs) != len(self._info.inputs):
            raise TypeError(
                f"{self.name} takes {len(self._info.inputs)} inputs "
                f"({', '.join(self.input_names)}), got {len(inputs)}"
            )

    def _size_error(self, a: _ArgInfo, arr: np.ndarray) -> ValueError:
        return ValueError(
            f"{self.name}: input {a.name!r} must have {a.size} elements "
            f"({a.rows}x{a.cols}, column-major), got shape {arr.shape}"
        )

    def _numbers(self, value: object, a: _ArgInfo, what: str = "input") -> np.ndarray:
        """``value`` as an array of :attr:`dtype`; refused (naming ``a``) if it is not
        numeric (``None`` would become NaN, a string would be parsed) or if a finite value
        does not fit the float build (it would become an infinity)."""
        raw = np.asarray(value)
        if raw.dtype.kind not in "biuf":
            raise TypeError(
                f"{self.name}: {what} {a.name!r} must be numbers, got {type(value).__name__} "
                f"(dtype {raw.dtype})"
            )
        with np.errstate(over="ignore"):
            arr = raw.astype(self.dtype, copy=False)
        if (
            arr.dtype != raw.dtype
            and arr.size
            and not np.array_equal(np.isfinite(arr), np.isfinite(raw))
        ):
            big = float(np.finfo(self.dtype).max)
            raise ValueError(
                f"{self.name}: {what} {a.name!r} has a finite value beyond the "
                f"{self.dtype} range |x| <= {big:.8g}"
            )
        return arr

    def __call__(self, *inputs: object) -> tuple[np.ndarray, ...]:
        """Evaluate once.

        Parameters
        ----------
        *inputs : array_like
            One per input, in order: a scalar or 1-D array of ``rows*cols`` elements
            (column-major), or a ``(rows, cols)`` array (a column also as ``(1, rows)``).

        Returns
        -------
        tuple of numpy.ndarray
            One array per output, shaped ``(rows,)`` for columns and ``(rows, cols)``
            otherwise, of :attr:`dtype`: views into one buffer allocated for this call
            (never reused by a later call, so they stay valid).

        Raises
        ------
        TypeError
            On a wrong number of inputs, or an input that is not numeric.
        ValueError
            On an input of the wrong size or shape, naming it and the expected size, or
            with a finite value beyond the range of :attr:`dtype`.
        RuntimeError
            If the C function returns a non-zero status.
        """
        if len(inputs) != self._n_args:
            self._check_count(inputs)
        dtype = self.dtype
        buf_in = np.empty(self._n_in, dtype)
        for value, a in zip(inputs, self._inputs, strict=False):  # length checked above
            arr = self._numbers(value, a)
            if arr.ndim > 1:
                # a column also as a row (1, rows); no other shape is guessed at
                if arr.size != a.size or not (
                    arr.shape == (a.rows, a.cols) or (a.cols == 1 and arr.shape == (1, a.rows))
                ):
                    raise self._size_error(a, arr)
                arr = arr.ravel(order="F")
            elif arr.size != a.size:
                raise self._size_error(a, arr)
            buf_in[a.offset : a.stop] = arr
        buf_out = np.empty(self._n_out, dtype)
        from_buffer, ctype = self._ffi.from_buffer, self._ctype
        status = self.raw(from_buffer(ctype, buf_in), from_buffer(ctype, buf_out))
        if status:
            raise RuntimeError(f"{self.name} returned status {status}")
        return tuple(
            [
                buf_out[a.offset : a.stop]
                if a.cols == 1
                else buf_out[a.offset : a.stop].reshape(a.shape, order="F")
                for a in self._outputs
            ]
        )

    def batch(self, *inputs: object) -> tuple[np.ndarray, ...]:
        """Evaluate on ``N`` records in one C loop.

        Parameters
        ----------
        *inputs : array_like
            One per input, each with a leading axis of the same length ``N``, followed by
            ``()`` (1x1 inputs), ``(rows*cols,)`` or ``(rows, cols)``.

        Returns
        -------
        tuple of numpy.ndarray
            One array per output of shape ``(N, rows)`` or ``(N, rows, cols)``.

        Raises
        ------
        TypeError
            On a wrong number of inputs, or an input that is not numeric.
        ValueError
            On inconsistent leading axes, wrong record sizes or shapes (naming the input),
            or a finite value beyond the range of :attr:`dtype`.
        RuntimeError
            If the C function returns a non-zero status for some record.
        """
        self._check_count(inputs)
        info = self._info
        arrays = [
            self._numbers(v, a, "batched input") for v, a in zip(inputs, info.inputs, strict=True)
        ]
        if any(arr.ndim == 0 for arr in arrays):
            bad = next(a.name for arr, a in zip(arrays, info.inputs, strict=True) if arr.ndim == 0)
            raise ValueError(f"{self.name}: batched input {bad!r} needs a leading N axis")
        lengths = {a.name: arr.shape[0] for arr, a in zip(arrays, info.inputs, strict=True)}
        if len(set(lengths.values())) > 1:  # name every length: the first may be the odd one
            listed = ", ".join(f"{k} {v}" for k, v in lengths.items())
            raise ValueError(f"{self.name}: batched inputs differ in their leading N: {listed}")
        n = arrays[0].shape[0] if arrays else 0
        buf_in = np.empty((n, info.n_in), dtype=self.dtype)
        for arr, a in zip(arrays, info.inputs, strict=True):
            rest = arr.shape[1:]
            ok = (
                arr.shape[0] == n
                and int(np.prod(rest)) == a.size
                and (
                    rest in ((a.size,), (a.rows, a.cols))
                    or (rest == () and a.size == 1)
                    or (a.cols == 1 and rest == (1, a.rows))
                )
            )
            if not ok:
                raise ValueError(
                    f"{self.name}: batched input {a.name!r} must have shape (N, {a.size}) or "
                    f"(N, {a.rows}, {a.cols}) with N = {n}, got {arr.shape}"
                )
            if len(rest) == 2:
                arr = arr.transpose(0, 2, 1)
            buf_in[:, a.offset : a.offset + a.size] = arr.reshape(n, a.size)
        buf_out = np.empty((n, info.n_out), dtype=self.dtype)
        if n:
            ffi = self._ffi
            status = self._batch(
                ffi.from_buffer(self._ctype, buf_in), ffi.from_buffer(self._ctype, buf_out), n
            )
            if status:
                raise RuntimeError(f"{self.name} returned status {status} in a batch")
        outs = []
        for a in info.outputs:
            block = buf_out[:, a.offset : a.offset + a.size]
            if a.cols == 1:
                outs.append(np.ascontiguousarray(block))
            else:
                outs.append(
                    np.ascontiguousarray(block.reshape(n, a.cols, a.rows).transpose(0, 2, 1))
                )
        return tuple(outs)


class Library:
    """The compiled ``generated/`` directory.

    Attributes
    ----------
    ffi, lib
        The cffi objects of the extension (``lib`` has ``qsw_*`` and the raw ``qs_*``
        entry points declared in :attr:`cdef`).
    generated_dir : pathlib.Path
        Where the C files came from.
    manifest : dict
        Parsed ``manifest.json``.
    names : tuple of str
        Every function, in manifest order.
    extension : BuiltExtension
        Build details (path, key, whether it was compiled by this load).
    cdef : str
        The cffi declarations.
    casadi_int : str
        C type of ``casadi_int`` (from the manifest).
    """

    def __init__(
        self,
        extension: BuiltExtension,
        generated: Path,
        manifest: dict[str, Any],
        infos: Sequence[_FunctionInfo],
        cdef: str,
        casadi_int: str,
    ) -> None:
        self.extension = extension
        self.casadi_int = casadi_int
        self.ffi = extension.module.ffi
        self.lib = extension.module.lib
        self.generated_dir = generated
        self.manifest = manifest
        self.cdef = cdef
        self._infos = {f.name: f for f in infos}
        self.names = tuple(self._infos)
        self._functions: dict[str, CompiledFunction] = {}

    def __repr__(self) -> str:
        return f"<Library {self.generated_dir} ({len(self.names)} functions)>"

    def __contains__(self, name: object) -> bool:
        return name in self._infos

    def __iter__(self) -> Iterator[str]:
        return iter(self.names)

    def function(self, name: str) -> CompiledFunction:
        """The compiled function ``name``.

        Parameters
        ----------
        name : str
            E.g. ``"qs_controller"`` or ``"qs_controller_f32"``.

        Returns
        -------
        CompiledFunction
            Cached per library.

        Raises
        ------
        KeyError
            If the manifest has no such function (the message lists those it has).
        """
        if name not in self._functions:
            if name not in self._infos:
                raise KeyError(
                    f"{name!r} is not in {self.generated_dir / 'manifest.json'}; "
                    f"available: {', '.join(self.names) or '(none)'}"
                )
            self._functions[name] = CompiledFunction(self, self._infos[name])
        return self._functions[name]


def load(
    generated_dir: str | os.PathLike[str] | None = None, *, cache_dir: Path | None = None
) -> Library:
    """Compile (first time) and load the generated C functions.

    Parameters
    ----------
    generated_dir : path-like, optional
        Directory with ``manifest.json`` and the C files; see :func:`resolve_generated_dir`.
    cache_dir : pathlib.Path, optional
        Build cache; see :func:`default_cache_dir`.

    Returns
    -------
    Library
        The loaded library.

    Raises
    ------
    FileNotFoundError
        If the manifest or a file it lists is missing.
    """
    gen = resolve_generated_dir(generated_dir).resolve()
    manifest_path = gen / "manifest.json"
    if not manifest_path.is_file():
        raise FileNotFoundError(f"{manifest_path} is missing; run `quadstep generate`")
    manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    for entry in manifest.get("functions", []):
        for fname in entry.get("files", []):
            if not (gen / fname).is_file():
                raise FileNotFoundError(f"{gen / fname}, listed in the manifest, is missing")
    infos = _parse_manifest(manifest, manifest_path)
    casadi_int = str(manifest.get("casadi_int", "long long int"))
    cdef = _cdef(infos, casadi_int)
    ext = ensure_extension(
        "_quadstep_generated",
        sorted(gen.glob("*.c")),
        [gen],
        cdef,
        _wrapper_source(infos),
        extra_hash_files=[manifest_path],
        cache_dir=cache_dir,
    )
    return Library(ext, gen, manifest, infos, cdef, casadi_int)
