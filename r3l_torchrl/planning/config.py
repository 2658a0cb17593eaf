"""``PlannerConfig``: every exploration setting, its default, its help and its checks, once.

The collector (:class:`~r3l_torchrl.collectors.R3LCollector`),
:func:`~r3l_torchrl.collectors.collect_demonstrations`,
:func:`~r3l_torchrl.planning.make_planner`, ``r3l explore``, ``r3l train`` and the
benchmarks all take one of these (or build one from their flags through
:func:`r3l_torchrl.config.add_dataclass_arguments`), so each option is spelt and checked
in this file alone. Run folders record it whole (:meth:`PlannerConfig.to_dict`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["DEFAULT_STEER_STEP", "LOCAL_POLICIES", "OptionError", "PlannerConfig"]

#: Length of the steering step toward ``s_rand`` in normalised space (the authors used
#: 0.1; the screen behind 0.3 is in ``docs/planner.md``).
DEFAULT_STEER_STEP = 0.3

#: The local policies by name (``--local-policy``).
LOCAL_POLICIES = ("blr", "random", "residual")


class OptionError(ValueError):
    """A bad option value. ``str()`` names options as the library spells them
    (``goal_tries``); :meth:`as_flags` as the command line does (``--goal-tries``).

    ``template`` holds ``{name}`` for each option it names, and ``{name_on}`` for a
    switch that must be on (``goal_subspace=True``, ``--goal-subspace``).
    """

    def __init__(self, template: str, **values: Any) -> None:
        self.template, self.values = template, values
        super().__init__(self._render(_as_name))

    def _render(self, name: Any) -> str:
        fields = {f.name: name(f.name, False) for f in dataclasses.fields(PlannerConfig)}
        switches = {f"{f.name}_on": name(f.name, True) for f in dataclasses.fields(PlannerConfig) if f.default is False}
        return self.template.format(**fields, **switches, **self.values)

    def as_flags(self) -> str:
        return self._render(_as_flag)


def _as_name(name: str, switch: bool) -> str:
    return f"{name}=True" if switch else name


def _as_flag(name: str, switch: bool) -> str:
    return "--" + name.replace("_", "-")


def _is_int(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | float) and float(value).is_integer()


@dataclass(frozen=True)
class PlannerConfig:
    """The settings of R3L exploration: one planner run, its local policy, its stop.

    Every field has the paper's value (or this project's measured default) as its
    default; the constructor checks them all and raises :class:`OptionError` (a
    ``ValueError``) naming the option. ``dataclasses.replace(config, p_g=0.1)`` changes
    one.

    Examples:
        >>> from r3l_torchrl.planning import PlannerConfig
        >>> PlannerConfig(p_g=0.1, goal_subspace=True, goal_lookahead=1.0).p_g
        0.1
        >>> PlannerConfig(p_g=1.5)
        Traceback (most recent call last):
        ...
        r3l_torchrl.planning.config.OptionError: p_g must be in [0, 1], got 1.5
    """

    budget: int = field(
        default=50_000, metadata={"help": "timesteps per exploration run (the paper's k), discarded steps included"}
    )
    p_g: float = field(default=0.05, metadata={"help": "goal sampling probability"})
    local_policy: Any = field(
        default="blr",
        metadata={
            "help": "local policy pi_l (residual: the node's own action plus a learned linear "
            "correction, for position-controlled Hand Reach)",
            "choices": list(LOCAL_POLICIES),
        },
    )
    local_policy_kwargs: Mapping[str, Any] = field(
        default_factory=dict, metadata={"cli": False, "help": "keyword arguments of the blr or residual local policy"}
    )
    steer_step: float | None = field(
        default=DEFAULT_STEER_STEP,
        metadata={"help": "steering step toward s_rand in normalised space ('none': to s_rand)"},
    )
    goal_subspace: bool = field(
        default=False, metadata={"help": "goal-biased samples: nearest node and steering in the goal dimensions only"}
    )
    goal_connect: int = field(
        default=0,
        metadata={
            "help": "after a goal-biased extension, up to this many more toward the same sample "
            "while they get closer (0: the paper's one)"
        },
    )
    goal_lookahead: float = field(
        default=0.0,
        metadata={
            "help": "with --goal-subspace: goal-biased samples pick the node whose extrapolation "
            "s + L (s - s_parent) is nearest in the goal dimensions (0: s itself)"
        },
    )
    goal_tries: int = field(
        default=0,
        metadata={
            "help": "with --goal-subspace: a node answers at most this many goal-biased samples, "
            "then leaves the goal-dimension index (0: no limit)"
        },
    )
    goal_at_rest: float = field(
        default=0.0,
        metadata={
            "help": "success only at a goal state whose velocities are all within this of zero, in "
            "the env's units (goals that must be held; 0: the task's goal set, the paper's)"
        },
    )
    expand_batch: int = field(
        default=1, metadata={"help": "nodes expanded per planner iteration through batched dynamics (1: the paper's)"}
    )
    expand_device: str | None = field(
        default=None, metadata={"help": "device of the batched classic-control dynamics (default NumPy; e.g. cuda)"}
    )
    compiled: bool = field(
        default=True,
        metadata={
            "help": "run the serial planner in one compiled loop where its parts allow (the classic-control "
            "tasks with the blr or random local policy): several times faster than the Python loop "
            "(--no-compiled), whose trees it grows up to ties between equal nodes"
        },
    )

    def __post_init__(self) -> None:
        if not _is_int(self.budget) or self.budget <= 0:
            raise OptionError("{budget} must be a positive number of timesteps, got {v}", v=self.budget)
        if isinstance(self.p_g, bool) or not (isinstance(self.p_g, int | float) and 0.0 <= self.p_g <= 1.0):
            raise OptionError("{p_g} must be in [0, 1], got {v}", v=self.p_g)
        if isinstance(self.local_policy, str) and self.local_policy not in LOCAL_POLICIES:
            raise OptionError(
                "{local_policy} must be one of {c}, a LocalPolicy or a factory, got {v!r}",
                c=LOCAL_POLICIES,
                v=self.local_policy,
            )
        if self.local_policy_kwargs is None:
            object.__setattr__(self, "local_policy_kwargs", {})
        if not isinstance(self.local_policy_kwargs, Mapping):
            raise OptionError("{local_policy_kwargs} must be a mapping, got {v!r}", v=self.local_policy_kwargs)
        if self.steer_step is not None and not (
            isinstance(self.steer_step, int | float) and not isinstance(self.steer_step, bool) and self.steer_step > 0
        ):
            raise OptionError("{steer_step} must be > 0 or None, got {v}", v=self.steer_step)
        if not isinstance(self.compiled, bool):
            raise OptionError("{compiled} must be true or false, got {v!r}", v=self.compiled)
        if not isinstance(self.goal_subspace, bool):
            raise OptionError("{goal_subspace} must be true or false, got {v!r}", v=self.goal_subspace)
        if not _is_int(self.goal_connect) or self.goal_connect < 0:
            raise OptionError("{goal_connect} must be an integer >= 0, got {v}", v=self.goal_connect)
        if not _is_int(self.expand_batch) or self.expand_batch < 1:
            raise OptionError("{expand_batch} must be an integer >= 1, got {v}", v=self.expand_batch)
        if self.goal_connect and self.expand_batch > 1:
            raise OptionError("{goal_connect} needs {expand_batch} 1 (one extension at a time)")
        lookahead = self.goal_lookahead
        if isinstance(lookahead, bool) or not (
            isinstance(lookahead, int | float) and math.isfinite(lookahead) and lookahead >= 0
        ):
            raise OptionError("{goal_lookahead} must be a finite number >= 0, got {v}", v=lookahead)
        if lookahead and not self.goal_subspace:
            raise OptionError(
                "{goal_lookahead} needs {goal_subspace_on}: it moves the nodes of the "
                "goal-dimension index, which only that option builds"
            )
        if not _is_int(self.goal_tries) or self.goal_tries < 0:
            raise OptionError("{goal_tries} must be an integer >= 0, got {v}", v=self.goal_tries)
        if self.goal_tries and not self.goal_subspace:
            raise OptionError(
                "{goal_tries} needs {goal_subspace_on}: it takes nodes out of the "
                "goal-dimension index, which only that option builds"
            )
        if self.goal_tries and self.expand_batch > 1:
            raise OptionError("{goal_tries} needs {expand_batch} 1 (the serial planner)")
        rest = self.goal_at_rest
        if isinstance(rest, bool) or not (isinstance(rest, int | float) and rest >= 0):
            raise OptionError("{goal_at_rest} must be >= 0, got {v}", v=rest)
        if self.expand_device is not None and not isinstance(self.expand_device, str):
            raise OptionError("{expand_device} must be a device name or None, got {v!r}", v=self.expand_device)
        # Plain numbers from here on (a TOML or JSON integer for a float option, say).
        for name, kind in (
            ("budget", int),
            ("goal_connect", int),
            ("goal_tries", int),
            ("expand_batch", int),
            ("p_g", float),
            ("goal_lookahead", float),
            ("goal_at_rest", float),
        ):
            object.__setattr__(self, name, kind(getattr(self, name)))
        if self.steer_step is not None:
            object.__setattr__(self, "steer_step", float(self.steer_step))
        object.__setattr__(self, "local_policy_kwargs", dict(self.local_policy_kwargs))

    # ------------------------------------------------------------------ task-dependent
    def check_task(self, task: Any) -> None:
        """The checks that need the task: ``goal_at_rest`` on a task that names its velocities.

        Raises:
            OptionError: naming the option.
        """
        if self.goal_at_rest and not task.velocity_dims:
            raise OptionError("{goal_at_rest}: {t} names no velocity dimensions (TaskSpec.velocity_dims)", t=task.id)

    def success(self, task: Any) -> Any:
        """The success criterion for ``task``: its goal set, or held at rest (``goal_at_rest``)."""
        from r3l_torchrl.planning.samplers import task_success

        self.check_task(task)
        return task_success(task, self.goal_at_rest)

    # ------------------------------------------------------------------ records
    def to_dict(self) -> dict[str, Any]:
        """Every field, as JSON can hold it (a non-string local policy by its class name)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        if not isinstance(d["local_policy"], str):
            d["local_policy"] = type(d["local_policy"]).__name__
        d["local_policy_kwargs"] = dict(d["local_policy_kwargs"])
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PlannerConfig:
        """The inverse of :meth:`to_dict`. Raises ``TypeError`` naming unknown keys."""
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise TypeError(f"PlannerConfig got unknown options {', '.join(unknown)}")
        return cls(**d)

    def differences(self, other: PlannerConfig | Mapping[str, Any]) -> list[str]:
        """The names of the fields whose values differ from ``other``'s (a config or a dict)."""
        theirs = other.to_dict() if isinstance(other, PlannerConfig) else dict(other)
        mine = self.to_dict()
        return sorted(k for k in set(mine) | set(theirs) if mine.get(k, _MISSING) != theirs.get(k, _MISSING))


_MISSING = object()
