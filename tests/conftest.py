"""Shared fixtures: tiny training configs and a local Ray that always shuts down.

Ray tests start a private Ray (``address="local"``, never an existing cluster). At the end of the
session we check that no process of a Ray session started by this pytest process is left.
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest

from rvop_dist.config import Config, load_config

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
    "replay.samples_per_insert=16",  # = batch 64 x 0.25 updates per transition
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


def start_local_ray(num_cpus: int = 3) -> None:
    import ray

    ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, configure_logging=False,
             namespace="rvop-dist-tests")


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
    out = subprocess.run(["pgrep", "-af", f"session_[0-9_-]*_{os.getpid()}"], capture_output=True, text=True).stdout
    return [line[:160] for line in out.splitlines() if "pgrep" not in line]


def pytest_sessionfinish(session, exitstatus):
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
