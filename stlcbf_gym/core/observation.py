"""StationEnv's observation for N robots at once.

The layout is :mod:`stlcbf_gym.envs.station`'s table (11 + 6 K entries, float32, world
frame, SI units). The mission's part enters as arrays describing each robot's current
task (``Mission.current``), so that any mission bookkeeping can feed it.
"""
from __future__ import annotations

import numba
import numpy as np

from .world import BatchWorld

# The observation's fields (the table of :mod:`stlcbf_gym.envs.station`): an index or a
# slice into the head of an observation, and into one obstacle slot after it.
POSITION = slice(0, 2)  # p_x, p_y, m
HEADING = slice(2, 4)  # cos theta, sin theta
TIME = 4  # t, s
GOAL_OFFSET = slice(5, 7)  # the current goal minus the position, m (zeros once all tasks are done)
TIME_TO_END = 7  # b - t of the current task, s
TIME_TO_START = 8  # max(a - t, 0) of the current task, s
SPEED_LIMIT = 9  # the local speed limit v_max with the step's look-ahead, m/s
TASK_ACTIVE = 10  # 1 if the current task is active, 0 while holding or when done
HEAD = 11  # entries before the K obstacle slots
SLOT_OFFSET = slice(0, 2)  # obstacle minus robot, m
SLOT_VELOCITY = slice(2, 4)  # the obstacle's velocity, m/s
SLOT_RADIUS = 4  # m
SLOT_PRESENT = 5  # 1 for an obstacle, 0 for an absent slot
SLOT = 6  # entries per obstacle slot
# With a guided user only, the observation ends with the user's entries:
USER_OFFSET = slice(-4, -2)  # the user minus the robot, m
USER_VELOCITY = slice(-2, None)  # the user's velocity, m/s
_OFFSET, _VELOCITY = SLOT_OFFSET.start, SLOT_VELOCITY.start  # for the compiled slot fill


def observe(world: BatchWorld, state: np.ndarray, t: np.ndarray, goal: np.ndarray, a: np.ndarray, b: np.ndarray,
            active: np.ndarray, dt: float, k_nearest: int, out: np.ndarray | None = None) -> np.ndarray:
    """Observations (N, 11 + 6 K) float32, each row StationEnv._observation of that robot.

    Args:
        world: the robots' world. state: (N, 3) ``[p_x, p_y, theta]`` m, m, rad. t: (N,) s.
        goal: (N, 2) m, the current task's first reach goal (the centre of its first
            ``dist(q) <= c`` literal); NaN where the task has none or there is no current task.
        a, b: (N,) s, the current task's window; NaN where there is no current task.
        active: (N,) bool, the current task is active (False while holding or when done).
        dt: the step, s (the speed limit looks ahead ``highest_limit * dt`` m, and
            obstacles ``max_obstacle_speed * dt`` m, as the shield does).
        k_nearest: K, obstacle slots (nearest centres first; absent slots zeros).
        out: a C-contiguous float32 (N, 11 + 6 K) array to write into, or None for a new one.
    """
    n, size = len(state), HEAD + SLOT * k_nearest
    if out is None:
        obs = np.zeros((n, size), dtype=np.float32)
    elif out.shape != (n, size) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous float32 array of shape ({n}, {size}), "
                         f"got {out.dtype} {out.shape}")
    else:
        obs = out
    p, th = state[:, :2], state[:, 2]
    obs[:, POSITION] = p
    obs[:, HEADING.start] = np.cos(th)
    obs[:, HEADING.start + 1] = np.sin(th)
    obs[:, TIME] = t
    obs[:, GOAL_OFFSET] = np.where(np.isnan(goal), 0.0, goal - p)
    has_task = ~np.isnan(b)
    obs[:, TIME_TO_END] = np.where(has_task, b - t, 0.0)
    obs[:, TIME_TO_START] = np.where(has_task, np.maximum(a - t, 0.0), 0.0)
    obs[:, SPEED_LIMIT] = world.speed_limit(p, t, reach=world.highest_limit * dt,
                                            obstacle_reach=world.max_obstacle_speed * dt)
    obs[:, TASK_ACTIVE] = active
    slots = obs[:, HEAD:].reshape(n, k_nearest, SLOT)
    slots[:] = 0.0
    if k_nearest and world.n_obstacles:
        pos, vel, radii = world.obstacles(t)
        order = np.argsort(world.obstacle_distances(p, t), axis=1, kind="stable")[:, :k_nearest]
        _fill_slots(order, pos, vel, radii, np.ascontiguousarray(p), slots)
    return obs


@numba.njit(cache=True, nogil=True)
def _fill_slots(order, pos, vel, radii, p, slots):
    """Slot j of robot i from its obstacle ``order[i, j]`` (N, k): the offset from the
    robot p (N, 2) m, the velocity (m/s), the radius (m) and presence 1 (pos, vel
    (N, M, 2), radii (N, M)); one pass, no (N, k, 2) temporaries."""
    for i in range(order.shape[0]):
        for j in range(order.shape[1]):
            o = order[i, j]
            slots[i, j, _OFFSET] = pos[i, o, 0] - p[i, 0]
            slots[i, j, _OFFSET + 1] = pos[i, o, 1] - p[i, 1]
            slots[i, j, _VELOCITY] = vel[i, o, 0]
            slots[i, j, _VELOCITY + 1] = vel[i, o, 1]
            slots[i, j, SLOT_RADIUS] = radii[i, o]
            slots[i, j, SLOT_PRESENT] = 1.0
