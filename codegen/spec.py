"""Metadata shared by the generator and the catalogue of ``qs_*`` functions.

A :class:`FunctionSpec` names one generated C function, documents every input and
output (name, shape, units, equation number of the paper) and builds the CasADi
``Function`` whose expressions come from :mod:`quadstep.symbolic`.  The emitter
(:mod:`quadstep.codegen.emit`) turns a list of specs into C; the catalogue
(:mod:`quadstep.codegen.catalogue`) lists the specs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi

__all__ = ["Arg", "FunctionSpec"]


@dataclass(frozen=True)
class Arg:
    """One input or output of a generated function.

    Parameters
    ----------
    name : str
        C-level name (also the CasADi input/output name).
    rows, cols : int
        Dense shape; matrices are stored column-major as CasADi does.
    units : str
        Physical units, e.g. ``"m/s"``; ``"-"`` for dimensionless.
    equation : str
        Equation number(s) of the paper this argument belongs to, e.g. ``"(9)"``.
    doc : str
        One-line meaning.
    """

    name: str
    rows: int
    cols: int
    units: str
    equation: str
    doc: str

    @property
    def size(self) -> int:
        """Number of scalars (rows * cols)."""
        return self.rows * self.cols


@dataclass(frozen=True)
class FunctionSpec:
    """One generated function ``qs_NAME`` (double) and ``qs_NAME_f32`` (float).

    Parameters
    ----------
    name : str
        Full C name of the double variant, starting with ``qs_``.
    summary : str
        One-paragraph description for the header.
    equations : str
        Paper equations implemented, e.g. ``"(3), (8)-(10)"``.
    inputs, outputs : tuple of Arg
        In exactly the C argument order.
    build : callable
        Returns the ``casadi.Function`` (SX) with these inputs/outputs in this order.
    sources : tuple of str
        Repository-relative paths of the Python modules the expressions come from
        (named in the generated banner).
    header_extra : str
        Optional C text (e.g. ``#define`` index constants) placed in both headers, before the
        prototypes; for the float header every ``QS_`` macro name gets no suffix change, so it
        must be guarded with ``#ifndef`` by the spec author when shared.
    regenerate : str
        The command that writes this function again, named in the banner: with the
        generation options it depends on (e.g. ``quadstep generate --obstacles 4`` for
        ``qs_vp``), so that re-running it does not quietly change the function.
    """

    name: str
    summary: str
    equations: str
    inputs: tuple[Arg, ...]
    outputs: tuple[Arg, ...]
    build: Callable[[], casadi.Function]
    sources: tuple[str, ...]
    header_extra: str = ""
    regenerate: str = "quadstep generate"
