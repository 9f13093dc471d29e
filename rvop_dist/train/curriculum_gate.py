"""The curriculum's success gate (``train.curriculum_gate``): once the episodes of the phase it
watches succeed often enough, the phase floor (``Counters.curriculum_phase``) moves one on, so
the rollout workers draw the next phase's scenes before its step budget says so."""

from __future__ import annotations

import logging
from typing import Any

from rvop_dist.config import TrainConfig
from rvop_dist.train.counters import Counters
from rvop_dist.train.rollout import EpisodeStats
from rvop_dist.train.schedule import curriculum_phase, gate_passed

log = logging.getLogger(__name__)


class CurriculumGate:
    """Counts the success of the current phase's episodes; the driver shows it every chunk's."""

    def __init__(self, train: TrainConfig) -> None:
        self.train = train
        # The phase watched and its episodes' success so far (-1: none watched yet).
        self.phase, self.successes = -1, list[float]()

    def observe(self, counters: Counters, episodes: list[EpisodeStats]) -> None:
        """Count the current phase's episodes; past the gate, move ``counters.curriculum_phase`` on."""
        train = self.train
        if train.curriculum_gate <= 0 or not train.curriculum:
            return
        phase = curriculum_phase(train, counters.env_steps, counters.curriculum_phase)
        if phase != self.phase:  # a new phase (by steps or gate): its own episodes only
            self.phase, self.successes = phase, []
        scenes = train.curriculum[phase].scenes
        self.successes += [e.success_rate for e in episodes if e.scene in scenes]
        if phase < len(train.curriculum) - 1 and gate_passed(train, self.successes):
            steps = counters.env_steps
            log.info("curriculum: phase %d passed the success gate at %d env steps", phase, steps)
            counters.curriculum_phase = phase + 1

    def state_dict(self) -> dict[str, Any]:
        """JSON: the phase watched and its episodes' success, so a resume counts on across the stop."""
        return {"phase": self.phase, "successes": list(self.successes)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.phase = int(state["phase"])
        self.successes = [float(v) for v in state["successes"]]
