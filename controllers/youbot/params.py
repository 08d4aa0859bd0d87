"""The YouBot's numbers as the controllers use them (numpy arrays), read from
:mod:`youbot_description`, where each number is written once (``docs/youbot.md``).

Control vector of one YouBot: ``ydot = [qdot_1..qdot_5, vx, vy, wz]`` (n = 8), the base
velocities in the base frame (what a YouBot base driver takes).
"""

from __future__ import annotations

import numpy as np

import youbot_description as yd

__all__ = [
    "ARM_BASE_OFFSET",
    "ARM_COLUMNS",
    "BASE_ANGULAR_SPEED_LIMIT",
    "BASE_COLUMNS",
    "BASE_HEIGHT",
    "BASE_LINEAR_SPEED_LIMIT",
    "BASE_WHEEL_BUDGET",
    "DRIVER_JOINT_LOWER",
    "DRIVER_JOINT_UPPER",
    "GEOMETRY",
    "JOINT_AXES",
    "JOINT_LIMIT_SETS",
    "JOINT_LOWER",
    "JOINT_UPPER",
    "JOINT_VELOCITY_LIMIT",
    "LINK_OFFSETS",
    "N_ARM",
    "N_DOF",
    "TOOL_SITE_OFFSET",
    "VELOCITY_LIMITS",
    "WHEEL_HALF_DISTANCE",
    "WHEEL_RADIUS",
    "WHEEL_SPEED_LIMIT",
    "base_scale",
    "command_scale",
]

N_ARM = yd.N_ARM
N_DOF = N_ARM + 3
ARM_COLUMNS = slice(0, N_ARM)
"""Arm joint rates in ``ydot``."""
BASE_COLUMNS = slice(N_ARM, N_DOF)
"""Base velocities ``[vx, vy, wz]`` (base frame) in ``ydot``: Algorithm 1's vehicle columns."""

BASE_HEIGHT = float(yd.BASE_HEIGHT)
ARM_BASE_OFFSET = np.array(yd.ARM_BASE_POSITION)
LINK_OFFSETS = np.array([link.position for link in yd.ARM_LINKS])
"""(5, 3): each link frame (= joint origin) in its parent frame."""
JOINT_AXES = np.array([{"y": 1, "z": 2}[link.axis] for link in yd.ARM_LINKS], dtype=np.int64)
"""Joint axis index in its parent frame (1 = y, 2 = z)."""
TOOL_SITE_OFFSET = np.array(yd.TOOL_POSITION)
JOINT_LOWER = np.array(yd.joint_lower())
JOINT_UPPER = np.array(yd.joint_upper())
DRIVER_JOINT_LOWER = np.array(yd.driver_joint_lower())
DRIVER_JOINT_UPPER = np.array(yd.driver_joint_upper())
"""The arm driver's soft limits, 0.01-0.21 rad inside the mechanical ones (``docs/youbot.md``)."""
JOINT_LIMIT_SETS = {"mechanical": (JOINT_LOWER, JOINT_UPPER),
                    "driver": (DRIVER_JOINT_LOWER, DRIVER_JOINT_UPPER)}
"""The joint-range parameter sets by name: ``JointLimitsTask(limits=...)``,
``CoopTransportEnv(arm_limits=...)``."""
JOINT_VELOCITY_LIMIT = np.full(N_ARM, yd.ARM_VELOCITY_LIMIT)
BASE_LINEAR_SPEED_LIMIT = float(yd.BASE_LINEAR_SPEED_LIMIT)
BASE_ANGULAR_SPEED_LIMIT = float(yd.BASE_ANGULAR_SPEED_LIMIT)
VELOCITY_LIMITS = np.concatenate([JOINT_VELOCITY_LIMIT, [BASE_LINEAR_SPEED_LIMIT,
                                                         BASE_LINEAR_SPEED_LIMIT,
                                                         BASE_ANGULAR_SPEED_LIMIT]])
"""The bounds of ``ydot`` (the environment's action bounds), usable as the solver's velocity
budget."""
WHEEL_RADIUS = float(yd.WHEEL_RADIUS)
WHEEL_HALF_DISTANCE = float(yd.WHEEL_HALF_DISTANCE)
WHEEL_SPEED_LIMIT = float(yd.WHEEL_SPEED_LIMIT)

#: The base's wheel budget: ``|vx| + |vy| + (l + w) |wz| <= BASE_WHEEL_BUDGET`` [m/s].
BASE_WHEEL_BUDGET = WHEEL_RADIUS * WHEEL_SPEED_LIMIT


def base_scale(v) -> float:
    """The largest factor ``s <= 1`` with ``s v`` inside what the base can do: the per-axis
    driver limits and the mecanum wheels' budget ``|vx| + |vy| + (l + w) |wz| <= r w_max``
    (``docs/youbot.md``). Scaling keeps the direction of the base twist."""
    vx, vy, wz = float(v[0]), float(v[1]), float(v[2])
    s = 1.0
    need = abs(vx) + abs(vy) + WHEEL_HALF_DISTANCE * abs(wz)
    if need > BASE_WHEEL_BUDGET:
        s = BASE_WHEEL_BUDGET / need
    for x, lim in ((vx, BASE_LINEAR_SPEED_LIMIT), (vy, BASE_LINEAR_SPEED_LIMIT),
                   (wz, BASE_ANGULAR_SPEED_LIMIT)):
        if abs(x) * s > lim:
            s = lim / abs(x)
    return s


def command_scale(ydot) -> float:
    """The largest factor ``s <= 1`` with ``s ydot`` inside the joint rate limits and
    :func:`base_scale`'s base limits: one factor for the whole vector keeps the direction of
    the tool twist ``J ydot``."""
    s = base_scale(ydot[N_ARM:N_DOF])
    for j in range(N_ARM):
        q = abs(float(ydot[j])) * s
        if q > JOINT_VELOCITY_LIMIT[j]:
            s = float(JOINT_VELOCITY_LIMIT[j]) / abs(float(ydot[j]))
    return s


GEOMETRY = np.vstack([ARM_BASE_OFFSET, LINK_OFFSETS, TOOL_SITE_OFFSET,
                      [BASE_HEIGHT, 0.0, 0.0]])
"""(8, 3), the chain as the compiled kinematics takes it: arm base offset, the five link
offsets, the tool site offset, then ``[base height, 0, 0]``."""
GEOMETRY.setflags(write=False)
