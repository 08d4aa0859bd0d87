"""Closed-loop internal-force regulation: eq. 20 driven by wrist force/torque sensors.

The paper's eq. 20 adds internal-wrench *requests* ``xw_i`` to the projected velocity,
``H C^# C [xw_1; ...; xw_N]``, and leaves driving them from measured forces to future work
(end of section 3.2, conclusions): its YouBots had no wrist sensors. With a sensor (the
environment's ``ft_sensor`` option) every agent puts its reading, rotated into the world frame,
in its datagram (:attr:`~controllers.cooperation.datagram.Datagram.wrench`). From the fused
cycle's readings ``f_j`` each agent computes its own internal force (eq. 20's internal part,
the reading minus the equal share of the net force)::

    f_int,i = f_i - (1/N) sum_j f_j

and requests the velocity that relieves it, an admittance with a deadband, a speed cap and a
rate limit::

    xw_i = -gain * max(0, 1 - deadband / ||f_int,i||) f_int,i      (||xw_i|| <= max_speed)
    ||xw_i(k) - xw_i(k-1)|| <= rate * dt

(linear part only; the angular part of the request stays zero). ``f_i`` is what agent i's
gripper applies to the object, so moving the grasp against ``f_int,i`` lowers it; eq. 20's
projection keeps only the part of the requests that deforms the grasp constraint, so the object
itself is not moved. The request goes out in the agent's next datagram: every agent projects
the same requests (one cycle later), as eq. 20 needs.

Without a sensor (no reading in every fused datagram) the request decays to zero at the rate
limit: the paper's policy.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ForceRegulation", "ForceRegulator", "internal_forces"]


@dataclass(frozen=True)
class ForceRegulation:
    """Settings of the internal-force regulation (module docstring).

    Attributes:
        gain: admittance [m/s per N]; 0 turns the regulation off. The default acts only
            where the environment has the sensors (off by default, as on the paper's robots);
            twice the default already makes the loop oscillate (``docs/results/ft_sensor.md``).
        deadband: internal force [N] below which nothing is requested (sensor noise, the
            residual a sensor bias leaves).
        max_speed: largest request [m/s].
        rate: largest change of the request [m/s^2].
    """

    gain: float = 0.002
    deadband: float = 1.0
    max_speed: float = 0.05
    rate: float = 1.0

    def __post_init__(self) -> None:
        for key in ("gain", "deadband", "max_speed", "rate"):
            v = float(getattr(self, key))
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"force_regulation.{key}: must be finite and >= 0, got "
                                 f"{getattr(self, key)!r}")
            object.__setattr__(self, key, v)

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

    def update(self, wrenches: np.ndarray | None, index: int) -> np.ndarray:
        """The next request from the fused cycle's readings (N, 6), or None without a sensor
        reading from every agent (the request then decays to zero); a fresh (6,) array."""
        s = self.settings
        target = np.zeros(6)
        if wrenches is not None and s.enabled:
            f = internal_forces(wrenches)[index]
            self.internal_force = f
            norm = float(np.sqrt(f @ f))
            if norm > s.deadband:
                v = -s.gain * (1.0 - s.deadband / norm) * f
                speed = float(np.sqrt(v @ v))
                if speed > s.max_speed:
                    v *= s.max_speed / speed
                target[:3] = v
        step = target - self.request
        size = float(np.sqrt(step @ step))
        limit = s.rate * self.dt
        if size > limit:
            step *= limit / size
        self.request = self.request + step
        return self.request.copy()
