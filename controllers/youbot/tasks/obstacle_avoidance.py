"""o2: obstacle avoidance of the vehicle and of the arm's reach (paper section 2.4;
``docs/tpik.md`` section 5)."""

from __future__ import annotations

import math

from numba import njit

from controllers.tpik import Task, check_bool, check_number, check_positive, saturate_compiled
from controllers.youbot.params import ARM_BASE_OFFSET, N_DOF


@njit(cache=True)
def _keep_above(d, d_min, delta, gain):
    """Activation (eq. 2, ``dec_bell`` on ``[d_min, d_min + delta]``) and reference rate (eq. 1,
    ``gain (d_min + delta - d)`` where positive) of one "stay farther than d_min" row."""
    target = d_min + delta
    if d <= d_min:
        a = 1.0
    elif d >= target:
        a = 0.0
    else:
        a = 0.5 * (1.0 + math.cos(math.pi * (d - d_min) / delta))
    return a, (gain * (target - d) if d < target else 0.0)


@njit(cache=True)
def _obstacle_kernel(obs, eta, robot_radius, d_min0, delta, gain, max_rate, x, a, J, xbar,
                     base_velocity, stop_time):
    c = math.cos(eta[2])
    s = math.sin(eta[2])
    # the measured base velocity in the world (for the stopping-distance margin)
    vwx = c * base_velocity[0] - s * base_velocity[1]
    vwy = s * base_velocity[0] + c * base_velocity[1]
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
        # the band moves out by the distance the base covers toward the obstacle in stop_time
        d_min = d_min0 + stop_time * max(0.0, nx * vwx + ny * vwy)
        J[k, 5] = -(nx * c + ny * s)
        J[k, 6] = -(-nx * s + ny * c)
        a[k], xbar[k] = _keep_above(d, d_min, delta, gain)
    saturate_compiled(xbar, max_rate)


@njit(cache=True)
def _mount_world(eta, mount):
    """cos, sin of the base's yaw and the arm's mount point in the world (x, y)."""
    c = math.cos(eta[2])
    sn = math.sin(eta[2])
    return c, sn, eta[0] + c * mount[0] - sn * mount[1], eta[1] + sn * mount[0] + c * mount[1]


@njit(cache=True)
def _arm_kernel(obs, eta, mount, site, Js, arm_radius, d_min, delta, gain, max_rate, x, a, J,
                xbar):
    """The arm rows: the horizontal segment from the arm's mount on the base to the tool site,
    its point q = m + s (p - m) closest to each obstacle's axis, d = |c - q| - r - arm_radius,
    J = -n^T ((1 - s) J_mount + s J_site) (the closest point's own motion along the segment
    does not change d to first order)."""
    c, sn, mx, my = _mount_world(eta, mount)
    ux = site[0] - mx
    uy = site[1] - my
    uu = ux * ux + uy * uy
    for k in range(obs.shape[0]):
        for col in range(J.shape[1]):
            J[k, col] = 0.0
        r = obs[k, 2]
        if r < 0.0:
            x[k] = 0.0
            a[k] = 0.0
            xbar[k] = 0.0
            continue
        t = 0.0
        if uu > 1e-12:
            t = ((obs[k, 0] - mx) * ux + (obs[k, 1] - my) * uy) / uu
            t = min(max(t, 0.0), 1.0)
        qx = mx + t * ux
        qy = my + t * uy
        dx = obs[k, 0] - qx
        dy = obs[k, 1] - qy
        dist = math.sqrt(dx * dx + dy * dy)
        if dist > 1e-9:
            nx = dx / dist
            ny = dy / dist
        else:
            nx = 1.0
            ny = 0.0
        d = dist - r - arm_radius
        x[k] = d
        # mount velocity: the base's translation R v and its yaw z x (m - p_base)
        jm5x, jm5y = c, sn
        jm6x, jm6y = -sn, c
        jm7x, jm7y = -(my - eta[1]), mx - eta[0]
        for col in range(5):
            J[k, col] = -(nx * t * Js[0, col] + ny * t * Js[1, col])
        J[k, 5] = -(nx * ((1 - t) * jm5x + t * Js[0, 5]) + ny * ((1 - t) * jm5y + t * Js[1, 5]))
        J[k, 6] = -(nx * ((1 - t) * jm6x + t * Js[0, 6]) + ny * ((1 - t) * jm6y + t * Js[1, 6]))
        J[k, 7] = -(nx * ((1 - t) * jm7x + t * Js[0, 7]) + ny * ((1 - t) * jm7y + t * Js[1, 7]))
        a[k], xbar[k] = _keep_above(d, d_min, delta, gain)
    saturate_compiled(xbar, max_rate)


@njit(cache=True)
def _inc_bell(v, lo, width):
    """0 below ``lo``, 1 above ``lo + width``, a raised cosine between (eq. 2's bell)."""
    if v <= lo:
        return 0.0
    if v >= lo + width:
        return 1.0
    return 0.5 * (1.0 - math.cos(math.pi * (v - lo) / width))


