"""One BLAS thread for the planner's small, sequential linear algebra.

The local policy's rank-1 updates are 300 x 300 BLAS calls; on a 2-core machine
OpenBLAS's own threading makes them about 3x slower than one thread. The limit is
applied only inside the planner's loop and restored after it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from threadpoolctl import ThreadpoolController

_CONTROLLER: ThreadpoolController | None = None


@contextlib.contextmanager
def single_blas_thread() -> Iterator[None]:
    global _CONTROLLER
    if _CONTROLLER is None:
        _CONTROLLER = ThreadpoolController()
    with _CONTROLLER.limit(limits=1, user_api="blas"):
        yield
