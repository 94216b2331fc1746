"""Config's sections are typed properties, one per entry of SECTIONS, each of its section's model."""

from __future__ import annotations

import importlib
import typing

import pytest

from slam_movable.config import SECTIONS, Config, default_config


@pytest.mark.parametrize("name", sorted(SECTIONS))
def test_each_section_is_a_typed_property(name: str) -> None:
    prop = getattr(Config, name)
    assert isinstance(prop, property), f"Config.{name} is not a typed property"
    module, model = SECTIONS[name].split(":")
    hints = typing.get_type_hints(prop.fget, vars(importlib.import_module(module)) | vars(
        importlib.import_module("slam_movable.config")))
    assert hints["return"] is getattr(importlib.import_module(module), model)
    assert isinstance(getattr(default_config(), name), hints["return"])


def test_unknown_section_names_the_known_ones() -> None:
    cfg = default_config()
    with pytest.raises(AttributeError, match="config has no section 'grpah'"):
        cfg.grpah  # type: ignore[attr-defined]  # noqa: B018
    assert cfg.section("graph") is cfg.graph
