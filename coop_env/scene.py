"""Scene assembly from parts: floor, N YouBots, the carried object, obstacles, goal marker.

The scene is built once per environment with ``mujoco.MjSpec``: the robot of
:mod:`coop_env.robot` is attached N times with prefixes ``youbot_a/``, ``youbot_b/``, ... (all
attach frames at the world origin, so each robot's base joints are its world pose), the object
is a free body, obstacles are ``max_obstacles`` static cylinders and the goal is a visual site.
Per-episode layout (base poses, arm poses, obstacle positions and radii, goal, grasp offsets) is
written into the compiled model and data at reset (``mocap_pos``, ``geom_size``, ``site_pos``,
``site_quat``, ``qpos``), so no scenario needs a model of its own and resets never recompile.

Parts (``add_robots``, ``add_obstacle_slots``, ``add_goal_marker``, ``robot.make_floor_spec``)
are separate functions, so another scene, e.g. a single-robot "reach" scene (one YouBot, no
object, a target marker, an obstacle), is ``make_floor_spec`` + ``add_robots(spec,
["youbot"], ...)`` + ``add_obstacle_slots`` + ``add_goal_marker`` without the object and welds.

Default layout (``default_layout``): the agents stand radially around the object centre, facing
it. Agent k sits at angle ``phi_k = pi/2 + 2 pi k / N`` around the centre at radius
``GRASP_RADIUS + TOOL_REACH`` with yaw ``phi_k + pi``. N = 2: a bar along world y between the two
grippers (``youbot_a`` at +y, ``youbot_b`` at -y), so driving the object toward +x moves each
base sideways; N >= 3: a round tray with the grasp points spread around its rim.

Firm grasp: one weld equality per agent between its ``tool`` site and a ``grasp_<agent>`` site on
the object. Site welds make the two site frames coincide, so moving the object's grasp sites at
reset re-defines the grasp without recompiling.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from coop_env import robot as rb
from coop_env._checks import is_finite_number, is_int

AGENT_LETTERS = "abcdefgh"
INITIAL_ARM_POSE = np.array([0.0, 0.2, 0.9, 0.8, 0.0])
"""Default arm configuration [rad]: bent, gripper pointing forward and 19 deg down; puts the tool
point 0.557 m ahead of the base centre, 0.388 m above the floor."""
GRASP_RADIUS = 0.25
"""Distance from the object centre to each grasp point (tool site) [m]."""
OBJECT_MASS_PER_AGENT = 0.3
"""Object mass per carrying arm [kg] (YouBot payload: 0.5 kg per arm)."""
OBSTACLE_HEIGHT = 0.6
FAR_AWAY = 50.0
"""Where unused obstacle geoms are parked (x = y = FAR_AWAY, out of reach of any contact)."""


def agent_names(n_agents: int) -> list[str]:
    if not is_int(n_agents) or not 1 <= n_agents <= len(AGENT_LETTERS):
        raise ValueError(f"n_agents must be an int in 1..{len(AGENT_LETTERS)}, got {n_agents!r}")
    return [f"youbot_{AGENT_LETTERS[k]}" for k in range(n_agents)]


@dataclass
class SceneHandles:
    """Compiled scene plus precomputed index arrays used on the step path."""

    model: mujoco.MjModel
    agents: list[str]
    max_obstacles: int
    qpos_base: np.ndarray  # (N, 3) qpos addresses of base_x, base_y, base_yaw
    dof_base: np.ndarray  # (N, 3) dof addresses
    qpos_arm: np.ndarray  # (N, 5)
    dof_arm: np.ndarray  # (N, 5)
    qpos_finger: np.ndarray  # (N, 2)
    act_base: np.ndarray  # (N, 3) actuator ids
    act_arm: np.ndarray  # (N, 5)
    act_finger: np.ndarray  # (N, 2)
    tool_site: np.ndarray  # (N,) site ids
    grasp_site: np.ndarray  # (N,) site ids on the object
    object_body: int
    object_qpos: int  # address of the object's free joint (7 qpos)
    object_dof: np.ndarray  # (6,) its dofs
    obstacle_geom: np.ndarray  # (K,) geom ids
    goal_site: int
    geom_agent: np.ndarray  # (ngeom,) agent index of each geom, -1 when not a robot geom
    extra: dict = field(default_factory=dict)


def default_layout(n_agents: int, centre_xy=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Base poses (N, 3) [x, y, yaw] and arm poses (N, 5) of the default layout."""
    reach = tool_reach(INITIAL_ARM_POSE)
    radius = GRASP_RADIUS + reach
    k = np.arange(n_agents)
    phi = np.pi / 2 + 2 * np.pi * k / n_agents
    bases = np.stack([centre_xy[0] + radius * np.cos(phi), centre_xy[1] + radius * np.sin(phi),
                      wrap_angle(phi + np.pi)], axis=1)
    return bases, np.tile(INITIAL_ARM_POSE, (n_agents, 1))


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def tool_reach(q: np.ndarray) -> float:
    """Horizontal distance from the base centre to the tool point for a planar arm pose
    (q1 = 0), from the link geometry of youbot_description."""
    links = rb.ARM_LINKS
    x = rb.ARM_BASE_POS[0] + links[0][1][0] + links[1][1][0]
    theta = np.cumsum(q[1:4])
    x += links[2][1][2] * np.sin(theta[0]) + links[3][1][2] * np.sin(theta[1]) \
        + (links[4][1][2] + rb.TOOL_POS[2]) * np.sin(theta[2])
    x += links[4][1][0] * np.cos(theta[2])
    return float(x)


