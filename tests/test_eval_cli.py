"""Evaluation CLI end to end on tiny scenes, the output schemas, sweeps, seeds and policies."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from rvop_dist.cli import main
from rvop_dist.config import dump_config, load_config
from rvop_dist.env import MultiRobotEnv
from rvop_dist.eval.episodes import evaluate, run_episode
from rvop_dist.eval.metrics import episode_metrics
from rvop_dist.eval.policies import (
    CheckpointPolicy,
    OrcaPolicy,
    PolicySpec,
    needs_observation,
    run_config_path,
)
from rvop_dist.eval.sweep import base_scene_label, parse_sweep, sweep_points, sweep_summary
from rvop_dist.eval_episode import EpisodeSteps
from rvop_dist.obs.observation import rotate_to_body
from rvop_dist.protocol import episode_seed
from rvop_dist.safety import SafetyConfig, command_velocity

SMALL = "circle:N=4,r=2"
SHORT = ["--set", "env.episode_seconds=2", "--no-progress"]


def run_json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main(argv) == 0
    out = capsys.readouterr().out
    return json.loads(out)  # --json: stdout holds exactly one JSON document


def test_eval_orca_json_parquet_and_markdown(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    result = run_json(
        capsys,
        [
            "eval",
            "--policy",
            "orca",
            "--scenes",
            f"{SMALL},2-2",
            "--episodes",
            "2",
            "--out",
            str(tmp_path),
            "--json",
            *SHORT,
        ],
    )
    assert list(result) == [SMALL, "2-2"]
    for scene, metrics in result.items():
        assert metrics["num_episodes"] == 2 and metrics["num_robots"] == 8
        for rate in (
            "robot_success_rate",
            "episode_success_rate",
            "arrival_rate",
            "robot_collision_rate",
            "episode_collision_rate",
        ):
            lo, value, hi = metrics[f"{rate}_lo"], metrics[rate], metrics[f"{rate}_hi"]
            assert 0.0 <= lo <= value <= hi <= 1.0, (scene, rate, lo, value, hi)
        for key in ("avg_speed", "avg_speed_norm", "extra_distance", "time_to_goal", "min_separation"):
            assert key in metrics
    table = pq.read_table(tmp_path / "results.parquet").to_pylist()
    assert [r["scene"] for r in table] == [SMALL, "2-2"]
    assert table[0]["robot_success_rate"] == result[SMALL]["robot_success_rate"]
    episodes = pq.read_table(tmp_path / "episodes.parquet").to_pylist()
    assert [(e["scene"], e["k"]) for e in episodes] == [(SMALL, 0), (SMALL, 1), ("2-2", 0), ("2-2", 1)]
    assert all(e["steps"] <= 50 for e in episodes)  # 2 s at 25 Hz: the --set reached the env
    assert len((tmp_path / "partial.jsonl").read_text().splitlines()) == 2
    md = (tmp_path / "results.md").read_text().splitlines()
    assert md[0].startswith("Protocol: evaluation: 25 Hz control, 2 s episodes") and md[2] == ""
    assert md[1].startswith("Measured: no checkpoint; control period 0.04 s")
    assert md[3].startswith("| scene |") and len(md) == 7
    assert load_config([tmp_path / "config.yaml"]).env.episode_seconds == 2.0


def test_eval_prints_markdown_without_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            [
                "eval",
                "--policy",
                "orca",
                "--scenes",
                SMALL,
                "--episodes",
                "1",
                "--out",
                str(tmp_path),
                "--control-hz",
                "10",
                "--orca-margin",
                "0.1",
                *SHORT,
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert out.startswith("Protocol: evaluation: 10 Hz control") and "\n\n| scene |" in out
    assert f"| {SMALL} | 4 | 1 |" in out
    row = pq.read_table(tmp_path / "results.parquet").to_pylist()[0]
    assert row["control_hz"] == 10.0 and row["policy"] == "orca(margin=0.1)"


def test_episode_seeds_are_distinct_and_deterministic() -> None:
    seeds = {(s, k): episode_seed(0, s, k) for s in ("2-0", "2-1", SMALL) for k in range(50)}
    assert len(set(seeds.values())) == len(seeds)
    assert episode_seed(0, "2-0", 3) == seeds[("2-0", 3)]
    assert episode_seed(1, "2-0", 3) != seeds[("2-0", 3)]


def test_parallel_workers_give_the_same_rows_as_in_process() -> None:
    env = load_config([], ["env.episode_seconds=1.2"]).env
    kwargs = dict(episodes=2, seed=3, progress=False)
    local, local_eps = evaluate(env, PolicySpec("orca"), [SMALL], workers=1, **kwargs)
    pooled, pooled_eps = evaluate(env, PolicySpec("orca"), [SMALL], workers=2, **kwargs)
    drop = {"compute_seconds"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in local] == [
        {k: v for k, v in r.items() if k not in drop} for r in pooled
    ]
    assert local_eps == pooled_eps


def test_rotate_to_body_and_orca_heads_for_the_goal() -> None:
    np.testing.assert_allclose(
        rotate_to_body(np.array([[1.0, 0.0]]), np.array([np.pi / 2])), [[0.0, -1.0]], atol=1e-12
    )
    cfg = load_config([], []).env
    env = MultiRobotEnv(cfg)
    env.reset(0, scene="circle:N=1,r=2")
    policy = OrcaPolicy(cfg)
    policy.reset(env)
    action = policy.act(env, None)
    goal_body = rotate_to_body(env.goals - env.sim.positions, env.sim.headings)
    assert action.shape == (1, 2) and np.all(np.abs(action) <= 1.0)
    unit = goal_body / np.linalg.norm(goal_body)
    np.testing.assert_allclose(action / np.linalg.norm(action), unit, atol=1e-5)
    assert np.linalg.norm(action) == pytest.approx(1.0, abs=1e-5)  # 2 m away: full speed


@pytest.mark.parametrize("scene", [SMALL, "circle:N=6,r=2,obstacles=3"])
def test_orca_episodes_are_identical_without_observation_and_reward(scene: str) -> None:
    """ORCA declares it needs no observation; its env skips RVOp and reward, nothing else changes."""
    cfg = dataclasses.replace(load_config([], []).env, episode_seconds=3.0)
    policy = OrcaPolicy(cfg)
    assert not needs_observation(policy) and needs_observation(object())  # undeclared: observe
    seed = episode_seed(4, scene, 0)
    full = run_episode(MultiRobotEnv(cfg), policy, scene=scene, seed=seed)
    fast_env = MultiRobotEnv(cfg, observe=False)
    fast = run_episode(fast_env, policy, scene=scene, seed=seed)
    for name in ("positions", "velocities", "collided", "reached_step"):
        np.testing.assert_array_equal(getattr(full.record, name), getattr(fast.record, name))
    np.testing.assert_array_equal(full.headings, fast.headings)
    assert full.record.num_steps > 10
    full_m, fast_m = episode_metrics(full.record, 0.2), episode_metrics(fast.record, 0.2)
    assert full_m.keys() == fast_m.keys()
    for key in full_m:
        np.testing.assert_array_equal(full_m[key], fast_m[key])
    step = fast_env.step(np.zeros((fast_env.num_robots, 2)))
    assert step.obs.shape == (fast_env.num_robots, 0) and not step.reward.any()
    assert step.info.reward_terms == {}


def test_an_episode_in_slices_and_resumed_is_the_recorded_one() -> None:
    """``EpisodeSteps`` (what idle evaluation runs): bounded slices, a save and resume in a fresh
    env, and its collision / arrival counts are ``episode_metrics``' of the recorded episode."""
    cfg = dataclasses.replace(load_config([], []).env, episode_seconds=8.0)
    scene = "circle:N=6,r=1.5"

    def policy() -> OrcaPolicy:
        return OrcaPolicy(cfg, margin=-0.1)  # ORCA on too small a radius: some collide, most arrive

    # The first layout whose episode has every outcome (a success, a contact, a time-out), found
    # here rather than fixed: which layout that is depends on the CPU's floating-point kernels.
    for k in range(20):
        seed = episode_seed(2, scene, k)
        whole = run_episode(MultiRobotEnv(cfg, observe=False), policy(), scene=scene, seed=seed)
        want = episode_metrics(whole.record, cfg.robot.radius)
        if want["success"].any() and want["collided"].any() and not want["arrived"].all():
            break
    else:
        pytest.fail("no layout of 20 gave a success, a contact and a time-out in one episode")

    env = MultiRobotEnv(cfg, observe=False)
    episode = EpisodeSteps.start(env, policy(), scene=scene, seed=seed)
    assert episode.run(7) == 7 and not episode.over
    state = episode.state_dict()
    episode = EpisodeSteps.resume(MultiRobotEnv(cfg, observe=False), policy(), state)
    while not episode.over:
        assert episode.run(11) <= 11
    assert episode.env.steps == whole.record.num_steps
    np.testing.assert_array_equal(episode.env.sim.positions, whole.record.positions[-1])
    for flag in ("success", "arrived", "collided", "timeout"):
        np.testing.assert_array_equal(episode.outcomes()[flag], want[flag])


