"""quadstep.codegen: from CasADi ``Function`` objects to C, and from C back to Python.

:mod:`~quadstep.codegen.spec` describes each generated ``qs_*`` function,
:mod:`~quadstep.codegen.emit` writes ``generated/`` (C sources, headers, manifest) and
:mod:`~quadstep.codegen.bindings` compiles ``generated/`` into a cffi extension.  The
sub-modules are deliberately not imported here, so that ``bindings`` can be used without
CasADi's code generator and ``emit`` without a C compiler.
"""
