"""The scene filter's "lag" lines and LP compiled with numba (the optional ``fast`` extra).

``safe_velocities`` builds, for every robot at once, numpy arrays of lines and solves the LP slot by
slot over all robots (``filter._lines``, ``filter.solve``). On a scene that is dozens of small
numpy calls per control step, each costing more in Python than in arithmetic. Here the same
formulas run one robot at a time in compiled loops, with no arrays of padding.

Same lines, same order (obstacles nearest first, then each neighbour's ORCA or overlap line, then
its braking line, then the forward line), same LP, so the velocities equal the numpy path's to
rounding (tested on recorded scenes and random ones, ``tests/test_safety_fast.py``). Two
differences that cannot change a result: a braking line that cannot bind in its own row is left
out (numpy keeps it when it can bind in another row), and lines are not compacted (the numpy path
moves valid ones to the front).

numba is imported only here, and only if installed; without it ``KERNEL`` is None and the numpy
path runs. The robot-side (``deploy``) path never comes here: ``safe_velocity`` stays numpy.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rvop_dist.obs.contours import Contours
from rvop_dist.safety.halfplanes import _shapes

try:  # the optional extra: pip install 'rvop-dist[fast]'
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None  # type: ignore[assignment]


def _kernel(
    pos, vel, cmd, heads, act, rows, radius, max_speed, sensing_sq, max_neighbours, margin, tau,
    margin_o, tau_o, forward_lag, turn_lag, reach, circ_c, circ_r, starts, edges, inv_len_sq,
    out_normals, inflates, poly_bounds, min_contact, brake_time, brake_speeds, lp_eps, keep_forward,
):  # fmt: skip
    """Filter robots ``rows`` of the scene: returns velocities (R, 2), changed, feasible (R,) bool,
    violation (R,). Arguments as ``safe_velocities``' after its checks; the contours as ``_shapes``."""
    n = pos.shape[0]
    n_rows = rows.shape[0]
    n_circ = circ_c.shape[0]
    n_poly = starts.shape[0]
    n_edge = starts.shape[1]
    out = np.empty((n_rows, 2))
    changed = np.zeros(n_rows, np.bool_)
    feasible = np.ones(n_rows, np.bool_)
    violation = np.zeros(n_rows)
    max_lines = n_circ + n_poly + 2 * n + 1  # + the forward line
    lp = np.empty((max_lines, 2))  # line points
    ld = np.empty((max_lines, 2))  # line directions
    ob_gap = np.empty(n_circ + n_poly)
    ob_n = np.empty((n_circ + n_poly, 2))
    dsq = np.empty(n)
    combined = 2.0 * radius + margin
    inv_tau = 1.0 / tau
    inv_tau_o = 1.0 / tau_o
    within = reach + margin_o
    for r in range(n_rows):
        a = rows[r]
        px, py, vx, vy = pos[a, 0], pos[a, 1], vel[a, 0], vel[a, 1]
        hx, hy = math.cos(heads[a]), math.sin(heads[a])
        nl = 0

        # -- static obstacles: nearest contour point of each near one, nearest first
        n_ob = 0
        for e in range(n_circ):
            tx, ty = circ_c[e, 0] - px, circ_c[e, 1] - py
            dc = math.sqrt(tx * tx + ty * ty)
            gap = dc - circ_r[e] - margin_o
            if gap < reach:
                ob_gap[n_ob] = gap
                if dc > 0.0:
                    ob_n[n_ob, 0], ob_n[n_ob, 1] = tx / dc, ty / dc
                else:
                    ob_n[n_ob, 0], ob_n[n_ob, 1] = 1.0, 0.0
                n_ob += 1
        for e in range(n_poly):
            bx, by = poly_bounds[e, 0] - px, poly_bounds[e, 1] - py
            if not (math.sqrt(bx * bx + by * by) - poly_bounds[e, 2] < within):
                continue
            best_d, deep_b, deep_w = np.inf, -np.inf, 0
            fx_best, fy_best = 0.0, 0.0
            for w in range(n_edge):
                rx, ry = px - starts[e, w, 0], py - starts[e, w, 1]
                ex, ey = edges[e, w, 0], edges[e, w, 1]
                t = min(max((rx * ex + ry * ey) * inv_len_sq[e, w], 0.0), 1.0)
                fx, fy = rx - t * ex, ry - t * ey
                d2 = fx * fx + fy * fy
                if d2 < best_d:
                    best_d, fx_best, fy_best = d2, fx, fy
                beyond = rx * out_normals[e, w, 0] + ry * out_normals[e, w, 1]
                if beyond > deep_b:
                    deep_b, deep_w = beyond, w
            inside = deep_b < 0.0
            dist = math.sqrt(best_d)
            if inside or dist <= 0.0:
                nx, ny = -out_normals[e, deep_w, 0], -out_normals[e, deep_w, 1]
            else:
                nx, ny = -fx_best / dist, -fy_best / dist
            gap = (deep_b if inside else dist) - inflates[e] - margin_o
            if gap < reach:
                ob_gap[n_ob] = gap
                ob_n[n_ob, 0], ob_n[n_ob, 1] = nx, ny
                n_ob += 1
        for k in np.argsort(ob_gap[:n_ob], kind="mergesort"):
            gap = ob_gap[k]
            nx, ny = ob_n[k, 0], ob_n[k, 1]
            when = min(max(abs(gap) / max_speed, min_contact), tau_o)
            nl = _add_lag_line(lp, ld, nl, nx * gap * inv_tau_o, ny * gap * inv_tau_o, -ny, nx,
                               vx, vy, hx, hy, when, forward_lag, turn_lag, max_speed, True)  # fmt: skip

        # -- neighbours: the nearest max_neighbours within range, stable ties
        for j in range(n):
            ddx, ddy = pos[j, 0] - px, pos[j, 1] - py
            dsq[j] = ddx * ddx + ddy * ddy
        dsq[a] = np.inf
        order = np.argsort(dsq, kind="mergesort")[: min(max_neighbours, n)]
        fastest = math.sqrt(max_speed * max_speed + vx * vx + vy * vy)
        for j in order:
            if not dsq[j] < sensing_sq:
                break  # nearest first: the rest are out of range too
            rpx, rpy = pos[j, 0] - px, pos[j, 1] - py
            rvx, rvy = vx - vel[j, 0], vy - vel[j, 1]
            share = 0.5 if act[j] else 1.0
            d2 = dsq[j]
            if d2 <= combined * combined:  # overlap: closing speed at most gap / tau
                dist = math.sqrt(d2)
                if dist > 0.0:
                    nx, ny = rpx / dist, rpy / dist
                else:
                    nx, ny = 0.0, 0.0
                g = (dist - combined) * inv_tau - (rvx * nx + rvy * ny)
                ptx, pty, dx, dy = vx + share * g * nx, vy + share * g * ny, -ny, nx
            else:  # ORCA's line of the velocity obstacle truncated at tau
                wx, wy = rvx - inv_tau * rpx, rvy - inv_tau * rpy
                w_sq = wx * wx + wy * wy
                dot1 = wx * rpx + wy * rpy
                if dot1 < 0.0 and dot1 * dot1 > combined * combined * w_sq:
                    w_len = math.sqrt(w_sq)
                    ux, uy = (wx / w_len, wy / w_len) if w_len > 0.0 else (wx, wy)
                    dx, dy = uy, -ux
                    s = combined * inv_tau - w_len
                    gx, gy = s * ux, s * uy
                else:
                    sign = 1.0 if rpx * wy - rpy * wx > 0.0 else -1.0
                    leg = math.sqrt(max(d2 - combined * combined, 0.0))
                    dx = ((sign * rpx) * leg - rpy * combined) / d2
                    dy = (rpx * combined + (sign * rpy) * leg) / d2
                    q = rvx * dx + rvy * dy
                    gx, gy = q * dx - rvx, q * dy - rvy
                ptx, pty = vx + share * gx, vy + share * gy
            when = _contact_time(rpx, rpy, rvx, rvy, combined, tau, min_contact)
            nl = _add_lag_line(lp, ld, nl, ptx, pty, dx, dy, vx, vy, hx, hy, when, forward_lag,
                               turn_lag, max_speed, False)  # fmt: skip
        for j in order:  # braking lines, the same neighbours in the same order
            if not dsq[j] < sensing_sq:
                break
            rpx, rpy = pos[j, 0] - px, pos[j, 1] - py
            share = 0.5 if act[j] else 1.0
            dist = math.sqrt(dsq[j])
            bound = share * (dist - combined) / brake_time
            if not bound < fastest:
                continue
            if dist > 0.0:
                nx, ny = rpx / dist, rpy / dist
            else:
                nx, ny = rpx, rpy
            nl = _add_lag_line(lp, ld, nl, nx * bound, ny * bound, -ny, nx, vx, vy, hx, hy,
                               brake_time, forward_lag, turn_lag, max_speed, False)  # fmt: skip

        # -- the LP: the closest velocity to the command inside every line and the speed disc
        cx, cy = cmd[a, 0], cmd[a, 1]
        worst = 0.0
        for i in range(nl):
            worst = max(worst, ld[i, 0] * (lp[i, 1] - cy) - ld[i, 1] * (lp[i, 0] - cx))
        if math.sqrt(cx * cx + cy * cy) <= max_speed and worst <= 0.0:
            out[r, 0], out[r, 1] = cx, cy
            continue
        changed[r] = True
        speed = math.sqrt(cx * cx + cy * cy)
        if speed > max_speed:
            resx, resy = cx * (max_speed / speed), cy * (max_speed / speed)
        else:
            resx, resy = cx, cy
        ok = True
        for i in range(nl):
            if ld[i, 0] * (lp[i, 1] - resy) - ld[i, 1] * (lp[i, 0] - resx) > 0.0:
                ok, resx, resy = _lp1(lp, ld, i, max_speed, cx, cy, resx, resy, lp_eps)
                if not ok:
                    break
        if ok and keep_forward:  # the forward line last: where it fails, the optimum above stands
            lp[nl, 0], lp[nl, 1], ld[nl, 0], ld[nl, 1] = 0.0, 0.0, hy, -hx  # -perp(h): allowed v . h >= 0
            if ld[nl, 0] * (lp[nl, 1] - resy) - ld[nl, 1] * (lp[nl, 0] - resx) > 0.0:
                fwd, fx, fy = _lp1(lp, ld, nl, max_speed, cx, cy, resx, resy, lp_eps)
                if fwd:
                    resx, resy = fx, fy
        if not ok:  # brake along the heading: the speed that violates the worst line least
            best_s, best_v = 0.0, np.inf
            for k in range(brake_speeds.shape[0]):
                s = brake_speeds[k] * max_speed
                wv = -np.inf
                for i in range(nl):
                    base = ld[i, 0] * lp[i, 1] - ld[i, 1] * lp[i, 0]
                    slope = ld[i, 0] * hy - ld[i, 1] * hx
                    wv = max(wv, base - s * slope)
                if wv + 1e-12 * k < best_v:
                    best_v, best_s = wv + 1e-12 * k, s
            resx, resy = hx * best_s, hy * best_s
            feasible[r] = False
        s = math.sqrt(resx * resx + resy * resy)
        if s > max_speed:  # the disc's edge in floating point: pull just inside
            f = max_speed / s * (1.0 - 4.0 * 2.220446049250313e-16)
            resx, resy = resx * f, resy * f
        out[r, 0], out[r, 1] = resx, resy
        if not feasible[r]:
            worst = 0.0
            for i in range(nl):
                worst = max(worst, ld[i, 0] * (lp[i, 1] - resy) - ld[i, 1] * (lp[i, 0] - resx))
            violation[r] = worst
    return out, changed, feasible, violation


