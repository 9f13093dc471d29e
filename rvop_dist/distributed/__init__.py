"""Distributed mode: the runner's components as Ray actors. The only package that imports ray.

``RayBackend`` (backend.py) implements ``rvop_dist.train.backend.Backend``; ``actors.py`` holds the
thin actor subclasses; ``wire.py`` the chunk format. Import ``rvop_dist.distributed.ray_backend``
explicitly: importing this package does not import ray.
"""

from __future__ import annotations
