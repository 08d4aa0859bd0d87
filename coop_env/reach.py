"""The single-robot reach scenario: one YouBot brings its gripper to a target pose (Gymnasium).

The scene is assembled from the parts of :mod:`coop_env.scene`: ``make_floor_spec`` +
``add_robots(spec, ["youbot"])`` + obstacle slots + a target-pose marker (a mocap body with
three coloured axes, visual only), no object and no welds. Registered as Gymnasium id
``coop_env/YouBotReach-v0``; ``coop_env.parallel_env``-style code uses the class directly.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium.utils import seeding

from coop_env import _display
from coop_env import _kernels as kn
from coop_env import robot as rb
from coop_env import scene as scn
from coop_env._checks import is_finite_number, is_int
from coop_env.layout import reach_layout
from coop_env.transport_env import check_obs_dtype, real_array

AGENT = "youbot"
PREFIX = AGENT + "/"
TARGET_MIN_MANIPULABILITY = 0.006
"""Targets are drawn from arm configurations whose manipulability (product of the singular
values of the 6x5 arm Jacobian of the ``tool`` site) is at least this, twice the controllers'
default threshold (0.003): such a target can be reached with the threshold respected."""
TARGET_JOINT_MARGIN = 0.35
"""Target configurations keep this distance [rad] from every joint limit (beyond the
controllers' 0.25 rad joint-limit band)."""
END_REASONS = ("running", "success", "collision", "max_cycles")
"""``info["end_reason"]`` is an index into this tuple: 0 while the episode runs."""


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


#: The drawn targets' base distance range [m] (``target_distance=None``).
DEFAULT_TARGET_DISTANCE = (1.6, 2.4)

class YouBotReachEnv(gymnasium.Env):
    """One KUKA YouBot reaches a target gripper pose with base and arm, past an obstacle.

    Physics at ``physics_hz`` (500 Hz), control at ``control_hz`` (100 Hz), like
    :class:`coop_env.transport_env.CoopTransportEnv`, whose robot, actuation and conventions
    this environment shares (``docs/architecture.md``).

    **Episode.** The base starts at the origin facing +x, the arm in
    :data:`coop_env.scene.INITIAL_ARM_POSE`. The target is the ``tool`` site pose of the same
    robot in a random configuration (seeded by ``reset(seed=...)``), so it is always within
    reach and its attitude is feasible for the 5-DOF arm:

    - arm joints uniform within the limits shrunk by :data:`TARGET_JOINT_MARGIN`
      (joint 1 in [-1.2, 1.2] so the arm works ahead of its base; joint 3 >= 0.35 rad, the
      elbow branch of the start pose: switching branch crosses the elbow singularity),
      accepted only when the tool is 0.15-0.60 m above the floor, at least 0.30 m ahead of
      the arm's first joint (not folded over the base) and the manipulability is at least
      :data:`TARGET_MIN_MANIPULABILITY`;
    - base at distance ``target_distance`` (uniform, default [1.6, 2.4] m; refused with a
      fixed ``target``, which draws nothing) in a direction
      within +-0.6 rad of +x, yaw within +-0.6 rad of that direction.

    One obstacle (vertical cylinder, radius uniform in [0.10, 0.18] m) stands beside the
    straight line from the start tool point to the target: its centre at a fraction in
    [0.35, 0.55] of the line, its surface 0.10-0.15 m to one side (random). The arm passes; the
    base (0.36 m wide) hits it if it drives straight. ``obstacles=[(x, y, r), ...]`` and
    ``target=(pos3, quat4)`` override the random draws (``obstacles=[]``: none).

    **Action**: ``Box(8)`` (dtype ``obs_dtype``), ``ydot = [qdot_1..qdot_5, vx, vy, wz]``
    exactly as in the transport environment: arm joint velocities (+-pi/2 rad/s, velocity
    servos), base velocity in the base frame (+-0.8 m/s, +-2.0 rad/s), rotated into the
    world-frame slide joints with the yaw at the start of the cycle and tracked with time
    constant ``base_time_constant`` (longer than one physics step, ``1 / physics_hz``);
    ``base_noise`` > 0 adds seeded Gaussian noise (std, base frame) to the base command every
    cycle. Out-of-bound values are clipped; float32 and float64 arrays are accepted; NaN/inf or
    a wrong shape raise ``ValueError``.

    **Observation**: ``Box(23 + 4 K)``, K = ``max_obstacles``; the layout
    (:func:`coop_env.layout.reach_layout`) is ``env.unwrapped.obs_layout``, and
    ``env.unwrapped.obs_index`` maps each name to its slice. For the default K = 1:

    | index | name | meaning | unit |
    |---|---|---|---|
    | 0:5 | q | arm joint positions | rad |
    | 5:10 | qdot | arm joint velocities | rad/s |
    | 10:13 | base_pose | base pose [x, y, psi], world | m, rad |
    | 13:16 | base_vel | measured base velocity [vx, vy, wz], base frame | m/s, rad/s |
    | 16:19 | target_pos | target position of the tool site, world | m |
    | 19:23 | target_quat | target orientation of the tool frame, world (w, x, y, z) | - |
    | 23:27 | obstacles | 1 x (dx, dy, radius, valid), nearest first; unused rows 0 | m |

    ``obstacles``: obstacle centre minus base position (world axes), radius, 1.0, nearest
    surface first; unused rows are all zero (the transport environment's format).

    ``obs_dtype``: ``"float64"`` (default: the scripted reach policy reads these observations and
    the committed reach results are reproduced bit for bit from them) or ``"float32"`` (for a
    learner); it is the dtype of the observations and of both spaces.

    ``arm_limits``: ``"mechanical"`` (default) or ``"driver"``: the KUKA driver's soft joint
    limits stop the arm (:class:`coop_env.CoopTransportEnv`'s option of the same name).

    **Success**: position error ``||p_target - p_tool|| < position_tolerance`` (default 0.01 m)
    and attitude error (angle of ``R_target R_tool^T``) ``< attitude_tolerance`` (default
    0.05 rad) held for ``success_hold`` seconds (default 0.5 s) without interruption.

    **Infos**, the same keys from ``reset`` to the last step, numbers and float arrays only:
    ``position_error`` (m), ``attitude_error`` (rad), ``clearance`` (m: smallest
    horizontal distance from the base collision box to any obstacle surface, negative when
    penetrating, 100.0 with no obstacle), ``collision`` (bool: any robot geom, base or arm,
    touches an obstacle), ``success`` (bool, the criterion above), ``time`` (s),
    ``tool_pos`` (3), ``tool_quat`` (4), ``base_cmd_world`` (3, servo set-points applied),
    ``end_reason`` (int: 0 while running, then an index into :data:`END_REASONS`: success,
    collision or max_cycles).

    **Reward**, per cycle: ``-(position_error + 0.2 attitude_error)``, -10 on collision, +10 on
    success. **Termination** on success (unless ``terminate_on_success=False``: fixed-horizon
    experiments) or collision; **truncation** after ``max_cycles``.

    ``render_mode="rgb_array"``: a camera that keeps the robot and the target in view.
    Copies (``pickle``, ``cloudpickle``, ``copy.deepcopy``) continue exactly like the original;
    the renderer is recreated at the copy's first render.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(
        self,
        *,
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
        max_cycles: int = 2000,
        control_hz: float = 100.0,
        physics_hz: float = 500.0,
        arm_kv: float = 20.0,
        base_time_constant: float = 0.05,
        base_noise: float = 0.0,
        max_obstacles: int = 1,
        obstacles=None,
        target=None,
        target_distance: tuple[float, float] | None = None,
        position_tolerance: float = 0.01,
        attitude_tolerance: float = 0.05,
        success_hold: float = 0.5,
        terminate_on_success: bool = True,
        obs_dtype: str = "float64",
        arm_limits: str = "mechanical",
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or "
                             f"None, got {render_mode!r}")
        substeps = scn.check_timing(max_cycles, control_hz, physics_hz, base_noise)
        scn.check_base_time_constant(base_time_constant, physics_hz)
        self._arm_lo, self._arm_hi = rb.arm_stops(arm_limits)
        self.arm_limits = arm_limits
        self._dt = 1.0 / float(control_hz)  # one control cycle, for the driver's stops
        for name, value in (("position_tolerance", position_tolerance),
                            ("attitude_tolerance", attitude_tolerance)):
            if not is_finite_number(value) or value <= 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if not is_finite_number(success_hold) or success_hold < 0:
            raise ValueError(f"success_hold must be >= 0, got {success_hold!r}")
        if not is_int(max_obstacles) or max_obstacles < 1:
            raise ValueError(f"max_obstacles must be a positive int, got {max_obstacles!r}")
        if target is not None and target_distance is not None:
            # it was taken and never used: a fixed target has no drawn distance
            raise ValueError("target_distance: only drawn targets use it; this env's target= "
                             "is fixed")
        try:  # a number, or three values, was numpy's or the unpacking's error
            lo, hi = (float(v) for v in (DEFAULT_TARGET_DISTANCE if target_distance is None
                                         else target_distance))
        except (TypeError, ValueError):
            lo = hi = float("nan")
        if not (np.isfinite(lo) and np.isfinite(hi) and 0.5 <= lo <= hi):
            raise ValueError(f"target_distance must be (low, high) with 0.5 <= low <= high, "
                             f"got {target_distance!r}")
        self.obs_dtype = check_obs_dtype(obs_dtype)
        self.render_mode = render_mode
        # one frame per step: a recorded video plays in simulated time (class: the default rate)
        self.metadata = {**type(self).metadata, "render_fps": _display.render_fps(control_hz)}
        self.width, self.height = _display.frame_size(width, height)
        self.max_cycles = int(max_cycles)
        self.control_hz, self.physics_hz = float(control_hz), float(physics_hz)
        self.n_substeps = substeps
        self.base_noise = float(base_noise)
        self.base_time_constant = float(base_time_constant)
        self.target_distance = (lo, hi)
        self.position_tolerance = float(position_tolerance)
        self.attitude_tolerance = float(attitude_tolerance)
        self.hold_cycles = int(round(success_hold * self.control_hz))
        if not isinstance(terminate_on_success, bool | np.bool_):  # bool("no") is True
            raise ValueError(f"terminate_on_success must be a bool, got "
                             f"{terminate_on_success!r}")
        self.terminate_on_success = bool(terminate_on_success)
        self.K = int(max_obstacles)
        self._obstacles_arg = scn.check_obstacles(obstacles, self.K)
        self._target_arg = self._check_target(target)

        self.params = rb.RobotParams(arm_kv=arm_kv, base_time_constant=base_time_constant)
        self.model = self._build_model()
        self.model.opt.timestep = 1.0 / self.physics_hz
        _display.fit_offscreen(self.model, self.width, self.height)
        self.data = mujoco.MjData(self.model)
        self._scratch = mujoco.MjData(self.model)  # FK of candidate targets

        m = self.model

        def jq(n):
            return int(m.jnt_qposadr[m.joint(PREFIX + n).id])

        def jd(n):
            return int(m.jnt_dofadr[m.joint(PREFIX + n).id])

        self._qpos_arm = np.array([jq(n) for n in rb.ARM_JOINTS])
        self._qpos_arm_2d = self._qpos_arm.reshape(1, -1)
        self._dof_arm = np.array([jd(n) for n in rb.ARM_JOINTS])
        self._qpos_base = np.array([jq(n) for n in rb.BASE_JOINTS])
        self._dof_base = np.array([jd(n) for n in rb.BASE_JOINTS])
        self._qpos_yaw = np.array([self._qpos_base[2]])
        self._act_base = np.array([[m.actuator(PREFIX + n).id for n in rb.BASE_JOINTS]])
        self._act_arm = np.array([[m.actuator(PREFIX + n).id for n in rb.ARM_JOINTS]])
        self._tool_site = m.site(PREFIX + "tool").id
        self._obstacle_geom = np.array([m.geom(f"obstacle_{k}").id for k in range(self.K)])
        self._target_mocap = int(m.body_mocapid[m.body("target").id])
        self._arm_dofs = self._dof_arm.copy()

        self.obs_layout = reach_layout(self.K)
        self.obs_index = dict(self.obs_layout.slices)
        self.obs_dim = self.obs_layout.size
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.obs_dim,),
                                                      self.obs_dtype)
        self.action_space = gymnasium.spaces.Box(rb.ACTION_LOW.astype(self.obs_dtype),
                                                 rb.ACTION_HIGH.astype(self.obs_dtype), (8,),
                                                 self.obs_dtype)
        self._act = np.zeros((1, 8))
        self._noise = np.zeros((1, 3))
        self._base_cmd = np.zeros((1, 3))
        self._obs = np.zeros(self.obs_dim)
        self._obst = np.zeros((0, 3))
        self._target_pos = np.zeros(3)
        self._target_quat = np.array([1.0, 0, 0, 0])
        self._target_mat = np.eye(3)
        self._tool_quat = np.zeros(4)
        self._err_quat = np.zeros(4)
        self._cycle = 0
        self._held = 0
        self._renderer = None
        self._camera = None
        self._ever_reset = False
        # through gymnasium's own attributes: ``np_random_seed`` reports the seed of the last
        # seeded reset (assigning ``self.np_random`` would set it to -1)
        self._np_random, self._np_random_seed = seeding.np_random(None)

    def __getstate__(self) -> dict:
        # the renderer holds a GL context (ctypes pointers) and MjvCamera does not pickle
        return {k: v for k, v in self.__dict__.items() if k not in ("_renderer", "_camera")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._renderer = self._camera = None  # recreated at the first render
        self.obs_dtype = check_obs_dtype(self.obs_dtype.name)  # numpy's own dtype object

    # -----------------------------------------------------------------------------------------
    def _build_model(self) -> mujoco.MjModel:
        spec = mujoco.MjSpec()
        spec.modelname = "youbot_reach"
        rb.make_floor_spec(spec)
        scn.add_robots(spec, [AGENT], self.params)
        scn.add_obstacle_slots(spec, self.K)
        # target pose marker: a small sphere with the three tool axes (x red, y green, z blue)
        tgt = spec.worldbody.add_body(name="target", mocap=True, pos=[1.0, 0.0, 0.4])
        tgt.add_geom(name="target_point", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.015, 0, 0],
                     rgba=[0.1, 0.8, 0.2, 0.8], contype=0, conaffinity=0)
        for axis, rgba in ((0, [0.9, 0.1, 0.1, 0.8]), (1, [0.1, 0.8, 0.1, 0.8]),
                           (2, [0.1, 0.2, 0.9, 0.8])):
            end = [0.0, 0.0, 0.0]
            end[axis] = 0.08
            tgt.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0] + end,
                         size=[0.005, 0, 0], rgba=rgba, contype=0, conaffinity=0)
        model = spec.compile()
        rb.set_base_gains(model, [PREFIX], self.params.base_time_constant)
        return model

    @staticmethod
    def _check_target(target):
        if target is None:
            return None
        try:
            pos, quat = target
        except (TypeError, ValueError):
            raise ValueError("target must be (position (3,), quaternion (4,) w x y z)") from None
        pos = np.asarray(pos, dtype=np.float64)
        quat = np.asarray(quat, dtype=np.float64)
        if pos.shape != (3,) or quat.shape != (4,) or not np.all(np.isfinite(pos)) \
                or not np.all(np.isfinite(quat)) or np.linalg.norm(quat) < 1e-9:
            raise ValueError("target must be (position (3,), quaternion (4,) w x y z), finite, "
                             "non-zero quaternion")
        return pos, quat / np.linalg.norm(quat)

    # -----------------------------------------------------------------------------------------
    # target and obstacle sampling
    # -----------------------------------------------------------------------------------------
    def _arm_manipulability(self, d: mujoco.MjData) -> float:
        jp = np.zeros((3, self.model.nv))
        jr = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, d, jp, jr, self._tool_site)
        J = np.vstack([jp[:, self._arm_dofs], jr[:, self._arm_dofs]])
        return float(np.prod(np.linalg.svd(J, compute_uv=False)))

    def sample_target(self, rng: np.random.Generator):
        """A random target (pos, quat, base pose, arm configuration) per the class docstring."""
        lower = rb.ARM_JOINT_LIMITS[:, 0] + TARGET_JOINT_MARGIN
        upper = rb.ARM_JOINT_LIMITS[:, 1] - TARGET_JOINT_MARGIN
        lower[0], upper[0] = -1.2, 1.2
        lower[2] = max(lower[2], TARGET_JOINT_MARGIN)  # the start's elbow branch, q3 > 0
        d = self._scratch
        for _ in range(1000):
            q = rng.uniform(lower, upper)
            dist = rng.uniform(*self.target_distance)
            bearing = rng.uniform(-0.6, 0.6)
            eta = np.array([dist * math.cos(bearing), dist * math.sin(bearing),
                            _wrap(bearing + rng.uniform(-0.6, 0.6))])
            d.qpos[:] = 0.0
            d.qpos[self._qpos_base] = eta
            d.qpos[self._qpos_arm] = q
            mujoco.mj_kinematics(self.model, d)
            mujoco.mj_comPos(self.model, d)
            p = d.site_xpos[self._tool_site].copy()
            # tool ahead of joint 1 in the base frame (not folded back over the base)
            c, s = math.cos(eta[2]), math.sin(eta[2])
            ahead = c * (p[0] - eta[0]) + s * (p[1] - eta[1]) - 0.167
            if not (0.15 <= p[2] <= 0.60 and ahead >= 0.30):
                continue
            if self._arm_manipulability(d) < TARGET_MIN_MANIPULABILITY:
                continue
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, d.site_xmat[self._tool_site])
            return p, quat, eta, q
        raise RuntimeError("no feasible target found in 1000 draws")  # pragma: no cover

    @staticmethod
    def obstacle_beside_path(start_xy, goal_xy, radius: float, fraction: float,
                             surface_offset: float, side: float) -> np.ndarray:
        """Cylinder ``[x, y, r]`` whose surface is ``surface_offset`` to the ``side`` (+1 left,
        -1 right) of the segment start -> goal, at ``fraction`` of its length."""
        start = np.asarray(start_xy, dtype=float)
        u = np.asarray(goal_xy, dtype=float) - start
        length = float(np.hypot(*u))
        if length < 1e-6:
            raise ValueError("start and goal coincide: no path to put an obstacle beside")
        u /= length
        n = np.array([-u[1], u[0]]) * np.sign(side)
        c = start + fraction * length * u + (radius + surface_offset) * n
        return np.array([c[0], c[1], radius])

    # -----------------------------------------------------------------------------------------
    # Gymnasium API
    # -----------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None or not self._ever_reset:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        self._ever_reset = True
        rng = self.np_random
        m, d = self.model, self.data
        if self._target_arg is not None:
            pos, quat = self._target_arg
        else:
            pos, quat, _, _ = self.sample_target(rng)
        mujoco.mj_resetData(m, d)
        d.qpos[self._qpos_base] = 0.0
        d.qpos[self._qpos_arm] = scn.INITIAL_ARM_POSE
        mujoco.mj_kinematics(m, d)
        start_tool = d.site_xpos[self._tool_site, :2].copy()
        if self._obstacles_arg is not None:
            obst = self._obstacles_arg.copy()
        else:
            obst = self.obstacle_beside_path(
                start_tool, pos[:2], radius=rng.uniform(0.10, 0.18),
                fraction=rng.uniform(0.35, 0.55), surface_offset=rng.uniform(0.10, 0.15),
                side=1.0 if rng.uniform() < 0.5 else -1.0)[None]
        self._obst = np.ascontiguousarray(obst.reshape(-1, 3))
        for j in range(self.K):
            g = self._obstacle_geom[j]
            mocap = m.body_mocapid[m.geom_bodyid[g]]
            if j < len(self._obst):
                x, y, r = self._obst[j]
                d.mocap_pos[mocap] = [x, y, 0.0]
                m.geom_size[g, 0] = r
                m.geom_rgba[g, 3] = 1.0
            else:
                d.mocap_pos[mocap] = [scn.FAR_AWAY + 3 * j, scn.FAR_AWAY, 0.0]
                m.geom_size[g, 0] = 0.1
                m.geom_rgba[g, 3] = 0.0
        g = self._obstacle_geom
        m.geom_rbound[g] = np.hypot(m.geom_size[g, 0], m.geom_size[g, 1])
        m.geom_aabb[g, 3:5] = m.geom_size[g, :1]
        self._target_pos[:] = pos
        self._target_quat[:] = quat
        mujoco.mju_quat2Mat(self._target_mat.reshape(9), self._target_quat)
        d.mocap_pos[self._target_mocap] = pos
        d.mocap_quat[self._target_mocap] = quat
        mujoco.mj_forward(m, d)
        self._cycle = 0
        self._held = 0
        self._base_cmd[:] = 0.0
        obs = self._observe()
        info = self._info(False, False, end_reason=0)
        return obs, info

    def step(self, action):
        if not self._ever_reset:
            raise ValueError("step() called before reset(): call reset() first")
        try:
            a = real_array(action)  # numpy's "could not convert string" named no action
        except TypeError:
            raise ValueError(f"action must be real numbers, got {action!r}") from None
        if a.shape != (8,):
            raise ValueError(f"action must have shape (8,), got {a.shape}")
        self._act[0] = a
        if self.base_noise > 0:
            # refuse a non-finite action before the draw: it leaves the generator as it was
            if not np.isfinite(self._act).all():
                raise ValueError("action contains NaN or inf")
            self._noise[0] = self.np_random.normal(0.0, self.base_noise, 3)
        d = self.data
        bad = kn.apply_actions(self._act, rb.ACTION_LOW, rb.ACTION_HIGH, self._noise, d.qpos,
                               self._qpos_yaw, d.ctrl, self._act_base, self._act_arm,
                               self._base_cmd, self._qpos_arm_2d, self._arm_lo, self._arm_hi,
                               self._dt)
        if bad >= 0:
            raise ValueError("action contains NaN or inf")
        mujoco.mj_step(self.model, d, nstep=self.n_substeps)
        self._cycle += 1
        collision = d.ncon > 0  # only robot-obstacle pairs can touch (contype filtering)
        obs = self._observe()
        e_p, e_r = self._errors()
        within = e_p < self.position_tolerance and e_r < self.attitude_tolerance
        self._held = self._held + 1 if within else 0
        success = within and self._held >= max(self.hold_cycles, 1)
        reward = -(e_p + 0.2 * e_r) - (10.0 if collision else 0.0) + (10.0 if success else 0.0)
        terminated = bool((success and self.terminate_on_success) or collision)
        truncated = (not terminated) and self._cycle >= self.max_cycles
        reason = 0
        if terminated or truncated:
            reason = END_REASONS.index("collision" if collision else "success" if success else
                                       "max_cycles")
        info = self._info(collision, success, e_p, e_r, end_reason=reason)
        return obs, reward, terminated, truncated, info

    # -----------------------------------------------------------------------------------------
    def _errors(self) -> tuple[float, float]:
        d = self.data
        e_p = float(np.linalg.norm(self._target_pos - d.site_xpos[self._tool_site]))
        mujoco.mju_mat2Quat(self._tool_quat, d.site_xmat[self._tool_site])
        # angle of the relative rotation: 2 acos |<q_target, q_tool>|
        dot = abs(float(np.dot(self._target_quat, self._tool_quat)))
        e_r = 2.0 * math.acos(min(dot, 1.0))
        return e_p, e_r

    def _clearance(self) -> float:
        d = self.data
        x, y, psi = d.qpos[self._qpos_base]
        c, s = math.cos(psi), math.sin(psi)
        hx, hy = rb.BASE_BOX_HALF[0], rb.BASE_BOX_HALF[1]
        best = 100.0
        for j, (ox, oy, r) in enumerate(self._obst):
            dx, dy = ox - x, oy - y
            lx = abs(c * dx + s * dy) - hx
            ly = abs(-s * dx + c * dy) - hy
            out = math.hypot(max(lx, 0.0), max(ly, 0.0)) + min(max(lx, ly), 0.0) - r
            best = out if j == 0 else min(best, out)
        return float(best)  # a Python float in the infos (np.float64 from the obstacle rows)

    def _observe(self) -> np.ndarray:
        d, o, ix = self.data, self._obs, self.obs_index
        o[ix["q"]] = d.qpos[self._qpos_arm]
        o[ix["qdot"]] = d.qvel[self._dof_arm]
        x, y, psi = d.qpos[self._qpos_base]
        o[ix["base_pose"]] = x, y, psi
        c, s = math.cos(psi), math.sin(psi)
        vx, vy = d.qvel[self._dof_base[0]], d.qvel[self._dof_base[1]]
        o[ix["base_vel"]] = c * vx + s * vy, -s * vx + c * vy, d.qvel[self._dof_base[2]]
        o[ix["target_pos"]] = self._target_pos
        o[ix["target_quat"]] = self._target_quat
        rows = o[ix["obstacles"]].reshape(self.K, 4)
        rows[:] = 0.0
        if len(self._obst):
            rel = self._obst[:, :2] - np.array([x, y])
            order = np.argsort(np.hypot(rel[:, 0], rel[:, 1]) - self._obst[:, 2], kind="stable")
            for r, j in enumerate(order):
                rows[r] = rel[j, 0], rel[j, 1], self._obst[j, 2], 1.0
        return o.astype(self.obs_dtype)  # a copy, also for float64

    def _info(self, collision: bool, success: bool, e_p: float | None = None,
              e_r: float | None = None, *, end_reason: int) -> dict[str, Any]:
        if e_p is None:
            e_p, e_r = self._errors()
        d = self.data
        return {"position_error": e_p, "attitude_error": e_r, "clearance": self._clearance(),
                "collision": bool(collision), "success": bool(success),
                "time": self._cycle / self.control_hz,
                "tool_pos": d.site_xpos[self._tool_site].copy(),
                "tool_quat": self._tool_quat.copy(), "base_cmd_world": self._base_cmd[0].copy(),
                "end_reason": end_reason}

    @property
    def obstacles(self) -> np.ndarray:
        """World obstacle rows ``[x, y, r]`` of the episode."""
        return self._obst.copy()

    @property
    def target(self) -> tuple[np.ndarray, np.ndarray]:
        """Target ``(position, quaternion w x y z)`` of the episode."""
        return self._target_pos.copy(), self._target_quat.copy()

    # -----------------------------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without render_mode; pass render_mode=...")
            return None
        if self._camera is None:
            self._camera = mujoco.MjvCamera()
            self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
            self._camera.azimuth = 225.0
            self._camera.elevation = -35.0
        d = self.data
        pts = np.vstack([d.qpos[self._qpos_base][:2], self._target_pos[:2]])
        centre = pts.mean(axis=0)
        spread = float(np.linalg.norm(pts[0] - pts[1]))
        self._camera.lookat[:] = [centre[0], centre[1], 0.25]
        self._camera.distance = 2.5 + 1.0 * spread
        if self._renderer is None:
            self._renderer = _display.offscreen_renderer(self.model, self.height, self.width)
        self._renderer.update_scene(d, camera=self._camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
