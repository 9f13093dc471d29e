"""The exported actor in plain numpy: ``policy.npz`` (weights) + ``policy.json`` (what they mean).

``rvop-dist export`` writes both (``rvop_dist/export.py``). The network takes the raw observation
and first applies the actor's input transform (JSON ``network.input``, as
``rvop_dist.sac.networks.network_input``):

1. when ``normalize``: x = clip((obs - shift) * scale, -clip, clip), with the npz arrays named
   by ``shift`` / ``scale`` (``(obs_dim,)``, float32); otherwise x = obs;
2. when ``goal_features``: g = obs[:, 0:2] (the raw goal vector), d = |g|, and the trunk input
   is concat(x, g / max(d, 1e-6), tanh(d)): obs_dim + 3 columns.

Then one weight matrix ``(out, in)`` and one bias ``(out,)`` per layer, float32, named in the
JSON's ``network.layers`` list in evaluation order: the ReLU trunk, then the mean head, whose
output goes through tanh. That is the SAC actor's deterministic action tanh(mu); the log-std
head is not exported (a robot never samples).

Loaded with ``allow_pickle=False``: a weights file cannot run code. The npz must match the JSON's
``weights_sha256`` (an export whose JSON has none, from before the hash, loads with a warning), and
every array must be finite: a NaN weight would give a NaN command on every step.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

log = logging.getLogger(__name__)

FORMAT = "rvop-dist-policy"
# 2: the input transform (normaliser, goal features) is exported. Version 1 files lack it, so a
# version-1 export of a normalised or goal-feature actor is wrong: they are refused, not guessed at.
FORMAT_VERSION = 2
ACTIVATIONS = ("relu", "tanh")
GOAL_FEATURES = 3  # goal unit vector (2) + tanh(goal distance), as rvop_dist.sac.networks.GOAL_FEATURES
GOAL_MIN_DISTANCE = 1e-6  # the unit vector's denominator floor, as in network_input


class ExportFileError(ValueError):
    """An export's files do not fit together or cannot be used; the message names the files."""


def exported_paths(path: str | Path) -> tuple[Path, Path]:
    """(npz, json) of an export, from any of its files' paths (``policy.onnx``, ``.npz`` or
    ``.json``) or the folder that holds ``policy.npz`` (what ``rvop-dist export`` writes)."""
    path = Path(path)
    if path.is_dir():
        if not (path / "policy.npz").is_file():
            raise FileNotFoundError(
                f"{path}: a folder without policy.npz; give an export's policy.npz, .json or .onnx "
                "(or the folder rvop-dist export wrote them to)"
            )
        path = path / "policy.npz"
    return path.with_suffix(".npz"), path.with_suffix(".json")


@dataclass(frozen=True)
class Layer:
    weight: npt.NDArray[np.float32]  # (out, in), as torch's nn.Linear stores it
    bias: npt.NDArray[np.float32]  # (out,)
    activation: str  # "relu" or "tanh"


@dataclass(frozen=True)
class InputNormalizer:
    """x = clip((obs - shift) * scale, -clip, clip), per observation column."""

    shift: npt.NDArray[np.float32]  # (obs_dim,)
    scale: npt.NDArray[np.float32]  # (obs_dim,)
    clip: float


