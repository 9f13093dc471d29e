"""Config tree: strict loading, suggestions, overrides, round trip, every shipped config loads."""

from __future__ import annotations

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
    assert Config().sac.network_sizes != () and from_dict(Config, {"sac": {"preset": "paper"}}).sac.network_sizes == (1024,) * 4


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
