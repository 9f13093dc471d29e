"""Every tool in tools/ imports: a benchmark that fails at its first line measures nothing."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

TOOLS = sorted((Path(__file__).resolve().parents[1] / "tools").glob("*.py"))


@pytest.mark.parametrize("path", TOOLS, ids=[p.stem for p in TOOLS])
def test_the_tool_imports(path, monkeypatch):
    monkeypatch.syspath_prepend(str(path.parent))  # tools import their neighbours by name
    spec = importlib.util.spec_from_file_location(f"tool_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)  # dataclasses look their module up there
    spec.loader.exec_module(module)  # runs the imports and definitions, not main()
    assert callable(getattr(module, "main", None)), f"{path.name} has no main()"


SCRIPTS = sorted((Path(__file__).resolve().parents[1] / "tools").glob("*.sh"))


@pytest.mark.parametrize("path", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_the_shell_tool_parses(path):
    import subprocess

    subprocess.run(["bash", "-n", str(path)], check=True)


@pytest.mark.parametrize("args", [[], ["start"], ["start", "fast"], ["train"]])
def test_the_retrain_script_refuses_a_bad_command_with_its_usage(args, tmp_path):
    """Before it touches runs/ or models/: exit 2 and the usage line."""
    import subprocess

    script = Path(__file__).resolve().parents[1] / "tools" / "ship_v2.sh"
    done = subprocess.run(["bash", str(script), *args], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 2 and "usage:" in done.stderr, done.stderr
