"""Loading a config: the defaults, then each YAML file, then each ``KEY=VALUE`` override, merged
and then built strictly (``from_dict``) and checked against the scenes and the device."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from rvop_dist.config.checks import (
    check_learner_group,
    check_local_device,
    check_replay_holds_a_batch,
    check_scenes,
)
from rvop_dist.config.convert import from_dict
from rvop_dist.config.errors import ConfigError
from rvop_dist.config.tree import Config
from rvop_dist.strict_yaml import StrictLoader

MAX_CONFIG_BYTES = 2**20


def load_yaml(text: str, source: str) -> Any:
    """Parse YAML ``text`` strictly; errors raise ``ConfigError`` starting with ``source``."""
    try:
        return yaml.load(text, Loader=StrictLoader)  # a SafeLoader subclass: no arbitrary objects
    except yaml.YAMLError as err:
        raise ConfigError(f"{source}: not valid YAML: {' '.join(str(err).split())}") from None


def load_config(paths: Sequence[str | Path] = (), overrides: Sequence[str] = ()) -> Config:
    """Defaults, then each YAML file in order, then ``a.b=c`` overrides (values parsed as YAML).

    Everything is checked here: keys, types, ranges, the scenes named and (in local mode) the
    learner device, so nothing is written for a config that cannot run.
    """
    merged: dict[str, Any] = {}
    for path in paths:
        path = Path(path)
        if path.is_dir():
            raise ConfigError(f"config file {path}: a folder; expected a YAML file")
        if not path.is_file():
            raise ConfigError(f"config file not found: {path}")
        size = path.stat().st_size
        if size > MAX_CONFIG_BYTES:  # parsing megabytes of YAML takes minutes before any check
            raise ConfigError(
                f"config file {path}: {size / 2**20:.1f} MiB; a config is a few KB (at most "
                f"{MAX_CONFIG_BYTES // 2**20} MiB)"
            )
        data = load_yaml(path.read_text(), str(path)) or {}
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
        _deep_merge(merged, data)
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {item!r}: expected KEY=VALUE, e.g. sac.lr=1e-4")
        node = merged
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r}: {part} is not a section")
        node[parts[-1]] = load_yaml(raw, f"override {item!r}")
    cfg = from_dict(Config, merged)
    check_replay_holds_a_batch(cfg)
    check_learner_group(cfg)
    check_scenes(cfg)
    check_local_device(cfg)
    return cfg


def _deep_merge(base: dict, update: Mapping) -> None:
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _deep_merge(base[key], value)
        else:
            base[key] = value
