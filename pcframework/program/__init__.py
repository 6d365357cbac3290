"""The progress-program DSL: extract, check, compile and run LLM-written programs.

``compile_program`` turns source (or a whole LLM reply) into a guarded
callable :class:`Program`; ``smoke_test`` runs its first calls in a limited
worker process. See ``docs/dsl.md`` and ``docs/security.md``.
"""

from pcframework.program.check import CheckedProgram, check_program
from pcframework.program.extract import extract_source
from pcframework.program.sandbox import MAX_ELEMENTS, MAX_INT_BITS, Program, compile_program
from pcframework.program.schema import Declaration, Variable
from pcframework.program.worker import run_isolated, smoke_test

__all__ = [
    "MAX_ELEMENTS",
    "MAX_INT_BITS",
    "CheckedProgram",
    "Declaration",
    "Program",
    "Variable",
    "check_program",
    "compile_program",
    "extract_source",
    "run_isolated",
    "smoke_test",
]
