"""One cooperating robot's controller (paper section 3.2, Algorithm 2), decentralized.

A :class:`CooperativeAgent` reads only its own observation and the datagrams it receives. A
control cycle has two phases::

    datagram = agent.send(obs, now)          # lines 1-5: own TPIK (Am), xdot_t,i, H_i -> out
    ydot = agent.act(obs, received, now)     # lines 6-13: in, fuse, project, TPIK (Ac)

``send`` parses the observation once (:class:`~controllers.cooperation.view.ObservationParser`),
solves the agent's own TPIK with action Am as if alone, and returns the
:class:`~controllers.cooperation.datagram.Datagram` to broadcast. ``act`` takes in what arrived
(any iterable of datagrams, e.g. ``Channel.receive`` or datagrams decoded from a socket), keeps
the latest one per peer, stops the cooperation for good on a peer's time-out or stop (section
4), and otherwise computes the weights (eq. 19), the fusion (eq. 17), the projection (eq. 18,
plus eq. 20's internal-wrench term when requested) and the coordinated TPIK (Algorithm 1 with
action Ac). ``act`` reuses ``send``'s solution when it is given the same observation object
(the normal cycle); given another one it solves phase 1 itself first.

What a receiver does with datagrams, as a UDP receiver with sequence numbers would: a datagram
from an agent outside the team, from itself, or older than (or as old as) the latest one held
from its sender is dropped and counted (:attr:`CooperativeAgent.dropped`). One exception: a
datagram that a later one overtook on the link (a jitter of more than a cycle reorders them)
still fills its cycle's place in the consistent fusion's history, if that cycle is not held and
the history has room for it (or it is newer than the oldest one kept); it is counted in
:attr:`CooperativeAgent.reordered` and never becomes the latest one.

Delay-consistent fusion (``config.fusion = "consistent"``, the default): every datagram
carries its sender's control-cycle stamp, and the agent keeps the last
:attr:`CooperativeAgent.history_length` cycles of its own and its peers' datagrams (and of its
own reference ``xbar_t``): :func:`history_cycles` of the link's latency and the time-out, at
least :data:`HISTORY`. It fuses (eqs.
17-19) and projects (eq. 18) the datagrams of the newest cycle it holds from every agent, its
own included, and holds that cooperative velocity. Property: two agents that fuse the same
cycle hold the same datagrams for it, so they compute bitwise the same ``xtilde`` (and arm
agreement twist), whatever each one's delays and losses, instead of each mixing its own fresh
velocity with its peers' stale ones. On an ideal channel the newest common cycle is the
current one and nothing changes; with a delay d the whole team reacts d later (the fused
cycle's age is in :attr:`AgentRecord.fusion_age`). With ``config.base_prediction`` (the
default) the arm agreement uses the fused arm constraints with their offsets predicted over that
age from what each sender sent, its last base set-point and its base's response
(:attr:`CooperativeAgent.base_model`, :mod:`~controllers.cooperation.base_response`): the same
in every agent that fuses the cycle at the same cycle count. Held datagrams of no common cycle
(cycle stamps that do not line up): the latest of each agent, counted in
:attr:`CooperativeAgent.fusion_fallbacks`. ``"latest"`` is the paper's rule as stated: the
agent's own current datagram with the latest one of each peer.

Safe stop: before the agent has heard from every peer, and for good once any peer has been
silent for longer than the time-out (the agent's own clock: since the latest datagram from that
peer arrived, or since :meth:`CooperativeAgent.reset`) or announced its stop, or once the
agent's own fault monitor sees a base or arm joint not answering its commands or a frozen
sensor (:mod:`~controllers.cooperation.monitor`), :meth:`act` returns zero velocities;
:attr:`CooperativeAgent.record` says why. With ``config.stop_ramp`` > 0 (the graceful stop) a
stop on a time-out or a peer's stop is not immediate: for ``stop_ramp`` seconds from its own
stop the agent keeps tracking, through the coordinated TPIK (Ac, safety tasks active), the
cooperative velocity and arm agreement twist it tracked last, scaled down linearly to zero, and
then returns zeros for good; agents that fused the same last cycle decay the same velocity. A
stop on a robot's fault (the agent's own monitor, or a peer whose datagram says ``fault_stop``)
is immediate, and cuts a ramp in progress.

The robot's kinematic layer is injected (``tpik``): an object with ``observe(view)``,
``solve_am() -> ydot``, ``tool_jacobian``, ``solve_ac(xtilde, xtilde_arm=None[,
base_velocity]) -> ydot`` (the third argument only with ``config.base_lead``),
``activations()``, ``joint_limit_margin()``, ``joint_limit_activations()``,
``joints_at_limit(q)``, ``state.mu`` and ``reset()``
(:class:`controllers.youbot.CooperativeYouBotTPIK`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from controllers.cooperation import _core
from controllers.cooperation._core import WEIGHTINGS, CooperativeStep
from controllers.cooperation.base_response import BaseResponseEstimator, predict_offset
from controllers.cooperation.config import DEFAULT_CONFIG, ControllerConfig
from controllers.cooperation.datagram import Datagram
from controllers.cooperation.force import ForceRegulator
from controllers.cooperation.monitor import FaultMonitor
from controllers.cooperation.view import AgentObservation, ObservationParser

__all__ = ["HISTORY", "HOLD_BAND", "AgentRecord", "CooperativeAgent", "JointHold",
           "history_cycles", "solve_alone"]

#: Largest |q_ref - q| [rad] kept by the joint-position hold (anti wind-up).
HOLD_BAND = 0.05
#: The fewest control cycles of datagrams each agent keeps for the delay-consistent fusion
#: (:func:`history_cycles` adds what a longer latency or time-out needs).
HISTORY = 64
# Two times closer than this (s) are the same instant: control times are sums of float cycles.
_TIME_EPS = 1e-9
_N_ARM = 5


@dataclass(slots=True)
class AgentRecord:
    """What one agent computed in its last cycle (the policy's diagnostics read it)."""

    time: float
    view: AgentObservation
    ydot_noncoop: np.ndarray  # (8,) the Am solution (line 2)
    tool_jacobian: np.ndarray  # (6, 8) J_t,i, prolonged to the object frame
    xdot_noncoop: np.ndarray  # (6,) J_t,i ydot_i (eq. 16)
    activations: tuple[float, float, float]  # manipulability, obstacle, joint limits
    manipulability: float
    joint_limit_margin: float
    command: np.ndarray = field(default_factory=lambda: np.zeros(8))  # kinematic layer's
    cooperating: bool = False
    stopped: bool = False
    timed_out: tuple[str, ...] = ()
    peer_stopped: tuple[str, ...] = ()
    waiting_for: tuple[str, ...] = ()
    xdot_team: np.ndarray | None = None  # (N, 6) the fused agents' xdot, team order
    step: CooperativeStep | None = None
    xdot_arm: np.ndarray | None = None  # (6,) the arm agreement's twist (TPIK 2), if any
    fusion_cycle: int | None = None  # the cycle fused by the consistent fusion (None: latest)
    fusion_age: int = 0  # cycles between this one and the oldest datagram fused
    fault: str | None = None  # what this agent's fault monitor saw (it then stopped)


def history_cycles(latency: float, timeout: float, dt: float) -> int:
    """The control cycles of datagrams an agent keeps so that the delay-consistent fusion finds
    a common cycle over a link whose datagrams arrive at most ``latency`` [s] after they were
    sent (delay + jitter): the cycles in flight, plus the run of lost datagrams the time-out
    ``timeout`` [s] lets the team cooperate through (:data:`HISTORY` of them when it never
    times out), at least :data:`HISTORY`. A shorter history loses the common cycle: the agents
    fall back to the latest datagrams every cycle, mix their own fresh velocity with their
    peers' stale ones, and load the grasp until a joint stalls."""
    latency, timeout, dt = float(latency), float(timeout), float(dt)
    if not (math.isfinite(latency) and latency >= 0.0):
        raise ValueError(f"latency: must be finite and >= 0, got {latency}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt: must be > 0, got {dt}")
    in_flight = math.ceil(latency / dt - _TIME_EPS)  # the channel rounds up to whole cycles
    silence = math.ceil(timeout / dt - _TIME_EPS) if math.isfinite(timeout) else HISTORY
    return max(HISTORY, in_flight + 1 + silence)


#: No joint-stop rows (an agent with no joint near its stop sends None).
_NO_ROWS = (np.zeros((0, 6)), np.zeros(0))


def solve_alone(now: float, view: AgentObservation, tpik) -> tuple[AgentRecord, np.ndarray]:
    """Lines 2-3 of Algorithm 2, shared by every policy: the agent's own TPIK with action Am
    and what it implies; returns the cycle's record and ``J_t,i``."""
    tpik.observe(view)
    ydot = tpik.solve_am()
    J = tpik.tool_jacobian.copy()
    rec = AgentRecord(now, view, ydot, J, J @ ydot, tpik.activations(), float(tpik.state.mu),
                      tpik.joint_limit_margin())
    return rec, J


class JointHold:
    """The optional arm joint-position hold below the kinematic layer (a stand-in for a real
    arm's joint position servo): it integrates the arm command into ``q_ref`` and adds
    ``gain (q_ref - q)``, with ``|q_ref - q| <= HOLD_BAND`` (anti wind-up). ``gain = 0``: off."""

    def __init__(self, gain: float, dt: float) -> None:
        self.gain, self.dt = float(gain), float(dt)
        self.reset()

    def reset(self) -> None:
        self._q_ref: np.ndarray | None = None

    def __call__(self, ydot: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The command to send for the kinematic layer's ``ydot`` at arm joints ``q``."""
        if self.gain == 0.0:
            return ydot.copy()
        if self._q_ref is None:
            self._q_ref = q.copy()
        np.clip(self._q_ref, q - HOLD_BAND, q + HOLD_BAND, out=self._q_ref)
        out = ydot.copy()
        out[:_N_ARM] += self.gain * (self._q_ref - q)
        self._q_ref += ydot[:_N_ARM] * self.dt
        return out


class CooperativeAgent:
    """The cooperative coordination policy of one agent (Algorithm 2), N >= 2 agents.

    Args:
        name: this agent's name, one of ``team``.
        team: every agent's name, in the one order all agents fuse in (``possible_agents``).
        tpik: the robot's kinematic layer (module docstring).
        obs_index: the environment's observation layout (``env.unwrapped.obs_index``).
        config: :class:`~controllers.cooperation.config.ControllerConfig` (mu0, time-out, arm
            agreement, eq. 20 request, joint hold).
        weighting: ``"paper"`` (eq. 19), ``"equal"`` or ``"leader"`` (``leader`` imposes its
            velocity).
        dt: the control period [s] (the joint hold integrates with it).
        latency: the most [s] a datagram takes to arrive (delay + jitter), which sizes the
            history of the delay-consistent fusion (:func:`history_cycles`); settable between
            episodes (:attr:`latency`).
    """

    def __init__(self, name: str, team: Sequence[str], tpik, obs_index: Mapping[str, slice],
                 *, config: ControllerConfig = DEFAULT_CONFIG, weighting: str = "paper",
                 leader: str | None = None, dt: float = 0.01, latency: float = 0.0) -> None:
        team = [str(a) for a in team]
        if len(team) < 2 or len(set(team)) != len(team):
            raise ValueError(f"team: at least 2 distinct agent names, got {team}")
        if name not in team:
            raise ValueError(f"name: {name!r} is not one of the team {team}")
        if weighting not in WEIGHTINGS:
            raise ValueError(f"weighting: expected one of {WEIGHTINGS}, got {weighting!r}")
        if not isinstance(config, ControllerConfig):
            raise ValueError(f"config: expected a ControllerConfig, got {type(config).__name__}")
        self.name = name
        self.team = tuple(team)
        self.index = team.index(name)
        self.peers = tuple(a for a in team if a != name)
        self.tpik = tpik
        self.parser = ObservationParser(obs_index)
        self.config = config
        self.weighting = weighting
        self._mode = WEIGHTINGS.index(weighting)
        self._leader = 0
        if weighting == "leader":
            if leader not in team:
                raise ValueError(f"leader: expected one of {team}, got {leader!r}")
            self._leader = team.index(leader)
        self.dt = float(dt)
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt: must be > 0, got {dt}")
        self.latency = latency
        self.correction = 0.0
        self.hold = JointHold(config.hold_gain, self.dt)
        self.regulator = ForceRegulator(config.force_regulation, self.dt)
        self.monitor = FaultMonitor(config.fault_detection, self.dt)
        self.base_model = BaseResponseEstimator()
        self.reset()

    @property
    def latency(self) -> float:
        """The link latency [s] the history is sized for; setting it (between episodes) resizes
        :attr:`history_length`."""
        return self._latency

    @latency.setter
    def latency(self, value: float) -> None:
        self.history_length = history_cycles(value, self.config.timeout, self.dt)
        self._latency = float(value)

    # ------------------------------------------------------------------------- episode
    def reset(self, now: float = 0.0) -> None:
        """Start an episode at time ``now``: cooperating again, no peer heard, counters at zero.
        The log-correction is kept (set it again)."""
        self.stopped = False
        self.latest: dict[str, Datagram] = {}
        self.arrival: dict[str, float] = {}
        self.dropped = {"foreign": 0, "own": 0, "stale": 0}
        self.reordered = 0  # overtaken datagrams kept for the consistent fusion's history
        self._t0 = float(now)
        self._seq = 0
        self._cycle = 0
        self._own: tuple[object, AgentRecord, Datagram] | None = None
        # cycle -> datagram per agent (own included), and cycle -> own xbar_t, oldest first
        self.history: dict[str, dict[int, Datagram]] = {a: {} for a in self.team}
        self._xref_history: dict[int, np.ndarray] = {}
        self.fusion_fallbacks = 0
        self.hold.reset()
        self.regulator.reset()
        self.monitor.reset()
        self.base_model.reset()
        self.fault: str | None = None  # what the monitor saw, once it stopped the agent
        self.fault_time: float | None = None
        # stopped because a robot failed (own monitor, or a peer's fault_stop): no ramp
        self.fault_stop = False
        # config.stop_ramp: (reference, arm reference) tracked last, ramped down after a stop
        self._ramp: tuple[np.ndarray, np.ndarray | None] | None = None
        # why and when the agent stopped cooperating, first cause only: "fault: <what the
        # monitor saw>", "timeout: <peers>" or "peer stopped: <peers>" (None: it cooperates)
        self.stop_cause: str | None = None
        self.stop_time: float | None = None
        self._last_command = np.zeros(8)
        self._last_reference: np.ndarray | None = None  # what TPIK 2's top task last tracked
        self.record: AgentRecord | None = None
        self.tpik.reset()

    def set_correction(self, c: float) -> None:
        """This agent's log-correction of its own weight, ``mu_i exp(c)`` (eq. 19); it travels
        in the agent's datagrams, so every agent weights it the same way."""
        c = float(c)
        if not np.isfinite(c):
            raise ValueError(f"c: must be finite, got {c}")
        self.correction = c

    @staticmethod
    def _squeeze_axis(view) -> np.ndarray | None:
        """The horizontal unit vector from this agent's grasp to the object's centre, or None
        for a grasp over the centre."""
        d = view.object_pos - view.grasp_point()
        d[2] = 0.0
        n = float(np.sqrt(d @ d))
        return d / n if n > 1e-6 else None

    # ------------------------------------------------------------------------- phase 1
    def send(self, obs, now: float) -> Datagram:
        """Lines 1-5: the agent's own TPIK (Am), ``xdot_t,i = J_t,i ydot_i`` (eq. 16), ``H_i``
        (eq. 9), the eq. 20 request and the arm constraint; returns the datagram to send."""
        view = self.parser.parse(obs, self.name)
        # the arm's joints cannot be checked while a joint is on its end stop, nor while the
        # team requests internal wrenches (eq. 20 pushes the welded arms without moving them)
        arm_blocked = bool(np.any(self.tpik.joints_at_limit(view.q))) or \
            self.config.squeeze != 0.0 or bool(np.any(self.regulator.request))
        fault = self.monitor.check(view.qdot, view.base_vel, view.raw, self._last_command,
                                   arm_blocked)
        # a fault stops a cooperating agent, and cuts a graceful stop in progress
        if fault is not None and not self.fault_stop and \
                (not self.stopped or self._ramp is not None):
            if not self.stopped:
                self.stop_cause, self.stop_time = f"fault: {fault}", float(now)
            self.stopped = True  # for good, as on a time-out; the datagram below says so
            self.fault_stop, self._ramp = True, None
            if self.fault is None:
                self.fault, self.fault_time = fault, float(now)
        rec, J = solve_alone(float(now), view, self.tpik)
        cfg = self.config
        xw = self.regulator.request.copy()  # from the last fused cycle's sensor readings
        if cfg.squeeze != 0.0:
            d = view.object_pos - view.grasp_point()
            n = np.linalg.norm(d)
            if n > 1e-9:  # a grasp at the object centre has no squeeze direction
                xw[:3] += cfg.squeeze * d / n
        v_arm = self._arm_base_velocity(view)
        arm = _core.arm_constraint(J, v_arm) if cfg.arm_agreement else None
        damping = None
        if cfg.shared_damping:
            damping = _core.arm_damping(J, v_arm, cfg.tpik2.lam, cfg.tpik2.theta,
                                        self.tpik.joint_limit_activations())
        elif arm is not None and cfg.joint_stop_cost > 0.0:
            # None unless a joint is in its last stretch (the common case, said cheaply)
            damping = _core.arm_joint_stop_rows(J, v_arm, self.tpik.joint_limit_activations(),
                                                view.q, self.tpik.joint_lower,
                                                self.tpik.joint_upper, cfg.joint_stop_cost,
                                                cfg.joint_stop_time)
        response = None
        if cfg.base_prediction and arm is not None:
            # the set-point sent last cycle is what the base has been answering to since
            u = self._last_command[_N_ARM:]
            L = self.base_model.update(view.base_vel, u)
            response = (arm[0] @ (J[:, _N_ARM:] @ u), L)
        c = self.correction
        if cfg.safety_weight > 0.0:
            # the agent whose obstacle task is active weighs more in every agent's fusion
            # (eq. 19's mu_i exp(c_i)); it travels in this datagram, so the agents that fuse
            # this cycle use the same weights
            c += cfg.safety_weight * float(self.tpik.activations()[1])
        self._seq += 1
        self._cycle += 1
        dg = Datagram(self.name, self._seq, self._cycle, float(now), rec.xdot_noncoop,
                      _core.motion_space(J), c, xw, not self.stopped, arm,
                      view.wrist_wrench_world(), damping, response, self.fault_stop)
        self._own = (obs, rec, dg)
        self._remember(self.name, dg)
        self._xref_history[dg.cycle] = view.xdot_ref
        if len(self._xref_history) > self.history_length:
            del self._xref_history[next(iter(self._xref_history))]
        return dg

    def _remember(self, agent: str, dg: Datagram) -> None:
        h = self.history[agent]
        h[dg.cycle] = dg
        if len(h) > self.history_length:
            del h[min(h)]

    # ------------------------------------------------------------------------- phase 2
    def receive(self, received: Iterable[Datagram], now: float) -> None:
        """Take in datagrams (in arrival order): keep the newest per peer, drop and count the
        others (foreign sender, own, stale)."""
        for dg in received:
            s = dg.sender
            if s == self.name:
                self.dropped["own"] += 1
            elif s not in self.peers:
                self.dropped["foreign"] += 1
            elif s in self.latest and dg.seq <= self.latest[s].seq:
                # overtaken on the link (jitter larger than a cycle reorders datagrams): not
                # the latest, but the consistent fusion still needs its cycle, which would
                # otherwise stay a hole in the history and push the fused cycle back
                h = self.history[s]
                if self.config.fusion == "consistent" and dg.cycle not in h and \
                        (len(h) < self.history_length or dg.cycle > min(h)):
                    self._remember(s, dg)
                    self.reordered += 1
                else:
                    self.dropped["stale"] += 1
            else:
                self.latest[s] = dg
                self.arrival[s] = now
                self._remember(s, dg)

    def _fusion_set(self, own: Datagram, rec: AgentRecord) -> tuple[list[Datagram], np.ndarray]:
        """The datagrams to fuse, in team order, and the reference ``xbar_t`` to weigh them
        with (module docstring: delay-consistent fusion)."""
        latest = self.latest
        if self.config.fusion == "consistent":
            hist = self.history
            peers = [hist[p] for p in self.peers]
            for c in reversed(hist[self.name]):  # own cycles, newest first
                if all(c in h for h in peers):
                    rec.fusion_cycle, rec.fusion_age = c, own.cycle - c
                    return [hist[a][c] for a in self.team], self._xref_history[c]
            self.fusion_fallbacks += 1  # e.g. the first cycles over a lossy link
        team = [own if i == self.index else latest[a] for i, a in enumerate(self.team)]
        rec.fusion_age = max(0, own.cycle - min(dg.cycle for dg in team))
        return team, rec.view.xdot_ref

    def _arm_base_velocity(self, view: AgentObservation) -> np.ndarray:
        """The base velocity the arm compensates this cycle: the measured one, or with
        ``config.base_lead`` the one expected over the cycle, the base catching up with the
        set-point sent last cycle (the same in ``send`` and ``act``: the command changes only
        at the end of ``act``)."""
        lead = self.config.base_lead
        v = view.base_vel
        return v if lead == 0.0 else v + lead * (self._last_command[_N_ARM:] - v)

    def _solve_ac(self, view: AgentObservation, ref: np.ndarray,
                  ref_arm: np.ndarray | None) -> np.ndarray:
        """Algorithm 1 with action Ac; the arm against :meth:`_arm_base_velocity` (the
        kinematic layer's own measured one when ``config.base_lead`` is 0)."""
        if self.config.base_lead == 0.0:
            return self.tpik.solve_ac(ref, ref_arm)
        return self.tpik.solve_ac(ref, ref_arm, self._arm_base_velocity(view))

    def _limit_step(self, step: CooperativeStep, ref: np.ndarray, age: int
                    ) -> tuple[CooperativeStep, np.ndarray]:
        """``config.fusion_step_limit``: while the fused cycle is ``age`` > 0 cycles old, the
        reference's change from the last cycle's is scaled down, direction kept, so that its
        linear part moves by at most the linear limit and its angular part by at most the
        angular one (a zero limit: that part is free), and the cooperative velocity (which the
        arm agreement starts from) moves with it; the step as computed otherwise. Returns the
        step the agent used (the diagnostics read it) and its reference."""
        lin, ang = self.config.fusion_step_limit
        if lin == 0.0 and ang == 0.0:  # off (the default): nothing to keep or change
            return step, ref
        prev = self._last_reference
        if age > 0 and prev is not None:
            d = ref - prev
            scale = 1.0
            for part, limit in ((d[:3], lin), (d[3:], ang)):
                n = float(np.sqrt(part @ part))
                if limit > 0.0 and n > limit:
                    scale = min(scale, limit / n)
            if scale < 1.0:
                limited = prev + scale * d
                refs = step.references.copy()
                refs[self.index] = limited
                # the identity fast path's xtilde is the reference itself: keep it exact
                xtilde = limited.copy() if np.array_equal(step.xtilde, ref) else \
                    step.xtilde + (limited - ref)
                step = step._replace(xtilde=xtilde, references=refs)
                ref = limited
        self._last_reference = ref.copy()
        return step, ref

    def _ramp_down(self, view: AgentObservation, now: float) -> np.ndarray | None:
        """The graceful stop (``config.stop_ramp``): Ac tracking the last tracked reference
        and arm reference scaled by ``1 - (now - stop_time) / stop_ramp``; None (and the ramp
        dropped) once the scale reaches zero."""
        scale = 1.0 - (now - self.stop_time) / self.config.stop_ramp
        if scale <= _TIME_EPS:
            self._ramp = None
            return None
        ref, ref_arm = self._ramp
        return self._solve_ac(view, scale * ref, None if ref_arm is None else scale * ref_arm)

    def act(self, obs, received: Iterable[Datagram] | Mapping[str, Datagram],
            now: float) -> np.ndarray:
        """Lines 6-13: receive, fuse (eqs. 17, 19), project (eq. 18, + eq. 20), coordinated
        TPIK (Ac). Returns the control vector ``ydot`` (8,), zeros while waiting or after a
        stop."""
        now = float(now)
        if self._own is None or self._own[0] is not obs:
            self.send(obs, now)
        _, rec, own = self._own
        self._own = None
        if isinstance(received, Mapping):
            received = received.values()
        self.receive(received, now)
        timeout = self.config.timeout
        lost = tuple(p for p in self.peers
                     if now - self.arrival.get(p, self._t0) > timeout + _TIME_EPS)
        peer_stopped = tuple(p for p in self.peers
                             if p in self.latest and not self.latest[p].cooperating)
        if (lost or peer_stopped) and not self.stopped:
            self.stopped = True  # the paper stops the cooperation; it does not resume
            self.stop_cause = f"timeout: {', '.join(lost)}" if lost else \
                f"peer stopped: {', '.join(peer_stopped)}"
            self.stop_time = now
        if not self.fault_stop and any(self.latest[p].fault_stop for p in peer_stopped):
            self.fault_stop, self._ramp = True, None  # a robot failed: stop at once
        missing = tuple(p for p in self.peers if p not in self.latest)
        rec.stopped = self.stopped
        rec.fault = self.fault
        rec.timed_out, rec.peer_stopped, rec.waiting_for = lost, peer_stopped, missing
        if self.stopped and self._ramp is not None:
            ydot = self._ramp_down(rec.view, now)
            if ydot is not None:
                return self._command(rec, ydot)
        if self.stopped or missing:
            self.record = rec
            self._last_command = np.zeros(8)
            self._last_reference = None
            return np.zeros(8)
        team, xref = self._fusion_set(own, rec)
        n = len(team)
        if self.config.force_regulation.enabled:
            W = None if any(dg.wrench is None for dg in team) else \
                np.array([dg.wrench for dg in team])
            # goes out in the next datagram; the gain knows how old the readings are, the
            # integral which fused cycle they are from (without a sensor, neither is needed)
            if W is None:
                self.regulator.update(None, self.index, rec.fusion_age)
            else:
                fr = self.config.force_regulation
                axis = self._squeeze_axis(rec.view) if fr.integral_gain > 0.0 and \
                    fr.integral_directions == "squeeze" else None
                self.regulator.update(W, self.index, rec.fusion_age,
                                      tuple(dg.cycle for dg in team), axis)
        X = np.empty((n, 6))
        c = np.empty(n)
        for i, dg in enumerate(team):
            X[i] = dg.xdot
            c[i] = dg.log_correction
        identity = all(dg.motion_space_is_identity for dg in team)
        xw = None
        if any(dg.has_wrench_request for dg in team):
            xw = np.array([dg.wrench_request for dg in team])
        view = rec.view
        mu0 = self.config.mu0
        if identity and xw is None:  # the common case: eq. 18 returns the fused twist itself
            e, mu, xhat = _core.fuse_and_weigh(xref, X, self._mode, mu0, self._leader, c)
            refs = np.empty((n, 6))
            refs[:] = xhat
            step = CooperativeStep(e, mu, xhat, xhat.copy(), refs)
        else:
            step = _core.cooperative_step(xref, X, [dg.motion_space for dg in team],
                                          self._mode, mu0, self._leader, c, xw)
        ref = step.references[self.index]
        step, ref = self._limit_step(step, ref, rec.fusion_age)
        rec.cooperating, rec.xdot_team, rec.step = True, X, step
        arms = [dg.arm_constraint for dg in team]
        if self.config.base_prediction and any(dg.cycle != own.cycle for dg in team) and \
                all(dg.base_response is not None for dg in team):
            # every arm's offset as its base will have moved by now (base_response): the
            # fused cycle's data and its age alone, the same in every agent of that cycle (at
            # age 0, every cycle of an ideal channel, the offsets are the sent ones)
            arms = [(dg.arm_constraint[0],
                     predict_offset(dg.arm_constraint[1], dg.base_response[0],
                                    dg.base_response[1], own.cycle - dg.cycle))
                    for dg in team]
        if self.config.arm_agreement and all(arm is not None for arm in arms):
            # the same correction in every agent (same data, same order): eq. 7 holds for the
            # twists the arms command against their bases' velocities (measured, or with
            # config.base_lead the expected ones). Shared damping needs every agent's rows; a
            # team configured differently (a peer without them) falls back to the plain
            # agreement. Joint-stop rows come only from agents with a joint near its stop (the
            # team shares one configuration); their offsets are the sent ones (the base
            # prediction moves only the arm constraints')
            damping = [dg.arm_damping for dg in team]
            if self.config.shared_damping and all(d is not None for d in damping):
                rec.xdot_arm = _core.agree_damped(step.xtilde, arms, damping)
            elif self.config.joint_stop_cost > 0.0 and not self.config.shared_damping and \
                    any(d is not None for d in damping):
                rec.xdot_arm = _core.agree_joint_stops(
                    step.xtilde, arms, [_NO_ROWS if d is None else d for d in damping])
            else:
                rec.xdot_arm = _core.agree(step.xtilde, arms)
            ref_arm = ref + (rec.xdot_arm - step.xtilde)
        else:
            ref_arm = None
        ydot = self._solve_ac(view, ref, ref_arm)
        if self.config.stop_ramp > 0.0:  # what a graceful stop would ramp down
            self._ramp = (ref.copy(), None if ref_arm is None else ref_arm.copy())
        return self._command(rec, ydot)

    def _command(self, rec: AgentRecord, ydot: np.ndarray) -> np.ndarray:
        """Record ``ydot`` (the Ac solution) and return it held against the joint limits, as
        the command of this cycle."""
        rec.command = ydot
        self.record = rec
        cmd = self.hold(ydot, rec.view.q)
        self._last_command = cmd
        return cmd

