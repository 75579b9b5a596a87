"""A new algorithm of the SB3 family is one registry entry: training, checkpoints, the residual agent's start and its
deferring rule, and a study's cost all take it from there."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import SAC

from fibercouple.agents import registry
from fibercouple.agents.residual import critic_values, has_critic, start_as_the_aligner
from fibercouple.agents.sources import load_agent
from fibercouple.agents.train import train
from fibercouple.studies.estimate import seconds_per_step
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet


class ToySAC(SAC):
    """An algorithm of the family that fibercouple has never heard of."""


def test_a_toy_algorithm_is_one_entry(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    toy = replace(registry.ALGORITHMS["sac"], name="toysac", loader=lambda: ToySAC, steps_per_s=12.5)
    monkeypatch.setitem(registry.ALGORITHMS, "toysac", toy)
    cfg = make_cfg(*TINY, "agent.algo='toysac'", "agent.residual='quadratic'", "train.total_steps=60")
    train(cfg, tmp_path / "run", reporter=quiet())
    agent = load_agent(str(tmp_path / "run"))
    assert isinstance(agent.model, ToySAC) and registry.spec_of(agent.model) is toy
    assert has_critic(agent.model) and agent.defer == "agree"
    obs = np.zeros(agent.model.observation_space.shape, np.float32)
    assert critic_values(agent.model, obs, np.zeros(4, np.float32)).shape == (2,)
    start_as_the_aligner(agent.model, 0.1)
    action, _ = agent.model.predict(obs, deterministic=True)
    assert np.allclose(action, 0.0)  # zeroed where the registry's actor_head says
    assert seconds_per_step("toysac") == pytest.approx(1 / 12.5)
    with pytest.raises(Exception, match="not an algorithm of the registry"):
        registry.spec_of(object())  # type: ignore[arg-type]
