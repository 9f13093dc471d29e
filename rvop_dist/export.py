"""``rvop-dist export``: a checkpoint's deterministic actor, tanh(mu), for use outside this project.

Writes three files next to each other (``--out policy.onnx``):

* ``policy.onnx``: input ``obs`` float32 [N, obs_dim] (the raw observation: the actor's input
  transform is inside the graph), output ``action`` float32 [N, 2], N dynamic; ONNX opset
  ``ONNX_OPSET``, made by torch's torch.export-based exporter.
* ``policy.npz``: the same weights as plain float32 arrays, and the observation normaliser's
  shift and scale when it is active (``rvop_dist/deploy/network.py``).
* ``policy.json``: what the numbers mean: the input transform (normaliser, goal features), layer
  sizes and order, observation index map version and settings, robot and controller settings
  and the control rate the policy was trained at, and where it came from.

The checkpoint is read with the project's loader (``torch.load(weights_only=True)``); the robot
and observation settings come from the run's ``config.yaml`` next to the checkpoint, or from
``--config`` when exporting a bare checkpoint folder. A missing or empty run config is an error,
never a source of defaults, unless ``--allow-default-config`` asks for the defaults.

Nothing is replaced and nothing goes into a run or model folder: an ``--out`` whose .onnx, .npz or
.json already exists, or that lies inside a folder holding ``checkpoints/``, ``metrics.csv`` or
``learner.pt``, is refused. The three files are written to a temporary folder beside ``--out`` and
renamed into place at the end, so a failed export leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
import yaml
from torch import nn

from rvop_dist.config import Config, UserError, load_config, to_dict
from rvop_dist.deploy.network import FORMAT, FORMAT_VERSION, exported_paths
from rvop_dist.eval.policies import run_config_path
from rvop_dist.io import atomic_write, atomic_write_text, check_output_file
from rvop_dist.obs.observation import INDEX_MAP_VERSION, SELF_DIM, SLOT_DIM
from rvop_dist.sac.networks import (
    GOAL_FEATURES,
    OBS_CLIP,
    ObsNormalizer,
    TanhGaussianActor,
    has_goal_features,
    network_input,
)
from rvop_dist.train.checkpoint import (
    MANIFEST,
    CheckpointError,
    check_weights_fit_config,
    checkpoint_hash,
    latest_checkpoint,
    load_checkpoint,
)

log = logging.getLogger(__name__)

ONNX_OPSET = 18  # the lowest the torch.export-based exporter writes; onnxruntime >= 1.14 runs it
INPUT_NAME, OUTPUT_NAME = "obs", "action"
SHIFT_ARRAY, SCALE_ARRAY = "input_shift", "input_scale"


class FixedNormalizer(ObsNormalizer):
    """The actor's normaliser with its on/off switch read once, as a Python bool: torch.export
    cannot branch on the ``active`` buffer (a data-dependent guard), and an export is a snapshot."""

    shift: torch.Tensor
    scale: torch.Tensor

    def __init__(self, normalizer: ObsNormalizer) -> None:
        state = normalizer.state_dict()
        super().__init__(state["shift"].numel())
        self.load_state_dict(state)
        self.on = bool(state["active"])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return ((obs - self.shift) * self.scale).clamp(-OBS_CLIP, OBS_CLIP) if self.on else obs


class DeterministicActor(nn.Module):
    """obs (N, obs_dim) -> tanh(mu) (N, act_dim): the actor, input transform included, without its
    log-std head."""

    def __init__(self, actor: TanhGaussianActor) -> None:
        super().__init__()
        self.normalizer, self.goal_features = FixedNormalizer(actor.normalizer), actor.goal_features
        self.trunk, self.mu_head = actor.trunk, actor.mu_head

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.mu_head(self.trunk(network_input(obs, self.normalizer, self.goal_features))))


LEARNER_KEYS = ("obs_dim", "act_dim", "hidden_sizes", "actor")  # what an actor is built from


def check_learner_state(state: dict[str, Any], checkpoint: str | Path) -> None:
    """Raise ``CheckpointError`` naming the file and every missing key if ``state`` (a loaded
    learner.pt) is not an SACLearner state, e.g. another program's valid torch file."""
    missing = [key for key in LEARNER_KEYS if key not in state]
    if missing:
        raise CheckpointError(
            f"{_learner_file(checkpoint)} is not an rvop-dist learner state: missing keys "
            f"{', '.join(map(repr, missing))} (it holds {', '.join(map(repr, list(state)[:6])) or 'nothing'})"
        )


