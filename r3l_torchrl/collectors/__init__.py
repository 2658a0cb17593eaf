"""R3L exploration as TorchRL collectors: one tree at a time, or many across workers."""

from r3l_torchrl.collectors.parallel import (
    BACKENDS,
    DemoSet,
    collect_demonstrations,
    make_demo_buffer,
    make_parallel_collector,
)
from r3l_torchrl.collectors.r3l import R3LCollector, RunSummary

__all__ = ["BACKENDS", "DemoSet", "R3LCollector", "RunSummary", "collect_demonstrations",
           "make_demo_buffer", "make_parallel_collector"]
