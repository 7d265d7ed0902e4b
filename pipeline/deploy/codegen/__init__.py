"""C code generation for HAARN INT8: a dependency-free header + source for a Cortex-M7 (see ``emit``)."""
from .emit import (HEADER_NAME, SOURCE_NAME, HarnessError, bench_harness, compile_harness, compile_object,
                   emit_c, object_sizes, run_harness, write_c)

__all__ = ["HEADER_NAME", "SOURCE_NAME", "HarnessError", "bench_harness", "compile_harness", "compile_object",
           "emit_c", "object_sizes", "run_harness", "write_c"]
