"""``RunMetrics`` alone: the rows it writes from the counters and events, idle-evaluation rounds,
and the state a checkpoint keeps (with metrics.csv cut back on a resume)."""

from __future__ import annotations

from rvop_dist.config import load_config
from rvop_dist.safety_env import SafetyCounts
from rvop_dist.train.counters import Counters
from rvop_dist.train.idle_eval import EvalEpisode, EvalSlice
from rvop_dist.train.rollout import EpisodeStats, RolloutStats
from rvop_dist.train.run_metrics import EpisodeWindow, RunMetrics
from rvop_dist.train.sinks import read_metrics_csv

SCENE = "circle:N=2,r=2"


def metrics_for(run_dir, *extra: str) -> RunMetrics:
    cfg = load_config([], ["run.progress=false", "run.log_every_seconds=3600", *extra])
    metrics = RunMetrics(cfg, run_dir, workers=2)
    metrics.open(Counters())
    return metrics


def episode(success: float, **terms: float) -> EpisodeStats:
    return EpisodeStats(SCENE, 2, 40, 1.5, success, success, 0.0, reward_terms=terms)


def test_the_window_means_the_last_episodes():
    window = EpisodeWindow(size=2)
    assert window.metrics() == {}
    window.add([episode(0.0, progress=1.0), episode(1.0, progress=2.0), episode(0.5, progress=4.0)])
    out = window.metrics()
    assert out["charts/success_rate"] == 0.75 and out["reward/progress"] == 3.0


def test_a_row_holds_the_counters_events_and_pace(tmp_path):
    metrics = metrics_for(tmp_path)
    metrics.on_chunk(1, RolloutStats(100, 200, 2.0, 0, [episode(1.0)]))
    metrics.on_train({"losses/critic": 0.5, "time/sample_wait_s": 0.25, "version": 3.0})
    metrics.on_wait(2.0, learner_idle=True, rollout_held=False)
    metrics.worker_restarts += 1
    assert metrics.due(force=True) and not metrics.due()  # then one row per run.log_every_seconds
    metrics.write_row(Counters(env_steps=100, robot_transitions=200, updates=7), elapsed=4.0)
    metrics.close()
    row = {name: values[-1] for name, values in read_metrics_csv(tmp_path / "metrics.csv").items()}
    assert row["time/updates"] == (100, 7) and row["losses/critic"] == (100, 0.5)
    assert row["time/robot_steps_per_s"][1] == 50.0 and row["time/worker_robot_steps_per_s"][1] == 100.0
    assert row["time/learner_idle_s"][1] == 2.0 and row["time/learner_sample_wait_s"][1] == 0.25
    assert row["workers/restarts"][1] == 1 and "version" not in row and "safety/acted_rate" not in row
    assert metrics.worker_chunks == [0, 1]


def test_safety_rates_cover_the_chunks_since_the_last_row(tmp_path):
    metrics = metrics_for(tmp_path, "safety.in_training=true")
    metrics.on_chunk(0, RolloutStats(10, 20, 1.0, 0, safety=SafetyCounts(20, 5, 1.0)))
    metrics.write_row(Counters(env_steps=10), elapsed=1.0)
    assert (
        metrics.last_metrics["safety/acted_rate"] == 0.25
        and metrics.last_metrics["safety/mean_change"] == 0.2
    )
    metrics.write_row(Counters(env_steps=10), elapsed=1.0)
    assert metrics.last_metrics["safety/acted_rate"] == 0.0
    metrics.close()


def test_a_complete_idle_evaluation_round_is_written_at_once(tmp_path):
    metrics = metrics_for(tmp_path, f"train.idle_eval_scenes={SCENE}", "train.idle_eval_layouts=2")
    done = [
        EvalEpisode(SCENE, k, policy_version=3, num_robots=2, successes=k, collisions=0, arrivals=2)
        for k in (0, 1)
    ]
    metrics.on_eval(EvalSlice(done[:1], 25, 0.5), Counters(env_steps=50, updates=9), lambda: 12.0)
    assert "eval/robot_success" not in read_metrics_csv(tmp_path / "metrics.csv")  # half a round
    metrics.on_eval(EvalSlice(done[1:], 25, 0.5), Counters(env_steps=60, updates=9), lambda: 12.0)
    series = read_metrics_csv(tmp_path / "metrics.csv")
    assert series["eval/robot_success"] == [(60, 0.25)] and series["eval/wall_seconds"] == [(60, 12.0)]
    assert metrics.pace["time/idle_eval_s"] == 1.0
    metrics.close()


def test_the_saved_state_goes_on_and_cuts_rows_after_the_checkpoint(tmp_path):
    metrics = metrics_for(tmp_path)
    metrics.on_chunk(0, RolloutStats(10, 20, 1.0, 0, [episode(1.0)]))
    metrics.write_row(Counters(env_steps=10), elapsed=1.0)
    state = metrics.state_dict()
    metrics.write_row(Counters(env_steps=20), elapsed=2.0)  # after the checkpoint: a resume drops it
    metrics.close()
    resumed = RunMetrics(metrics.cfg, tmp_path, workers=3)
    resumed.load_state_dict(state, env_steps=10)
    assert resumed.worker_chunks == [1, 0, 0] and resumed.window.metrics() == metrics.window.metrics()
    assert {step for step, _ in read_metrics_csv(tmp_path / "metrics.csv")["time/env_steps"]} == {10}
    resumed.open(Counters(env_steps=10))
    again = resumed.state_dict()
    assert again.pop("worker_chunks") == [1, 0, 0]  # a third worker joined the resumed run
    assert again == {k: v for k, v in state.items() if k != "worker_chunks"}
    resumed.close()


def test_the_sinks_open_only_after_a_resume_had_its_say(tmp_path):
    metrics = RunMetrics(load_config([], ["run.progress=false"]), tmp_path, workers=1)
    assert not (tmp_path / "metrics.csv").exists()  # a resume trims the file before it opens
    metrics.open(Counters())
    metrics.close()
    assert (tmp_path / "metrics.csv").is_file()
