"""Command-line value types shared by the ``quadstep`` commands (``argparse`` ``type=``).

Each parser raises :class:`argparse.ArgumentTypeError` naming the bound a value breaks, so
``argparse`` reports ``argument --NAME: must be >= N, got V`` with exit status 2.
"""

from __future__ import annotations

import argparse
import math
import numbers
import os
from collections.abc import Callable
from pathlib import Path

__all__ = ["SEED", "finite_float", "int_at_least", "output_problem"]


def is_real(value: object) -> bool:
    """A real number (Python or numpy) that is not a bool: a bool is no quantity."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def is_integer(value: object) -> bool:
    """An integer (Python or numpy) that is not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def int_at_least(minimum: int, note: str = "") -> Callable[[str], int]:
    """A parser of decimal integers ``>= minimum``.

    Parameters
    ----------
    minimum : int
        The smallest value accepted.
    note : str, optional
        Appended to the bound in the message, e.g. ``" (a NumPy seed)"``.

    Returns
    -------
    callable
        ``str -> int`` for ``argparse``'s ``type=``.
    """

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}{note}, got {value}")
        return value

    return parse


def finite_float(
    minimum: float, *, strict: bool = False, unit: str = "", note: str = ""
) -> Callable[[str], float]:
    """A parser of finite decimal numbers ``>= minimum`` (``> minimum`` if ``strict``).

    Parameters
    ----------
    minimum : float
        The bound.
    strict : bool, optional
        Refuse ``minimum`` itself.
    unit : str, optional
        Unit named after the bound in the message, e.g. ``" s"``.
    note : str, optional
        Appended to the bound in the message (why the bound is there).

    Returns
    -------
    callable
        ``str -> float`` for ``argparse``'s ``type=``; NaN and infinities are refused.
    """
    op = ">" if strict else ">="

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        ok = value > minimum if strict else value >= minimum
        if not (math.isfinite(value) and ok):
            raise argparse.ArgumentTypeError(
                f"must be finite and {op} {minimum:g}{unit}{note}, got {text}"
            )
        return value

    return parse


#: Seeds of NumPy's generators (negative ones are refused there).
SEED = int_at_least(0, " (a NumPy seed)")


def output_problem(path: str | os.PathLike[str], *, is_file: bool = False) -> str | None:
    """Why ``--out`` cannot take a command's output (``None`` if it can), before any work.

    A directory (``quadstep build``/``generate``, ``sim fig1``/``track``/``adversarial``) is
    created here; for a file (sweep's JSON) its parent directory is, and the file must not be
    a directory.

    Parameters
    ----------
    path : str or path-like
        The output directory, or file with ``is_file`` (as given: ``""`` is refused, where
        ``Path("")`` would be the current directory).
    is_file : bool, optional
        ``path`` names a file to write.

    Returns
    -------
    str or None
        What is wrong with it.
    """
    if not os.fspath(path).strip():
        return "is empty: give a directory" + (" and file name" if is_file else "")
    path = Path(path)
    directory = path.parent if is_file else path
    if is_file and path.is_dir():
        return "is a directory; give the name of the file to write"
    if directory.exists() and not directory.is_dir():
        return f"{directory} exists and is not a directory"
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"cannot create the directory {directory}: {exc.strerror or exc}"
    if not os.access(directory, os.W_OK | os.X_OK):
        return f"the directory {directory} is not writable"
    return None