@njit(cache=True)
def _outer_pass_kernel(obs, eta, mount, site, Js, a_base, a_arm, y_min, band, gain, max_rate, x,
                       a, J, xbar):
    """The outer-pass rows. With ``u = (p - m) / |p - m|`` (the arm's direction, mount to
    gripper) the row is the gripper's coordinate along it, ``x = (p - c) . u``, kept above
    ``(p - p_b) . u + y_min``: the cylinder's axis seen from the base centre, ``y = (p_b - c) .
    u``, kept above ``y_min`` (> 0: on the far side of the base from the object). The row moves
    the gripper, so that the robot's own tool velocity, and through the fusion the team's,
    carries the shift. ``J = u^T J_site + w^T (J_site - J_mount)``, ``w = (I - u u^T)(p - c) /
    |p - m|`` (the turn of ``u``). Activation: the larger of the obstacle's distance rows'
    activations (``a_base``, ``a_arm``; pass ``a_base`` twice without arm rows) times
    keep-above on ``[y_min - band, y_min]`` times 0 beyond the gripper (there the object lies
    in between; another robot's rows handle it)."""
    c, sn, mx, my = _mount_world(eta, mount)
    ux = site[0] - mx
    uy = site[1] - my
    L = math.sqrt(ux * ux + uy * uy)
    for k in range(obs.shape[0]):
        for col in range(J.shape[1]):
            J[k, col] = 0.0
        r = obs[k, 2]
        if r < 0.0 or L < 1e-9:
            x[k] = 0.0
            a[k] = 0.0
            xbar[k] = 0.0
            continue
        ex = ux / L
        ey = uy / L
        px = site[0] - obs[k, 0]
        py = site[1] - obs[k, 1]
        x[k] = px * ex + py * ey
        reach = (site[0] - eta[0]) * ex + (site[1] - eta[1]) * ey
        y = x[k] - reach
        a_y, xbar[k] = _keep_above(y, y_min - band, band, gain)
        a[k] = max(a_base[k], a_arm[k]) * a_y * _inc_bell(y, -(reach + r) - band, band)
        wx = (px - x[k] * ex) / L
        wy = (py - x[k] * ey) / L
        jm5x, jm5y = c, sn
        jm6x, jm6y = -sn, c
        jm7x, jm7y = -(my - eta[1]), mx - eta[0]
        for col in range(5):
            J[k, col] = (ex + wx) * Js[0, col] + (ey + wy) * Js[1, col]
        J[k, 5] = (ex + wx) * Js[0, 5] + (ey + wy) * Js[1, 5] - wx * jm5x - wy * jm5y
        J[k, 6] = (ex + wx) * Js[0, 6] + (ey + wy) * Js[1, 6] - wx * jm6x - wy * jm6y
        J[k, 7] = (ex + wx) * Js[0, 7] + (ey + wy) * Js[1, 7] - wx * jm7x - wy * jm7y
    saturate_compiled(xbar, max_rate)


def _finite(name: str, value, *, nonnegative: bool = False) -> float:
    """``value`` as a finite float (and >= 0 if ``nonnegative``), else ValueError naming
    ``name``."""
    v = check_number(name, value)
    if not math.isfinite(v) or (nonnegative and v < 0.0):
        raise ValueError(f"{name} must be finite{' and >= 0' if nonnegative else ''}, "
                         f"got {value!r}")
    return v


