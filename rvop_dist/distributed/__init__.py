"""Distributed mode: the training components as Ray actors. The only package that imports ray.

``RayBackend`` (ray_backend.py) implements ``rvop_dist.train.backend.Backend`` (training and eval
task workers); ``actors.py`` holds the thin actors around the core objects; ``wire.py`` the chunk
format; ``placement.py`` where actors go on a cluster. Import ``rvop_dist.distributed.ray_backend``
explicitly: importing this package does not import ray.
"""

from __future__ import annotations
