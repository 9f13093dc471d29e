"""Shared fixtures and fakes: tiny training configs, random batches, the metrics CSV of a run,
and a local Ray that always shuts down.

The fakes are plain functions (``from conftest import random_batch``) so that hypothesis tests
can call them too.

Ray tests start a private Ray (``address="local"``, never an existing cluster). At the end of the
session we check that no process of a Ray session started by this pytest process is left.
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from rvop_dist.config import Config, load_config
from rvop_dist.train.sinks import read_metrics_csv
from rvop_dist.types import ACTION_DIM, Batch

# Scene with 2 robots, 32x32 nets, batch 64: a few seconds of training.
TINY_OVERRIDES = [
    "env.scene=circle:N=2,r=2",
    "train.total_env_steps=400",
    "train.warmup_env_steps=200",
    "train.update_after_env_steps=100",
    "sac.preset=custom",
    "sac.hidden_sizes=[32,32]",
    "sac.batch_size=64",
    "replay.capacity=20000",
    "run.progress=false",
    "run.log_every_seconds=0.2",
]


def make_tiny_config(run_dir: Path, *extra: str) -> Config:
    return load_config([], [*TINY_OVERRIDES, f"run.run_dir={run_dir}", *extra])


@pytest.fixture
def tiny_config():
    """``tiny_config(run_dir, "key=value", ...)`` -> Config of a seconds-long training run."""
    return make_tiny_config


@pytest.fixture
def tiny_overrides():
    return list(TINY_OVERRIDES)


def random_batch(rows: int, obs_dim: int, *, seed: int = 0, act_dim: int = ACTION_DIM) -> Batch:
    """Random, well-formed robot-transitions: actions in [-1, 1], about 10 % done, policy
    versions in [-1, 50) (-1 = random warm-up action)."""
    rng = np.random.default_rng(seed)
    return Batch(
        obs=rng.standard_normal((rows, obs_dim), dtype=np.float32),
        action=rng.uniform(-1, 1, (rows, act_dim)).astype(np.float32),
        reward=rng.standard_normal(rows, dtype=np.float32),
        next_obs=rng.standard_normal((rows, obs_dim), dtype=np.float32),
        done=(rng.random(rows) < 0.1).astype(np.float32),
        policy_version=rng.integers(-1, 50, rows).astype(np.int64),
    )


def logged_metrics(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """``run_dir/metrics.csv`` as name -> [(step, value), ...]; ``{}`` before the run wrote it.

    Safe to call while a run appends to the file: a row still being written is skipped.
    """
    path = Path(run_dir) / "metrics.csv"
    return read_metrics_csv(path) if path.is_file() else {}


def start_local_ray(num_cpus: int = 3) -> None:
    import ray

    ray.init(
        address="local",
        num_cpus=num_cpus,
        include_dashboard=False,
        configure_logging=False,
        namespace="rvop-dist-tests",
    )


@pytest.fixture(scope="module")
def ray_local():
    """A private 3-CPU Ray for one test module; shut down afterwards even if a test failed."""
    import ray

    if ray.is_initialized():
        ray.shutdown()
    start_local_ray()
    try:
        yield ray
    finally:
        ray.shutdown()


def our_ray_processes() -> list[str]:
    """Processes of Ray sessions started by this pytest process (session names end in our pid)."""
    out = subprocess.run(
        ["pgrep", "-af", f"session_[0-9_-]*_{os.getpid()}"], capture_output=True, text=True
    ).stdout
    return [line[:160] for line in out.splitlines() if "pgrep" not in line]


def pytest_collection_modifyitems(config, items):
    """A test that starts Ray must carry the ``ray`` marker, or the fast tier would start Ray."""
    unmarked = [
        item.nodeid
        for item in items
        if "ray_local" in getattr(item, "fixturenames", ()) and not item.get_closest_marker("ray")
    ]
    if unmarked:
        raise pytest.UsageError("tests use ray_local without @pytest.mark.ray: " + ", ".join(unmarked))


def pytest_addoption(parser):
    parser.addini(
        "allowed_skips",
        "test ids that may be skipped, each 'ID: reason' (any other skip fails the run)",
        type="linelist",
        default=[],
    )


SKIPPED: list[str] = []


def pytest_runtest_logreport(report):
    if report.skipped and not hasattr(report, "wasxfail"):
        SKIPPED.append(report.nodeid)


def unexpected_skips(skipped: list[str], allowed: list[str]) -> list[str]:
    """The skipped test ids not on the allowed list (entries 'ID: reason'; an ID may end in '*')."""
    ids = [entry.partition(": ")[0].strip() for entry in allowed]
    return [t for t in skipped if not any(t == i or (i.endswith("*") and t.startswith(i[:-1])) for i in ids)]


def pytest_sessionfinish(session, exitstatus):
    # A skip hides a missing install or a test that no longer runs: fail unless it is allowed.
    unexpected = unexpected_skips(SKIPPED, session.config.getini("allowed_skips"))
    if unexpected:
        print("\nskipped tests not on allowed_skips (pyproject.toml):\n" + "\n".join(unexpected))
        session.exitstatus = 1
    try:
        import ray

        if ray.is_initialized():
            ray.shutdown()
    except ImportError:
        return
    deadline = time.monotonic() + 15.0
    left = our_ray_processes()
    while left and time.monotonic() < deadline:
        time.sleep(0.5)
        left = our_ray_processes()
    if left:
        print("\nstray Ray processes after the test session:\n" + "\n".join(left))
        session.exitstatus = 1