def _learner_file(checkpoint: str | Path) -> Path:
    """The learner.pt a checkpoint path or run directory resolves to (only for messages)."""
    path = Path(checkpoint)
    if (path / "checkpoints").is_dir():
        path = latest_checkpoint(path) or path
    return path / "learner.pt"


def load_actor(checkpoint: str | Path) -> tuple[TanhGaussianActor, dict[str, Any], dict[str, Any]]:
    """(actor in eval mode, learner_state, counters) of a checkpoint folder or run directory (latest)."""
    state, counters = load_checkpoint(Path(checkpoint))
    check_learner_state(state, checkpoint)
    obs_dim, weights = int(state["obs_dim"]), state["actor"]
    try:
        actor = TanhGaussianActor(
            obs_dim,
            int(state["act_dim"]),
            list(state["hidden_sizes"]),
            goal_features=has_goal_features(weights, obs_dim),  # the input layer is read from the weights
        )
        actor.load_state_dict(weights, strict=True)
    except (RuntimeError, KeyError, TypeError, ValueError) as err:  # torch's shape report is many lines
        reason = " ".join(str(err).split())[:300]
        raise CheckpointError(
            f"{_learner_file(checkpoint)}: its actor weights do not fit obs_dim {obs_dim}, "
            f"hidden_sizes {state['hidden_sizes']} ({reason})"
        ) from None
    return actor.eval().requires_grad_(False), state, counters


ALLOW_DEFAULTS = "--allow-default-config"


def export_config(
    checkpoint: str | Path,
    paths: Sequence[str | Path] = (),
    overrides: Sequence[str] = (),
    *,
    allow_defaults: bool = False,
) -> Config:
    """Defaults, then the run's config.yaml, then ``paths`` and ``overrides``.

    The run's config must exist and hold settings; without it, a non-empty ``paths`` file must
    stand in (the training config). Defaults, even with ``--set`` overrides, could silently
    describe another robot radius, sensing range or control rate than the policy was trained
    with, so they need ``allow_defaults``."""
    # trusted two folders up only inside a run's checkpoints/ or kept/ (run_config_path's rule)
    found = run_config_path(checkpoint, allow_empty=allow_defaults)
    if found is not None and _is_empty_yaml(found):
        if not allow_defaults:
            raise UserError(
                f"{found} is empty, so the export would record the default robot radius, sensing range "
                f"and control rate; pass the run's training config with --config, or {ALLOW_DEFAULTS} "
                "to export the defaults on purpose"
            )
        found = None
    if found is None and not any(not _is_empty_yaml(Path(p)) for p in paths if Path(p).is_file()):
        if not allow_defaults:
            raise UserError(
                f"{checkpoint}: no config.yaml of its run found (looked in it, and in RUN_DIR for "
                "RUN_DIR/checkpoints/ckpt-* and RUN_DIR/kept/ckpt-*); pass the training config with "
                "--config RUN_DIR/config.yaml so the export records the right robot and rate, or "
                f"{ALLOW_DEFAULTS} to export the defaults"
            )
        log.warning("%s: exporting with the default config (%s)", checkpoint, ALLOW_DEFAULTS)
    return load_config([*([found] if found else []), *paths], overrides)


def _is_empty_yaml(path: Path) -> bool:
    """True for a file with no settings (blank or only comments); a broken file is load_config's to report."""
    try:
        return yaml.safe_load(path.read_text()) in (None, {})
    except yaml.YAMLError:
        return False


def layer_arrays(actor: TanhGaussianActor) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """The deterministic path's weights as named float32 arrays, and their JSON layer list."""
    linears = [m for m in actor.trunk if isinstance(m, nn.Linear)] + [actor.mu_head]
    arrays: dict[str, np.ndarray] = {}
    layers = []
    for k, linear in enumerate(linears):
        last = k == len(linears) - 1
        weight, bias = f"layer{k}_weight", f"layer{k}_bias"
        arrays[weight] = linear.weight.detach().cpu().numpy().astype(np.float32)
        arrays[bias] = linear.bias.detach().cpu().numpy().astype(np.float32)
        layers.append(
            {
                "weight": weight,
                "bias": bias,
                "in": linear.in_features,
                "out": linear.out_features,
                "activation": "tanh" if last else "relu",
                "torch": "mu_head" if last else "trunk",
            }
        )
    return arrays, layers


