"""Every tool in tools/ and every experiment driver in experiments/ imports: a benchmark that fails
at its first line measures nothing, and a driver that no longer imports cannot remake its result."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted([*(ROOT / "tools").glob("*.py"), *(ROOT / "experiments").glob("*.py")])
SHELL = sorted([*(ROOT / "tools").glob("*.sh"), *(ROOT / "experiments").glob("*.sh")])


def _id(path: Path) -> str:
    return f"{path.parent.name}/{path.name}"


@pytest.mark.parametrize("path", SCRIPTS, ids=_id)
def test_the_script_imports(path, monkeypatch):
    monkeypatch.syspath_prepend(str(path.parent))  # scripts import their neighbours by name
    spec = importlib.util.spec_from_file_location(f"tool_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)  # dataclasses look their module up there
    spec.loader.exec_module(module)  # runs the imports and definitions, not main()
    assert callable(getattr(module, "main", None)), f"{path.name} has no main()"


@pytest.mark.parametrize("path", SHELL, ids=_id)
def test_the_shell_script_parses(path):
    subprocess.run(["bash", "-n", str(path)], check=True)


def test_tools_holds_what_a_user_runs():
    """The drivers of finished experiments live in experiments/, not tools/."""
    assert (ROOT / "experiments" / "README.md").is_file()
    for name in ("l2_screen.sh", "l4_screen.sh", "ship_v2.sh", "l2_table.py", "keep_run.py"):
        assert not (ROOT / "tools" / name).exists(), name


@pytest.mark.parametrize("args", [[], ["start"], ["start", "fast"], ["train"]])
def test_the_retrain_script_refuses_a_bad_command_with_its_usage(args, tmp_path):
    """Before it touches runs/ or models/: exit 2 and the usage line."""
    script = ROOT / "experiments" / "ship_v2.sh"
    done = subprocess.run(["bash", str(script), *args], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 2 and "usage:" in done.stderr, done.stderr
