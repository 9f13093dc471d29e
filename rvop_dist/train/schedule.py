"""Pure functions of the training counters: warm-up, update-to-data ratio, curriculum.

The driver asks these, so local and distributed runs follow the same schedule.
"""

from __future__ import annotations

import numpy as np

from rvop_dist.config import TrainConfig


def use_random_actions(cfg: TrainConfig, env_steps: int) -> bool:
    """Uniform random actions during the warm-up (docs/reference.md#data-flow-and-curriculum)."""
    return env_steps < cfg.warmup_env_steps


def updates_due(
    cfg: TrainConfig, *, env_steps: int, transitions: int, updates_done: int, origin: tuple[int, int] = (0, 0)
) -> int:
    """Gradient steps to run now so that updates / transitions tracks ``updates_per_transition``.

    Like RLlib's replay ratio and Reverb's samples-per-insert: a pure function of the counters, so
    a resumed run continues on the same schedule. ``origin`` (transitions, updates): where the
    current ratio took over (a resume that changed it); before it the old ratio held.
    """
    if env_steps < cfg.update_after_env_steps:
        return 0
    transitions0, updates0 = origin
    return max(0, int((transitions - transitions0) * cfg.updates_per_transition) - (updates_done - updates0))


def curriculum_phase(cfg: TrainConfig, env_steps: int, gated_phase: int = 0) -> int:
    """Index of the curriculum phase: the one ``env_steps`` after warm-up falls in, or the phase the
    success gate has reached (``gated_phase``, a driver counter), whichever is later."""
    steps = max(0, env_steps - cfg.warmup_env_steps)
    by_steps = next((i for i, p in enumerate(cfg.curriculum) if steps < p.until_env_steps), None)
    last = len(cfg.curriculum) - 1
    return min(max(last if by_steps is None else by_steps, gated_phase), last)


def gate_passed(cfg: TrainConfig, phase_successes: list[float]) -> bool:
    """The success gate: the last ``curriculum_gate_episodes`` episodes of the phase succeed enough."""
    n = cfg.curriculum_gate_episodes
    if cfg.curriculum_gate <= 0 or len(phase_successes) < n:
        return False
    return float(np.mean(phase_successes[-n:])) >= cfg.curriculum_gate


def curriculum_scene(
    cfg: TrainConfig, default_scene: str, env_steps: int, rng: np.random.Generator, gated_phase: int = 0
) -> str:
    """Draw the next episode's scene from the curriculum phase for ``env_steps`` after warm-up."""
    if not cfg.curriculum:
        return default_scene
    phase = cfg.curriculum[curriculum_phase(cfg, env_steps, gated_phase)]
    names = list(phase.scenes)
    probs = np.array([phase.scenes[n] for n in names], dtype=float)
    return names[int(rng.choice(len(names), p=probs / probs.sum()))]
