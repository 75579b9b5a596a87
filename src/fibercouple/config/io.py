"""Loading a configuration from TOML, changing it with ``section.key=value`` overrides, and saving it."""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import tomli_w
from pydantic import BaseModel, ValidationError

from fibercouple.errors import ConfigError

if TYPE_CHECKING:
    pass
from fibercouple.config.lab import SCPI_ONLY
from fibercouple.config.root import Config

# --------------------------------------------------------------------------------------------------------------
# Loading, overrides and saving


def _format_validation_error(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"])
        msg = str(e["msg"]).removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            allowed = _allowed_keys(e["loc"][:-1])
            lines.append(f"{loc}: unknown key (allowed here: {', '.join(allowed)})")
        elif loc and e["type"] == "value_error" and isinstance(e.get("input"), dict):
            lines.append(msg)  # a check of a whole section: its message names the key and the value
        elif loc:
            lines.append(f"{loc}={e.get('input')!r}: {msg}")
        else:
            lines.append(msg)
    return "invalid configuration:\n  " + "\n  ".join(lines)


def _allowed_keys(loc: Sequence[Any]) -> list[str]:
    model: type[BaseModel] = Config
    for part in loc:
        field = model.model_fields.get(str(part))
        if field is None or not (isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)):
            return []
        model = field.annotation
    return sorted(model.model_fields)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"env.p_goal=0.9"`` → (``["env", "p_goal"]``, 0.9). The value is read as TOML, else kept as a string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"override {text!r}: expected section.key=value, for example env.p_goal=0.9")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def apply_overrides(data: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """A copy of the nested dict ``data`` with ``section.key=value`` overrides applied."""
    result: dict[str, Any] = _deep_copy(data)
    for text in overrides:
        path, value = parse_override(text)
        node = result
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"override {text!r}: {part} is a value, not a section")
            node = child
        node[path[-1]] = value
    return result


def _deep_copy(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, Mapping) else v for k, v in data.items()}


def config_from_dict(data: Mapping[str, Any], overrides: Iterable[str] = ()) -> Config:
    """Validate a nested dict (as read from TOML) with overrides; raises :class:`ConfigError`."""
    merged = apply_overrides(data, overrides)
    try:
        return Config.model_validate(merged)
    except ValidationError as err:
        raise ConfigError(_format_validation_error(err)) from None


def load_config(
    path: str | Path | None = None, overrides: Iterable[str] = (), base: Mapping[str, Any] | None = None
) -> Config:
    """Load a TOML config (or the defaults when ``path`` is None) and apply overrides.

    :param base: sections' values under the file's (e.g. a fine-tune's agent, from the run it starts from): the
        file's keys win over them, the overrides over both.
    """
    data = read_config_file(path)
    for section, values in (base or {}).items():
        data[section] = {**values, **data.get(section, {})}
    return config_from_dict(data, overrides)


def read_config_file(path: str | Path | None) -> dict[str, Any]:
    """The TOML file's contents as data (empty for None), refused with a sentence if it is not one."""
    data: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if path.is_dir():
            hint = " (a run folder? its config is config.toml inside)" if (path / "config.toml").is_file() else ""
            raise ConfigError(f"--config {path} is a folder, not a TOML file{hint}")
        if not path.is_file():
            raise ConfigError(f"config file {path} does not exist")
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"config file {path} is not valid TOML: {err}") from None
        except UnicodeDecodeError as err:
            line = path.read_bytes()[: err.start].count(b"\n") + 1
            raise ConfigError(
                f"config file {path} is not UTF-8 text: byte 0x{err.object[err.start]:02x} on line {line} (TOML files "
                "are UTF-8; save it as UTF-8)"
            ) from None
        except OSError as err:
            raise ConfigError(f"config file {path} cannot be read ({err.strerror or err})") from None
        _paths_from(data, path.parent)
    return data


#: The settings that name files: (section, key) → a list of paths.
_FILE_SETTINGS = (("testbed", "dead_zone_files"),)


def _paths_from(data: dict[str, Any], folder: Path) -> None:
    """Make the relative paths a TOML file names relative to its own folder (so that a folder of files moves whole)."""
    for section, key in _FILE_SETTINGS:
        values = data.get(section, {}).get(key) if isinstance(data.get(section), dict) else None
        if isinstance(values, list):
            data[section][key] = [
                str(folder / v) if isinstance(v, str) and not Path(v).is_absolute() else v for v in values
            ]


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """The config as plain TOML-compatible data: unset optional values, and another kind of meter's keys, left out."""
    data = cfg.model_dump(mode="json", exclude_none=True)
    for name in ("fiber_meter", "reference_meter"):
        meter = data.get("lab", {}).get(name)
        if isinstance(meter, dict) and meter.get("kind") == "thorlabs-pm":
            for key in SCPI_ONLY:
                meter.pop(key, None)
    return data


def dump_config(cfg: Config, show_unset: bool = False) -> str:
    """The configuration as TOML text.

    :param show_unset: also list the keys whose value is none (TOML has no null) as comments under their section,
        with what they do, so that every key can be found (``fibercouple config show``).
    """
    text = tomli_w.dumps(config_to_dict(cfg))
    if not show_unset:
        return text
    lines = text.splitlines()
    for name in type(cfg).model_fields:
        section = getattr(cfg, name)
        if not isinstance(section, BaseModel):
            continue
        unset = [
            f"# {key} = none" + (f": {info.description.rstrip('.')}" if info.description else "")
            for key, info in type(section).model_fields.items()
            if getattr(section, key) is None
        ]
        header = f"[{name}]"
        if unset and header in lines:
            at = lines.index(header) + 1
            lines[at:at] = unset
    return "\n".join(lines) + "\n"


def save_config(cfg: Config, path: str | Path) -> Path:
    """Write the resolved config as TOML; reading it back gives an equal config."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(dump_config(cfg))
    tmp.replace(path)
    return path