def add_robots(spec: mujoco.MjSpec, agents: list[str], params: rb.RobotParams) -> None:
    """Attach one YouBot per agent name, prefixed ``<agent>/``, attach frames at the origin
    (so each robot's base joints are its world pose)."""
    for name in agents:
        frame = spec.worldbody.add_frame()
        spec.attach(rb.build_youbot_spec(params), prefix=name + "/", frame=frame)


def check_timing(max_cycles, control_hz: float, physics_hz: float, base_noise: float) -> int:
    """Validate the arguments every env shares; returns the physics substeps per control cycle.

    ``physics_hz`` must be an integer multiple of ``control_hz`` so that one ``step`` holds the
    commands for a whole number of physics steps."""
    if not is_int(max_cycles) or max_cycles < 1:
        raise ValueError(f"max_cycles must be a positive int, got {max_cycles!r}")
    for name, value in (("control_hz", control_hz), ("physics_hz", physics_hz)):
        if not is_finite_number(value) or value <= 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")
    substeps = physics_hz / control_hz
    if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
        raise ValueError(f"physics_hz ({physics_hz}) must be an integer multiple of "
                         f"control_hz ({control_hz})")
    if not is_finite_number(base_noise) or base_noise < 0:
        raise ValueError(f"base_noise must be >= 0, got {base_noise!r}")
    return int(round(substeps))


def check_base_time_constant(base_time_constant, physics_hz: float) -> float:
    """``base_time_constant`` [s] as a float; ValueError unless it is finite and longer than one
    physics step. The base servo's gain is ``kv = M / tau`` and the physics integrates it one
    step at a time: at or below a step the base answers a command within one step whatever tau
    says (a velocity source, not the first-order lag asked for), and the grasped team, stiff
    at its bases, loads the arms until their joints stall."""
    step = 1.0 / float(physics_hz)
    try:
        tau = float(base_time_constant)
    except (TypeError, ValueError):
        raise ValueError(f"base_time_constant must be a number [s], got "
                         f"{base_time_constant!r}") from None
    if not (np.isfinite(tau) and tau > step):
        raise ValueError(f"base_time_constant must be finite and longer than the physics step "
                         f"1/physics_hz = {step:g} s, got {base_time_constant!r}")
    return tau


def check_obstacles(obstacles, max_obstacles: int) -> np.ndarray | None:
    """Validate user obstacles ``[(x, y, radius), ...]`` -> (k, 3) array (None passes through)."""
    if obstacles is None:
        return None
    try:
        arr = np.asarray(obstacles, dtype=np.float64)
    except (TypeError, ValueError):  # ragged rows, strings
        raise ValueError(f"obstacles must be rows (x, y, radius), shape (k, 3), got "
                         f"{obstacles!r}") from None
    if arr.size == 0:
        arr = np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"obstacles must be rows (x, y, radius), shape (k, 3), got shape "
                         f"{arr.shape}")
    if arr.shape[0] > max_obstacles:
        raise ValueError(f"{arr.shape[0]} obstacles given but max_obstacles={max_obstacles}")
    if not np.all(np.isfinite(arr)) or np.any(arr[:, 2] <= 0):
        raise ValueError("obstacles must be finite (x, y, radius) rows with radius > 0")
    return arr


def add_obstacle_slots(spec: mujoco.MjSpec, max_obstacles: int) -> None:
    """``max_obstacles`` cylinder slots ``obstacle_<k>``, parked far away until placed.

    They are mocap bodies (one cylinder each), moved at reset through ``mocap_pos``: geoms of
    the world body cannot be moved after compilation (its collision BVH is precomputed).
    """
    for k in range(max_obstacles):
        ob = spec.worldbody.add_body(name=f"obstacle_{k}", mocap=True,
                                     pos=[FAR_AWAY + 3 * k, FAR_AWAY, 0])
        ob.add_geom(name=f"obstacle_{k}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                    size=[0.1, OBSTACLE_HEIGHT / 2, 0], pos=[0, 0, OBSTACLE_HEIGHT / 2],
                    rgba=[0.75, 0.2, 0.2, 1.0], contype=0, conaffinity=rb.ROBOT_CONTYPE)


