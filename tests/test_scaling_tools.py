"""tools/bench_scaling.py, tools/pipeline_model.py and tools/bench_rollout.py (issue 29): the rates
read from a run's metrics, the weak-scaling ratio, the cores check, the model's terms on
hand-computed cases, and the batched-actor benchmark's table."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"
sys.path.insert(0, str(TOOLS))

import bench_rollout  # noqa: E402
import bench_scaling  # noqa: E402
import pipeline_model  # noqa: E402


def write_metrics(path: Path, points: list[dict[str, float]]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "wall_time", "name", "value"])
        for step, point in enumerate(points):
            for name, value in point.items():
                w.writerow([step * 100, 0.0, name, value])


def point(wall: float, rows: int, updates: int, **extra: float) -> dict[str, float]:
    return {
        "time/wall_seconds": wall,
        "time/robot_transitions": rows,
        "time/updates": updates,
        "time/env_steps": rows // 2,
        **extra,
    }


def test_rates_come_from_the_window_after_the_first_update(tmp_path):
    path = tmp_path / "metrics.csv"
    # start-up and warm-up (no updates) run fast, and the first 10 s of updates catch up on the
    # rows stored before updates began: neither counts
    write_metrics(
        path,
        [
            point(5, 5_000, 0),
            point(8, 5_500, 900),
            point(20, 6_000, 1_000, **{"lag/policy_mean": 3.0}),
            point(40, 10_000, 2_000, **{"lag/policy_mean": 5.0}),
        ],
    )
    rates = bench_scaling.window_rates(bench_scaling.read_metrics(path), batch=256)
    assert rates == {
        "window_s": 20.0,
        "robot_steps_per_s": 200.0,
        "updates_per_s": 50.0,
        "sampled_rows_per_s": 12_800.0,
        "updates_per_transition": 0.25,
        "robots_per_env_step": 2.0,
        "sample_age_updates": 4.0,
    }
    write_metrics(path, [point(5, 5_000, 0), point(10, 6_000, 100), point(15, 7_000, 200)])
    assert bench_scaling.window_rates(bench_scaling.read_metrics(path), batch=256) is None  # one point


def record(workers: int, rate: float | None, batch: int = 256) -> dict:
    return {
        "name": f"W{workers}",
        "workers": workers,
        "shards": 1,
        "batch": batch,
        "learner_device": "cpu",
        "cluster_utils": False,
        "rates": None if rate is None else {"robot_steps_per_s": rate},
    }


def measured(workers: int, *args) -> dict:
    """A record as run_one returns it, for main's table."""
    rates = {"robot_steps_per_s": 1.0, "updates_per_s": 0.25, "sampled_rows_per_s": 64.0}
    rates |= {"updates_per_transition": 0.25, "sample_age_updates": None}
    return {**record(workers, 1.0), "rates": rates, "cores_busy_by_role": {}}


def test_weak_scaling_is_per_actor_throughput_against_one_actor_of_the_same_setup():
    records = [record(1, 400.0), record(2, 720.0), record(4, None), record(2, 500.0, batch=1024)]
    bench_scaling.add_efficiency(records)
    assert [r["weak_scaling"] for r in records] == [1.0, 0.9, None, None]  # no W=1 at batch 1024
    assert records[1]["per_actor_robot_steps_per_s"] == 360.0


def test_configurations_that_need_more_cores_are_skipped_and_said(monkeypatch, tmp_path, capsys):
    ran = []
    monkeypatch.setattr(bench_scaling, "available_cores", lambda: 3)
    monkeypatch.setattr(
        bench_scaling, "run_one", lambda args, out, w, s, b, address: ran.append(w) or measured(w)
    )
    monkeypatch.setattr(bench_scaling, "plot", lambda records, path: None)
    bench_scaling.main(["--workers", "1", "2", "4", "--seconds", "1", "--out", str(tmp_path)])
    assert ran == [1, 2]
    assert "W=4 needs 5 cores" in capsys.readouterr().out


COMPONENTS = {
    "steps_per_chunk": 50,
    "utd": 0.25,
    "actor_robot_steps_per_s": {"2": 1000.0, "8": 500.0},
    "bytes_per_row": 800.0,
    "codec_s_per_row": 2e-6,
    "insert_s_per_row": 3e-6,
    "sample_s_per_row": 1e-6,
    "cpu_update_s": {"256": 0.008},
    "driver_s_per_chunk": 1e-4,
    "overhead_cores": 0.0,
}


def test_the_learner_term_and_the_first_bottleneck_by_hand():
    c = COMPONENTS
    # learner: 1 / (u t_upd + t_dec + t_ins + u B t_samp) = 1 / (0.002 + 5e-6 + 6.4e-5) = 483.3 rows/s
    p = pipeline_model.predict(c, pipeline_model.Setup(1, cores_per_node=16, robots=2))
    assert p["limits"]["learner"] == pytest.approx(1 / 0.002069)
    assert p["limits"]["actors"] == 1000.0 and p["bottleneck"] == "learner"
    assert p["robot_steps_per_s"] == pytest.approx(483.3, rel=1e-3)
    assert p["updates_per_s"] == pytest.approx(0.25 * 483.3, rel=1e-3)
    # a GPU learner at 1 ms an update: 1 / (0.00025 + 6.9e-5) = 3,135 rows/s, so 2 actors (2,000) are the wall
    gpu = {**c, "gpu_update_s": {"256": 0.001}}
    p = pipeline_model.predict(gpu, pipeline_model.Setup(2, cores_per_node=16, learner="gpu", robots=2))
    assert p["bottleneck"] == "actors" and p["robot_steps_per_s"] == pytest.approx(2000.0)
    assert p["limits"]["learner"] == pytest.approx(1 / 0.000319)


