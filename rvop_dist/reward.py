"""Dense, velocity-centric reward (thesis eqs. 3-3…3-9; docs/method.md "Reward"), as named per-robot terms.

All vectors are world frame. ``v`` is the robot's *measured* velocity after the step. With one
robot radius R everywhere, |v_n| is the physical clearance: the gap between the shell and an
obstacle surface, or between two shells.

Terms (thesis symbols in brackets), summed over every observed entity, not only the O_max slots:

    time                [t_b]            constant per step
    goal                [a]              a (v . g_hat) / v_max
    obstacle_collision  [b, c]           -b (v . n_hat) / v_max - c           if |v_n| < tolerance
    obstacle_proximity  [g, eta]         -g ((v . n_hat) / v_max + 1) exp(-|v_n| / (eta R))
    robot_collision     [d, f]           -d ((v - v_j) . u) / v_max - f       if |v_n| < tolerance
    robot_proximity     [h, mu]          -h (((v - v_j) . u) / v_max + 2) exp(-|v_n| / (mu R))

plus ``reach`` (+r_reach once, on the step the robot reaches its goal, added after mixing).
Robots that were already done before the step get zero reward.

Two objective options (issue 28, off by default): ``contact_penalty`` replaces the per-step
collision terms by ``contact``, one penalty on the step a physical contact begins; ``per_second``
scales every per-step term by control period / ``REFERENCE_PERIOD`` so that a second costs and
earns the same at any control rate (reach and contact are events, not scaled).
"""

from __future__ import annotations

import numpy as np

from rvop_dist.config import RewardConfig

TERMS = (
    "time",
    "goal",
    "obstacle_collision",
    "obstacle_proximity",
    "robot_collision",
    "robot_proximity",
    "contact",
    "reach",
)
PER_STEP = TERMS[:6]  # the terms a control period accrues (scaled with ``per_second``)
REFERENCE_PERIOD = 0.1  # s: the original's 10 Hz, where ``per_second`` changes nothing