def add_goal_marker(spec: mujoco.MjSpec) -> None:
    """A visual goal disc ``goal`` with a heading tab ``goal_heading`` (sites, no physics)."""
    spec.worldbody.add_site(name="goal", pos=[0, 0, 0.005], size=[0.08, 0.004, 0],
                            type=mujoco.mjtGeom.mjGEOM_CYLINDER, rgba=[0.1, 0.8, 0.2, 0.5])
    spec.worldbody.add_site(name="goal_heading", pos=[0.12, 0, 0.006],
                            size=[0.06, 0.01, 0.003], type=mujoco.mjtGeom.mjGEOM_BOX,
                            rgba=[0.1, 0.6, 0.2, 0.7])


def build_transport_scene(n_agents: int = 2, *, max_obstacles: int = 4,
                          params: rb.RobotParams | None = None) -> SceneHandles:
    """Compile the cooperative transport scene: N robots, one object, K obstacle slots, goal."""
    params = params or rb.RobotParams()
    agents = agent_names(n_agents)
    if not is_int(max_obstacles) or max_obstacles < 0:
        raise ValueError(f"max_obstacles must be a non-negative int, got {max_obstacles!r}")
    spec = mujoco.MjSpec()
    spec.modelname = f"coop_transport_{n_agents}"
    rb.make_floor_spec(spec)
    # dense constraint Jacobian: the grasp wrench reads efc_J rows of the welds
    spec.option.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
    add_robots(spec, agents, params)

    obj = spec.worldbody.add_body(name="object", pos=[0, 0, 0.4])
    obj.add_freejoint(name="object")
    obj.explicitinertial = True
    mass = OBJECT_MASS_PER_AGENT * n_agents
    obj.mass = mass
    color = [0.2, 0.45, 0.85, 1.0]
    if n_agents == 2:
        half = np.array([0.02, GRASP_RADIUS + 0.05, 0.02])
        obj.inertia = rb.box_inertia(mass, half)
        obj.add_geom(name="object_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=half.tolist(),
                     rgba=color, contype=0, conaffinity=0)
    else:
        radius, half_h = GRASP_RADIUS + 0.04, 0.01
        obj.inertia = [mass * (3 * radius**2 + 4 * half_h**2) / 12] * 2 + [mass * radius**2 / 2]
        obj.add_geom(name="object_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                     size=[radius, half_h, 0], rgba=color, contype=0, conaffinity=0)
    obj.add_site(name="object_frame", size=[0.015, 0, 0], rgba=[0, 0, 0, 1], group=2)
    for name in agents:
        obj.add_site(name=f"grasp_{name}", size=[0.012, 0, 0], rgba=[0, 1, 0, 1], group=2)
        eq = spec.add_equality(name=f"grasp_{name}", type=mujoco.mjtEq.mjEQ_WELD,
                               objtype=mujoco.mjtObj.mjOBJ_SITE, name1=f"{name}/tool",
                               name2=f"grasp_{name}")
        # stiff weld (the "firm grasp"): time constant 10 ms at 2 ms physics steps
        eq.solref = [0.01, 1.0]

    add_obstacle_slots(spec, max_obstacles)
    add_goal_marker(spec)

    model = spec.compile()
    # grasp sites are moved at reset: MuJoCo must not treat them as coinciding with the body
    for name in agents:
        model.site_sameframe[model.site(f"grasp_{name}").id] = 0
    prefixes = [a + "/" for a in agents]
    rb.set_base_gains(model, prefixes, params.base_time_constant)

    def jq(name):
        return model.jnt_qposadr[model.joint(name).id]

    def jd(name):
        return model.jnt_dofadr[model.joint(name).id]

    def ids(fn, names):
        return np.array([[fn(p + n) for n in names] for p in prefixes], dtype=np.intp)

    geom_agent = np.full(model.ngeom, -1, dtype=np.intp)
    for i, p in enumerate(prefixes):
        root = model.body(p + "base").id
        for g in range(model.ngeom):
            b = model.geom_bodyid[g]
            while b != 0 and b != root:
                b = model.body_parentid[b]
            if b == root:
                geom_agent[g] = i
    obj_joint = model.joint("object").id
    return SceneHandles(
        model=model, agents=agents, max_obstacles=int(max_obstacles),
        qpos_base=ids(jq, rb.BASE_JOINTS), dof_base=ids(jd, rb.BASE_JOINTS),
        qpos_arm=ids(jq, rb.ARM_JOINTS), dof_arm=ids(jd, rb.ARM_JOINTS),
        qpos_finger=ids(jq, ("finger_l", "finger_r")),
        act_base=ids(lambda n: model.actuator(n).id, rb.BASE_JOINTS),
        act_arm=ids(lambda n: model.actuator(n).id, rb.ARM_JOINTS),
        act_finger=ids(lambda n: model.actuator(n).id, ("finger_l", "finger_r")),
        tool_site=np.array([model.site(p + "tool").id for p in prefixes], dtype=np.intp),
        grasp_site=np.array([model.site(f"grasp_{a}").id for a in agents], dtype=np.intp),
        object_body=model.body("object").id,
        object_qpos=int(model.jnt_qposadr[obj_joint]),
        object_dof=np.arange(model.jnt_dofadr[obj_joint], model.jnt_dofadr[obj_joint] + 6),
        obstacle_geom=np.array([model.geom(f"obstacle_{k}").id for k in range(max_obstacles)],
                               dtype=np.intp),
        goal_site=model.site("goal").id, geom_agent=geom_agent,
        extra={"goal_heading_site": model.site("goal_heading").id},
    )


def place_scene(h: SceneHandles, data: mujoco.MjData, bases: np.ndarray, arms: np.ndarray,
                obstacles: np.ndarray, goal: np.ndarray, object_yaw: float = 0.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Write one episode's layout into ``h.model`` / ``data`` and return the grasp offsets.

    The object frame origin is put at the mean of the tool points, with yaw ``object_yaw`` and
    no tilt; each agent's grasp site is placed at its tool frame, so the welds start satisfied.

    Returns:
        grasp_pos (N, 3) and grasp_quat (N, 4): the object frame in each agent's tool frame,
        the fixed transform each agent knows (``docs/architecture.md``).
    """
    m = h.model
    mujoco.mj_resetData(m, data)
    n = len(h.agents)
    data.qpos[h.qpos_base.ravel()] = bases.ravel()
    data.qpos[h.qpos_arm.ravel()] = arms.ravel()
    data.qpos[h.qpos_finger.ravel()] = 0.0
    mujoco.mj_kinematics(m, data)
    tool_pos = data.site_xpos[h.tool_site].copy()
    tool_mat = data.site_xmat[h.tool_site].reshape(n, 3, 3).copy()
    obj_pos = tool_pos.mean(axis=0)
    obj_quat = np.array([np.cos(object_yaw / 2), 0, 0, np.sin(object_yaw / 2)])
    obj_mat = np.zeros(9)
    mujoco.mju_quat2Mat(obj_mat, obj_quat)
    obj_mat = obj_mat.reshape(3, 3)
    data.qpos[h.object_qpos:h.object_qpos + 3] = obj_pos
    data.qpos[h.object_qpos + 3:h.object_qpos + 7] = obj_quat
    grasp_pos = np.zeros((n, 3))
    grasp_quat = np.zeros((n, 4))
    for i in range(n):
        # grasp site = tool frame expressed in the object frame
        rel_mat = obj_mat.T @ tool_mat[i]
        m.site_pos[h.grasp_site[i]] = obj_mat.T @ (tool_pos[i] - obj_pos)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, rel_mat.ravel())
        m.site_quat[h.grasp_site[i]] = q
        # object frame in the tool frame (inverse transform)
        grasp_pos[i] = tool_mat[i].T @ (obj_pos - tool_pos[i])
        mujoco.mju_negQuat(grasp_quat[i], q)
    k = h.max_obstacles
    for j in range(k):
        g = h.obstacle_geom[j]
        mocap = m.body_mocapid[m.geom_bodyid[g]]
        if j < len(obstacles):
            x, y, r = obstacles[j]
            data.mocap_pos[mocap] = [x, y, 0.0]
            m.geom_size[g, 0] = r
            m.geom_rgba[g, 3] = 1.0
        else:
            data.mocap_pos[mocap] = [FAR_AWAY + 3 * j, FAR_AWAY, 0.0]
            m.geom_size[g, 0] = 0.1
            m.geom_rgba[g, 3] = 0.0
    gx, gy, gyaw = goal
    m.site_pos[h.goal_site] = [gx, gy, 0.005]
    hs = h.extra["goal_heading_site"]
    m.site_pos[hs] = [gx + 0.12 * np.cos(gyaw), gy + 0.12 * np.sin(gyaw), 0.006]
    m.site_quat[hs] = [np.cos(gyaw / 2), 0, 0, np.sin(gyaw / 2)]
    # geom sizes changed: keep bounding volumes consistent for collision broadphase
    m.geom_rbound[h.obstacle_geom] = np.hypot(m.geom_size[h.obstacle_geom, 0],
                                              m.geom_size[h.obstacle_geom, 1])
    m.geom_aabb[h.obstacle_geom, 3:5] = m.geom_size[h.obstacle_geom, :1]
    data.ctrl[h.act_finger.ravel()] = 0.0
    mujoco.mj_forward(m, data)
    return grasp_pos, grasp_quat
