"""PettingZoo ``ParallelEnv`` adapter, so the env plugs into other multi-agent RL libraries.

Agents are ``robot_0 … robot_{N-1}`` for the scene's robot count. A robot that reached its goal is
terminated and leaves ``agents`` (it stays in the physics as a parked obstacle); at the time limit
every remaining agent is truncated.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from rvop_dist.config import EnvConfig
from rvop_dist.env import MultiRobotEnv


class RVOpParallelEnv(ParallelEnv):
    metadata = {"name": "rvop_multi_robot_v0", "render_modes": []}

    def __init__(self, cfg: EnvConfig | None = None, *, scene: str | None = None) -> None:
        self.env = MultiRobotEnv(cfg or EnvConfig(), scene=scene)
        # The robot count is fixed per scene name; a reset fixes it for this adapter.
        self.env.reset(seed=0)
        self.possible_agents = [f"robot_{i}" for i in range(self.env.num_robots)]
        self.agents: list[str] = []
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        # One space object per agent, made once: PettingZoo wants the same object on every call
        # (so that seeding a space sticks) and separate ones per agent (separate seeds).
        obs_shape, act_shape = (self.env.obs_dim,), (self.env.act_dim,)
        self.observation_spaces = {
            a: spaces.Box(-np.inf, np.inf, shape=obs_shape, dtype=np.float32) for a in self.possible_agents
        }
        self.action_spaces = {
            a: spaces.Box(-1.0, 1.0, shape=act_shape, dtype=np.float32) for a in self.possible_agents
        }

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs = self.env.reset(seed)
        if self.env.num_robots != len(self.possible_agents):
            raise ValueError(f"scene {self.env.scene!r} changed its robot count; use a fixed-size scene")
        self.agents = list(self.possible_agents)
        return {a: obs[i] for i, a in enumerate(self.agents)}, {a: {} for a in self.agents}

    def step(self, actions: dict):
        full = np.zeros((self.env.num_robots, self.env.act_dim), dtype=np.float32)
        for agent, action in actions.items():
            full[self._index[agent]] = action
        result = self.env.step(full)
        out_obs, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        for agent in self.agents:
            i = self._index[agent]
            out_obs[agent] = result.obs[i]
            rewards[agent] = float(result.reward[i])
            terminations[agent] = bool(result.terminated[i])
            truncations[agent] = bool(result.truncated[i])
            infos[agent] = {"collided": bool(result.info.collided[i])}
        self.agents = [a for a in self.agents if not (terminations[a] or truncations[a])]
        return out_obs, rewards, terminations, truncations, infos
