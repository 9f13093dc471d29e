"""Idle evaluation: the rollout workers' held-out episodes match ``rvop-dist eval``, slices change
nothing, rounds and milestones add up, and the driver runs it only beside a separate learner."""

from __future__ import annotations

from pathlib import Path

import pytest

from rvop_dist.config import ConfigError, load_config
from rvop_dist.env import MultiRobotEnv
from rvop_dist.eval.episodes import run_episode
from rvop_dist.eval.metrics import episode_metrics
from rvop_dist.protocol import HELD_OUT_SEED, episode_seed, evaluation_env, protocol_overrides
from rvop_dist.sac.policy import InferencePolicy
from rvop_dist.train.backend import LocalBackend
from rvop_dist.train.driver import run
from rvop_dist.train.idle_eval import EvalEpisode, EvalRounds, IdleEvaluator, round_tasks
from rvop_dist.types import ACTION_DIM, PolicyWeights

from conftest import logged_metrics

SCENE = "circle:N=3,r=1.5"
SHIPPED = Path(__file__).resolve().parents[1] / "models" / "rvop-sac-cpu"
HIDDEN = (16, 16)


def _weights(obs_dim: int, seed: int, version: int = 1) -> PolicyWeights:
    """Random actor weights (a small untrained network: some robots arrive, some collide)."""
    import torch

    torch.manual_seed(seed)
    policy = InferencePolicy(obs_dim, ACTION_DIM, HIDDEN)
    state = {k: v.numpy().copy() for k, v in policy.actor.state_dict().items()}
    return PolicyWeights(version, state)


def test_evaluation_env_is_the_protocol_overrides():
    for files in ([], ["configs/quickstart.yaml"], ["configs/curriculum.yaml", "configs/train_cpu.yaml"]):
        run_env = load_config(files).env
        assert evaluation_env(run_env) == load_config(files, protocol_overrides("evaluation")).env


CROWDED = "circle:N=8,r=1.5"  # the shipped policy: all arrive, 0-6 of 8 robots collide by layout


@pytest.mark.parametrize("layout", [0, 1, 2])
def test_idle_episode_matches_an_eval_episode(layout):
    """The shipped actor, same scene and layout: the robots that succeed, collide and arrive are the
    ones ``run_episode`` + ``episode_metrics`` (what ``rvop-dist eval`` runs) finds."""
    from rvop_dist.eval.policies import CheckpointPolicy
    from rvop_dist.train.checkpoint import load_checkpoint

    state, _ = load_checkpoint(SHIPPED)
    train_env = load_config([SHIPPED / "config.yaml"]).env  # trained at 10 Hz
    actor = {name: t.detach().numpy() for name, t in state["actor"].items()}
    evaluator = IdleEvaluator(train_env, [(CROWDED, layout)], tuple(state["hidden_sizes"]))
    episodes: list[EvalEpisode] = []
    while not episodes:
        episodes = evaluator.run(7, PolicyWeights(9, actor)).episodes  # odd slices, across the end

    eval_env = evaluation_env(train_env)
    assert eval_env.control.hz == 25.0 and eval_env.episode_seconds == 30.0
    seed = episode_seed(HELD_OUT_SEED, CROWDED, layout)
    record = run_episode(MultiRobotEnv(eval_env), CheckpointPolicy(state), scene=CROWDED, seed=seed).record
    want = episode_metrics(record, eval_env.robot.radius)
    (got,) = episodes
    assert (got.scene, got.layout, got.num_robots, got.policy_version) == (CROWDED, layout, 8, 9)
    assert got.successes == int(want["success"].sum())
    assert got.collisions == int(want["collided"].sum())
    assert got.arrivals == int(want["arrived"].sum())


def test_the_crowded_layouts_tell_success_from_collision():
    """The check above is only as good as its layouts: they must hold both outcomes."""
    from rvop_dist.train.checkpoint import load_checkpoint

    state, _ = load_checkpoint(SHIPPED)
    train_env = load_config([SHIPPED / "config.yaml"]).env
    actor = {name: t.detach().numpy() for name, t in state["actor"].items()}
    tasks = round_tasks([CROWDED], 3)
    found = _episodes(
        IdleEvaluator(train_env, tasks, tuple(state["hidden_sizes"])), PolicyWeights(1, actor), 3
    )
    assert sum(e.successes for e in found) > 0 and sum(e.collisions for e in found) > 0


def _episodes(evaluator: IdleEvaluator, weights: PolicyWeights, count: int) -> list[EvalEpisode]:
    """Run slices until ``count`` episodes have finished."""
    done: list[EvalEpisode] = []
    while len(done) < count:
        done += evaluator.run(50, weights).episodes
    return done


def test_an_episode_keeps_the_weights_it_started_with():
    env = load_config([], [f"env.scene={SCENE}"]).env
    first, second = _weights(env.obs.obs_dim, 0, version=3), _weights(env.obs.obs_dim, 1, version=4)
    alone = IdleEvaluator(env, [(SCENE, 0)], HIDDEN)
    switched = IdleEvaluator(env, [(SCENE, 0)], HIDDEN)
    want = _episodes(alone, first, 1)[0]
    got = switched.run(5, first).episodes + _episodes(switched, second, 2)
    assert got[0] == want  # new weights mid-episode: the episode ran on version 3 throughout
    assert got[1].policy_version == 4  # the next episode takes the latest


