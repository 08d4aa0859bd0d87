"""The PettingZoo parallel environment: N YouBots carrying one object (cooperative transport)."""

from __future__ import annotations

import math
import time
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from coop_env import _display
from coop_env import _kernels as kn
from coop_env import robot as rb
from coop_env import scenarios as sc
from coop_env import scene as scn
from coop_env.layout import transport_layout

SCENARIOS = ("teleop", "obstacle")
END_REASONS = ("running", "goal", "collision", "overload", "max_cycles")
"""``infos[agent]["end_reason"]`` is an index into this tuple: 0 while the episode runs, then
why it ended (``END_REASONS[code]``)."""
REWARD_TERMS = ("tracking", "internal_force", "progress", "collision", "overload", "goal")
"""The team reward's terms; ``infos[agent]["reward_<term>"]`` holds each (the reward is their
sum)."""
_RUNNING = 0
OBS_DTYPES = ("float64", "float32")
"""``obs_dtype`` choices of the environments (numpy dtype names)."""


def check_obs_dtype(obs_dtype) -> np.dtype:
    """``obs_dtype`` as a numpy dtype, float32 or float64; ValueError otherwise."""
    try:  # np.dtype(None) is float64: None is refused, not taken for the default
        dt = None if obs_dtype is None else np.dtype(obs_dtype)
    except TypeError:
        dt = None
    if dt is None or dt.name not in OBS_DTYPES:
        raise ValueError(f"obs_dtype must be one of {OBS_DTYPES}, got {obs_dtype!r}")
    return dt


def _unreal_kind(action) -> str | None:
    """``"strings"`` or ``"complex values"`` when numpy would take ``action`` as such (it
    parses ``"1"`` as 1.0 and drops an imaginary part with only a ComplexWarning), else None;
    a ragged sequence raises numpy's error."""
    kind = getattr(getattr(action, "dtype", None), "kind", None)
    if kind is None:  # a list or tuple: the dtype numpy reads it as
        kind = np.asarray(action).dtype.kind
    return "strings" if kind in "USV" else "complex values" if kind == "c" else None


def real_array(action) -> np.ndarray:
    """``action`` as a float64 array; TypeError (the callers name the action) for what is not
    real numbers: None (numpy reads it as NaN), strings and complex values
    (:func:`_unreal_kind`)."""
    if action is None:
        raise TypeError("None")
    try:
        why = _unreal_kind(action)
    except (TypeError, ValueError) as exc:  # ragged
        raise TypeError(str(exc)) from None
    if why is not None:
        raise TypeError(why)
    try:
        return np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(str(exc)) from None


#: The default acceleration limit of the desired object twist [m/s^2, rad/s^2].
DEFAULT_REFERENCE_ACCEL = (0.5, 1.0)


def _check_ft_sensor(ft_sensor) -> dict | None:
    """None (no sensor), or the sensor's options ``{"noise": (N, N m), "bias": (N, N m)}``
    (standard deviations) from True or a dict with either key."""
    if ft_sensor is None or ft_sensor is False:
        return None
    out = {"noise": (0.0, 0.0), "bias": (0.0, 0.0)}
    if ft_sensor is True:
        return out
    if not isinstance(ft_sensor, dict) or set(ft_sensor) - set(out):
        raise ValueError(f"ft_sensor: expected None, True or a dict with 'noise' and/or 'bias' "
                         f"(force std [N], torque std [N m]), got {ft_sensor!r}")
    for key, value in ft_sensor.items():
        try:
            a, b = (float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"ft_sensor[{key!r}]: expected (force std [N], torque std [N m]), "
                             f"got {value!r}") from None
        if not (np.isfinite(a) and np.isfinite(b) and a >= 0 and b >= 0):
            raise ValueError(f"ft_sensor[{key!r}]: standard deviations must be finite and >= 0, "
                             f"got {value!r}")
        out[key] = (a, b)
    return out