class ActorNetwork:
    """obs (N, obs_dim) or (obs_dim,) -> action (N, act_dim) / (act_dim,) float32 in [-1, 1].

    ``obs_dim`` is the observation's width; with ``goal_features`` the first layer takes
    obs_dim + 3 inputs. float32 throughout, like the torch actor and the ONNX graph (on the
    paper-size network the three agree to ~1e-7).
    """

    def __init__(
        self,
        layers: Sequence[Layer],
        *,
        normalizer: InputNormalizer | None = None,
        goal_features: bool = False,
    ) -> None:
        if not layers:
            raise ValueError("an actor network needs at least one layer")
        for k, (prev, layer) in enumerate(itertools.pairwise(layers), start=1):
            if layer.weight.shape[1] != prev.weight.shape[0]:
                raise ValueError(
                    f"layer {k} takes {layer.weight.shape[1]} inputs, layer {k - 1} gives "
                    f"{prev.weight.shape[0]}"
                )
        self.layers = list(layers)
        self.goal_features = bool(goal_features)
        self.obs_dim = int(layers[0].weight.shape[1]) - GOAL_FEATURES * self.goal_features
        self.act_dim = int(layers[-1].weight.shape[0])
        if self.obs_dim < 2:
            raise ValueError(f"layer 0 takes {layers[0].weight.shape[1]} inputs: too few for goal features")
        if normalizer is not None:
            shapes = (normalizer.shift.shape, normalizer.scale.shape)
            if shapes != ((self.obs_dim,), (self.obs_dim,)):
                raise ValueError(
                    f"normaliser shift/scale have shapes {shapes}, the network takes obs_dim {self.obs_dim}"
                )
        self.normalizer = normalizer
        # transposed once: x @ W.T is then a plain contiguous matmul per call
        self._weights_t = [np.ascontiguousarray(layer.weight.T) for layer in layers]

    def __call__(self, obs: npt.ArrayLike) -> npt.NDArray[np.float32]:
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        x = x.reshape(1, -1) if single else x
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(
                f"obs must have shape (N, {self.obs_dim}) or ({self.obs_dim},), got {np.shape(obs)}"
            )
        x = self.input_features(x)
        for layer, weight_t in zip(self.layers, self._weights_t, strict=True):
            x = x @ weight_t + layer.bias
            x = np.maximum(x, 0.0) if layer.activation == "relu" else np.tanh(x)
        return x[0] if single else x

    def input_features(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        """(N, obs_dim) raw float32 observations -> the first layer's input (module docstring)."""
        x = obs
        if self.normalizer is not None:
            clip = np.float32(self.normalizer.clip)
            x = np.clip((obs - self.normalizer.shift) * self.normalizer.scale, -clip, clip)
        if not self.goal_features:
            return x
        goal = obs[:, :2]
        distance = np.sqrt(np.square(goal).sum(axis=1, keepdims=True))
        unit = goal / np.maximum(distance, np.float32(GOAL_MIN_DISTANCE))
        return np.concatenate([x, unit, np.tanh(distance)], axis=1)


def load_exported(path: str | Path) -> tuple[ActorNetwork, dict[str, Any]]:
    """(network, metadata) from an export's ``.npz`` + ``.json`` pair (either path, or the .onnx)."""
    npz_path, json_path = exported_paths(path)
    for p in (npz_path, json_path):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: missing (an export is policy.onnx + policy.npz + policy.json)")
    meta = _read_metadata(json_path)
    try:
        return _build(meta, npz_path, json_path)
    except (KeyError, TypeError, IndexError) as err:  # a field missing or of the wrong kind
        raise ExportFileError(
            f"{json_path}: field {err} is missing or malformed (export again with rvop-dist export)"
        ) from None


def _read_metadata(json_path: Path) -> dict[str, Any]:
    try:
        meta = json.loads(json_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ExportFileError(f"{json_path}: not valid JSON ({err})") from None
    if not isinstance(meta, dict):
        raise ExportFileError(f"{json_path}: expected a JSON object, got {type(meta).__name__}")
    return meta


def _build(meta: dict[str, Any], npz_path: Path, json_path: Path) -> tuple[ActorNetwork, dict[str, Any]]:
    check_format(meta, json_path)
    check_weights_hash(meta, npz_path, json_path)
    layers = []
    with np.load(npz_path, allow_pickle=False) as arrays:
        for key in arrays.files:
            if not np.isfinite(arrays[key]).all():
                raise ExportFileError(f"{npz_path}: array {key!r} is not finite (holds nan or inf)")
        normalizer, goal_features = input_transform(meta["network"]["input"], arrays, npz_path, json_path)
        for k, spec in enumerate(meta["network"]["layers"]):
            if spec["activation"] not in ACTIVATIONS:
                raise ExportFileError(
                    f"{json_path}: network.layers[{k}].activation {spec['activation']!r}, "
                    f"expected one of {ACTIVATIONS}"
                )
            for key in (spec["weight"], spec["bias"]):
                if key not in arrays:
                    raise ExportFileError(
                        f"{npz_path}: no array {key!r} (named in {json_path.name} layer {k})"
                    )
            weight = arrays[spec["weight"]].astype(np.float32)
            bias = arrays[spec["bias"]].astype(np.float32)
            if weight.ndim != 2 or bias.shape != (weight.shape[0],):
                raise ExportFileError(
                    f"{npz_path}: layer {k} has weight {weight.shape} and bias {bias.shape}"
                )
            layers.append(Layer(weight, bias, spec["activation"]))
    network = ActorNetwork(layers, normalizer=normalizer, goal_features=goal_features)
    expected = (meta["network"]["obs_dim"], meta["network"]["act_dim"])
    if (network.obs_dim, network.act_dim) != tuple(expected):
        raise ExportFileError(
            f"{npz_path}: weights map {network.obs_dim} -> {network.act_dim}, "
            f"{json_path.name} says {expected[0]} -> {expected[1]}"
        )
    return network, meta


def check_weights_hash(meta: dict[str, Any], npz_path: Path, json_path: Path) -> None:
    """The npz must be the one the JSON describes: a copy from another export, or a half-copied
    pair, would otherwise run other weights under this metadata."""
    expected = meta.get("weights_sha256")
    if expected is None:
        log.warning(
            "%s has no weights_sha256 (an older export): %s is loaded unchecked", json_path, npz_path.name
        )
        return
    digest = hashlib.sha256(npz_path.read_bytes()).hexdigest()
    if digest != expected:
        raise ExportFileError(
            f"{npz_path} does not match {json_path}: its SHA-256 is {digest[:12]}..., weights_sha256 says "
            f"{str(expected)[:12]}... (files from different exports? re-export or copy all three together)"
        )


def check_format(meta: dict[str, Any], json_path: Path) -> None:
    """Refuse another format or a format version this runtime does not read."""
    if meta.get("format") != FORMAT:
        raise ExportFileError(
            f"{json_path}: format {meta.get('format')!r}, expected {FORMAT!r} (not an rvop-dist export)"
        )
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        why = (
            "version 1 exports lack the actor's input transform (observation normaliser, goal features), "
            "so they can be silently wrong"
            if version == 1
            else "it was written by another rvop-dist"
        )
        raise ExportFileError(
            f"{json_path}: format_version {version!r}, this runtime reads version {FORMAT_VERSION} only "
            f"({why}); re-export the checkpoint with this rvop-dist (rvop-dist export)"
        )


def input_transform(
    spec: dict[str, Any], arrays: Any, npz_path: Path, json_path: Path
) -> tuple[InputNormalizer | None, bool]:
    """(normaliser or None, goal_features) from the JSON's ``network.input`` and the npz."""
    normalizer = None
    if spec["normalize"]:
        for key in (spec["shift"], spec["scale"]):
            if key not in arrays:
                raise ExportFileError(
                    f"{npz_path}: no array {key!r} (the normaliser in {json_path.name} network.input)"
                )
        clip = float(spec["clip"])
        if not clip > 0:
            raise ExportFileError(
                f"{json_path}: network.input.clip {spec['clip']!r}, expected a positive number"
            )
        shift, scale = (arrays[spec[key]].astype(np.float32) for key in ("shift", "scale"))
        normalizer = InputNormalizer(shift, scale, clip)
    return normalizer, bool(spec["goal_features"])
