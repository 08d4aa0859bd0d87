"""Each agent watches its own robot: a base or arm joint that stops answering its commands, or
a sensor that stops updating, stops the cooperation (the paper's safe stop, section 4).

The paper stops the team when the channel goes silent (the time-out); a robot whose actuators
or sensors fail keeps talking, so the others would keep fusing its velocity. The monitor
compares, every cycle, what the agent measures with what it commanded in the previous cycle:

- base (3 velocities, base frame) and arm joints (5 rates): a healthy velocity servo with a
  time constant of at most ``tau`` answers a command ``u`` with a measured velocity between
  ``u`` and the answer ``m`` of the slowest such servo, ``m <- m + dt/tau (u - m)``; the
  residual is how far outside ``[min(u, m), max(u, m)]`` the measured velocity is. A residual
  above its threshold, on an axis that does less than half of what the slowest healthy servo
  would (or moves the other way: a stall, not a servo at its effort limit), for
  ``detect_time`` seconds is a fault. A stall shows only while the
  command is larger than the threshold (a base stalled at rest is a base at rest).
- sensor: ``freeze_cycles`` consecutive observations identical to the last bit (a real sensor
  has noise; the simulation never repeats a state while anything moves).

On a fault :class:`~controllers.cooperation.agent.CooperativeAgent` stops for good: it sends
``cooperating = False`` (every peer that hears it stops too) and commands zero velocities.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from controllers.tpik.task import check_bool, check_number

__all__ = ["FaultDetection", "FaultMonitor"]


@dataclass(frozen=True)
class FaultDetection:
    """Thresholds of the :class:`FaultMonitor` (module docstring).

    Attributes:
        enabled: False turns the monitor off.
        base_tau, arm_tau: the slowest healthy servo [s] (the sloppiest base the project
            simulates has 0.25 s).
        base_threshold [m/s], yaw_threshold [rad/s], arm_threshold [rad/s]: residual that
            counts (about 3 times the largest residual a healthy team shows over 0.15 s on
            sloppy bases, three robots and a WiFi-like link: ``docs/results/faults.md``).
        detect_time: how long [s] a residual must last.
        freeze_cycles: identical observations in a row that mean a frozen sensor (0: off).
    """

    enabled: bool = True
    base_tau: float = 0.3
    arm_tau: float = 0.1
    base_threshold: float = 0.12
    yaw_threshold: float = 0.3
    arm_threshold: float = 0.1
    detect_time: float = 0.15
    freeze_cycles: int = 5

    def __post_init__(self) -> None:
        for key in ("base_tau", "arm_tau", "base_threshold", "yaw_threshold", "arm_threshold",
                    "detect_time"):
            v = check_number(f"fault_detection.{key}", getattr(self, key))
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"fault_detection.{key}: must be finite and > 0, got "
                                 f"{getattr(self, key)!r}")
            object.__setattr__(self, key, v)
        # checked as a number first: int(inf) raised OverflowError, int("x") named nothing
        n = check_number("fault_detection.freeze_cycles", self.freeze_cycles)
        if not math.isfinite(n) or int(n) != n or n < 0:
            raise ValueError(f"fault_detection.freeze_cycles: an integer >= 0, got "
                             f"{self.freeze_cycles!r}")
        object.__setattr__(self, "enabled", check_bool("fault_detection.enabled",
                                                       self.enabled))
        object.__setattr__(self, "freeze_cycles", int(self.freeze_cycles))

    def replace(self, **changes) -> FaultDetection:
        return dataclasses.replace(self, **changes)


@njit(cache=True)
def _check(qdot, base_vel, u, model, late, residual, thresholds, taus, dt, detect_time,
           arm_blocked):
    """One cycle of the servo check (module docstring), in place on ``model``, ``late`` and
    ``residual``; returns 0 (healthy), 1 (base) or 2 + j (arm joint j)."""
    for k in range(8):
        v = qdot[k] if k < 5 else base_vel[k - 5]
        m = model[k]
        lo, hi = min(u[k], m), max(u[k], m)
        r = max(lo - v, v - hi, 0.0)
        residual[k] = r
        # a stall, not a servo at its effort limit: the axis does less than half of what the
        # slowest healthy servo would, or moves the other way
        stalled = abs(v) < 0.5 * min(abs(u[k]), abs(m)) or v * u[k] < 0.0
        over = r > thresholds[k] and stalled and not (arm_blocked and k < 5)
        late[k] = late[k] + dt if over else 0.0
        model[k] = m + min(dt / taus[k], 1.0) * (u[k] - m)
    for k in range(5, 8):
        if late[k] >= detect_time - 1e-9:
            return 1
    for k in range(5):
        if late[k] >= detect_time - 1e-9:
            return 2 + k
    return 0


class FaultMonitor:
    """One agent's monitor; :meth:`check` once per cycle with the new measurements and the
    command sent in the previous cycle."""

    def __init__(self, settings: FaultDetection, dt: float) -> None:
        if not isinstance(settings, FaultDetection):
            raise ValueError(f"settings: expected a FaultDetection, got "
                             f"{type(settings).__name__}")
        self.settings = settings
        self.dt = float(dt)
        self.reset()

    def reset(self) -> None:
        s = self.settings
        self._thresholds = np.array([s.arm_threshold] * 5 + [s.base_threshold] * 2
                                    + [s.yaw_threshold])
        self._taus = np.array([s.arm_tau] * 5 + [s.base_tau] * 3)
        self._model = np.zeros(8)  # the slowest healthy servo's velocity, [qdot; v]
        self._late = np.zeros(8)  # seconds each residual has been above its threshold
        self._last_raw: np.ndarray | None = None
        self._same = 0
        self.residual = np.zeros(8)

    def check(self, qdot: np.ndarray, base_vel: np.ndarray, raw: np.ndarray,
              last_command: np.ndarray, arm_blocked: bool = False) -> str | None:
        """The fault seen this cycle (``"base"``, ``"arm joint <j>"``, ``"sensor"``) or None.
        ``last_command`` (8,): ``[qdot; v]`` sent in the previous cycle; ``arm_blocked``: the
        arm's joints are not expected to follow their commands this cycle, and are not checked
        (a joint on its end stop stops the other joints of an arm welded to the object too;
        eq. 20's internal-wrench requests push against the weld)."""
        s = self.settings
        if not s.enabled:
            return None
        if s.freeze_cycles:
            if self._last_raw is not None and np.array_equal(raw, self._last_raw):
                self._same += 1
            else:
                self._same = 0
            self._last_raw = raw
            if self._same >= s.freeze_cycles:
                return "sensor"
        code = _check(qdot, base_vel, last_command, self._model, self._late, self.residual,
                      self._thresholds, self._taus, self.dt, s.detect_time, bool(arm_blocked))
        if code == 1:
            return "base"
        if code >= 2:
            return f"arm joint {code - 2}"
        return None
