"""Scenarios and their reference generators (the source of the desired object twist).

The reference generator plays the role of the paper's operator or mission layer: at the start of
every control cycle it produces the desired object twist ``xdot_ref = [v; w]`` (world frame, of
the object frame origin), which the environment broadcasts in every agent's observation.

- :class:`TeleopProfile` (scenario ``teleop``): a scripted operator, a list of
  ``(duration_s, twist6)`` segments held piecewise constant; after the last one it commands zero.
- :class:`GoalPositionLoop` (scenario ``obstacle``): a saturated proportional position loop on
  the object's x, y and yaw toward the goal, holding z, roll and pitch at their start values.
- :class:`KeyboardReference` (``reference="keyboard"``): a person drives the object live through
  MuJoCo's viewer (human render mode).
- :class:`AccelerationLimited` (``reference_accel=(a_lin, a_ang)``): wraps any of them so the twist
  changes by at most ``a * dt`` per control cycle, as a real operator's joystick or a mission
  layer would; off by default.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping, Sequence

import numpy as np

import youbot_description as yd
from coop_env._kernels import position_loop

#: Default operator profile (section 4 of the paper, Fig. 5c/6): hold still, then tilt the
#: object about world x (no linear velocity: the reference has zero z) so that youbot_b's end
#: (at -y) rises and its arm stretches toward its singular straight configuration while
#: youbot_a's end goes down; b's manipulability task activates (never fully), b cannot follow
#: and the cooperative velocity gains a linear z the operator never asked for. Then tilt back
#: while driving forward and turning; finally raise the object a little while tilting it
#: gently the first way again.
DEFAULT_TELEOP_PROFILE: tuple[tuple[float, tuple[float, ...]], ...] = (
    (0.5, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
    (4.0, (0.0, 0.0, 0.0, -0.10, 0.0, 0.0)),
    (2.5, (0.05, 0.0, 0.0, 0.10, 0.0, 0.10)),
    (1.0, (0.0, 0.0, 0.02, -0.03, 0.0, 0.0)),
)


def validate_profile(profile) -> tuple[np.ndarray, np.ndarray]:
    """Check a teleop profile and return (segment end times (S,), twists (S, 6))."""
    try:
        segments = list(profile)
    except TypeError as exc:
        raise ValueError("teleop profile must be a sequence of (duration_s, twist6)") from exc
    if not segments:
        raise ValueError("teleop profile must have at least one segment")
    durations, twists = [], []
    for k, seg in enumerate(segments):
        try:
            duration, twist = seg
            duration = float(duration)
            twist = np.asarray(twist, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"teleop profile segment {k} must be (duration_s, twist6)") from exc
        if not np.isfinite(duration) or duration <= 0:
            raise ValueError(f"teleop profile segment {k}: duration must be > 0, got {duration}")
        if twist.shape != (6,) or not np.all(np.isfinite(twist)):
            raise ValueError(f"teleop profile segment {k}: twist must be 6 finite numbers")
        durations.append(duration)
        twists.append(twist)
    return np.cumsum(durations), np.array(twists)


class TeleopProfile:
    """Piecewise-constant operator twist: segment k holds for ``duration_k`` seconds."""

    def __init__(self, profile: Sequence = DEFAULT_TELEOP_PROFILE):
        self.ends, self.twists = validate_profile(profile)
        # Python floats for bisect: np.searchsorted on a scalar costs ~1 us per control cycle
        self._ends_list = self.ends.tolist()

    @property
    def duration(self) -> float:
        return float(self.ends[-1])

    def reset(self, object_pose: np.ndarray, goal: np.ndarray) -> None:
        pass

    def __call__(self, t: float, object_pos: np.ndarray, object_mat: np.ndarray) -> np.ndarray:
        k = bisect.bisect_right(self._ends_list, t)  # == np.searchsorted(side="right")
        if k >= len(self._ends_list):
            return np.zeros(6)
        return self.twists[k].copy()


def object_yaw(mat: np.ndarray) -> float:
    """Heading of the object's x axis in the world xy plane [rad]."""
    return float(np.arctan2(mat[1, 0], mat[0, 0]))