def _contact_time(rpx, rpy, rvx, rvy, combined, horizon, min_contact):  # fmt: skip
    """``filter.contact_time`` of one pair."""
    a = rvx * rvx + rvy * rvy
    b = rpx * rvx + rpy * rvy
    c = rpx * rpx + rpy * rpy - combined * combined
    if c <= 0.0:
        return min_contact
    disc = b * b - a * c
    t = horizon
    if b > 0.0 and disc >= 0.0 and a > 0.0:
        t = (b - math.sqrt(max(disc, 0.0))) / a
    return min(max(t, min_contact), horizon)


def _add_lag_line(lp, ld, nl, ptx, pty, dx, dy, vx, vy, hx, hy, when, forward_lag, turn_lag,
                  max_speed, always):  # fmt: skip
    """``filter.lag_lines`` of one line (on the mean velocity until ``when``) as a line on the
    command; stored at slot ``nl`` unless its forbidden side misses the speed disc (robot lines;
    obstacle lines, ``always``, are kept as the numpy path keeps them). Returns the next slot."""
    k_f = forward_lag / when * -math.expm1(-when / forward_lag) if forward_lag > 0.0 else 0.0
    k_s = turn_lag / when * -math.expm1(-when / turn_lag) if turn_lag > 0.0 else 0.0
    ax, ay = -hy, hx
    nx, ny = -dy, dx  # perp(d): the allowed side's normal
    hn, an = hx * nx + hy * ny, ax * nx + ay * ny
    mx = nx - (k_f * hn) * hx - (k_s * an) * ax
    my = ny - (k_f * hn) * hy - (k_s * an) * ay
    offset = (nx * ptx + ny * pty) - k_f * (hx * vx + hy * vy) * hn - k_s * (ax * vx + ay * vy) * an
    length = math.sqrt(mx * mx + my * my)
    if not length > 0.0:
        length = 1.0
    ux, uy = mx / length, my / length
    qx, qy = ux * (offset / length), uy * (offset / length)
    rdx, rdy = uy, -ux  # -perp(unit)
    if not always and not (rdx * qy - rdy * qx > -max_speed):
        return nl
    lp[nl, 0], lp[nl, 1], ld[nl, 0], ld[nl, 1] = qx, qy, rdx, rdy
    return nl + 1


