"""SACLearner: owns the networks, target critics, optimisers and temperature (docs/reference.md#sac-update).

Plain torch, no Ray: ``actors.py`` wraps it. Batches come in as numpy (``types.Batch``) and
weights go out as numpy (``types.PolicyWeights``); tensors live only inside.
"""

from __future__ import annotations

import copy
import logging
import math
from typing import Any

import torch
from torch import nn

from rvop_dist.config import SACConfig
from rvop_dist.sac import losses
from rvop_dist.sac.group import LearnerGroup
from rvop_dist.sac.networks import TanhGaussianActor, TwinQCritic
from rvop_dist.types import Batch, PolicyWeights

log = logging.getLogger(__name__)

STATE_FORMAT = "rvop-sac-learner-v1"
OBS_MIN_STD = 0.1  # floor of the running standard deviation: at most 10x amplification of a feature


class NonFiniteLossError(RuntimeError):
    """Raised after ``SACConfig.max_nonfinite_in_a_row`` consecutive updates with a NaN/inf loss."""


def lr_factor(schedule: str, progress: float, final_fraction: float) -> float:
    """Multiplier on the base learning rate at ``progress`` (0 at the start, 1 at the end).

    "constant": 1. "linear": from 1 at progress 0 down to ``final_fraction`` at 1, then held there.
    """
    if schedule == "constant":
        return 1.0
    if schedule == "linear":
        return 1.0 - (1.0 - final_fraction) * min(max(progress, 0.0), 1.0)
    raise ValueError(f"unknown lr_schedule {schedule!r}")


def _merge_moments(parts: list[torch.Tensor]) -> tuple[float, torch.Tensor, torch.Tensor]:
    """(count, mean, M2) of the union of samples given as [count, mean..., M2...] rows (Chan et al.)."""
    dim = (len(parts[0]) - 1) // 2
    n, mean, m2 = 0.0, torch.zeros(dim, dtype=torch.float64), torch.zeros(dim, dtype=torch.float64)
    for part in parts:
        k, part_mean, part_m2 = float(part[0]), part[1 : 1 + dim], part[1 + dim :]
        total = n + k
        delta = part_mean - mean
        mean = mean + delta * (k / total)
        m2 = m2 + part_m2 + delta**2 * (n * k / total)
        n = total
    return n, mean, m2