def test_nothing_to_evaluate_runs_no_steps():
    env = load_config([], [f"env.scene={SCENE}"]).env
    tasks = round_tasks([SCENE], 2)
    assert IdleEvaluator(env, tasks, HIDDEN).run(10, None).steps == 0  # no weights yet
    weights = _weights(env.obs.obs_dim, 0)
    no_tasks = IdleEvaluator(env, tasks, HIDDEN, worker=2, workers=3)  # 2 tasks, 3 workers
    assert no_tasks.run(10, weights).steps == 0
    assert IdleEvaluator(env, tasks, HIDDEN, worker=1, workers=3).run(10, weights).steps == 10


def _episode(scene: str, layout: int, successes: int, robots: int = 4, version: int = 1) -> EvalEpisode:
    return EvalEpisode(scene, layout, version, robots, successes, robots - successes, robots)


def test_rounds_join_every_task_once_and_report_milestones():
    tasks = round_tasks(["a", "b"], 2)
    assert tasks == [("a", 0), ("b", 0), ("a", 1), ("b", 1)]
    rounds = EvalRounds(tasks)
    assert rounds.add([_episode("a", 0, 4), _episode("b", 0, 0), _episode("a", 1, 0)]) == []
    (summary,) = rounds.add([_episode("a", 1, 2, version=5), _episode("b", 1, 4)])  # a/1 replaced
    assert summary["eval/rounds"] == 1
    assert summary["eval/robot_success"] == pytest.approx(10 / 16)
    assert summary["eval/a/robot_success"] == pytest.approx(6 / 8)
    assert summary["eval/b/robot_success"] == pytest.approx(4 / 8)
    assert summary["eval/oldest_policy_version"] == 1
    assert rounds.results == {}  # the next round starts empty
    assert rounds.new_milestones(0.62) == [0.5]
    assert rounds.new_milestones(0.55) == []
    assert rounds.new_milestones(0.96) == [0.8, 0.9, 0.95]


def test_idle_eval_scenes_are_checked():
    cfg = load_config([], ["train.idle_eval_scenes=training"])
    from rvop_dist.config import idle_eval_scenes

    assert idle_eval_scenes(cfg.train) == ["2-0", "2-1", "2-2", "2-3", "2-4"]
    assert idle_eval_scenes(load_config().train) == []
    with pytest.raises(ConfigError, match="train.idle_eval_scenes.*2-9"):
        load_config([], ["train.idle_eval_scenes=2-0,2-9"])


def test_local_mode_never_evaluates_in_idle_time(tmp_path, tiny_config):
    """One process: evaluation would take the learner's time, so the loop does not run it."""
    cfg = tiny_config(tmp_path, f"train.idle_eval_scenes={SCENE}", "train.idle_eval_layouts=1")
    summary = run(cfg, LocalBackend())
    assert summary.counters.env_steps == 400
    assert not [name for name in logged_metrics(tmp_path) if name.startswith("eval/")]
    assert logged_metrics(tmp_path)["time/idle_eval_s"][-1][1] == 0.0


@pytest.mark.ray
def test_ray_workers_evaluate_while_held_back(tmp_path, ray_local, tiny_config):
    """UTD 4 makes the learner the brake: the worker's held time goes to held-out rounds, and the
    schedule still holds exactly."""
    from rvop_dist.distributed.ray_backend import RayBackend

    extra = (
        "resources.replay_in_learner=true",
        "rollout.num_workers=1",
        "train.updates_per_transition=4",
        "train.total_env_steps=500",
        f"train.idle_eval_scenes={SCENE}",
        "train.idle_eval_layouts=2",
    )
    cfg = tiny_config(tmp_path, *extra)
    summary = run(cfg, RayBackend(cfg.resources))
    assert summary.counters.env_steps == 500
    assert summary.counters.updates == int(summary.counters.robot_transitions * 4)
    metrics = logged_metrics(tmp_path)
    rounds = metrics["eval/rounds"]
    assert len(rounds) >= 1 and [v for _, v in rounds] == list(range(1, len(rounds) + 1))
    assert all(0.0 <= v <= 1.0 for _, v in metrics["eval/robot_success"])
    assert metrics["time/idle_eval_s"][-1][1] > 0

    # A resumed run goes on counting rounds from the checkpoint's (its milestones too).
    before = len(rounds)
    # the later total wins; 600 more steps, as rounds run only while the worker is held back, and a
    # short segment on a busy machine (the full suite) once ended before its first round
    resumed_cfg = tiny_config(tmp_path, *extra, "train.total_env_steps=1100")
    run(resumed_cfg, RayBackend(resumed_cfg.resources), resume=True)
    counted = [v for _, v in logged_metrics(tmp_path)["eval/rounds"]]
    assert len(counted) > before and counted == list(range(1, len(counted) + 1))