def _lp1(lp, ld, i, radius, optx, opty, resx, resy, eps):  # fmt: skip
    """``lp.linear_program1`` on line i given lines 0..i-1: (feasible, x, y)."""
    px, py, dx, dy = lp[i, 0], lp[i, 1], ld[i, 0], ld[i, 1]
    pd = px * dx + py * dy
    disc = pd * pd + radius * radius - (px * px + py * py)
    if disc < 0.0:
        return False, resx, resy
    root = math.sqrt(disc)
    t_left, t_right = -pd - root, -pd + root
    for j in range(i):
        den = dx * ld[j, 1] - dy * ld[j, 0]
        num = ld[j, 0] * (py - lp[j, 1]) - ld[j, 1] * (px - lp[j, 0])
        if abs(den) <= eps:
            if num < 0.0:
                return False, resx, resy
            continue
        t = num / den
        if den >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
    if not t_left <= t_right:
        return False, resx, resy
    t_best = min(max(dx * (optx - px) + dy * (opty - py), t_left), t_right)
    return True, px + t_best * dx, py + t_best * dy


def _command_velocities(actions, heads, max_speed):  # fmt: skip
    """``commands.command_velocity`` of every row, the same operations in the same order."""
    n = actions.shape[0]
    out = np.empty((n, 2))
    shrink = 1.0 - 4.0 * 2.220446049250313e-16  # 4 ulp below v_max, as the numpy path
    for i in range(n):
        ax = min(max(actions[i, 0], -1.0), 1.0) * max_speed
        ay = min(max(actions[i, 1], -1.0), 1.0) * max_speed
        scale = min(1.0, max_speed / max(math.sqrt(ax * ax + ay * ay), 1e-12))
        bx, by = ax * scale, ay * scale
        c, s = math.cos(heads[i]), math.sin(heads[i])
        vx, vy = c * bx - s * by, s * bx + c * by
        speed = math.hypot(vx, vy)
        if speed > max_speed:
            k = max_speed / speed * shrink
            vx, vy = vx * k, vy * k
        out[i, 0], out[i, 1] = vx, vy
    return out


