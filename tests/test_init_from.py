"""Fine-tuning from a shipped model: ``rvop-dist launch --init-from MODEL`` (rvop_dist/train/init_from.py)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch

from rvop_dist.cli import main
from rvop_dist.train.checkpoint import latest_checkpoint, load_checkpoint

MODEL = Path(__file__).resolve().parents[1] / "models" / "rvop-sac-cpu"


def _tree_hash(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_a_run_initialised_from_the_shipped_model_trains_and_leaves_it_untouched(tmp_path, capsys):
    before = _tree_hash(MODEL)
    source_state, _ = load_checkpoint(MODEL)
    run_dir = tmp_path / "tuned"
    argv = ["launch", "--local", "--init-from", str(MODEL), "--run-dir", str(run_dir)]
    overrides = ["train.total_env_steps=300", "run.progress=false"]  # the model's own config beneath
    assert main([*argv, *[a for o in overrides for a in ("--set", o)]]) == 0
    assert _tree_hash(MODEL) == before  # the shipped model is only read
    record = json.loads((run_dir / "init.json").read_text())
    assert record["took"][0] == "actor" and "replay" in record["not_taken"]
    state, counters = load_checkpoint(latest_checkpoint(run_dir))
    assert counters["counters"]["env_steps"] == 300
    assert state["version"] == counters["counters"]["updates"] > 0  # counted from 0 in the new run
    # it started from the model: Adam's step count went on from the model's, the weights moved a little
    model_steps = source_state["critic_opt"]["state"][0]["step"]
    assert state["critic_opt"]["state"][0]["step"] == model_steps + counters["counters"]["updates"]
    first = "trunk.0.weight"
    moved = (state["actor"][first] - source_state["actor"][first]).abs().max()
    assert 0 < moved < 0.1 * source_state["actor"][first].abs().max()
    assert torch.equal(state["actor"]["normalizer.scale"], source_state["actor"]["normalizer.scale"])


def test_init_from_refuses_what_does_not_fit_before_writing(tmp_path, capsys):
    run_dir = tmp_path / "r"
    base = ["launch", "--local", "--run-dir", str(run_dir)]
    assert main([*base, "--init-from", str(tmp_path / "nowhere")]) != 0
    assert "--init-from" in capsys.readouterr().err and not run_dir.exists()
    assert main([*base, "--init-from", str(MODEL), "--set", "sac.preset=paper"]) != 0
    assert "hidden sizes" in capsys.readouterr().err
    assert main(["launch", "--local", "--init-from", str(MODEL), "--resume", str(run_dir)]) != 0
    assert "--init-from starts a new run" in capsys.readouterr().err
    assert main([*base, "--init-replay"]) != 0
    assert "give --init-from" in capsys.readouterr().err
