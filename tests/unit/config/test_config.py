from __future__ import annotations

from pathlib import Path

import pytest

from fibercouple.agents.registry import check_settings
from fibercouple.config import Config, ConfigError, config_to_dict, load_config, parse_override, save_config


def test_defaults_are_the_papers_tables(cfg: Config) -> None:
    # Table 1
    assert (cfg.env.p_min, cfg.env.p_fail, cfg.env.p_goal) == (0.2, 0.05, 0.85)
    assert (cfg.env.max_action_steps, cfg.env.max_episode_steps, cfg.env.history_length) == (6000, 30, 4)
    # Table 2
    r = cfg.reward
    assert (r.amp_step, r.amp_fail, r.amp_goal) == (10, 100, 100)
    assert (r.alpha_step, r.alpha_fail, r.alpha_goal) == (0.9, 0.5, 0.5)
    assert (r.beta_step, r.beta_fail_time, r.beta_fail_power, r.beta_goal_time, r.beta_goal_power) == (5, 5, 5, 5, 1)
    # Appendix C and the reset constants
    assert cfg.testbed.amplitude == 0.92
    assert cfg.testbed.centre_steps == [5470785, 5573194, 5461786, 5178016]
    assert cfg.testbed.width_steps == [11994, 19145, 12769, 17885]
    assert cfg.testbed.in_motion_samples == 10
    assert cfg.reset.neutral_every_episodes == 10 and cfg.reset.neutral_below_power == 0.09
    assert cfg.window_steps() == ([3e6] * 4, [7e6] * 4)


def test_toml_round_trip(tmp_path: Path) -> None:
    cfg = load_config(None, ["env.p_goal=0.9", "testbed.noise_factor=1", "testbed.optimum_offset_steps=[1,2,3,4]"])
    path = save_config(cfg, tmp_path / "run" / "config.toml")
    again = load_config(path)
    assert again == cfg
    assert config_to_dict(again)["env"]["p_goal"] == 0.9


def test_overrides_are_read_as_toml_values() -> None:
    assert parse_override("env.p_goal=0.9") == (["env", "p_goal"], 0.9)
    assert parse_override("env.obs_positions=true") == (["env", "obs_positions"], True)
    assert parse_override("testbed.actuator_model=backlash") == (["testbed", "actuator_model"], "backlash")
    assert parse_override("testbed.width_steps=[1, 2]") == (["testbed", "width_steps"], [1, 2])
    with pytest.raises(ConfigError, match=r"expected section\.key=value"):
        parse_override("env.p_goal")