def _tiny_run(run_dir: Path, *, episode_seconds: float) -> SACLearner:  # noqa: F821
    from rvop_dist.sac.learner import SACLearner
    from rvop_dist.train.checkpoint import save_checkpoint

    # training-time env settings like configs/quickstart.yaml's, which evaluation must not inherit
    seconds = f"env.episode_seconds={episode_seconds}"
    cfg = load_config(
        [],
        [
            "sac.preset=custom",
            "sac.hidden_sizes=[16]",
            seconds,
            "env.gate_ratio=0.33",
            "env.control.hz=10",
            "env.physics.caster=fixed",
            "env.reward.reach_distance=0.15",
            "env.obs.max_entities=4",
        ],
    )
    learner = SACLearner(cfg.sac, obs_dim=cfg.env.obs.obs_dim, act_dim=2, seed=1)
    run_dir.mkdir(parents=True)
    dump_config(cfg, run_dir / "config.yaml")
    save_checkpoint(run_dir, learner_state=learner.state_dict(), counters={"updates": 7, "env_steps": 70})
    return learner


def test_checkpoint_policy_is_the_deterministic_actor(tmp_path: Path) -> None:
    learner = _tiny_run(tmp_path / "run", episode_seconds=1.0)
    ckpt = next((tmp_path / "run" / "checkpoints").glob("ckpt-*"))
    assert run_config_path(ckpt) == run_config_path(tmp_path / "run") == tmp_path / "run" / "config.yaml"
    # a learner state kept for good (run.keep_weights: RUN/kept/ckpt-*) belongs to the same run
    kept = tmp_path / "run" / "kept" / ckpt.name
    shutil.copytree(ckpt, kept)
    assert run_config_path(kept) == tmp_path / "run" / "config.yaml"
    assert run_config_path(tmp_path / "run" / "other" / ckpt.name) is None  # not a run's folder
    policy = PolicySpec("checkpoint", str(ckpt)).build(load_config([], []).env)
    assert isinstance(policy, CheckpointPolicy)
    obs = np.random.default_rng(0).standard_normal((5, learner.obs_dim)).astype(np.float32)
    with torch.no_grad():
        mu, _ = learner.actor.distribution_params(torch.from_numpy(obs))
    np.testing.assert_allclose(policy.act(None, obs), torch.tanh(mu).numpy(), atol=1e-6)
    np.testing.assert_array_equal(policy.act(None, obs), policy.act(None, obs))


