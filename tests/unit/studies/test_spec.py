"""Study files: the shipped ones are valid, a study round-trips, and a bad one is refused with its name."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from fibercouple.config import config_from_dict
from fibercouple.errors import ConfigError
from fibercouple.studies.spec import catalog_names, load_study, parse_study, plan_runs, study_text

GOOD = """
name = "tiny"
base = ["env.p_goal=0.85"]
grid = { "agent.algo" = ["sac", "tqc"], "env.history_length" = [2, 4] }
seeds = 3
steps = 5000
"""

#: SPEC §3: every experiment script of the authors' Virtual_testbed/ has a study.
PAPER_STUDIES = {
    "reward_prefactors",
    "reward_alpha_beta_step",
    "reward_alpha_beta_goal",
    "reward_alpha_beta_fail",
    "episode_length",
    "episode_length_max_action",
    "p_goal",
    "goal_step_curriculum",
    "goal_linear_curriculum",
    "history_length",
    "observation_ablations",
    "max_action",
    "algorithms",
    "reset_methods",
    "noise_factor",
    "replay_at_goal_change",
    "pretraining_transfer",
}


def test_every_study_of_the_paper_is_shipped_and_valid() -> None:
    assert set(catalog_names()) >= PAPER_STUDIES
    for name in catalog_names():
        spec = load_study(name)
        assert spec.name == name
        assert spec.paper, f"{name} says where the paper shows it"
        for scale in ("full", "reduced", "smoke"):
            assert plan_runs(spec, scale).runs


def test_a_study_round_trips() -> None:
    spec = parse_study(GOOD)
    again = parse_study(tomli_w.dumps(spec.model_dump(exclude_defaults=True)))
    assert again == spec


def test_the_grid_times_the_seeds() -> None:
    scaled = plan_runs(parse_study(GOOD), "full", ["train.eval_episodes=7"])
    assert len(scaled.runs) == 2 * 2 * 3
    assert len({r.name for r in scaled.runs}) == 12  # one folder each
    run = next(r for r in scaled.runs if r.values == {"agent.algo": "tqc", "env.history_length": 2} and r.seed == 1)
    cfg = config_from_dict({}, run.overrides)
    assert (cfg.agent.algo, cfg.env.history_length, cfg.seed, cfg.train.total_steps) == ("tqc", 2, 1, 5000)
    assert cfg.env.p_goal == 0.85 and cfg.train.eval_episodes == 7  # the base and the extra settings
    assert run.group == "algo=tqc history_length=2"


def test_scales() -> None:
    spec = load_study("algorithms")
    full, reduced, smoke = (plan_runs(spec, s) for s in ("full", "reduced", "smoke"))
    assert (len(full.runs), full.steps) == (7 * 3 * 5, 100_000)
    # reduced: SAC, TQC and CrossQ at 0.85, 3 seeds, 1e4 steps (about an hour on 2 cores)
    assert {r.values["agent.algo"] for r in reduced.runs} == {"sac", "tqc", "crossq"}
    assert (len(reduced.runs), reduced.steps) == (9, 10_000)
    assert smoke.steps == 256 and smoke.seeds == 1
    # the longest runs are planned to start first (CrossQ is the slowest per step)
    assert max(reduced.runs, key=lambda r: r.cost).values["agent.algo"] == "crossq"


def test_variants_and_pretraining() -> None:
    spec = load_study("pretraining_transfer")
    runs = plan_runs(spec, "full").runs
    by_variant = {r.values["variant"]: r for r in runs if r.seed == 0}
    assert by_variant["scratch"].pretrain is None
    assert by_variant["pretrained_replay"].pretrain == {
        "steps": 100_000,
        "set": ["testbed.noise_factor=0.0"],
        "replay": True,
    }
    assert plan_runs(spec, "reduced").runs[-1].pretrain["steps"] == 10_000  # type: ignore[index]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (GOOD + "colour = 'blue'\n", "colour: unknown key"),
        ('name = "x"\nsteps = 10\n', "needs a grid or variants"),
        ('name = "x"\ngrid = { "agent.algo" = [] }\n', "grid key 'agent.algo' has no values"),
        ('name = "x"\ngrid = { "agent.algo" = ["sac", "rainbow"] }\n', "run algo-rainbow_seed0"),
        ('name = "x"\ngrid = { "env.p_goal" = [0.9] }\nbase = ["env.nonsense=1"]\n', "nonsense"),
        ('name = "x"\ngrid = { "env.p_goal" = [0.9] }\nbase = ["env.p_goal"]\n', "expected section.key=value"),
        ('name = "a b"\ngrid = { "env.p_goal" = [0.9] }\n', "it names a folder"),
        (GOOD + '[scale.reduced]\ngrid = { "agent.algo" = ["ppo"] }\n', "not in the grid"),
        (GOOD + '[scale.reduced]\ngrid = { "env.p_goal" = [0.9] }\n', "not a key of the grid"),
        (GOOD + "[scale.huge]\nsteps = 1\n", "scale.huge"),
        ("name = ", "not valid TOML"),
        ('name = "x"\ngrid = { "agent.algo" = ["ppo"] }\nbase = ["agent.hyperparameters.tau=0.1"]\n', "tau not"),
    ],
)
def test_a_bad_study_is_refused_with_its_name(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=r"study mine\.toml") as err:
        parse_study(text, "mine.toml")
    assert message in str(err.value)


def test_an_unknown_study_names_the_shipped_ones(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="algorithms"):
        study_text("no_such_study")
    with pytest.raises(ConfigError, match="does not exist"):
        study_text(tmp_path / "missing.toml")
    path = tmp_path / "mine.toml"
    path.write_text(GOOD)
    assert load_study(path).name == "tiny"


def test_smoke_runs_start_learning_early_where_the_algorithm_has_a_replay_buffer() -> None:
    text = 'name = "x"\ngrid = { "agent.algo" = ["sac", "ppo"] }\n'
    runs = {r.values["agent.algo"]: r for r in plan_runs(parse_study(text), "smoke").runs}
    sac, ppo = (config_from_dict({}, runs[a].overrides) for a in ("sac", "ppo"))
    assert sac.agent.hyperparameters == {"learning_starts": 16}
    assert ppo.agent.hyperparameters == {}  # PPO takes no learning_starts
    assert sac.train.total_steps == 256 and sac.train.eval_episodes == 3


def test_a_bad_scale_is_refused() -> None:
    with pytest.raises(ConfigError, match="--scale 'huge'"):
        plan_runs(parse_study(GOOD), "huge")


@settings(max_examples=25, deadline=None)
@given(
    histories=st.lists(st.integers(1, 8), min_size=1, max_size=3, unique=True),
    lengths=st.lists(st.integers(5, 60), min_size=1, max_size=3, unique=True),
    seeds=st.integers(1, 4),
    seed_start=st.integers(0, 100),
)
def test_a_plan_has_one_run_per_combination_and_seed(
    histories: list[int], lengths: list[int], seeds: int, seed_start: int
) -> None:
    grid = {"env.history_length": histories, "env.max_episode_steps": lengths}
    spec = parse_study(tomli_w.dumps({"name": "p", "grid": grid, "seeds": seeds, "seed_start": seed_start}))
    runs = plan_runs(spec).runs
    assert len(runs) == len(histories) * len(lengths) * seeds
    assert len({r.name for r in runs}) == len(runs)  # one folder each
    seen = set()
    for run in runs:
        cfg = config_from_dict({}, run.overrides)
        seen.add((cfg.env.history_length, cfg.env.max_episode_steps, cfg.seed))
        assert run.values == {
            "env.history_length": cfg.env.history_length,
            "env.max_episode_steps": cfg.env.max_episode_steps,
        }
    assert seen == {(h, t, s) for h in histories for t in lengths for s in range(seed_start, seed_start + seeds)}


@pytest.mark.parametrize(
    ("study", "setting", "said"),
    [
        ("algorithms", "env.p_goal=0.9", "the study varies env.p_goal over its grid (0.8, 0.85)"),  # smoke
        ("reset_methods", "reset.method='authors'", "the study's variant A sets reset.method"),
        ("algorithms", "train.total_steps=1500", "a study sets train.total_steps itself (its scale's 256 steps)"),
        ("algorithms", "seed=3", "a study sets seed itself (its 1 seeds)"),
    ],
)
def test_a_set_the_study_would_override_or_mislabel_is_refused(study: str, setting: str, said: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(said)):
        plan_runs(load_study(study), "smoke", [setting])
    assert plan_runs(load_study("algorithms"), "smoke", ["testbed.noise_factor=1"]).runs  # any other key is fine


def test_a_study_s_cost_comes_from_the_measured_training_rates() -> None:
    from fibercouple.studies.estimate import STEPS_PER_S, estimate

    runs = plan_runs(load_study("algorithms"), "reduced").runs
    for run in runs:
        algo = run.values["agent.algo"]
        assert run.cost == pytest.approx(run.steps / STEPS_PER_S[algo])
    cost = estimate([r.cost for r in runs], 2)
    assert cost.runs == 9 and cost.core_hours == pytest.approx(sum(r.cost for r in runs) / 3600)
    assert cost.wall_hours == pytest.approx(max(cost.core_hours / 2, max(r.cost for r in runs) / 3600))
    assert estimate([3600.0 * 5], 8).wall_hours == pytest.approx(5.0)  # never less than the longest run
    assert estimate([], 2).sentence().startswith("0 runs, about 0.00 core-hours")


@pytest.mark.parametrize("name", ["testbed-cavity.toml", "testbed-harsh.toml", "lab-emulated-cavity.toml"])
def test_a_config_file_becomes_the_overrides_that_rebuild_it(name: str) -> None:
    from fibercouple.config import config_from_dict, config_to_dict, load_config
    from fibercouple.studies.spec import config_overrides

    path = Path(__file__).resolve().parents[3] / "examples" / name
    overrides = config_overrides(path)
    assert overrides and all("=" in o for o in overrides)
    assert config_to_dict(config_from_dict({}, overrides)) == config_to_dict(load_config(path))
