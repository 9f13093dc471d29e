"""The training pipeline: rollout -> replay shards -> learner, driven by one loop.

Pure numpy/torch; nothing here imports Ray. ``rvop_dist/distributed/`` runs the same
components as Ray actors behind the ``Backend`` interface in ``backend.py``.
"""
