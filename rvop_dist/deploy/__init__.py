"""On-robot runtime for an exported policy: numpy and the ``rvop-dist export`` files only.

``RobotPolicy.load("policy.npz").act(own_state, goal, neighbours, obstacles)`` gives one robot's
wheel speeds and twist; see ``robot.py``. No MuJoCo, torch, Ray or YAML is imported here
(``tests/test_boundaries.py`` checks it).
"""

from rvop_dist.deploy.network import ActorNetwork, ExportFileError, load_exported
from rvop_dist.deploy.robot import (
    NEIGHBOUR_FIELDS,
    BadInputError,
    Command,
    NonFiniteInputError,
    OwnState,
    RobotPolicy,
)

__all__ = [
    "NEIGHBOUR_FIELDS",
    "ActorNetwork",
    "BadInputError",
    "Command",
    "ExportFileError",
    "NonFiniteInputError",
    "OwnState",
    "RobotPolicy",
    "load_exported",
]
