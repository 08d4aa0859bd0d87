"""Faults injected into an episode (``coop-env evaluate --fault SPEC``), and what the team did.

Spec grammar (times in seconds of simulated time, from the episode start):

- ``base-stall:AGENT@T``: from T on, that robot's base stops answering commands (its drives
  are commanded zero whatever the controller sends: the base brakes to a stop);
- ``arm-stall:AGENT:JOINT@T``: from T on, arm joint JOINT (0-4) of that robot holds still;
- ``link-down:AGENT@T[+D]``: from T (for D seconds, or for good) nothing that robot sends
  reaches anyone (the simulated channel drops its datagrams; policies with a channel only);
- ``sensor-freeze:AGENT@T[+D]``: from T (for D seconds, or for good) that robot's controller
  keeps receiving the observation of time T.

Expected behaviour (``docs/cooperation.md``, tested in ``tests/test_faults.py``): a fault that
outlasts the detection (the channel time-out, the fault monitor of
:mod:`controllers.cooperation.monitor`) stops the whole team, every robot commanding zero,
within a bounded time and without breaking a grasp; a shorter one is ridden through.

:class:`FaultInjector` applies the faults around ``policy.act`` and records the reaction:
the time the first agent stopped and the time every agent had stopped (commanding zero), the
time the object came to rest, and the peak internal force after the onset.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["FAULT_KINDS", "Fault", "FaultInjector", "parse_fault"]

FAULT_KINDS = ("base-stall", "arm-stall", "link-down", "sensor-freeze")
#: the object counts as at rest below these speeds [m/s, rad/s]
REST_SPEED = (0.01, 0.02)

#: a number of seconds: a "+" only as the sign of an exponent, so that "2e+0" is T, not T = "2e"
#: and D = 0 (the "+" before D is the separator)
_NUM = r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
_SPEC = re.compile(r"^(?P<kind>[a-z-]+):(?P<agent>[^:@]+)(?::(?P<joint>\d+))?"
                   rf"@(?P<t>{_NUM})(?:\+(?P<d>{_NUM}))?$")


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind`` (:data:`FAULT_KINDS`), ``agent``, ``time`` [s], ``duration`` [s]
    (None: for good), ``joint`` (arm-stall)."""

    kind: str
    agent: str
    time: float
    duration: float | None = None
    joint: int | None = None

    @property
    def spec(self) -> str:
        joint = "" if self.joint is None else f":{self.joint}"
        dur = "" if self.duration is None else f"+{self.duration:g}"
        return f"{self.kind}:{self.agent}{joint}@{self.time:g}{dur}"

    def active(self, t: float) -> bool:
        eps = 1e-9
        if t < self.time - eps:
            return False
        return self.duration is None or t < self.time + self.duration - eps


def parse_fault(spec: str, agents: Sequence[str]) -> Fault:
    """A :class:`Fault` from its spec (module docstring); ValueError naming what is wrong."""
    m = _SPEC.match(str(spec).strip())
    if m is None:
        raise ValueError(f"fault {spec!r}: expected KIND:AGENT@T, KIND:AGENT@T+D or "
                         f"arm-stall:AGENT:JOINT@T (kinds: {', '.join(FAULT_KINDS)})")
    kind, agent = m["kind"], m["agent"]
    if kind not in FAULT_KINDS:
        raise ValueError(f"fault {spec!r}: unknown kind {kind!r}; choose one of "
                         f"{', '.join(FAULT_KINDS)}")
    if agent not in agents:
        raise ValueError(f"fault {spec!r}: unknown agent {agent!r}; the agents are "
                         f"{', '.join(agents)}")
    t = float(m["t"])  # _NUM matched: a number
    d = None if m["d"] is None else float(m["d"])
    if not (math.isfinite(t) and t >= 0.0) or (d is not None and not (math.isfinite(d)
                                                                       and d > 0.0)):
        raise ValueError(f"fault {spec!r}: need T >= 0 and D > 0")
    joint = None
    if kind == "arm-stall":
        if m["joint"] is None:
            raise ValueError(f"fault {spec!r}: arm-stall needs a joint, arm-stall:AGENT:J@T")
        joint = int(m["joint"])
        if not 0 <= joint <= 4:
            raise ValueError(f"fault {spec!r}: joint must be 0..4, got {joint}")
        if d is not None:
            raise ValueError(f"fault {spec!r}: an arm stall lasts for good (no +D)")
    elif m["joint"] is not None:
        raise ValueError(f"fault {spec!r}: only arm-stall takes a joint")
    if kind == "base-stall" and d is not None:
        raise ValueError(f"fault {spec!r}: a base stall lasts for good (no +D)")
    return Fault(kind, agent, t, d, joint)


