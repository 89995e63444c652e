"""Frozen settings dataclasses built from config mappings (Hydra groups, YAML blocks) with named errors.

``settings_from_mapping(cls, {"distance_m": 2.0}, "closed_loop")`` keeps the defaults of missing
fields, turns lists into tuples for tuple fields and nested mappings into nested settings
dataclasses, and raises :class:`SettingsError` naming ``closed_loop.<field>`` for an unknown
field or a value the dataclass refuses (the dataclass's own messages start with the field's
name, e.g. ``ValueError("distance_m must be positive")``).
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, Mapping, TypeVar

T = TypeVar("T")


class SettingsError(ValueError):
    """A settings field is unknown or has a bad value; the message names ``group.field``."""


def settings_from_mapping(cls: type[T], obj: Mapping[str, Any] | T | None, where: str) -> T:
    """An instance of the frozen dataclass ``cls`` from ``obj`` (None: the defaults)."""
    if obj is None:
        return cls()
    if isinstance(obj, cls):
        return obj
    if not isinstance(obj, Mapping):
        raise SettingsError(f"{where}: expected a mapping of fields, got {type(obj).__name__} {obj!r}")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(map(str, obj)) - known)
    if unknown:
        raise SettingsError(f"{where}: unknown field(s) {unknown}; known: {sorted(known)}")
    values = {}
    for key, value in obj.items():
        hint = hints[key]
        nested = next((t for t in (hint, *typing.get_args(hint)) if dataclasses.is_dataclass(t)), None)
        if nested is not None and isinstance(value, Mapping):
            try:
                value = nested(**dict(value))
            except (TypeError, ValueError) as exc:
                raise SettingsError(f"{where}.{key}: {exc}") from None
        elif isinstance(value, list) and "tuple" in str(hint).lower():
            value = tuple(value)
        values[key] = value
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:  # the dataclass's messages start with the field's name
        raise SettingsError(f"{where}.{exc}") from None
