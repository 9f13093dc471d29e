"""Nested state (dicts, lists, numpy arrays, plain values) to and from torch tensors.

Checkpoint files are read with ``torch.load(weights_only=True)``, whose restricted unpickler
rebuilds tensors and plain containers only, not numpy arrays or numpy scalars. State that
lives in numpy (rollout workers, held replay rows) is stored as tensors and turned back here.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


def to_tensors(tree: Any) -> Any:
    """numpy arrays -> tensors (copies), numpy scalars -> Python numbers; the rest as it is."""
    if isinstance(tree, np.ndarray):
        return torch.from_numpy(np.array(tree, copy=True))
    if isinstance(tree, np.generic):
        return tree.item()
    if isinstance(tree, dict):
        return {key: to_tensors(value) for key, value in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [to_tensors(value) for value in tree]
    return tree


def to_numpy(tree: Any) -> Any:
    """The inverse of ``to_tensors`` (tuples come back as lists)."""
    if isinstance(tree, torch.Tensor):
        return tree.numpy()
    if isinstance(tree, dict):
        return {key: to_numpy(value) for key, value in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [to_numpy(value) for value in tree]
    return tree