class ObstacleAvoidanceTask(Task):
    """Keep the base, and the arm's reach, away from vertical cylindrical obstacles: one row
    per obstacle slot for the base and, with ``arm`` (the default), one more per slot for the
    arm (the horizontal segment from its mount on the base to the gripper, rows K..2K-1).

    ``x_k = d_k = ||c_k - p_b|| - r_k - robot_radius`` (horizontal distance from the base
    centre to the obstacle surface, minus a robot radius), ``n_k`` the unit vector from the
    base to the obstacle centre (world), and since ``p_b_dot = R(psi) [vx, vy]``:
    ``J_k = [0_5, -n_k^T R(psi), 0]``.

    Activation (eq. 2, keep above): ``dec_bell(d; d_min, d_min + delta)`` (0 for unused slots,
    i.e. radius < 0 in ``state.obstacles``). Reference rate (eq. 1): ``gain * (d_min + delta - d)``
    where positive, else 0; saturated at ``max_rate`` [m/s].

    The arm rows: ``d = |c_k - q_k| - r_k - arm_radius`` with ``q_k`` the segment's point
    closest to the obstacle's axis, ``J = -n^T ((1 - s) J_mount + s J_site)`` (the base's
    translation and yaw move the mount, the whole ``ydot`` moves the gripper; ``state.
    site_jacobian``), same activation and reference rate. Without them a base passing a
    cylinder on its outer side lets its arm, which reaches inward to the object, sweep
    across the cylinder (the collisions of sluggish bases: ``docs/results/obstacle_safety.md``).

    Args:
        max_obstacles: number of obstacle slots K (must equal the state's).
        robot_radius: radius of the circle that stands for the base footprint [m]; default 0.34
            (half diagonal of the 0.57 x 0.36 m collision box).
        d_min, delta [m], gain [1/s], max_rate [m/s].
        arm: add the arm rows. arm_radius [m]: half-width of the arm's links and gripper.
        stop_time [s]: the vehicle rows' band starts ``stop_time`` times the base's measured
            speed toward the obstacle further out (``d_min + stop_time * max(0, n . v)``), so a
            sluggish base starts avoiding before it is too close to stop. Default 0.6 s: a base
            with a 0.25 s servo behind a few cycles of fusion age needs about that much more
            room (three robots on hard scenes: collisions 3 in 50 -> 0); 0 is the paper's fixed
            band (``docs/results/obstacle_safety.md``).
        outer_pass: one more row per obstacle slot (after the others) for a cylinder caught in
            the arm's span. A robot that holds the object can pass a cylinder only on the far
            side of its base from the object (between gripper and object lies the object), but
            while the cylinder's axis is on the object's side of the base centre, the vehicle
            row pushes the base outward, the arm row pushes the robot back, and the team stops
            in front of it (``docs/results/obstacle_safety.md``). The row is the gripper's
            coordinate along the arm's direction ``u``, ``(p - c) . u``, kept so that the
            cylinder's axis seen from the base centre, ``y = (p_b - c) . u``, stays above
            ``outer_y_min`` (> 0: on the far side); it moves the gripper, so the robot's tool
            velocity, and through the fusion the team, carries the shift. Active with the
            obstacle's distance rows (the larger of the two activations), over ``outer_band``
            below ``outer_y_min``, and not beyond the gripper. Default on: 100 randomized
            scenes with sloppy bases 96 -> 100 % success, no collision (``False``: the
            paper's task; on the paper's scene the rows never activate and the run is the
            same to the digit).
        outer_y_min [m], outer_band [m], outer_gain [1/s] (default ``gain``).
    """

    name = "obstacle_avoidance"

    def __init__(self, max_obstacles: int = 1, robot_radius: float = 0.34, d_min: float = 0.1,
                 delta: float = 0.25, gain: float = 1.0, max_rate: float = 0.3,
                 arm: bool = True, arm_radius: float = 0.06, stop_time: float = 0.6,
                 outer_pass: bool = True, outer_y_min: float = 0.05, outer_band: float = 0.1,
                 outer_gain: float | None = None):
        # switches: bool() took a config's "no" (or NaN) as True
        self.arm = check_bool("arm", arm)
        self.outer_pass = check_bool("outer_pass", outer_pass)
        self.stop_time = _finite("stop_time", stop_time, nonnegative=True)
        self.outer_y_min = _finite("outer_y_min", outer_y_min)
        self.outer_band = check_positive("outer_band", outer_band)
        self.max_obstacles = int(max_obstacles)
        super().__init__(self.max_obstacles * (1 + self.arm + self.outer_pass), N_DOF)
        self.arm_radius = _finite("arm_radius", arm_radius, nonnegative=True)
        self.robot_radius = _finite("robot_radius", robot_radius, nonnegative=True)
        # d_min was not checked: -inf switched the task off without a word (the band never
        # reached), NaN failed later as "activation must be finite", naming nothing
        self.d_min = _finite("d_min", d_min)
        self.delta = check_positive("delta", delta)
        self.gain = check_positive("gain", gain)
        self.max_rate = check_positive("max_rate", max_rate, allow_inf=True)
        self.outer_gain = self.gain if outer_gain is None else check_positive("outer_gain",
                                                                            outer_gain)

    def _fill(self, state, activation, jacobian, reference_rate) -> None:
        obs = state.obstacles
        k = self.max_obstacles
        if obs.shape[0] != k:
            raise ValueError(f"state has {obs.shape[0]} obstacle slots, the task {k}")
        _obstacle_kernel(obs, state.eta, self.robot_radius, self.d_min, self.delta, self.gain,
                         self.max_rate, self.x[:k], activation[:k], jacobian[:k],
                         reference_rate[:k], state.base_velocity, self.stop_time)
        if self.arm:
            _arm_kernel(obs, state.eta, ARM_BASE_OFFSET, state.site_position,
                        state.site_jacobian, self.arm_radius, self.d_min, self.delta,
                        self.gain, self.max_rate, self.x[k:2 * k], activation[k:2 * k],
                        jacobian[k:2 * k], reference_rate[k:2 * k])
        if self.outer_pass:
            o = k * (1 + self.arm)
            _outer_pass_kernel(obs, state.eta, ARM_BASE_OFFSET, state.site_position,
                               state.site_jacobian, activation[:k],
                               activation[k:o] if self.arm else activation[:k],
                               self.outer_y_min, self.outer_band,
                               self.outer_gain, self.max_rate, self.x[o:], activation[o:],
                               jacobian[o:], reference_rate[o:])
