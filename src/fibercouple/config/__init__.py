"""Every setting of fibercouple, validated, with the paper's values as defaults.

The defaults are the paper's main experiment: Table 1 (P_min, P_fail, P_goal, a_max, T, n), Table 2 (the eleven
reward constants), appendix C (the virtual testbed) and the reset procedure of §3 with the constants of the
authors' code (SPEC §1.5, §2.4). A config is loaded from TOML, changed with ``section.key=value`` overrides, and
validated as a whole before anything moves: an invalid value raises :class:`ConfigError` naming the key, the value
and what is allowed. ``docs/config.md`` lists every key.

One module per family of sections: :mod:`~fibercouple.config.env` (the MDP, reward, goal, reset, safety,
aligners, bench), :mod:`~fibercouple.config.testbed`, :mod:`~fibercouple.config.learning` (agent, training),
:mod:`~fibercouple.config.lab` (the real table), :mod:`~fibercouple.config.root` (the whole, with the checks
across sections) and :mod:`~fibercouple.config.io` (files and overrides); every public name is here too.
"""

from fibercouple.config.env import (
    COUNTER_LIMIT_STEPS,
    AlignerConfig,
    BenchConfig,
    EnvConfig,
    GoalConfig,
    ResetConfig,
    RewardConfig,
    SafetyConfig,
)
from fibercouple.config.io import (
    apply_overrides,
    config_from_dict,
    config_to_dict,
    dump_config,
    load_config,
    parse_override,
    read_config_file,
    save_config,
)
from fibercouple.config.lab import (
    ActuatorConfig,
    LabConfig,
    MeterConfig,
    MeterKind,
    ScopeConfig,
)
from fibercouple.config.learning import (
    AgentConfig,
    AlignerName,
    TrainConfig,
)
from fibercouple.config.root import (
    Config,
)
from fibercouple.config.testbed import (
    BeamConfig,
    BeamMode,
    RandomizeConfig,
    TestbedConfig,
)
from fibercouple.errors import ConfigError

__all__ = [
    "COUNTER_LIMIT_STEPS",
    "ActuatorConfig",
    "AgentConfig",
    "AlignerConfig",
    "AlignerName",
    "BeamConfig",
    "BeamMode",
    "BenchConfig",
    "Config",
    "ConfigError",
    "EnvConfig",
    "GoalConfig",
    "LabConfig",
    "MeterConfig",
    "MeterKind",
    "RandomizeConfig",
    "ResetConfig",
    "RewardConfig",
    "SafetyConfig",
    "ScopeConfig",
    "TestbedConfig",
    "TrainConfig",
    "apply_overrides",
    "config_from_dict",
    "config_to_dict",
    "dump_config",
    "load_config",
    "parse_override",
    "read_config_file",
    "save_config",
]
