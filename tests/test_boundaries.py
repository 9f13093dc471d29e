"""Import boundaries: Ray only at the edge, no torch in the simulation core, no MuJoCo in SAC."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "rvop_dist"


def imported_modules(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def modules(*parts: str):
    root = PACKAGE.joinpath(*parts)
    return [root] if root.suffix == ".py" else sorted(root.rglob("*.py"))


def test_only_the_distributed_package_imports_ray():
    offenders = [
        str(p.relative_to(PACKAGE))
        for p in modules()
        if "ray" in imported_modules(p) and "distributed" not in p.relative_to(PACKAGE).parts
    ]
    assert offenders == []


def test_simulation_core_does_not_import_torch_or_ray():
    for part in ("sim", "obs", "scenes", "layout.py", "reward.py", "env.py"):
        for path in modules(part):
            bad = imported_modules(path) & {"torch", "ray"}
            assert not bad, f"{path.relative_to(PACKAGE)} imports {bad}"


def test_obs_and_scenes_do_not_import_mujoco():
    for part in ("obs", "scenes", "layout.py", "reward.py"):
        for path in modules(part):
            assert "mujoco" not in imported_modules(path), path


def test_sac_and_replay_do_not_import_mujoco_or_ray():
    for part in ("sac", "train/replay.py", "train/shard.py", "train/learner_loop.py"):
        for path in modules(part):
            bad = imported_modules(path) & {"mujoco", "ray"}
            assert not bad, f"{path.relative_to(PACKAGE)} imports {bad}"