def compute_reward(
    cfg: RewardConfig,
    *,
    distance: np.ndarray,
    nearest: np.ndarray,
    is_robot: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray,
    goals: np.ndarray,
    was_done: np.ndarray,
    just_reached: np.ndarray,
    robot_radius: float,
    max_speed: float,
    sensing_range: float,
    contact_started: np.ndarray | None = None,
    control_period: float = REFERENCE_PERIOD,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per-robot reward and its terms.

    distance: (N, E) |v_n| per robot and entity, ``inf`` where not observed.
    nearest:  (N, E, 2) v_n, the nearest-point vector (world frame).
    is_robot: (E,) bool; robot entities are the last N entries (entity num_static + j is robot j).
    positions, velocities, goals: (N, 2). was_done, just_reached: (N,) bool.
    contact_started: (N,) bool, a physical contact began this step (for ``cfg.contact_penalty``).
    control_period: s, for ``cfg.per_second``.
    Returns (total (N,), {term: (N,)}) as float64.
    """
    n = len(positions)
    observed = np.isfinite(distance)
    dist = np.where(observed, distance, 0.0)
    # |v_n| is the distance, so v . n_hat = (v . v_n) / |v_n| without another norm.
    safe = np.where(dist > 0, dist, 1.0)
    v_into = (velocities[:, None, 0] * nearest[..., 0] + velocities[:, None, 1] * nearest[..., 1]) / (
        safe * max_speed
    )

    to_goal = goals - positions
    goal_dist = np.sqrt(to_goal[:, 0] ** 2 + to_goal[:, 1] ** 2)
    v_goal = (velocities[:, 0] * to_goal[:, 0] + velocities[:, 1] * to_goal[:, 1]) / np.where(
        goal_dist > 0, goal_dist, np.inf
    )

    static = observed & ~is_robot[None, :]
    static_close = static & (dist < cfg.collision_tolerance)
    terms = {
        "time": np.full(n, cfg.time),
        "goal": cfg.goal * v_goal / max_speed,
        "obstacle_collision": np.where(
            static_close, -cfg.obstacle_collision_velocity * v_into - cfg.obstacle_collision, 0.0
        ).sum(1),
        "obstacle_proximity": np.where(
            static,
            -cfg.obstacle_proximity
            * (v_into + 1.0)
            * np.exp(-dist / (cfg.obstacle_proximity_decay * robot_radius)),
            0.0,
        ).sum(1),
    }

    # Robot entities: u is the unit vector to the other robot, closing speed (v_i - v_j) . u.
    robot_dist = dist[:, -n:]
    robot_seen = observed[:, -n:]
    dx = positions[None, :, 0] - positions[:, None, 0]  # (N, N): p_j - p_i
    dy = positions[None, :, 1] - positions[:, None, 1]
    centre_dist = np.sqrt(dx * dx + dy * dy)
    inv = 1.0 / np.where(centre_dist > 0, centre_dist, np.inf)
    dvx = velocities[:, None, 0] - velocities[None, :, 0]
    dvy = velocities[:, None, 1] - velocities[None, :, 1]
    closing = (dvx * dx + dvy * dy) * inv / max_speed
    # Signed shell gap from the centres: |v_n| alone cannot tell a slight overlap from a near miss.
    robot_close = robot_seen & (centre_dist - 2.0 * robot_radius < cfg.collision_tolerance)
    terms["robot_collision"] = np.where(
        robot_close, -cfg.robot_collision_velocity * closing - cfg.robot_collision, 0.0
    ).sum(1)
    terms["robot_proximity"] = np.where(
        robot_seen,
        -cfg.robot_proximity
        * (closing + 2.0)
        * np.exp(-robot_dist / (cfg.robot_proximity_decay * robot_radius)),
        0.0,
    ).sum(1)

    if cfg.contact_penalty is not None:  # the event replaces the per-step collision terms
        started = np.zeros(n, bool) if contact_started is None else np.asarray(contact_started, bool)
        terms["obstacle_collision"] = np.zeros(n)
        terms["robot_collision"] = np.zeros(n)
        terms["contact"] = np.where(started, -cfg.contact_penalty, 0.0)
    else:
        terms["contact"] = np.zeros(n)
    if cfg.per_second:
        scale = control_period / REFERENCE_PERIOD
        for name in PER_STEP:
            terms[name] = terms[name] * scale

    active = ~was_done
    for name in TERMS[:-1]:
        terms[name] = np.where(active, terms[name], 0.0)
    shaped = sum(terms[name] for name in TERMS[:-1])
    if cfg.mixing:
        shaped = mix_rewards(cfg, shaped, robot_dist, robot_seen & active[None, :], sensing_range)
        shaped = np.where(active, shaped, 0.0)
    terms["reach"] = np.where(just_reached & active, cfg.reach_bonus, 0.0)
    return shaped + terms["reach"], terms


def mix_rewards(
    cfg: RewardConfig,
    reward: np.ndarray,
    robot_distance: np.ndarray,
    robot_seen: np.ndarray,
    sensing_range: float,
) -> np.ndarray:
    """Neighbour mixing (the original's "remix") in its fixed, normalised form.

    r_mix = r_i s/(s+k') + (sum_j w_j r_j / sum_j w_j) k'/(s+k'),  w_j = w (d_max - |v_n|)/d_max + 1,
    k' = min(k, k_max), with k the number of observed, not-done neighbours. No mixing when k = 0.
    """
    weights = np.where(
        robot_seen, cfg.mixing_distance_weight * (sensing_range - robot_distance) / sensing_range + 1.0, 0.0
    )
    count = robot_seen.sum(1)
    k = np.minimum(count, cfg.mixing_max_neighbours).astype(float)
    total_weight = weights.sum(1)
    neighbour_mean = np.divide(
        weights @ reward, total_weight, out=np.zeros_like(reward), where=total_weight > 0
    )
    s = cfg.mixing_self_weight
    return np.where(count > 0, reward * s / (s + k) + neighbour_mean * k / (s + k), reward)
