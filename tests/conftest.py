from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

import r3l_torchrl

ALL_TASKS = list(r3l_torchrl.TASK_IDS)
CLASSIC_TASKS = ALL_TASKS[:4]


def random_actions(space, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(np.float32)


@pytest.fixture(params=ALL_TASKS)
def task_id(request) -> str:
    return request.param


def replay_demo(demo, task_id: str):
    """Executes a demonstration's actions from its start snapshot through ``make_env``.

    Asserts that every observation, reward and flag is reproduced exactly; returns the
    last TensorDict.
    """
    from r3l_torchrl.envs import make_env

    env = make_env(task_id)
    td = env.reset(demo[0:1].squeeze(0).select("snapshot").clone(), set_state=True)
    torch.testing.assert_close(td["observation"], demo["observation"][0], rtol=0, atol=0)
    for t in range(demo.shape[0]):
        td["action"] = demo["action"][t]
        td = env.step(td)
        for key in ("observation", "reward", "terminated", "truncated"):
            assert torch.equal(td["next", key], demo["next", key][t]), (t, key)
        td = step_mdp(td)
    return td
