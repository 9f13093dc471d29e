"""What a training run will hold in memory, estimated before anything is allocated
(``run_dir.check_run_dir`` refuses a run that cannot fit, with the figures).

The replay buffer is allocated whole when a shard starts (``np.zeros``, which the kernel maps
lazily): a capacity too large for the machine does not fail then, but hours later, when the rows
fill the memory and the process is killed.
"""

from __future__ import annotations

from rvop_dist.config import Config
from rvop_dist.types import ACTION_DIM


def replay_row_bytes(cfg: Config) -> int:
    """One replay row: obs and next_obs (obs_dim float32 each), the action (float32), reward and
    done (float32) and the policy version (int64)."""
    return (2 * cfg.env.obs.obs_dim + ACTION_DIM + 2) * 4 + 8


def replay_bytes(cfg: Config) -> int:
    """Every shard's rows, summed."""
    return cfg.replay.capacity * replay_row_bytes(cfg)


def network_bytes(cfg: Config) -> int:
    """The actor and the two critics with their target copies, each weight with its gradient and
    Adam's two moments (the targets have neither): float32, per learner."""
    hidden = list(cfg.sac.network_sizes)
    obs = cfg.env.obs.obs_dim

    def params(sizes: list[int]) -> int:
        return sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))

    actor = params([obs, *hidden, 2 * ACTION_DIM])
    critic = params([obs + ACTION_DIM, *hidden, 1])
    return 4 * (4 * actor + 2 * 4 * critic + 2 * critic)
