"""A config out again: as plain data (``to_dict``), as the run's ``config.yaml``
(``dump_config``), as the commented YAML of ``rvop-dist config show`` (``describe``), and as its
leaf settings by dotted path (``leaf_settings``, what docs/settings.md lists)."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any, Literal

import yaml

from rvop_dist.config.fields import range_text
from rvop_dist.config.tree import Config


def to_dict(cfg: Any) -> Any:
    """Plain data (tuples as lists) for YAML/JSON."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, dict):
        return {k: to_dict(v) for k, v in cfg.items()}
    return cfg


def dump_config(cfg: Config, path: str | Path) -> None:
    """Write the resolved config atomically."""
    from rvop_dist.io import atomic_write_text

    atomic_write_text(Path(path), yaml.safe_dump(to_dict(cfg), sort_keys=False))


def describe(cfg: Any, indent: int = 0) -> str:
    """The resolved tree as YAML, each key followed by a comment with its help and range.

    The output loads back as a config file (``rvop-dist config show > my.yaml``).
    """
    lines = []
    if indent == 0 and cfg.__doc__:
        lines.append(f"# {_first_line(cfg.__doc__)}")
    pad = "  " * indent
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            lines.append(f"{pad}{f.name}:  # {_first_line(type(value).__doc__ or '')}")
            lines.append(describe(value, indent + 1))
            continue
        note = f.metadata.get("help", "")
        bounds = range_text(f)
        if bounds:
            note += f" [{bounds}{' each' if isinstance(value, (tuple, dict)) else ''}]"
        choices = _choices(type(cfg), f.name)
        if choices:
            note += f" [one of: {', '.join(map(str, choices))}]"
        lines.append(f"{pad}{f.name}: {value_text(value)}" + (f"  # {note}" if note else ""))
    return "\n".join(lines)


def value_text(value: Any) -> str:
    """A value as one line of YAML, as ``config show`` prints it (``null``, ``[]``, ``''``)."""
    text = yaml.safe_dump(to_dict(value), default_flow_style=True, width=10**9, sort_keys=False).strip()
    return text.removesuffix("...").strip()


def leaf_settings(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """Every leaf setting of a config tree by its dotted path (``env.robot.radius``), with its
    value, in ``config show``'s order; docs/settings.md says why each is a setting."""
    leaves: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            leaves.update(leaf_settings(value, f"{prefix}{f.name}."))
        else:
            leaves[prefix + f.name] = value
    return leaves


def _first_line(doc: str) -> str:
    return " ".join(doc.strip().split("\n\n")[0].split())


def _choices(cls: type, name: str) -> tuple:
    hint = typing.get_type_hints(cls)[name]
    return typing.get_args(hint) if typing.get_origin(hint) is Literal else ()
