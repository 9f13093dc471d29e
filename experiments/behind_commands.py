"""How far a moving robot travels on under commands behind it, against a stop (section 10 of
docs/research/filter-dynamics.md).

One robot drives 1 s at 0.35 m/s along +x through the real control law and MuJoCo physics, then
gets one body-frame command for 1 s (re-sent every 40 ms control period). The controller turns
toward a command at heading error / 0.5 s with the turn taking priority under the wheel limit, so a
command behind the robot saturates the turn and leaves little of the reverse: the robot spins
rather than brakes. Printed: the speed along the heading after 0.04-0.4 s and the distance
travelled along +x in 0.4 s and 1 s.

    python experiments/behind_commands.py
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rvop_dist.config import EnvConfig
from rvop_dist.eval.policies import PolicySpec, eval_config
from rvop_dist.layout import Obstacles, SceneLayout
from rvop_dist.sim.simulator import Simulator

COMMANDS: dict[str, Callable[[int], tuple[float, float]]] = {
    "stop (0, 0)": lambda k: (0.0, 0.0),
    "keep going (0.35, 0)": lambda k: (0.35, 0.0),
    "behind, side flipping each step": lambda k: (-1.0, 0.07 * (-1) ** k),
    "behind, one side": lambda k: (-1.0, 0.07),
    "straight back (-0.5, 0)": lambda k: (-0.5, 0.0),
    "135 deg back-left (-0.7, 0.7)": lambda k: (-0.7, 0.7),
    "sideways (0, 0.5)": lambda k: (0.0, 0.5),
    "sideways, flipping": lambda k: (0.0, 0.5 * (-1) ** k),
}


def run(env: EnvConfig, command: Callable[[int], tuple[float, float]]) -> tuple[list[float], float, float]:
    sim = Simulator(env)
    sim.reset(SceneLayout("behind", np.zeros((1, 2)), np.zeros(1), np.array([[50.0, 0.0]]), Obstacles()))
    on = np.ones(1, bool)
    for _ in range(25):
        sim.step(np.array([[0.35, 0.0]]), on)
    x0 = float(sim.positions[0, 0])
    along, travel = [], []
    for k in range(25):
        sim.step(np.array([command(k)]), on)
        h = sim.headings[0]
        along.append(float(sim.velocities[0] @ np.array([np.cos(h), np.sin(h)])))
        travel.append(float(sim.positions[0, 0]) - x0)
    return along, travel[9], travel[-1]


def main() -> int:
    print(
        "| body-frame command | v . h after 0.04 / 0.12 / 0.2 / 0.4 s (m/s) | travel in 0.4 s (m) "
        "| in 1 s (m) |"
    )
    print("|---|---|---|---|")
    env = eval_config(PolicySpec("checkpoint", "models/rvop-sac-cpu"), [], []).env  # the evaluation protocol
    for name, command in COMMANDS.items():
        v, t04, t1 = run(env, command)
        print(f"| {name} | {v[0]:+.2f} / {v[2]:+.2f} / {v[4]:+.2f} / {v[9]:+.2f} | {t04:+.3f} | {t1:+.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
