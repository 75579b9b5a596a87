"""The aligners: they reach the goal, never look past what a table shows, learn the table and keep what they learned."""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fibercouple.aligners import ALIGNERS, QuadraticAligner, make_aligner
from fibercouple.bench import MoveResult, make_virtual_bench
from fibercouple.config import Config
from fibercouple.env import make_env
from fibercouple.episodes.evaluation import evaluate_episodes, evaluate_until_goal
from fibercouple.errors import ConfigError
from fibercouple.optics.coupling import two_mirror_precision
from tests.conftest import make_cfg

#: The black-box references need more than the paper's 30 steps per episode.
LONG_EPISODES = ("env.max_episode_steps=200",)


class StrictBench:
    """A virtual testbed behind exactly the Bench protocol: any other attribute (true positions, the optimum, the
    coupling) raises, so an aligner that peeks fails."""

    def __init__(self, cfg: Config) -> None:
        self._inner = make_virtual_bench(cfg, np.random.default_rng(3))
        self.looked: set[str] = set()

    @property
    def axis_names(self) -> tuple[str, ...]:
        return self._inner.axis_names

    def positions_steps(self) -> np.ndarray:
        return self._inner.positions_steps()

    def move(self, steps: np.ndarray) -> MoveResult:
        return self._inner.move(steps)

    def read_power(self) -> float:
        return self._inner.read_power()

    def stop(self) -> None:
        self._inner.stop()

    def clear_stop(self) -> None:
        self._inner.clear_stop()

    def close(self) -> None:
        self._inner.close()

    def time_s(self) -> float:
        return self._inner.time_s()

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name == "looked":
            raise AttributeError(name)
        self.looked.add(name)
        raise AttributeError(f"a table does not show {name!r}")


@pytest.mark.parametrize(
    ("method", "overrides", "tries"),
    [
        ("separable", (), 20),
        ("quadratic", (), 20),
        ("hill", LONG_EPISODES, 5),
        ("spsa", LONG_EPISODES, 5),
        ("nelder-mead", LONG_EPISODES, 5),
    ],
)
def test_each_aligner_reaches_the_goal_on_a_noise_free_testbed(
    method: str, overrides: tuple[str, ...], tries: int
) -> None:
    cfg = make_cfg("env.p_goal=0.85", *overrides)
    env = make_env(cfg)
    env.reset(seed=11)  # fixed starts
    result = evaluate_until_goal(env, make_aligner(cfg, np.random.default_rng(0), method), tries, 10)
    assert result.summary()["reached"] == 1.0, result.summary()


def test_the_model_aligners_couple_in_a_few_moves() -> None:
    cfg = make_cfg("env.p_goal=0.9")
    for method in ("separable", "quadratic"):
        env = make_env(cfg)
        env.reset(seed=5)
        summary = evaluate_until_goal(env, make_aligner(cfg, np.random.default_rng(0), method), 30, 5).summary()
        assert summary["first_episode_success"] == 1.0 and summary["steps_to_goal"]["median"] <= 4, (method, summary)


@pytest.mark.parametrize("method", sorted(ALIGNERS))
def test_no_aligner_looks_past_what_a_table_shows(method: str) -> None:
    cfg = make_cfg("env.p_goal=0.85")
    bench = StrictBench(cfg)
    env = make_env(cfg, bench=bench)
    env.reset(seed=2)
    result = evaluate_episodes(env, make_aligner(cfg, np.random.default_rng(0), method), 3)
    assert result.episodes == 3
    # Only the env's own check whether the bench is a restartable simulation: nothing an aligner asked for.
    assert bench.looked <= {"restart", "state_dict", "load_state_dict", "varies", "seed_variation", "new_episode"}, (
        bench.looked
    )


def test_the_quadratic_aligner_identifies_coupled_mirrors() -> None:
    truth = two_mirror_precision(0.9)
    cfg = make_cfg("env.p_goal=0.9", f"testbed.precision={truth.tolist()}")
    env = make_env(cfg)
    env.reset(seed=7)
    aligner = make_aligner(cfg, np.random.default_rng(0), "quadratic")
    assert isinstance(aligner, QuadraticAligner)
    evaluate_episodes(env, aligner, 100)
    error = np.linalg.norm(aligner.h - truth) / np.linalg.norm(truth)  # the calibrated diagonal starts at 0.64
    assert aligner.moves < 800 and error < 0.10, (aligner.moves, error, aligner.h.round(2))


@pytest.mark.parametrize("method", sorted(ALIGNERS))
def test_the_state_round_trips_and_continues_identically(method: str) -> None:
    cfg = make_cfg("env.p_goal=0.85")
    first = make_aligner(cfg, np.random.default_rng(0), method)
    env = make_env(cfg)
    env.reset(seed=4)
    evaluate_episodes(env, first, 4)
    copy = make_aligner(cfg, np.random.default_rng(99), method)
    copy.load_state_dict(pickle.loads(pickle.dumps(first.state_dict())))
    obs, info = env.reset()
    actions = []
    for aligner in (first, copy):
        aligner.begin_episode(info)
        actions.append(aligner.act(obs, env))
    if method != "nelder-mead":  # its optimiser restarts each episode: same first step, by construction
        assert np.array_equal(actions[0], actions[1]), method


def test_unknown_methods_and_bad_widths_are_refused() -> None:
    with pytest.raises(ConfigError, match="aligner 'magic' is not one of"):
        make_aligner(Config(), method="magic")
    with pytest.raises(ConfigError, match=r"aligner\.width_steps has 3 entries, expected 4"):
        make_cfg("aligner.width_steps=[1, 2, 3]")
    cfg = Config()
    cfg.aligner.width_steps = [1.0, 2.0, 3.0, -4.0]
    with pytest.raises(ConfigError, match=r"expected 4 positive widths"):
        make_aligner(cfg)
    state = make_aligner(Config(), method="hill").state_dict()
    with pytest.raises(ConfigError, match="of 'hill', not of 'separable'"):
        make_aligner(Config(), method="separable").load_state_dict(state)


