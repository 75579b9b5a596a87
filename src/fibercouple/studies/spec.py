"""A study, declared as data: a grid of config overrides (and named variants) × seeds, at three scales.

A study file is TOML::

    name = "algorithms"
    title = "Seven algorithms at three goals"
    base = ["env.p_goal=0.85"]               # overrides of every run
    grid = { "agent.algo" = ["sac", "tqc"] }  # every combination of these values
    seeds = 5
    steps = 100_000

    [[variants]]                              # optional: named sets of overrides, crossed with the grid
    name = "A"
    set = ["reset.neutral_every_episodes=10"]

    [scale.reduced]                           # optional: what --scale reduced and smoke change
    steps = 10_000
    seeds = 3
    grid = { "agent.algo" = ["sac"] }         # a subset of the grid's values

A study is validated like a config: an unknown key, an empty grid, a grid value outside the full grid of a scale,
or an override that does not make a valid configuration is refused with its name. The runs it expands to
(:func:`plan_runs`) are ordinary training runs, each with its own folder, seed and resolved configuration.
"""

from __future__ import annotations

import functools
import itertools
import re
import tomllib
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fibercouple.agents.learner import learner_kwargs
from fibercouple.agents.registry import check_settings, get_algorithm, model_kwargs
from fibercouple.config import Config, config_from_dict, parse_override
from fibercouple.errors import ConfigError
from fibercouple.studies.estimate import seconds_per_step

SCALES: tuple[str, ...] = ("full", "reduced", "smoke")
GridValue = bool | int | float | str | list[Any]

#: What a scale changes when a study file does not say: reduced trains a tenth of the steps with at most 3 seeds;
#: smoke trains a few hundred steps of one seed for the first two values of each grid key (seconds per run, for CI):
#: enough episodes for a learning curve of several points, so that a smoke report shows its figures working.
_DEFAULT_REDUCED_FRACTION = 10
_DEFAULT_REDUCED_SEEDS = 3
_SMOKE_STEPS = 256
_SMOKE_VALUES = 2
#: Settings of a smoke run that keep it to seconds (evaluations of a handful of episodes, frequent checkpoints);
#: an off-policy algorithm also starts learning early, so that its updates run too.
_SMOKE_SET = ("train.eval_episodes=3", "train.checkpoint_every_steps=128", "train.tensorboard=false")
_SMOKE_OFF_POLICY_SET = ("agent.hyperparameters.learning_starts=16",)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Pretrain(_Strict):
    """Train first on another configuration, then start each run from that model (``--init-from``)."""

    steps: int = Field(gt=0, description="Steps of the pretraining run.")
    set: list[str] = Field(default_factory=list, description="Overrides of the pretraining run (on top of the run's).")
    replay: bool = Field(False, description="Also take the pretraining run's replay buffer.")


class Variant(_Strict):
    """A named set of overrides (for values that do not form a grid, such as the reset methods A, B and C)."""

    name: str = Field(min_length=1)
    set: list[str] = Field(default_factory=list)
    pretrain: Pretrain | None = None


class ScaleSpec(_Strict):
    """What a scale changes: fewer steps or seeds, a subset of the grid or of the variants, extra overrides."""

    steps: int | None = Field(None, gt=0)
    seeds: int | None = Field(None, gt=0)
    grid: dict[str, list[GridValue]] | None = None
    variants: list[str] | None = None
    set: list[str] = Field(default_factory=list)
    pretrain_steps: int | None = Field(None, gt=0)
    until_goal_tries: int | None = Field(None, ge=0)