class FaultInjector:
    """Applies ``faults`` to one episode of ``policy`` (agents in team order) and records the
    team's reaction (:meth:`report`)."""

    def __init__(self, faults: Sequence[Fault], agents: Sequence[str], policy) -> None:
        self.faults = list(faults)
        self.agents = list(agents)
        self.policy = policy
        if any(f.kind == "link-down" for f in self.faults) and \
                getattr(policy, "channel", None) is None:
            raise ValueError("fault link-down: this policy has no channel (use a cooperative "
                             "policy: tpik, equal, leader-<agent>)")
        dt = getattr(policy, "dt", None)
        for f in self.faults:
            # a fault between two cycles was never seen by anybody, and reported as applied
            if dt and f.duration is not None and \
                    math.ceil((f.time - 1e-9) / dt) * dt >= f.time + f.duration - 1e-9:
                raise ValueError(f"fault {f.spec!r}: its {f.duration:g} s hold no control cycle "
                                 f"(one every {dt:g} s), so it would never act; make D longer")
        self._frozen: dict[str, np.ndarray] = {}
        self._link_down: set[str] = set()
        self.onset = min((f.time for f in self.faults), default=None)
        self.first_stop: float | None = None
        self.team_stop: float | None = None
        self.object_rest: float | None = None
        self.peak_internal = 0.0
        self.peak_grasp = 0.0

    # ------------------------------------------------------------------------- around act
    def observations(self, obs: Mapping[str, np.ndarray], t: float) -> dict:
        """What the controllers receive at time ``t`` (frozen sensors hold their value)."""
        out = dict(obs)
        # per robot, not per fault: with two freezes of one robot, the one not active
        # released the other's held observation every cycle, so neither froze anything
        freezes = [f for f in self.faults if f.kind == "sensor-freeze"]
        for agent in dict.fromkeys(f.agent for f in freezes):
            if any(f.active(t) for f in freezes if f.agent == agent):
                if agent not in self._frozen:
                    self._frozen[agent] = np.array(obs[agent], copy=True)
                out[agent] = self._frozen[agent]
            else:
                self._frozen.pop(agent, None)
        self._links(t)
        return out

    def _links(self, t: float) -> None:
        down = {f.agent for f in self.faults if f.kind == "link-down" and f.active(t)}
        if down != self._link_down:
            ch = self.policy.channel
            for a in down - self._link_down:
                ch.set_loss(1.0, sender=a)
            for a in self._link_down - down:
                ch.set_loss(ch.loss, sender=a)
            self._link_down = down

    def actions(self, actions: Mapping[str, np.ndarray], t: float) -> dict:
        """What the robots execute at time ``t`` (stalled drives are commanded zero)."""
        out = {}
        for a, cmd in actions.items():
            cmd = np.array(cmd, dtype=np.float64, copy=True)
            for f in self.faults:
                if f.agent != a or not f.active(t):
                    continue
                if f.kind == "base-stall":
                    cmd[5:8] = 0.0
                elif f.kind == "arm-stall":
                    cmd[f.joint] = 0.0
            out[a] = cmd
        return out

    def observe(self, t: float, commands: Mapping[str, np.ndarray],
                infos: Mapping[str, Mapping]) -> None:
        """After a cycle at time ``t``: the controllers' ``commands`` and the env's infos."""
        if self.onset is None or t < self.onset - 1e-9:
            return
        internal = max(float(infos[a]["internal_force"]) for a in self.agents)
        grasp = max(float(infos[a]["grasp_force"]) for a in self.agents)
        self.peak_internal = max(self.peak_internal, internal)
        self.peak_grasp = max(self.peak_grasp, grasp)
        # a cooperating agent also commands zero while it waits for its peers' first
        # datagrams (a fault at t = 0 over a delayed link): that is no stop, so its own
        # stopped flag must say so too (policies without cooperative agents: zero alone)
        stopped = {ag.name: ag.stopped for ag in getattr(self.policy, "cooperative_agents", ())}
        zero = [not np.any(commands[a]) and stopped.get(a, True) for a in self.agents]
        if self.first_stop is None and any(zero):
            self.first_stop = t
        if self.team_stop is None and all(zero):
            self.team_stop = t
        if self.team_stop is not None and self.object_rest is None:
            tw = np.asarray(infos[self.agents[0]]["object_twist"], dtype=np.float64)
            if np.linalg.norm(tw[:3]) < REST_SPEED[0] and np.linalg.norm(tw[3:]) < REST_SPEED[1]:
                self.object_rest = t

    def report(self) -> dict:
        """The faults and the reaction (times from the first onset, seconds; None: did not
        happen in the episode)."""
        def since(x):
            return None if x is None or self.onset is None else round(x - self.onset, 6)

        detected = {}
        for ag in getattr(self.policy, "cooperative_agents", []):
            if ag.fault is not None:
                detected[ag.name] = {"fault": ag.fault, "time_s": ag.fault_time}
            elif ag.record is not None and (ag.record.timed_out or ag.record.peer_stopped):
                detected[ag.name] = {"timed_out": list(ag.record.timed_out),
                                     "peer_stopped": list(ag.record.peer_stopped)}
        return {
            "faults": [f.spec for f in self.faults],
            "onset_s": self.onset,
            "first_stop_after_s": since(self.first_stop),
            "team_stop_after_s": since(self.team_stop),
            "object_rest_after_s": since(self.object_rest),
            "internal_force_max_after_N": self.peak_internal,
            "grasp_force_max_after_N": self.peak_grasp,
            "detected": detected,
        }
