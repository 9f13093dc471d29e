"""One robot's ROS 2 node: odometry and goals in, ``cmd_vel`` out, the exported policy and the
safety filter between (``rvop-dist robot``; the contract: docs/export.md "ROS 2").

Topics, all standard messages (no message package to build), under the robot's namespace NS:

* in: ``/NS/odom`` (``nav_msgs/Odometry``: pose in the world frame, twist in the body frame as
  REP 105 has it), ``/NS/goal`` (``geometry_msgs/PoseStamped``, world frame; latched), and the same
  two topics of every neighbour namespace: a list, or a glob pattern (``r*``) matched against the
  namespaces of the ``/*/odom`` topics on the graph, looked for at start and before every command
  (a neighbour found joins for good: once its odometry goes stale, the robot stops, as for a
  listed one);
* out: ``/NS/cmd_vel`` (``geometry_msgs/Twist``: ``linear.x`` = v, ``angular.z`` = omega, the body
  twist of the wheel speeds the training controller gives).

The node commands at the policy's control rate (``RobotPolicy.control_hz``), on a timer of the
node's clock (``tick="timer"``, a real robot), or once per own odometry message (``tick="odom"``,
a simulator that steps in lockstep with its robots, ``rvop_dist.ros2.sim``). Static
obstacles come from a scene (a name or a scene file), and/or from an occupancy grid on a topic
(``nav_msgs/OccupancyGrid``, a map server's ``/map``; ``grid.py`` turns it into rectangles). The
robot stands until the first map arrives, and a map it cannot use keeps it standing, with the
reason logged.

Nothing stale becomes a command: no own odometry yet, own odometry or a neighbour's older than
``stale_after_s``, no goal yet, or a nan anywhere give a zero command and a logged reason (once per
change of reason). A neighbour without a goal is treated as parked: the filter avoids it fully.
At its goal (within ``arrive_within`` m) the robot stops and stays parked until a new goal comes.

rclpy is imported by this module only: the registry's wheels in tests (``pip install -e '.[ros2]'``),
a ROS 2 install's own rclpy on a robot. ``RobotInputs`` holds the decision logic without rclpy.
"""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from rvop_dist.deploy.robot import Command, OwnState, RobotPolicy, stop_command
from rvop_dist.layout import Obstacles

ARRIVE_WITHIN = 0.075  # m: the evaluation protocol's d_reach (env.reward.reach_distance)
STALE_AFTER_S = 0.5


def is_pattern(neighbours: str) -> bool:
    """``--neighbours`` is a glob pattern (``r*``, ``robot_[0-9]``) rather than a list."""
    return any(c in neighbours for c in "*?[")


def matching_namespaces(topics: Sequence[tuple[str, Sequence[str]]], pattern: str) -> list[str]:
    """The namespaces NS of the ``/NS/odom`` Odometry topics whose NS matches ``pattern``."""
    found = []
    for name, types in topics:
        parts = name.strip("/").split("/")
        if len(parts) == 2 and parts[1] == "odom" and "nav_msgs/msg/Odometry" in types:
            if fnmatch.fnmatchcase(parts[0], pattern):
                found.append(parts[0])
    return sorted(found)


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """Heading (rad, counter-clockwise from +x) of a unit quaternion."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


@dataclass
class Odometry:
    """One robot's pose and world-frame velocity, and when it was heard (the node's clock, s)."""

    x: float
    y: float
    heading: float
    vx: float  # world frame
    vy: float
    yaw_rate: float
    heard_at: float

    @classmethod
    def from_body_twist(
        cls,
        x: float,
        y: float,
        heading: float,
        v_forward: float,
        v_left: float,
        yaw_rate: float,
        heard_at: float,
    ) -> Odometry:
        """Odometry's twist is in the body frame (child_frame_id): rotate it into the world."""
        c, s = math.cos(heading), math.sin(heading)
        return cls(x, y, heading, c * v_forward - s * v_left, s * v_forward + c * v_left, yaw_rate, heard_at)


