"""Command-line value types shared by the ``quadstep`` commands (``argparse`` ``type=``).

Each parser raises :class:`argparse.ArgumentTypeError` naming the bound a value breaks, so
``argparse`` reports ``argument --NAME: must be >= N, got V`` with exit status 2.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["SEED", "finite_float", "int_at_least"]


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
