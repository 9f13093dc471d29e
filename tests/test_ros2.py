"""The ROS 2 robot node (rvop_dist/ros2/node.py), closed loop through ROS 2 with the MuJoCo bridge
(rvop_dist/ros2/sim.py): the registry's rclpy, one process, one node per robot."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rvop_dist.deploy import RobotPolicy
from rvop_dist.eval.policies import PolicySpec, eval_config
from rvop_dist.ros2.node import Odometry, RobotInputs, yaw_of

MODEL = Path(__file__).resolve().parents[1] / "models" / "rvop-sac-cpu"


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    from rvop_dist.cli import main

    out = tmp_path_factory.mktemp("export") / "policy.onnx"
    assert main(["export", "--checkpoint", str(MODEL), "--out", str(out)]) == 0
    return out.with_suffix(".npz")


# ----------------------------------------------------------------------------- the decision, no ROS


def test_body_twist_and_quaternion_conventions():
    assert yaw_of(0.0, 0.0, math.sin(0.6), math.cos(0.6)) == pytest.approx(1.2)
    odo = Odometry.from_body_twist(1.0, 2.0, math.pi / 2, 0.5, 0.0, 0.1, heard_at=0.0)
    assert (odo.vx, odo.vy) == (pytest.approx(0.0, abs=1e-12), pytest.approx(0.5))  # forward is +y


def test_missing_stale_and_nan_inputs_stop_the_robot_with_a_reason(exported):
    policy = RobotPolicy.load(exported, on_bad_input="stop", safety=True)
    inputs = RobotInputs("r0", ["r1"], stale_after_s=0.5)
    assert "no odometry from this robot r0" in inputs.command(policy, None, now=0.0).reason
    inputs.odometry["r0"] = Odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, heard_at=0.0)
    assert "no goal for r0" in inputs.command(policy, None, now=0.1).reason
    inputs.set_goal("r0", 3.0, 0.0)
    assert "no odometry from neighbour r1" in inputs.command(policy, None, now=0.1).reason
    inputs.odometry["r1"] = Odometry(0.0, 2.0, 0.0, 0.0, 0.0, 0.0, heard_at=0.1)
    driving = inputs.command(policy, None, now=0.2)
    assert driving.reason == "" and driving.v > 0  # a neighbour without a goal is parked, not a stop
    stale = inputs.command(policy, None, now=0.65)
    assert "odometry of this robot r0 is 0.65 s old" in stale.reason and stale.v == stale.omega == 0.0
    inputs.odometry["r0"].heard_at = inputs.odometry["r1"].heard_at = 1.0
    inputs.odometry["r1"].vx = float("nan")
    nan = inputs.command(policy, None, now=1.0)
    assert "nan" in nan.reason and nan.v == nan.omega == 0.0
    inputs.odometry["r1"].vx = 0.0
    inputs.odometry["r0"].x = 2.95  # within 0.075 m of its goal: parked until a new goal comes
    assert "at its goal" in inputs.command(policy, None, now=1.0).reason
    inputs.odometry["r0"].x = 2.0
    assert "at its goal" in inputs.command(policy, None, now=1.0).reason
    inputs.set_goal("r0", -3.0, 0.0)
    assert inputs.command(policy, None, now=1.0).reason == ""


# ----------------------------------------------------------------------------- closed loop


@pytest.mark.parametrize("scene", ["circle:N=4,r=2", "2-2"])
def test_robots_reach_their_goals_through_ros2_without_a_contact(exported, scene):
    from rvop_dist.protocol import episode_seed
    from rvop_dist.ros2.sim import closed_loop_episode

    cfg = eval_config(PolicySpec("goal", None), [], [])  # the evaluation protocol's env
    result, logged = closed_loop_episode(str(exported), cfg.env, scene, episode_seed(0, scene, 0))
    assert result.obstacles_match  # the nodes knew the obstacles the physics had
    rates = result.rates
    assert rates["robot_collision_rate"] == 0.0, logged
    assert rates["robot_success_rate"] == 1.0, (rates, logged)
    assert result.steps < 30 * 25  # before the time limit
    # the log says why a robot stood: its goal not heard yet (before the first step), or arrived
    assert all(("no goal" in x) or ("at its goal" in x) or ("commanding again" in x) for x in logged), logged


def test_a_neighbour_pattern_matches_odometry_namespaces_only():
    from rvop_dist.ros2.node import is_pattern, matching_namespaces

    odom, pose = ["nav_msgs/msg/Odometry"], ["geometry_msgs/msg/PoseStamped"]
    topics = [
        ("/r1/odom", odom),
        ("/r12/odom", odom),
        ("/r2/goal", pose),
        ("/x9/odom", odom),
        ("/r3/odom", ["std_msgs/msg/String"]),
        ("/fleet/r4/odom", odom),
        ("/r0/odom", odom),
    ]
    assert matching_namespaces(topics, "r*") == ["r0", "r1", "r12"]
    assert matching_namespaces(topics, "r?") == ["r0", "r1"]
    assert is_pattern("r*") and is_pattern("robot_[0-9]") and not is_pattern("r1,r2")


def test_robots_that_find_their_neighbours_by_a_pattern_reach_their_goals(exported):
    """The same closed loop with every node given only ``r*``: each finds the others on the graph
    before its first command (logged), and no robot touches another."""
    from rvop_dist.protocol import episode_seed
    from rvop_dist.ros2.sim import closed_loop_episode

    scene = "circle:N=4,r=2"
    cfg = eval_config(PolicySpec("goal", None), [], [])
    result, logged = closed_loop_episode(
        str(exported), cfg.env, scene, episode_seed(0, scene, 0), discover="r*"
    )
    found = [line for line in logged if "found (matches 'r*')" in line]
    assert len(found) == 4 * 3, logged  # every robot found the three others, once each
    assert result.rates["robot_collision_rate"] == 0.0 and result.rates["robot_success_rate"] == 1.0, logged


def test_obstacles_come_from_a_map_topic_and_the_robot_stands_until_one_does(exported):
    import time

    import rclpy
    from nav_msgs.msg import OccupancyGrid
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from rvop_dist.ros2.node import RobotNode

    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes = [rclpy.create_node(name, context=context) for name in ("rvop_robot_r0", "map_server")]
    try:
        logged: list[str] = []
        policy = RobotPolicy.load(exported, on_bad_input="stop", safety=True)
        robot = RobotNode(
            nodes[0], policy, RobotInputs("r0", []), tick="odom", log=logged.append, map_topic="/map"
        )
        assert robot.publish_command().reason == "no map on /map yet"
        latched = QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
        )
        publisher = nodes[1].create_publisher(OccupancyGrid, "/map", latched)
        for node in nodes:
            executor.add_node(node)

        def send(data: list[int]) -> None:
            msg = OccupancyGrid()
            msg.info.width, msg.info.height, msg.info.resolution = 4, 3, 0.5
            msg.info.origin.position.x, msg.info.origin.orientation.w = -1.0, 1.0
            msg.data = data
            publisher.publish(msg)
            deadline = time.monotonic() + 10
            seen = len(logged), robot.map_problem
            while (len(logged), robot.map_problem) == seen and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)

        send([0, 0, 100, 100, 0, 0, 100, 100, 0, 0, 0, 0])  # a 2 x 2 block of cells, 0.5 m each
        assert robot.map_problem == "" and logged[-1] == "r0: 1 obstacle rectangles from /map"
        (block,) = robot.obstacles.polygons
        np.testing.assert_allclose(block, [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
        send([100] * 5)  # does not fit 4 x 3: the robot stands again, saying why
        assert "map on /map refused: occupancy grid: 5 cells for 4 x 3" in robot.publish_command().reason
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=context)


def test_the_robot_command_refuses_bad_arguments_in_one_line(exported, capsys):
    from rvop_dist.cli import main

    assert main(["robot", "--policy", "missing.npz", "--namespace", "r0"]) != 0
    assert "--policy missing.npz: no such file" in capsys.readouterr().err
    assert main(["robot", "--policy", str(exported), "--namespace", "r0", "--neighbours", "r1,r0"]) != 0
    assert "own namespace 'r0'" in capsys.readouterr().err
    assert main(["robot", "--policy", str(exported), "--namespace", "r0", "--stale-after", "0"]) != 0
    assert "--stale-after 0.0: must be > 0" in capsys.readouterr().err