class SACLearner:
    """Soft actor-critic with twin critics, Polyak targets and a learned temperature.

    Args:
        cfg: the ``sac`` config section (network preset, gamma, tau, learning rates, ...).
        obs_dim, act_dim: observation (180 for RVOp) and action (2) sizes.
        device: torch device for the networks ("cpu" or "cuda").
        seed: seeds network initialisation and the policy noise (own generator; torch's
            global RNG is left alone).
        total_updates: length of the linear LR schedule in gradient updates, for a caller that
            does not set ``progress`` (the training loop sets it from the env steps, so the
            schedule ends where the run does).
        group: this learner's place in a data-parallel group (``sac/group.py``): each update
            then takes its share of the batch, and every learner of the group, built with the
            same seed, applies the same step. None: a learner on its own.
    """

    def __init__(
        self,
        cfg: SACConfig,
        *,
        obs_dim: int,
        act_dim: int,
        device: str | torch.device = "cpu",
        seed: int = 0,
        total_updates: int | None = None,
        group: LearnerGroup | None = None,
    ) -> None:
        self.cfg = cfg
        self.group = group
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.device = torch.device(device)
        self.total_updates = total_updates
        self.progress: float | None = None  # where the LR schedule stands, when the caller knows
        lr_factor(cfg.lr_schedule, 0.0, cfg.lr_final_fraction)  # an unknown schedule fails here
        self.target_entropy = float(cfg.target_entropy if cfg.target_entropy is not None else -act_dim)

        hidden = tuple(cfg.network_sizes)
        with torch.random.fork_rng(devices=[]):  # deterministic init without touching the global RNG
            torch.manual_seed(seed)
            self.actor = TanhGaussianActor(obs_dim, act_dim, hidden, goal_features=cfg.goal_features).to(
                self.device
            )
            self.critic = TwinQCritic(
                obs_dim,
                act_dim,
                hidden,
                layer_norm=cfg.critic_layer_norm,
                goal_features=cfg.goal_features,
            ).to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(cfg.initial_alpha), device=self.device, requires_grad=True)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed + 1)

        # one fused Adam kernel per optimiser (CPU and CUDA), not torch's per-parameter loop
        lr, alpha_lr = cfg.lr, cfg.alpha_lr
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=lr, fused=True)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=alpha_lr, fused=True)
        self._base_lrs = [(self.actor_opt, lr), (self.critic_opt, lr), (self.alpha_opt, alpha_lr)]

        # running observation statistics (cfg.obs_norm "running"): count, mean, sum of squared deviations
        self.obs_count = torch.zeros((), dtype=torch.float64)
        self.obs_mean = torch.zeros(obs_dim, dtype=torch.float64)
        self.obs_m2 = torch.zeros(obs_dim, dtype=torch.float64)

        self.version = 0  # applied updates; stamps the weights handed to rollout workers
        self.nonfinite_skipped = 0
        self.nonfinite_in_a_row = 0
        # sac.policy_delay > 1: the last actor step's (actor loss, alpha loss, entropy, actor grad
        # norm), reported again on critic-only updates so the loop's per-update averages stay
        # averages of real values; None before the first actor step (the keys are then left out).
        self._last_actor_stats: list[float | None] = [None] * 4

    # ------------------------------------------------------------------ update

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())

    def _to_tensors(self, batch: Batch) -> dict[str, torch.Tensor]:
        names = ("obs", "action", "reward", "next_obs", "done")
        return {n: torch.as_tensor(getattr(batch, n), dtype=torch.float32).to(self.device) for n in names}

    def _noise(self, rows: int) -> torch.Tensor:
        """The policy noise for ``rows`` rows. In a group every learner draws the whole batch's
        noise from the stream they share and keeps its own rows, so the group's noise is the one
        a single learner would draw for the whole batch."""
        size, rank = (1, 0) if self.group is None else (self.group.size, self.group.rank)
        noise = torch.randn((rows * size, self.act_dim), generator=self.generator, device=self.device)
        return noise[rank * rows : (rank + 1) * rows]

    def _average_over_group(
        self, modules: tuple[nn.Module | torch.Tensor, ...], values: list[torch.Tensor]
    ) -> list[torch.Tensor]:
        """In a group: the gradients of ``modules`` and the statistics ``values`` averaged over
        every learner (one all-reduce). Alone: ``values`` as they are."""
        if self.group is None:
            return values
        params = [p for m in modules for p in ([m] if isinstance(m, torch.Tensor) else m.parameters())]
        grads = [p.grad for p in params if p.grad is not None]
        return list(self.group.average(grads, torch.stack([v.detach() for v in values])).unbind())

    def _set_learning_rates(self) -> float:
        progress = self.progress
        if progress is None and self.cfg.lr_schedule != "constant":
            if not self.total_updates or self.total_updates <= 0:
                raise ValueError("lr_schedule 'linear' needs total_updates > 0 or a progress")
            progress = self.version / self.total_updates
        factor = lr_factor(self.cfg.lr_schedule, progress or 0.0, self.cfg.lr_final_fraction)
        for opt, base in self._base_lrs:
            for group in opt.param_groups:
                group["lr"] = base * factor
        return factor

    def _critic_loss(
        self, t: dict[str, torch.Tensor], alpha: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Twin-critic loss against the soft Bellman target; returns (loss, q1)."""
        with torch.no_grad():
            next_action, next_log_prob = self.actor(t["next_obs"], noise=self._noise(len(t["next_obs"])))
            next_q1, next_q2 = self.critic_target(t["next_obs"], next_action)
            target = losses.critic_target(
                t["reward"], t["done"], next_q1, next_q2, next_log_prob, alpha, self.cfg.gamma
            )
        # kept in t for the actor step, which evaluates the critics on the same observations
        t["obs_features"] = self.critic.obs_features(t["obs"])
        q1, q2 = self.critic.from_obs_features(t["obs_features"], t["action"])
        return losses.critic_loss(q1, q2, target), q1

    def update(self, *batches: Batch) -> dict[str, float]:
        """One gradient step on the concatenation of ``batches`` (e.g. one per replay shard).

        All three losses are computed and back-propagated before any optimiser steps, so a
        non-finite loss can skip the whole update with no parameter change. Consequently the actor
        step uses the critics from before this step's critic update (Spinning Up's order uses the
        updated ones; the difference is one step of a slowly moving critic).

        Returns metrics: losses/critic, losses/actor, losses/alpha, alpha, entropy (-mean log pi),
        q/mean, lr_factor, skipped_nonfinite (total so far), version; grad_norm/critic and
        grad_norm/actor (before clipping) with cfg.grad_clip. A skipped update returns only
        alpha, lr_factor, skipped_nonfinite and version. With cfg.policy_delay k > 1 only every
        k-th update steps the actor and alpha; the others step the critics and targets and repeat
        the last actor step's losses/actor, losses/alpha, entropy and grad_norm/actor.
        """
        if not batches:
            raise ValueError("update() needs at least one batch")
        batch = batches[0] if len(batches) == 1 else Batch.concat(list(batches))
        t = self._to_tensors(batch)
        cfg = self.cfg
        if cfg.obs_norm == "running":
            self._update_obs_stats(t["obs"])
        if cfg.reward_scale != 1.0:
            t["reward"] = t["reward"] * cfg.reward_scale
        factor = self._set_learning_rates()
        alpha = self.log_alpha.detach().exp()

        critic_loss, q1 = self._critic_loss(t, alpha)
        # sac.policy_delay = k (TD3): the actor and alpha step only when this update's version is a
        # multiple of k; otherwise their forward and backward passes are skipped, which is the saving.
        # k = 1 runs exactly the code below in today's order, so it is bit-identical to before.
        if (self.version + 1) % cfg.policy_delay != 0:
            return self._critic_only_step(critic_loss, q1, factor)

        self.critic.requires_grad_(False)  # the actor's gradient must not reach the critics
        try:
            new_action, log_prob = self.actor(t["obs"], noise=self._noise(len(t["obs"])))
            # the critic loss's observation features, detached: a constant for the actor's gradient
            q1_pi, q2_pi = self.critic.from_obs_features(t["obs_features"].detach(), new_action)
            actor_loss = losses.actor_loss(log_prob, q1_pi, q2_pi, alpha)
        finally:
            self.critic.requires_grad_(True)
        alpha_loss = losses.alpha_loss(self.log_alpha, log_prob, self.target_entropy)

        for opt in (self.critic_opt, self.actor_opt, self.alpha_opt):
            opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        actor_loss.backward()
        alpha_loss.backward()
        losses_now = self._average_over_group(
            (self.critic, self.actor, self.log_alpha),
            [critic_loss, actor_loss, alpha_loss, -log_prob.detach().mean(), q1.detach().mean()],
        )
        grad_norms = self._clip_gradients()

        stats = torch.stack([v.detach() for v in losses_now] + grad_norms).tolist()  # one device sync
        if not all(math.isfinite(v) for v in stats):
            return self._skip(stats, factor)

        self.critic_opt.step()
        self.actor_opt.step()
        self.alpha_opt.step()
        self._last_actor_stats = [*stats[1:4], stats[6] if len(stats) > 5 else None]
        losses.polyak_update(self.critic_target, self.critic, self.cfg.tau)
        self.version += 1
        self.nonfinite_in_a_row = 0
        return self._metrics(stats, factor)

    def _critic_only_step(
        self, critic_loss: torch.Tensor, q1: torch.Tensor, factor: float
    ) -> dict[str, float]:
        """The critic half of ``update`` (sac.policy_delay > 1): step the critics and the targets."""
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        losses_now = self._average_over_group((self.critic,), [critic_loss, q1.detach().mean()])
        grad_norms = []
        if self.cfg.grad_clip is not None:
            grad_norms = [nn.utils.clip_grad_norm_(self.critic.parameters(), self.cfg.grad_clip)]
        raw = torch.stack([v.detach() for v in losses_now] + grad_norms).tolist()
        actor_loss, alpha_loss, entropy, actor_grad_norm = self._last_actor_stats
        stats: list[float | None] = [raw[0], actor_loss, alpha_loss, entropy, raw[1]]
        if grad_norms:
            stats += [raw[2], actor_grad_norm]
        if not all(math.isfinite(v) for v in raw):
            return self._skip(stats, factor)
        self.critic_opt.step()
        losses.polyak_update(self.critic_target, self.critic, self.cfg.tau)
        self.version += 1
        self.nonfinite_in_a_row = 0
        return self._metrics(stats, factor)

    @torch.no_grad()
    def _update_obs_stats(self, obs: torch.Tensor) -> None:
        """Merge the batch into the running mean/variance (Chan et al.) and set every normaliser.

        The statistics are over sampled rows, i.e. the replay distribution the networks train on.
        A dimension that barely varies (empty entity slots) is scaled by at most 1 / OBS_MIN_STD.
        """
        x = obs.detach().to("cpu", torch.float64)
        n = float(len(x))
        batch_mean = x.mean(0)
        batch_m2 = ((x - batch_mean) ** 2).sum(0)
        if self.group is not None:  # the whole batch's statistics: every share's, merged in rank order
            n, batch_mean, batch_m2 = _merge_moments(
                self.group.gather(torch.cat([torch.tensor([n], dtype=torch.float64), batch_mean, batch_m2]))
            )
        total = self.obs_count + n
        delta = batch_mean - self.obs_mean
        self.obs_mean += delta * (n / total)
        self.obs_m2 += batch_m2 + delta**2 * (self.obs_count * n / total)
        self.obs_count = total
        std = (self.obs_m2 / total).sqrt().clamp_min(OBS_MIN_STD)
        shift, scale = self.obs_mean.float().to(self.device), (1.0 / std).float().to(self.device)
        for module in (self.actor, self.critic, self.critic_target):
            module.normalizer.set(shift, scale)

    def _clip_gradients(self) -> list[torch.Tensor]:
        """Clip actor and critic gradients to cfg.grad_clip (global L2 norm); return the norms."""
        if self.cfg.grad_clip is None:
            return []
        return [
            nn.utils.clip_grad_norm_(module.parameters(), self.cfg.grad_clip)
            for module in (self.critic, self.actor)
        ]

    def _metrics(self, stats: list[float | None] | None, factor: float) -> dict[str, float]:
        """Loss statistics (omitted for a skipped update, so averages stay finite) and counters."""
        metrics = {
            "alpha": self.alpha,
            "lr_factor": factor,
            "skipped_nonfinite": float(self.nonfinite_skipped),
            "version": float(self.version),
        }
        if stats is not None:
            # the grad norms are there only with cfg.grad_clip; None: an actor statistic before the
            # first actor step (sac.policy_delay > 1)
            names: tuple[str, ...] = ("losses/critic", "losses/actor", "losses/alpha", "entropy", "q/mean")
            names += ("grad_norm/critic", "grad_norm/actor")
            metrics.update((k, v) for k, v in zip(names, stats, strict=False) if v is not None)
        return metrics

    def _skip(self, stats: list[float | None], factor: float) -> dict[str, float]:
        for opt in (self.critic_opt, self.actor_opt, self.alpha_opt):
            opt.zero_grad(set_to_none=True)
        self.nonfinite_skipped += 1
        self.nonfinite_in_a_row += 1
        log.warning(
            "skipped SAC update with a non-finite loss or gradient (%d in a row, %d total): critic %s, "
            "actor %s, alpha %s",
            self.nonfinite_in_a_row,
            self.nonfinite_skipped,
            *stats[:3],
        )
        if self.nonfinite_in_a_row >= self.cfg.max_nonfinite_in_a_row:
            raise NonFiniteLossError(
                f"{self.nonfinite_in_a_row} SAC updates in a row had a non-finite loss or gradient "
                f"(critic {stats[0]}, actor {stats[1]}, alpha {stats[2]}; {self.nonfinite_skipped} skipped "
                f"in total, at version {self.version}). Check the batch for NaN/inf observations or "
                "rewards, or lower sac.lr / set sac.grad_clip."
            )
        return self._metrics(None, factor)

    # ------------------------------------------------------------------ weights and state

    def get_weights(self) -> PolicyWeights:
        """The actor's current weights as CPU numpy copies, stamped with ``version``."""
        state = {k: v.detach().cpu().numpy().copy() for k, v in self.actor.state_dict().items()}
        return PolicyWeights(version=self.version, actor_state=state)

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-for-bit: networks, targets, optimisers, log alpha,
        the noise generator and counters. Only tensors and primitive containers, so
        ``torch.load(path, weights_only=True)`` can read it. Like ``nn.Module.state_dict`` the
        tensors are the live ones: save (or deep-copy) it before the next ``update``."""
        return {
            "format": STATE_FORMAT,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "hidden_sizes": list(self.cfg.network_sizes),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "generator": self.generator.get_state(),
            "obs_stats": {
                "count": self.obs_count.clone(),
                "mean": self.obs_mean.clone(),
                "m2": self.obs_m2.clone(),
            },
            "version": self.version,
            "nonfinite_skipped": self.nonfinite_skipped,
            "nonfinite_in_a_row": self.nonfinite_in_a_row,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict()``; raises ValueError if it is for other network sizes."""
        if state.get("format") != STATE_FORMAT:
            raise ValueError(
                f"not a SAC learner state (format {state.get('format')!r}, want {STATE_FORMAT!r})"
            )
        mine = (self.obs_dim, self.act_dim, list(self.cfg.network_sizes))
        theirs = (state["obs_dim"], state["act_dim"], list(state["hidden_sizes"]))
        if mine != theirs:
            raise ValueError(
                f"learner state is for (obs_dim, act_dim, hidden) {theirs}, this learner is {mine}"
            )
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        stats = state["obs_stats"]
        self.obs_count = stats["count"].clone()
        self.obs_mean.copy_(stats["mean"])
        self.obs_m2.copy_(stats["m2"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])
        self.generator.set_state(state["generator"])
        self.version = int(state["version"])
        self.nonfinite_skipped = int(state["nonfinite_skipped"])
        self.nonfinite_in_a_row = int(state["nonfinite_in_a_row"])
