"""The KUKA YouBot mobile manipulator, built with ``mujoco.MjSpec`` from :mod:`youbot_description`.

Names and frames follow ``docs/architecture.md``: bodies ``base``, ``arm_base``, ``link1``..
``link5``, ``finger_l``, ``finger_r``, wheels ``wheel_fl``/``wheel_fr``/``wheel_rr``/``wheel_rl``;
joints ``base_x`` (slide, world x), ``base_y`` (slide, world y), ``base_yaw`` (hinge, world z),
``joint1``..``joint5``, ``finger_l``, ``finger_r``; site ``tool`` in ``link5`` at (0, 0, 0.0875);
velocity-servo actuators ``base_x``, ``base_y``, ``base_yaw``, ``joint1``..``joint5`` and
position actuators ``finger_l``, ``finger_r``.

The base is holonomic: the three base joints live in the ``base`` body in the order slide x,
slide y, hinge z, so MuJoCo applies the slides along the (unrotated) world axes and the hinge
last, and ``qpos[base_x, base_y, base_yaw]`` is the base pose ``eta = [x, y, psi]`` in the world.
Wheels are visual only (the kinematic layer of the paper does not model roller slip).

The arm zero is the candle pose (arm straight up). The arm bodies are gravity compensated and
driven by velocity servos (ctrlrange +-pi/2 rad/s, force limited to the published efforts): they
stand in for the YouBot's built-in joint velocity controllers, the paper's dynamic layer.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

import youbot_description as yd
from coop_env._checks import is_finite_number

# ---------------------------------------------------------------------------------------------
# The robot's numbers come from youbot_description (written once there; docs/youbot.md)
# ---------------------------------------------------------------------------------------------
BASE_HEIGHT = yd.BASE_HEIGHT
"""Height of the base frame above the floor [m]."""
BASE_BOX_HALF = np.array(yd.BASE_BOX_HALF)
"""Half sizes of the base collision box [m]."""
BASE_MASS = yd.BASE_MASS
WHEEL_MASS = yd.WHEEL_MASS
WHEEL_RADIUS = yd.WHEEL_RADIUS
WHEEL_POS = dict(yd.WHEEL_POSITIONS)
ARM_BASE_POS = yd.ARM_BASE_POSITION
ARM_BASE_MASS = yd.ARM_BASE_MASS
_AXES = {"y": (0, 1, 0), "z": (0, 0, 1)}
#: (body, position in parent, joint axis, range, mass)
ARM_LINKS: tuple[tuple[str, tuple[float, float, float], tuple[int, int, int],
                       tuple[float, float], float], ...] = tuple(
    (link.name, link.position, _AXES[link.axis], (link.lower, link.upper), link.mass)
    for link in yd.ARM_LINKS)
#: geometric length of each link along its z axis, to the next joint (for geoms/inertia)
_LINK_LENGTH = tuple(link.length for link in yd.ARM_LINKS)
TOOL_POS = yd.TOOL_POSITION
FINGER_POS = yd.FINGER_POSITION
FINGER_RANGE = yd.FINGER_RANGE
FINGER_MASS = yd.FINGER_MASS

ARM_JOINT_LIMITS = np.array([link[3] for link in ARM_LINKS])
"""(5, 2) arm joint position ranges [rad]."""
#: Where the arm's driver stops each joint (``CoopTransportEnv(arm_limits=...)``), (lower (5,),
#: upper (5,)): ``"mechanical"`` nowhere before the model's joint ranges (the hard stops),
#: ``"driver"`` at the KUKA driver's soft limits, 0.01-0.21 rad inside them.
ARM_LIMIT_SETS = {
    "mechanical": (np.full(5, -np.inf), np.full(5, np.inf)),
    "driver": (np.array(yd.driver_joint_lower()), np.array(yd.driver_joint_upper())),
}


def arm_stops(arm_limits: str) -> tuple[np.ndarray, np.ndarray]:
    """The (lower, upper) stops of :data:`ARM_LIMIT_SETS` named by an env's ``arm_limits``
    (ValueError naming the choices otherwise)."""
    if arm_limits not in ARM_LIMIT_SETS:
        raise ValueError(f"arm_limits must be one of {sorted(ARM_LIMIT_SETS)}, got "
                         f"{arm_limits!r}")
    return ARM_LIMIT_SETS[arm_limits]
ARM_VEL_LIMIT = yd.ARM_VELOCITY_LIMIT
"""Joint speed limit of every arm joint [rad/s]."""
ARM_EFFORT = np.array(yd.ARM_EFFORT)
"""Arm joint effort limits [N m]."""
BASE_VEL_LIMIT = np.array([yd.BASE_LINEAR_SPEED_LIMIT, yd.BASE_LINEAR_SPEED_LIMIT,
                           yd.BASE_ANGULAR_SPEED_LIMIT])
"""Base velocity bounds [vx, vy (m/s), wz (rad/s)] in the base frame."""
ACTION_LOW = np.concatenate([-np.full(5, ARM_VEL_LIMIT), -BASE_VEL_LIMIT])
ACTION_HIGH = -ACTION_LOW
"""Bounds of one agent's control vector ``ydot = [qdot_1..5, vx, vy, wz]``."""

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 6))
BASE_JOINTS = ("base_x", "base_y", "base_yaw")

