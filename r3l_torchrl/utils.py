"""Helpers the command lines and the benchmarks share: atomic writes, the code version,
one BLAS thread for the planner's small linear algebra."""

from __future__ import annotations

from r3l_torchrl._io import atomic_dir, atomic_file, code_version, write_json
from r3l_torchrl._threads import single_blas_thread

__all__ = ["atomic_dir", "atomic_file", "code_version", "single_blas_thread", "write_json"]