def input_arrays(actor: TanhGaussianActor) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The input transform (``network_input``): the normaliser's float32 arrays when it is active,
    and the JSON ``network.input`` entry that says exactly what a runtime must compute."""
    buffers = actor.normalizer.state_dict()
    normalize = bool(buffers["active"])
    arrays: dict[str, np.ndarray] = {}
    steps = []
    if normalize:
        arrays[SHIFT_ARRAY] = buffers["shift"].detach().cpu().numpy().astype(np.float32)
        arrays[SCALE_ARRAY] = buffers["scale"].detach().cpu().numpy().astype(np.float32)
        steps.append("x = clip((obs - shift) * scale, -clip, clip), per column (shift, scale: npz arrays)")
    else:
        steps.append("x = obs")
    if actor.goal_features:
        steps.append(
            "g = obs[:, 0:2] (the raw goal vector, not normalised), d = sqrt(g0^2 + g1^2); "
            f"x = concat(x, g / max(d, 1e-6), tanh(d)): obs_dim + {GOAL_FEATURES} columns"
        )
    spec = {
        "normalize": normalize,
        "shift": SHIFT_ARRAY if normalize else None,
        "scale": SCALE_ARRAY if normalize else None,
        "clip": OBS_CLIP if normalize else None,
        "goal_features": actor.goal_features,
        "formula": steps,
        "trunk_in": actor.obs_dim + GOAL_FEATURES * actor.goal_features,
        "torch": "rvop_dist.sac.networks.network_input",
    }
    return arrays, spec


def export_metadata(
    cfg: Config,
    state: dict[str, Any],
    counters: dict[str, Any],
    layers: list[dict[str, Any]],
    network_input_spec: dict[str, Any],
    *,
    checkpoint: str | Path,
    onnx_name: str,
    npz_sha256: str,
) -> dict[str, Any]:
    env = cfg.env
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "network": {
            "obs_dim": int(state["obs_dim"]),
            "act_dim": int(state["act_dim"]),
            "hidden_sizes": [int(h) for h in state["hidden_sizes"]],
            "input": network_input_spec,
            "layers": layers,
            "output": "tanh(mu): the SAC actor's deterministic action",
        },
        "action": "body-frame velocity command (x forward, y left) divided by robot.max_speed, in [-1, 1]",
        "observation": {
            "index_map_version": INDEX_MAP_VERSION,
            "self_dim": SELF_DIM,
            "slot_dim": SLOT_DIM,
            "max_entities": env.obs.max_entities,
            "sensing_range": env.obs.sensing_range,
            "apex": env.obs.apex,
            "safety_margin": env.obs.safety_margin,
            "index_map": "docs/method.md#observation-index-map",
        },
        "robot": {
            "radius": env.robot.radius,
            "max_speed": env.robot.max_speed,
            "wheel_radius": env.robot.wheel_radius,
            "wheel_separation": env.robot.wheel_separation,
            "added_mass": env.robot.added_mass,
        },
        "control": {**to_dict(env.control), "period_s": 1.0 / env.control.hz},
        # the safety filter's settings (config section safety), for RobotPolicy(safety=True): opt-in
        "safety": {**to_dict(cfg.safety), "filter": "rvop_dist.safety, off unless RobotPolicy(safety=...)"},
        "onnx": {
            "file": onnx_name,
            "opset": ONNX_OPSET,
            "input": f"{INPUT_NAME} float32 [N, {state['obs_dim']}], the raw observation (transform inside)",
            "output": f"{OUTPUT_NAME} float32 [N, {state['act_dim']}]",
        },
        "weights_sha256": npz_sha256,
        "source": {
            "checkpoint": str(checkpoint),
            "learner_version": int(state.get("version", 0)),
            "updates": counters.get("updates"),
            "env_steps": counters.get("env_steps"),
            "trained_scene": env.scene,
        },
    }


@dataclass(frozen=True)
class ExportedFiles:
    onnx: Path
    npz: Path
    json: Path


def export_policy(checkpoint: str | Path, out: str | Path, cfg: Config) -> ExportedFiles:
    """Write ``out`` (.onnx) and its .npz / .json siblings; every file is written atomically."""
    out = Path(out)
    if out.suffix.lower() != ".onnx":
        raise UserError(f"--out {out}: use a file name ending in .onnx (the .npz and .json go beside it)")
    npz_path, json_path = exported_paths(out)
    check_export_destination(out)
    actor, state, counters = load_actor(checkpoint)
    _, sha, hashed = checkpoint_hash(Path(checkpoint))
    manifest = sha if hashed == MANIFEST else None
    if manifest is None:  # nothing ties counters.json to these weights: name none rather than borrow
        counters = {}
    # the hidden sizes too where cfg is the run's own config.yaml (not the defaults on request)
    sizes = run_config_path(checkpoint, allow_empty=True) is not None
    check_weights_fit_config(state, cfg, checkpoint, sizes=sizes)
    arrays, layers = layer_arrays(actor)
    transform_arrays, input_spec = input_arrays(actor)
    arrays.update(transform_arrays)

    def write_npz(tmp: Path) -> None:
        with open(tmp, "wb") as fh:  # np.savez would append ".npz" to a path
            np.savez(fh, **cast(dict[str, Any], arrays))  # numpy's stub matches **ndarray to allow_pickle

    # All three are written in a temporary folder beside --out, then renamed into place (the JSON,
    # which holds the npz's hash, last): a failure leaves no partial export behind.
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        staged = [staging / p.name for p in (npz_path, out, json_path)]
        atomic_write(staged[0], write_npz)
        digest = hashlib.sha256(staged[0].read_bytes()).hexdigest()
        atomic_write(
            staged[1], lambda tmp: _write_onnx(DeterministicActor(actor), int(state["obs_dim"]), tmp)
        )
        meta = export_metadata(
            cfg,
            state,
            counters,
            layers,
            input_spec,
            checkpoint=checkpoint,
            onnx_name=out.name,
            npz_sha256=digest,
        )
        # the checkpoint's manifest (it ties learner.pt to counters.json), or "none"
        meta["source"]["manifest_sha256"] = manifest or "none: the checkpoint has no manifest.json"
        atomic_write_text(staged[2], json.dumps(meta, indent=2) + "\n")
        for src, dst in zip(staged, (npz_path, out, json_path), strict=True):
            os.replace(src, dst)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return ExportedFiles(out, npz_path, json_path)


def check_export_destination(out: Path) -> None:
    """Refuse, before any work, an ``--out`` that would replace a file or write into a run or model folder.

    One rule for the three files: none is ever replaced. An existing .onnx was already refused;
    its .npz and .json siblings are part of the same export, so they are refused too."""
    files = (out, *exported_paths(out))
    for path in files:
        if path.exists():
            names = ", ".join(p.name for p in files)
            raise UserError(
                f"--out {out}: {path} already exists (an export writes {names} and replaces none of them); "
                "remove it or choose another --out"
            )
    check_output_file(out, "--out")
    for folder in out.absolute().parents:
        if _is_run_or_model_folder(folder):
            raise UserError(
                f"--out {out}: {folder}: a run or model folder, which exports never write into; "
                f"choose an --out outside it, e.g. --out exports/{out.name}"
            )


def _is_run_or_model_folder(folder: Path) -> bool:
    """A run, a shipped model or a checkpoint folder. config.yaml alone is not enough: many
    projects keep one, and exports into them are fine."""
    return (
        (folder / "checkpoints").is_dir()
        or (folder / "metrics.csv").is_file()
        or (folder / "learner.pt").is_file()
    )


def _write_onnx(model: DeterministicActor, obs_dim: int, path: Path) -> None:
    try:
        import onnx  # noqa: F401  (the exporter needs onnx and onnxscript)
        import onnxscript  # noqa: F401
    except ImportError as err:
        raise RuntimeError(
            f"rvop-dist export needs the onnx and onnxscript packages ({err}); "
            "pip install 'rvop-dist[export]'"
        ) from err
    example = torch.zeros(2, obs_dim)  # batch 2, not 1: torch.export would specialise a size-1 batch
    with _quiet_exporter():
        program = torch.onnx.export(
            model.eval(),
            (example,),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_shapes=({0: torch.export.Dim("N")},),
            opset_version=ONNX_OPSET,
            dynamo=True,
            verbose=False,
        )
    if program is None:  # only without dynamo=True
        raise RuntimeError("torch.onnx.export returned no ONNX program")
    program.save(str(path))


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """The exporter logs its graph passes at INFO and warns about optional torchvision ops and
    its own deprecations; none of that concerns an MLP. Errors still raise."""
    loggers = [logging.getLogger(name) for name in ("torch.onnx", "torch.export", "onnx_ir", "onnxscript")]
    levels = [logger.level for logger in loggers]
    try:
        for logger in loggers:
            logger.setLevel(logging.ERROR)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            yield
    finally:
        for logger, level in zip(loggers, levels, strict=True):
            logger.setLevel(level)
