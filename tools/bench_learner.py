"""Benchmark SAC learner throughput: gradient updates/s and sampled transitions/s.

For each network preset, batch size and torch thread count, time the learner's loop
(``ReplayBuffer.sample`` + ``SACLearner.update``) and ``sample`` alone. Reports the median over
repeats (and the best repeat, which is robust to other load on a shared machine).
Observations are 180-D (RVOp), actions 2-D.

``--variants`` times other update settings side by side with the default ("today"): the
repeats are interleaved (today, variant, today, variant, ...) so that load drifting over the run
hits every variant alike, and each row gives its median's ratio to today's.

``--learners 1 2`` also times a data-parallel learner group (``rvop_dist/sac/group.py``): N
spawned processes, each with its own filled replay, sampling batch / N rows and taking the
group's step (one gloo all-reduce per update), driven repeat by repeat and interleaved with the
others. Its rows give ``learners``, the group's updates/s (rank 0's clock) and ``group_share``,
the all-reduces' share of an update.

``plain`` is the reference of issue 26: a plain single-file SAC update of the same sizes, written
the way a textbook implementation is (``PlainSAC`` below: twin Q networks, a tanh-Gaussian actor,
automatic alpha, Polyak targets, three default Adams, the actor's loss backpropagated through the
critics), the same maths as ``SACLearner`` without its batched critics, reused observation
features and fused Adam. With ``plain`` among the variants every row also gives its ratio to it
(``x plain``).

    .venv/bin/python tools/bench_learner.py                 # table
    .venv/bin/python tools/bench_learner.py --json out.json # also write the rows as JSON ("-": stdout)
    .venv/bin/python tools/bench_learner.py --device cuda --threads 1
    .venv/bin/python tools/bench_learner.py --presets 2x128 2x256 --batches 128 256 512 --threads 1 \
        --variants today delay2 --repeats 9 --updates 10
    .venv/bin/python tools/bench_learner.py --presets 2x128 2x256 --batches 128 256 512 --threads 1 \
        --variants today plain --repeats 9 --updates 10   # against the plain reference
    .venv/bin/python tools/bench_learner.py --presets 2x128 --learners 1 2 --batches 1024 --threads 1 \
        --json -                                          # one learner against a group of two
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import socket
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from rvop_dist.config import SACConfig
from rvop_dist.sac.learner import SACLearner
from rvop_dist.train.replay import ReplayBuffer
from rvop_dist.types import Batch

OBS_DIM, ACT_DIM = 180, 2
PRESETS = {
    "2x64": (64, 64),
    "2x128": (128, 128),
    "2x256": (256, 256),
    "3x256": (256, 256, 256),
    "2x512": (512, 512),
    "paper 4x1024": (1024,) * 4,
}
# sac.* settings of each variant (delay2 steps the actor half as often, the recipe's setting;
# layernorm adds a LayerNorm after each critic Linear)
VARIANTS: dict[str, dict[str, object]] = {
    "today": {},
    "delay2": {"policy_delay": 2},
    # the L2 screen's LayerNorm arm, alone and on the recipe's delay: what the normalisation costs
    # per update, which the screen's wall clock folds in with the machine's pace
    "layernorm": {"critic_layer_norm": True},
    "layernorm+delay2": {"critic_layer_norm": True, "policy_delay": 2},
    "plain": {},  # PlainSAC, not SACLearner
}


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1])  # no activation after the output layer


class PlainSAC:
    """The reference row: SAC as a single file would write it (Haarnoja et al. 2018, with twin
    critics and automatic alpha), for timing only. Hyper-parameters as ``SACConfig``'s defaults."""

    def __init__(self, cfg: SACConfig, obs_dim: int, act_dim: int, seed: int = 0) -> None:
        torch.manual_seed(seed)
        hidden = list(cfg.hidden_sizes)
        self.actor_trunk = nn.Sequential(_mlp([obs_dim, *hidden]), nn.ReLU())
        self.mu = nn.Linear(hidden[-1], act_dim)
        self.log_std = nn.Linear(hidden[-1], act_dim)
        self.q1, self.q2 = (_mlp([obs_dim + act_dim, *hidden, 1]) for _ in range(2))
        self.q1_target, self.q2_target = (_mlp([obs_dim + act_dim, *hidden, 1]) for _ in range(2))
        self.q1_target.load_state_dict(self.q1.state_dict())
        self.q2_target.load_state_dict(self.q2.state_dict())
        self.log_alpha = torch.tensor(float(np.log(cfg.initial_alpha)), requires_grad=True)
        actor_params = [*self.actor_trunk.parameters(), *self.mu.parameters(), *self.log_std.parameters()]
        self.actor_opt = torch.optim.Adam(actor_params, lr=cfg.lr)
        self.critic_opt = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=cfg.lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr)
        self.gamma, self.tau, self.target_entropy = cfg.gamma, cfg.tau, -float(act_dim)

    def _sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.actor_trunk(obs)
        mu, log_std = self.mu(h), self.log_std(h).clamp(-20.0, 2.0)
        normal = torch.distributions.Normal(mu, log_std.exp())
        u = normal.rsample()
        action = torch.tanh(u)
        log_prob = normal.log_prob(u).sum(-1) - torch.log(1 - action.pow(2) + 1e-6).sum(-1)
        return action, log_prob

    def update(self, batch: Batch) -> None:
        obs, next_obs = torch.from_numpy(batch.obs), torch.from_numpy(batch.next_obs)
        action = torch.from_numpy(batch.action)
        reward, done = torch.from_numpy(batch.reward), torch.from_numpy(batch.done)
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            next_action, next_log_prob = self._sample(next_obs)
            next_sa = torch.cat([next_obs, next_action], -1)
            next_q = torch.min(self.q1_target(next_sa), self.q2_target(next_sa)).squeeze(-1)
            target = reward + self.gamma * (1 - done) * (next_q - alpha * next_log_prob)
        sa = torch.cat([obs, action], -1)
        critic_loss = (self.q1(sa).squeeze(-1) - target).pow(2).mean() + (
            self.q2(sa).squeeze(-1) - target
        ).pow(2).mean()
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()

        new_action, log_prob = self._sample(obs)
        new_sa = torch.cat([obs, new_action], -1)
        q = torch.min(self.q1(new_sa), self.q2(new_sa)).squeeze(-1)
        actor_loss = (alpha * log_prob - q).mean()
        self.actor_opt.zero_grad()
        actor_loss.backward()  # also fills the critics' grads; the next critic step zeroes them
        self.actor_opt.step()

        alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad()
        alpha_loss.backward()
        self.alpha_opt.step()

        with torch.no_grad():
            for net, target_net in ((self.q1, self.q1_target), (self.q2, self.q2_target)):
                for param, target_param in zip(net.parameters(), target_net.parameters(), strict=True):
                    target_param.mul_(1 - self.tau).add_(self.tau * param)


