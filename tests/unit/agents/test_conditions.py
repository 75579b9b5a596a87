"""Where an agent is tested is the test's; what it observes is the run's; training-only settings never reach a test."""

from __future__ import annotations

from pathlib import Path

import pytest

from fibercouple.agents.conditions import agent_test_conditions
from fibercouple.config import load_config
from fibercouple.errors import ConfigError

TRAINED = [
    "testbed.randomize={rho=[0.0, 0.9], width_scale=[0.8, 1.2]}",
    "env.history_length=3",
    "env.obs_positions=true",
    "env.p_goal=0.9",
    "goal.schedule='step'",
    "goal.start=0.8",
    "train.demos='quadratic:5'",
]


def test_a_test_file_sets_the_table_and_the_run_sets_what_the_agent_observes(tmp_path: Path) -> None:
    run_cfg = load_config(None, TRAINED)
    harsh = tmp_path / "harsh.toml"
    harsh.write_text(
        "[testbed]\nprecision = [[1.0, 0.0, 0.9, 0.0], [0.0, 1.0, 0.0, 0.9], [0.9, 0.0, 1.0, 0.0], "
        "[0.0, 0.9, 0.0, 1.0]]\nnoise_factor = 1.0\n[env]\np_goal = 0.85\n"
    )
    cfg = agent_test_conditions(run_cfg, harsh)
    assert cfg.testbed.randomize is None and cfg.testbed.precision is not None and cfg.testbed.noise_factor == 1.0
    assert cfg.env.history_length == 3 and cfg.env.obs_positions  # the agent's observation
    assert cfg.env.p_goal == 0.85  # the test's goal
    assert cfg.goal.schedule == "constant" and cfg.train.demos is None  # nothing of the training


def test_without_a_file_the_run_s_table_is_used_without_its_training_settings() -> None:
    run_cfg = load_config(None, TRAINED)
    cfg = agent_test_conditions(run_cfg, None, ["env.p_goal=0.75"])  # below the curriculum's start: no matter
    assert cfg.env.p_goal == 0.75 and cfg.testbed.randomize is None and cfg.goal.start is None
    assert cfg.env.history_length == 3
    # A fixed coupling on a run trained with a drawn one: its randomisation no longer stands in the way.
    coupled = "[[1.0, 0.0, 0.9, 0.0], [0.0, 1.0, 0.0, 0.9], [0.9, 0.0, 1.0, 0.0], [0.0, 0.9, 0.0, 1.0]]"
    fixed = agent_test_conditions(run_cfg, None, [f"testbed.precision={coupled}"])
    assert fixed.testbed.randomize is None and fixed.testbed.precision is not None


def test_another_observation_or_a_randomised_test_is_refused_with_the_setting(tmp_path: Path) -> None:
    run_cfg = load_config(None, TRAINED)
    with pytest.raises(ConfigError, match=r"set env.history_length=5, but the agent was trained with 3"):
        agent_test_conditions(run_cfg, None, ["env.history_length=5"])
    other = tmp_path / "other.toml"
    other.write_text("[env]\nobs_positions = false\n")
    with pytest.raises(ConfigError, match=r"env.obs_positions=False, but the agent was trained with True"):
        agent_test_conditions(run_cfg, other)
    with pytest.raises(ConfigError, match="domain randomisation is for training"):
        agent_test_conditions(run_cfg, None, ["testbed.randomize.rho=[0.0, 0.5]"])
    same = tmp_path / "same.toml"
    same.write_text("[env]\nhistory_length = 3\n")  # the agent's own value may be given
    assert agent_test_conditions(run_cfg, same).env.history_length == 3
