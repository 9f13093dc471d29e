"""rvop-dist: distributed RVOp-SAC training for decentralised multi-robot collision avoidance."""

__version__ = "0.1.0"