@dataclass
class RobotInputs:
    """What one robot node has heard: its own and every neighbour's latest odometry and goal.

    ``command(policy, obstacles, now)`` turns it into the next command, or into a stop with the
    reason when an input is missing, stale or not finite.
    """

    name: str
    neighbours: list[str]
    stale_after_s: float = STALE_AFTER_S
    arrive_within: float = ARRIVE_WITHIN
    odometry: dict[str, Odometry] = field(default_factory=dict)
    goals: dict[str, tuple[float, float]] = field(default_factory=dict)
    parked: bool = False  # reached the current goal

    def set_goal(self, who: str, x: float, y: float) -> None:
        if who == self.name and self.goals.get(who) != (x, y):
            self.parked = False  # a new goal: drive again
        self.goals[who] = (x, y)

    def _stale(self, who: str, now: float, what: str) -> str:
        odo = self.odometry.get(who)
        if odo is None:
            return f"no odometry from {what} {who} yet"
        age = now - odo.heard_at
        if age > self.stale_after_s:
            return f"odometry of {what} {who} is {age:.2f} s old (stale after {self.stale_after_s:g} s)"
        return ""

    def command(self, policy: RobotPolicy, obstacles: Obstacles | None, now: float) -> Command:
        reason = self._stale(self.name, now, "this robot")
        if not reason and self.name not in self.goals:
            reason = f"no goal for {self.name} yet"
        for other in self.neighbours:
            reason = reason or self._stale(other, now, "neighbour")
        if reason:
            return stop_command(reason)
        me, goal = self.odometry[self.name], self.goals[self.name]
        if self.parked or math.hypot(goal[0] - me.x, goal[1] - me.y) < self.arrive_within:
            self.parked = True
            return stop_command(f"{self.name} is at its goal")
        rows, parked = [], []
        for other in self.neighbours:
            odo = self.odometry[other]
            goal_x, goal_y = self.goals.get(other, (odo.x, odo.y))  # no goal heard: parked
            rows.append((odo.x, odo.y, odo.vx, odo.vy, goal_x, goal_y))
            parked.append(
                other not in self.goals or math.hypot(goal_x - odo.x, goal_y - odo.y) < self.arrive_within
            )
        own = OwnState(me.x, me.y, me.heading, me.vx, me.vy, me.yaw_rate)
        table = np.asarray(rows, dtype=np.float64).reshape(-1, 6)
        return policy.act(own, goal, table, obstacles, parked=np.asarray(parked, dtype=bool))