class StudySpec(_Strict):
    """One study: see the module docstring."""

    name: str = Field(min_length=1)
    title: str = ""
    description: str = ""
    paper: str = Field("", description="Where the paper shows it (figure, appendix) and which script of the authors'.")
    deviations: list[str] = Field(
        default_factory=list, description="Where a value differs from the authors' code, and why (SPEC's ⚠ marks)."
    )
    base: list[str] = Field(default_factory=list)
    grid: dict[str, list[GridValue]] = Field(default_factory=dict)
    variants: list[Variant] = Field(default_factory=list)
    seeds: int = Field(5, gt=0)
    seed_start: int = Field(0, ge=0)
    steps: int = Field(100_000, gt=0)
    until_goal_tries: int = Field(100, ge=0, description="Tries of the until-goal test of each final model (0: none).")
    marks_steps: list[int] = Field(
        default_factory=lambda: [10_000, 20_000, 40_000, 100_000],
        description="Steps at which the report tabulates the metrics (those up to the run length).",
    )
    scale: dict[Literal["reduced", "smoke"], ScaleSpec] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _has_runs(self) -> StudySpec:
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", self.name):
            raise ValueError(f"name={self.name!r}: expected letters, digits, '_', '-' or '.' (it names a folder)")
        if not self.grid and not self.variants:
            raise ValueError("a study needs a grid or variants: both are empty")
        for key, values in self.grid.items():
            if not values:
                raise ValueError(f"grid key {key!r} has no values")
        names = [v.name for v in self.variants]
        if len(set(names)) != len(names):
            raise ValueError(f"variant names repeat: {names}")
        for scale_name, scale in self.scale.items():
            for key, values in (scale.grid or {}).items():
                if key not in self.grid:
                    raise ValueError(f"scale.{scale_name}.grid key {key!r} is not a key of the grid {list(self.grid)}")
                if not values:
                    raise ValueError(f"scale.{scale_name}.grid key {key!r} has no values")
                outside = [v for v in values if v not in self.grid[key]]
                if outside:
                    raise ValueError(
                        f"scale.{scale_name}.grid {key!r}: {outside} are not in the grid's {self.grid[key]}"
                    )
            unknown = [v for v in scale.variants or [] if v not in names]
            if unknown:
                raise ValueError(f"scale.{scale_name}.variants {unknown} are not variants of the study {names}")
        return self


@dataclass(frozen=True)
class RunPlan:
    """One run of a study: its folder name, its group (the study value it measures), its seed and overrides."""

    name: str
    group: str
    values: dict[str, Any]
    seed: int
    steps: int
    overrides: list[str]
    until_goal_tries: int
    pretrain: dict[str, Any] | None = None
    cost: float = 1.0  # estimated seconds on one core (studies.estimate): the longest start first

    def as_dict(self) -> dict[str, Any]:
        """The plan as plain data, for another process or a Ray task."""
        return asdict(self)


@dataclass(frozen=True)
class ScaledStudy:
    """A study at one scale: the numbers it runs with and its runs."""

    spec: StudySpec
    scale: str
    steps: int
    seeds: int
    extra: list[str]
    runs: list[RunPlan] = field(default_factory=list)


# -- loading ------------------------------------------------------------------------------------------------------
def catalog_names() -> list[str]:
    """The studies shipped with the package."""
    folder = resources.files("fibercouple.studies") / "catalog"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def study_text(name_or_path: str | Path) -> tuple[str, str]:
    """The TOML text of a shipped study (by name) or of a file, and where it came from."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.is_file():
        if not path.is_file():
            raise ConfigError(f"study file {path} does not exist")
        return path.read_text(), str(path)
    resource = resources.files("fibercouple.studies") / "catalog" / f"{name_or_path}.toml"
    if not resource.is_file():
        raise ConfigError(
            f"no study named {name_or_path!r}: shipped studies are {', '.join(catalog_names())} (or give a .toml file)"
        )
    return resource.read_text(), f"{name_or_path} (shipped)"


@functools.lru_cache(maxsize=32)
def parse_study(text: str, source: str = "<text>") -> StudySpec:
    """Validate a study's TOML text, and every configuration it would run; raises :class:`ConfigError`.

    Cached (a study is immutable): reading a study and then opening its folder checks it once.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"study {source} is not valid TOML: {err}") from None
    try:
        spec = StudySpec.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"study {source} is invalid:\n  " + "\n  ".join(_errors(err))) from None
    for scale in SCALES:
        try:  # every override of every run builds a valid configuration
            for run in plan_runs(spec, scale).runs:
                if run.pretrain is not None:
                    _run_config(run.name + " (its pretraining)", run.overrides + run.pretrain["set"])
        except ConfigError as err:
            raise ConfigError(f"study {source}, {err}") from None
    return spec


def load_study(name_or_path: str | Path) -> StudySpec:
    """A shipped study by name, or a study file."""
    text, source = study_text(name_or_path)
    return parse_study(text, source)