@pytest.mark.parametrize("method", ["separable", "quadratic"])
def test_the_model_aligners_find_an_optimum_the_config_does_not_know(method: str) -> None:
    cfg = make_cfg("env.p_goal=0.88")
    # The bench's optimum lies 0.8 σ away from the config's testbed.centre_steps on every axis.
    shifted = cfg.model_copy(deep=True)
    shifted.testbed.optimum_offset_steps = [0.8 * w for w in cfg.testbed.width_steps]
    bench = StrictBench(shifted)
    env = make_env(cfg, bench=bench)
    env.reset(seed=3)
    summary = evaluate_until_goal(env, make_aligner(cfg, np.random.default_rng(0), method), 10, 5).summary()
    assert summary["reached"] == 1.0, summary


def test_a_state_file_is_json_that_round_trips_and_a_pickle_is_never_read(tmp_path: Path) -> None:
    import os

    from fibercouple.aligners.align import align_now, load_state, save_state

    cfg = Config()
    first = make_aligner(cfg, np.random.default_rng(0), "quadratic")
    env = make_env(cfg)
    align_now(env, first, 0.9, 3, seed=0, echo=lambda line: None, from_reset=True)
    path = save_state(first, tmp_path / "a.state")
    json.loads(path.read_text())  # plain JSON, readable by anything
    again = make_aligner(cfg, np.random.default_rng(5), "quadratic")
    load_state(again, path)
    a, b = first.state_dict(), again.state_dict()
    assert a.keys() == b.keys() and a["rng"] == b["rng"]
    assert np.array_equal(a["h"], b["h"]) and np.array_equal(a["optimum"], b["optimum"])

    class Payload:  # what a crafted state file would do when unpickled
        def __reduce__(self) -> tuple[object, tuple[str]]:
            return (os.system, (f"touch {tmp_path / 'ran'}",))

    crafted = tmp_path / "crafted.state"
    crafted.write_bytes(pickle.dumps(Payload()))
    with pytest.raises(ConfigError, match="a pickle, which can run code when read"):
        load_state(again, crafted)
    assert not (tmp_path / "ran").exists()


def _crafted(good: dict[str, Any], kind: str) -> Any:
    import copy

    state = copy.deepcopy(good)
    inner = state["state"]
    if kind == "missing key":
        del inner["h"]
    elif kind == "wrong shape":
        inner["h"] = {"__ndarray__": [[1.0, 0.0], [0.0, 1.0]], "dtype": "float64", "shape": [2, 2]}
    elif kind == "not an array":
        inner["optimum"] = "somewhere"
    elif kind == "nan":
        inner["optimum"] = {"__ndarray__": [float("nan")] * 4, "dtype": "float64", "shape": [4]}
    elif kind == "singular curvature":
        inner["h"] = {"__ndarray__": [[0.0] * 4] * 4, "dtype": "float64", "shape": [4, 4]}
    elif kind == "object dtype":
        inner["h"] = {"__ndarray__": [1, 2], "dtype": "object", "shape": [2]}
    elif kind == "bad shape tag":
        inner["h"] = {"__ndarray__": [1.0, 2.0], "dtype": "float64", "shape": [3, 3]}
    elif kind == "points of another length":
        inner["points"] = [[{"__ndarray__": [0.0, 0.0], "dtype": "float64", "shape": [2]}, 0.1, 1.0]]
    elif kind == "points not triples":
        inner["points"] = [[1, 2]]
    elif kind == "rng of garbage":
        inner["rng"] = {"bit_generator": "PCG64", "state": "x"}
    elif kind == "state a list":
        state["state"] = [1, 2, 3]
    elif kind == "memory garbage":
        inner["memory"] = [[["x", "y", "z"]]]
    elif kind == "episodes text":
        inner["episodes"] = "many"
    elif kind == "huge number":
        inner["power"] = 10**400
    elif kind == "weight out of range":
        inner["points"][0][2] = 7.0
    elif kind == "deep":
        return "[" * 100_000 + "]" * 100_000
    return state


@pytest.mark.parametrize(
    "kind",
    ["missing key", "wrong shape", "not an array", "nan", "singular curvature", "object dtype", "bad shape tag",
     "points of another length", "points not triples", "rng of garbage", "state a list", "memory garbage",
     "episodes text", "huge number", "weight out of range", "deep"],
)  # fmt: skip
def test_a_crafted_state_file_is_refused_with_a_sentence(kind: str, tmp_path: Path) -> None:
    from fibercouple.aligners.align import align_now, load_state, save_state

    cfg = Config()
    first = make_aligner(cfg, np.random.default_rng(0), "quadratic")
    align_now(make_env(cfg), first, 0.9, 2, seed=0, echo=lambda line: None, from_reset=True)
    good = json.loads(save_state(first, tmp_path / "good.json").read_text())
    crafted = _crafted(good, kind)
    path = tmp_path / "crafted.json"
    path.write_text(crafted if isinstance(crafted, str) else json.dumps(crafted))
    refused = r"(holds an aligner state that cannot be used|cannot be read as an aligner state|is not an aligner state)"
    with pytest.raises(ConfigError, match=rf"^--state .*crafted\.json {refused}"):
        load_state(make_aligner(cfg, np.random.default_rng(1), "quadratic"), path)
