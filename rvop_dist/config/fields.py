"""How a config field is declared and checked: ``setting()``, the ``Section`` base class that
checks every field's range at construction, and the ``FieldError`` that names the field by its
dotted path in the tree (``env.robot.radius``).
"""

from __future__ import annotations

import dataclasses
import math
import operator
import typing
from dataclasses import field
from typing import Any, TypeVar

from rvop_dist.config.errors import ConfigError


class FieldError(ConfigError):
    """A field of one section is out of range. The message starts with the field's dotted path in
    the tree; ``from_dict`` rebuilds it from ``key`` and ``problem`` with the path it was loading."""

    def __init__(self, section: Any, key: str, problem: str) -> None:
        self.key, self.problem = key, problem
        super().__init__(f"{_section_path(type(section))}{key}: {problem}")


def setting(
    default: Any = dataclasses.MISSING,
    help: str = "",
    *,
    factory: Any = None,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
) -> Any:
    """A config field with its help text and valid range (bounds apply to each item of a tuple or
    dict). Every float must be finite; ``None`` is allowed where the type says ``| None``."""
    metadata = {"help": help, "ge": ge, "gt": gt, "le": le, "lt": lt}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


class Section:
    """Base of every config section: checks each field's range at construction."""

    __slots__ = ()

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            _check_field(self, f)
        self._check()

    def _check(self) -> None:
        """Checks across fields of one section (override where needed)."""


_BOUNDS = (
    ("ge", ">=", operator.ge),
    ("gt", ">", operator.gt),
    ("le", "<=", operator.le),
    ("lt", "<", operator.lt),
)


def _check_field(section: Any, f: dataclasses.Field) -> None:
    """Finite, and within the field's bounds (each item of a tuple or dict value)."""
    value = getattr(section, f.name)
    several = isinstance(value, (tuple, dict))
    items = list(value.values()) if isinstance(value, dict) else list(value) if several else [value]
    for item in items:
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            continue
        got = f"got {item!r} in {value!r}" if several else f"got {item!r}"
        if not math.isfinite(item):
            raise FieldError(section, f.name, f"must be a finite number, {got}")
        for key, word, holds in _BOUNDS:
            limit = f.metadata.get(key)
            if limit is not None and not holds(item, limit):
                raise FieldError(
                    section, f.name, f"must{' each' if several else ''} be {word} {_number(limit)}, {got}"
                )


def range_text(f: dataclasses.Field) -> str:
    """The field's bounds as ``config show`` prints them: ``>= 0, < 1``."""
    return ", ".join(
        f"{word} {_number(f.metadata[key])}" for key, word, _ in _BOUNDS if f.metadata.get(key) is not None
    )


def _number(limit: float) -> str:
    """A bound as written: integers in full (2^32 is 4294967296, not 4.29497e+09)."""
    return str(limit) if isinstance(limit, int) else f"{limit:g}"


_ROOTS: list[type] = []  # Config, once tree.py has defined it (see tree_root)
_Root = TypeVar("_Root", bound=type)


def tree_root(cls: _Root) -> _Root:
    """Class decorator: ``cls`` is the root whose walk gives every section its dotted path. The
    root is registered, not imported: it is built from the sections, and they need this module
    first (importing it here would be an import cycle)."""
    _ROOTS.append(cls)
    return cls


_PATHS: dict[type, str] = {}


def _section_path(cls: type) -> str:
    """``"env.robot."`` for RobotConfig: the dotted prefix of a section's keys in the tree."""
    if not _PATHS:

        def walk(tp: type, prefix: str) -> None:
            _PATHS.setdefault(tp, prefix)
            for name, hint in typing.get_type_hints(tp).items():
                args = typing.get_args(hint) if typing.get_origin(hint) is tuple else (hint,)
                if args and isinstance(args[0], type) and dataclasses.is_dataclass(args[0]):
                    walk(args[0], f"{prefix}{name}{'[]' if args[0] is not hint else ''}.")

        for root in _ROOTS:
            walk(root, "")
    return _PATHS.get(cls, f"{cls.__name__}.")
