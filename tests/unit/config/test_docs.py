"""docs/config.md documents every key of the configuration."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel

from fibercouple.config import Config

DOC = Path(__file__).resolve().parents[3] / "docs" / "config.md"


def test_every_key_is_documented() -> None:
    text = DOC.read_text()
    missing = []
    for section, field in Config.model_fields.items():
        model = field.annotation
        if isinstance(model, type) and issubclass(model, BaseModel):
            assert f"`[{section}]`" in text, section
            missing += [f"{section}.{key}" for key in model.model_fields if f"`{key}`" not in text]
        elif f"`{section}`" not in text:
            missing.append(section)
    assert not missing, f"keys missing from docs/config.md: {missing}"
