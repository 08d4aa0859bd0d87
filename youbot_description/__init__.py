"""The KUKA YouBot's numbers, written once, read by the simulator and by the controllers.

``coop_env.robot`` builds the MuJoCo model from these values and ``controllers.youbot`` builds
its kinematic model from the same values, so editing a number here changes both (a test checks
the two models against each other). This package imports nothing but the standard library, so
that neither reader has to import the other (``docs/architecture.md``: ``coop_env`` never
imports ``controllers``, ``controllers`` never imports the simulator).

Sources (``docs/youbot.md`` gives the details): the public ROS description
(``youbot_description``: URDF and joint limits), the KUKA youBot driver configuration and the
KUKA datasheet. Values no source gives are marked "choice".

Conventions: lengths in metres, angles in radians, masses in kilograms; positions of a frame in
its parent frame; the arm zero is the "candle" pose (arm straight up); the base frame is
centred on the platform, x forward, z up, at :data:`BASE_HEIGHT` above the floor.
"""

from __future__ import annotations

import math

__all__ = [
    "ARM_BASE_MASS",
    "ARM_BASE_POSITION",
    "ARM_EFFORT",
    "ARM_LINKS",
    "ARM_VELOCITY_LIMIT",
    "BASE_ANGULAR_SPEED_LIMIT",
    "BASE_BOX_HALF",
    "BASE_HEIGHT",
    "BASE_LINEAR_SPEED_LIMIT",
    "BASE_MASS",
    "FINGER_MASS",
    "FINGER_POSITION",
    "FINGER_RANGE",
    "Link",
    "N_ARM",
    "TOOL_POSITION",
    "WHEEL_HALF_DISTANCE",
    "WHEEL_MASS",
    "WHEEL_POSITIONS",
    "WHEEL_RADIUS",
    "WHEEL_SPEED_LIMIT",
    "CANDLE_IN_DRIVER",
    "DRIVER_ENCODER_LIMITS",
    "DRIVER_ENCODER_TICKS_PER_ROUND",
    "DRIVER_GEAR_RATIO",
    "DRIVER_INVERTED",
    "driver_joint_lower",
    "driver_joint_upper",
    "joint_lower",
    "joint_upper",
]

# ---------------------------------------------------------------------------------------------
# base (URDF, datasheet)
# ---------------------------------------------------------------------------------------------
BASE_HEIGHT = 0.084
"""Height of the base frame above the floor (URDF)."""
BASE_BOX_HALF = (0.285, 0.180, 0.050)
"""Half sizes of the base collision box, centred on the base frame (URDF: 0.570 x 0.360 x
0.100 m)."""
BASE_MASS = 20.0
"""Platform mass (datasheet: about 20 kg; URDF 22 kg)."""
WHEEL_RADIUS = 0.05
"""Mecanum wheel radius (URDF; the driver's kinematics uses 0.0475)."""
WHEEL_MASS = 0.4
WHEEL_POSITIONS = {
    "wheel_fl": (0.228, 0.158, -0.034),
    "wheel_fr": (0.228, -0.158, -0.034),
    "wheel_rr": (-0.228, -0.158, -0.034),
    "wheel_rl": (-0.228, 0.158, -0.034),
}
"""Wheel centres in the base frame (URDF), front-left, front-right, rear-right, rear-left."""
WHEEL_HALF_DISTANCE = 0.228 + 0.158
"""``l + w`` of the mecanum kinematics: half the wheelbase plus half the track (0.386 m)."""
BASE_LINEAR_SPEED_LIMIT = 0.8
"""Largest commanded linear speed along one base axis (datasheet: 0.8 m/s)."""
WHEEL_SPEED_LIMIT = BASE_LINEAR_SPEED_LIMIT / WHEEL_RADIUS
"""Largest wheel speed [rad/s]: the one that drives the base at 0.8 m/s straight ahead
(16 rad/s). A mecanum base with rollers at 45 degrees turns its wheels at
``(|vx| + |vy| + (l + w) |wz|) / r`` at most, so every base twist must satisfy
``|vx| + |vy| + (l + w) |wz| <= r * WHEEL_SPEED_LIMIT`` (0.8 m/s)."""
BASE_ANGULAR_SPEED_LIMIT = 2.0
"""Largest commanded yaw rate [rad/s]: pure spin at the wheel limit, 0.8 / 0.386 = 2.07 rad/s,
rounded down."""

# ---------------------------------------------------------------------------------------------
# arm (URDF, driver limits)
# ---------------------------------------------------------------------------------------------
N_ARM = 5
ARM_BASE_POSITION = (0.143, 0.0, 0.046)
"""Arm base frame in the base frame (fixed on the platform)."""
ARM_BASE_MASS = 0.845