def test_eval_checkpoint_runs_under_the_evaluation_protocol(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _tiny_run(tmp_path / "run", episode_seconds=1.0)
    out = tmp_path / "out"
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(tmp_path / "run"),
                "--scenes",
                SMALL,
                "--episodes",
                "1",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert printed.startswith(
        "Protocol: evaluation: 25 Hz control, 30 s episodes, each scene's own gate "
        "ratio, physics euler dt 2 ms with ball casters, arrival within 0.075 m"
    )
    row = json.loads((out / "results.json").read_text())[SMALL]
    assert row["policy"] == f"checkpoint:{tmp_path / 'run'}"
    assert (row["protocol"], row["control_hz"], row["episode_seconds"], row["gate_ratio"]) == (
        "evaluation",
        25.0,
        30.0,
        None,
    )
    assert row["physics"] == "euler, dt 2 ms, ball casters" and row["reach_distance"] == 0.075
    assert (out / "results.md").read_text().startswith("Protocol: evaluation: 25 Hz")
    episodes = pq.read_table(out / "episodes.parquet").to_pylist()
    assert episodes[0]["steps"] > 25  # not the run's 1 s x 10 Hz
    resolved = load_config([out / "config.yaml"]).env
    assert resolved.obs.max_entities == 4  # the actor's input still matches the run's observation
    assert (resolved.control.hz, resolved.physics.caster, resolved.gate_ratio) == (25.0, "ball", None)


def test_eval_checkpoint_training_protocol_and_explicit_settings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _tiny_run(tmp_path / "run", episode_seconds=1.0)
    result = run_json(
        capsys,
        [
            "eval",
            "--checkpoint",
            str(tmp_path / "run"),
            "--scenes",
            SMALL,
            "--episodes",
            "1",
            "--out",
            str(tmp_path / "t"),
            "--json",
            "--no-progress",
            "--protocol",
            "training",
        ],
    )
    row = result[SMALL]
    assert (row["protocol"], row["control_hz"], row["episode_seconds"], row["gate_ratio"]) == (
        "training",
        10.0,
        1.0,
        0.33,
    )
    assert row["physics"] == "euler, dt 2 ms, fixed casters" and row["reach_distance"] == 0.15
    assert pq.read_table(tmp_path / "t" / "episodes.parquet").to_pylist()[0]["steps"] <= 10
    # the user's own --config file and --set still apply on top of the evaluation protocol
    user = tmp_path / "user.yaml"
    user.write_text("env:\n  episode_seconds: 2.0\n")
    result = run_json(
        capsys,
        [
            "eval",
            "--checkpoint",
            str(tmp_path / "run"),
            "--scenes",
            SMALL,
            "--episodes",
            "1",
            "--out",
            str(tmp_path / "u"),
            "--json",
            "--no-progress",
            "--config",
            str(user),
            "--control-hz",
            "20",
        ],
    )
    assert (result[SMALL]["episode_seconds"], result[SMALL]["control_hz"]) == (2.0, 20.0)
    assert result[SMALL]["physics"] == "euler, dt 2 ms, ball casters"
    assert (
        main(
            [
                "eval",
                "--policy",
                "orca",
                "--scenes",
                SMALL,
                "--episodes",
                "1",
                "--protocol",
                "training",
                "--out",
                str(tmp_path / "o"),
                *SHORT,
            ]
        )
        == 2
    )
    assert "--protocol training" in capsys.readouterr().err


def test_eval_missing_checkpoint_is_a_clean_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "--checkpoint", str(tmp_path / "nope"), "--scenes", SMALL, "--episodes", "1"]) == 2
    assert "no such file" in capsys.readouterr().err


