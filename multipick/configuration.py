"""Dataclass configurations: overrides by field name and value checks with one-line errors."""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any


def field_names(config: Any) -> dict[str, Any]:
    """Every overridable field name of a (possibly nested) config → the config object that holds it."""
    names: dict[str, Any] = {}
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            names.update(field_names(value))
        else:
            names[field.name] = config
    return names


def with_overrides(config: Any, **overrides: Any) -> Any:
    """A copy of ``config`` with fields replaced by name, searched through nested configs.

    Raises:
        ValueError: for an unknown field name (the message lists the known ones) or, through the
            config's ``validate()``, for a bad value.
    """
    config = _deep_copy(config)
    holders = field_names(config)
    for name, value in overrides.items():
        if name not in holders:
            raise ValueError(f"unknown task field {name!r}; known fields: {', '.join(sorted(holders))}")
        holder = holders[name]
        hints = typing.get_type_hints(type(holder))
        setattr(holder, name, _coerce(name, value, hints.get(name)))
    validate(config)
    return config


def coerce_field(config_class: type, name: str, value: Any) -> Any:
    """``value`` checked against the type of field ``name`` of the dataclass ``config_class`` (ints
    are accepted for floats, lists for tuples); raises a one-line ``ValueError`` naming the field."""
    return _coerce(name, value, typing.get_type_hints(config_class).get(name))


def validate(config: Any) -> None:
    """Runs ``validate()`` on a config and on every nested config."""
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            validate(value)
    check = getattr(config, "validate", None)
    if check is not None:
        check()


def check_range(name: str, value: float, low: float | None = None, high: float | None = None, *, open_low=False) -> None:
    """Raises a one-line ``ValueError`` unless ``low <= value <= high`` (``low < value`` if ``open_low``)."""
    bad = (low is not None and (value <= low if open_low else value < low)) or (high is not None and value > high)
    if bad:
        lo = "" if low is None else (f"> {low}" if open_low else f">= {low}")
        hi = "" if high is None else f"<= {high}"
        allowed = " and ".join(part for part in (lo, hi) if part)
        raise ValueError(f"{name}={value!r} is out of range; allowed: {allowed}")


def check_choice(name: str, value: Any, choices: tuple) -> None:
    """Raises a one-line ``ValueError`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name}={value!r} is not allowed; allowed values: {', '.join(map(repr, choices))}")


def _coerce(name: str, value: Any, hint: Any) -> Any:
    """Checks an override's type against the field's annotation (ints are accepted for floats)."""
    if hint is None:
        return value
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint):
        if value is None:
            return None
        rest = [arg for arg in typing.get_args(hint) if arg is not type(None)]
        return _coerce(name, value, rest[0]) if len(rest) == 1 else value
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{name}={value!r} must be True or False")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name}={value!r} must be an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{name}={value!r} must be a number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{name}={value!r} must be a string")
        return value
    if origin is tuple:
        if not isinstance(value, (tuple, list)):
            raise ValueError(f"{name}={value!r} must be a tuple")
        args = typing.get_args(hint)
        if args and args[-1] is not Ellipsis and len(args) != len(value):
            raise ValueError(f"{name}={value!r} must have {len(args)} values")
        return tuple(float(v) if (args and args[0] is float) else v for v in value)
    return value


def _deep_copy(config: Any) -> Any:
    """A copy of a dataclass config whose nested configs are copies too."""
    changes = {}
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            changes[field.name] = _deep_copy(value)
    return dataclasses.replace(config, **changes)
