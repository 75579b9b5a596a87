from __future__ import annotations

import io

import pytest

from fibercouple.agents.progress import Reporter

#: Tiny networks and buffers: tests check behaviour, not learning.
TINY = [
    "agent.net_arch=[16]",
    "agent.hyperparameters={buffer_size=2000}",
    "agent.device='cpu'",
    "train.eval_every_steps=0",
    "train.checkpoint_every_steps=100",
]


def quiet(total: int = 1) -> Reporter:
    return Reporter(total, stream=io.StringIO(), live=False)


@pytest.fixture
def reporter() -> Reporter:
    return quiet()