def test_too_few_cores_share_them_out():
    # 3 actors and a learner want 1 + 1 + 1 + ~1 cores of 2: every rate at the share they get
    s = pipeline_model.Setup(3, cores_per_node=2, utd=0.05, robots=2)
    p = pipeline_model.predict(COMPONENTS, s)
    assert p["bottleneck"].startswith("cores")
    assert p["robot_steps_per_s"] == pytest.approx(min(p["limits"].values()) * 2 / p["cores_wanted"])


def test_actor_rate_interpolates_log_linearly_between_measured_sizes():
    table = COMPONENTS["actor_robot_steps_per_s"]
    assert pipeline_model.interp_rate(table, 4) == pytest.approx((1000 * 500) ** 0.5)
    assert pipeline_model.interp_rate(table, 1) == 1000.0 and pipeline_model.interp_rate(table, 20) == 500.0


def test_the_driver_cost_is_a_line_through_two_chunk_rates():
    """Chunks of 50 and 5 env steps of 2 robots at 400 robot-steps/s: 4 and 40 chunks/s; driver at
    0.06 and 0.24 cores: 5 ms a chunk and 0.04 cores fixed. With one run all of it counts per chunk."""

    def run(name: str, chunk: int, driver: float) -> dict:
        return {
            "name": name,
            "chunk_env_steps": chunk,
            "rates": {"robot_steps_per_s": 400.0, "robots_per_env_step": 2.0},
            "cores_busy_by_role": {"driver": driver},
        }

    base, small = run("W1", 50, 0.06), run("W1-small", 5, 0.24)
    fixed, per_chunk, fitted = pipeline_model._driver_cost(COMPONENTS, base, [base, small])
    assert (fixed, per_chunk, fitted) == (pytest.approx(0.04), pytest.approx(0.005), ["W1", "W1-small"])
    fixed, per_chunk, fitted = pipeline_model._driver_cost(COMPONENTS, base, [base])
    assert (fixed, per_chunk, fitted) == (0.0, pytest.approx(0.015), ["W1"])


def test_bench_rollout_times_every_k_and_takes_ratios_against_one(tmp_path):
    out = tmp_path / "lanes.json"
    bench_rollout.main(["--envs", "1", "3", "--seconds", "0.2", "--repeats", "2", "--json", str(out)])
    table = {row["envs_per_worker"]: row for row in json.loads(out.read_text())["table"]}
    assert table[1]["ratio_to_1"] == 1.0 and table[3]["robot_steps_per_s"] > 0
    for row in table.values():  # the wrapped policy and env step were really timed
        assert 0 < row["policy_share"] < 1 and 0 < row["env_share"] < 1
        assert row["policy_share"] + row["env_share"] <= 1.0


def test_bench_rollout_wants_the_baseline():
    with pytest.raises(SystemExit):
        bench_rollout.main(["--envs", "2", "4"])


def test_the_learner_group_terms_by_hand():
    rows = [  # bench_learner rows: one learner at 256 and 1024, a group of two at 1024
        {
            "preset": "2x128",
            "variant": "today",
            "learners": 1,
            "threads": 1,
            "batch": 256,
            "updates_per_s": 100.0,
        },
        {
            "preset": "2x128",
            "variant": "today",
            "learners": 1,
            "threads": 1,
            "batch": 1024,
            "updates_per_s": 25.0,
        },
        {
            "preset": "2x128",
            "variant": "today",
            "learners": 2,
            "threads": 1,
            "batch": 1024,
            "updates_per_s": 40.0,
            "group_share": 0.04,
        },
    ]
    terms = pipeline_model.learner_terms(rows)
    assert terms["update_s"] == {"1": {"256": 0.01, "1024": 0.04}}
    assert terms["allreduce_s"] == pytest.approx(0.001)  # 4 % of 25 ms
    # two learners at 1024: each 512 rows, log-log between 10 ms (256) and 40 ms (1024) = 20 ms, + 1 ms
    t, extrapolated = pipeline_model.group_update_seconds(terms, 1024, 2, 1)
    assert t == pytest.approx(0.021) and not extrapolated
    # four: 256 rows each (10 ms) + 3 ring steps of 1 ms; past two learners it is an extrapolation
    assert pipeline_model.group_update_seconds(terms, 1024, 4, 1) == (pytest.approx(0.013), True)
    # below the table: linear in B from its smallest batch
    assert pipeline_model.group_update_seconds(terms, 128, 1, 1) == (pytest.approx(0.005), True)
    check = {(r["learners"], r["batch"]): r for r in pipeline_model.learner_check(terms, rows)}
    assert check[1, 256]["error"] == 0.0 and check[1, 256]["fitted"]
    assert check[2, 1024]["error"] == pytest.approx(40.0 * 0.021 - 1.0, abs=1e-3)
