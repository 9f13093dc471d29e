"""What a training run counts (``Counters``, saved in every checkpoint) and what it returns
(``RunSummary``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# Counters left out of a checkpoint's counters.json at these values: runs that never use them
# keep the counters they always wrote.
_QUIET: dict[str, Any] = {
    "curriculum_phase": 0,
    "schedule_origin": (0, 0),
    "skipped_updates": 0,
    "replay_rows_lost": 0,
}


@dataclass
class Counters:
    env_steps: int = 0  # control steps, summed over workers
    robot_transitions: int = 0  # rows inserted into replay
    updates: int = 0
    episodes: int = 0
    wall_seconds: float = 0.0  # summed over resumed segments
    curriculum_phase: int = 0  # the phase the success gate has reached (train.curriculum_gate)
    # The update schedule: the ratio it runs at, and the (transitions, updates) where that ratio
    # took over (a resume with a new train.updates_per_transition; 0, 0 otherwise).
    updates_per_transition: float = 0.0
    schedule_origin: tuple[int, int] = (0, 0)
    skipped_updates: int = 0  # updates skipped for a non-finite loss (not in ``updates``)
    # Rows counted in ``robot_transitions`` that no replay shard holds: lost with a shard that
    # died and restarted from its last snapshot (found at the next checkpoint).
    replay_rows_lost: int = 0

    def __post_init__(self) -> None:
        self.schedule_origin = (int(self.schedule_origin[0]), int(self.schedule_origin[1]))  # JSON: a list

    def as_dict(self) -> dict[str, Any]:
        out = dict(self.__dict__)
        for name, quiet in _QUIET.items():
            if out[name] == quiet:
                del out[name]
        return out

    def adopt_ratio(self, ratio: float) -> bool:
        """Run the schedule at ``ratio`` from here on; True if that changed it (a resume with a new
        ``train.updates_per_transition``). Without this the new ratio would apply to every
        transition of the run so far: a lower one would leave the learner idle for hours."""
        changed = self.updates_per_transition != ratio
        if changed:
            self.schedule_origin = (self.robot_transitions, self.updates)
        self.updates_per_transition = ratio
        return changed


@dataclass
class RunSummary:
    run_dir: Path
    counters: Counters
    interrupted: bool = False
    last_metrics: dict[str, float] = field(default_factory=dict)
    worker_chunks: list[int] = field(default_factory=list)  # chunks counted per rollout worker
    worker_restarts: int = 0  # rollout workers seen back from a restart (crash, lost node)
