"""Closed-loop internal-force regulation: eq. 20 driven by wrist force/torque sensors.

The paper's eq. 20 adds internal-wrench *requests* ``xw_i`` to the projected velocity,
``H C^# C [xw_1; ...; xw_N]``, and leaves driving them from measured forces to future work
(end of section 3.2, conclusions): its YouBots had no wrist sensors. With a sensor (the
environment's ``ft_sensor`` option) every agent puts its reading, rotated into the world frame,
in its datagram (:attr:`~controllers.cooperation.datagram.Datagram.wrench`). From the fused
cycle's readings ``f_j`` each agent computes its own internal force (eq. 20's internal part,
the reading minus the equal share of the net force)::

    f_int,i = f_i - (1/N) sum_j f_j

and requests the velocity that relieves it, a proportional-integral admittance with a deadband,
a speed cap and a rate limit::

    e_i = max(0, 1 - deadband / ||f_int,i||) f_int,i          (the force beyond the deadband)
    I_i <- I_i - g_I * s * dt * (e_i . d_i) d_i    once per fused cycle,  ||I_i|| <= max_speed
    xw_i = -g * e_i + I_i                                     (||xw_i|| <= max_speed)
    ||xw_i(k) - xw_i(k-1)|| <= rate * dt
    g = gain * s,  s = 3 / (4 a + 3)   (a: the fused cycle's age [cycles]; without age_scaling,
                                        s = 1)

with ``d_i`` the horizontal unit vector from agent i's grasp to the object's centre.

The proportional part alone leaves a lasting force at ``f / (1 + g k)`` (``k``: the few hundred N
per m/s with which the welds and the velocity servos turn a velocity disagreement into force),
and ``g`` cannot grow, since the loop oscillates at twice the default. The integral removes
what lasts of the squeeze, the force along ``d_i``. It leaves the other directions to the
proportional part: ``f_i - mean_j f_j`` also counts the couples that turn the object and the
uneven vertical shares that hold it level, and an integral on those, fed by a biased sensor,
turns the bias into a lasting torque on the object: on the hard scenes (0.5 N bias) such an
integral on every direction ran out of time in 8 of 30 scenes with three robots and in 1 of 30
with two, whose object's yaw was held just outside the goal's tolerance
(``docs/results/ft_sensor.md``, "The integral term"). The integral grows once per fused cycle,
not per control cycle: over a lossy link the same fused cycle is used again while nothing newer
is complete, and summing the same stale reading again and again wound four robots up to a
0.05 m/s squeeze.

Linear part only; the angular part of the request stays zero. ``f_i`` is what agent i's
gripper applies to the object, so moving the grasp against ``f_int,i`` lowers it; eq. 20's
projection keeps only the part of the requests that deforms the grasp constraint, so the object
itself is not moved. The request goes out in the agent's next datagram: every agent projects
the same requests (one cycle later), as eq. 20 needs.

Over a delayed link the loop closes through the channel twice: the readings are ``a`` cycles
old when fused, and the request is fused ``a`` cycles after it is sent, so the force answers
``2 a + 1`` cycles after it is read (1 on an ideal channel). An integrating loop with a delay of
``D`` cycles stays stable for a loop gain below about ``pi / (2 (2 D + 1))``, so the gain that is
safe at ``D = 1`` (the default, chosen there) must shrink by ``3 / (2 D + 1) = 3 / (4 a + 3)``:
without that, four robots over a WiFi-like link squeezed the tray harder with the sensors than
without them (``docs/results/ft_sensor.md``, "Over a delayed link").

Without a sensor (no reading in every fused datagram) the request decays to zero at the rate
limit, and the integral starts again from zero: the paper's policy.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from controllers.tpik.task import check_number

__all__ = ["INTEGRAL_DIRECTIONS", "ForceRegulation", "ForceRegulator", "internal_forces"]

#: What the integral term may act on (:attr:`ForceRegulation.integral_directions`).
INTEGRAL_DIRECTIONS = ("squeeze", "all")


@dataclass(frozen=True)
class ForceRegulation:
    """Settings of the internal-force regulation (module docstring).

    Attributes:
        gain: admittance [m/s per N]; 0 turns the regulation off (the integral term too).
            The default acts only where the environment has the sensors (off by default, as
            on the paper's robots); twice the default already makes the loop oscillate
            (``docs/results/ft_sensor.md``).
        deadband: internal force [N] below which nothing is requested (sensor noise, the
            residual a sensor bias leaves).
        max_speed: largest request [m/s].
        rate: largest change of the request [m/s^2].
        age_scaling: the gain shrinks with the fused cycle's age ``a`` as ``3 / (4 a + 3)``
            (module docstring: the loop's delay margin); False keeps it fixed, as before
            this option (measured in ``docs/results/ft_sensor.md``).
        integral_gain: the integral term's gain [m/s per N s] (module docstring); 0 leaves the
            proportional law alone (``docs/results/configs/ft_integral_0.json``, the default
            before the integral term). Five times the default oscillates with two robots.
        integral_directions: ``"squeeze"`` (default): the integral acts along ``d_i`` only;
            ``"all"``: on every direction of the internal force, which turns a biased sensor's
            reading into a lasting torque on the object (module docstring;
            ``docs/results/configs/ft_integral_all.json``, measured in
            ``docs/results/ft_sensor.md``).
    """

    gain: float = 0.002
    deadband: float = 1.0
    max_speed: float = 0.05
    rate: float = 1.0
    age_scaling: bool = True
    integral_gain: float = 0.1
    integral_directions: str = "squeeze"

    def __post_init__(self) -> None:
        for key in ("gain", "deadband", "max_speed", "rate", "integral_gain"):
            # check_number: float(True) is 1.0, so a config's "gain": true was 500 times the
            # default gain without a word (the top-level fields refuse it already)
            v = check_number(f"force_regulation.{key}", getattr(self, key))
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"force_regulation.{key}: must be finite and >= 0, got "
                                 f"{getattr(self, key)!r}")
            object.__setattr__(self, key, v)
        if not isinstance(self.age_scaling, bool | np.bool_):
            raise ValueError(f"force_regulation.age_scaling: must be true or false, got "
                             f"{self.age_scaling!r}")
        object.__setattr__(self, "age_scaling", bool(self.age_scaling))
        if self.integral_directions not in INTEGRAL_DIRECTIONS:
            raise ValueError(f"force_regulation.integral_directions: expected one of "
                             f"{INTEGRAL_DIRECTIONS}, got {self.integral_directions!r}")

    @property
    def enabled(self) -> bool:
        return self.gain > 0.0

    def replace(self, **changes) -> ForceRegulation:
        return dataclasses.replace(self, **changes)


def internal_forces(wrenches: np.ndarray) -> np.ndarray:
    """``f_i - mean_j f_j`` (N, 3) of stacked readings ``[f; tau]`` (N, 6) or forces (N, 3)."""
    F = np.asarray(wrenches, dtype=np.float64)[:, :3]
    return F - F.mean(axis=0)


class ForceRegulator:
    """One agent's request ``xw_i`` (module docstring), with the rate limiter's state."""

    def __init__(self, settings: ForceRegulation, dt: float) -> None:
        if not isinstance(settings, ForceRegulation):
            raise ValueError(f"settings: expected a ForceRegulation, got "
                             f"{type(settings).__name__}")
        self.settings = settings
        self.dt = float(dt)
        self.reset()

    def reset(self) -> None:
        self.request = np.zeros(6)
        self.internal_force = np.zeros(3)
        self.integral = np.zeros(3)
        self._stamp: object = None

    def update(self, wrenches: np.ndarray | None, index: int, age: int = 0,
               stamp: object = None, axis: np.ndarray | None = None) -> np.ndarray:
        """The next request from the fused cycle's readings (N, 6), or None without a sensor
        reading from every agent (the request then decays to zero); ``age``: how many cycles
        old the fused cycle is (the gain's delay margin, module docstring). ``stamp``: what
        identifies the fused cycle (the integral grows only when it changes; None: every call
        is new). ``axis``: the unit squeeze direction ``d_i`` the integral acts along, used
        when ``integral_directions`` is ``"squeeze"`` (None there: no squeeze direction, so no
        integral). A fresh (6,) array."""
        s = self.settings
        if age < 0:
            raise ValueError(f"age: the fused cycle's age in cycles, >= 0, got {age}")
        target = np.zeros(6)
        if wrenches is not None and s.enabled:
            f = internal_forces(wrenches)[index]
            self.internal_force = f
            norm = float(np.sqrt(f @ f))
            if norm > s.deadband:
                gain = s.gain * 3.0 / (4.0 * age + 3.0) if s.age_scaling else s.gain
                v = -gain * (1.0 - s.deadband / norm) * f
                squeeze = s.integral_directions == "squeeze"
                if s.integral_gain > 0.0 and (stamp is None or stamp != self._stamp) and \
                        (axis is not None or not squeeze):
                    # the integral only grows on what lies beyond the deadband, and is held
                    # within the speed cap (anti-windup), so it never asks for more than the
                    # cap however long a force lasts
                    scale = 3.0 / (4.0 * age + 3.0) if s.age_scaling else 1.0
                    e = (s.integral_gain * scale * self.dt * (1.0 - s.deadband / norm)) * f
                    if squeeze:
                        e = (e @ axis) * axis
                    self.integral -= e
                    size = float(np.sqrt(self.integral @ self.integral))
                    if size > s.max_speed:
                        self.integral *= s.max_speed / size
                v = v + self.integral
            else:
                v = self.integral.copy()  # inside the deadband the integral holds
            self._stamp = stamp
            speed = float(np.sqrt(v @ v))
            if speed > s.max_speed:
                v *= s.max_speed / speed
            target[:3] = v
        else:
            # no reading from every agent: the request decays at the rate limit, as without
            # the integral, and the integral starts again from zero with the next readings
            self.integral = np.zeros(3)
            self._stamp = None
        step = target - self.request
        size = float(np.sqrt(step @ step))
        limit = s.rate * self.dt
        if size > limit:
            step *= limit / size
        self.request = self.request + step
        return self.request.copy()
