"""o2: vehicle obstacle avoidance (paper section 2.4; ``docs/tpik.md`` section 5)."""

from __future__ import annotations

import math

from numba import njit

from controllers.tpik import Task, check_positive, saturate_compiled
from controllers.youbot.params import N_DOF


@njit(cache=True)
def _obstacle_kernel(obs, eta, robot_radius, d_min, delta, gain, max_rate, x, a, J, xbar):
    c = math.cos(eta[2])
    s = math.sin(eta[2])
    target = d_min + delta
    for k in range(obs.shape[0]):
        for col in range(J.shape[1]):
            J[k, col] = 0.0
        r = obs[k, 2]
        if r < 0.0:  # unused slot
            x[k] = 0.0
            a[k] = 0.0
            xbar[k] = 0.0
            continue
        dx = obs[k, 0] - eta[0]
        dy = obs[k, 1] - eta[1]
        dist = math.sqrt(dx * dx + dy * dy)
        if dist > 1e-9:
            nx = dx / dist
            ny = dy / dist
        else:  # centre on the base: any direction is as good
            nx = 1.0
            ny = 0.0
        d = dist - r - robot_radius
        x[k] = d
        J[k, 5] = -(nx * c + ny * s)
        J[k, 6] = -(-nx * s + ny * c)
        if d <= d_min:
            a[k] = 1.0
        elif d >= target:
            a[k] = 0.0
        else:
            a[k] = 0.5 * (1.0 + math.cos(math.pi * (d - d_min) / delta))
        xbar[k] = gain * (target - d) if d < target else 0.0
    saturate_compiled(xbar, max_rate)


class ObstacleAvoidanceTask(Task):
    """Keep the base away from vertical cylindrical obstacles, one row per obstacle slot.

    ``x_k = d_k = ||c_k - p_b|| - r_k - robot_radius`` (horizontal distance from the base
    centre to the obstacle surface, minus a robot radius), ``n_k`` the unit vector from the
    base to the obstacle centre (world), and since ``p_b_dot = R(psi) [vx, vy]``:
    ``J_k = [0_5, -n_k^T R(psi), 0]``.

    Activation (eq. 2, keep above): ``dec_bell(d; d_min, d_min + delta)`` (0 for unused slots,
    i.e. radius < 0 in ``state.obstacles``). Reference rate (eq. 1): ``gain * (d_min + delta - d)``
    where positive, else 0; saturated at ``max_rate`` [m/s].

    Args:
        max_obstacles: number of rows K (must equal the state's obstacle slots).
        robot_radius: radius of the circle that stands for the base footprint [m]; default 0.34
            (half diagonal of the 0.57 x 0.36 m collision box).
        d_min, delta [m], gain [1/s], max_rate [m/s].
    """

    name = "obstacle_avoidance"

    def __init__(self, max_obstacles: int = 1, robot_radius: float = 0.34, d_min: float = 0.1,
                 delta: float = 0.25, gain: float = 1.0, max_rate: float = 0.3):
        super().__init__(max_obstacles, N_DOF)
        self.robot_radius = float(robot_radius)
        if not self.robot_radius >= 0.0:
            raise ValueError(f"robot_radius must be >= 0, got {robot_radius!r}")
        self.d_min = float(d_min)
        self.delta = check_positive("delta", delta)
        self.gain = check_positive("gain", gain)
        self.max_rate = check_positive("max_rate", max_rate, allow_inf=True)

    def _fill(self, state, activation, jacobian, reference_rate) -> None:
        obs = state.obstacles
        if obs.shape[0] != self.dim:
            raise ValueError(f"state has {obs.shape[0]} obstacle slots, the task {self.dim}")
        _obstacle_kernel(obs, state.eta, self.robot_radius, self.d_min, self.delta, self.gain,
                         self.max_rate, self.x, activation, jacobian, reference_rate)
