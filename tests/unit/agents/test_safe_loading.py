"""A model loaded to be evaluated or started from (not resumed) unpickles nothing of its file."""

from __future__ import annotations

import base64
import json
import zipfile
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

from fibercouple.agents.checkpoint import list_checkpoints
from fibercouple.agents.model_loading import load_algorithm, load_model
from fibercouple.agents.train import train
from fibercouple.errors import CheckpointError
from fibercouple.store.run_dir import RunDir
from tests.conftest import make_cfg
from tests.unit.agents.conftest import TINY, quiet

ALGOS = {
    "sac": [],
    "td3": ["agent.hyperparameters={buffer_size=2000, action_noise_sigma=0.1}"],
    "tqc": [],
    "crossq": [],
    "sac + DroQ critics": ["agent.critic_layer_norm=true", "agent.critic_dropout=0.01"],
    "ppo": ["agent.hyperparameters={n_steps=64, batch_size=64}"],
    "a2c": ["agent.hyperparameters={}"],
}


class _Payload:
    """What a crafted file would carry: unpickling it writes a file (it could do anything)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (Path.write_text, (self.marker, "ran"))


def _model_zip(run: Path) -> Path:
    return list_checkpoints(run / "checkpoints")[-1].path / "model.zip"


@pytest.mark.parametrize("algo", list(ALGOS))
def test_a_safely_loaded_model_acts_as_the_saved_one(algo: str, tmp_path: Path) -> None:
    steps = 64 if algo == "ppo" else 40
    cfg = make_cfg(*TINY, f"agent.algo={algo.split()[0]}", f"train.total_steps={steps}", *ALGOS[algo])
    train(cfg, tmp_path / "run", reporter=quiet())
    safe, _ = load_model(RunDir.open(tmp_path / "run"))
    trusted = load_algorithm(cfg, _model_zip(tmp_path / "run"), None)  # every pickled entry read
    obs = np.random.default_rng(0).uniform(0, 0.5, (5, *safe.observation_space.shape)).astype(np.float32)
    assert np.allclose(safe.predict(obs, deterministic=True)[0], trusted.predict(obs, deterministic=True)[0])
    assert safe.observation_space == trusted.observation_space and safe.action_space == trusted.action_space


def test_a_run_with_prior_data_loads_safely(tmp_path: Path) -> None:
    cfg = make_cfg(*TINY, "agent.algo=sac", "train.total_steps=40", "train.prior=['hill:1']", "train.prior_size=100")
    train(cfg, tmp_path / "run", reporter=quiet())
    model, step = load_model(RunDir.open(tmp_path / "run"))
    assert step == 40 and type(model.replay_buffer).__name__ == "PriorMixReplayBuffer"


def _tamper(path: Path, key: str, payload: object) -> None:
    with zipfile.ZipFile(path) as archive:
        files = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(files["data"])
    data[key] = {":type:": "<class 'object'>", ":serialized:": base64.b64encode(cloudpickle.dumps(payload)).decode()}
    files["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(path, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)


def test_a_crafted_model_runs_no_code_when_loaded(tmp_path: Path) -> None:
    cfg = make_cfg(*TINY, "agent.algo=sac", "train.total_steps=40")
    train(cfg, tmp_path / "run", reporter=quiet())
    path = _model_zip(tmp_path / "run")
    marker = tmp_path / "ran.txt"
    _tamper(path, "observation_space", _Payload(marker))  # an entry fibercouple rebuilds: never read
    load_algorithm(cfg, path, None, safe=True)
    assert not marker.exists()
    _tamper(path, "surprise", _Payload(marker))  # an entry it does not know: refused, not read
    with pytest.raises(CheckpointError, match=r"pickled entries that fibercouple does not rebuild \(surprise\)"):
        load_algorithm(cfg, path, None, safe=True)
    assert not marker.exists()