def filled_replay(rows: int, seed: int = 0) -> ReplayBuffer:
    """A replay buffer of random transitions (the numbers do not matter for timing)."""
    rng = np.random.default_rng(seed)
    replay = ReplayBuffer(rows, OBS_DIM, ACT_DIM, seed=seed)
    replay.add(
        Batch(
            obs=rng.standard_normal((rows, OBS_DIM), dtype=np.float32),
            action=rng.uniform(-1, 1, (rows, ACT_DIM)).astype(np.float32),
            reward=rng.standard_normal(rows, dtype=np.float32),
            next_obs=rng.standard_normal((rows, OBS_DIM), dtype=np.float32),
            done=(rng.random(rows) < 0.01).astype(np.float32),
            policy_version=np.zeros(rows, np.int64),
        )
    )
    return replay


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def time_updates(
    learner: SACLearner | PlainSAC, replay: ReplayBuffer, batch: int, updates: int, device: str
) -> float:
    """Seconds per iteration of the learner loop (replay sample + update), over ``updates`` iterations."""
    _sync(device)
    start = time.perf_counter()
    for _ in range(updates):
        learner.update(replay.sample(batch))
    _sync(device)
    return (time.perf_counter() - start) / updates


def _group_member(rank: int, size: int, address: str, setup: dict, pipe: Any) -> None:
    """One learner of a benchmarked group: builds its replay and learner, then times ``k``
    updates on its share of the batch each time the parent sends ``k`` (None: stop)."""
    from rvop_dist.sac.group import LearnerGroup

    torch.set_num_threads(setup["threads"])
    group = LearnerGroup(rank, size, address=address, device=setup["device"])
    try:
        cfg = SACConfig(
            preset="custom", hidden_sizes=setup["hidden"], batch_size=setup["batch"], **setup["settings"]
        )
        learner = SACLearner(
            cfg, obs_dim=OBS_DIM, act_dim=ACT_DIM, device=setup["device"], seed=0, group=group
        )
        replay = filled_replay(setup["replay_rows"], seed=rank)
        share = setup["batch"] // size
        time_updates(learner, replay, share, 2 * setup["warmup"], setup["device"])
        pipe.send("ready")
        while (updates := pipe.recv()) is not None:
            reduced = group.reduce_seconds
            per_update = time_updates(learner, replay, share, updates, setup["device"])
            pipe.send((per_update, (group.reduce_seconds - reduced) / updates))
    finally:
        group.close()


