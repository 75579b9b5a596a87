"""A cavity's scanned trace in the observation (``env.obs_trace_bins``): its layout, what it reads, what refuses it."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from fibercouple.config import load_config
from fibercouple.env import make_env
from fibercouple.errors import ConfigError

CAVITY = Path(__file__).resolve().parents[3] / "examples" / "testbed-cavity.toml"


def test_the_trace_is_the_observation_s_tail_and_its_hg00_bin_is_the_mode_matching() -> None:
    bins = 64
    cfg = load_config(CAVITY, [f"env.obs_trace_bins={bins}", "testbed.cavity.detector_noise=0.0"])
    plain = make_env(load_config(CAVITY, ["testbed.cavity.detector_noise=0.0"]))
    env = make_env(cfg)
    assert env.observation_space.shape == (plain.observation_space.shape[0] + bins,)  # type: ignore[index]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's notes on the float bounds
        check_env(env.unwrapped, skip_render_check=True)
    # From the matched table (where the testbed starts), in small moves: the share stays high.
    obs, info = env.reset(seed=1, options={"start_here": True})
    other, _ = plain.reset(seed=1, options={"start_here": True})
    np.testing.assert_array_equal(obs[:-bins], other)  # the rest of the observation is the scalar one, unchanged
    hg00_bin = int(0.05 * bins)  # HG00 resonates 0.05 FSR after the trace's start
    assert obs[-bins + hg00_bin] == pytest.approx(info["power"], abs=0.01) and info["power"] > 0.99
    rng = np.random.default_rng(0)
    for _ in range(5):
        action = rng.uniform(-0.15, 0.15, 6).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        other, *_ = plain.step(action)
        np.testing.assert_array_equal(obs[:-bins], other)
        # Noise-free, every mode's peak stands out: HG00's bin is the efficiency the env rewards.
        assert obs[-bins + hg00_bin] == pytest.approx(info["power"], abs=0.02) and info["power"] > 0.4
        if terminated or truncated:
            break


def test_a_trace_is_refused_where_there_is_none() -> None:
    says = re.escape("env.obs_trace_bins=32 observes a cavity's scanned trace, which needs testbed.model = 'cavity'")
    with pytest.raises(ConfigError, match=says):
        load_config(None, ["env.obs_trace_bins=32"])
    with pytest.raises(ConfigError, match=r"obs_trace_bins"):
        load_config(CAVITY, ["env.obs_trace_bins=-1"])


def test_the_testbed_can_reward_the_share_read_off_its_trace_as_a_table_with_a_scope_does() -> None:
    read = make_env(load_config(CAVITY, ["testbed.cavity.read_from_trace=true"]))
    exact = make_env(load_config(CAVITY, ["testbed.meter_noise_relative=0.0"]))
    rng = np.random.default_rng(3)
    for env in (read, exact):
        env.reset(seed=2)
    for _ in range(6):
        action = rng.uniform(-0.5, 0.5, 6).astype(np.float32)
        _, _, done_read, cut_read, info = read.step(action)
        _, _, done_exact, cut_exact, truth = exact.step(action)
        # Ideal actuators, the same moves: the reading is the optics' share as the peaks give it.
        np.testing.assert_array_equal(info["positions_steps"], truth["positions_steps"])
        assert info["power"] == pytest.approx(truth["power"], abs=0.04)
        assert info["in_motion_power"].shape == truth["in_motion_power"].shape
        if done_read or cut_read or done_exact or cut_exact:
            break
    with pytest.raises(ConfigError, match="read_from_trace"):
        load_config(CAVITY, ["testbed.cavity.read_from_trace='yes please'"])
