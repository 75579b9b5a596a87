"""Where an agent is tested, apart from how it was trained: the test conditions of ``evaluate``, ``compare``, ``hold``.

The conditions are a TOML file (``--config``) or, without one, the run's own configuration; ``--set`` applies to
either. Three kinds of settings are treated apart:

* **Training-only** settings never reach a test: domain randomisation (``testbed.randomize``), the goal curriculum
  (``[goal]``) and the training section (``[train]``: demonstrations, prior data, learner). A test runs on one table
  at one goal. A run's own are dropped; a test file or ``--set`` that gives ``testbed.randomize`` is refused.
* **What the agent observes** comes from the run: the observation layout (``env.history_length``, the ``env.obs_*``
  switches), the action scale (``env.max_action_steps``) and the axes (``testbed.axis_names``). A test file that
  leaves them out gets the run's; one that gives another value is refused, naming it.
* **Everything else** — the bench, the testbed's optics and noise, the reset, ``env.p_goal`` — is the test's.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from fibercouple.config import Config, config_from_dict, config_to_dict, load_config, parse_override, read_config_file
from fibercouple.env.fiber_env import OBSERVATION_KEYS
from fibercouple.errors import ConfigError

#: The sections a test leaves at their defaults, whatever the run or the file says.
TRAINING_ONLY_SECTIONS = ("goal", "train")
#: What the agent observes and sends, taken from the run.
AGENT_KEYS = (*(f"env.{key}" for key in OBSERVATION_KEYS), "testbed.axis_names")


def agent_test_conditions(run_cfg: Config, config: str | Path | None = None, overrides: Iterable[str] = ()) -> Config:
    """The conditions to test an agent trained with ``run_cfg`` in (see the module docstring).

    :param config: the test conditions' TOML file (None: the run's own configuration).
    :param overrides: ``--set`` values, on top of either.
    :raises ConfigError: a training-only setting or another observation than the agent's was asked for.
    """
    overrides = list(overrides)
    raw = None if config is None else _raw(config)
    given = {".".join(parse_override(text)[0]) for text in overrides} | set(_flatten(raw or {}))
    if any(key == "testbed.randomize" or key.startswith("testbed.randomize.") for key in given):
        raise ConfigError(
            "the test conditions set testbed.randomize: domain randomisation is for training; a test runs on one "
            "table (set its testbed.* values instead)"
        )
    theirs = config_to_dict(run_cfg)
    base = _without_training(raw if raw is not None else theirs)
    asked = [key for key in AGENT_KEYS if key in given]
    if asked:  # the test's own values of what the agent observes, read once
        wanted = config_to_dict(config_from_dict(base, overrides))
        for key in asked:
            if _get(wanted, key) != _get(theirs, key):
                raise ConfigError(
                    f"the test conditions set {key}={_get(wanted, key)!r}, but the agent was trained with "
                    f"{_get(theirs, key)!r} and observes (or moves) by it; leave it out: the run's is used"
                )
    for key in AGENT_KEYS:
        _set(base, key, _get(theirs, key))
    return config_from_dict(base, overrides)


def _without_training(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` without its training-only sections and its ``testbed.randomize``."""
    data = {k: v for k, v in data.items() if k not in TRAINING_ONLY_SECTIONS}
    data["testbed"] = {k: v for k, v in data.get("testbed", {}).items() if k != "randomize"}
    return data


def _raw(config: str | Path) -> dict[str, Any]:
    load_config(config)  # a missing, unreadable or invalid file is said as for any --config
    return read_config_file(config)  # its relative paths, relative to it


def _flatten(data: Mapping[str, Any], prefix: str = "") -> Iterable[str]:
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        yield dotted
        if isinstance(value, Mapping):
            yield from _flatten(value, dotted + ".")


def _get(data: Mapping[str, Any], key: str) -> Any:
    section, name = key.split(".", 1)
    return data.get(section, {}).get(name)


def _set(data: dict[str, Any], key: str, value: Any) -> None:
    section, name = key.split(".", 1)
    if value is None:
        data.get(section, {}).pop(name, None)
    else:
        data.setdefault(section, {})[name] = value
