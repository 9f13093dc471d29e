"""``partial.jsonl``: finished scenes of a long evaluation, so a crash or a stop loses at most the
scene in progress, and ``rvop-dist eval --resume`` continues where it stopped.

One line per finished scene: ``{"row": {...}, "episodes": [...]}`` (the scene's aggregate row and
its episode rows), flushed and fsynced as soon as the scene's last episode is in. A line cut off
by a crash is skipped on reading. A resumed row must match the run's labels (scene, policy,
control rate, added mass, episodes, seed, sweep point) and the digest of its env config.
Files written before the digest and the episode rows existed (one bare row per line) are read
too: their rows match on the labels alone and bring no episode rows.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rvop_dist.config import EnvConfig, UserError

FILE_NAME = "partial.jsonl"
MATCH_KEYS = ("scene", "policy", "control_hz", "added_mass", "episodes", "seed", "sweep_key", "sweep_value")


# Settings added after results were first recorded, left out of the digest at their defaults:
# an older partial.jsonl still resumes (its episodes were run at those defaults).
_DIGEST_QUIET = {("obs", "position_noise"): 0.0, ("obs", "velocity_noise"): 0.0}


def env_digest(env_cfg: EnvConfig) -> str:
    """A short, stable fingerprint of everything that shapes an episode."""
    settings = dataclasses.asdict(env_cfg)
    for (section, name), quiet in _DIGEST_QUIET.items():
        if settings[section].get(name) == quiet:
            del settings[section][name]
    text = json.dumps(settings, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    return value


def append_scene(path: Path, row: dict[str, Any], episodes: list[dict[str, Any]]) -> None:
    """Append one finished scene durably (NaN/inf stored as null)."""
    line = json.dumps({"row": _clean(row), "episodes": [_clean(e) for e in episodes]}, allow_nan=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as fh:
        fh.write(line + "\n")
        fh.flush()
        os.fsync(fh.fileno())


TEXT_FIELDS = ("checkpoint", "checkpoint_sha256", "config_base", "config_changes")  # null stays None


def _restore(row: dict[str, Any]) -> dict[str, Any]:
    """null -> NaN for the float metrics (the Markdown table prints NaN as a dash)."""
    return {k: (math.nan if v is None and k not in TEXT_FIELDS else v) for k, v in row.items()}


def read_scenes(path: Path) -> list[tuple[dict[str, Any], list[dict[str, Any]]]]:
    """Every complete line of ``path`` as (row, episode rows); [] if there is no file."""
    if not path.is_file():
        return []
    found = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            print(f"{path}:{number}: skipping an incomplete line (cut off by a crash?)", file=sys.stderr)
            continue
        if "row" in item:
            found.append((_restore(item["row"]), item.get("episodes", [])))
        else:  # an older file: one bare row per line
            found.append((_restore(item), []))
    return found


def matching_scenes(
    found: Iterable[tuple[dict[str, Any], list[dict[str, Any]]]],
    labels: dict[str, Any],
    digest: str,
) -> dict[str, tuple[dict[str, Any], list[dict[str, Any]]]]:
    """The found scenes whose labels (``labels`` holds the expected value of every MATCH_KEYS entry
    but scene) and env digest match; the last line wins if a scene appears twice."""
    matched = {}
    for row, episodes in found:
        if any(row.get(key) != labels.get(key) for key in MATCH_KEYS if key != "scene"):
            continue
        if row.get("env_digest", digest) != digest:
            continue
        matched[row["scene"]] = (row, episodes)
    return matched


def resumed_scenes(
    path: Path, labels: dict[str, Any], digest: str
) -> dict[str, tuple[dict[str, Any], list[dict[str, Any]]]]:
    """The scenes of this evaluation (this sweep point) already in ``path``, in file order, the
    last line winning. UserError if one of them was measured otherwise (another checkpoint, label
    or env digest): ``--resume`` never mixes two measurements in one table."""
    point = {key: labels.get(key) for key in ("sweep_key", "sweep_value")}
    done: dict[str, tuple[dict[str, Any], list[dict[str, Any]]]] = {}
    for row, episodes in read_scenes(path):
        if any(row.get(key) != value for key, value in point.items()):
            continue  # another point of a sweep
        scene = str(row.get("scene"))
        if row.get("checkpoint_sha256") != labels.get("checkpoint_sha256"):
            was, now = (
                f"{d.get('checkpoint')} (sha256 {str(d.get('checkpoint_sha256'))[:12]})"
                for d in (row, labels)
            )
            raise UserError(
                f"--resume: {path} holds {scene} from checkpoint {was}, this evaluation is of {now}: "
                "evaluate into a fresh --out"
            )
        for key in (*MATCH_KEYS[1:6], "env_digest"):
            old = row.get(key, digest if key == "env_digest" else None)  # older lines lack the digest
            new = digest if key == "env_digest" else labels.get(key)
            if old != new:
                what = "env settings (digest)" if key == "env_digest" else key
                raise UserError(
                    f"--resume: {path} holds {scene} measured with {what} {old}, this evaluation has {new}: "
                    "resume with the same settings, or evaluate into a fresh --out"
                )
        done[scene] = (row, episodes)
    return done


def set_aside(path: Path) -> Path | None:
    """A fresh (not resumed) run keeps the previous partial results as ``partial.jsonl.prev``."""
    if not path.is_file():
        return None
    previous = path.with_name(path.name + ".prev")
    os.replace(path, previous)
    return previous
