"""``rvop-dist export`` and the on-robot runtime (``rvop_dist/deploy``).

Two tiny checkpoints (freshly initialised 64x64 learners, saved with the project's checkpoint
writer next to their run's config.yaml) are exported once each through the CLI: a plain actor,
and one with the recipe's input transform (goal features and an active observation normaliser
with a non-trivial shift and scale). The ONNX graph, the numpy runner and the deploy runtime
are then checked against the torch actor and the env.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from rvop_dist.cli import main
from rvop_dist.config import dump_config, load_config
from rvop_dist.deploy import RobotPolicy, load_exported
from rvop_dist.env import MultiRobotEnv
from rvop_dist.export import ONNX_OPSET, load_actor
from rvop_dist.sac.learner import SACLearner
from rvop_dist.sac.policy import InferencePolicy
from rvop_dist.sim.control import wheel_speeds
from rvop_dist.train.checkpoint import load_checkpoint, save_checkpoint
from rvop_dist.types import PolicyWeights

SCENE = "1-2"  # 6 robots, a corridor (walls), a barrier (polygon) and small cylinders
OVERRIDES = [
    "sac.preset=custom",
    "sac.hidden_sizes=[64,64]",
    "env.control.hz=10",
    "env.episode_seconds=4",
    f"env.scene={SCENE}",
]
VARIANTS = {
    "plain": [],
    # a safety margin too: the runtime must inflate the geometry exactly as the env did in training
    "goal_norm": ["sac.goal_features=true", "sac.obs_norm=running", "env.obs.safety_margin=0.03"],
}


def normalizer_values(obs_dim: int = 180) -> tuple[np.ndarray, np.ndarray]:
    """A shift and scale far from the identity, so that skipping or misapplying them shows."""
    rng = np.random.default_rng(7)
    return rng.normal(0.0, 0.5, obs_dim).astype(np.float32), rng.uniform(0.5, 3.0, obs_dim).astype(np.float32)


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """variant -> (cfg, run_dir, policy.onnx), each exported once, on first use."""
    torch.set_num_threads(1)
    built = {}

    def export(variant: str):
        if variant not in built:
            root = tmp_path_factory.mktemp(f"export-{variant}")
            cfg = load_config([], OVERRIDES + VARIANTS[variant])
            learner = SACLearner(cfg.sac, obs_dim=cfg.env.obs.obs_dim, act_dim=2, seed=3)
            if cfg.sac.obs_norm == "running":
                learner.actor.normalizer.set(*map(torch.from_numpy, normalizer_values()))
            run_dir = root / "run"
            counters = {"updates": 7, "env_steps": 70}
            save_checkpoint(run_dir, learner_state=learner.state_dict(), counters=counters)
            dump_config(cfg, run_dir / "config.yaml")
            out = root / "policy.onnx"
            assert main(["export", "--checkpoint", str(run_dir), "--out", str(out)]) == 0
            built[variant] = cfg, run_dir, out
        return built[variant]

    return export


@pytest.fixture(params=list(VARIANTS))
def exported(request, exports):
    return exports(request.param)


def real_observations(cfg, steps: int = 25) -> np.ndarray:
    env = MultiRobotEnv(cfg.env)
    obs, rows = env.reset(seed=5), []
    rng = np.random.default_rng(0)
    for _ in range(steps):
        rows.append(obs)
        obs = env.step(rng.uniform(-1, 1, (env.num_robots, 2))).obs
    return np.concatenate(rows)


def torch_actions(run_dir, obs: np.ndarray) -> np.ndarray:
    actor, _, _ = load_actor(run_dir)
    with torch.inference_mode():
        return actor(torch.from_numpy(obs), deterministic=True)[0].numpy()


def test_export_writes_onnx_npz_and_a_sidecar_that_describes_them(exported):
    import onnx

    cfg, run_dir, out = exported
    goal_norm = cfg.sac.goal_features
    model = onnx.load(str(out))
    onnx.checker.check_model(model)
    assert [op.version for op in model.opset_import if op.domain in ("", "ai.onnx")] == [ONNX_OPSET]
    (inp,), (outp,) = model.graph.input, model.graph.output
    assert inp.name == "obs" and outp.name == "action"
    assert [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim] == ["N", 180]
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["network"]["hidden_sizes"] == [64, 64]
    assert meta["network"]["obs_dim"] == 180 and meta["format_version"] == 2
    trunk_in = 183 if goal_norm else 180
    assert [(la["in"], la["out"]) for la in meta["network"]["layers"]] == [(trunk_in, 64), (64, 64), (64, 2)]
    spec = meta["network"]["input"]
    assert spec["normalize"] is goal_norm and spec["goal_features"] is goal_norm
    assert spec["trunk_in"] == trunk_in and len(spec["formula"]) == (2 if goal_norm else 1)
    with np.load(out.with_suffix(".npz"), allow_pickle=False) as arrays:
        assert ("input_shift" in arrays) is goal_norm
        if goal_norm:
            assert spec["clip"] == 10.0 and (spec["shift"], spec["scale"]) == ("input_shift", "input_scale")
            shift, scale = normalizer_values()
            np.testing.assert_array_equal(arrays["input_shift"], shift)
            np.testing.assert_array_equal(arrays["input_scale"], scale)
            assert arrays["input_shift"].dtype == np.float32
    assert load_exported(out)[0].obs_dim == 180
    assert meta["observation"]["index_map_version"] == 1 and meta["observation"]["sensing_range"] == 3.0
    assert meta["control"]["hz"] == 10.0 and meta["robot"]["radius"] == cfg.env.robot.radius
    assert meta["source"]["updates"] == 7 and meta["onnx"]["opset"] == ONNX_OPSET


@pytest.mark.parametrize("kind", ["random", "real"])
def test_onnxruntime_and_numpy_runner_equal_the_torch_actor(exported, kind):
    import onnxruntime as ort

    cfg, run_dir, out = exported
    if kind == "random":  # wide enough that the normaliser's clip is hit
        obs = (np.random.default_rng(1).normal(size=(64, 180)) * 3).astype(np.float32)
        obs[0, :2], obs[1, :2] = 0.0, (1e-7, -1e-7)  # at the goal: the unit vector's 1e-6 floor
    else:
        obs = real_observations(cfg)
    expected = torch_actions(run_dir, obs)
    assert np.abs(expected).max() > 0.05  # a network whose output is ~0 everywhere would prove little
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    np.testing.assert_allclose(session.run(["action"], {"obs": obs})[0], expected, atol=1e-5, rtol=0)
    np.testing.assert_allclose(session.run(["action"], {"obs": obs[:1]})[0], expected[:1], atol=1e-5, rtol=0)
    network, _ = load_exported(out)
    np.testing.assert_allclose(network(obs), expected, atol=1e-5, rtol=0)
    np.testing.assert_allclose(network(obs[3]), expected[3], atol=1e-5, rtol=0)


def test_robot_policy_from_each_robots_local_view_matches_the_training_stack(exports):
    """A MuJoCo episode driven by the training stack (env obs -> InferencePolicy, as evaluation
    does); at every step each robot's RobotPolicy, fed only what that robot knows, must give the
    same observation, action and wheel speeds. The actor has the recipe's input transform (goal
    features, active normaliser) and the geometry a safety margin."""
    cfg, run_dir, out = exports("goal_norm")
    state, _ = load_checkpoint(run_dir)
    stack = InferencePolicy(180, 2, [64, 64])
    stack.set_weights(PolicyWeights(0, {k: v.numpy() for k, v in state["actor"].items()}))
    robot = RobotPolicy.load(out.with_suffix(".npz"))
    assert robot.seen_radius == pytest.approx(0.23)
    assert robot.control_hz == 10.0 and stack.actor.goal_features and bool(stack.actor.normalizer.active)

    env = MultiRobotEnv(cfg.env)
    obs = env.reset(seed=11)
    seen_radius = cfg.env.robot.radius + cfg.env.obs.safety_margin
    n, reach = env.num_robots, 2.0 * seen_radius + cfg.env.obs.sensing_range
    checked = 0
    for _ in range(30):
        actions = stack.act(obs, deterministic=True)
        wheels = wheel_speeds(
            np.clip(actions.astype(np.float64), -1, 1) * cfg.env.robot.max_speed,
            robot=cfg.env.robot,
            control=cfg.env.control,
        )
        sim = env.sim
        for i in range(n):
            own = [*sim.positions[i], sim.headings[i], *sim.velocities[i], sim.yaw_rates[i]]
            others = [
                j for j in range(n) if j != i and np.linalg.norm(sim.positions[j] - sim.positions[i]) <= reach
            ]
            neighbours = [[*sim.positions[j], *sim.velocities[j], *env.goals[j]] for j in others]
            local_obs = robot.observe(own, env.goals[i], neighbours, env.layout.obstacles)
            np.testing.assert_allclose(local_obs, obs[i], atol=1e-6, rtol=0)
            command = robot.act(own, env.goals[i], neighbours, env.layout.obstacles)
            np.testing.assert_allclose(command.action, actions[i], atol=1e-6, rtol=0)
            # the same controller: exactly the training controller's wheel speeds for this action; the
            # stack's own differ by the float32 action difference times the controller's gain, which
            # grows like 1/|action| (atan2 of the command), so that comparison is only a loose one
            mine = np.array([command.wheel_left, command.wheel_right])
            same_controller = wheel_speeds(
                np.clip(command.action.astype(np.float64), -1, 1)[None] * cfg.env.robot.max_speed,
                robot=cfg.env.robot,
                control=cfg.env.control,
            )
            np.testing.assert_array_equal(mine, same_controller[0])
            np.testing.assert_allclose(mine, wheels[i], atol=1e-3, rtol=0)
            r, track = cfg.env.robot.wheel_radius, cfg.env.robot.wheel_separation
            assert command.v == pytest.approx(r * mine.mean(), abs=1e-12)
            assert command.omega == pytest.approx(r * (mine[1] - mine[0]) / track, abs=1e-12)
            checked += 1
        result = env.step(actions)
        obs = result.obs
        if result.episode_over:
            break
    assert checked >= 6 * 20


def test_export_refuses_a_bare_checkpoint_without_a_config_and_a_wrong_suffix(exports, tmp_path, capsys):
    _, run_dir, _ = exports("plain")
    bare = tmp_path / "ckpt"
    bare.mkdir()
    ckpt = next((run_dir / "checkpoints").glob("ckpt-*"))
    for name in ("learner.pt", "counters.json"):
        (bare / name).write_bytes((ckpt / name).read_bytes())
    assert main(["export", "--checkpoint", str(bare), "--out", str(tmp_path / "p.onnx")]) == 2
    assert "--config" in capsys.readouterr().err
    assert main(["export", "--checkpoint", str(run_dir), "--out", str(tmp_path / "p.pt")]) == 2
    assert "ending in .onnx" in capsys.readouterr().err
    assert not list(tmp_path.glob("p.*"))


def edited_copy(out, tmp_path, edit) -> None:
    """The export's npz and JSON in tmp_path, the JSON changed by ``edit(meta)``."""
    meta = json.loads(out.with_suffix(".json").read_text())
    edit(meta)
    (tmp_path / "policy.json").write_text(json.dumps(meta))
    (tmp_path / "policy.npz").write_bytes(out.with_suffix(".npz").read_bytes())


