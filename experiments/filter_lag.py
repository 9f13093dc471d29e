"""How far the robot lags the safety filter's command, and which contacts the lag explains.

Two measurements (the first step of the dynamics-aware filter; results in
docs/research/filter-dynamics.md):

``step``: one robot at rest gets a body-frame velocity command through the real control law and
MuJoCo physics (the simulator's own step, 10 ms control periods). Forward steps of several sizes,
and sideways / backward steps that need a turn. For each, the achieved velocity against time and
fits of two models: a first-order lag with dead time, v(t) = V (1 - exp(-(t - d) / delta)), and
an underdamped second-order system (natural frequency, damping). For the turn, the time until the
heading error is below 0.1 rad and the tracking error |p(t) - p_H(t)| against a holonomic disc
that took the command at once (NH-ORCA's epsilon).

``episodes``: the shipped policy through today's filter, under the evaluation protocol, on the
layouts of ``rvop-dist eval --seed 0`` (episode k of each scene). Per control step it records the
filtered command (world frame) and the achieved velocity at the end of the period, and per
contact onset (a robot pair, or a robot and an obstacle) its kind and a counterfactual: from the
positions ``--window`` s before the contact, integrate the filtered commands as if each robot took
them at once (the filter's own model). If that replay keeps the pair apart, the contact is the
lag's; if it touches too, the filter commanded the contact (an infeasible problem, a neighbour it
did not see, a horizon too short).

    python experiments/filter_lag.py step --out docs/research/filter_dynamics/step.json
    python experiments/filter_lag.py episodes --scenes 2-3,2-4,5-3,5-4,6-2 --episodes 20 \
        --set safety.dynamics=holonomic --out docs/research/filter_dynamics/episodes.json
    python experiments/filter_lag.py episodes --collided-in docs/rvop_sac_cpu_lag/partial.jsonl \
        --scenes 2-0,2-1,2-3,5-1,5-2,5-4,6-2 --out docs/research/filter_dynamics/lag-contacts.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from rvop_dist.config import EnvConfig
from rvop_dist.env import MultiRobotEnv
from rvop_dist.eval.policies import PolicySpec, eval_config
from rvop_dist.io import atomic_write_text
from rvop_dist.layout import Obstacles, SceneLayout
from rvop_dist.obs.contours import static_contours
from rvop_dist.protocol import episode_seed
from rvop_dist.safety import SafetyConfig, command_velocity
from rvop_dist.safety.halfplanes import contour_clearance
from rvop_dist.safety_env import filter_env_actions
from rvop_dist.sim.simulator import Simulator

# ----------------------------------------------------------------------------- step responses


def command_step(env: EnvConfig, command: tuple[float, float], duration: float = 3.0) -> dict:
    """One robot from rest at heading 0 under a constant world-frame command, re-expressed in the
    body frame every control period as a policy's would be. Returns times, world velocities
    (T, 2), positions (T, 2) and headings (T,)."""
    env = replace(env, control=replace(env.control, hz=100.0))
    sim = Simulator(env)
    sim.reset(SceneLayout("step", np.zeros((1, 2)), np.zeros(1), np.array([[50.0, 0.0]]), Obstacles()))
    world = np.asarray(command, dtype=np.float64)
    steps = int(round(duration * 100))
    times, vel, pos, head = (np.empty(steps), np.empty((steps, 2)), np.empty((steps, 2)), np.empty(steps))
    for k in range(steps):
        h = sim.headings[0]
        c, s = np.cos(h), np.sin(h)
        body = np.array([[c * world[0] + s * world[1], -s * world[0] + c * world[1]]])
        sim.step(body, np.ones(1, bool))
        times[k], vel[k], pos[k], head[k] = sim.time, sim.velocities[0], sim.positions[0], sim.headings[0]
    return {"times": times, "velocities": vel, "positions": pos, "headings": head}


def fit_first_order(t: np.ndarray, v: np.ndarray, final: float) -> dict:
    """Least squares over a grid: v = final (1 - exp(-(t - d) / delta)) for t > d, else 0."""
    best = (np.inf, 0.0, 0.0)
    for d in np.arange(0.0, 0.3, 0.005):
        for delta in np.arange(0.02, 1.5, 0.005):
            model = np.where(t > d, final * (1 - np.exp(-(t - d) / delta)), 0.0)
            err = float(np.mean((model - v) ** 2))
            if err < best[0]:
                best = (err, d, delta)
    return {"dead_time_s": round(best[1], 3), "delta_s": round(best[2], 3), "rms": round(best[0] ** 0.5, 4)}


def fit_second_order(t: np.ndarray, v: np.ndarray, final: float) -> dict:
    """Least squares over a grid: the unit step response of w^2 / (s^2 + 2 zeta w s + w^2)."""
    best = (np.inf, 0.0, 0.0)
    for wn in np.arange(2.0, 20.0, 0.05):
        for zeta in np.arange(0.1, 0.99, 0.01):
            wd = wn * np.sqrt(1 - zeta**2)
            phi = np.arccos(zeta)
            y = 1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / np.sqrt(1 - zeta**2)
            err = float(np.mean((final * y - v) ** 2))
            if err < best[0]:
                best = (err, wn, zeta)
    return {
        "natural_hz_rad": round(best[1], 3),
        "damping": round(best[2], 3),
        "rms": round(best[0] ** 0.5, 4),
    }


def measure_steps(env: EnvConfig) -> dict:
    out: dict = {"forward": {}, "turn": {}}
    for speed in (0.25, 0.5, 1.0):
        r = command_step(env, (speed, 0.0))
        t, v = r["times"], np.hypot(*r["velocities"].T)
        final = float(v[t >= t[-1] - 0.5].mean())
        peak = int(np.argmax(v))
        out["forward"][f"{speed:g}"] = {
            "final": round(final, 4),
            "peak": round(float(v[peak]), 4),
            "peak_time_s": round(float(t[peak]), 3),
            "t63_s": round(float(t[np.argmax(v >= 0.632 * final)]), 3),
            "t90_s": round(float(t[np.argmax(v >= 0.9 * final)]), 3),
            # how far behind a disc that took the command at once, in seconds of travel
            "position_lag_s": round(float((final * t[-1] - r["positions"][-1, 0]) / final), 3),
            "first_order": fit_first_order(t, v, final),
            "second_order": fit_second_order(t, v, final),
        }
    for name, angle in (
        ("sideways_90", np.pi / 2),
        ("diagonal_45", np.pi / 4),
        ("backward_180", np.pi * 0.999),
    ):
        for speed in (0.5, 1.0):
            world = speed * np.array([np.cos(angle), np.sin(angle)])
            r = command_step(env, tuple(world))
            t = r["times"]
            err = np.abs(np.angle(np.exp(1j * (np.arctan2(world[1], world[0]) - r["headings"]))))
            holonomic = t[:, None] * world  # a disc that took the command at once, from the origin
            track = np.hypot(*(r["positions"] - holonomic).T)
            along = r["velocities"] @ (world / speed)
            out["turn"][f"{name}@{speed:g}"] = {
                "heading_within_0.1rad_s": round(float(t[np.argmax(err < 0.1)]), 3),
                "velocity_along_90pct_s": round(float(t[np.argmax(along >= 0.9 * speed)]), 3),
                "tracking_error_m": {
                    f"{x:g}s": round(float(np.interp(x, t, track)), 4) for x in (0.2, 0.4, 0.6, 1.0, 2.0)
                },
                "final_lag_m": round(float(track[-1]), 4),
                "position_lag_s": round(float(track[-1] / speed), 3),
            }
    return out


# ----------------------------------------------------------------------------- filtered episodes


def run_instrumented(env: MultiRobotEnv, policy, settings: SafetyConfig, scene: str, seed: int) -> dict:
    """One filtered episode; per step the filtered world command, the achieved velocity at the
    end of the period, positions, feasibility, and the contact matrices of the period."""
    obs = env.reset(seed, scene=scene)
    policy.reset(env)
    sim, vmax = env.sim, env.cfg.robot.max_speed
    rec: dict[str, list] = {k: [] for k in ("pos", "cmd", "vel", "feasible", "rr", "ro", "active")}
    rec["pos"].append(sim.positions.copy())
    while env.steps < env.cfg.max_steps and not env.reached.all():
        actions = policy.act(env, obs)
        filtered, out = filter_env_actions(env, actions, settings)
        active = ~env.reached
        rec["cmd"].append(np.where(active[:, None], command_velocity(filtered, sim.headings, vmax), 0.0))
        rec["feasible"].append(out.feasible.copy())
        rec["active"].append(active)
        result = env.step(filtered)
        obs = result.obs
        rr, ro = sim.contacts()
        rec["rr"].append(rr.copy())
        rec["ro"].append(ro.copy())
        rec["pos"].append(sim.positions.copy())
        rec["vel"].append(sim.velocities.copy())
    return {k: np.asarray(v) for k, v in rec.items()}


def analyse(rec: dict, layout: SceneLayout, radius: float, dt: float, window: float) -> tuple[list, dict]:
    """Contact onsets with their kind and the holonomic-replay verdict; the tracking gap sample."""
    pos, cmd, vel, rr, ro = rec["pos"], rec["cmd"], rec["vel"], rec["rr"], rec["ro"]
    steps, n = cmd.shape[:2]
    w = max(1, int(round(window / dt)))
    contours = static_contours(layout.obstacles, radius)
    goals, starts = np.asarray(layout.goals), np.asarray(layout.starts)
    events = []

    def kind(i: int, t: int) -> str:
        if t * dt < 1.0:
            return "start"
        if np.hypot(*(pos[t + 1, i] - goals[i])) < 0.5:
            return "goal"
        return "transit"

    def replay(t: int) -> np.ndarray:
        """Positions (w + 1, N, 2) from step t - w on, each robot taking its command at once."""
        t0 = max(0, t - w + 1)
        return pos[t0] + np.concatenate([np.zeros((1, n, 2)), np.cumsum(cmd[t0 : t + 1] * dt, axis=0)])

    for t in range(steps):
        before = rr[t - 1] if t else np.zeros((n, n), bool)
        for i, j in zip(*np.nonzero(np.triu(rr[t] & ~before, 1)), strict=True):
            cf = replay(t)
            gap_cf = float((np.hypot(*(cf[:, i] - cf[:, j]).T) - 2 * radius).min())
            t0 = max(0, t - w + 1)
            lag = [float(np.hypot(*(cmd[t0 : t + 1, k] - vel[t0 : t + 1, k]).T).mean()) for k in (i, j)]
            rel = pos[t, j] - pos[t, i]
            u = rel / max(np.hypot(*rel), 1e-9)
            events.append(
                {
                    "what": "robot",
                    "t_s": round(t * dt, 3),
                    "kind": min(kind(i, t), kind(j, t), key=["start", "goal", "transit"].index),
                    "replay_gap_m": round(gap_cf, 4),
                    "lag": gap_cf > 0.0,
                    "feasible": bool(rec["feasible"][t0 : t + 1, [i, j]].all()),
                    "both_active": bool(rec["active"][t, [i, j]].all()),
                    "tracking_gap_ms": [round(x, 4) for x in lag],
                    "closing_cmd_ms": round(float((cmd[t, i] - cmd[t, j]) @ u), 4),
                    "closing_achieved_ms": round(
                        float((vel[max(t - 1, 0), i] - vel[max(t - 1, 0), j]) @ u), 4
                    ),
                    "start_gap_m": round(float(np.hypot(*(starts[i] - starts[j])) - 2 * radius), 4),
                }
            )
        before_o = ro[t - 1] if t else np.zeros(n, bool)
        for i in np.flatnonzero(ro[t] & ~before_o):
            cf = replay(t)[:, i]
            gap_cf = float(contour_clearance(cf, contours)[1].min()) if contours.num_entities else np.inf
            t0 = max(0, t - w + 1)
            events.append(
                {
                    "what": "obstacle",
                    "t_s": round(t * dt, 3),
                    "kind": kind(i, t),
                    "replay_gap_m": round(gap_cf, 4),
                    "lag": gap_cf > 0.0,
                    "feasible": bool(rec["feasible"][t0 : t + 1, i].all()),
                    "both_active": bool(rec["active"][t, i]),
                    "tracking_gap_ms": [
                        round(float(np.hypot(*(cmd[t0 : t + 1, i] - vel[t0 : t + 1, i]).T).mean()), 4)
                    ],
                }
            )
    moving = rec["active"] & (np.hypot(*cmd.transpose(2, 0, 1)) > 0.05)
    gap = np.hypot(*(cmd - vel).transpose(2, 0, 1))[moving]
    speed_cmd = np.hypot(*cmd.transpose(2, 0, 1))[moving]
    speed_ach = np.hypot(*vel.transpose(2, 0, 1))[moving]
    return events, {"gap": gap, "speed_cmd": speed_cmd, "speed_ach": speed_ach}


def _collided_episodes(results: Path) -> dict[str, list[int]]:
    """Per scene, the episodes of an eval folder's ``partial.jsonl`` in which a robot collided."""
    out: dict[str, list[int]] = {}
    for line in results.read_text().splitlines():
        entry = json.loads(line)
        out[entry["row"]["scene"]] = [e["k"] for e in entry["episodes"] if e["collided"] > 0]
    return out