def _errors(err: ValidationError) -> list[str]:
    lines = []
    for e in err.errors():
        where = ".".join(str(p) for p in e["loc"]) or "study"
        if e["type"] == "extra_forbidden":
            lines.append(f"{where}: unknown key (allowed: {', '.join(sorted(StudySpec.model_fields))})")
        else:
            lines.append(f"{where}: {e['msg']} (got {e.get('input')!r})")
    return lines


def _run_config(name: str, overrides: list[str]) -> Config:
    try:
        return config_from_dict({}, overrides)
    except ConfigError as err:
        raise ConfigError(f"run {name}: {err}") from None


def _check_trainable(name: str, cfg: Config) -> None:
    """Refuse what training would refuse before it starts.

    Hyperparameters the algorithm does not take, a learner that does not fit it: checked here, so that a study stops
    before its first run rather than failing run by run.
    """
    key = (cfg.agent.model_dump_json(), cfg.train.model_dump_json(), cfg.n_axes)
    if key in _TRAINABLE:
        return
    try:
        check_settings(cfg)
        learner_kwargs(cfg, model_kwargs(cfg))
    except ConfigError as err:
        raise ConfigError(f"run {name}: {err}") from None
    _TRAINABLE.add(key)


_TRAINABLE: set[tuple[str, str, int]] = set()


# -- expanding ----------------------------------------------------------------------------------------------------


@dataclass
class _AtScale:
    """What a study runs at one scale."""

    steps: int
    seeds: int
    grid: dict[str, list[GridValue]]
    variants: list[Variant]
    overrides: list[str]
    until_goal_tries: int
    pretrain_steps: int | None  # None: each variant's own (cut like the steps below the full scale)