class CoopTransportEnv(ParallelEnv):
    """N KUKA YouBots carrying one rigid object, welded to their grippers (PettingZoo parallel).

    The scene (:mod:`coop_env.scene`): agents ``youbot_a``, ``youbot_b`` (then ``youbot_c`` ...)
    stand radially around the object and face it; N = 2 carry a 0.6 kg bar along world y
    (``youbot_a`` at +y, ``youbot_b`` at -y), N >= 3 a round tray (0.3 kg per agent). Each
    gripper's ``tool`` site is welded to a grasp site on the object (firm grasp). Physics at
    ``physics_hz`` (500 Hz, implicitfast), control at ``control_hz`` (100 Hz): one ``step`` holds
    the commands for ``physics_hz / control_hz`` physics steps.

    **Scenarios** (``scenario=``):

    - ``"teleop"``: the desired object twist comes from an operator profile
      (:data:`coop_env.scenarios.DEFAULT_TELEOP_PROFILE`, or ``profile=[(duration_s, twist6),
      ...]``), which includes a phase that raises and tilts the object so that youbot_b's arm
      stretches toward its singular configuration (paper Fig. 5c/6). ``reference="keyboard"``
      lets a person drive it live in ``render_mode="human"`` (arrows x/y, PageUp/Down z, Q/E yaw,
      space stop). The observation's goal is the object's start pose. No obstacles by default.
    - ``"obstacle"``: the desired object twist is a saturated position loop toward the goal
      (default (4, 0, 0): x, y, yaw; z, roll, pitch held at start;
      :class:`coop_env.scenarios.GoalPositionLoop`, up to 0.25 m/s). A cylinder (r = 0.15 m)
      stands halfway along the straight path of the base of ``obstacle_near`` (default: the
      outermost robot on the right of the way to the goal, ``youbot_b`` for two and three
      robots, ``youbot_c`` for four), shifted 0.15 m outward (away from the object): driving the
      ensemble straight to the goal makes that base hit it, and avoiding it outward swings no
      arm into it. With three or more robots another base can stand on the same line (the
      cylinder is then moved along it until it is 0.8 m clear of every base at the start:
      :func:`coop_env.scenarios.default_obstacles`). ``obstacles=[(x, y, r), ...]`` and
      ``goal=(x, y, yaw)`` override the defaults; a goal so near the start that the default
      cylinder would stand on a robot raises ValueError at the reset (give ``obstacles``).
    - Options that the chosen scene would not use are refused, not ignored: ``goal`` with
      ``teleop``, ``profile`` unless the reference is ``"profile"``, ``position_loop`` unless it
      is ``"position_loop"``, ``obstacle_near`` with ``teleop`` or with ``obstacles``;
      ``max_obstacles=0`` leaves the obstacle scenario's cylinder no observation row, so it
      needs ``obstacles=[]``.
    - ``randomize=True`` draws from the reset seed: initial arm poses (joint1 +-0.05 rad,
      joints 2-4 +-0.08 rad around the default), and for ``obstacle`` the goal
      (x in [3.5, 4.5], y in [-0.5, 0.5], yaw in [-0.3, 0.3]) and the obstacle (radius
      [0.10, 0.20] m, at 35-65 % of the near agent's path, +-0.15 m sideways).
    - ``reference_accel=(a_lin, a_ang)`` (m/s^2, rad/s^2; default
      :data:`DEFAULT_REFERENCE_ACCEL`, (0.5, 1.0); None: off, the reference's raw steps)
      limits how fast the desired twist may change (:class:`coop_env.scenarios.
      AccelerationLimited`), turning the steps of the operator's profile and the start of the
      position loop into ramps, as an operator's input device and a real goal loop do: a
      velocity step is one the bases and arms can only follow with lags that load the grasps
      (``docs/results/reference_accel.md``).
    - ``ft_sensor`` (default None: off, as on the paper's robots): a wrist force/torque sensor
      per agent; its reading is the last entry of the observation, ``wrist_wrench`` (6): what
      the gripper applies to the object, ``[f; tau]`` with tau about the tool point, in the
      tool frame. ``True`` gives exact readings; ``{"noise": (sf, st), "bias": (bf, bt)}`` adds
      per-cycle Gaussian noise (std sf [N], st [N m]) and a per-episode offset drawn at reset
      (std bf, bt), both seeded by the reset seed. The cooperative policy's internal-force
      regulation reads it (``controllers.cooperation.force``).
    - ``arm_limits``: where each arm's driver stops a joint. ``"mechanical"`` (default): only
      the model's joint ranges (the URDF's, as hard stops); ``"driver"``: the KUKA driver's soft
      limits, 0.01-0.21 rad inside them (:data:`coop_env.robot.ARM_LIMIT_SETS`): each joint's
      rate is bounded so that the cycle ends no further out than the limit, and a joint at or
      past one gets no command further out (the servo's braking lets it pass by up to about
      0.02 rad at full speed).
      Give the controller the same set (``task_params={"joint_limits": {"limits":
      "driver"}}``) so that its joint-limit task keeps clear of them.

    **Action** of each agent: ``Box(8)`` (dtype ``obs_dtype``), the control vector ``ydot``:

    | index | meaning | unit | bounds |
    |---|---|---|---|
    | 0:5 | arm joint velocities qdot_1..qdot_5 | rad/s | +-pi/2 |
    | 5, 6 | base linear velocity vx, vy (base frame) | m/s | +-0.8 |
    | 7 | base yaw rate wz | rad/s | +-2.0 |

    Out-of-bound values are clipped to the bounds, and a base command that would need more
    than the mecanum wheels can turn (``|vx| + |vy| + 0.386 |wz| <= 0.8`` m/s: wheel radius
    0.05 m, half wheelbase plus half track 0.386 m, 16 rad/s per wheel) is scaled down as a whole,
    its direction kept; float32 and float64 arrays are both accepted
    (the simulation runs in float64 either way). NaN/inf, a wrong shape, a missing or unknown
    agent raise ``ValueError`` naming the agent; the environment state is left untouched and it
    stays usable (``check_action(agent, action)`` raises the same for one action, which the AEC
    form does at each agent's own step). The arm commands go to velocity servos (gain
    ``arm_kv``, force limited to the joint efforts, gravity compensated arm); the base command
    is rotated into the world-frame slide joints with the yaw at the start of the cycle and
    tracked by velocity servos with time
    constant ``base_time_constant`` (longer than one physics step, ``1 / physics_hz``: at or
    below it the servo is no lag at all; refused); ``base_noise`` > 0 adds seeded Gaussian noise
    (std, in the base frame, m/s and rad/s) to the base command each control cycle (a sloppy
    base).

    **Observation** of each agent: ``Box(39 + 4 K)``, K = ``max_obstacles``; the layout
    (:func:`coop_env.layout.transport_layout`) is ``env.unwrapped.obs_layout``, and
    ``env.unwrapped.obs_index`` maps each name to its slice. For the default K = 4:

    | index | name | meaning | unit |
    |---|---|---|---|
    | 0:5 | q | arm joint positions | rad |
    | 5:10 | qdot | arm joint velocities | rad/s |
    | 10:13 | base_pose | base pose [x, y, psi], world | m, rad |
    | 13:16 | base_vel | measured base velocity [vx, vy, wz], base frame | m/s, rad/s |
    | 16:19 | object_pos | object frame origin, world | m |
    | 19:23 | object_quat | object orientation, world (w, x, y, z) | - |
    | 23:26 | grasp_pos | object frame origin in this agent's tool frame | m |
    | 26:30 | grasp_quat | object orientation relative to the tool frame (w, x, y, z) | - |
    | 30:36 | xdot_ref | desired object twist [v, w], world, of the object origin | m/s, rad/s |
    | 36:39 | goal | object goal [x, y, yaw] (teleop: the object's start pose) | m, rad |
    | 39:55 | obstacles | 4 x (dx, dy, radius, valid), nearest first; unused rows 0 | m |

    ``obstacles``: per row the obstacle centre minus the base position (world axes), the
    radius and 1.0, sorted nearest surface first. K = 0 (no rows) is a valid environment for a
    learner of its own; the scripted controllers (``controllers.ScriptedPolicy``, the learning
    envs built on them) need K >= 1 and refuse 0 when they are built.

    ``grasp_pos``/``grasp_quat`` are the nominal grasp transform of the episode (the weld's
    definition), which the agent knows; the weld is stiff, so the measured one differs by < 1 mm.

    ``obs_dtype`` (``"float64"``, the default, or ``"float32"``) is the dtype of the observations
    and of the observation and action spaces. The default is float64 because the scripted
    controllers (``controllers.ScriptedPolicy``) read these observations and reproduce the
    paper's figures and the committed results bit for bit only from the unrounded values; a
    learner (TorchRL, RLlib, SuperSuit + SB3) takes ``obs_dtype="float32"``, so that no
    ``DoubleToFloat`` transform is needed. The physics, the infos and ``state()`` stay float64.

    **Infos** ``infos[agent]``, the same keys from ``reset`` to the last step, numbers and
    float arrays only, no array shared between agents:

    | key | meaning | unit |
    |---|---|---|
    | grasp_wrench | (6) this weld's force, torque (about the object origin), world | N, N m |
    | grasp_force | ``||f_i||``, the whole force of the grasp (``coop_env.metrics``) | N |
    | internal_force | ``||f_i - mean_j f_j||``: what squeezes or stretches the object | N |
    | clearance | base box to nearest obstacle surface, horizontal (< 0: inside; 100: none) | m |
    | collision | a robot geom of this agent touches an obstacle (Python bool; batched as 0/1) | - |
    | time | simulated time | s |
    | object_twist | (6) the object's twist, world frame | m/s, rad/s |
    | goal_error | (3) [dx, dy, dyaw] from the object to the goal | m, rad |
    | base_cmd_world | (3) the base servo set-points applied, world frame | m/s, rad/s |
    | reward_<term> | the team reward's terms (:data:`REWARD_TERMS`, below) | - |
    | end_reason | 0 while running, then why it ended: an index into :data:`END_REASONS` (int) | - |

    Every value is a Python float, bool or int, or a float64 numpy array of its own, so that
    clients that stack the infos of all agents into one tensor per key (TorchRL's
    ``PettingZooWrapper``, which stores each as float32, RLlib) can do so from the first reset.

    **Reward** (team, the same for every agent), per control cycle:
    ``tracking = -|| object_twist - xdot_ref ||``; ``internal_force = -0.1 sum_i
    ||f_i - mean_j f_j|| / F_max`` (the internal force of ``coop_env.metrics``: what squeezes or
    stretches the object); ``progress = 10 (d_prev - d)`` (object distance to the goal
    in the plane, obstacle scenario only); ``collision = -10`` when any robot touches an
    obstacle; ``overload = -10`` when a grasp is overloaded; ``goal = +10`` when the goal is
    reached.

    **Termination** (all agents together): goal reached (obstacle scenario: planar position
    error < ``goal_tolerance[0]`` m and yaw error < ``goal_tolerance[1]`` rad); any
    robot-obstacle collision; a grasp overloaded (``||f_i|| > wrench_limit[0]`` N or
    ``||tau_i|| > wrench_limit[1]`` N m, default 150 N / 30 N m, well beyond what the YouBot arm
    could hold: the real grasp would slip or the arm would be damaged). **Truncation** after
    ``max_cycles`` control cycles.

    ``state()`` (``state_space``): ``[qpos, qvel, xdot_ref, goal, obstacles (K x [x, y, r,
    valid], world)]``. ``env.unwrapped.model``/``.data`` are the ``MjModel``/``MjData``.
    Render modes: ``rgb_array`` (``height`` x ``width``, default 480 x 640, a camera that
    follows the object and keeps the robots in view), ``depth_array``, ``human`` (MuJoCo's
    viewer). Without a usable display, ``human`` raises :class:`coop_env.NoDisplayError` (a
    ``RuntimeError``) at the first render, i.e. at the first ``reset``, instead of letting GLFW end
    the process; construction still works (checkers build a ``human`` env only to read its
    ``metadata``) and the instance's ``metadata["render_modes"]`` then leaves ``human`` out.
    The instance's ``metadata["render_fps"]`` is ``control_hz`` (one frame per step), so that a
    video recorded from the frames (Gymnasium's ``RecordVideo``) plays in simulated time.

    **Copies**: ``pickle``, ``cloudpickle`` and ``copy.deepcopy`` give an environment that
    continues exactly as the original would (bitwise-equal seeded rollouts), fresh or mid-episode;
    the renderers and the viewer are not copied but recreated at the copy's first render.
    """

    metadata = {
        "name": "coop_transport_v0",
        "render_modes": ["human", "rgb_array", "depth_array"],
        "render_fps": 100,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str = "obstacle",
        *,
        n_agents: int = 2,
        max_cycles: int = 3000,
        control_hz: float = 100.0,
        physics_hz: float = 500.0,
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
        arm_kv: float = 20.0,
        base_time_constant: float = 0.05,
        base_noise: float = 0.0,
        randomize: bool = False,
        obstacles=None,
        goal=None,
        obstacle_near: str | None = None,
        max_obstacles: int = 4,
        profile=None,
        reference: str = "auto",
        wrench_limit: tuple[float, float] = (150.0, 30.0),
        goal_tolerance: tuple[float, float] = (0.05, 0.05),
        position_loop: dict | None = None,
        reference_accel: tuple[float, float] | None = DEFAULT_REFERENCE_ACCEL,
        obs_dtype: str = "float64",
        ft_sensor: bool | dict | None = None,
        arm_limits: str = "mechanical",
    ):
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; choose one of {SCENARIOS}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or "
                             f"None, got {render_mode!r}")
        substeps = scn.check_timing(max_cycles, control_hz, physics_hz, base_noise)
        scn.check_base_time_constant(base_time_constant, physics_hz)
        if reference not in ("auto", "profile", "position_loop", "keyboard"):
            raise ValueError(f"reference must be 'auto', 'profile', 'position_loop' or "
                             f"'keyboard', got {reference!r}")
        if reference == "keyboard" and render_mode != "human":
            raise ValueError("reference='keyboard' needs render_mode='human' (MuJoCo viewer)")
        self.obs_dtype = check_obs_dtype(obs_dtype)
        self.scenario = scenario
        self.render_mode = render_mode
        # what this instance can render here: checkers loop over these (class: all modes)
        self.metadata = {**type(self).metadata,
                         "render_modes": _display.render_modes_here(self.metadata["render_modes"]),
                         "render_fps": _display.render_fps(control_hz)}
        self.width, self.height = _display.frame_size(width, height)
        self.max_cycles = int(max_cycles)
        self.control_hz, self.physics_hz = float(control_hz), float(physics_hz)
        self.n_substeps = substeps
        self.base_noise = float(base_noise)
        if not isinstance(randomize, bool | np.bool_):  # bool("no") is True: a draw unasked
            raise ValueError(f"randomize must be a bool, got {randomize!r}")
        self.randomize = bool(randomize)
        self.wrench_limit = np.asarray(wrench_limit, dtype=np.float64)
        self.goal_tolerance = np.asarray(goal_tolerance, dtype=np.float64)
        if self.goal_tolerance.shape != (2,) or not np.all(np.isfinite(self.goal_tolerance)) \
                or np.any(self.goal_tolerance <= 0):
            raise ValueError(f"goal_tolerance must be (position_m, yaw_rad), both finite and > 0, "
                             f"got {goal_tolerance!r}")
        # finite: NaN never compares as an overload and made every reward NaN (its force term
        # divides by the limit); inf zeroed that term unsaid (pass a large limit instead)
        if self.wrench_limit.shape != (2,) or not np.all(np.isfinite(self.wrench_limit)) \
                or np.any(self.wrench_limit <= 0):
            raise ValueError(f"wrench_limit must be (force_N, torque_Nm), both finite and > 0, "
                             f"got {wrench_limit!r}")
        self._f_limit, self._t_limit = (float(v) for v in self.wrench_limit)

        self.params = rb.RobotParams(arm_kv=arm_kv, base_time_constant=base_time_constant)
        self.scene = scn.build_transport_scene(n_agents, max_obstacles=max_obstacles,
                                               params=self.params)
        self.model = self.scene.model
        self.model.opt.timestep = 1.0 / self.physics_hz
        _display.fit_offscreen(self.model, self.width, self.height)
        self.data = mujoco.MjData(self.model)
        self.possible_agents = list(self.scene.agents)
        self.agents = list(self.possible_agents)
        self.n = len(self.possible_agents)
        self._agent_index = {a: i for i, a in enumerate(self.possible_agents)}
        near = obstacle_near
        if near is None:  # the outermost robot on the right of the way to the goal
            ys = scn.default_layout(self.n)[0][:, 1]
            near = self.possible_agents[int(np.argmin(np.round(ys, 9)))]
        if near not in self._agent_index:
            raise ValueError(f"obstacle_near must be one of {self.possible_agents}, "
                             f"got {near!r}")
        self.obstacle_near = near
        self.K = self.scene.max_obstacles
        self._obstacles_arg = scn.check_obstacles(obstacles, self.K)
        if scenario == "obstacle" and obstacles is None and self.K == 0:
            # the default cylinder has no observation row: it was dropped from the scene too,
            # and the obstacle scenario ran without its obstacle
            raise ValueError("max_obstacles=0: the obstacle scenario's cylinder needs one "
                             "observation row; pass obstacles=[] for a scene without it")
        self._goal_arg = self._check_goal(goal)

        if reference == "auto":
            reference = "profile" if scenario == "teleop" else "position_loop"
        # options that this scene would not use: refused, not silently ignored
        if scenario == "teleop" and goal is not None:
            raise ValueError("goal: the teleop scenario has no goal (its observation's goal is "
                             "the object's start pose); goal= is for the obstacle scenario")
        if obstacle_near is not None and (scenario == "teleop" or obstacles is not None):
            raise ValueError("obstacle_near: " + (
                "the teleop scenario has no default cylinder to place (obstacle_near is for "
                "the obstacle scenario)" if scenario == "teleop" else
                "obstacles= replaces the default cylinder that obstacle_near places"))
        if profile is not None and reference != "profile":
            raise ValueError(f"profile: only the 'profile' reference plays it (the teleop "
                             f"default, or reference='profile'); this env's reference is "
                             f"{reference!r}")
        if position_loop is not None and reference != "position_loop":
            raise ValueError(f"position_loop: only the 'position_loop' reference uses it (the "
                             f"obstacle default, or reference='position_loop'); this env's "
                             f"reference is {reference!r}")
        self.reference_kind = reference
        if reference == "profile":
            self.reference = sc.TeleopProfile(profile if profile is not None
                                              else sc.DEFAULT_TELEOP_PROFILE)
        elif reference == "position_loop":
            self.reference = sc.GoalPositionLoop.from_dict(position_loop)
        else:
            self.reference = sc.KeyboardReference()
        if reference_accel is not None:
            try:
                a_lin, a_ang = reference_accel
            except (TypeError, ValueError) as exc:
                raise ValueError("reference_accel must be (a_lin [m/s^2], a_ang [rad/s^2]) or "
                                 "None") from exc
            self.reference = sc.AccelerationLimited(self.reference, float(a_lin), float(a_ang),
                                                    1.0 / control_hz)

        self.ft_sensor = _check_ft_sensor(ft_sensor)
        self._arm_lo, self._arm_hi = rb.arm_stops(arm_limits)
        self.arm_limits = arm_limits
        self._dt = 1.0 / float(control_hz)  # one control cycle, for the driver's stops
        self.obs_layout = transport_layout(self.K, wrist_wrench=self.ft_sensor is not None)
        self.obs_index = dict(self.obs_layout.slices)
        self.obs_dim = self.obs_layout.size
        self._obs_offsets = self.obs_layout.offsets(kn.OBS_FIELDS)
        obs_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.obs_dim,), self.obs_dtype)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {
            a: gymnasium.spaces.Box(rb.ACTION_LOW.astype(self.obs_dtype),
                                    rb.ACTION_HIGH.astype(self.obs_dtype), (8,), self.obs_dtype)
            for a in self.possible_agents
        }
        self.state_dim = self.model.nq + self.model.nv + 6 + 3 + 4 * self.K
        self.state_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.state_dim,), np.float64)

        # step-path buffers and index arrays
        h = self.scene
        self._act = np.zeros((self.n, 8))
        self._act_check = np.zeros(8)  # check_action's scratch row (step's buffer untouched)
        self._ctrl_arm_idx = h.act_arm.ravel()
        self._ctrl_base_idx = h.act_base.ravel()
        self._qpos_arm = h.qpos_arm.ravel()
        self._dof_arm = h.dof_arm.ravel()
        self._qpos_base = h.qpos_base.ravel()
        self._dof_base = h.dof_base.ravel()
        self._weld_rows = 6 * self.n
        self._obs = np.zeros((self.n, self.obs_dim))
        self._xdot_ref = np.zeros(6)
        self._goal = np.zeros(3)
        self._obst = np.zeros((0, 3))
        self._grasp_pos = np.zeros((self.n, 3))
        self._grasp_quat = np.zeros((self.n, 4))
        self._grasp = np.zeros((self.n, 7))  # [grasp_pos | grasp_quat] for kn.after_step
        self._index = np.ascontiguousarray(np.concatenate(  # packed for kn.after_step
            [h.qpos_arm, h.dof_arm, h.qpos_base, h.dof_base], axis=1), dtype=np.int64)
        self._wrench = np.zeros((self.n, 6))
        self._ft_bias = np.zeros((self.n, 6))
        self._forces = np.zeros((2, self.n))  # grasp force, internal force (coop_env.metrics)
        self._base_cmd = np.zeros((self.n, 3))
        self._twist = np.zeros(6)
        self._clear = np.full(self.n, 100.0)
        self._zero_noise = np.zeros((self.n, 3))
        self._qpos_yaw = np.ascontiguousarray(h.qpos_base[:, 2])
        self._no_hit = np.zeros(self.n, dtype=bool)
        self._no_hit.flags.writeable = False
        self._bind_data()
        self._nv = self.model.nv
        self._is_obstacle = self.scenario == "obstacle"
        # numpy scalars, not floats: the comparisons must keep giving np.bool_ as before
        self._goal_tol_xy, self._goal_tol_yaw = self.goal_tolerance[0], self.goal_tolerance[1]
        self._last_frame = 0.0
        self._renderer = None
        self._depth_renderer = None
        self._viewer = None
        self._camera = None
        self.np_random, self._seed = seeding.np_random(None)
        self._cycle = 0
        self._prev_dist = 0.0
        self._ever_reset = False

    # -----------------------------------------------------------------------------------------
    # copies (pickle, cloudpickle, deepcopy)
    # -----------------------------------------------------------------------------------------
    _DATA_VIEWS = ("_qpos", "_qvel", "_ctrl", "_xpos", "_xquat", "_xmat", "_obj_pos", "_obj_mat")
    _NOT_COPIED = ("_renderer", "_depth_renderer", "_viewer", "_camera")

    def _bind_data(self) -> None:
        """Cache views into ``self.data`` for the step path (MjData's fixed-size arrays keep
        their buffers for its lifetime). A copy of a view is a detached array, so copies drop
        them (``__getstate__``) and bind them again to their own ``MjData``."""
        d, obj = self.data, self.scene.object_body
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        self._xpos, self._xquat, self._xmat = d.xpos, d.xquat, d.xmat
        self._obj_pos = d.xpos[obj]
        self._obj_mat = d.xmat[obj].reshape(3, 3)

    def __getstate__(self) -> dict:
        # renderers hold GL contexts and ctypes pointers, the viewer a window: not copyable
        skip = self._DATA_VIEWS + self._NOT_COPIED
        return {k: v for k, v in self.__dict__.items() if k not in skip}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        for k in self._NOT_COPIED:
            setattr(self, k, None)  # recreated at the first render
        # numpy unpickles a dtype as a new object; the observations get numpy's own, which the
        # controllers' fast paths test by identity
        self.obs_dtype = check_obs_dtype(self.obs_dtype.name)
        self._bind_data()

    # -----------------------------------------------------------------------------------------
    # spaces
    # -----------------------------------------------------------------------------------------
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.action_spaces[agent]

    @property
    def unwrapped(self):
        return self

    # -----------------------------------------------------------------------------------------
    # argument checks
    # -----------------------------------------------------------------------------------------
    @staticmethod
    def _check_goal(goal) -> np.ndarray | None:
        if goal is None:
            return None
        arr = np.asarray(goal, dtype=np.float64)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"goal must be 3 finite numbers (x, y, yaw), got {goal!r}")
        return arr

    # -----------------------------------------------------------------------------------------
    # reset
    # -----------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None or not self._ever_reset:
            self.np_random, self._seed = seeding.np_random(seed)
        self._ever_reset = True
        rng = self.np_random
        bases, arms = scn.default_layout(self.n)
        if self.randomize:
            arms = arms + rng.uniform(-1, 1, arms.shape) * np.array([0.05, 0.08, 0.08, 0.08, 0])
        near_xy = bases[self._agent_index[self.obstacle_near], :2]
        if self.scenario == "obstacle":
            if self._goal_arg is not None:
                goal = self._goal_arg.copy()
            elif self.randomize:
                goal = np.array([rng.uniform(3.5, 4.5), rng.uniform(-0.5, 0.5),
                                 rng.uniform(-0.3, 0.3)])
            else:
                goal = np.array(sc.DEFAULT_GOAL)
            if self._obstacles_arg is not None:
                obst = self._obstacles_arg.copy()
            elif self.randomize:
                obst = sc.default_obstacles(near_xy, goal, radius=rng.uniform(0.10, 0.20),
                                            fraction=rng.uniform(0.35, 0.65),
                                            lateral=rng.uniform(-0.15, 0.15),
                                            bases_xy=bases[:, :2])
            else:
                obst = sc.default_obstacles(near_xy, goal, bases_xy=bases[:, :2])
            obst = obst[: self.K]
        else:
            goal = None
            obst = self._obstacles_arg.copy() if self._obstacles_arg is not None else \
                np.zeros((0, 3))
        placed_goal = goal if goal is not None else np.zeros(3)
        self._grasp_pos, self._grasp_quat = scn.place_scene(
            self.scene, self.data, bases, arms, obst, placed_goal)
        self._grasp = np.ascontiguousarray(np.hstack([self._grasp_pos, self._grasp_quat]),
                                           dtype=np.float64)
        d = self.data
        obj = self.scene.object_body
        if goal is None:  # teleop: the goal is the object's start pose
            mat = d.xmat[obj].reshape(3, 3)
            goal = np.array([d.xpos[obj, 0], d.xpos[obj, 1], sc.object_yaw(mat)])
            self.model.site_pos[self.scene.goal_site, :2] = goal[:2]
        self._goal = np.ascontiguousarray(goal, dtype=np.float64)
        self._obst = np.ascontiguousarray(np.reshape(obst, (-1, 3)), dtype=np.float64)
        if not np.all(d.efc_type[: self._weld_rows] == mujoco.mjtConstraint.mjCNSTR_EQUALITY):
            raise RuntimeError("weld constraint rows are not first in efc arrays")
        self.reference.reset((d.xpos[obj].copy(), d.xmat[obj].reshape(3, 3).copy()),
                             self._goal)
        self._cycle = 0
        self._prev_dist = float(np.hypot(*(goal[:2] - d.xpos[obj, :2])))
        self._xdot_ref = self._reference_now()
        self._measure()
        self._base_cmd[:] = 0.0
        self._obs[:] = 0.0
        self.agents = list(self.possible_agents)
        if self.ft_sensor is not None:  # the sensors' offsets of this episode
            bf, bt = self.ft_sensor["bias"]
            self._ft_bias = self.np_random.normal(0.0, 1.0, (self.n, 6)) * np.repeat([bf, bt], 3)
        obs = self._observe()
        e = goal[:2] - d.xpos[obj, :2]
        yaw_err = (goal[2] - sc.object_yaw(d.xmat[obj].reshape(3, 3)) + np.pi) % (2 * np.pi) \
            - np.pi
        infos = self._infos(np.zeros(self.n, bool), (0.0,) * len(REWARD_TERMS),
                            (e[0], e[1], yaw_err), _RUNNING)
        if self.render_mode == "human":
            self.render()
        return obs, infos

    # -----------------------------------------------------------------------------------------
    # step
    # -----------------------------------------------------------------------------------------
    @staticmethod
    def _read_action(agent: str, a, out: np.ndarray) -> None:
        """Write one agent's action into ``out`` (8,), raising ValueError naming the agent."""
        shape = getattr(a, "shape", None)
        if shape != (8,):
            try:
                shape = np.shape(a)
            except (TypeError, ValueError):
                shape = None
            if shape != (8,):
                # None, a string, a number: say what it is; a sequence: its shape
                got = f"shape {shape}" if shape not in (None, ()) else type(a).__name__
                raise ValueError(f"action of agent {agent!r} must be a numeric array of "
                                 f"shape (8,), got {got}")
        why = _unreal_kind(a)  # the shape is (8,): not ragged
        if why == "complex values":
            raise ValueError(f"action of agent {agent!r} must be real, got complex values")
        if why is not None:
            raise ValueError(f"action of agent {agent!r} is not numeric, got strings")
        try:
            out[:] = a
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action of agent {agent!r} is not numeric") from exc

    def check_action(self, agent: str, action) -> None:
        """Raise the ValueError that :meth:`step` would raise for ``agent``'s ``action``
        (unknown agent, shape, type, NaN or inf); change nothing. The AEC form
        (:mod:`coop_env.aec`) calls it at each agent's own step."""
        i = self._agent_index.get(agent)
        if i is None:
            raise ValueError(f"actions for unknown agents {[agent]}")
        row = self._act_check
        self._read_action(agent, action, row)
        if not np.isfinite(row).all():
            self._raise_nonfinite(i)

    def _read_actions(self, actions) -> np.ndarray:
        """Stack the actions into the (N, 8) buffer, raising ValueError naming the agent."""
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict agent -> array(8), got {type(actions)}")
        act = self._act
        for i, agent in enumerate(self.possible_agents):
            try:
                a = actions[agent]
            except KeyError:
                raise ValueError(f"missing action for agent {agent!r}") from None
            self._read_action(agent, a, act[i])
        if len(actions) != self.n:
            extra = sorted(set(actions) - set(self.possible_agents), key=str)
            raise ValueError(f"actions for unknown agents {extra}")
        return act

    def _raise_nonfinite(self, i: int):
        raise ValueError(f"action of agent {self.possible_agents[i]!r} contains NaN or inf")

    def step(self, actions):
        if not self._ever_reset:  # the state is the model's, not an episode's start
            raise ValueError("step() called before reset(): call reset() first")
        if not self.agents:
            raise ValueError("step() called after the episode ended: call reset()")
        act = self._read_actions(actions)
        if self.base_noise > 0:
            # refuse a non-finite action before the draw: it leaves the generator as it was
            finite = np.isfinite(act).all(axis=1)
            if not finite.all():
                self._raise_nonfinite(int(np.argmin(finite)))
            noise = self.np_random.normal(0.0, self.base_noise, (self.n, 3))
        else:
            noise = self._zero_noise
        h = self.scene
        bad = kn.apply_actions(act, rb.ACTION_LOW, rb.ACTION_HIGH, noise, self._qpos,
                               self._qpos_yaw, self._ctrl, h.act_base, h.act_arm,
                               self._base_cmd, h.qpos_arm, self._arm_lo, self._arm_hi,
                               self._dt)
        if bad >= 0:
            self._raise_nonfinite(bad)
        d = self.data
        mujoco.mj_step(self.model, d, self.n_substeps)  # positional: pybind11 kwargs cost
        self._cycle += 1
        # the next cycle's reference first (it needs only the new pose), then one compiled
        # call for wrenches, twist, load summary (against the reference of this cycle), goal
        # error and observations: each extra numba dispatch costs ~0.5-1 us
        ref_old = self._xdot_ref
        self._xdot_ref = self._reference_now()
        f_max, t_max, f_int, track, ex, ey, yaw_err = kn.after_step(
            self._qpos, self._qvel, self._xpos, self._xquat, self._xmat, d.efc_J, d.efc_force,
            self._nv, h.object_body, h.object_dof, self._index, self._obst, self._grasp,
            self._goal, rb.BASE_BOX_HALF, self._obs_offsets, ref_old, self._xdot_ref,
            self._wrench, self._twist, self._forces, self._obs, self._clear)
        dist = math.hypot(ex, ey)  # Python's, as before (see kn.after_step)
        collision = self._collisions()
        overload = f_max > self._f_limit or t_max > self._t_limit
        any_collision = collision is not self._no_hit and bool(collision.any())
        reached = (self._is_obstacle and dist < self._goal_tol_xy
                   and abs(yaw_err) < self._goal_tol_yaw)
        terms = (-track, -0.1 * f_int / self._f_limit,  # REWARD_TERMS order
                 10.0 * (self._prev_dist - dist) if self._is_obstacle else 0.0,
                 -10.0 if any_collision else 0.0, -10.0 if overload else 0.0,
                 10.0 if reached else 0.0)
        self._prev_dist = dist
        reward = sum(terms)
        terminated = reached or any_collision or overload
        truncated = (not terminated) and self._cycle >= self.max_cycles
        reason = _RUNNING
        if terminated or truncated:
            reason = END_REASONS.index("goal" if reached else "collision" if any_collision else
                                       "overload" if overload else "max_cycles")
        obs = self._copy_obs()
        infos = self._infos(collision, terms, (ex, ey, yaw_err), reason)
        agents = self.agents
        rewards = dict.fromkeys(agents, reward)
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    # -----------------------------------------------------------------------------------------
    # measurements
    # -----------------------------------------------------------------------------------------
    def _reference_now(self) -> np.ndarray:
        return np.asarray(self.reference(self._cycle / self.control_hz, self._obj_pos,
                                         self._obj_mat), dtype=np.float64)

    def _measure(self) -> None:
        d, h = self.data, self.scene
        kn.measure(self._qvel, self._xmat, d.efc_J, d.efc_force, self.model.nv,
                   h.object_body, h.object_dof, self._wrench, self._twist)
        kn.grasp_forces(self._wrench, self._forces)

    def _collisions(self) -> np.ndarray:
        """Per agent: does any of its geoms touch an obstacle (only such pairs can collide)."""
        d = self.data
        if not d.ncon:
            return self._no_hit
        hit = np.zeros(self.n, dtype=bool)
        if d.ncon:
            geoms = d.contact.geom[: d.ncon].ravel()
            owners = self.scene.geom_agent[geoms]
            hit[owners[owners >= 0]] = True
        return hit

    def _observe(self) -> dict[str, np.ndarray]:
        h = self.scene
        kn.observe(self._qpos, self._qvel, self._xpos, self._xquat, h.qpos_arm, h.dof_arm,
                   h.qpos_base, h.dof_base, h.object_body, self._obst, self._grasp_pos,
                   self._grasp_quat, self._xdot_ref, self._goal, rb.BASE_BOX_HALF,
                   self._obs_offsets, self._obs, self._clear)
        return self._copy_obs()

    def _wrist_readings(self) -> None:
        """The wrist sensors' readings into the observation (``ft_sensor``): each weld's
        force on the object and its torque about the tool point, in the tool frame, plus the
        episode's bias and this cycle's noise."""
        d, h = self.data, self.scene
        R_obj = self._xmat[h.object_body].reshape(3, 3)
        p_obj = self._xpos[h.object_body]
        sl = self.obs_index["wrist_wrench"]
        noise_f, noise_t = self.ft_sensor["noise"]
        for i in range(self.n):
            f = self._wrench[i, :3]
            p_tool = d.site_xpos[h.tool_site[i]]
            tau = R_obj @ self._wrench[i, 3:] - np.cross(p_tool - p_obj, f)
            R_tool = d.site_xmat[h.tool_site[i]].reshape(3, 3)
            r = np.concatenate([R_tool.T @ f, R_tool.T @ tau]) + self._ft_bias[i]
            if noise_f or noise_t:
                r += self.np_random.normal(0.0, 1.0, 6) * np.repeat([noise_f, noise_t], 3)
            self._obs[i, sl] = r

    def _copy_obs(self) -> dict[str, np.ndarray]:
        # one copy per cycle: callers may keep the returned arrays across steps
        if self.ft_sensor is not None:
            self._wrist_readings()
        out = self._obs.astype(self.obs_dtype)  # a copy, also for float64
        return {a: out[i] for i, a in enumerate(self.agents)}

    def _infos(self, collision, terms: tuple, goal_error: tuple, end_reason: int) -> dict:
        """Per agent: the same keys from reset to the last step, numbers and float arrays only,
        no array shared between agents (clients batch them: TorchRL, RLlib)."""
        n = self.n
        t = self._cycle / self.control_hz
        wrench = self._wrench.copy()
        cmd = self._base_cmd.copy()
        twist = np.repeat(self._twist[None], n, axis=0)  # one row per agent
        gerr = np.repeat(np.array(goal_error, dtype=np.float64)[None], n, axis=0)
        clear = self._clear.tolist()
        hit = collision.tolist()  # Python bools
        grasp_force, internal_force = self._forces.tolist()
        shared = {f"reward_{k}": float(v) for k, v in zip(REWARD_TERMS, terms, strict=True)}
        shared["time"] = t
        shared["end_reason"] = end_reason
        return {
            a: {"grasp_wrench": wrench[i], "grasp_force": grasp_force[i],
                "internal_force": internal_force[i], "clearance": clear[i],
                "collision": hit[i], "object_twist": twist[i], "goal_error": gerr[i],
                "base_cmd_world": cmd[i], **shared}
            for i, a in enumerate(self.agents)
        }

    @property
    def obstacles(self) -> np.ndarray:
        """World obstacle rows ``[x, y, radius]`` (k, 3) of the episode."""
        return self._obst.copy()

    @property
    def goal(self) -> np.ndarray:
        """The object's goal ``[x, y, yaw]`` of the episode (teleop: its start pose)."""
        return self._goal.copy()

    def state(self) -> np.ndarray:
        d = self.data
        obst = np.zeros((self.K, 4))
        m = len(self._obst)
        obst[:m, :3] = self._obst
        obst[:m, 3] = 1.0
        return np.concatenate([d.qpos, d.qvel, self._xdot_ref, self._goal, obst.ravel()])

    # -----------------------------------------------------------------------------------------
    # rendering
    # -----------------------------------------------------------------------------------------
    def _update_camera(self) -> mujoco.MjvCamera:
        if self._camera is None:
            self._camera = mujoco.MjvCamera()
            self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
            self._camera.azimuth = 225.0
            self._camera.elevation = -35.0
        h, d = self.scene, self.data
        pts = np.vstack([d.qpos[h.qpos_base][:, :2], d.xpos[h.object_body][None, :2]])
        centre = pts.mean(axis=0)
        spread = float(np.max(np.linalg.norm(pts - centre, axis=1)))
        self._camera.lookat[:] = [centre[0], centre[1], 0.25]
        self._camera.distance = 3.0 + 1.6 * spread
        return self._camera

    def render(self, *args: Any, **kwargs: Any):
        """Render per ``render_mode``; extra arguments (RLlib passes some) are ignored."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without render_mode; pass render_mode=...")
            return None
        if self.render_mode == "human":
            if self._viewer is None:
                _display.require_human_render()  # before GLFW, which would end the process
                from mujoco import viewer as mj_viewer

                cb = getattr(self.reference, "key_callback", None)
                self._viewer = mj_viewer.launch_passive(self.model, self.data,
                                                            key_callback=cb)
            if self._viewer.is_running():
                self._viewer.sync()
            # pace the loop to real time so a person can drive (keyboard reference)
            wait = 1.0 / self.control_hz - (time.perf_counter() - self._last_frame)
            if wait > 0:
                time.sleep(wait)
            self._last_frame = time.perf_counter()
            return None
        cam = self._update_camera()
        if self.render_mode == "rgb_array":
            if self._renderer is None:
                self._renderer = _display.offscreen_renderer(self.model, self.height, self.width)
            self._renderer.update_scene(self.data, camera=cam)
            return self._renderer.render()
        if self._depth_renderer is None:
            self._depth_renderer = _display.offscreen_renderer(self.model, self.height, self.width)
            self._depth_renderer.enable_depth_rendering()
        self._depth_renderer.update_scene(self.data, camera=cam)
        return self._depth_renderer.render()

    def close(self) -> None:
        for r in (self._renderer, self._depth_renderer):
            if r is not None:
                r.close()
        self._renderer = self._depth_renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
