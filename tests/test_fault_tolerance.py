"""Fault tolerance: a crashed rollout actor, a dead replay shard, a lost node, a killed driver."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rvop_dist.train.driver import run

from conftest import logged_metrics, random_batch

pytestmark = [pytest.mark.ray, pytest.mark.faults]  # CI's fault step, beside the soak
REPO = Path(__file__).resolve().parents[1]


class RecordingBackend:
    """A RayBackend that remembers the rollout handles it started, so a test can kill them."""

    def __new__(cls, *args, **kwargs):
        from rvop_dist.distributed.ray_backend import RayBackend

        class _Recording(RayBackend):
            def __init__(self, *a, **kw):
                super().__init__(*a, **kw)
                self.rollouts: list = []

            def rollout_worker(self, *a, **kw):
                handle = super().rollout_worker(*a, **kw)
                self.rollouts.append(handle)
                return handle

        return _Recording(*args, **kwargs)


def run_in_thread(cfg, backend):
    """Start ``run`` in a thread; ``result["stop"].set()`` ends it cleanly (call before ray.shutdown:
    a run left going would auto-connect to a dead cluster and take the test process down)."""
    result: dict = {"stop": threading.Event()}

    def target():
        try:
            result["summary"] = run(cfg, backend, stop=result["stop"])
        except BaseException as err:  # surfaced by the test
            result["error"] = err

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, result


def stop_thread(thread, result, timeout: float = 60.0) -> None:
    result["stop"].set()
    thread.join(timeout)


def wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.2)


def env_steps_logged(run_dir: Path) -> int:
    return max((step for step, _ in logged_metrics(run_dir).get("time/env_steps", [])), default=0)


def test_killed_rollout_actor_restarts_and_gets_the_weights_again(tmp_path, ray_local, tiny_config):
    # No training at all: the weights are published once, at the start. So the restarted actor can
    # only have them from the driver sending them again after the restart.
    cfg = tiny_config(
        tmp_path,
        "rollout.num_workers=2",
        "train.total_env_steps=1000000",
        "train.update_after_env_steps=100000000",
    )
    backend = RecordingBackend(cfg.resources)
    thread, result = run_in_thread(cfg, backend)
    try:
        wait_for(lambda: env_steps_logged(tmp_path) >= 100, 120, "the first chunks")
        victim = backend.rollouts[0]
        backend.kill(victim.actor, restart=True)
        versions: list[int] = []
        wait_for(
            lambda: _version(ray_local, victim, versions) == 0, 180, "the restarted actor to get weights"
        )
        killed_at = env_steps_logged(tmp_path)
        wait_for(lambda: env_steps_logged(tmp_path) >= killed_at + 200, 120, "more chunks")
        assert thread.is_alive()
    finally:
        stop_thread(thread, result)  # run() ends its actors, recorded handles or not
    assert "error" not in result, result.get("error")
    summary = result["summary"]
    assert summary.counters.updates == 0 and summary.worker_restarts >= 1  # a fresh actor starts at -1


def _version(ray, rollout, seen: list) -> int | None:
    try:
        seen.append(ray.get(rollout.actor.version.remote(), timeout=5))
    except Exception:  # still restarting
        return None
    return seen[-1]


def test_dead_replay_shard_restarts_from_its_last_snapshot(tmp_path, ray_local):
    from rvop_dist.config import ResourcesConfig
    from rvop_dist.distributed.ray_backend import RayBackend
    from rvop_dist.train.backend import Done
    from rvop_dist.train.checkpoint import save_checkpoint
    from rvop_dist.train.shard import RateLimiter

    backend = RayBackend(ResourcesConfig())
    limiter = RateLimiter(samples_per_insert=1.0, tolerance=0.5, min_size=1)
    shard = backend.replay_shard(1000, 6, 2, seed=0, index=1, limiter=limiter, snapshot_dir=tmp_path)
    shard.add(Done(random_batch(40, 6))).result()

    def write_replay(folder: Path) -> None:
        shard.save_snapshot(str(folder / "replay-1.arrow")).result()

    save_checkpoint(
        tmp_path, learner_state={}, counters={"updates": 1, "env_steps": 20}, write_replay=write_replay
    )
    shard.add(Done(random_batch(10, 6))).result()  # after the snapshot: lost
    assert ray_local.get(shard.actor.size.remote()) == 50
    backend.kill(shard.actor, restart=True)
    seen: list[dict] = []
    try:
        # ray.kill is async: wait for the restarted shard
        wait_for(lambda: _restored_stats(ray_local, shard, seen), 180, "the shard to restart")
    finally:
        backend.shutdown()  # the module's Ray is shared: ends the shard, leaves Ray running
    assert seen[-1]["size"] == 40 and seen[-1]["restored_from"].endswith("replay-1.arrow")


def _restored_stats(ray, handle, seen: list) -> bool:
    try:
        stats = ray.get(handle.actor.stats.remote(), timeout=5)
    except Exception:  # still restarting
        return False
    seen.append(stats)
    return stats["restored_from"] is not None


def test_driver_killed_then_resumed_continues_the_counters(tmp_path, ray_local, tiny_overrides):
    """SIGKILL the driver (joined to our Ray via --address), then --resume: counters go on."""
    address = ray_local.get_runtime_context().gcs_address
    run_dir = tmp_path / "run"
    sets = [a for o in tiny_overrides for a in ("--set", o)]
    command = [
        sys.executable,
        "-m",
        "rvop_dist.cli",
        "launch",
        "--workers",
        "1",
        "--address",
        address,
        *sets,
        "--set",
        "train.total_env_steps=100000",
        "--set",
        "run.checkpoint_minutes=0.005",
        "--run-dir",
        str(run_dir),
    ]

    # Earlier tests' actors die asynchronously (ray.kill): wait until the module's cluster is free
    # again, or the driver's placement would time out on CPUs still held.
    def cpus_free() -> bool:
        return ray_local.available_resources().get("CPU", 0) >= 3

    wait_for(cpus_free, 60, "the cluster's CPUs")
    log_path = tmp_path / "first-driver.log"
    with log_path.open("w") as log:
        first = subprocess.Popen(command, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    try:
        latest = run_dir / "checkpoints" / "LATEST"

        def checkpointed() -> bool:
            # A driver that exits early fails the test at once, with its own words.
            assert first.poll() is None, f"driver exited ({first.returncode}):\n{_tail(log_path)}"
            return latest.is_file() and _checkpoint_steps(run_dir) >= 200

        try:
            wait_for(checkpointed, 300, "a checkpoint")
        except AssertionError as err:
            raise AssertionError(f"{err}\n--- driver output:\n{_tail(log_path)}") from None
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait(30)
    before = _checkpoint_steps(run_dir)
    resumed = subprocess.run(
        [
            sys.executable,
            "-m",
            "rvop_dist.cli",
            "launch",
            "--resume",
            str(run_dir),
            "--workers",
            "1",
            "--address",
            address,
            "--set",
            f"train.total_env_steps={before + 200}",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=150,
    )
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resumed from" in resumed.stderr
    assert _checkpoint_steps(run_dir) == before + 200


def _tail(path: Path, chars: int = 3000) -> str:
    return path.read_text(errors="replace")[-chars:]


def _checkpoint_steps(run_dir: Path) -> int:
    try:
        name = (run_dir / "checkpoints" / "LATEST").read_text().strip()
        counters = json.loads((run_dir / "checkpoints" / name / "counters.json").read_text())
    except (OSError, ValueError):
        return 0
    return int(counters["env_steps"])


def test_sigint_is_a_clean_shutdown_with_a_final_checkpoint(tmp_path, tiny_overrides):
    """Embedded Ray: Ctrl-C writes a final checkpoint, exits 130, leaves no Ray process."""
    run_dir = tmp_path / "run"
    sets = [a for o in tiny_overrides for a in ("--set", o)]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rvop_dist.cli",
            "launch",
            "--workers",
            "1",
            *sets,
            "--set",
            "train.total_env_steps=100000",
            "--run-dir",
            str(run_dir),
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        wait_for(lambda: env_steps_logged(run_dir) >= 100, 150, "training to start")
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out[-2000:]
    assert "run directory:" in out
    assert _checkpoint_steps(run_dir) >= 100
    wait_for(lambda: not _session_processes(proc.pid), 20, "Ray processes to exit")


def _session_processes(pid: int) -> list[str]:
    out = subprocess.run(["pgrep", "-af", f"session_[0-9_-]*_{pid}"], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if "pgrep" not in line]


def test_node_loss_continues_with_fewer_actors_and_recovers(tmp_path, tiny_config):
    """Two nodes; lose the one with a rollout actor: the other keeps going; add a node back."""
    import ray
    from ray.cluster_utils import Cluster

    if ray.is_initialized():
        ray.shutdown()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 3, "resources": {"learner": 1}})
    thread = result = None
    try:
        worker_node = cluster.add_node(num_cpus=1)
        ray.init(address=cluster.address)
        cluster.wait_for_nodes()
        # A light update schedule: progress after the node loss should measure the actors, not a
        # learner backlog (a learner behind schedule holds the actors back by design).
        cfg = tiny_config(
            tmp_path,
            "rollout.num_workers=2",
            "train.total_env_steps=1000000",  # the test stops it once the restarted actor has weights
            "resources.learner_resources={learner: 1}",
            "train.updates_per_transition=0.05",
        )
        backend = RecordingBackend(cfg.resources)
        thread, result = run_in_thread(cfg, backend)
        wait_for(lambda: env_steps_logged(tmp_path) >= 100, 120, "the first chunks")
        workers = backend.rollouts
        nodes = ray.get([w.actor.node_id.remote() for w in workers])
        remote = [w for w, n in zip(workers, nodes, strict=True) if n == worker_node.node_id]
        assert remote, "SPREAD put no rollout actor on the second node"
        cluster.remove_node(worker_node)
        lost_at = env_steps_logged(tmp_path)
        wait_for(lambda: env_steps_logged(tmp_path) >= lost_at + 150, 180, "progress with fewer actors")
        assert thread.is_alive()
        cluster.add_node(num_cpus=1)
        # The lost actor restarts on the new node and gets the weights while the run goes on (asked
        # before the run ends: at its end the run ends its actors).
        versions: list[int] = []

        def restarted_with_weights() -> bool:
            version = _version(ray, remote[0], versions)
            return version is not None and version >= 0

        wait_for(restarted_with_weights, 180, "the restarted actor to get weights")
        assert thread.is_alive()
        stop_thread(thread, result, timeout=120)
        assert "error" not in result, result.get("error")
        summary = result["summary"]
        assert summary.counters.env_steps > lost_at and summary.worker_restarts >= 1
    finally:
        if thread is not None:
            stop_thread(thread, result)
        ray.shutdown()
        cluster.shutdown()
