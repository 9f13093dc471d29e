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


def runtime_imports(path: Path) -> set[str]:
    """Absolute module names imported when ``path`` runs (``if TYPE_CHECKING:`` blocks skipped)."""
    names: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and ast.unparse(node.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING"):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text()))
    return names


def test_deploy_runtime_needs_only_numpy_and_the_standard_library():
    """rvop_dist/deploy and every rvop_dist module it pulls in (obs/, sim/control.py, layout.py,
    package __init__ files), followed transitively: no MuJoCo, torch, Ray, YAML or anything else."""
    import sys

    seen: set[Path] = set()
    outside: dict[str, str] = {}
    todo = modules("deploy")
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        for name in runtime_imports(path):
            top = name.split(".")[0]
            if top != "rvop_dist":
                outside.setdefault(top, str(path.relative_to(PACKAGE)))
                continue
            parts = name.split(".")[1:]
            for depth in range(len(parts) + 1):  # the package __init__ files run too
                base = PACKAGE.joinpath(*parts[:depth])
                for candidate in (base / "__init__.py", base.with_suffix(".py")):
                    if candidate.is_file() and candidate not in seen:
                        todo.append(candidate)
    assert PACKAGE / "sim" / "control.py" in seen and PACKAGE / "obs" / "rvop.py" in seen
    allowed = set(sys.stdlib_module_names) | {"numpy"}
    assert {top: where for top, where in outside.items() if top not in allowed} == {}


def test_importing_the_deploy_runtime_loads_no_heavy_package():
    import subprocess
    import sys

    probe = ("import sys, rvop_dist.deploy; print(sorted({m.split('.')[0] for m in sys.modules} & "
             "{'torch', 'mujoco', 'ray', 'yaml', 'matplotlib', 'gymnasium', 'pettingzoo'}))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                         cwd=PACKAGE.parent).stdout
    assert out.strip() == "[]"
