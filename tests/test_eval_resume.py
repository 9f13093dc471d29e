"""Long evaluations: partial results survive a crash, ``--resume`` continues them, and episodes
run on Ray give the same rows as in-process."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from rvop_dist.cli import main
from rvop_dist.config import load_config
from rvop_dist.eval import episodes as runner
from rvop_dist.eval.episodes import evaluate
from rvop_dist.eval.partial import env_digest, matching_scenes, read_scenes
from rvop_dist.eval.policies import PolicySpec

A, B, C = "circle:N=2,r=1.5", "circle:N=3,r=1.5", "circle:N=4,r=2"
SHORT = ["--set", "env.episode_seconds=1", "--no-progress", "--json"]


@pytest.fixture
def evaluated_scenes(monkeypatch: pytest.MonkeyPatch) -> list[list[str]]:
    """Records the scenes each ``evaluate`` call was asked to run."""
    calls: list[list[str]] = []
    real = runner.evaluate

    def spy(env_cfg, spec, scenes, **kwargs):
        calls.append(list(scenes))
        return real(env_cfg, spec, scenes, **kwargs)

    monkeypatch.setattr(runner, "evaluate", spy)
    return calls


def eval_json(capsys: pytest.CaptureFixture[str], out: Path, scenes: str, *extra: str) -> dict:
    assert (
        main(
            [
                "eval",
                "--policy",
                "orca",
                "--scenes",
                scenes,
                "--episodes",
                "2",
                "--out",
                str(out),
                *SHORT,
                *extra,
            ]
        )
        == 0
    )
    return json.loads(capsys.readouterr().out)


def test_resume_skips_finished_scenes_and_survives_a_cut_off_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], evaluated_scenes: list[list[str]]
) -> None:
    first = eval_json(capsys, tmp_path, f"{A},{B}")
    partial = tmp_path / "partial.jsonl"
    lines = partial.read_text().splitlines()
    assert len(lines) == 2 and len(json.loads(lines[0])["episodes"]) == 2
    # A crash during B's line: B's line is half written.
    partial.write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])

    resumed = eval_json(capsys, tmp_path, f"{A},{B},{C}", "--resume")
    assert evaluated_scenes == [[A, B], [B, C]]  # A came from partial.jsonl
    assert resumed[A] == first[A]  # compute_seconds included: the row was not recomputed
    assert {k: v for k, v in resumed[B].items() if k != "compute_seconds"} == {
        k: v for k, v in first[B].items() if k != "compute_seconds"
    }  # deterministic per seed
    episodes = pq.read_table(tmp_path / "episodes.parquet").to_pylist()
    assert [(e["scene"], e["k"]) for e in episodes] == [(s, k) for s in (A, B, C) for k in range(2)]
    assert [r["scene"] for r in pq.read_table(tmp_path / "results.parquet").to_pylist()] == [A, B, C]


def test_resume_refuses_other_settings_and_fresh_runs_keep_the_old_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], evaluated_scenes: list[list[str]]
) -> None:
    eval_json(capsys, tmp_path, A)
    before = (tmp_path / "partial.jsonl").read_text()
    base = ["eval", "--policy", "orca", "--scenes", A, "--episodes", "2", "--out", str(tmp_path), *SHORT]
    for other in (["--set", "env.episode_seconds=1.5"], ["--seed", "1"]):  # other digest, other label
        assert main([*base, "--resume", *other]) == 2  # one table never mixes two measurements
        assert "fresh --out" in capsys.readouterr().err
    assert evaluated_scenes == [[A]] and (tmp_path / "partial.jsonl").read_text() == before
    eval_json(capsys, tmp_path, A, "--overwrite")  # not resumed: starts afresh, the old file is set aside
    assert (tmp_path / "partial.jsonl.prev").read_text() == before
    assert len((tmp_path / "partial.jsonl").read_text().splitlines()) == 1


def test_older_partial_files_with_bare_rows_are_read(tmp_path: Path) -> None:
    cfg = load_config([], []).env
    row = {
        "scene": "2-2",
        "policy": "orca",
        "control_hz": 25.0,
        "added_mass": 0.0,
        "episodes": 100,
        "seed": 0,
        "robot_success_rate": 0.83,
        "avg_speed": None,
    }
    labels = {k: row[k] for k in ("policy", "control_hz", "added_mass", "episodes", "seed")}
    path = tmp_path / "partial.jsonl"
    path.write_text(json.dumps(row) + "\n")
    found = read_scenes(path)
    [(restored, episodes)] = found
    assert (
        episodes == []
        and restored["robot_success_rate"] == 0.83
        and restored["avg_speed"] != restored["avg_speed"]
    )
    assert list(matching_scenes(found, labels, env_digest(cfg))) == ["2-2"]
    assert matching_scenes(found, {**labels, "episodes": 10}, env_digest(cfg)) == {}


def test_env_digest_tracks_the_env_config() -> None:
    assert env_digest(load_config([], []).env) == env_digest(load_config([], []).env)
    assert env_digest(load_config([], []).env) != env_digest(load_config([], ["env.robot.radius=0.18"]).env)


@pytest.mark.ray
def test_ray_actors_give_the_same_rows_as_in_process(
    ray_local, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rvop_dist.config import ResourcesConfig
    from rvop_dist.distributed.ray_backend import RayBackend

    env = load_config([], ["env.episode_seconds=1.2"]).env
    kwargs = dict(episodes=3, seed=5, progress=False)
    local, local_eps = evaluate(env, PolicySpec("orca"), [A, B], workers=1, **kwargs)
    backend = RayBackend(ResourcesConfig())
    try:
        on_ray, ray_eps = evaluate(env, PolicySpec("orca"), [A, B], workers=2, backend=backend, **kwargs)
    finally:
        backend.shutdown()
    assert ray_local.is_initialized()  # it joined the fixture's Ray and left it running

    def drop(rows):
        return [{k: v for k, v in r.items() if k != "compute_seconds"} for r in rows]

    assert drop(local) == drop(on_ray) and local_eps == ray_eps
    # and through the CLI
    result = eval_json(capsys, tmp_path, A, "--backend", "ray", "--workers", "2")
    assert result[A]["num_episodes"] == 2


def test_address_without_ray_backend_is_a_clean_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(
            [
                "eval",
                "--policy",
                "orca",
                "--scenes",
                A,
                "--episodes",
                "1",
                "--out",
                str(tmp_path),
                "--backend",
                "processes",
                "--address",
                "auto",
            ]
        )
        == 2
    )
    assert "--address needs --backend ray" in capsys.readouterr().err
