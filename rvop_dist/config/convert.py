"""Plain data (parsed YAML) to a typed section: ``from_dict`` checks every key against the
dataclass fields (an unknown one fails with the closest valid name), converts each value to its
field's type, and lets the section check its ranges."""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal

from rvop_dist.config.errors import ConfigError
from rvop_dist.config.fields import FieldError
from rvop_dist.suggest import did_you_mean


def from_dict(cls: type, data: Any, where: str = "") -> Any:
    """Build dataclass ``cls`` from plain data, rejecting unknown keys, wrong types and bad ranges."""
    return _convert(cls, data, where)


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    label = where or "config"
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if value is None:
            value = {}
        if not isinstance(value, Mapping):
            raise ConfigError(f"{label}: expected a mapping, got {value!r}")
        hints = typing.get_type_hints(tp)
        names = [f.name for f in dataclasses.fields(tp)]
        for key in value:
            if key not in names:
                hint = did_you_mean(str(key), names) or f"; valid keys: {', '.join(names)}"
                raise ConfigError(f"unknown key {_join(where, key)!r}{hint}")
        kwargs = {k: _convert(hints[k], v, _join(where, k)) for k, v in value.items()}
        try:
            return tp(**kwargs)
        except FieldError as err:  # name the key by its dotted path in this tree
            raise ConfigError(f"{_join(where, err.key)}: {err.problem}") from None
        except TypeError as err:  # a required field is missing
            raise ConfigError(f"{label}: {err}") from err
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if errors else f"{label}: unexpected {value!r}")
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            hint = did_you_mean(str(value), choices)
            raise ConfigError(f"{label}: {value!r} is not one of {list(choices)}{hint}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{label}: expected a list, got {value!r}")
        (item_tp, _) = typing.get_args(tp)
        return tuple(_convert(item_tp, v, f"{label}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{label}: expected a mapping, got {value!r}")
        key_tp, val_tp = typing.get_args(tp)
        return {
            _convert(key_tp, k, label): _convert(val_tp, v, _join(where, str(k))) for k, v in value.items()
        }
    if tp is float:
        if isinstance(value, str):  # e.g. "1e-4" written in quotes
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{label}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{label}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{label}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{label}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{label}: unsupported config type {tp!r}")


def _join(where: str, key: Any) -> str:
    return f"{where}.{key}" if where else str(key)