def _actions_of(actions, velocities, heads, changed, max_speed):  # fmt: skip
    """``commands.velocity_to_action`` written into the rows of ``actions`` the filter changed."""
    for i in range(actions.shape[0]):
        if changed[i]:
            c, s = math.cos(-heads[i]), math.sin(-heads[i])
            vx, vy = velocities[i, 0], velocities[i, 1]
            actions[i, 0] = min(max((c * vx - s * vy) / max_speed, -1.0), 1.0)
            actions[i, 1] = min(max((s * vx + c * vy) / max_speed, -1.0), 1.0)


KERNEL: Any = None
if numba is not None:
    _jit = numba.njit(cache=True)
    _contact_time = _jit(_contact_time)
    _add_lag_line = _jit(_add_lag_line)
    _lp1 = _jit(_lp1)
    KERNEL = _jit(_kernel)
    command_velocities = _jit(_command_velocities)
    actions_of = _jit(_actions_of)


def kernel_for(config: Any, kernel: str = "auto") -> str:
    """Which lines ``safe_velocities(kernel=kernel)`` runs for a ``SafetyConfig``: "numba" or
    "numpy" (the holonomic lines have no compiled form)."""
    if config.dynamics != "lag" or kernel == "numpy":
        return "numpy"
    if KERNEL is None:
        if kernel == "numba":
            raise ValueError("kernel 'numba' needs numba: pip install 'rvop-dist[fast]'")
        return "numpy"
    return "numba"