# Contact filtering: robot collision geoms (bit 2) only touch geoms whose conaffinity has bit 2
# (obstacles); robot-robot, robot-floor and robot-object pairs are never generated.
ROBOT_CONTYPE = 2
ROBOT_CONAFFINITY = 0


@dataclass(frozen=True)
class RobotParams:
    """Actuation parameters of one YouBot (choices no source gives: ``docs/youbot.md``).

    Attributes:
        arm_kv: gain of the arm joint velocity servos [N m s/rad].
        base_time_constant: time constant tau of the base velocity servos [s]; the servo gain is
            ``kv = m / tau`` (mass, or yaw inertia, of the whole robot), so a step command is
            tracked as a first-order lag with constant tau. Larger values make a sloppier base.
        finger_kp: stiffness of the finger position servos [N/m].
    """

    arm_kv: float = 20.0
    base_time_constant: float = 0.05
    finger_kp: float = 50.0

    def __post_init__(self) -> None:
        for name in ("arm_kv", "base_time_constant", "finger_kp"):
            value = getattr(self, name)
            if not is_finite_number(value) or value <= 0:
                raise ValueError(f"RobotParams.{name} must be a positive finite number, "
                                 f"got {value!r}")


def cylinder_inertia(mass: float, radius: float, length: float) -> list[float]:
    """Diagonal inertia of a solid cylinder along z (approximating a link)."""
    ixx = mass * (3 * radius**2 + length**2) / 12
    return [ixx, ixx, 0.5 * mass * radius**2]


def box_inertia(mass: float, half: np.ndarray) -> list[float]:
    sx, sy, sz = 2 * half
    return [mass * (sy**2 + sz**2) / 12, mass * (sx**2 + sz**2) / 12,
            mass * (sx**2 + sy**2) / 12]


def youbot_mass() -> float:
    """Total mass of one YouBot [kg] (base, wheels, arm, fingers)."""
    return (BASE_MASS + 4 * WHEEL_MASS + ARM_BASE_MASS + sum(link[4] for link in ARM_LINKS)
            + 2 * FINGER_MASS)


