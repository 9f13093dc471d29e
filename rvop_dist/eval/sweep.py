"""Robustness sweeps: ``--sweep KEY=V1,V2,...`` -> one evaluation per value, one table, one plot.

Keys (the original's robustness tests: docs/reference.md#robustness; ORCA's sweeps:
docs/research/orca-sweeps.md):

* ``control_hz``  -> ``env.control.hz`` (e.g. 25,10);
* ``added_mass``  -> ``env.robot.added_mass`` in kg (e.g. 0,50,100,300);
* ``robots``      -> the robot count N of a parametric family scene (default ``circle:N=20,r=4``);
* ``obstacles``   -> the obstacle count of a circle family scene (default ``circle:N=20,r=4``);
* ``orca_margin`` -> the ORCA safety margin in m added to the robot radius (``--policy orca`` only;
  e.g. 0.03,0.05,0.1,0.15,0.2: the margin trades collisions for dead-locks);
* any dotted config key (``env.robot.radius=0.18,0.2``) -> that ``--set`` override.

For ``robots`` / ``obstacles`` the family scenes of ``--scenes`` get the parameter replaced; when
``--scenes`` names no family, the default family above is used.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rvop_dist.io import atomic_write
from rvop_dist.scenes.families import parse_family

DEFAULT_FAMILY = "circle:N=20,r=4"
CONFIG_KEYS = {"control_hz": "env.control.hz", "added_mass": "env.robot.added_mass"}
SCENE_KEYS = {"robots": "N", "obstacles": "obstacles"}
POLICY_KEYS = {"orca_margin": "margin"}  # sweep key -> ``PolicySpec`` field


@dataclass(frozen=True)
class SweepPoint:
    """One sweep value: its label, the extra ``--set`` overrides, the scenes to evaluate and the
    ``PolicySpec`` fields it sets (``dataclasses.replace(spec, **dict(point.policy))``)."""

    value: float
    overrides: tuple[str, ...]
    scenes: tuple[str, ...]
    policy: tuple[tuple[str, float], ...] = ()


def parse_sweep(text: str) -> tuple[str, list[float]]:
    """``"added_mass=0,50,100"`` -> ("added_mass", [0.0, 50.0, 100.0]); ValueError if malformed."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or not raw.strip():
        raise ValueError(f"--sweep {text!r}: expected KEY=V1,V2,... e.g. control_hz=25,10")
    if key not in CONFIG_KEYS and key not in SCENE_KEYS and key not in POLICY_KEYS and "." not in key:
        known = ", ".join([*CONFIG_KEYS, *SCENE_KEYS, *POLICY_KEYS])
        raise ValueError(f"--sweep key {key!r} unknown: use one of {known} or a dotted config key")
    try:
        values = [float(v) for v in raw.split(",")]
    except ValueError as err:
        raise ValueError(f"--sweep {text!r}: values must be numbers") from err
    return key, values


def _format(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(value)


def _with_param(scene: str, param: str, value: float) -> str:
    family, params = parse_family(scene)
    if param not in params:
        raise ValueError(f"scene family {family!r} has no parameter {param!r}")
    params[param] = int(value) if param in ("N", "obstacles") else value
    return f"{family}:" + ",".join(f"{k}={_format(v)}" for k, v in params.items())


def sweep_points(key: str, values: Sequence[float], scenes: Sequence[str]) -> list[SweepPoint]:
    """The evaluations a sweep runs, one per value, in the given order."""
    if key in SCENE_KEYS:
        families = [s for s in scenes if ":" in s and not s.endswith((".yaml", ".yml"))] or [DEFAULT_FAMILY]
        if key == "obstacles" and any(not s.startswith("circle") for s in families):
            raise ValueError("--sweep obstacles needs circle family scenes (circle:N=..,r=..)")
        for v in values:
            if not float(v).is_integer() or v < (1 if key == "robots" else 0):
                raise ValueError(f"--sweep {key}: {v} is not a valid count")
        param = SCENE_KEYS[key]
        return [SweepPoint(v, (), tuple(_with_param(s, param, v) for s in families)) for v in values]
    if key in POLICY_KEYS:
        if any(v < 0 for v in values):
            raise ValueError(f"--sweep {key}: values must be >= 0")
        return [SweepPoint(v, (), tuple(scenes), ((POLICY_KEYS[key], float(v)),)) for v in values]
    target = CONFIG_KEYS.get(key, key)
    return [SweepPoint(v, (f"{target}={_format(v)}",), tuple(scenes)) for v in values]


def plot_sweep(rows: Sequence[dict[str, Any]], key: str, path: str | Path) -> None:
    """Success (robot, episode; 95 % intervals), collision rate and normalised speed against the
    swept value, one line per base scene. ``rows`` need ``sweep_value``, ``sweep_scene`` and the
    ``metrics.aggregate`` keys."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("robot_success_rate", "robot success"),
        ("episode_success_rate", "episode success"),
        ("robot_collision_rate", "robot collision rate"),
        ("avg_speed_norm", "speed / v_max"),
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.0 * len(panels), 3.4), constrained_layout=True)
    series = sorted({r["sweep_scene"] for r in rows})
    for ax, (metric, title) in zip(axes, panels, strict=True):
        for name in series:
            mine = sorted((r for r in rows if r["sweep_scene"] == name), key=lambda r: r["sweep_value"])
            x = np.array([r["sweep_value"] for r in mine])
            y = np.array([_num(r.get(metric)) for r in mine])
            lo = np.array([_num(r.get(f"{metric}_lo")) for r in mine])
            hi = np.array([_num(r.get(f"{metric}_hi")) for r in mine])
            if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
                err = np.stack([np.maximum(y - lo, 0), np.maximum(hi - y, 0)])
                ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=name)
            else:
                ax.plot(x, y, marker="o", label=name)
        ax.set_title(title)
        ax.set_xlabel(key)
        ax.grid(True, linewidth=0.3, alpha=0.5)
        if metric != "avg_speed_norm":
            ax.set_ylim(-0.02, 1.02)
    axes[0].legend(fontsize=7)
    atomic_write(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def sweep_summary(rows: Sequence[dict[str, Any]], key: str, metric: str = "robot_success_rate") -> str:
    """One line: the mean of ``metric`` over the scenes of each swept value, and the best value
    (how ``orca_margin`` picks the default margin: best mean robot success over the scenes)."""
    values = sorted({r["sweep_value"] for r in rows})
    means = {v: float(np.mean([_num(r.get(metric)) for r in rows if r["sweep_value"] == v])) for v in values}
    scenes = {r["sweep_scene"] for r in rows}
    best = max(means, key=lambda v: (means[v], -v))  # ties: the smaller value
    cells = ", ".join(f"{_format(v)}: {m:.3f}" for v, m in means.items())
    return f"mean {metric} over {len(scenes)} scenes by {key}: {cells}; best {key}={_format(best)}"


def _num(value: Any) -> float:
    return float(value) if value is not None else math.nan


def base_scene_label(key: str, scene: str) -> str:
    """The scene name with the swept family parameter removed, so one line spans the sweep."""
    if key not in SCENE_KEYS or ":" not in scene:
        return scene
    family, params = parse_family(scene)
    params.pop(SCENE_KEYS[key])
    return f"{family}:" + ",".join(f"{k}={_format(v)}" for k, v in params.items())
