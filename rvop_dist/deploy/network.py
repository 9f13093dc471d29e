"""The exported actor in plain numpy: ``policy.npz`` (weights) + ``policy.json`` (what they mean).

``rvop-dist export`` writes both (``rvop_dist/export.py``). The npz holds one weight matrix
``(out, in)`` and one bias ``(out,)`` per layer, float32, named in the JSON's
``network.layers`` list in evaluation order: the ReLU trunk, then the mean head, whose output
goes through tanh. That is the SAC actor's deterministic action tanh(mu); the log-std head is
not exported (a robot never samples).

Loaded with ``allow_pickle=False``: a weights file cannot run code.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

FORMAT = "rvop-dist-policy"
FORMAT_VERSION = 1
ACTIVATIONS = ("relu", "tanh")


def exported_paths(path: str | Path) -> tuple[Path, Path]:
    """(npz, json) of an export, from any of its files' paths (``policy.onnx``, ``.npz`` or ``.json``)."""
    path = Path(path)
    return path.with_suffix(".npz"), path.with_suffix(".json")


@dataclass(frozen=True)
class Layer:
    weight: npt.NDArray[np.float32]  # (out, in), as torch's nn.Linear stores it
    bias: npt.NDArray[np.float32]  # (out,)
    activation: str  # "relu" or "tanh"


class ActorNetwork:
    """obs (N, obs_dim) or (obs_dim,) -> action (N, act_dim) / (act_dim,) float32 in [-1, 1].

    float32 throughout, like the torch actor and the ONNX graph (on the paper-size network the
    three agree to ~1e-7).
    """

    def __init__(self, layers: Sequence[Layer]) -> None:
        if not layers:
            raise ValueError("an actor network needs at least one layer")
        for k, (prev, layer) in enumerate(itertools.pairwise(layers), start=1):
            if layer.weight.shape[1] != prev.weight.shape[0]:
                raise ValueError(
                    f"layer {k} takes {layer.weight.shape[1]} inputs, layer {k - 1} gives "
                    f"{prev.weight.shape[0]}"
                )
        self.layers = list(layers)
        self.obs_dim = int(layers[0].weight.shape[1])
        self.act_dim = int(layers[-1].weight.shape[0])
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
        for layer, weight_t in zip(self.layers, self._weights_t):
            x = x @ weight_t + layer.bias
            x = np.maximum(x, 0.0) if layer.activation == "relu" else np.tanh(x)
        return x[0] if single else x


def load_exported(path: str | Path) -> tuple[ActorNetwork, dict[str, Any]]:
    """(network, metadata) from an export's ``.npz`` + ``.json`` pair (either path, or the .onnx)."""
    npz_path, json_path = exported_paths(path)
    for p in (npz_path, json_path):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: missing (an export is policy.onnx + policy.npz + policy.json)")
    meta = json.loads(json_path.read_text())
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{json_path}: format {meta.get('format')!r} version {meta.get('format_version')!r}, "
            f"expected {FORMAT!r} version {FORMAT_VERSION}"
        )
    layers = []
    with np.load(npz_path, allow_pickle=False) as arrays:
        for k, spec in enumerate(meta["network"]["layers"]):
            if spec["activation"] not in ACTIVATIONS:
                raise ValueError(
                    f"{json_path}: network.layers[{k}].activation {spec['activation']!r}, "
                    f"expected one of {ACTIVATIONS}"
                )
            for key in (spec["weight"], spec["bias"]):
                if key not in arrays:
                    raise ValueError(f"{npz_path}: no array {key!r} (named in {json_path.name} layer {k})")
            weight = arrays[spec["weight"]].astype(np.float32)
            bias = arrays[spec["bias"]].astype(np.float32)
            if weight.ndim != 2 or bias.shape != (weight.shape[0],):
                raise ValueError(f"{npz_path}: layer {k} has weight {weight.shape} and bias {bias.shape}")
            layers.append(Layer(weight, bias, spec["activation"]))
    network = ActorNetwork(layers)
    expected = (meta["network"]["obs_dim"], meta["network"]["act_dim"])
    if (network.obs_dim, network.act_dim) != tuple(expected):
        raise ValueError(
            f"{npz_path}: weights map {network.obs_dim} -> {network.act_dim}, "
            f"{json_path.name} says {expected[0]} -> {expected[1]}"
        )
    return network, meta
