"""``CurriculumGate`` alone: which episodes it counts, when it moves the phase floor, its state."""

from __future__ import annotations

from rvop_dist.config import load_config
from rvop_dist.train.counters import Counters
from rvop_dist.train.curriculum_gate import CurriculumGate
from rvop_dist.train.rollout import EpisodeStats

EASY, NEXT, LAST = "circle:N=2,r=1.5", "circle:N=2,r=1.4", "circle:N=2,r=1.3"


def train_config(*extra: str):
    phases = ", ".join(
        f"{{until_env_steps: {n}, scenes: {{'{s}': 1}}}}"
        for n, s in ((10**6, EASY), (2 * 10**6, NEXT), (3 * 10**6, LAST))
    )
    overrides = [
        f"train.curriculum=[{phases}]",
        "train.warmup_env_steps=0",
        "train.curriculum_gate_episodes=3",
    ]
    return load_config([], [*overrides, *extra]).train


def episodes(scene: str, *successes: float) -> list[EpisodeStats]:
    return [EpisodeStats(scene, 2, 10, 0.0, s, s, 0.0) for s in successes]


def test_the_floor_moves_one_phase_once_the_watched_phase_passes():
    gate, c = CurriculumGate(train_config("train.curriculum_gate=0.8")), Counters()
    gate.observe(c, episodes(EASY, 1.0, 1.0))
    assert c.curriculum_phase == 0  # two of the three episodes the gate needs
    gate.observe(c, episodes(NEXT, 0.0, 0.0))  # another phase's scene: not counted
    assert gate.successes == [1.0, 1.0]
    gate.observe(c, episodes(EASY, 1.0))
    assert c.curriculum_phase == 1
    gate.observe(c, episodes(EASY, 1.0))  # the next phase's episodes start the count again
    assert gate.phase == 1 and gate.successes == []


def test_a_gate_below_the_threshold_or_off_never_moves_it():
    for gate_setting, success in (("train.curriculum_gate=0.8", 0.5), ("train.curriculum_gate=0", 1.0)):
        gate, c = CurriculumGate(train_config(gate_setting)), Counters()
        gate.observe(c, episodes(EASY, *[success] * 10))
        assert c.curriculum_phase == 0


def test_the_last_phase_has_no_next():
    gate, c = CurriculumGate(train_config("train.curriculum_gate=0.8")), Counters(curriculum_phase=2)
    gate.observe(c, episodes(LAST, 1.0, 1.0, 1.0, 1.0))
    assert c.curriculum_phase == 2 and gate.phase == 2


def test_its_state_round_trips_so_a_resume_counts_on():
    cfg = train_config("train.curriculum_gate=0.8")
    gate, c = CurriculumGate(cfg), Counters()
    gate.observe(c, episodes(EASY, 1.0, 1.0))
    again = CurriculumGate(cfg)
    again.load_state_dict(gate.state_dict())
    again.observe(c, episodes(EASY, 1.0))
    assert c.curriculum_phase == 1
