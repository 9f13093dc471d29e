"""Benchmark MuJoCo settings: physics speed and step-response fidelity versus the default.

For each scene (4, 14 and 30 robots) and each physics setting, robots drive toward their goals
(body-frame command = goal direction, clipped to v_max) while the simulator is timed. Reported:

* physics steps per wall second (median of ``--repeats``, interleaved across settings), and the
  real-time factor (simulated seconds per wall second), which is what matters when the timestep differs;
* speed-up = real-time factor / default's real-time factor, per scene;
* step-response error vs the default (docs/reference.md#the-robot): peak speed, time of the peak
  and 2 % settle time of the 25 rad/s forward step, and the final yaw rate of the ±25 rad/s spin,
  in %.

A setting "qualifies" if it is at least 2x faster on every scene with all four errors <= 5 %.
(JSON: a settle time that never settles is written as null.)

    .venv/bin/python tools/bench_physics.py            # table
    .venv/bin/python tools/bench_physics.py --json     # one JSON object
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvop_dist.config import EnvConfig, PhysicsConfig  # noqa: E402
from rvop_dist.layout import Obstacles, SceneLayout  # noqa: E402
from rvop_dist.sim.simulator import Simulator  # noqa: E402
from rvop_dist.sim.step_response import wheel_step  # noqa: E402

SETTINGS: dict[str, PhysicsConfig] = {
    "default (euler 2ms ball)": PhysicsConfig(),
    "implicitfast 2ms": PhysicsConfig(integrator="implicitfast"),
    "implicitfast 4ms": PhysicsConfig(integrator="implicitfast", timestep=0.004),
    "implicitfast 5ms": PhysicsConfig(integrator="implicitfast", timestep=0.005),
    "euler 4ms": PhysicsConfig(timestep=0.004),
    "euler 2ms fixed": PhysicsConfig(caster="fixed"),
    "euler 4ms fixed": PhysicsConfig(caster="fixed", timestep=0.004),
    "implicitfast 2ms fixed": PhysicsConfig(integrator="implicitfast", caster="fixed"),
    "implicitfast 4ms fixed": PhysicsConfig(integrator="implicitfast", timestep=0.004, caster="fixed"),
    "implicitfast 5ms fixed": PhysicsConfig(integrator="implicitfast", timestep=0.005, caster="fixed"),
}
GENERATOR_SCENES = ("2-2", "2-0", "6-0", "6-2")
ERROR_LIMIT_PERCENT = 5.0


def make_layouts() -> dict[str, SceneLayout]:
    """Scenes 2-2, 2-0, 6-0, 6-2 from the scene generators if present, else robots on circles."""
    try:
        from rvop_dist.scenes.generators import make_layout
    except ImportError:
        return {f"circle-{n}": circle_layout(n) for n in (4, 14, 30)}
    return {name: make_layout(name, 0) for name in GENERATOR_SCENES}


def circle_layout(n: int, radius: float = 5.0) -> SceneLayout:
    """n robots on a circle heading for the antipode, with cylinders and triangles inside."""
    angles = 2 * np.pi * np.arange(n) / n
    starts = radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    obstacle_angles = 2 * np.pi * np.arange(6) / 6
    centres = 2.0 * np.stack([np.cos(obstacle_angles), np.sin(obstacle_angles)], axis=1)
    tri = 0.25 * np.stack([np.cos([0, 2.1, 4.2]), np.sin([0, 2.1, 4.2])], axis=1)
    circles = np.c_[centres[:3], np.full(3, 0.25)]
    obstacles = Obstacles(circles=circles, polygons=tuple(c + tri for c in centres[3:]))
    return SceneLayout(f"circle-{n}", starts, angles + np.pi, -starts, obstacles)


def goal_commands(sim: Simulator, goals: np.ndarray, v_max: float) -> np.ndarray:
    """Body-frame commands (N, 2) pointing at the goals, norm <= v_max."""
    rel = goals - sim.positions
    c, s = np.cos(sim.headings), np.sin(sim.headings)
    body = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)
    norm = np.linalg.norm(body, axis=1, keepdims=True)
    return body * np.minimum(1.0, v_max / np.maximum(norm, 1e-9))


def time_once(sim: Simulator, layout: SceneLayout, *, seconds: float) -> float:
    """Physics steps per wall second for ``seconds`` of simulated time from ``layout``."""
    sim.reset(layout)
    controls = int(round(seconds * sim.control_cfg.hz))
    active = np.ones(layout.num_robots, dtype=bool)
    start = time.perf_counter()
    for _ in range(controls):
        sim.step(goal_commands(sim, layout.goals, sim.robot_cfg.max_speed), active)
    return controls * sim.physics_steps_per_control / (time.perf_counter() - start)


def time_all(
    layouts: dict[str, SceneLayout], *, seconds: float, repeats: int
) -> dict[tuple[str, str], float]:
    """Median steps/s per (setting, scene). Repeats are interleaved across settings so that a
    change in machine load hits every setting alike."""
    sims = {
        (label, name): Simulator(EnvConfig(physics=physics))
        for label, physics in SETTINGS.items()
        for name in layouts
    }
    rates: dict[tuple[str, str], list[float]] = {key: [] for key in sims}
    for _ in range(repeats):
        for (label, name), sim in sims.items():
            rates[label, name].append(time_once(sim, layouts[name], seconds=seconds))
    return {key: statistics.median(values) for key, values in rates.items()}


@dataclass
class Fidelity:
    peak: float
    peak_time: float
    settle: float
    spin: float


def fidelity(physics: PhysicsConfig) -> Fidelity:
    forward = wheel_step(25.0, 25.0, physics=physics)
    spin = wheel_step(-25.0, 25.0, physics=physics)
    return Fidelity(forward.peak, forward.peak_time, forward.settle_time, spin.final)


def percent(value: float, reference: float) -> float:
    return 100.0 * (value - reference) / reference


def run(seconds: float, repeats: int) -> dict:
    layouts = make_layouts()
    base_fid = fidelity(SETTINGS["default (euler 2ms ball)"])
    timings = time_all(layouts, seconds=seconds, repeats=repeats)
    results: dict[str, dict] = {}
    for label, physics in SETTINGS.items():
        fid = fidelity(physics)
        scenes = {}
        for name, layout in layouts.items():
            steps_per_s = timings[label, name]
            rtf = steps_per_s * physics.timestep
            scenes[name] = {"robots": layout.num_robots, "steps_per_s": steps_per_s, "rtf": rtf}
        results[label] = {
            "physics": dict(integrator=physics.integrator, timestep=physics.timestep, caster=physics.caster),
            "scenes": scenes,
            "peak_speed": fid.peak,
            "settle_time": fid.settle,
            "spin_rate": fid.spin,
            "peak_time": fid.peak_time,
            "peak_err_pct": percent(fid.peak, base_fid.peak),
            "peak_time_err_pct": percent(fid.peak_time, base_fid.peak_time),
            "settle_err_pct": percent(fid.settle, base_fid.settle),  # inf - x = inf: never settled
            "spin_err_pct": percent(fid.spin, base_fid.spin),
        }
    base = results["default (euler 2ms ball)"]["scenes"]
    for entry in results.values():
        for name, scene in entry["scenes"].items():
            scene["speedup"] = scene["rtf"] / base[name]["rtf"]
        errors = [entry[k] for k in ("peak_err_pct", "peak_time_err_pct", "settle_err_pct", "spin_err_pct")]
        entry["qualifies"] = bool(
            min(s["speedup"] for s in entry["scenes"].values()) >= 2.0
            and all(abs(e) <= ERROR_LIMIT_PERCENT for e in errors)
        )
    return {"seconds": seconds, "repeats": repeats, "settings": results}


def print_table(report: dict) -> None:
    settings = report["settings"]
    scene_names = list(next(iter(settings.values()))["scenes"])
    robots = next(iter(settings.values()))["scenes"]
    titles = [f"{n} ({robots[n]['robots']}r) steps/s" for n in scene_names]
    head = f"{'setting':<24}" + "".join(f"{t:>22}" for t in titles)
    head += f"{'peak m/s':>10}{'err%':>7}{'at s':>7}{'err%':>7}"
    head += f"{'settle s':>10}{'err%':>7}{'spin r/s':>10}{'err%':>7}  ok"
    print(head)
    for label, e in settings.items():
        row = f"{label:<24}"
        for n in scene_names:
            s = e["scenes"][n]
            row += f"{s['steps_per_s']:>15.0f} {s['speedup']:>5.2f}x"
        row += f"{e['peak_speed']:>10.3f}{e['peak_err_pct']:>+7.1f}"
        row += f"{e['peak_time']:>7.3f}{e['peak_time_err_pct']:>+7.1f}"
        row += f"{e['settle_time']:>10.3f}{e['settle_err_pct']:>+7.1f}"
        row += f"{e['spin_rate']:>10.3f}{e['spin_err_pct']:>+7.1f}  {'yes' if e['qualifies'] else '-'}"
        print(row)
    winners = [label for label, e in settings.items() if e["qualifies"]]
    print("\nspeed-up = real-time factor vs default (a 4 ms step covers twice the time of a 2 ms step)")
    limit = f"{ERROR_LIMIT_PERCENT:.0f} %"
    print(f">= 2x faster with step response within {limit}: {', '.join(winners) or 'none'}")


def finite_or_none(value):
    """Copy of ``value`` with inf/nan floats replaced by None (strict JSON)."""
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per timed run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args(argv)
    report = run(args.seconds, args.repeats)
    if args.json:
        print(json.dumps(finite_or_none(report), allow_nan=False))
    else:
        print_table(report)


if __name__ == "__main__":
    main()
