"""PettingZoo ``ParallelEnv`` adapter, so the env plugs into other multi-agent RL libraries.

Agents are ``robot_0 … robot_{N-1}`` for the scene's robot count. A robot that reached its goal is
terminated and leaves ``agents`` (it stays in the physics as a parked obstacle); at the time limit
every remaining agent is truncated.

``reset(seed=s)`` fixes the layout and so the whole episode (the physics is deterministic);
``reset()`` without a seed draws the next layout from the generator seeded last (seed 0 at
construction). ``render_mode="rgb_array"`` makes ``render()`` return the current state as an
(H, W, 3) uint8 frame drawn by ``rvop_dist/eval/render.py`` (the ``rvop-dist render`` pictures).
``SafetyFilterWrapper(env)`` passes the actions through the safety filter (``rvop_dist.safety``),
as ``rvop-dist eval --safety-filter`` does.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.logger import warn
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from rvop_dist.config import EnvConfig
from rvop_dist.env import MultiRobotEnv
from rvop_dist.safety import SafetyConfig
from rvop_dist.safety_env import filter_env_actions


class RVOpParallelEnv(ParallelEnv):
    metadata: dict[str, Any] = {
        "name": "rvop_multi_robot_v0",
        "render_modes": ["rgb_array"],
        "is_parallelizable": True,
    }

    def __init__(
        self, cfg: EnvConfig | None = None, *, scene: str | None = None, render_mode: str | None = None
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r}: expected None or one of {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self.env = MultiRobotEnv(cfg or EnvConfig(), scene=scene)
        # frames are one control period apart: video writers play them in real time
        self.metadata = {**type(self).metadata, "render_fps": self.env.cfg.control.hz}
        # The robot count is fixed per scene name; a reset fixes it for this adapter.
        self.env.reset(seed=0)
        self.possible_agents = [f"robot_{i}" for i in range(self.env.num_robots)]
        self.agents: list[str] = []
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        # one space object per agent, so seeding ``action_space(a)`` sticks (PettingZoo's seed test)
        obs_box = (-np.inf, np.inf, (self.env.obs_dim,), np.float32)
        self._observation_spaces = {a: spaces.Box(*obs_box) for a in self.possible_agents}
        self._action_spaces = {
            a: spaces.Box(-1.0, 1.0, (self.env.act_dim,), np.float32) for a in self.possible_agents
        }
        self._history: dict[str, Any] = {}

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs = self.env.reset(seed)
        if self.env.num_robots != len(self.possible_agents):
            raise ValueError(f"scene {self.env.scene!r} changed its robot count; use a fixed-size scene")
        self.agents = list(self.possible_agents)
        self._history = {
            "positions": [],
            "velocities": [],
            "headings": [],
            "collided": [],
            "reached_step": np.full(self.env.num_robots, -1, dtype=np.int64),
        }
        self._record_state()
        return {a: obs[i] for i, a in enumerate(self.agents)}, {a: {} for a in self.agents}

    def step(self, actions: dict):
        result = self.env.step(self.actions_array(actions))
        self._record_state(result.info.collided, result.info.just_reached)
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

    def actions_array(self, actions: Mapping[str, Any]) -> npt.NDArray[np.float64]:
        """The live agents' actions as the env's (N, act_dim) commands, checked first: every agent
        in ``agents`` has one, no other agent does, and each is a finite vector of the action
        space's shape (no broadcasting). Robots that are done get 0 (they are parked). float64: a
        safety-filtered action (``SafetyFilterWrapper``) is not rounded to float32."""
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions: expected a dict {{agent: action}}, got {type(actions).__name__}")
        names = set(actions)
        unknown = sorted(str(a) for a in names - set(self.possible_agents))
        if unknown:
            raise ValueError(
                f"actions for unknown agent(s) {unknown}: the agents are {self.possible_agents[0]} "
                f"... {self.possible_agents[-1]}"
            )
        done = sorted(names - set(self.agents), key=self._index.__getitem__)
        if done:
            raise ValueError(
                f"actions for agent(s) {done} that are done (terminated or truncated at an "
                "earlier step): pass actions only for env.agents"
            )
        missing = [a for a in self.agents if a not in names]
        if missing:
            raise ValueError(f"no action for agent(s) {missing}: every agent in env.agents needs one")
        full = np.zeros((self.env.num_robots, self.env.act_dim), dtype=np.float64)
        for agent, action in actions.items():
            try:
                value = np.asarray(action, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(
                    f"action of {agent}: expected {self.env.act_dim} numbers, got {action!r}"
                ) from None
            if value.shape != (self.env.act_dim,):
                raise ValueError(
                    f"action of {agent}: expected shape ({self.env.act_dim},), got {value.shape}"
                )
            if not np.isfinite(value).all():
                raise ValueError(f"action of {agent}: {value.tolist()} is not finite (NaN or inf)")
            full[self._index[agent]] = value
        return full

    def render(self) -> npt.NDArray[np.uint8] | None:
        """The current state as an RGB frame (H, W, 3) uint8 with 3 s trails; None without a render mode."""
        if self.render_mode is None:
            warn("RVOpParallelEnv.render() without a render_mode; pass render_mode='rgb_array'")
            return None
        if not self._history:
            raise RuntimeError("call reset() before render()")
        from rvop_dist.eval.episodes import Trajectory  # lazy: matplotlib only when rendering
        from rvop_dist.eval.metrics import EpisodeRecord
        from rvop_dist.eval.render import render_frames

        env, h = self.env, self._history
        assert env.layout is not None, "render() before reset()"
        record = EpisodeRecord(
            positions=np.asarray(h["positions"]),
            velocities=np.asarray(h["velocities"]),
            collided=np.asarray(h["collided"], dtype=bool).reshape(-1, env.num_robots),
            reached_step=h["reached_step"].copy(),
            goals=env.goals.copy(),
            dt=1.0 / env.cfg.control.hz,
            max_speed=env.cfg.robot.max_speed,
            time_limit_steps=env.cfg.max_steps,
            obstacles=env.layout.obstacles,
        )
        trajectory = Trajectory(record=record, headings=np.asarray(h["headings"]), layout=env.layout)
        return render_frames(
            trajectory, robot_radius=env.cfg.robot.radius, steps=[record.num_steps], title=env.scene
        )[0]

    def close(self) -> None:
        self._history = {}

    def _record_state(
        self, collided: np.ndarray | None = None, just_reached: np.ndarray | None = None
    ) -> None:
        """Keep the trajectory so far (a few floats per robot and step) for ``render``."""
        if self.render_mode is None:
            return
        h, sim = self._history, self.env.sim
        h["positions"].append(sim.positions.copy())
        h["velocities"].append(sim.velocities.copy())
        h["headings"].append(sim.headings.copy())
        if collided is not None:
            h["collided"].append(collided.copy())
            h["reached_step"][just_reached] = len(h["positions"]) - 1


class SafetyFilterWrapper(BaseParallelWrapper):
    """``RVOpParallelEnv`` whose actions go through the safety filter before the physics, with what
    each robot senses (``rvop_dist.safety_env.filter_env_actions``, the evaluation filter);
    ``infos[agent]["safety_changed"]`` says whether it changed that agent's action. The actions
    are checked as ``RVOpParallelEnv.step`` checks them, before the filter sees them."""

    def __init__(self, env: RVOpParallelEnv, settings: SafetyConfig | None = None) -> None:
        super().__init__(env)
        self.settings = settings or SafetyConfig()

    def step(self, actions: dict):
        base = self.env.unwrapped
        assert isinstance(base, RVOpParallelEnv)
        filtered, out = filter_env_actions(base.env, base.actions_array(actions), self.settings)
        result = self.env.step({agent: filtered[base._index[agent]] for agent in base.agents})
        for agent, info in result[4].items():
            info["safety_changed"] = bool(out.changed[base._index[agent]])
        return result
