"""The root of the config tree, ``Config``: one field per top-level section, in the order
``config show`` prints them."""

from __future__ import annotations

from dataclasses import dataclass

from rvop_dist.config.env_sections import EnvConfig
from rvop_dist.config.fields import Section, setting, tree_root
from rvop_dist.config.learning_sections import ReplayConfig, SACConfig, TrainConfig
from rvop_dist.config.run_sections import ResourcesConfig, RolloutConfig, RunConfig
from rvop_dist.config.safety_section import SafetyFilterConfig


@tree_root
@dataclass(frozen=True, slots=True)
class Config(Section):
    """The whole tree; ``rvop-dist config show`` prints it resolved, with this help."""

    env: EnvConfig = setting(factory=EnvConfig)
    sac: SACConfig = setting(factory=SACConfig)
    replay: ReplayConfig = setting(factory=ReplayConfig)
    train: TrainConfig = setting(factory=TrainConfig)
    rollout: RolloutConfig = setting(factory=RolloutConfig)
    resources: ResourcesConfig = setting(factory=ResourcesConfig)
    run: RunConfig = setting(factory=RunConfig)
    safety: SafetyFilterConfig = setting(factory=SafetyFilterConfig)

    @property
    def total_shards(self) -> int:
        """Replay shards in the run: replay.num_shards for each learner of the group."""
        return self.replay.num_shards * self.resources.learners