class RobotNode:
    """``RobotInputs`` on ROS 2 topics (see the module docstring). ``node``: an ``rclpy`` node of
    this robot's; ``log``: where the reasons for stop commands go (the node's logger by default)."""

    def __init__(
        self,
        node,  # rclpy.node.Node
        policy: RobotPolicy,
        inputs: RobotInputs,
        *,
        obstacles: Obstacles | None = None,
        tick: str = "timer",
        log: Callable[[str], None] | None = None,
        discover: str | None = None,
        map_topic: str | None = None,
    ) -> None:
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry as OdometryMsg
        from rclpy.qos import DurabilityPolicy, QoSProfile

        if tick not in ("timer", "odom"):
            raise ValueError(f"tick {tick!r}: expected 'timer' or 'odom'")
        self.node, self.policy, self.inputs, self.obstacles, self.tick = node, policy, inputs, obstacles, tick
        self.log = log or node.get_logger().warning
        self._twist = Twist
        self.last_reason = ""
        self.commands = 0
        self._messages = (OdometryMsg, PoseStamped)
        self._latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        for who in (inputs.name, *inputs.neighbours):
            self._listen_to(who)
        self.publisher = node.create_publisher(Twist, f"/{inputs.name}/cmd_vel", 10)
        if tick == "timer":
            node.create_timer(1.0 / policy.control_hz, self.publish_command)
        self.discover = discover
        if discover is not None:
            self.discover_neighbours()
        self.map_topic, self.scene_obstacles = map_topic, obstacles
        self.map_problem = f"no map on {map_topic} yet" if map_topic else ""
        if map_topic is not None:
            from nav_msgs.msg import OccupancyGrid
            from rclpy.qos import ReliabilityPolicy

            # a map server's QoS: latched and reliable, so a node started later still gets the map
            qos = QoSProfile(
                depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
            )
            node.create_subscription(OccupancyGrid, map_topic, self._on_map, qos)

    def _listen_to(self, who: str) -> None:
        odometry, pose = self._messages
        self.node.create_subscription(odometry, f"/{who}/odom", self._on_odometry(who), 10)
        self.node.create_subscription(pose, f"/{who}/goal", self._on_goal(who), self._latched)

    def discover_neighbours(self) -> list[str]:
        """Join every namespace on the graph that matches the pattern (and is not this robot or
        known already); returns the ones found now."""
        assert self.discover is not None
        known = {self.inputs.name, *self.inputs.neighbours}
        found = matching_namespaces(self.node.get_topic_names_and_types(), self.discover)
        new = [ns for ns in found if ns not in known]
        for ns in new:
            self.inputs.neighbours.append(ns)
            self._listen_to(ns)
            self.log(f"{self.inputs.name}: neighbour {ns} found (matches {self.discover!r})")
        return new

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _on_odometry(self, who: str) -> Callable:
        def on_message(msg) -> None:
            p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
            heading = yaw_of(q.x, q.y, q.z, q.w)
            self.inputs.odometry[who] = Odometry.from_body_twist(
                p.x, p.y, heading, t.linear.x, t.linear.y, t.angular.z, self.now()
            )
            if self.tick == "odom" and who == self.inputs.name:
                self.publish_command()

        return on_message

    def _on_goal(self, who: str) -> Callable:
        def on_message(msg) -> None:
            self.inputs.set_goal(who, msg.pose.position.x, msg.pose.position.y)

        return on_message

    def _on_map(self, msg) -> None:
        from rvop_dist.ros2.grid import obstacles_from_grid

        info, q = msg.info, msg.info.origin.orientation
        origin = (info.origin.position.x, info.origin.position.y, yaw_of(q.x, q.y, q.z, q.w))
        try:
            grid = obstacles_from_grid(msg.data, info.width, info.height, info.resolution, origin)
        except ValueError as err:
            self.map_problem = f"map on {self.map_topic} refused: {err}"
            return
        scene = self.scene_obstacles or Obstacles()
        self.obstacles = Obstacles(scene.circles, scene.polygons + grid.polygons, scene.walls)
        self.map_problem = ""
        self.log(f"{self.inputs.name}: {len(grid.polygons)} obstacle rectangles from {self.map_topic}")

    def publish_command(self) -> Command:
        if self.discover is not None:  # before every command: a robot never drives past a new one
            self.discover_neighbours()
        if self.map_problem:
            command = stop_command(self.map_problem)
        else:
            command = self.inputs.command(self.policy, self.obstacles, self.now())
        if command.reason != self.last_reason:  # once per change: a stop's reason, or driving again
            self.log(f"{self.inputs.name}: {command.reason or 'commanding again'}")
            self.last_reason = command.reason
        msg = self._twist()
        msg.linear.x, msg.angular.z = float(command.v), float(command.omega)
        self.publisher.publish(msg)
        self.commands += 1
        return command


def load_obstacles(scene: str | None, seed: int, robot_radius: float) -> Obstacles | None:
    """The static obstacles of a scene name or scene file (layout ``seed``), or None."""
    if scene is None:
        return None
    from rvop_dist.scenes.generators import make_layout

    return make_layout(scene, seed, robot_radius=robot_radius).obstacles


def run_robot(
    policy_path: str,
    namespace: str,
    neighbours: Sequence[str],
    *,
    scene: str | None = None,
    scene_seed: int = 0,
    safety: bool = True,
    tick: str = "timer",
    stale_after_s: float = STALE_AFTER_S,
    discover: str | None = None,
    map_topic: str | None = None,
) -> None:
    """``rvop-dist robot``: one robot node, spun until Ctrl-C. ``discover``: a namespace pattern
    the neighbours are found by (instead of the ``neighbours`` list)."""
    import rclpy

    policy = RobotPolicy.load(policy_path, on_bad_input="stop", safety=safety)
    obstacles = load_obstacles(scene, scene_seed, policy.robot.radius)
    rclpy.init()
    node = rclpy.create_node(f"rvop_robot_{namespace}")
    RobotNode(
        node,
        policy,
        RobotInputs(namespace, list(neighbours), stale_after_s=stale_after_s),
        obstacles=obstacles,
        tick=tick,
        discover=discover,
        map_topic=map_topic,
    )
    listed = f"matching {discover!r}" if discover else ", ".join(neighbours) or "none"
    node.get_logger().info(
        f"{namespace}: {policy.control_hz:g} Hz, neighbours {listed}, "
        f"safety filter {'on' if safety else 'off'}, "
        f"obstacles from {' and '.join(x for x in (scene, map_topic) if x) or 'nowhere'}"
    )
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
