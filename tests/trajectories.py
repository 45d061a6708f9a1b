"""Hand-built trajectories for tests: a waypoint follower under the exact Euler model."""

from __future__ import annotations

import numpy as np

from ldh_jax.exact.reference import euler_step
from ldh_jax.instances.solution import Solution


def follow_waypoints(inst, waypoints, dt=0.1, max_steps=2000, gain=1.0):
    """Drive each robot through its waypoints (list of [W_i, 2]) and stop at the last one.

    Controls respect ||a|| <= a_max and every state has ||v|| <= v_max: the commanded
    velocity has norm <= v_max and the next velocity is a convex combination of the
    current and the commanded one. Returns a joint Solution on a shared grid.
    """
    n = inst.num_robots
    x = inst.starts.astype(float).copy()
    wp_idx = np.zeros(n, int)
    states, actions = [x.copy()], []
    for _ in range(max_steps):
        u = np.zeros((n, 2))
        for i in range(n):
            wps = np.asarray(waypoints[i], float)
            last = wp_idx[i] == len(wps) - 1
            d = wps[wp_idx[i]] - x[i, :2]
            dist = np.linalg.norm(d)
            if not last and dist < 0.05:
                wp_idx[i] += 1
                d = wps[wp_idx[i]] - x[i, :2]
                dist = np.linalg.norm(d)
                last = wp_idx[i] == len(wps) - 1
            amax, vmax = inst.max_acceleration[i], inst.max_velocity[i]
            speed = min(vmax, gain * dist / dt * 0.5, np.sqrt(amax * dist) if last else vmax)
            v_des = d / max(dist, 1e-12) * speed
            a = (v_des - x[i, 2:]) / dt
            na = np.linalg.norm(a)
            if na > amax:
                a *= amax / na
            u[i] = a
        x = euler_step(x, u, dt)
        states.append(x.copy())
        actions.append(u)
        if np.sum((x - inst.goals) ** 2) <= 0.25 * inst.goal_threshold and np.all(wp_idx == [len(w) - 1 for w in waypoints]):
            break
    k = len(actions)
    return Solution.from_joint(np.stack(states), np.stack(actions), np.full(k, dt))


def swap2_waypoints():
    """Two robots swap on y = 2.5 by passing on either side (0.6 m apart)."""
    return [
        [[1.5, 2.2], [3.5, 2.2], [4.0, 2.5]],
        [[3.5, 2.8], [1.5, 2.8], [1.0, 2.5]],
    ]
