"""Scene names, groups and the parser for scene selections such as ``"training,6-1"``.

Groups (thesis Tables 5-1…5-3): ``training`` = 2-0…2-4, ``control`` = 5-0…5-4, ``difference`` = 6-0…6-4,
``all`` = those 15 evaluation scenes, ``curriculum`` = the 22 training-curriculum scenes
0-0…3-6 (docs/scenes.md).
"""

from __future__ import annotations

from rvop_dist.scenes.families import FAMILIES, parse_family
from rvop_dist.scenes.generators import SCENES
from rvop_dist.suggest import did_you_mean

FAMILY_EXAMPLES: tuple[tuple[str, str], ...] = (
    ("circle:N=20,r=4", "N robots evenly on a circle of radius r, antipodal goals (baseline)"),
    ("circle:N=20,r=4,obstacles=10", "as circle, plus small obstacles evenly on a ring of radius r/2"),
    ("random:N=10,size=8", "random starts and goals in a size x size square (baseline)"),
)


def _mode(prefix: str) -> list[str]:
    return [name for name in SCENES if name.startswith(prefix)]


GROUPS: dict[str, list[str]] = {
    "training": _mode("2-"),
    "control": _mode("5-"),
    "difference": _mode("6-"),
}
GROUPS["all"] = GROUPS["training"] + GROUPS["control"] + GROUPS["difference"]
GROUPS["curriculum"] = [name for name in SCENES if name[0] in "0123"]


def list_scenes() -> list[tuple[str, str]]:
    """Every named scene with a one-line description, then examples of the parametric families."""
    return [(s.name, s.description) for s in SCENES.values()] + list(FAMILY_EXAMPLES)


def _split_items(spec: str) -> list[str]:
    """Split on commas, but keep ``key=value`` pieces with the family item they belong to."""
    items: list[str] = []
    for piece in (p.strip() for p in spec.split(",")):
        if items and "=" in piece and ":" not in piece and ":" in items[-1]:
            items[-1] += "," + piece
        else:
            items.append(piece)
    return items


def resolve_scenes(spec: str) -> list[str]:
    """``"all" | "training" | "control" | "difference" | "curriculum" | "2-0,6-1" | ...`` → names.

    Items are comma-separated group names, scene names, parametric family names
    (``circle:N=20,r=4``; its own commas are understood) or ``.yaml`` paths; the result keeps
    first-seen order without duplicates. Raises ``ValueError`` for an unknown item, with the
    closest known names.
    """
    names: list[str] = []
    for item in _split_items(spec):
        if not item:
            raise ValueError(f"scene selection {spec!r}: empty item")
        if item in GROUPS:
            resolved = GROUPS[item]
        elif item in SCENES or item.endswith((".yaml", ".yml")):
            resolved = [item]
        elif item.partition(":")[0] in FAMILIES:
            parse_family(item)  # fail now, not at the first episode
            resolved = [item]
        else:
            known = [*GROUPS, *SCENES, *FAMILIES]
            hint = did_you_mean(item, known, n=3, cutoff=0.5)
            raise ValueError(f"unknown scene or group {item!r}{hint}; groups: {', '.join(GROUPS)}")
        names += [n for n in resolved if n not in names]
    return names
