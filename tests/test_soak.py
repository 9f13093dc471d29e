"""The fault soak, short: a Ray training run killed twice in each way (rollout actor, shard actor,
learner actor, driver) reaches its budget with every checkpoint consistent and no traceback.

Minutes, not seconds (each learner or driver kill is a resume, with Ray started again), so it is
left out of the default suite; CI runs it as its own step: ``pytest -m soak``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.soak, pytest.mark.ray]
REPO = Path(__file__).resolve().parents[1]


def test_a_short_soak_survives_every_fault(tmp_path):
    out = tmp_path / "soak.json"
    command = [sys.executable, str(REPO / "tools" / "soak_faults.py"), "--seconds", "60", "--kills", "8"]
    proc = subprocess.run(
        [*command, "--seed", "3", "--json", str(out)], capture_output=True, text=True, timeout=900
    )
    assert out.is_file(), proc.stdout + proc.stderr
    result = json.loads(out.read_text())
    kinds = sorted(f["kind"] for f in result["faults"])
    assert kinds == sorted(["rollout", "shard", "learner", "driver"] * 2), proc.stdout
    assert [f for f in result["faults"] if f["outcome"] != "survived"] == [], proc.stdout
    assert result["faults_not_done"] == []
    assert result["tracebacks"] == 0 and result["unhandled_error_blocks"] == 0, result["logs"]
    assert result["checkpoints"] > 0 and result["consistent_checkpoints"] == result["checkpoints"]
    assert result["reached_budget"] and result["stray_processes"] == []
    assert result["passed"] and proc.returncode == 0
