"""Prior data: a separate buffer, a fixed share of every batch, saved with the checkpoints, never overwritten."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces

from fibercouple.agents.callbacks import StopRequest
from fibercouple.agents.model_loading import load_model
from fibercouple.agents.prior import PriorMixReplayBuffer
from fibercouple.agents.registry import check_settings
from fibercouple.agents.sources import RunRef, parse_source
from fibercouple.agents.train import train
from fibercouple.errors import CheckpointError, ConfigError
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet

# Trains agents: `make test` runs these, `make test-fast` leaves them out.
pytestmark = pytest.mark.slow

OBS = spaces.Box(-1.0, 2.0, (3,), dtype=np.float32)
ACT = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


def _buffer(fraction: float) -> PriorMixReplayBuffer:
    buffer = PriorMixReplayBuffer(100, OBS, ACT, device="cpu", prior_size=50, prior_fraction=fraction)
    for target, reward, n in ((buffer.prior, -1.0, 30), (buffer, 1.0, 60)):
        for _ in range(n):
            obs = np.zeros((1, 3), dtype=np.float32)
            target.add(obs, obs, np.zeros((1, 2), dtype=np.float32), np.array([reward]), np.array([False]), [{}])
    return buffer


@pytest.mark.parametrize(("fraction", "batch", "prior"), [(0.5, 256, 128), (0.25, 64, 16), (0.0, 32, 0), (0.3, 10, 3)])
def test_the_prior_share_of_a_batch_is_the_configured_fraction(fraction: float, batch: int, prior: int) -> None:
    buffer = _buffer(fraction)
    sample = buffer.sample(batch)
    rewards = sample.rewards.numpy().ravel()
    assert len(rewards) == batch
    assert int((rewards < 0).sum()) == prior == buffer.prior_share(batch)


def test_online_data_never_overwrites_the_prior_buffer() -> None:
    buffer = _buffer(0.5)
    before = buffer.prior.rewards.copy()
    for _ in range(500):  # the online buffer wraps round five times
        obs = np.ones((1, 3), dtype=np.float32)
        buffer.add(obs, obs, np.zeros((1, 2), dtype=np.float32), np.array([2.0]), np.array([False]), [{}])
    assert np.array_equal(buffer.prior.rewards, before) and buffer.prior.size() == 30


def test_sources_are_read_as_an_aligner_or_a_run(tmp_path: Path) -> None:
    assert parse_source("quadratic:20", "train.prior").aligner == "quadratic"
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.toml").write_text("")
    source = parse_source(f"{tmp_path / 'run'}:500", "train.prior")
    assert source.run == RunRef(tmp_path / "run", 500)
    with pytest.raises(ConfigError, match="expected NAME:EPISODES"):
        parse_source(str(tmp_path / "nowhere"), "train.prior")
    with pytest.raises(ConfigError, match=r"train.prior 'magic:3': 'magic' is not an aligner"):
        parse_source("magic:3", "train.prior")
    with pytest.raises(ConfigError, match=r"train.prior needs an off-policy algorithm"):
        check_settings(make_cfg("train.prior=['hill:2']", "agent.algo='ppo'"))


def test_prior_demonstrations_fill_the_prior_buffer_and_survive_a_resume(tmp_path: Path) -> None:
    from tests.unit.agents.test_train import StopAt

    cfg = make_cfg(
        *TINY,
        "agent.algo=sac",
        "agent.hyperparameters={buffer_size=150}",
        "train.total_steps=360",
        "train.prior=['hill:3']",
        "train.prior_fraction=0.5",
        "train.prior_size=500",
    )
    stop = StopRequest()
    first = train(cfg, tmp_path / "run", stop=stop, reporter=StopAt(300, stop))
    assert first.interrupted
    log = StepLog(tmp_path / "run" / "steps.sqlite")
    prior_steps = log.query("SELECT COUNT(*) FROM steps WHERE source = 'prior:hill'")[0][0]
    assert 3 <= prior_steps <= 90  # three episodes of table steps, counted and logged
    checkpoint = tmp_path / "run" / "checkpoints" / "step_000000300"
    assert (checkpoint / "prior_buffer.npz").is_file()
    with np.load(checkpoint / "prior_buffer.npz") as data:
        saved_rewards = data["rewards"].copy()
    assert len(saved_rewards) == prior_steps
    train(RunDir.open(tmp_path / "run").config(), tmp_path / "run", resume=True, reporter=quiet())
    _, step = load_model(RunDir.open(tmp_path / "run"))
    assert step == 360
    with np.load(tmp_path / "run" / "checkpoints" / "step_000000360" / "prior_buffer.npz") as data:
        assert np.array_equal(data["rewards"], saved_rewards)  # 210 online steps through a 150-step buffer later


def test_another_runs_replay_buffer_becomes_the_prior(tmp_path: Path) -> None:
    base = [*TINY, "agent.algo=sac", "train.total_steps=120"]
    train(make_cfg(*base), tmp_path / "pre", reporter=quiet())
    cfg = make_cfg(*base, f"train.prior=['{tmp_path / 'pre'}']", "train.total_steps=110")
    train(cfg, tmp_path / "fine", reporter=quiet())
    with np.load(tmp_path / "pre" / "checkpoints" / "step_000000120" / "replay_buffer.npz") as data:
        source = data["observations"].copy()
    with np.load(tmp_path / "fine" / "checkpoints" / "step_000000110" / "prior_buffer.npz") as data:
        assert np.array_equal(data["observations"], source)  # all 120 transitions, in order
    events = StepLog(tmp_path / "fine" / "steps.sqlite").query("SELECT message FROM events WHERE kind = 'prior'")
    assert events and "120 transitions of" in events[0][0] and "not new table steps" in events[0][0]


def test_runs_whose_observations_mean_other_things_are_refused_though_their_shape_is_the_same(tmp_path: Path) -> None:
    # no power average but the positions: 33 numbers, as the paper's layout, with another meaning
    other = [*TINY, "agent.algo=sac", "env.obs_power_average=false", "env.obs_positions=true", "train.total_steps=100"]
    train(make_cfg(*other), tmp_path / "other", reporter=quiet())
    mine = [*TINY, "agent.algo=sac", "train.total_steps=50"]
    assert make_cfg(*other).env != make_cfg(*mine).env
    with pytest.raises(ConfigError, match=r"that run had env\.obs_power_average=False, this one True"):
        train(make_cfg(*mine, f"train.prior=['{tmp_path / 'other'}']"), tmp_path / "prior", reporter=quiet())
    with pytest.raises(CheckpointError, match=r"that run had env\.obs_power_average=False, this one True"):
        train(make_cfg(*mine), tmp_path / "init", init_from=str(tmp_path / "other"), reporter=quiet())
    assert not (tmp_path / "init").exists() and not (tmp_path / "prior").exists()  # refused before anything