class GroupBench:
    """``size`` spawned learner processes (a LearnerGroup on localhost), timed repeat by repeat."""

    def __init__(self, size: int, setup: dict) -> None:
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            address = f"127.0.0.1:{probe.getsockname()[1]}"
        ctx = mp.get_context("spawn")
        self.pipes, self.procs = [], []
        for rank in range(size):
            mine, theirs = ctx.Pipe()
            proc = ctx.Process(target=_group_member, args=(rank, size, address, setup, theirs), daemon=True)
            proc.start()
            self.pipes.append(mine)
            self.procs.append(proc)
        for pipe in self.pipes:
            if pipe.recv() != "ready":
                raise RuntimeError("a group member did not start")

    def repeat(self, updates: int) -> tuple[float, float]:
        """(seconds per update on rank 0's clock, all-reduce seconds per update on rank 0)."""
        for pipe in self.pipes:
            pipe.send(updates)
        answers = [pipe.recv() for pipe in self.pipes]
        return answers[0]

    def close(self) -> None:
        for pipe in self.pipes:
            pipe.send(None)
        for proc in self.procs:
            proc.join(timeout=30)


def time_sample(replay: ReplayBuffer, batch: int, n: int = 20) -> float:
    """Seconds per ``replay.sample(batch)``."""
    start = time.perf_counter()
    for _ in range(n):
        replay.sample(batch)
    return (time.perf_counter() - start) / n