def build_youbot_spec(params: RobotParams | None = None) -> mujoco.MjSpec:
    """Return an ``MjSpec`` holding one YouBot (unprefixed names) ready to be attached.

    The base servos' gains are computed for the robot alone; :func:`set_base_gains` retunes them
    once the robot is part of a scene (the carried object adds mass).
    """
    params = params or RobotParams()
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    # Inertia is given explicitly per body from youbot_description masses (geoms add none).
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE

    orange = [1.0, 0.55, 0.1, 1.0]
    dark = [0.15, 0.15, 0.15, 1.0]
    grey = [0.6, 0.6, 0.62, 1.0]

    base = spec.worldbody.add_body(name="base", pos=[0, 0, BASE_HEIGHT])
    base.mass = BASE_MASS
    base.inertia = box_inertia(BASE_MASS, BASE_BOX_HALF)
    base.explicitinertial = True
    base.add_joint(name="base_x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    base.add_joint(name="base_y", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0])
    base.add_joint(name="base_yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
    base.add_geom(name="base_box", type=mujoco.mjtGeom.mjGEOM_BOX, size=BASE_BOX_HALF.tolist(),
                  rgba=orange, contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY)

    for wname, wpos in WHEEL_POS.items():
        wheel = base.add_body(name=wname, pos=list(wpos))
        wheel.mass = WHEEL_MASS
        wheel.inertia = cylinder_inertia(WHEEL_MASS, WHEEL_RADIUS, 0.05)
        wheel.explicitinertial = True
        # visual only: rotated so the cylinder axis is the wheel axle (base y)
        wheel.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[WHEEL_RADIUS, 0.025, 0],
                       quat=[np.sqrt(0.5), np.sqrt(0.5), 0, 0], rgba=dark,
                       contype=0, conaffinity=0, group=1)

    parent = base.add_body(name="arm_base", pos=list(ARM_BASE_POS))
    parent.mass = ARM_BASE_MASS
    parent.inertia = cylinder_inertia(ARM_BASE_MASS, 0.06, 0.05)
    parent.explicitinertial = True
    parent.gravcomp = 1.0
    parent.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.06, 0.025, 0],
                    pos=[0, 0, 0.025], rgba=grey, contype=0, conaffinity=0)

    for (name, pos, axis, rng, mass), length in zip(ARM_LINKS, _LINK_LENGTH, strict=True):
        body = parent.add_body(name=name, pos=list(pos))
        body.mass = mass
        body.ipos = [0, 0, length / 2]
        body.inertia = cylinder_inertia(mass, 0.04, max(length, 0.04))
        body.explicitinertial = True
        body.gravcomp = 1.0
        body.add_joint(name=f"joint{name[-1]}", type=mujoco.mjtJoint.mjJNT_HINGE,
                       axis=list(axis), range=list(rng), limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                       damping=0.05, armature=0.01)
        if name == "link1":
            # joint1 sits at x = 0.167 m, joint2 0.033 m ahead of it: a short offset block
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 0.033, 0, 0.019],
                          size=[0.045, 0, 0], rgba=orange, contype=0, conaffinity=0)
        elif name == "link5":
            body.add_geom(name="wrist", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                          size=[0.03, 0.02, 0], pos=[0, 0, 0.02], rgba=grey,
                          contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY)
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.045, 0.006],
                          pos=[0, 0, 0.043], rgba=dark, contype=0, conaffinity=0)
            body.add_site(name="tool", pos=list(TOOL_POS), size=[0.01, 0, 0],
                          rgba=[1, 0, 0, 1], group=2)
            for side, sign in (("finger_l", 1.0), ("finger_r", -1.0)):
                finger = body.add_body(name=side, pos=[FINGER_POS[0], sign * FINGER_POS[1],
                                                       FINGER_POS[2]])
                finger.mass = FINGER_MASS
                finger.inertia = [1e-6, 1e-6, 1e-6]
                finger.explicitinertial = True
                finger.gravcomp = 1.0
                finger.add_joint(name=side, type=mujoco.mjtJoint.mjJNT_SLIDE,
                                 axis=[0, sign, 0], range=list(FINGER_RANGE),
                                 limited=mujoco.mjtLimited.mjLIMITED_TRUE, damping=1.0)
                finger.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.008, 0.004, 0.025],
                                pos=[0, 0, 0.025], rgba=dark, contype=0, conaffinity=0)
        else:
            collide = name in ("link3", "link4")
            body.add_geom(name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                          fromto=[0, 0, 0, 0, 0, length], size=[0.035, 0, 0], rgba=orange,
                          contype=ROBOT_CONTYPE if collide else 0,
                          conaffinity=ROBOT_CONAFFINITY if collide else 0)
        parent = body

    # Actuators. Base servos act on the world-frame joints; the env rotates the base-frame
    # command with the yaw of the start of each control cycle. ctrlrange covers the
    # rotated bounds (|v_world| <= sqrt(2) * 0.8).
    mass = youbot_mass()
    kv_lin = mass / params.base_time_constant
    for jname, lim in (("base_x", 1.2), ("base_y", 1.2), ("base_yaw", 2.0)):
        act = spec.add_actuator(name=jname, target=jname,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_velocity(kv=kv_lin if jname != "base_yaw" else 1.0)
        act.ctrlrange = [-lim, lim]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    for i, jname in enumerate(ARM_JOINTS):
        act = spec.add_actuator(name=jname, target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_velocity(kv=params.arm_kv)
        act.ctrlrange = [-ARM_VEL_LIMIT, ARM_VEL_LIMIT]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-ARM_EFFORT[i], ARM_EFFORT[i]]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    for side in ("finger_l", "finger_r"):
        act = spec.add_actuator(name=side, target=side, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=params.finger_kp, kv=1.0)
        act.ctrlrange = list(FINGER_RANGE)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    return spec


def set_base_gains(model: mujoco.MjModel, prefixes: list[str], time_constant: float) -> None:
    """Set the base servo gains of every robot in ``model`` to ``kv = M / tau``.

    ``M`` is the diagonal of the joint-space inertia at the model's reference configuration for
    each base joint (the whole robot's mass for the slides, its yaw inertia for the hinge), so
    each base axis tracks a velocity step with time constant ``tau`` (first-order lag).
    Velocity servos in MuJoCo: gainprm[0] = kv, biasprm[2] = -kv.
    """
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for prefix in prefixes:
        for jname in BASE_JOINTS:
            jid = model.joint(prefix + jname).id
            dof = model.jnt_dofadr[jid]
            unit = np.zeros(model.nv)
            unit[dof] = 1.0
            column = np.zeros(model.nv)
            mujoco.mj_mulM(model, data, column, unit)
            kv = column[dof] / time_constant
            aid = model.actuator(prefix + jname).id
            model.actuator_gainprm[aid, 0] = kv
            model.actuator_biasprm[aid, 2] = -kv


def make_floor_spec(spec: mujoco.MjSpec, *, size: float = 6.0) -> None:
    """Add lights, a checker floor (no contacts: bases are height-fixed) and simulation options."""
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    tex = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                           builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256, height=256,
                           rgb1=[0.82, 0.84, 0.86], rgb2=[0.72, 0.74, 0.77])
    mat = spec.add_material(name="floor_mat", texrepeat=[8, 8], reflectance=0.0)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                            size=[size, size, 0.05], material="floor_mat",
                            contype=0, conaffinity=0)
    spec.worldbody.add_light(name="sun", pos=[0, 0, 4], dir=[0, 0, -1],
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                             diffuse=[0.7, 0.7, 0.7])


def single_robot_model(prefix: str = "youbot/", params: RobotParams | None = None
                       ) -> mujoco.MjModel:
    """Compile one YouBot alone on a floor (no object), names prefixed by ``prefix``.

    Used to check kinematic models against MuJoCo: site ``{prefix}tool``, joints
    ``{prefix}joint1..5`` and ``{prefix}base_x|base_y|base_yaw``.
    """
    params = params or RobotParams()
    spec = mujoco.MjSpec()
    make_floor_spec(spec)
    frame = spec.worldbody.add_frame()
    spec.attach(build_youbot_spec(params), prefix=prefix, frame=frame)
    model = spec.compile()
    set_base_gains(model, [prefix], params.base_time_constant)
    return model
