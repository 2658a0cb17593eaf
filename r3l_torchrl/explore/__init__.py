"""``r3l explore``: R3L exploration runs on a task, written to a folder.

:mod:`~r3l_torchrl.explore.config` holds ``ExploreConfig``; :mod:`~r3l_torchrl.explore.run`
the script.

One linear script: run the runs (one at a time, or ``--workers N`` at once on
TorchRL's multi-process or Ray collectors, see
:func:`~r3l_torchrl.collectors.collect_demonstrations`), showing progress; each
finished run is written atomically by the worker that made it; then write the
demonstrations, the tree figure and ``summary.json``. Runs are independent by seed
(run ``r`` uses ``seed + r``), so a rerun with the same ``--out`` skips finished runs
and continues exactly as the uninterrupted command would have.

Writes into ``--out``:

* ``demos``: every demonstration in one flat TensorDict ``[sum of T]`` (TorchRL's
  layout; ``("collector", "traj_ids")`` tells the runs apart, each step carries its
  ``"snapshot"``), saved with ``TensorDict.memmap`` into a version folder that ``demos``
  links to (replaced by one rename; ``TensorDict.load_memmap(DIR / "demos")`` reads it);
* ``trees/run_XXX/``: each run's whole tree (``SearchTree.as_tensordict``, memmap);
* ``tree.png``: the first run's tree and solution in the task's first two state
  dimensions, normalised to [-1, 1] (the paper's Figure 2);
* ``summary.json``: the config, a ``runs`` list (``seed``, ``success``, ``timesteps``,
  ``trajectory_length``), and ``wall_seconds`` of the command; written last.

The folder is one process's at a time (``DIR/.lock``); ``config.json`` records the
settings that make the runs (a rerun with others is refused, naming them).
"""

from __future__ import annotations

from r3l_torchrl._lazy import lazy_exports

# name -> the module that defines it (imported on first use)
_NAMES = {
    "FORMAT": "config",
    "ExploreConfig": "config",
    "RunWriter": "run",
    "check_hindsight": "config",
    "check_identity": "config",
    "check_planner": "config",
    "explore": "run",
    "plot_tree": "run",
    "serial_plan": "run",
}

__getattr__, __dir__ = lazy_exports(__name__, _NAMES)

__all__ = sorted(_NAMES)