def _rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (axis * angle)."""
    c = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(c)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = np.sin(angle)
    if s < 1e-9:
        return 0.5 * w
    return w * angle / (2 * s)


_F64 = np.dtype(np.float64)


def _is_f64_c(a) -> bool:
    # identity test on the dtype: cheap, and a miss only costs a (value-preserving) copy
    return type(a) is np.ndarray and a.dtype is _F64 and a.flags.c_contiguous


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class GoalPositionLoop:
    """Saturated position loop toward the goal (x, y, yaw); z, roll and pitch held at start.

    ``v_xy = sat(k_p (goal_xy - p_xy), v_max)``, ``w_z = sat(k_p wrap(goal_yaw - yaw), w_max)``,
    ``v_z = k_p (z_0 - z)`` and ``[w_x, w_y]`` from the orientation error to the start tilt
    turned to the current yaw (a rotation-vector error, saturated with w_max).

    ``v_max`` defaults to 0.25 m/s (the object reaches the 4 m goal in ~19 s, near the
    paper's pace; at 0.15 m/s the randomized goals at 4.5 m did not fit the 3000-cycle episode).
    """

    #: the keyword arguments ``CoopTransportEnv(position_loop=...)`` takes
    KEYS = ("gain", "v_max", "w_max")

    @classmethod
    def from_dict(cls, params) -> GoalPositionLoop:
        """A loop from ``CoopTransportEnv``'s ``position_loop`` mapping (None: the defaults);
        ValueError naming an unknown key."""
        if params is None:
            return cls()
        if not isinstance(params, Mapping):
            raise ValueError(f"position_loop must be a mapping of {', '.join(cls.KEYS)}, got "
                             f"{type(params).__name__}")
        unknown = sorted(set(params) - set(cls.KEYS))
        if unknown:
            raise ValueError(f"position_loop: unknown key {unknown[0]!r}; known: "
                             f"{', '.join(cls.KEYS)}")
        return cls(**params)

    def __init__(self, gain: float = 0.5, v_max: float = 0.25, w_max: float = 0.2):
        for name, value in (("gain", gain), ("v_max", v_max), ("w_max", w_max)):
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"position loop {name} must be > 0, got {value!r}")
        self.gain, self.v_max, self.w_max = float(gain), float(v_max), float(w_max)
        self.goal = np.zeros(3)
        self.z0 = 0.0
        self.tilt0 = np.eye(3)  # start orientation with its yaw removed

    def reset(self, object_pose: tuple[np.ndarray, np.ndarray], goal: np.ndarray) -> None:
        pos, mat = object_pose
        self.goal = np.asarray(goal, dtype=np.float64).copy()
        self.z0 = float(pos[2])
        self.tilt0 = _rot_z(-object_yaw(mat)) @ mat

    def __call__(self, t: float, object_pos: np.ndarray, object_mat: np.ndarray) -> np.ndarray:
        out = np.zeros(6)  # fresh: the caller may keep it (the env stores it as xdot_ref)
        # the env passes MjData's float64 C-contiguous views: skip the conversion copies
        if not (_is_f64_c(object_pos) and _is_f64_c(object_mat)):  # lists etc.: as before
            object_pos = np.ascontiguousarray(object_pos, dtype=np.float64)
            object_mat = np.ascontiguousarray(object_mat, dtype=np.float64)
        position_loop(self.goal, self.z0, self.tilt0, self.gain, self.v_max, self.w_max,
                      object_pos, object_mat, out)
        return out

    def reference_numpy(self, object_pos: np.ndarray, object_mat: np.ndarray) -> np.ndarray:
        """Plain-numpy version of :meth:`__call__` (the documented formula, used by tests)."""
        k = self.gain
        twist = np.zeros(6)
        v = k * (self.goal[:2] - object_pos[:2])
        speed = np.hypot(v[0], v[1])
        if speed > self.v_max:
            v *= self.v_max / speed
        twist[:2] = v
        twist[2] = np.clip(k * (self.z0 - object_pos[2]), -self.v_max, self.v_max)
        yaw = object_yaw(object_mat)
        e_yaw = (self.goal[2] - yaw + np.pi) % (2 * np.pi) - np.pi
        twist[5] = np.clip(k * e_yaw, -self.w_max, self.w_max)
        hold = _rot_z(yaw) @ self.tilt0
        e_rot = _rotvec(hold @ object_mat.T)
        twist[3:5] = np.clip(k * e_rot[:2], -self.w_max, self.w_max)
        return twist


class KeyboardReference:
    """Live operator through MuJoCo's viewer key callback (human render mode only).

    Keys (held state toggles per press, each press adds one step):
    arrows: +-x / +-y at ``step`` m/s; PageUp/PageDown: +-z; Q/E: +-yaw rate;
    space: stop. The current twist is printed on each change.
    """

    KEYS = {265: (0, 1), 264: (0, -1), 263: (1, 1), 262: (1, -1), 266: (2, 1), 267: (2, -1),
            81: (5, 1), 69: (5, -1)}

    def __init__(self, step: float = 0.03, rot_step: float = 0.05):
        self.step, self.rot_step = step, rot_step
        self.twist = np.zeros(6)

    def reset(self, object_pose, goal) -> None:
        self.twist[:] = 0.0

    def key_callback(self, keycode: int) -> None:
        if keycode == 32:
            self.twist[:] = 0.0
        elif keycode in self.KEYS:
            axis, sign = self.KEYS[keycode]
            self.twist[axis] += sign * (self.rot_step if axis >= 3 else self.step)
        else:
            return
        print(f"xdot_ref = {np.round(self.twist, 3).tolist()}")

    def __call__(self, t: float, object_pos: np.ndarray, object_mat: np.ndarray) -> np.ndarray:
        return self.twist.copy()


# ---------------------------------------------------------------------------------------------
# Layouts of the obstacle scenario
# ---------------------------------------------------------------------------------------------
DEFAULT_GOAL = (4.0, 0.0, 0.0)
"""Goal of the obstacle scenario: object frame at x = 4 m, y = 0, yaw 0 (start at the origin)."""
DEFAULT_OBSTACLE_X = 2.0
DEFAULT_OBSTACLE_RADIUS = 0.15
DEFAULT_OBSTACLE_OUTWARD = 0.15
"""Default shift [m] of the obstacle away from the object, perpendicular to the near agent's
path. Centred exactly on the path, the avoidance may deflect the base either way, and when it
deflects it outward the cylinder passes between the base and the object and hits the arm; a
little outward (the base still hits it when driven straight: 0.15 m < the 0.18 m half-width
of the base plus the radius) makes the ensemble deviate toward the object side, as in the
paper's Fig. 8."""


#: Smallest distance [m] at the start between the obstacle's surface and any base centre: the
#: base's half diagonal (0.34 m) and more than the obstacle task's band (0.35 m), so that no robot
#: starts inside its activation band.
START_CLEARANCE = 0.8
#: A base's half diagonal [m] (the YouBot's base box): a cylinder surface nearer a base centre
#: may be inside the base.
BASE_HALF_DIAGONAL = float(np.hypot(*yd.BASE_BOX_HALF[:2]))


def default_obstacles(base_xy_near: np.ndarray, goal: np.ndarray,
                      radius: float = DEFAULT_OBSTACLE_RADIUS, fraction: float = 0.5,
                      lateral: float = 0.0,
                      outward: float = DEFAULT_OBSTACLE_OUTWARD,
                      bases_xy: np.ndarray | None = None) -> np.ndarray:
    """One cylinder on the straight path of the named agent's base toward the goal.

    The ensemble translating straight from the start to the goal moves every base by the same
    displacement, so the obstacle is put at ``fraction`` of that path, shifted ``lateral`` m
    sideways of it (along the path's left normal) and ``outward`` m away from the object's start
    (the origin), see :data:`DEFAULT_OBSTACLE_OUTWARD`.

    ``bases_xy`` (N, 2): every base's start; the cylinder is then moved further along the path
    until its surface is at least :data:`START_CLEARANCE` from each of them. With three or
    more robots another base can stand on the named one's path (the radial layout puts two
    bases on one line for N = 3), so the cylinder may lie on several robots' ways. When the
    goal is so near the start that even the path's end leaves the cylinder within a base's
    half diagonal of a base centre, ValueError: it would stand on that robot
    (``goal=(0, 0, 3.1)`` put it inside ``youbot_b``, and the first cycle ended the episode
    as a collision).
    """
    start = np.asarray(base_xy_near, dtype=np.float64)
    end = start + np.asarray(goal[:2], dtype=np.float64)  # object starts at the origin
    d = end - start
    length = max(float(np.hypot(*d)), 1e-9)
    n = np.array([-d[1], d[0]]) / length
    away = n if float(n @ start) >= 0.0 else -n
    offset = lateral * n + outward * away
    f = float(fraction)
    if bases_xy is not None:
        others = np.asarray(bases_xy, dtype=np.float64).reshape(-1, 2)
        step = 0.01 / length  # 1 cm along the path
        while f < 1.0 and np.min(np.hypot(*(others - (start + f * d + offset)).T)) \
                < radius + START_CLEARANCE:
            f += step
    c = start + f * d + offset
    if bases_xy is not None:
        gap = float(np.min(np.hypot(*(others - c).T))) - radius
        if gap < BASE_HALF_DIAGONAL:
            raise ValueError(
                f"goal {tuple(round(float(g), 3) for g in goal)}: too near the start for the "
                f"obstacle scenario's cylinder, whose surface would stand {gap:.2f} m from a "
                f"base centre, on that robot (its half diagonal: {BASE_HALF_DIAGONAL:.2f} m); "
                "move the goal further or give obstacles=[...] (or obstacles=[])")
    return np.array([[c[0], c[1], radius]])


class AccelerationLimited:
    """Acceleration limit on any reference generator: per control cycle each linear component
    changes by at most ``a_lin * dt`` (m/s) and each angular one by ``a_ang * dt`` (rad/s).

    Steps of the inner reference (the start of the position loop, teleop segment changes) then
    become ramps, so the bases are not asked for a velocity jump they can only follow with a
    lag: with a lagging base, Algorithm 1 asks each 5-joint arm to make up the difference,
    which it cannot do exactly for a sideways motion (README, "Six policies")."""

    def __init__(self, inner, a_lin: float, a_ang: float, dt: float):
        for name, value in (("a_lin", a_lin), ("a_ang", a_ang), ("dt", dt)):
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"reference_accel: {name} must be > 0, got {value!r}")
        self.inner = inner
        self.max_step = np.array([a_lin] * 3 + [a_ang] * 3, dtype=np.float64) * float(dt)
        self._last = np.zeros(6)

    def __getattr__(self, name: str):
        # the inner generator's parameters (v_max, gain, profile, duration, key_callback ...)
        if name == "inner":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self, object_pose, goal) -> None:
        self.inner.reset(object_pose, goal)
        self._last = np.zeros(6)  # every episode starts at rest

    def __call__(self, t: float, object_pos: np.ndarray, object_mat: np.ndarray) -> np.ndarray:
        target = np.asarray(self.inner(t, object_pos, object_mat), dtype=np.float64)
        self._last = self._last + np.clip(target - self._last, -self.max_step, self.max_step)
        return self._last.copy()
