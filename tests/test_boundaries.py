"""Import boundaries: Ray only at the edge, no torch in the simulation core, no MuJoCo in SAC,
and no import cycle between any two modules of the package."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "rvop_dist"


# eval/commands.py imports distributed/eval_pool.py, which imports eval back: no module cycle,
# but a package one. Removed on the "seam" branch (the top-level CLI chooses the Ray executor);
# delete this edge and the xfail below at merge.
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

    probe = (
        "import sys, rvop_dist.deploy; print(sorted({m.split('.')[0] for m in sys.modules} & "
        "{'torch', 'mujoco', 'ray', 'yaml', 'matplotlib', 'gymnasium', 'pettingzoo'}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=PACKAGE.parent
    ).stdout
    assert out.strip() == "[]"


# --------------------------------------------------------------------------- import cycles


def module_name(path: Path, package: Path = PACKAGE) -> str:
    parts = path.relative_to(package.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_nodes(tree: ast.AST):
    """Every node except those under ``if TYPE_CHECKING:`` (never executed, so never a cycle)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            stack.extend(node.orelse)
            continue
        yield node
        stack.extend(ast.iter_child_nodes(node))


def package_imports(path: Path, known: set[str], package_dir: Path = PACKAGE) -> set[str]:
    """Modules of the package that ``path`` imports anywhere: top level, in functions, lazily."""
    here = module_name(path, package_dir)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    found: set[str] = set()
    for node in _runtime_nodes(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:  # "from pkg import module" imports the module
                found.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base)
    return {name for name in found if name in known and name != here}


@functools.cache  # read the package once for the three cycle tests; callers never mutate it
def import_graph() -> dict[str, set[str]]:
    paths = modules()
    known = {module_name(p) for p in paths}
    return {module_name(p): package_imports(p, known) for p in paths}


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (as a path a -> ... -> a) per strongly connected component with a cycle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def visit(v: str) -> None:  # Tarjan; the package is small enough for recursion
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(component)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [_cycle_through(graph, component) for component in components]


def _cycle_through(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    start = min(component)
    paths = {start: [start]}
    frontier = [start]
    while frontier:  # breadth first inside the component, back to start
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & component):
                if w == start:
                    return [*paths[v], start]
                if w not in paths:
                    paths[w] = [*paths[v], w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError("a strongly connected component always has a cycle")


def test_cycle_finder_sees_function_level_and_relative_imports(tmp_path: Path):
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []
    pkg = tmp_path / "rvop_dist" / "pkg"
    pkg.mkdir(parents=True)
    (pkg / "one.py").write_text("def f():\n    from . import two\n")
    (pkg / "two.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import rvop_dist.x\n"
    )
    known = {"rvop_dist.pkg.one", "rvop_dist.pkg.two", "rvop_dist.x"}
    root = tmp_path / "rvop_dist"
    assert package_imports(pkg / "one.py", known, root) == {"rvop_dist.pkg.two"}
    assert package_imports(pkg / "two.py", known, root) == set()  # TYPE_CHECKING only


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The module graph with each subpackage (``rvop_dist.scenes``) collapsed into one node."""

    def node(name: str) -> str:
        return ".".join(name.split(".")[:2])

    out: dict[str, set[str]] = {node(v): set() for v in graph}
    for v, targets in graph.items():
        out[node(v)].update(node(w) for w in targets if node(w) != node(v))
    return out


def describe(cycles: list[list[str]]) -> str:
    return "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_no_import_cycles_between_modules():
    cycles = find_cycles(import_graph())
    assert cycles == [], describe(cycles)


def test_no_import_cycles_between_packages():
    cycles = find_cycles(package_graph(import_graph()))
    assert cycles == [], describe(cycles)
