"""An env for the worker-failure tests (importable by spawned workers and Ray actors)."""

from __future__ import annotations

import os

import gymnasium as gym

import r3l_torchrl  # noqa: F401  (registers the tasks)


class FailingEnv:
    """Sparse MountainCar whose ``step`` raises after ``after`` steps."""

    def __init__(self, after: int = 50) -> None:
        self.env = gym.make("r3l/MountainCarSparse-v0").unwrapped
        self.after, self.steps = after, 0

    def __getattr__(self, name):
        return getattr(self.env, name)

    @property
    def unwrapped(self):
        return self

    def step(self, action):
        self.steps += 1
        if self.steps > self.after:
            # (the worker's niceness: what Ray's tests check the priority by)
            raise RuntimeError(f"simulator exploded at niceness {os.nice(0)}")
        return self.env.step(action)


def make_failing_env() -> FailingEnv:
    return FailingEnv()
