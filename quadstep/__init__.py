"""quadstep: symbolic-to-embedded-C backstepping control for teleoperated quadrotors.

Sub-packages follow the one-way data flow of the project:
:mod:`quadstep.symbolic` (SymPy derivations) -> :mod:`quadstep.codegen` (CasADi C generation
and cffi bindings) -> ``generated/`` -> ``firmware_c/``.
"""

__version__ = "0.1.0"