def test_robot_policy_refuses_weights_for_another_index_map(exports, tmp_path):
    _, _, out = exports("plain")
    edited_copy(out, tmp_path, lambda meta: meta["observation"].update(index_map_version=99))
    with pytest.raises(ValueError, match="index map version 99"):
        RobotPolicy.load(tmp_path / "policy.npz")


@pytest.mark.parametrize("version", [1, 99])
def test_loader_refuses_a_format_version_it_does_not_read(exports, tmp_path, version):
    _, _, out = exports("plain")
    edited_copy(out, tmp_path, lambda meta: meta.update(format_version=version))
    with pytest.raises(
        ValueError, match=f"format_version {version}, this runtime reads version 2 only.*re-export"
    ):
        load_exported(tmp_path / "policy.npz")


def test_loader_refuses_a_normaliser_the_npz_lacks(exports, tmp_path):
    _, _, out = exports("goal_norm")
    edited_copy(out, tmp_path, lambda meta: meta["network"]["input"].update(shift="missing"))
    with pytest.raises(ValueError, match="no array 'missing'"):
        load_exported(tmp_path / "policy.npz")


def test_cli_help_is_written_for_users_and_lists_export(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--help"])
    assert stop.value.code == 0
    text = capsys.readouterr().out
    assert "collision avoidance" in text and "export" in text and "Thin:" not in text


class _StackPolicy:
    """The training stack's deterministic actor as an evaluation ``Policy``."""

    needs_observation = True

    def __init__(self, stack: InferencePolicy) -> None:
        self.stack = stack

    def reset(self, env) -> None:
        pass

    def act(self, env, obs):
        return self.stack.act(obs, deterministic=True)


def test_deploy_safety_filter_matches_the_evaluation_filter_step_by_step(exports):
    """A MuJoCo episode driven by evaluation's SafetyFilteredPolicy (the filter over the env's
    state); at every step each moving robot's RobotPolicy filter, fed only what that robot knows
    (parked neighbours flagged), lets through exactly the same action, and its act() gives the
    wheel speeds of that action. policy.json records the settings; safety=True uses them."""
    from rvop_dist.eval.policies import SafetyFilteredPolicy
    from rvop_dist.safety import SafetyConfig

    cfg, run_dir, out = exports("goal_norm")
    meta = json.loads(out.with_suffix(".json").read_text())
    assert {k: meta["safety"][k] for k in ("margin", "horizon", "obstacle_horizon")} == {
        "margin": cfg.safety.margin,
        "horizon": cfg.safety.horizon,
        "obstacle_horizon": cfg.safety.obstacle_horizon,
    }
    assert RobotPolicy.load(out.with_suffix(".npz"), safety=True).safety == SafetyConfig.of(cfg.safety)
    assert RobotPolicy.load(out.with_suffix(".npz")).safety is None  # opt-in
    settings = SafetyConfig(margin=0.1, horizon=2.0)  # cautious, so that the filter acts often
    state, _ = load_checkpoint(run_dir)
    stack = InferencePolicy(180, 2, [64, 64])
    stack.set_weights(PolicyWeights(0, {k: v.numpy() for k, v in state["actor"].items()}))
    robot = RobotPolicy.load(out.with_suffix(".npz"), safety=settings)
    policy = SafetyFilteredPolicy(_StackPolicy(stack), cfg.env, settings)

    env = MultiRobotEnv(cfg.env)
    obs = env.reset(seed=11)
    policy.reset(env)
    n, checked, changed = env.num_robots, 0, 0
    for _ in range(40):
        raw = stack.act(obs, deterministic=True)
        filtered = policy.act(env, obs)
        sim = env.sim
        for i in np.flatnonzero(~env.reached):
            own = [*sim.positions[i], sim.headings[i], *sim.velocities[i], sim.yaw_rates[i]]
            others = [j for j in range(n) if j != i]
            neighbours = [[*sim.positions[j], *sim.velocities[j], *env.goals[j]] for j in others]
            parked = env.reached[others]
            command = robot.act(own, env.goals[i], neighbours, env.layout.obstacles, parked=parked)
            executed, did = robot.safe_action(raw[i], own, neighbours, parked)
            # the same filter: evaluation runs the compiled kernel where numba is installed, the
            # robot the numpy path; they agree to rounding (tests/test_safety_fast.py)
            np.testing.assert_allclose(executed, filtered[i], atol=1e-12, rtol=0)
            changed += did
            # act() runs the numpy actor (within 1e-6 of torch's), then the same filter and controller
            np.testing.assert_allclose(command.action, filtered[i], atol=1e-4, rtol=0)
            same_controller = wheel_speeds(
                np.clip(command.action.astype(np.float64), -1, 1)[None] * cfg.env.robot.max_speed,
                robot=cfg.env.robot,
                control=cfg.env.control,
            )
            np.testing.assert_allclose(
                [command.wheel_left, command.wheel_right], same_controller[0], atol=1e-4
            )
            checked += 1
        result = env.step(filtered)
        obs = result.obs
        if result.episode_over:
            break
    assert checked >= 6 * 20 and changed > 0
    assert policy.counts.acted == changed and policy.counts.steps == checked
