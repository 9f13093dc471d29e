"""A MuJoCo scene for ROS 2 robot nodes: the closed loop through ROS 2 (``rvop-dist ros2-sim``).

``SimBridge`` steps one episode of a scene in lockstep with its robots: it publishes every
robot's ``/NS/odom`` (pose in the world frame, twist in the body frame) and ``/NS/goal``
(latched), waits until every robot still driving has answered on ``/NS/cmd_vel``, turns each
twist into the wheel speeds it stands for (v = r (w_l + w_r) / 2, omega = r (w_r - w_l) / L, the
training controller's own relation) and advances the physics by one control period
(``MultiRobotEnv.step_wheels``). Arrival and contacts count as in evaluation
(``rvop_dist.eval_episode``), so an episode through ROS 2 can be set beside ``rvop-dist eval`` on
the same layout. The robots' nodes tick on their odometry (``RobotNode(tick="odom")``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rvop_dist.config import EnvConfig
from rvop_dist.env import MultiRobotEnv
from rvop_dist.outcomes import outcome_rates, robot_outcomes


@dataclass
class EpisodeResult:
    scene: str
    seed: int
    steps: int
    outcomes: dict[str, np.ndarray]
    seconds: float  # wall clock of the episode
    wait_seconds: float  # of it, waiting for the robots' cmd_vel (messages, policy, filter)
    obstacles_match: bool | None = None  # the robots' obstacles were the physics' (closed_loop_episode)

    @property
    def rates(self) -> dict[str, float]:
        return outcome_rates(self.outcomes)


class SimBridge:
    """One ROS 2 node that stands in for the robots' hardware: see the module docstring.

    ``namespaces``: one per robot of the scene (default r0, r1, ...). ``answer_timeout_s``: how
    long a step waits for a robot's cmd_vel before it fails with the robots that did not answer.
    """

    def __init__(
        self,
        node,  # rclpy.node.Node
        env_cfg: EnvConfig,
        *,
        namespaces: Sequence[str] | None = None,
        answer_timeout_s: float = 10.0,
    ) -> None:
        self.node, self.env = node, MultiRobotEnv(env_cfg, observe=False)
        self.cfg, self.answer_timeout_s = env_cfg, answer_timeout_s
        self.namespaces = list(namespaces) if namespaces is not None else None
        self._publishers: dict[str, tuple] = {}
        self.wheels = np.zeros((0, 2))
        self.answered = np.zeros(0, bool)

    def robot_names(self, n: int) -> list[str]:
        names = self.namespaces or [f"r{i}" for i in range(n)]
        if len(names) != n:
            raise ValueError(f"{len(names)} namespaces for a scene of {n} robots")
        return names

    def _ensure_topics(self, names: list[str]) -> None:
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        from rclpy.qos import DurabilityPolicy, QoSProfile

        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        for i, name in enumerate(names):
            if name in self._publishers:
                continue
            self._publishers[name] = (
                self.node.create_publisher(Odometry, f"/{name}/odom", 10),
                self.node.create_publisher(PoseStamped, f"/{name}/goal", latched),
            )
            self.node.create_subscription(Twist, f"/{name}/cmd_vel", self._on_twist(i), 10)

    def _on_twist(self, i: int) -> Callable:
        r, sep = self.cfg.robot.wheel_radius, self.cfg.robot.wheel_separation

        def on_message(msg) -> None:
            if i < len(self.wheels):
                v, omega = msg.linear.x, msg.angular.z
                self.wheels[i] = ((v - omega * sep / 2) / r, (v + omega * sep / 2) / r)
                self.answered[i] = True

        return on_message

    def _publish_goals(self, names: list[str]) -> None:
        from geometry_msgs.msg import PoseStamped

        for name, goal in zip(names, self.env.goals, strict=True):
            msg = PoseStamped()
            msg.header.frame_id = "map"
            msg.pose.position.x, msg.pose.position.y = float(goal[0]), float(goal[1])
            msg.pose.orientation.w = 1.0
            self._publishers[name][1].publish(msg)

    def _publish_odometry(self, names: list[str]) -> None:
        from nav_msgs.msg import Odometry

        sim = self.env.sim
        t = sim.time
        for i, name in enumerate(names):
            heading = float(sim.headings[i])
            vx, vy = sim.velocities[i]
            c, s = math.cos(heading), math.sin(heading)
            msg = Odometry()
            msg.header.frame_id, msg.child_frame_id = "map", f"{name}/base_link"
            msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), int((t % 1.0) * 1e9)
            msg.pose.pose.position.x, msg.pose.pose.position.y = (float(v) for v in sim.positions[i])
            orientation = msg.pose.pose.orientation
            orientation.z, orientation.w = math.sin(heading / 2), math.cos(heading / 2)
            msg.twist.twist.linear.x = float(c * vx + s * vy)  # the body frame (REP 105)
            msg.twist.twist.linear.y = float(-s * vx + c * vy)
            msg.twist.twist.angular.z = float(sim.yaw_rates[i])
            self._publishers[name][0].publish(msg)

    def _warm_up(self, names: list[str], spin: Callable[[float], None]) -> None:
        """Before the first step, until every robot answers the start state with a command that
        moves it (its node has found the topics and heard its goal), or ``answer_timeout_s``: the
        physics waits, so the first step is the first step of an evaluation episode."""
        deadline = time.perf_counter() + self.answer_timeout_s
        while time.perf_counter() < deadline:
            self.answered[:] = False
            self._publish_odometry(names)
            asked = time.perf_counter()
            while not self.answered.all() and time.perf_counter() - asked < 0.2:
                spin(0.01)
            if self.answered.all() and (np.abs(self.wheels) > 0).any(axis=1).all():
                return

    def run_episode(self, scene: str, seed: int, spin: Callable[[float], None]) -> EpisodeResult:
        """One episode of ``scene`` on the layout of ``seed``. ``spin(timeout_s)`` lets the robots'
        nodes and this one handle their messages (an executor's ``spin_once``)."""
        env = self.env
        env.reset(seed, scene=scene)
        n = env.num_robots
        names = self.robot_names(n)
        self._ensure_topics(names)
        self.wheels, self.answered = np.zeros((n, 2)), np.zeros(n, bool)
        collided = np.zeros(n, bool)
        self._publish_goals(names)
        self._warm_up(names, spin)
        started, waited = time.perf_counter(), 0.0
        while env.steps < env.cfg.max_steps and not env.reached.all():
            driving = ~(env.reached | env.crashed)
            self.answered[:] = False
            self._publish_odometry(names)
            asked = time.perf_counter()
            while not self.answered[driving].all():
                spin(0.01)
                if time.perf_counter() - asked > self.answer_timeout_s:
                    silent = [names[i] for i in np.flatnonzero(driving & ~self.answered)]
                    raise TimeoutError(
                        f"step {env.steps}: no cmd_vel from {', '.join(silent)} "
                        f"within {self.answer_timeout_s:g} s"
                    )
            waited += time.perf_counter() - asked
            result = env.step_wheels(self.wheels)
            collided |= result.info.collided & ~result.info.was_done
        outcomes = robot_outcomes(env.reached, collided)
        return EpisodeResult(scene, seed, env.steps, outcomes, time.perf_counter() - started, waited)


def closed_loop_episode(
    policy_path: str,
    env_cfg: EnvConfig,
    scene: str,
    seed: int,
    *,
    safety: bool = True,
    discover: str | None = None,
) -> tuple[EpisodeResult, list[str]]:
    """One episode through ROS 2 in this process: the bridge and one ``RobotNode`` per robot (each
    its own rclpy node, ticking on its odometry, obstacles from the scene's layout of ``seed``),
    spun by one executor in a private rclpy context. Returns the result and the nodes' log lines.
    ``discover``: the nodes find their neighbours by this namespace pattern, not from a list."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from rvop_dist.deploy.robot import RobotPolicy
    from rvop_dist.ros2.node import RobotInputs, RobotNode, load_obstacles

    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes: list = []
    logged: list[str] = []
    try:
        bridge_node = rclpy.create_node("rvop_sim_bridge", context=context)
        nodes.append(bridge_node)
        bridge = SimBridge(bridge_node, env_cfg)
        bridge.env.reset(seed, scene=scene)
        names = bridge.robot_names(bridge.env.num_robots)
        obstacles = load_obstacles(scene, seed, env_cfg.robot.radius)
        for name in names:
            node = rclpy.create_node(f"rvop_robot_{name}", context=context)
            nodes.append(node)
            policy = RobotPolicy.load(policy_path, on_bad_input="stop", safety=safety)
            listed = [] if discover else [other for other in names if other != name]
            inputs = RobotInputs(name, listed)
            RobotNode(
                node, policy, inputs, obstacles=obstacles, tick="odom", log=logged.append, discover=discover
            )
        for node in nodes:
            executor.add_node(node)
        result = bridge.run_episode(scene, seed, lambda t: executor.spin_once(timeout_sec=t))
        assert bridge.env.layout is not None
        result.obstacles_match = _same_obstacles(obstacles, bridge.env.layout.obstacles)
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=context)
    return result, logged


def _same_obstacles(mine, simulated) -> bool:
    """The nodes' obstacles (from the scene) are the ones the physics has."""
    if mine is None:
        return simulated is None or simulated.count == 0
    return (
        np.array_equal(mine.circles, simulated.circles)
        and np.array_equal(mine.walls, simulated.walls)
        and len(mine.polygons) == len(simulated.polygons)
        and all(np.array_equal(a, b) for a, b in zip(mine.polygons, simulated.polygons, strict=True))
    )