def _at_scale(spec: StudySpec, scale: str) -> _AtScale:
    at = _AtScale(spec.steps, spec.seeds, dict(spec.grid), list(spec.variants), [], spec.until_goal_tries, None)
    if scale == "reduced":
        at.steps = max(1, spec.steps // _DEFAULT_REDUCED_FRACTION)
        at.seeds = min(spec.seeds, _DEFAULT_REDUCED_SEEDS)
        at.until_goal_tries = min(at.until_goal_tries, 20)
    elif scale == "smoke":
        at.steps, at.seeds, at.until_goal_tries = _SMOKE_STEPS, 1, min(at.until_goal_tries, 2)
        at.grid = {k: v[:_SMOKE_VALUES] for k, v in at.grid.items()}
        at.variants = at.variants[:_SMOKE_VALUES]
        at.overrides = list(_SMOKE_SET)
        at.pretrain_steps = _SMOKE_STEPS
    chosen = spec.scale.get(scale) if scale in ("reduced", "smoke") else None  # type: ignore[call-overload]
    if chosen is not None:
        at.steps = chosen.steps or at.steps
        at.seeds = chosen.seeds or at.seeds
        at.grid.update(chosen.grid or {})
        if chosen.variants is not None:
            at.variants = [v for v in spec.variants if v.name in chosen.variants]
        at.overrides += chosen.set
        if chosen.until_goal_tries is not None:
            at.until_goal_tries = chosen.until_goal_tries
        at.pretrain_steps = chosen.pretrain_steps or at.pretrain_steps
    return at


def plan_runs(spec: StudySpec, scale: str = "full", extra: list[str] | None = None) -> ScaledStudy:
    """The runs of ``spec`` at ``scale``: the grid's combinations × the variants × the seeds.

    :param extra: overrides of every run, after the study's own (``study run --set``).
    """
    if scale not in SCALES:
        raise ConfigError(f"--scale {scale!r}: expected one of {', '.join(SCALES)}")
    extra = list(extra or [])
    at = _at_scale(spec, scale)
    for text in extra:
        _check_extra(spec, at, text)
    keys = list(at.grid)
    variants: list[Variant | None] = list(at.variants) or [None]
    runs = []
    for variant in variants:
        for combo in itertools.product(*(at.grid[k] for k in keys)):
            values = dict(zip(keys, combo, strict=True))
            labels = [f"{k.rsplit('.', 1)[-1]}={_label(v)}" for k, v in values.items()]
            group = " ".join(([variant.name] if variant else []) + labels)
            head = (
                list(spec.base)
                + (list(variant.set) if variant else [])
                + [f"{k}={_toml_value(v)}" for k, v in values.items()]
            )
            scale_set = list(at.overrides)
            if scale == "smoke" and get_algorithm(_run_config(group, head + extra).agent.algo).off_policy:
                scale_set += _SMOKE_OFF_POLICY_SET
            common = head + scale_set + extra
            pretrain = _pretrain(variant, scale, at.pretrain_steps)
            for seed in range(spec.seed_start, spec.seed_start + at.seeds):
                name = f"{_slug(group)}_seed{seed}"
                overrides = common + [f"seed={seed}", f"train.total_steps={at.steps}"]
                cfg = _run_config(name, overrides)
                _check_trainable(name, cfg)
                if cfg.train.eval_every_steps > at.steps:  # evaluate at the end of a run shorter than the period
                    overrides.append(f"train.eval_every_steps={at.steps}")
                steps_in_all = at.steps + (pretrain["steps"] if pretrain else 0)
                runs.append(
                    RunPlan(
                        name=name,
                        group=group,
                        values={**({"variant": variant.name} if variant else {}), **values},
                        seed=seed,
                        steps=at.steps,
                        overrides=overrides,
                        until_goal_tries=at.until_goal_tries,
                        pretrain=pretrain,
                        cost=seconds_per_step(cfg.agent.algo) * steps_in_all,
                    )
                )
    return ScaledStudy(spec=spec, scale=scale, steps=at.steps, seeds=at.seeds, extra=extra, runs=runs)


def _check_extra(spec: StudySpec, at: _AtScale, text: str) -> None:
    """Refuse a ``study run --set`` that the study would quietly override or that would mislabel its groups."""
    key = ".".join(parse_override(text)[0])
    if key in at.grid:
        values = ", ".join(_label(v) for v in at.grid[key])
        raise ConfigError(
            f"--set {text}: the study varies {key} over its grid ({values}) and names its groups by it; one value "
            f"would run every group at it under those names. Write a study file of your own with that grid "
            f"(`fibercouple study show {spec.name}` shows this one)"
        )
    for variant in at.variants:
        if any(".".join(parse_override(v)[0]) == key for v in variant.set):
            raise ConfigError(
                f"--set {text}: the study's variant {variant.name} sets {key}, which is what the variants compare; "
                "write a study file of your own to change it"
            )
    if key in ("train.total_steps", "seed"):
        what = f"its scale's {at.steps} steps" if key == "train.total_steps" else f"its {at.seeds} seeds"
        raise ConfigError(
            f"--set {text}: a study sets {key} itself ({what}); choose another --scale, or write a study file "
            "with the steps and seeds you want"
        )


def _pretrain(variant: Variant | None, scale: str, steps: int | None) -> dict[str, Any] | None:
    if variant is None or variant.pretrain is None:
        return None
    p = variant.pretrain
    if steps is None:
        steps = p.steps if scale == "full" else max(1, p.steps // _DEFAULT_REDUCED_FRACTION)
    return {"steps": steps, "set": list(p.set), "replay": p.replay}


def config_overrides(path: Path) -> list[str]:
    """The configuration file ``path`` as overrides of the defaults (``section.key=value``, only what differs).

    ``study run --config`` puts them before its ``--set``: a study's runs are built from overrides (kept in the study
    folder, so a resumed study builds the same runs), and a cavity or a table of one's own is that many of them.
    """
    from fibercouple.config import Config, config_to_dict, load_config

    out: list[str] = []

    def walk(prefix: str, mine: Any, default: Any) -> None:
        if isinstance(mine, dict):
            for key, value in mine.items():
                walk(
                    f"{prefix}.{key}" if prefix else key, value, default.get(key) if isinstance(default, dict) else None
                )
        elif mine != default:
            out.append(f"{prefix}={_toml_value(mine)}")

    walk("", config_to_dict(load_config(path)), config_to_dict(Config()))
    return out


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f"'{value}'"
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):  # an inline table (a lab's actuator)
        return "{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _label(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ",".join(_label(v) for v in value) + "]"
    return str(value).lower() if isinstance(value, bool) else str(value)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", text).replace("=", "-").strip("_") or "run"
