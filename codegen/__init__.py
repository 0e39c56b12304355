"""auvsym.codegen: the controller of one agent as embedded C (SPEC sections 6, 10, 12).

`generate` writes the CasADi-generated C of the same ``ca.Function`` that the
verification and the simulation use, a small documented C API (named structs,
one ``_eval`` returning a status, no heap, no state), a CSV test bench, a
Makefile and ``manifest.json``; `compile_shared` builds the ``.so`` and checks
that ``casadi.external`` loads it.
"""

from .precision import Precision
from .generate import (CodegenError, CompilerError, GeneratedController, check_precision, check_request,
                       compile_flags, compile_shared, double_entry,
                       find_compiler, generate, validate_prefix)

__all__ = ["CodegenError", "CompilerError", "GeneratedController", "check_precision", "check_request",
           "compile_flags", "compile_shared", "double_entry", "Precision",
           "find_compiler", "generate", "validate_prefix"]
