"""One BLAS (and PyTorch) thread for the planner's small, sequential linear algebra.

The local policy's rank-1 updates are 300 x 300 BLAS calls; on a 2-core machine
OpenBLAS's own threading makes them slower than one thread, and PyTorch's intra-op
threads do the same to the batched feature map's cos/sin (``docs/performance.md``).
The limits are applied only inside the planner's loop and restored after it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from threadpoolctl import ThreadpoolController

_CONTROLLER: ThreadpoolController | None = None


@contextlib.contextmanager
def single_blas_thread() -> Iterator[None]:
    global _CONTROLLER
    if _CONTROLLER is None:
        _CONTROLLER = ThreadpoolController()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with _CONTROLLER.limit(limits=1, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(threads)