def test_sweep_control_hz_table_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    result = run_json(
        capsys,
        [
            "eval",
            "--policy",
            "orca",
            "--scenes",
            SMALL,
            "--episodes",
            "1",
            "--sweep",
            "control_hz=25,10",
            "--out",
            str(tmp_path),
            "--json",
            "--set",
            "env.episode_seconds=1",
            "--no-progress",
        ],
    )
    assert list(result) == ["control_hz=25", "control_hz=10"]
    rows = pq.read_table(tmp_path / "sweep-control_hz.parquet").to_pylist()
    assert [(r["sweep_value"], r["control_hz"]) for r in rows] == [(25.0, 25.0), (10.0, 10.0)]
    assert (tmp_path / "sweep-control_hz.png").stat().st_size > 1000
    assert "| swept control_hz |" in (tmp_path / "sweep-control_hz.md").read_text()


def test_sweep_orca_margin_runs_orca_at_each_margin(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scene = "circle:N=6,r=1.5"
    result = run_json(
        capsys,
        [
            "eval",
            "--policy",
            "orca",
            "--scenes",
            scene,
            "--episodes",
            "2",
            "--sweep",
            "orca_margin=0.03,0.3",
            "--out",
            str(tmp_path),
            "--json",
            "--set",
            "env.episode_seconds=5",
            "--no-progress",
        ],
    )
    assert list(result) == ["orca_margin=0.03", "orca_margin=0.3"]
    assert [result[k][scene]["policy"] for k in result] == ["orca(margin=0.03)", "orca(margin=0.3)"]
    env = dataclasses.replace(load_config([], []).env, episode_seconds=5.0)
    direct, _ = evaluate(env, PolicySpec("orca", margin=0.3), [scene], episodes=2, seed=0, progress=False)
    for metric in ("robot_success_rate", "robot_collision_rate", "min_separation", "avg_speed"):
        assert result["orca_margin=0.3"][scene][metric] == pytest.approx(direct[0][metric])
    # the margin changes the robots' paths (a wider berth), so the two points differ
    separation = [result[k][scene]["min_separation"] for k in result]
    assert separation[0] != separation[1]
    rows = pq.read_table(tmp_path / "sweep-orca_margin.parquet").to_pylist()
    by_margin = {r["sweep_value"]: r["robot_success_rate"] for r in rows}
    best = max(by_margin, key=lambda m: (by_margin[m], -m))
    assert sweep_summary(rows, "orca_margin").endswith(f"best orca_margin={best:g}")
    md = (tmp_path / "sweep-orca_margin.md").read_text()
    assert md.startswith("Protocol: evaluation:") and md.rstrip().endswith(f"best orca_margin={best:g}")
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(tmp_path),
                "--scenes",
                scene,
                "--episodes",
                "1",
                "--sweep",
                "orca_margin=0.1",
                "--out",
                str(tmp_path / "ck"),
                *SHORT,
            ]
        )
        == 2
    )
    assert "needs --policy orca" in capsys.readouterr().err