class Link:
    """One arm link: its frame (the joint origin) in the parent frame, the joint axis in the
    parent frame (``"y"`` or ``"z"``), the joint range, the link mass and the length of the link
    along its own z axis to the next joint (used for the collision and inertia shapes)."""

    __slots__ = ("name", "position", "axis", "lower", "upper", "mass", "length")

    def __init__(self, name: str, position: tuple[float, float, float], axis: str,
                 lower: float, upper: float, mass: float, length: float) -> None:
        self.name, self.position, self.axis = name, position, axis
        self.lower, self.upper, self.mass, self.length = lower, upper, mass, length

    def __repr__(self) -> str:
        return (f"Link({self.name!r}, position={self.position}, axis={self.axis!r}, "
                f"range=[{self.lower}, {self.upper}], mass={self.mass})")


ARM_LINKS = (
    Link("link1", (0.024, 0.0, 0.096), "z", -2.9496, 2.9496, 2.412, 0.019),
    Link("link2", (0.033, 0.0, 0.019), "y", -1.1345, 1.5708, 1.155, 0.155),
    Link("link3", (0.0, 0.0, 0.155), "y", -2.6354, 2.5482, 0.934, 0.135),
    Link("link4", (0.0, 0.0, 0.135), "y", -1.7890, 1.7890, 0.877, 0.130),
    Link("link5", (-0.002, 0.0, 0.130), "z", -2.9234, 2.9234, 0.251, 0.0875),
)
"""The five arm links, base to wrist (URDF positions and joint ranges)."""
TOOL_POSITION = (0.0, 0.0, 0.0875)
"""The ``tool`` point in the link-5 frame (between the fingertips, 0.2175 m from joint 4)."""
ARM_VELOCITY_LIMIT = math.pi / 2
"""Joint speed limit of every arm joint [rad/s] (driver)."""
ARM_EFFORT = (9.5, 9.5, 6.0, 2.0, 1.0)
"""Joint effort limits [N m] (URDF)."""
FINGER_POSITION = (0.004, 0.008, 0.046)
"""Left finger in the link-5 frame (the right one mirrored in y)."""
FINGER_RANGE = (0.0, 0.0115)
FINGER_MASS = 0.02


def joint_lower() -> tuple[float, ...]:
    """Lower joint limits of the five arm joints."""
    return tuple(link.lower for link in ARM_LINKS)


def joint_upper() -> tuple[float, ...]:
    """Upper joint limits of the five arm joints."""
    return tuple(link.upper for link in ARM_LINKS)


# ---------------------------------------------------------------------------------------------
# the arm driver's soft limits (KUKA youBot driver, config/youbot-manipulator.cfg)
# ---------------------------------------------------------------------------------------------
DRIVER_ENCODER_LIMITS = ((-580000, -1000), (-260000, -1000), (-320000, -1000),
                         (-155000, -1000), (-255000, -5000))
"""Per joint ``(LowerLimit, UpperLimit)`` [encoder ticks] of the driver, counted from the
calibration stop where the encoder is zeroed; the driver stops a joint there, slightly inside
the mechanical range."""
DRIVER_ENCODER_TICKS_PER_ROUND = 4000
DRIVER_GEAR_RATIO = (156, 156, 100, 71, 71)
"""Motor turns per joint turn (the configuration's ``GearRatio_denominator``)."""
DRIVER_INVERTED = (True, True, False, True, True)
"""``InverseMovementDirection``: the joint angle is minus the motor's."""
CANDLE_IN_DRIVER = (2.9496, 1.1345, -2.5482, 1.7890, 2.9234)
"""The candle pose in the driver's angles (the calibration stop is 0 there): 169, 65, -146,
102.5 and 167.5 degrees, which also places the mechanical ranges of :data:`ARM_LINKS`."""


def _driver_limit(j: int, ticks: int) -> float:
    turns = ticks / (DRIVER_ENCODER_TICKS_PER_ROUND * DRIVER_GEAR_RATIO[j])
    angle = (-1.0 if DRIVER_INVERTED[j] else 1.0) * 2.0 * math.pi * turns
    return angle - CANDLE_IN_DRIVER[j]  # candle convention


def driver_joint_lower() -> tuple[float, ...]:
    """Lower soft limits of the five arm joints (the driver's, candle convention) [rad]."""
    return tuple(min(_driver_limit(j, t) for t in lim)
                 for j, lim in enumerate(DRIVER_ENCODER_LIMITS))


def driver_joint_upper() -> tuple[float, ...]:
    """Upper soft limits of the five arm joints (the driver's, candle convention) [rad]."""
    return tuple(max(_driver_limit(j, t) for t in lim)
                 for j, lim in enumerate(DRIVER_ENCODER_LIMITS))
