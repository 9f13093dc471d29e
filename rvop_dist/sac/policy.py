"""InferencePolicy: the actor for rollout workers and evaluation, numpy in and numpy out.

Always on CPU. The caller chooses the thread count (rollout processes call
``torch.set_num_threads(1)``). Exploration noise is drawn from a numpy Generator, so a rollout
is reproducible from its seed regardless of torch's global RNG.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import torch

from rvop_dist.sac.networks import (
    TanhGaussianActor,
    has_goal_features,
    squash_sample,
)
from rvop_dist.types import PolicyWeights


class InferencePolicy:
    """A CPU copy of ``TanhGaussianActor`` that maps observations to actions.

    Args:
        obs_dim, act_dim, hidden_sizes: must match the learner's actor.
        seed: seeds the fallback noise generator used when ``act`` gets ``rng=None``.

    ``version`` is the learner version of the loaded weights (-1 before ``set_weights``: the
    freshly initialised network).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], *, seed: int = 0) -> None:
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.hidden_sizes = tuple(hidden_sizes)
        self.actor = TanhGaussianActor(obs_dim, act_dim, hidden_sizes).eval().requires_grad_(False)
        self.version = -1
        self._rng = np.random.default_rng(seed)

    def set_weights(self, weights: PolicyWeights) -> None:
        """Load actor weights from ``SACLearner.get_weights()``; names and shapes must match exactly."""
        # np.array copies: weights Ray deserialised are read-only, and torch warns on those (the
        # actor is a few thousand numbers, so the copy is free next to a broadcast)
        state = {name: torch.from_numpy(np.array(value)) for name, value in weights.actor_state.items()}
        goal_features = has_goal_features(state, self.obs_dim)
        if goal_features != self.actor.goal_features:  # the input layer is read from the weights
            self.actor = (
                TanhGaussianActor(self.obs_dim, self.act_dim, self.hidden_sizes, goal_features=goal_features)
                .eval()
                .requires_grad_(False)
            )
        self.actor.load_state_dict(state, strict=True)  # copies into our own parameters
        self.version = int(weights.version)

    def act(
        self,
        obs: npt.NDArray[np.floating],
        deterministic: bool = False,
        rng: np.random.Generator | None = None,
        *,
        noise: npt.NDArray[np.floating] | None = None,
    ) -> npt.NDArray[np.float32]:
        """obs (B, obs_dim) -> actions (B, act_dim) float32 in [-1, 1].

        ``deterministic`` gives tanh(mu) (evaluation). Otherwise a = tanh(mu + sigma * eps) with
        eps ~ N(0, I): ``noise`` (B, act_dim) when given, else drawn from ``rng`` (or the policy's
        own seeded generator when None).
        """
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        if not obs.flags.writeable:  # an array Ray deserialised: torch warns on read-only memory
            obs = obs.copy()
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"obs must have shape (B, {self.obs_dim}), got {obs.shape}")
        eps = None
        if not deterministic:
            if noise is None:
                noise = (rng if rng is not None else self._rng).standard_normal((len(obs), self.act_dim))
            eps = torch.from_numpy(np.asarray(noise).astype(np.float32))
        with torch.inference_mode():
            mu, log_std = self.actor.distribution_params(torch.from_numpy(obs))
            action, _ = squash_sample(mu, log_std, eps)
        return action.numpy()