def test_sweep_points() -> None:
    assert parse_sweep("added_mass=0,50,300") == ("added_mass", [0.0, 50.0, 300.0])
    mass = sweep_points("added_mass", [0.0, 50.0], ["6-3"])
    assert [p.overrides for p in mass] == [("env.robot.added_mass=0",), ("env.robot.added_mass=50",)]
    robots = sweep_points("robots", [10, 16], ["2-2", "circle:N=20,r=4,obstacles=5"])
    assert [p.scenes for p in robots] == [("circle:N=10,r=4,obstacles=5",), ("circle:N=16,r=4,obstacles=5",)]
    assert sweep_points("obstacles", [3], ["6-0"])[0].scenes == ("circle:N=20,r=4,obstacles=3",)
    assert base_scene_label("robots", "circle:N=10,r=4,obstacles=5") == "circle:r=4,obstacles=5"
    assert sweep_points("env.robot.radius", [0.18], ["2-2"])[0].overrides == ("env.robot.radius=0.18",)
    margins = sweep_points("orca_margin", [0.03, 0.1], ["2-2"])
    assert [(p.policy, p.overrides, p.scenes) for p in margins] == [
        ((("margin", 0.03),), (), ("2-2",)),
        ((("margin", 0.1),), (), ("2-2",)),
    ]
    with pytest.raises(ValueError):
        sweep_points("orca_margin", [-0.1], ["2-2"])
    for bad in ("mass=1", "control_hz", "control_hz=fast"):
        with pytest.raises(ValueError):
            parse_sweep(bad)
    with pytest.raises(ValueError):
        sweep_points("robots", [2.5], [SMALL])


def test_the_goal_baseline_drives_at_the_goal_capped_at_v_max() -> None:
    cfg = load_config([], []).env
    env = MultiRobotEnv(cfg)
    env.reset(0, scene="circle:N=2,r=2")
    env.goals[1] = env.sim.positions[1] + [0.3, -0.4]  # 0.5 m away: half speed
    policy = PolicySpec("goal").build(cfg)
    policy.reset(env)
    world = command_velocity(policy.act(env, None), env.sim.headings, cfg.robot.max_speed)
    to_goal = env.goals - env.sim.positions
    np.testing.assert_allclose(world[0], to_goal[0] / np.linalg.norm(to_goal[0]) * cfg.robot.max_speed)
    np.testing.assert_allclose(world[1], to_goal[1], atol=1e-12)
    filtered = PolicySpec("goal", safety=SafetyConfig())
    assert filtered.label == "goal+safety" and not filtered.build(cfg).needs_observation


def test_policy_spec_is_picklable_and_rejects_unknown_kinds() -> None:
    import pickle

    spec = PolicySpec("checkpoint", "/x")
    assert pickle.loads(pickle.dumps(spec)) == spec
    assert pickle.loads(pickle.dumps(load_config([], []).env)) == load_config([], []).env
    with pytest.raises(ValueError):
        PolicySpec("magic").build(load_config([], []).env)
    assert dataclasses.is_dataclass(spec)


def test_eval_safety_filter_records_its_settings_and_what_it_did(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["eval", "--policy", "orca", "--scenes", SMALL, "--episodes", "1", "--json", *SHORT]
    raw = run_json(capsys, [*argv, "--out", str(tmp_path / "raw")])[SMALL]
    assert raw["safety_filter"] is False and raw["safety_margin"] is None
    assert "safety_acted_rate" not in raw
    out = tmp_path / "filtered"
    on = run_json(capsys, [*argv, "--out", str(out), "--safety-filter", "--set", "safety.margin=0.05"])[SMALL]
    assert on["safety_filter"] is True and on["policy"].endswith("+safety")
    assert (on["safety_margin"], on["safety_horizon"], on["safety_obstacle_horizon"]) == (0.05, 1.0, None)
    assert 0.0 <= on["safety_acted_rate"] <= 1.0 and on["safety_mean_change"] >= 0.0
    assert main([*argv, "--out", str(tmp_path / "bad"), "--safety-filter", "--set", "safety.horizon=0"]) == 2