def lag_filter(
    pos: np.ndarray,
    vel: np.ndarray,
    cmd: np.ndarray,
    heads: np.ndarray,
    act: np.ndarray,
    rows: np.ndarray,
    *,
    radius: float,
    max_speed: float,
    sensing_range: float,
    max_neighbours: int,
    contours: Contours | None,
    config: Any,
    min_contact: float,
    brake_time: float,
    brake_speeds: np.ndarray,
    lp_eps: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The compiled filter of robots ``rows`` (checked inputs, ``config.dynamics`` "lag")."""
    if contours is None or contours.num_entities == 0:
        circ_c, circ_r = np.zeros((0, 2)), np.zeros(0)
        starts = edges = out_normals = np.zeros((0, 1, 2))
        inv_len_sq, inflates, bounds = np.zeros((0, 1)), np.zeros(0), np.zeros((0, 3))
    else:
        sh = _shapes(contours)
        circ_c, circ_r = sh.centre, sh.rho
        starts, edges, inv_len_sq, out_normals, inflates = (
            sh.start, sh.edge, sh.inv_len_sq, sh.out_normal, sh.inflate
        )  # fmt: skip
        bounds = contours.bounds[contours.num_circles :]
    tau_o = config.tau_obstacle
    return KERNEL(
        pos, vel, cmd, heads, act, rows.astype(np.int64), float(radius), float(max_speed),
        float(sensing_range) ** 2, int(max_neighbours), float(config.margin), float(config.horizon),
        float(config.margin_obstacle), float(tau_o), float(config.forward_lag), float(config.turn_lag),
        float(max_speed) * tau_o * 2.0, np.ascontiguousarray(circ_c, dtype=np.float64),
        np.ascontiguousarray(circ_r, dtype=np.float64), np.ascontiguousarray(starts),
        np.ascontiguousarray(edges), np.ascontiguousarray(inv_len_sq),
        np.ascontiguousarray(out_normals), np.ascontiguousarray(inflates, dtype=np.float64),
        np.ascontiguousarray(bounds, dtype=np.float64), float(min_contact), float(brake_time),
        brake_speeds, float(lp_eps), bool(config.keep_forward),
    )  # fmt: skip
