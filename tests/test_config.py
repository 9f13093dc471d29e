"""Config tree: strict loading, suggestions, overrides, round trip, every shipped config loads."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import pytest
import yaml

from rvop_dist.config import Config, ConfigError, dump_config, from_dict, load_config, to_dict

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"))


def test_defaults_match_the_spec():
    cfg = Config()
    assert cfg.env.obs.obs_dim == 180
    assert cfg.env.robot.servo_gain == pytest.approx(7.0)
    assert cfg.env.robot.max_wheel_speed == pytest.approx(25.0)
    assert cfg.env.max_steps == 750  # 30 s at 25 Hz
    assert cfg.sac.gamma == 0.99 and cfg.sac.tau == 0.005
    assert (
        Config().sac.network_sizes != ()
        and from_dict(Config, {"sac": {"preset": "paper"}}).sac.network_sizes == (1024,) * 4
    )


def test_unknown_key_is_rejected_with_a_suggestion(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("sac:\n  learning_rate: 0.1\n")
    with pytest.raises(ConfigError, match=r"unknown key 'sac.learning_rate'"):
        load_config([path])
    with pytest.raises(ConfigError, match=r"did you mean 'batch_size'"):
        load_config(overrides=["sac.batchsize=3"])
    with pytest.raises(ConfigError, match=r"unknown key 'enviroment'; valid keys: env, sac"):
        load_config(overrides=["enviroment.scene=2-0"])


def test_wrong_types_and_choices_name_the_key():
    with pytest.raises(ConfigError, match=r"sac.batch_size: expected an integer"):
        load_config(overrides=["sac.batch_size=abc"])
    with pytest.raises(ConfigError, match=r"env.obs.apex: 'rov' is not one of .*did you mean 'rvo'"):
        load_config(overrides=["env.obs.apex=rov"])
    with pytest.raises(ConfigError, match=r"must be > 0"):
        load_config(overrides=["sac.lr=0"])
    with pytest.raises(ConfigError, match=r"expected KEY=VALUE"):
        load_config(overrides=["sac.lr"])
    with pytest.raises(ConfigError, match=r"not found"):
        load_config(["/nonexistent/x.yaml"])


def test_later_sources_override_earlier_ones(tmp_path):
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("sac: {lr: 0.1, batch_size: 64}\nenv: {control: {hz: 10}}\n")
    b.write_text("sac: {lr: 0.2}\n")
    cfg = load_config([a, b], ["sac.batch_size=128", "sac.hidden_sizes=[8, 8]", "sac.preset=custom"])
    assert (cfg.sac.lr, cfg.sac.batch_size, cfg.env.control.hz) == (0.2, 128, 10.0)
    assert cfg.sac.network_sizes == (8, 8)


def test_yaml_round_trip(tmp_path):
    cfg = load_config([p for p in CONFIGS if p.name == "curriculum.yaml"], ["sac.lr=3e-4"])
    dump_config(cfg, tmp_path / "config.yaml")
    assert load_config([tmp_path / "config.yaml"]) == cfg
    assert yaml.safe_load((tmp_path / "config.yaml").read_text()) == to_dict(cfg)


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_shipped_config_loads(path):
    load_config([path])


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("sac.gamma=1.5", r"sac\.gamma: must be < 1, got 1\.5"),
        ("sac.tau=0", r"sac\.tau: must be > 0"),
        ("sac.batch_size=0", r"sac\.batch_size: must be >= 1, got 0"),
        ("sac.hidden_sizes=[32, 0]", r"sac\.hidden_sizes: must each be >= 1"),
        ("train.total_env_steps=-5", r"train\.total_env_steps: must be >= 1"),
        ("env.reward.reach_distance=-0.1", r"env\.reward\.reach_distance: must be > 0"),
        ("run.checkpoint_minutes=-1", r"run\.checkpoint_minutes: must be > 0"),
        ("run.seed=-1", r"run\.seed: must be >= 0"),
        ("env.episode_seconds=0", r"env\.episode_seconds: must be > 0"),
        ("env.episode_seconds=.nan", r"env\.episode_seconds: must be a finite number"),
        ("env.episode_seconds=0.01", r"env\.episode_seconds: 0\.01 s is less than one control step"),
        ("rollout.steps_per_chunk=0", r"rollout\.steps_per_chunk: must be >= 1"),
        ("rollout.num_workers=-1", r"rollout\.num_workers: must be >= 0"),
        ("resources.torch_threads=0", r"resources\.torch_threads: must be >= 1"),
        ("resources.learner_device=gpu", r"resources\.learner_device: 'gpu' is not cpu, cuda or cuda:N"),
        ("replay.capacity=1", r"replay\.capacity: 1 is fewer than one row per shard"),
        (  # two shards of 150 rows cannot hold a batch of 256: the same rows trained on again and again
            "replay.capacity=300",
            r"replay\.capacity: 300 rows over 2 shard\(s\) is 150 per shard, below sac\.batch_size 256; "
            r"expected at least 512",
        ),
        ("env.scene=2-22", r"env\.scene: unknown scene '2-22' \(did you mean '2-2'"),
        (
            "train.curriculum=[{until_env_steps: 5, scenes: {0-9: 1}}]",
            r"train\.curriculum\[0\]\.scenes: unknown scene",
        ),
        (
            "train.curriculum=[{until_env_steps: 5, scenes: {}}]",
            r"train\.curriculum\[0\]\.scenes: needs at least one",
        ),
        ("env.gate_ratio=1.5", r"env\.gate_ratio: must be < 1"),
        ("sac.hidden_sizes=[5000]", r"sac\.hidden_sizes: must each be <= 4096, got 5000"),
        ("sac.hidden_sizes=[8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8]", r"17 layers; at most 16"),
    ],
)
def test_ranges_are_checked_at_load_with_the_dotted_key(override, message):
    extra = ["replay.num_shards=2"] if override.startswith("replay.capacity") else []
    with pytest.raises(ConfigError, match=message):
        load_config(overrides=[override, *extra])


def test_replay_in_learner_refuses_cpus_of_its_own():
    load_config(overrides=["resources.replay_in_learner=true"])  # shares the learner's bundle
    message = r"resources\.replay_cpus: 0\.5 CPUs per shard, but replay_in_learner"
    with pytest.raises(ConfigError, match=message):
        load_config(overrides=["resources.replay_in_learner=true", "resources.replay_cpus=0.5"])


def test_direct_construction_names_the_dotted_key_too():
    from rvop_dist.config import RobotConfig, SACConfig

    with pytest.raises(ConfigError, match=r"^sac\.batch_size: must be >= 1, got 0$"):
        SACConfig(batch_size=0)
    with pytest.raises(ConfigError, match=r"^env\.robot\.radius: must be > 0"):
        RobotConfig(radius=-1.0)


def test_cuda_learner_without_cuda_fails_in_local_mode_only(monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(
        ConfigError, match=r"resources\.learner_device: 'cuda', but torch finds no CUDA device"
    ):
        load_config(overrides=["resources.learner_device=cuda"])
    # On Ray the learner may sit on a GPU node; the placement check looks for it there.
    assert load_config(overrides=["resources.learner_device=cuda", "rollout.num_workers=2"])


def test_yaml_numbers_in_exponent_form_and_duplicate_keys(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("sac:\n  lr: 3e-4\n  alpha_lr: 1E-3\n")
    cfg = load_config([path], ["sac.tau=1e-2"])
    assert (cfg.sac.lr, cfg.sac.alpha_lr, cfg.sac.tau) == (3e-4, 1e-3, 1e-2)
    path.write_text("sac:\n  lr: 0.1\n  batch_size: 64\n  lr: 0.2\n")
    with pytest.raises(
        ConfigError, match=r"c\.yaml: not valid YAML: .*key 'lr' given twice \(first on line 2\)"
    ):
        load_config([path])


def test_every_field_has_help_and_every_section_a_docstring():
    from rvop_dist.config import _section_path

    def walk(cls):
        assert cls.__doc__ and not cls.__doc__.startswith(cls.__name__ + "("), cls  # not dataclass's default
        for f in dataclasses.fields(cls):
            hint = typing.get_type_hints(cls)[f.name]
            inner = typing.get_args(hint)[0] if typing.get_origin(hint) is tuple else hint
            if dataclasses.is_dataclass(inner):
                walk(inner)
            else:
                assert f.metadata.get("help"), f"{_section_path(cls)}{f.name} has no help text"

    walk(Config)


def test_describe_prints_help_and_loads_back(tmp_path, capsys):
    from rvop_dist import cli

    assert (
        cli.main(
            ["config", "show", "--config", str(CONFIGS[0].parent / "curriculum.yaml"), "--set", "sac.lr=3e-4"]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "  lr: 0.0003  # Adam learning rate of actor and critics [> 0]" in text
    assert "gamma: 0.99  # discount factor [>= 0, < 1]" in text
    assert "apex: rvo  # cone apex" in text and "[one of: rvo, vo]" in text
    path = tmp_path / "shown.yaml"
    path.write_text(text)
    assert load_config([path]) == load_config([CONFIGS[0].parent / "curriculum.yaml"], ["sac.lr=3e-4"])


def test_dead_field_is_gone():
    with pytest.raises(ConfigError, match=r"unknown key 'rollout\.weight_sync_every_chunks'"):
        load_config(overrides=["rollout.weight_sync_every_chunks=1"])


def test_safety_section_defaults_are_the_filters_and_set_overrides_them():
    from rvop_dist.config import ConfigError, load_config
    from rvop_dist.safety import SafetyConfig

    assert SafetyConfig.of(load_config([], []).safety) == SafetyConfig()
    cfg = load_config([], ["safety.margin=0.05", "safety.obstacle_horizon=0.5"])
    assert SafetyConfig.of(cfg.safety) == SafetyConfig(margin=0.05, horizon=1.0, obstacle_horizon=0.5)
    with pytest.raises(ConfigError, match="safety.horizon"):
        load_config([], ["safety.horizon=0"])


def test_a_config_file_of_megabytes_is_refused_before_it_is_parsed(tmp_path):
    """3,000,000 hidden sizes (9 MB of YAML) once took minutes of parsing before any check."""
    big = tmp_path / "big.yaml"
    big.write_text("sac:\n  hidden_sizes: [" + ", ".join(["8"] * 400_000) + "]\n")
    with pytest.raises(ConfigError, match=r"big\.yaml: 1\.1 MiB; a config is a few KB \(at most 1 MiB\)"):
        load_config([big])