def measure_episodes(args: argparse.Namespace) -> dict:
    spec = PolicySpec("checkpoint", args.checkpoint)
    cfg = eval_config(spec, [], args.overrides)
    settings = SafetyConfig.of(cfg.safety)
    policy = spec.build(cfg.env)
    env = MultiRobotEnv(cfg.env)
    dt = 1.0 / cfg.env.control.hz
    events, samples, robots = [], {"gap": [], "speed_cmd": [], "speed_ach": []}, 0
    started = time.monotonic()
    chosen = _collided_episodes(args.collided_in) if args.collided_in else {}
    for scene in args.scenes.split(","):
        for k in chosen.get(scene, []) if args.collided_in else range(args.episodes):
            rec = run_instrumented(env, policy, settings, scene, episode_seed(args.seed, scene, k))
            assert env.layout is not None
            ev, sample = analyse(rec, env.layout, cfg.env.robot.radius, dt, args.window)
            robots += env.num_robots
            for e in ev:
                e.update(scene=scene, episode=k)
            events += ev
            for key in samples:
                samples[key].append(sample[key])
            print(
                f"{scene} episode {k}: {len(ev)} contact onsets, {sum(e['lag'] for e in ev)} by the lag "
                f"({time.monotonic() - started:.0f} s)",
                flush=True,
            )
    gap = np.concatenate(samples["gap"])
    qs = (0.5, 0.9, 0.99)
    robot_events = [e for e in events if e["what"] == "robot"]
    summary = {
        "checkpoint": args.checkpoint,
        "scenes": args.scenes,
        "episodes_per_scene": "those with a collision in " + str(args.collided_in)
        if args.collided_in
        else args.episodes,
        "seed": args.seed,
        "window_s": args.window,
        "robots": robots,
        "control_hz": cfg.env.control.hz,
        "filter": dataclasses.asdict(settings),
        "tracking_gap_ms_quantiles": {f"q{q:g}": round(float(np.quantile(gap, q)), 4) for q in qs},
        "speed_commanded_quantiles": {
            f"q{q:g}": round(float(np.quantile(np.concatenate(samples["speed_cmd"]), q)), 4) for q in qs
        },
        "speed_achieved_quantiles": {
            f"q{q:g}": round(float(np.quantile(np.concatenate(samples["speed_ach"]), q)), 4) for q in qs
        },
        "contact_onsets": len(events),
        "robot_pair_onsets": len(robot_events),
        "obstacle_onsets": len(events) - len(robot_events),
        "explained_by_lag": sum(e["lag"] for e in events),
        "by_kind": {
            f"{what}/{kind}": {
                "onsets": sum(1 for e in events if e["what"] == what and e["kind"] == kind),
                "lag": sum(1 for e in events if e["what"] == what and e["kind"] == kind and e["lag"]),
                "infeasible": sum(
                    1 for e in events if e["what"] == what and e["kind"] == kind and not e["feasible"]
                ),
            }
            for what in ("robot", "obstacle")
            for kind in ("start", "transit", "goal")
        },
        "events": events,
    }
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("step")
    s.add_argument("--out", type=Path, required=True)
    e = sub.add_parser("episodes")
    e.add_argument("--checkpoint", default="models/rvop-sac-cpu")
    e.add_argument("--scenes", default="2-3,2-4,5-3,5-4,6-2")
    e.add_argument("--episodes", type=int, default=20)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--window", type=float, default=1.0, help="s of holonomic replay before a contact")
    e.add_argument(
        "--collided-in",
        type=Path,
        default=None,
        help="an eval folder's partial.jsonl: run only its episodes with a collision (--episodes is ignored)",
    )
    e.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    e.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if args.what == "step":
        result = measure_steps(EnvConfig())
    else:
        result = measure_episodes(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "events"}, indent=1))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())
