"""Every ``cluster/*.yaml`` passes Ray's own schema and config preparation, offline.

What runs: ``jsonschema`` against ``ray/autoscaler/ray-schema.json``, then Ray's
``prepare_config`` (defaults merge, setup-command merge, min/max workers) and
``validate_config``. For the local provider also Ray's full ``_bootstrap_config`` (what
``ray up`` does before SSH). For AWS the provider steps (instance-type autodetection, IAM/key
pair/subnet/AMI checks) need boto3 and an account, so they are not run here.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import shlex
import subprocess
import tomllib
from pathlib import Path

import jsonschema
import pytest
import ray
import yaml
from ray.autoscaler._private.util import prepare_config, validate_config

ROOT = Path(__file__).resolve().parents[1]
CLUSTER = ROOT / "cluster"
YAMLS = sorted(CLUSTER.glob("*.yaml"))
SCHEMA = json.loads((Path(ray.autoscaler.__file__).parent / "ray-schema.json").read_text())


def _pin(name: str) -> str:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    return next(d for d in deps if re.match(rf"{re.escape(name)}\b", d))


def _load(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


def test_both_cluster_configs_exist():
    assert {p.name for p in YAMLS} >= {"local.yaml", "aws.yaml"}


@pytest.mark.parametrize("path", YAMLS, ids=lambda p: p.name)
def test_matches_ray_schema_and_preparation(path):
    raw = _load(path)
    jsonschema.validate(raw, SCHEMA)
    prepared = prepare_config(raw)
    validate_config(prepared)
    jsonschema.validate(prepared, SCHEMA)


def test_local_config_bootstraps_like_ray_up(tmp_path, monkeypatch):
    from ray.autoscaler._private.commands import _bootstrap_config

    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))  # keep Ray's config cache out of /tmp
    raw = _load(CLUSTER / "local.yaml")
    resolved = _bootstrap_config(raw, no_config_cache=True)
    node_type = resolved["available_node_types"][resolved["head_node_type"]]
    workers = len(raw["provider"]["worker_ips"])
    assert node_type["min_workers"] == node_type["max_workers"] == resolved["max_workers"] == workers


@pytest.mark.parametrize("path", YAMLS, ids=lambda p: p.name)
def test_setup_installs_pinned_torch_then_package_at_pinned_ray(path):
    prepared = prepare_config(_load(path))
    for key in ("head_setup_commands", "worker_setup_commands"):
        commands = "\n".join(prepared[key])
        torch_pin, ray_pin = _pin("torch").split(",")[0].replace(">=", "=="), _pin("ray")
        assert ray_pin == f"ray[default]=={ray.__version__}", "local Ray must match the cluster's"
        assert f'"{ray_pin}"' in commands and torch_pin in commands
        assert commands.index(torch_pin) < commands.index(ray_pin), "torch must be installed first"
        assert "download.pytorch.org/whl/cpu" in commands
        mount = next(iter(prepared["file_mounts"]))
        assert f"-e {mount}" in commands and prepared["file_mounts"][mount] == "."


@pytest.mark.parametrize("path", YAMLS, ids=lambda p: p.name)
def test_dashboard_stays_on_localhost(path):
    start = " ".join(prepare_config(_load(path))["head_start_ray_commands"])
    assert "--dashboard-host=127.0.0.1" in start or "--include-dashboard=false" in start
    assert "0.0.0.0" not in start


@pytest.mark.parametrize("path", [*YAMLS, CLUSTER / "README.md"], ids=lambda p: p.name)
def test_no_credentials(path):
    text = path.read_text()
    for pattern in (
        r"AKIA[0-9A-Z]{16}",
        r"aws_secret_access_key",
        r"aws_access_key_id\s*[:=]",
        r"PRIVATE KEY-----",
        r"(?i)password\s*:",
    ):
        assert not re.search(pattern, text), pattern
    if path.suffix == ".yaml":
        assert "ssh_private_key" not in _load(path).get("auth", {})


def test_aws_has_cpu_workers_and_one_gpu_learner_type():
    cfg = _load(CLUSTER / "aws.yaml")
    types = cfg["available_node_types"]
    learners = {k: v for k, v in types.items() if v["resources"].get("learner")}
    assert len(learners) == 1
    (learner,) = learners.values()
    assert re.match(r"(g|p)\d", learner["node_config"]["InstanceType"]), "learner needs a GPU instance"
    assert learner.get("min_workers", 0) >= 1 and learner.get("max_workers", 0) >= 1
    cpu = [v for k, v in types.items() if k != cfg["head_node_type"] and k not in learners]
    assert cpu and all(re.match(r"(c|m)\d", v["node_config"]["InstanceType"]) for v in cpu)


def test_every_image_id_line_is_commented():
    lines = (CLUSTER / "aws.yaml").read_text().splitlines()
    for i, line in enumerate(lines):
        if "ImageId" in line and not line.lstrip().startswith("#"):
            assert "#" in line or lines[i - 1].lstrip().startswith("#"), line


def _run_with_fakes(tmp_path: Path, command: str, *, gpu: bool) -> list[list[str]]:
    """Run one YAML shell command with fake ``ray``/``pip``/``nvidia-smi``; return their argv."""
    bin_dir, log = tmp_path / "bin", tmp_path / "calls.jsonl"
    bin_dir.mkdir(exist_ok=True)
    log.write_text("")
    dump = "import json,sys; print(json.dumps(sys.argv[1:]))"
    recorder = f'#!/bin/sh\npython3 -c "{dump}" "$(basename $0)" "$@" >> {log}\n'
    for name in ("ray", "pip"):
        (bin_dir / name).write_text(recorder)
        (bin_dir / name).chmod(0o755)
    (bin_dir / "nvidia-smi").write_text(f"#!/bin/sh\nexit {0 if gpu else 1}\n")
    (bin_dir / "nvidia-smi").chmod(0o755)
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "RAY_HEAD_IP": "127.0.0.1"}
    subprocess.run(["bash", "-c", command], env=env, check=True, timeout=30)
    return [json.loads(line) for line in log.read_text().splitlines()]


@pytest.mark.parametrize("gpu", [False, True])
def test_local_start_commands_advertise_learner_only_on_gpu_machines(tmp_path, gpu):
    cfg = _load(CLUSTER / "local.yaml")
    for key in ("head_start_ray_commands", "worker_start_ray_commands"):
        (call,) = _run_with_fakes(tmp_path, cfg[key][-1], gpu=gpu)
        assert call[:2] == ["ray", "start"]
        flags = [a for a in call if a.startswith("--resources=")]
        if gpu:
            assert [json.loads(f.split("=", 1)[1]) for f in flags] == [{"learner": 1}]
        else:
            assert flags == []


@pytest.mark.parametrize("path", YAMLS, ids=lambda p: p.name)
@pytest.mark.parametrize("gpu", [False, True])
def test_torch_wheel_follows_the_gpu(tmp_path, path, gpu):
    (line,) = [c for c in _load(path)["setup_commands"] if "torch==" in c]
    (call,) = _run_with_fakes(tmp_path, line, gpu=gpu)
    assert call[:2] == ["pip", "install"] and "torch==2.13.0" in call
    assert ("https://download.pytorch.org/whl/cpu" in call) is (not gpu)


def readme_cli_calls(text: str) -> list[list[str]]:
    """Arguments of every ``rvop-dist ...`` call in the README's code (blocks and inline), also
    inside ``ray exec '...'`` quotes and after ``ray submit ... rvop_dist/cli.py --``."""
    blocks = re.findall(r"```\w*\n(.*?)```", text, flags=re.S)
    inline = re.findall(r"`([^`\n]+)`", re.sub(r"```.*?```", "", text, flags=re.S))
    lines = [ln for b in blocks for ln in re.sub(r"\\\n\s*", " ", b).splitlines()] + inline
    calls: list[list[str]] = []

    def collect(tokens: list[str]) -> None:
        for tok in tokens:
            if " " in tok and "rvop-dist " in tok:  # a quoted shell command
                collect(shlex.split(tok))
        for i, tok in enumerate(tokens):
            start = i + 1 if tok in ("rvop-dist", "rvop_dist/cli.py") else None
            if start is not None:
                args = list(itertools.takewhile(lambda t: t not in ("&&", ";", "|"), tokens[start:]))
                calls.append(args[1:] if args[:1] == ["--"] else args)

    for line in lines:
        collect(shlex.split(line, comments=True))
    return calls


def test_readme_commands_parse_and_their_configs_load():
    """What the README tells a user to run is accepted by the real CLI parser, and the config it
    builds (files, ``--set`` overrides) loads: a renamed flag or config key fails here."""
    from rvop_dist.cli import build_parser
    from rvop_dist.config import load_config

    text = (CLUSTER / "README.md").read_text()
    calls = [c for c in readme_cli_calls(text) if "..." not in c and c != ["launch"]]
    assert len(calls) >= 4, calls  # the two launches, the ray submit and the resume
    for call in calls:
        try:
            args = build_parser().parse_args(call)
        except SystemExit:
            pytest.fail(f"cluster/README.md: rvop-dist {' '.join(call)}: rejected by the CLI")
        if args.command == "launch" and not args.resume:  # a resumed run reads its own config
            files = [ROOT / re.sub(r"^rvop-dist/", "", c) for c in args.config]  # submit: from ~
            load_config(files, args.overrides)
    for ref in re.findall(r"cluster/[\w.-]+\.yaml", text):
        assert (ROOT / ref).is_file(), ref