def bench_one(
    name: str,
    hidden: tuple[int, ...],
    batch: int,
    threads: int,
    *,
    repeats: int,
    updates: int,
    warmup: int,
    replay: ReplayBuffer,
    device: str,
    variants: tuple[str, ...] = ("today",),
    learners: tuple[int, ...] = (1,),
) -> list[dict]:
    """One table row per variant and learner count: medians (and best, robust to a shared
    machine) over ``repeats``, interleaved."""
    torch.set_num_threads(threads)
    runs: dict[tuple[str, int], SACLearner | PlainSAC | GroupBench] = {}
    for variant in variants:
        cfg = SACConfig(preset="custom", hidden_sizes=hidden, batch_size=batch, **VARIANTS[variant])  # type: ignore[arg-type]
        for n in learners:
            if n > 1:
                if variant == "plain":
                    raise SystemExit("--variants plain runs as one learner only")
                setup = {
                    "threads": threads,
                    "device": device,
                    "hidden": hidden,
                    "batch": batch,
                    "settings": VARIANTS[variant],
                    "replay_rows": len(replay),
                    "warmup": warmup,
                }
                runs[variant, n] = GroupBench(n, setup)
                continue
            if variant == "plain":
                if device != "cpu":
                    raise SystemExit("--variants plain: the plain reference runs on the CPU only")
                learner: SACLearner | PlainSAC = PlainSAC(cfg, obs_dim=OBS_DIM, act_dim=ACT_DIM, seed=0)
            else:
                learner = SACLearner(cfg, obs_dim=OBS_DIM, act_dim=ACT_DIM, device=device, seed=0)
            # allocator and Adam state; an even count keeps policy_delay 2 in phase
            time_updates(learner, replay, batch, 2 * warmup, device)
            runs[variant, 1] = learner
    loops: dict[tuple[str, int], list[float]] = {key: [] for key in runs}
    shares: dict[tuple[str, int], list[float]] = {key: [] for key in runs}
    try:
        for _ in range(repeats):
            for key, run in runs.items():  # interleaved: slow drift of the machine's load hits all alike
                if isinstance(run, GroupBench):
                    per_update, reduce_s = run.repeat(updates)
                    loops[key].append(per_update)
                    shares[key].append(reduce_s / per_update)
                else:
                    loops[key].append(time_updates(run, replay, batch, updates, device))
    finally:
        for run in runs.values():
            if isinstance(run, GroupBench):
                run.close()
    sample_s = statistics.median(time_sample(replay, batch) for _ in range(repeats))
    first = next(iter(runs))
    reference = statistics.median(loops[first])
    plain = statistics.median(loops["plain", 1]) if ("plain", 1) in loops else None
    rows = []
    for (variant, n), times in loops.items():
        per_step = statistics.median(times)
        rows.append(
            {
                "preset": name,
                "variant": variant,
                "settings": VARIANTS[variant],
                "hidden": list(hidden),
                "batch": batch,
                "threads": threads,
                "learners": n,
                "device": device,
                "updates_per_s": 1.0 / per_step,  # sample + update, the learner's real loop
                "ratio": reference / per_step,  # updates/s over the first row's (today's, one learner)
                "vs_plain": None if plain is None else plain / per_step,  # over the plain reference's
                "transitions_per_s": batch / per_step,
                "best_updates_per_s": 1.0 / min(times),
                "group_share": statistics.median(shares[variant, n]) if n > 1 else 0.0,
                "update_ms": 1e3 * (per_step - sample_s),
                "sample_ms": 1e3 * sample_s,
                "repeats": repeats,
                "updates_per_repeat": updates,
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=list(PRESETS))
    parser.add_argument("--batches", nargs="+", type=int, default=[256, 1024])
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--repeats", type=int, default=3, help="repeats for the small presets")
    parser.add_argument("--updates", type=int, default=5, help="updates per repeat for the small presets")
    parser.add_argument("--paper-repeats", type=int, default=2)
    parser.add_argument("--paper-updates", type=int, default=1)
    parser.add_argument("--replay-rows", type=int, default=50_000)
    parser.add_argument(
        "--learners", nargs="+", type=int, default=[1], help="learner group sizes to time side by side"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--variants",
        nargs="+",
        default=["today"],
        choices=list(VARIANTS),
        help="update paths to time side by side; ratios are to the first (put today first)",
    )
    parser.add_argument(
        "--json", nargs="?", const="-", default=None, help="also write the rows as JSON to PATH ('-': stdout)"
    )
    args = parser.parse_args(argv)

    replay = filled_replay(args.replay_rows)
    rows = []
    for name in args.presets:
        paper = name.startswith("paper")
        for threads in args.threads:
            for batch in args.batches:
                batch_rows = bench_one(
                    name,
                    PRESETS[name],
                    batch,
                    threads,
                    repeats=args.paper_repeats if paper else args.repeats,
                    updates=args.paper_updates if paper else args.updates,
                    warmup=1 if paper else 2,
                    replay=replay,
                    device=args.device,
                    variants=tuple(args.variants),
                    learners=tuple(args.learners),
                )
                rows += batch_rows
                for row in batch_rows:
                    print(
                        f"{name:>13} | {row['variant']:>27} | threads {threads} | learners {row['learners']} "
                        f"| batch {batch:5d} "
                        f"| {row['updates_per_s']:7.2f} upd/s (best {row['best_updates_per_s']:7.2f}) "
                        f"| x{row['ratio']:.3f}"
                        + ("" if row["vs_plain"] is None else f" (x{row['vs_plain']:.2f} plain)")
                        + f" | {row['transitions_per_s']:8.0f} trans/s "
                        f"| update {row['update_ms']:8.1f} ms | sample {row['sample_ms']:5.2f} ms"
                        + (f" | all-reduce {100 * row['group_share']:.1f} %" if row["learners"] > 1 else ""),
                        file=sys.stderr if args.json == "-" else sys.stdout,
                        flush=True,
                    )
    if args.json == "-":
        json.dump(rows, sys.stdout, indent=1)
    elif args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
