"""n-step returns: turns each robot's one-step transitions into n-step ones inside the rollout worker.

Row for step t of a robot: reward = sum_{k<m} gamma^k r_{t+k}, next_obs = obs_{t+m}, where m = n, or
fewer when the robot reaches its goal (terminal: no bootstrap) or the episode is truncated (time-out:
bootstrap from the last next_obs with gamma^m) inside the window.

The learner's target is r + gamma (1 - done) V(s'), so the bootstrap power travels in the existing
``done`` column as ``done = 1 - gamma^(m-1) (1 - terminal)``: 1 on a terminal row, 0 on a full
one-step row, in between otherwise. Batch, wire format, replay and snapshots stay unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class _Pending:
    obs: np.ndarray
    action: np.ndarray
    version: int
    reward: float = 0.0  # discounted sum so far
    steps: int = 0  # rewards summed so far (m)


@dataclass
class NStepAccumulator:
    """Per-robot windows of the last ``n`` transitions; ``add`` returns the rows that are complete."""

    n: int
    gamma: float
    _pending: dict[int, list[_Pending]] = field(default_factory=dict)

    def state_dict(self) -> dict:
        """The open windows (a resumed run completes them as the uninterrupted one would)."""
        return {
            "windows": {
                robot: [
                    {
                        "obs": p.obs,
                        "action": p.action,
                        "version": p.version,
                        "reward": p.reward,
                        "steps": p.steps,
                    }
                    for p in window
                ]
                for robot, window in self._pending.items()
            }
        }

    def load_state_dict(self, state: dict) -> None:
        self._pending = {
            int(robot): [
                _Pending(
                    np.asarray(p["obs"]),
                    np.asarray(p["action"]),
                    int(p["version"]),
                    float(p["reward"]),
                    int(p["steps"]),
                )
                for p in window
            ]
            for robot, window in state["windows"].items()
        }

    def reset(self) -> None:
        """A new episode: windows never span episodes (``add`` flushes them on episode_over)."""
        self._pending.clear()

    def add(
        self,
        robots: np.ndarray,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        version: int,
        *,
        episode_over: bool,
    ) -> list[tuple[np.ndarray, np.ndarray, float, np.ndarray, float, int]]:
        """One control step of the active ``robots`` (rows aligned); returns finished n-step rows.

        Each row: (obs, action, reward, next_obs, done, policy_version), ``done`` as in the module doc.
        """
        out = []
        for j, robot in enumerate(robots.tolist()):
            window = self._pending.setdefault(robot, [])
            window.append(_Pending(obs[j], action[j], version))
            for p in window:
                p.reward += self.gamma**p.steps * float(reward[j])
                p.steps += 1
            term = bool(terminated[j])
            if term or episode_over:
                done = list(window)
                window.clear()
            elif window[0].steps == self.n:
                done = [window.pop(0)]
            else:
                done = []
            for p in done:
                bootstrap = 0.0 if term else self.gamma ** (p.steps - 1)
                out.append((p.obs, p.action, p.reward, next_obs[j], 1.0 - bootstrap, p.version))
        if episode_over:
            self.reset()
        return out