def test_file_values_and_overrides_combine(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[env]\np_goal = 0.88\nhistory_length = 3\n")
    cfg = load_config(path, ["env.history_length=5"])
    assert cfg.env.p_goal == 0.88 and cfg.env.history_length == 5


BAD = [
    (["env.p_goal=1.3"], "env.p_goal=1.3", "less than or equal to 1"),
    (["env.p_min=-0.1"], "env.p_min=-0.1", "greater than 0"),
    (["reward.alpha_goal=1.5"], "reward.alpha_goal=1.5", "less than or equal to 1"),
    (["env.p_fail=0.3"], "env.p_fail=0.3", "p_fail < p_min < p_goal"),
    (["env.p_fail=0.9", "env.p_min=0.1"], "env.p_fail=0.9", "p_fail < p_min < p_goal"),
    (["env.max_action_steps=0"], "env.max_action_steps=0", "greater than 0"),
    (["env.max_action_steps=-5"], "env.max_action_steps=-5", "greater than 0"),
    (["env.history_length=0"], "env.history_length=0", "greater than or equal to 1"),
    (["env.max_episode_steps=0"], "env.max_episode_steps=0", "greater than 0"),
    (["env.p_goal_typo=0.9"], "env.p_goal_typo", "unknown key"),
    (["nosection.key=1"], "nosection", "unknown key"),
    (["env.max_action_steps=8000"], "env.max_action_steps=8000", "safety.max_agent_step_steps=6000"),
    (["reward.amp_goal=5"], "reward.amp_goal=5", "A_f, A_g ≥ A_s"),
    (["env.p_goal=0.95"], "env.p_goal=0.95", "testbed.amplitude=0.92"),
    (["env.p_goal=0.25"], "env.p_goal=0.25", "env.p_min + reset.target_margin"),
    (["testbed.width_steps=[1, 2, 3]"], "testbed.width_steps has 3 entries", "expected 4"),
    (["testbed.width_steps=[1, 2, 3, -4]"], "testbed.width_steps", "> 0"),
    (["reset.neutral_steps=[1, 2, 3, 4]"], "reset.neutral_steps[0]=1", "outside the safety window"),
    (["reset.random_step_steps=20000"], "reset.random_step_steps=20000", "safety.max_reset_step_steps=10000"),
    (["goal.schedule=step"], "goal.schedule='step'", "needs goal.start"),
    (["goal.schedule=linear", "goal.start=0.89"], "goal.start=0.89", "exceeds the final goal"),
    (["testbed.noise_factor=-1"], "testbed.noise_factor=-1", "greater than or equal to 0"),
    (["testbed.actuator_model=magic"], "testbed.actuator_model='magic'", "dead_zone"),
    (["testbed.precision=[[1,0.5],[0.5,1]]"], "testbed.precision has 2 entries", "expected 4"),
    (["testbed.dead_zone_files=['a','b','c','d']"], "testbed.dead_zone_files", "does not exist"),
    (["safety.window_min_steps=8e6"], "window_min_steps=8000000.0", "must be <"),
    (["testbed.in_motion_samples=1"], "testbed.in_motion_samples=1", "greater than or equal to 2"),
    # Values that once passed validation and then crashed a run or silently misbehaved.
    (["safety.window_max_steps=1e30"], "safety.window_max_steps=1e+30", "within ±2147483647"),
    (["safety.window_max_steps=inf"], "safety.window_max_steps=inf", "a finite number of steps"),
    (["safety.window_min_steps=[3e6, 3e6, -inf, 3e6]"], "safety.window_min_steps=-inf", "finite"),
    (["agent.hyperparameters={learning_rate='abc'}"], "agent.hyperparameters.learning_rate='abc'", "positive number"),
    (["agent.hyperparameters={learning_rate=nan}"], "learning_rate=nan", "positive number"),
    (["agent.device='foo'"], "agent.device='foo'", "auto, cpu, cuda, cuda:N or mps"),
    (["agent.hyperparameters={batch_size=0}"], "agent.hyperparameters.batch_size=0", "≥ 1"),
    (["agent.hyperparameters={buffer_size=-1}"], "agent.hyperparameters.buffer_size=-1", "≥ 1"),
    (["agent.hyperparameters={gamma=1.5}"], "agent.hyperparameters.gamma=1.5", "[0, 1]"),
    (["agent.hyperparameters={gradient_steps=0}"], "gradient_steps=0", "or -1"),
    (["agent.hyperparameters={ent_coef='often'}"], "ent_coef='often'", "'auto'"),
    (["agent.net_arch=[0]"], "agent.net_arch=[0]", "each ≥ 1"),
    (["agent.net_arch=[]"], "agent.net_arch=[]", "one or more"),
]


def test_values_an_algorithm_can_take_pass() -> None:
    cfg = load_config(
        None,
        [
            "agent.hyperparameters={ent_coef='auto_0.1', gradient_steps=-1, learning_rate=1e-3, batch_size=64}",
            "agent.device='cuda:1'",
            "safety.window_max_steps=2147483647",
        ],
    )
    assert cfg.agent.hyperparameters["ent_coef"] == "auto_0.1" and cfg.agent.device == "cuda:1"


@pytest.mark.parametrize(("overrides", "key", "allowed"), BAD, ids=[b[1] for b in BAD])
def test_bad_values_are_refused_with_key_value_and_range(overrides: list[str], key: str, allowed: str) -> None:
    # What an algorithm takes is the registry's to check (before a run starts), the rest the config's (on loading).
    with pytest.raises(ConfigError) as err:
        check_settings(load_config(None, overrides))
    assert key in str(err.value)
    assert allowed in str(err.value)


def test_a_precision_matrix_must_be_valid() -> None:
    eye = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"
    assert load_config(None, [f"testbed.precision={eye}"]).testbed.precision is not None
    with pytest.raises(ConfigError, match="diagonal"):
        load_config(None, ["testbed.precision=[[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"])
    with pytest.raises(ConfigError, match="positive definite"):
        load_config(None, ["testbed.precision=[[1,2,0,0],[2,1,0,0],[0,0,1,0],[0,0,0,1]]"])


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="is a folder, not a TOML file"):
        load_config(tmp_path)
    broken = tmp_path / "broken.toml"
    broken.write_text("[env\np_goal = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(broken)


@pytest.mark.parametrize(
    "setting",
    ["lab.io_timeout_s=inf", "lab.settle_s=nan", "lab.poll_period_s=inf", "lab.move_timeout_s=inf",
     "lab.laser_timeout_s=1e9", "lab.retry_backoff_s=-1"],
)  # fmt: skip
def test_lab_times_are_finite_and_bounded(setting: str) -> None:
    lab = Path(__file__).resolve().parents[3] / "examples" / "lab-emulated.toml"
    with pytest.raises(ConfigError, match=setting.split("=")[0].replace(".", r"\.")):
        load_config(lab, [setting])


def test_one_controller_or_meter_named_twice_is_refused() -> None:
    from fibercouple.errors import ConfigError

    axes = "lab.actuators=[{name='m1x', serial='26004585'}, {name='m1y', serial='26004585'}]"
    with pytest.raises(
        ConfigError, match="axes m1x and m1y both name the controller 26004585; each axis needs its own"
    ):
        load_config(None, [axes])
    twice = "lab.actuators=[{name='m1x', serial='26004585'}, {name='m1x', serial='26004587'}]"
    with pytest.raises(ConfigError, match="the axis name 'm1x' is given twice"):
        load_config(None, [twice])
    meters = [
        "lab.fiber_meter={resource='USB0::1::INSTR', serial='1922851'}",
        "lab.reference_meter={resource='USB0::2::INSTR', serial='1922851'}",
    ]
    with pytest.raises(ConfigError, match="both name the meter 1922851"):
        load_config(None, meters)


def test_kim101_axes_share_a_controller_on_their_own_channels() -> None:
    from fibercouple.errors import ConfigError

    four = ", ".join(f"{{name='{n}', kind='kim101', serial='97101234', channel={c}}}" for c, n in
                     enumerate(("m1x", "m1y", "m2x", "m2y"), start=1))  # fmt: skip
    cfg = load_config(None, [f"lab.actuators=[{four}]"])
    assert [(a.kind, a.channel) for a in cfg.lab.actuators] == [("kim101", c) for c in (1, 2, 3, 4)]
    refused = {  # the checks of one kind's settings are fibercouple.bench.lab.kinds's (test_controller_kinds.py)
        "{name='m1x', kind='kim101', serial='97101234', channel=5}": r"lab\.actuators\.0\.channel",
        "{name='m1x', kind='kim101', serial='97101234', channel=1}, {name='m1y', kind='kim101', serial='97101234', "
        "channel=1}": "axes m1x and m1y both name channel 1 of the controller 97101234",
        "{name='m1x', kind='kim101', serial='97101234', channel=1}, {name='m1y', serial='97101234'}": (
            r"axes m1x \(kim101\) and m1y \(kst101\) name the same controller 97101234"
        ),
    }
    for axes, message in refused.items():
        with pytest.raises(ConfigError, match=message):
            load_config(None, [f"lab.actuators=[{axes}]"])


def test_every_example_config_loads() -> None:
    examples = sorted((Path(__file__).resolve().parents[3] / "examples").glob("*.toml"))
    assert len(examples) >= 10
    for example in examples:
        cfg = load_config(example)  # a broken example is refused here, naming its key
        assert cfg.n_axes == (6 if cfg.testbed.model == "cavity" else 4), example.name
    kinds = {a.kind for e in examples for a in load_config(e).lab.actuators}
    assert {"kst101", "kim101", "picomotor8742"} <= kinds


def test_a_config_file_that_is_not_utf8_or_not_toml_is_refused_with_a_sentence(tmp_path: Path) -> None:
    latin = tmp_path / "latin1.toml"
    latin.write_bytes("# Justage am Tisch\n[env]\np_goal = 0.9 # Kopplung für\xe9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin1\.toml is not UTF-8 text: byte 0xfc on line 3 .*save it as UTF-8"):
        load_config(latin, [])
    broken = tmp_path / "broken.toml"
    broken.write_text("[env\np_goal = 0.9\n")
    with pytest.raises(ConfigError, match=r"broken\.toml is not valid TOML"):
        load_config(broken, [])


def test_a_thorlabs_meter_is_written_without_scpi_keys_and_round_trips_through_config_show(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fibercouple.cli import app
    from fibercouple.config import config_to_dict
    from fibercouple.errors import ConfigError

    meters = (
        "lab.fiber_meter={kind='thorlabs-pm', resource='USB0::1::INSTR', serial='P1'}",
        "lab.reference_meter={kind='scpi', resource='TCPIP::h::5025::SOCKET', serial='D2', model='34461A', "
        "query='MEAS:VOLT:DC?', scale=0.002}",
    )
    cfg = load_config(None, list(meters))
    data = config_to_dict(cfg)["lab"]
    assert not {"query", "setup", "scale", "offset"} & set(data["fiber_meter"])  # none of an scpi meter's keys
    assert data["reference_meter"]["query"] == "MEAS:VOLT:DC?" and data["reference_meter"]["scale"] == 0.002
    path = tmp_path / "table.toml"
    shown = CliRunner().invoke(app, ["config", "show", *[f"--set={m}" for m in meters]])
    assert shown.exit_code == 0, shown.output
    path.write_text(shown.output)
    assert load_config(path) == cfg  # what `config show` prints loads back as the same configuration
    assert "MEAS:VOLT:DC?" in shown.output and shown.output.count("query") == 1
    # The query it is read with anyway is taken; any other scpi key is refused with what to do.
    assert load_config(None, [meters[0].replace("serial='P1'", "serial='P1', query='MEAS:POW?'")])
    with pytest.raises(ConfigError, match='scale is a setting of kind = "scpi": remove scale'):
        load_config(None, [meters[0].replace("serial='P1'", "serial='P1', scale=2.0")])
