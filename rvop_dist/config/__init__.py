"""One typed configuration tree.

Defaults live only in frozen dataclasses. Every field carries its help text and, where one
applies, its valid range (``setting(default, help, ge=..., gt=...)``); ``rvop-dist config show``
prints the resolved tree with both. YAML files (``configs/*.yaml``) and ``--set a.b=c`` overrides
are merged on top and then loaded strictly: an unknown key raises ``ConfigError`` naming the key
and suggesting the closest valid one, a value out of range or not finite raises ``ConfigError``
naming the dotted key (``sac.batch_size: must be >= 1, got 0``). Scene names and the learner
device are checked at load time too, so a bad setting fails before a run folder, a checkpoint or
a result is written. Components receive their own section, never the root.

The original's values that defaults and help texts cite are in ``docs/reference.md``; each
section links its heading there (``docs/reference.md#the-robot``).

One job per module; every name is imported from here, not from the modules:

- ``errors``: ``UserError`` and ``ConfigError``;
- ``fields``: ``setting()``, the ``Section`` base and its range check, dotted field paths;
- ``env_sections``, ``learning_sections``, ``run_sections``, ``safety_section``: the sections;
- ``tree``: the root ``Config``;
- ``convert``: plain data to typed sections (``from_dict``), unknown keys rejected;
- ``checks``: scenes and the learner device, checked against the world outside the config;
- ``load``: YAML files, overrides and their merge (``load_config``);
- ``show``: ``to_dict``, ``dump_config``, ``describe`` (``config show``) and ``leaf_settings``.
"""

from __future__ import annotations

from rvop_dist.config.checks import idle_eval_scenes
from rvop_dist.config.convert import from_dict
from rvop_dist.config.env_sections import (
    ControlConfig,
    EnvConfig,
    ObsConfig,
    PhysicsConfig,
    RewardConfig,
    RobotConfig,
    control_steps,
)
from rvop_dist.config.errors import ConfigError, UserError

# tests/test_config.py names a field by its dotted path; a private name, re-exported for it only.
from rvop_dist.config.fields import _section_path as _section_path
from rvop_dist.config.fields import setting
from rvop_dist.config.learning_sections import CurriculumPhase, ReplayConfig, SACConfig, TrainConfig
from rvop_dist.config.load import load_config, load_yaml
from rvop_dist.config.run_sections import ResourcesConfig, RolloutConfig, RunConfig
from rvop_dist.config.safety_section import SafetyFilterConfig
from rvop_dist.config.show import describe, dump_config, leaf_settings, to_dict, value_text
from rvop_dist.config.tree import Config

__all__ = [
    "Config",
    "ConfigError",
    "ControlConfig",
    "CurriculumPhase",
    "EnvConfig",
    "ObsConfig",
    "PhysicsConfig",
    "ReplayConfig",
    "ResourcesConfig",
    "RewardConfig",
    "RobotConfig",
    "RolloutConfig",
    "RunConfig",
    "SACConfig",
    "SafetyFilterConfig",
    "TrainConfig",
    "UserError",
    "control_steps",
    "describe",
    "dump_config",
    "from_dict",
    "idle_eval_scenes",
    "leaf_settings",
    "load_config",
    "load_yaml",
    "setting",
    "to_dict",
    "value_text",
]
