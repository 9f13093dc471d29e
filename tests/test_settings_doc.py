"""docs/settings.md justifies every setting: it lists each leaf setting of the config tree once, in
``config show``'s order, with the code's default and a reason; it names no setting that no longer
exists (and none of those it lists as removed still does); it states the count. A new setting
fails here until its reason is written down."""

from __future__ import annotations

import re
from pathlib import Path

from rvop_dist.config import Config, leaf_settings, value_text

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "settings.md"
ROW = re.compile(r"^\| `([\w.]+)` \| `([^`]*)` \| (.*) \|$", flags=re.M)
REMOVED = "## Settings that were removed"
SECTIONS = "env|sac|replay|train|rollout|resources|run|safety"
DOTTED = re.compile(rf"`((?:{SECTIONS})\.[\w.]+)`")


def _rows() -> list[tuple[str, str, str]]:
    return ROW.findall(PAGE.read_text().split(REMOVED)[0])


def test_every_setting_is_listed_once_in_order_with_its_default_and_a_reason():
    defaults = leaf_settings(Config())
    rows = _rows()
    names = [name for name, _, _ in rows]
    missing = [name for name in defaults if name not in names]
    gone = [name for name in names if name not in defaults]
    assert not missing, f"docs/settings.md: add a row, and why it is a setting, for {missing}"
    assert not gone, f"docs/settings.md lists settings that no longer exist: {gone}"
    assert names == list(defaults), "docs/settings.md: rows in the order of `rvop-dist config show`"
    for name, default, why in rows:
        assert default == value_text(defaults[name]), f"{name}: the default is {value_text(defaults[name])}"
        assert len(why.split()) >= 3, f"{name}: say why it is a setting"


def test_the_page_states_the_count():
    count = len(leaf_settings(Config()))
    assert f"The tree has **{count}** leaf settings." in PAGE.read_text(), f"docs/settings.md: say {count}"


def test_names_in_the_text_exist_and_the_removed_ones_do_not():
    text, removed = PAGE.read_text().split(REMOVED)
    leaves = leaf_settings(Config())
    sections = {name.rsplit(".", k)[0] for name in leaves for k in range(1, name.count(".") + 1)}
    unknown = [n for n in DOTTED.findall(text) if n not in leaves and n not in sections]
    assert not unknown, f"docs/settings.md names settings that do not exist: {unknown}"
    # each bullet starts with the settings it removed: "- `a.b`, `a.c`: why"
    heads = [line[2:].split(":")[0] for line in removed.splitlines() if line.startswith("- ")]
    listed = [n for head in heads for n in DOTTED.findall(head)]
    assert listed, "the removed settings are listed"
    assert not [n for n in listed if n in leaves], "a setting listed as removed exists"


def test_the_guide_and_the_training_page_link_it():
    for page in ("README.md", "training.md"):
        assert "(settings.md)" in (ROOT / "docs" / page).read_text(), page
