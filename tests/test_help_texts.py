"""What ``--help`` and ``config show`` tell a new user: ``launch --help`` says where the settings
are (``rvop-dist config show``) and names the config tree's sections, and each setting's help gives
the unit the code uses."""

from __future__ import annotations

import dataclasses
import re

import pytest

from rvop_dist import cli
from rvop_dist.config import Config, RewardConfig, describe


def _help(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_:
        cli.build_parser().parse_args([*argv, "--help"])
    assert exit_.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse wraps at the terminal width


def test_launch_help_points_to_config_show_and_lists_the_sections(capsys):
    text = _help(["launch"], capsys)
    assert "rvop-dist config show" in text
    sections = [f.name for f in dataclasses.fields(Config)]
    assert sections == ["env", "sac", "replay", "train", "rollout", "resources", "run", "safety"]
    for name in sections:
        assert re.search(rf"\b{name}\b", text), name


def _setting_help(cls: type, name: str) -> str:
    (field,) = [f for f in dataclasses.fields(cls) if f.name == name]
    return field.metadata["help"]


def test_collision_tolerance_is_a_distance():
    # rvop_dist/reward.py compares it with the clearance |v_n| and the shell gap, both in metres
    text = _setting_help(RewardConfig, "collision_tolerance")
    assert "m/s" not in text
    assert "(m)" in text


def test_config_show_prints_the_unit():
    (line,) = [ln for ln in describe(Config()).splitlines() if ln.strip().startswith("collision_tolerance:")]
    assert "(m)" in line and "m/s" not in line


def test_a_run_ends_with_the_next_commands_and_its_training_success(capsys, tmp_path, monkeypatch):
    """The quickstart's last lines: what to try next (the shipped model), then the training success."""
    from pathlib import Path

    from rvop_dist.train.driver import Counters, RunSummary

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)  # models/rvop-sac-cpu is there
    summary = RunSummary(tmp_path / "run", Counters(env_steps=10000), False, {"charts/success_rate": 0.9})
    cli._print_summary(summary)
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("training success 0.90")
    text = "\n".join(lines)
    assert "rvop-dist eval --checkpoint models/rvop-sac-cpu" in text
    assert "rvop-dist render --checkpoint models/rvop-sac-cpu" in text
