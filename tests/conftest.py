from __future__ import annotations

import numpy as np
import pytest

import r3l_torchrl

ALL_TASKS = list(r3l_torchrl.TASK_IDS)
CLASSIC_TASKS = ALL_TASKS[:4]


def random_actions(space, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(np.float32)


@pytest.fixture(params=ALL_TASKS)
def task_id(request) -> str:
    return request.param
