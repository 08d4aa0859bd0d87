"""Decentralized cooperative policy (paper section 3.2, Algorithm 2) and the scripted policy.

One :class:`CooperativeAgent` per robot. It reads only its own observation and what arrives over
the :class:`controllers.channel.Channel`. The kinematic work is injected as two callables (or an
:class:`controllers.coordination.AgentTPIK`, which provides both):

- ``noncoop(obs) -> (ydot, tool_jacobian)``: the agent's TPIK with action Am, as if alone
  (Algorithm 2 line 2), and its 6x8 tool Jacobian prolonged to the object frame (section 3.1);
- ``coop(obs, xtilde) -> ydot``: the coordinated TPIK (Algorithm 1) with action Ac, i.e. the
  constrained tool-velocity tracking of ``xtilde`` on top (line 12).

A control cycle has two phases, run for all agents in turn (the environment's step is the
barrier between cycles)::

    for agent in agents: agent.communicate(obs[agent.name], now)   # lines 1-5: solve Am, send
    actions = {a.name: a.act(now) for a in agents}                  # lines 6-13: receive, fuse

Payload of a datagram: ``(xdot_t,i, H_i, c_i, xw_i, cooperating_i, full_i, arm_i)``: the
paper's pair, the agent's own log-correction of its weight (so that every agent weights agent i
with the same ``mu_i exp(c_i)``, eq. 19, without a central coordinator), its internal-wrench
request ``xw_i`` of eq. 20 (every agent needs all of them to project onto ``Span(H C^# C)``),
whether it still cooperates (a stop propagates: an agent that hears a peer has stopped stops
too, so a one-sided radio failure does not leave one robot pulling the object alone), whether
``H_i = I`` (skips the projection), and, with the arm agreement (``arm_agreement``, on by
default), the constraint ``(N_i, c_i)`` that the tool twists of its arm satisfy against its
base's measured velocity (``None`` without it).

Arm agreement (Algorithm 1 across agents): Algorithm 1 solves each arm against its base's
*measured* velocity, and a 5-joint arm spans only a 5-D subspace of twists, so while the bases
lag their set-points (start-up, steps of the reference, fast changes of the cooperative
velocity) each arm's best effort at ``xtilde`` differs from the others' and the agents command
different tool twists (eq. 7 broken). With the agreement every agent drives its base (TPIK 1)
with ``xtilde`` as in the paper and its arm (TPIK 2) with the twist closest to ``xtilde`` that
every arm can produce now (:func:`controllers.cooperation.agree_on_arm_motion`); once the bases
track, the two coincide.

Safe stop: before an agent has heard from every other agent, and for good once any of them has
been silent for longer than the channel's time-out (section 4) or announced its stop,
:meth:`CooperativeAgent.act` returns zero velocities; ``info`` says why.

:class:`ScriptedPolicy` drives the ``coop_env`` ParallelEnv with one agent per robot plus the two
reference policies ``noncoop`` and ``centralized`` (module ``docs/architecture.md``: this
module never imports the environment, it reads ``env.unwrapped.obs_index``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from controllers.channel import Channel
from controllers.cooperation import (
    _EYE6,
    CooperativeStep,
    _agree_unchecked,
    _arm_constraint_unchecked,
    _clearly_full_rank,
    _is_identity,
    cooperative_step,
    motion_space,
    tool_velocity_mismatch,
)

__all__ = [
    "CooperativeAgent",
    "CycleDiagnostics",
    "POLICIES",
    "ScriptedPolicy",
    "DEFAULT_MU0",
    "DEFAULT_TIMEOUT",
    "DEFAULT_THETA",
    "OBS_XDOT_REF",
    "grasp_point_world",
]

#: Slice of ``xdot_ref`` in an agent's observation (docs/architecture.md).
OBS_XDOT_REF = slice(30, 36)

#: eq. 19's mu0 [m/s]: the weight floor. Small against the tracking errors that matter (a few
#: cm/s when a safety task takes over), so the agent in trouble clearly dominates the fusion.
DEFAULT_MU0 = 0.01
#: Channel time-out [s]: 20 cycles at 100 Hz (the paper stops the cooperation on a time-out).
DEFAULT_TIMEOUT = 0.2
#: Solver theta of the Am TPIK and of TPIK 1 of Algorithm 1 (the solver's default). Measured
#: on the default scenarios (2 agents, seed 0): theta = 1e-4 everywhere makes youbot_b's TPIK 1
#: chatter near its singularity in the teleop tilt (base set-point flipping +-1 m/s between
#: cycles, joint rates +-6 rad/s, grasp forces 80 N), while 1e-2 is smooth.
DEFAULT_THETA = 1e-2
#: Solver theta of TPIK 2 of Algorithm 1 only (the vehicle constrained velocity on top, the arm
#: alone against the measured base; None: ``theta``). theta acts on the squared singular values
#: of the arm alone (~0.1 m/rad), so with 1e-2 TPIK 2 damps the tool level and its arm part does
#: not reproduce TPIK 1 even when the base does exactly v1. Measured (teleop / obstacle, mean
#: tool-velocity mismatch, largest internal force): theta2 = 1e-2: 0.011 / 0.006 m/s,
#: 2.8 / 2.7 N; 1e-3: 0.010 / 0.005 m/s, 2.9 / 3.0 N (median mismatch halved in teleop, 0.013 ->
#: 0.0066); 1e-4: 0.007 / 0.003 m/s but 10.6 / 3.0 N, and youbot_b's manipulability activation
#: reaches 0.997. 1e-3 keeps the forces and b off the singularity and agrees better.
DEFAULT_THETA2: float | None = 1e-3
#: Gain [1/s] of the optional arm joint-position hold: the env's arm is velocity-servoed and
#: sags ~1 cm/s at zero command (the real YouBot arm is position-controlled); with a gain > 0
#: every agent integrates its own arm command into a joint reference and adds
#: ``k (q_ref - q)`` (a stand-in for the real arm's joint position servo, below the kinematic
#: layer). Measured, teleop with a zero reference: the object sinks 3.5 mm/s without the hold,
#: 1.0 mm/s with k = 2; but each arm then holds its own integrated reference against the weld
#: and the internal force rises (largest, 2 agents seed 0: teleop 2.9 -> 4.5 N, obstacle 3.0 ->
#: 4.8 N). Off by default: the object-level loop is closed by the operator (teleop) or the
#: position loop (obstacle), as in the paper.
DEFAULT_HOLD_GAIN = 0.0
#: Largest |q_ref - q| [rad] kept by the hold (anti wind-up when the arm cannot follow).
HOLD_BAND = 0.05
#: Arm agreement (``CooperativeAgent(arm_agreement=...)``): Algorithm 1 across agents. On by
#: default: measured (2 agents, seed 0, largest tool-velocity mismatch), obstacle 0.224 -> 0.040
#: m/s, teleop 0.112 -> 0.053, with the same success, time, clearance and internal force; what
#: is left is TPIK 2's regularization (the agreed twist is exactly feasible for every arm).
#: False runs Algorithm 2 exactly as the paper states it.
DEFAULT_ARM_AGREEMENT = True

POLICIES = ("tpik", "paper", "equal", "leader-<agent>", "noncoop", "centralized")

NoncoopSolver = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
CoopSolver = Callable[[np.ndarray, np.ndarray], np.ndarray]

_N_ARM = 5


def _quat_to_rot(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def grasp_point_world(obs: np.ndarray, obs_index: Mapping[str, slice]) -> np.ndarray:
    """World position of this agent's ``tool`` site (its grasp point) from its observation:
    ``R_world_tool = R_world_object R_tool_object^T``, ``p_tool = p_o - R_world_tool p_o^tool``."""
    R_wo = _quat_to_rot(obs[obs_index["object_quat"]])
    R_to = _quat_to_rot(obs[obs_index["grasp_quat"]])
    R_wt = R_wo @ R_to.T
    return obs[obs_index["object_pos"]] - R_wt @ obs[obs_index["grasp_pos"]]


class CooperativeAgent:
    """The cooperative coordination policy of one agent (Algorithm 2), N >= 2 agents.

    Args:
        name: this agent's name (one of ``channel.agents``; their order is the agent order).
        channel: the shared channel (each agent only sends and receives under its own name).
        noncoop, coop: the injected TPIK solvers (module docstring); taken from ``tpik`` when
            that is given.
        tpik: an :class:`controllers.coordination.AgentTPIK` (gives diagnostics too).
        weighting: ``"paper"``, ``"equal"`` or ``"leader"`` (see ``cooperative_step``).
        mu0: eq. 19's ``mu0 > 0``. leader: the leader's name for ``weighting="leader"``.
        squeeze: eq. 20 request speed [m/s]: > 0 squeezes the object (``xw_i`` from this
            grasp toward the object centre), < 0 stretches it, 0 (default) no request.
        obs_index: ``env.unwrapped.obs_index``.
        hold_gain, dt: joint-position hold of the arm part (``DEFAULT_HOLD_GAIN``; 0 disables
            it) and the control period used to integrate the reference.
        fast: motion space by the compiled full-rank certificate before any SVD (default);
            False: the SVD every cycle (the reference; the same result).
        arm_agreement: Algorithm 1 across agents (off for a bare agent; ``ScriptedPolicy``
            turns it on, ``DEFAULT_ARM_AGREEMENT``):
            each agent also sends the linear constraint ``(N_i, c_i)`` that its arm's tool
            twists satisfy against its base's measured velocity
            (:func:`controllers.cooperation.arm_motion_constraint`); every agent then drives
            its base (TPIK 1) with the feasible cooperative velocity ``xtilde`` and its arm
            (TPIK 2) with the twist closest to it that every arm can produce now
            (:func:`controllers.cooperation.agree_on_arm_motion`). Identical to the paper's
            policy while the bases track their set-points; while they lag, the agents' tool
            twists still agree (eq. 7) instead of each arm's best effort differing. Needs
            ``obs_index`` (the base velocity) and a ``coop`` solver that takes the arm's
            twist as a third argument (``AgentTPIK.coop`` does).
    """

    def __init__(
        self,
        name: str,
        channel: Channel,
        noncoop: NoncoopSolver | None = None,
        coop: CoopSolver | None = None,
        *,
        tpik=None,
        weighting: str = "paper",
        mu0: float = DEFAULT_MU0,
        leader: str | None = None,
        squeeze: float = 0.0,
        obs_index: Mapping[str, slice] | None = None,
        hold_gain: float = 0.0,
        dt: float = 0.01,
        fast: bool = True,
        arm_agreement: bool = False,
    ) -> None:
        if name not in channel.agents:
            raise ValueError(f"name: {name!r} is not one of the channel's agents "
                             f"{channel.agents}")
        if weighting not in ("paper", "equal", "leader"):
            raise ValueError(f"weighting: expected 'paper', 'equal' or 'leader', got "
                             f"{weighting!r}")
        self.name = name
        self.fast = bool(fast)
        self.channel = channel
        self.agents: Sequence[str] = list(channel.agents)
        self.index = self.agents.index(name)
        self.tpik = tpik
        if tpik is not None:
            noncoop, coop = tpik.noncoop, tpik.coop
        self.noncoop = noncoop
        self.coop = coop
        self.weighting = weighting
        mu0 = float(mu0)
        if not (np.isfinite(mu0) and mu0 > 0.0):
            raise ValueError(f"mu0: must be finite and > 0, got {mu0}")
        self.mu0 = mu0
        if weighting == "leader":
            if leader not in self.agents:
                raise ValueError(f"leader: expected one of {self.agents}, got {leader!r}")
            self._leader = self.agents.index(leader)
        else:
            self._leader = None
        self.squeeze = float(squeeze)
        if not np.isfinite(self.squeeze):
            raise ValueError(f"squeeze: must be finite, got {squeeze}")
        self.obs_index = dict(obs_index) if obs_index is not None else None
        if self.squeeze != 0.0 and self.obs_index is None:
            raise ValueError("squeeze needs obs_index (object pose and grasp in the observation)")
        self._xdot_ref_slice = OBS_XDOT_REF if obs_index is None else obs_index["xdot_ref"]
        self.hold_gain = float(hold_gain)
        if not (np.isfinite(self.hold_gain) and self.hold_gain >= 0.0):
            raise ValueError(f"hold_gain: must be finite and >= 0, got {hold_gain}")
        if self.hold_gain > 0 and self.obs_index is None:
            raise ValueError("hold_gain > 0 needs obs_index (arm joints in the observation)")
        self.dt = float(dt)
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt: must be > 0, got {dt}")
        self.arm_agreement = bool(arm_agreement)
        if self.arm_agreement and self.obs_index is None:
            raise ValueError("arm_agreement needs obs_index (the base velocity in the "
                             "observation)")
        self.reset()

    def reset(self) -> None:
        """Start a new episode: cooperating again, no correction, nothing computed."""
        self.correction = 0.0
        self.stopped = False
        self.step_result: CooperativeStep | None = None
        self._obs: np.ndarray | None = None
        self._own: tuple[np.ndarray, np.ndarray] | None = None
        self.xdot_noncoop = np.zeros(6)
        self.ydot_noncoop = np.zeros(8)
        self.tool_jacobian = np.zeros((6, 8))
        self.xw = np.zeros(6)
        self.xtilde_arm: np.ndarray | None = None
        self._arm: tuple[np.ndarray, np.ndarray] | None = None
        self.command = np.zeros(8)
        self.kinematic_command = self.command
        self._q_ref: np.ndarray | None = None
        self.info: dict = {"cooperating": False, "stopped": False, "timed_out": [],
                           "waiting_for": []}

    def set_correction(self, c: float) -> None:
        """Per-agent log-correction of this agent's weight, ``mu_i * exp(c)`` (residual
        learning sets it every cycle); it travels with the agent's datagrams."""
        c = float(c)
        if not np.isfinite(c):
            raise ValueError(f"c: must be finite, got {c}")
        self.correction = c

    # ------------------------------------------------------------------------- phase 1
    def communicate(self, obs: np.ndarray, now: float) -> None:
        """Lines 1-5: non-cooperative TPIK (Am), ``xdot_t,i = J_t,i ydot_i`` (eq. 16),
        ``H_i`` (eq. 9), the eq. 20 request ``xw_i``, and send them."""
        obs = np.asarray(obs, dtype=np.float64)
        self._obs = obs
        ydot, J = self.noncoop(obs)
        xdot = J @ ydot
        # fast: the compiled certificate first (a non-finite J fails it and motion_space
        # raises), then the same motion_space as the reference
        H = _EYE6 if self.fast and _clearly_full_rank(J) else motion_space(J, fast=self.fast)
        full = _is_identity(H)  # the common case: eq. 18 is the identity
        self.ydot_noncoop, self.tool_jacobian, self.xdot_noncoop = ydot, J, xdot
        if self.squeeze != 0.0:
            p = grasp_point_world(obs, self.obs_index)
            d = obs[self.obs_index["object_pos"]] - p
            n = np.linalg.norm(d)
            self.xw = np.zeros(6)
            if n > 1e-9:  # a grasp at the object centre has no squeeze direction
                self.xw[:3] = self.squeeze * d / n
        self._own = (xdot, H, full)
        if self.arm_agreement:
            # J comes from the kinematics of a checked observation: finite float64 (6, 8)
            self._arm = _arm_constraint_unchecked(J, obs[self.obs_index["base_vel"]])
        self.channel.send(self.name, now,
                          (xdot, H, self.correction, self.xw, not self.stopped, full,
                           self._arm))

    # ------------------------------------------------------------------------- phase 2
    def act(self, now: float) -> np.ndarray:
        """Lines 6-13: fuse (eqs. 17, 19), project (eq. 18, + eq. 20), coordinated TPIK (Ac).

        Returns the control vector ``ydot`` (8,), zeros while waiting or after a stop.
        """
        if self._own is None or self._obs is None:
            raise RuntimeError("act() before communicate() in this cycle")
        packets = self.channel.receive(self.name, now)
        lost = self.channel.timed_out_senders(self.name, now)
        peer_stopped = [a for a, p in packets.items() if not p.payload[4]]
        if lost or peer_stopped:
            self.stopped = True  # the paper stops the cooperation; we do not resume it
        missing = [a for a in self.agents if a != self.name and a not in packets]
        if self.stopped or missing:
            self.info = {"cooperating": False, "stopped": self.stopped,
                         "timed_out": lost, "peer_stopped": peer_stopped,
                         "waiting_for": missing}
            self._own = None
            self.xtilde_arm = None
            self.command = np.zeros(8)
            self.kinematic_command = self.command
            return self.command.copy()
        n = len(self.agents)
        X = np.empty((n, 6))
        Xw = np.empty((n, 6))
        Hs: list[np.ndarray] = []
        arms: list = []
        c = np.zeros(n)
        all_full = True
        for i, a in enumerate(self.agents):
            if a == self.name:
                X[i], H, full = self._own
                c[i], Xw[i] = self.correction, self.xw
                arms.append(self._arm)
            else:
                X[i], H, c[i], Xw[i], _, full, arm = packets[a].payload
                arms.append(arm)
            Hs.append(H)
            all_full = all_full and full
        xbar = self._obs[self._xdot_ref_slice]
        if all_full and not Xw.any():
            step = self._step_full_rank(xbar, X, c)
        else:
            step = cooperative_step(
                xbar, X, Hs, weighting=self.weighting, mu0=self.mu0, leader=self._leader,
                correction=c if c.any() else None, xw=Xw if Xw.any() else None)
        self.step_result = step
        self.info = {"cooperating": True, "stopped": False, "timed_out": [],
                     "peer_stopped": [], "waiting_for": [], "xdot_noncoop": X}
        self._own = None
        ref = step.references[self.index]
        if self.arm_agreement and all(arm is not None for arm in arms):
            # the same correction in every agent (same data, same order): eq. 7 holds for the
            # twists the arms command against their bases' measured velocities
            self.xtilde_arm = _agree_unchecked(step.xtilde, arms)
            ydot = self.coop(self._obs, ref, ref + (self.xtilde_arm - step.xtilde))
        else:
            self.xtilde_arm = None
            ydot = self.coop(self._obs, ref)
        ydot = np.asarray(ydot, dtype=np.float64)
        self.command = self._hold(ydot)
        return self.command.copy()

    def _step_full_rank(self, xbar: np.ndarray, X: np.ndarray, c: np.ndarray
                        ) -> CooperativeStep:
        """``cooperative_step`` when every ``H_i = I`` and there is no eq. 20 request: then
        eq. 18 returns the fused twist itself; the same arithmetic, bit for bit, without the
        validation and the projection (the per-cycle hot path)."""
        n = X.shape[0]
        d = X - xbar
        e = np.sqrt(np.einsum("ij,ij->i", d, d))
        if self.weighting == "paper":
            mu = self.mu0 + e
        elif self.weighting == "equal":
            mu = np.ones(n)
        else:
            mu = np.zeros(n)
            mu[self._leader] = 1.0
        if c.any():
            with np.errstate(over="ignore"):
                mu = mu * np.exp(c)
            if not (np.isfinite(mu).all() and mu.max() > 0.0):
                raise ValueError("correction: exp(c) overflows or underflows the weights mu")
        w = mu / mu.max()
        xhat = (w @ X) / w.sum()  # eq. 17
        refs = np.empty((n, 6))
        refs[:] = xhat
        return CooperativeStep(e, mu, xhat, xhat.copy(), refs)

    def _hold(self, ydot: np.ndarray) -> np.ndarray:
        """Arm joint-position hold: integrate the arm command into ``q_ref`` and add
        ``hold_gain (q_ref - q)`` (closes the kinematic loop the velocity servo leaves open).
        The kinematic layer's own command is kept in ``kinematic_command`` (diagnostics: the
        hold plays the part of the real arm's joint position servo, below that layer)."""
        self.kinematic_command = ydot
        if self.hold_gain == 0.0:
            return ydot
        q = self._obs[self.obs_index["q"]]
        if self._q_ref is None:
            self._q_ref = q.copy()
        np.clip(self._q_ref, q - HOLD_BAND, q + HOLD_BAND, out=self._q_ref)
        out = ydot.copy()
        out[:_N_ARM] += self.hold_gain * (self._q_ref - q)
        self._q_ref += ydot[:_N_ARM] * self.dt
        return out


@dataclass
class CycleDiagnostics:
    """What one cycle of :class:`ScriptedPolicy` computed (arrays in ``possible_agents`` order,
    twists ``[vx vy vz wx wy wz]`` world frame, of the object frame origin)."""

    time: float
    xdot_ref: np.ndarray            # (6,)   desired object velocity (reference generator)
    xdot_noncoop: np.ndarray        # (N,6)  each agent's non-cooperative J_t,i ydot_i (eq. 16)
    xdot_coop: np.ndarray           # (6,)   feasible cooperative velocity xtilde (eq. 18)
    mu: np.ndarray                  # (N,)   weights actually used (after correction)
    error_norm: np.ndarray          # (N,)   ||xbar_t - xdot_t,i||
    act_manipulability: np.ndarray  # (N,)
    act_obstacle: np.ndarray        # (N,)   largest over obstacle rows
    act_joint_limits: np.ndarray    # (N,)   largest over joints
    manipulability: np.ndarray      # (N,)   mu of the arm (product of singular values)
    joint_limit_margin: np.ndarray  # (N,)   smallest distance of any joint to its limit, rad
    tool_twist_cmd: np.ndarray      # (N,6)  J_t,i ydot_i of the command actually sent, with
    #                                        the base part as measured (Algorithm 1 solves the
    #                                        arm against the measured base velocity)
    cooperating: np.ndarray         # (N,) bool  False once an agent stopped (channel time-out)
    tool_twist_sent: np.ndarray | None = None  # (N,6) J_t,i ydot_i with the base set-point v1
    xhat: np.ndarray | None = None  # (6,)   fused twist (eq. 17)
    tool_velocity_mismatch: float = 0.0  # largest ||J_t,i ydot_i - J_t,j ydot_j|| this cycle
    xdot_arm: np.ndarray | None = None  # (6,) the twist the arms tracked (TPIK 2): the arm
    #                                     agreement's, else xdot_coop

    @classmethod
    def empty(cls, n: int) -> CycleDiagnostics:
        z = np.zeros
        return cls(0.0, z(6), z((n, 6)), z(6), z(n), z(n), z(n), z(n), z(n), z(n), z(n),
                   z((n, 6)), np.zeros(n, dtype=bool), z((n, 6)), z(6), 0.0)


def _parse_policy(policy: str, agents: Sequence[str]) -> tuple[str, str | None]:
    if not isinstance(policy, str):
        raise ValueError(f"policy must be a string, got {policy!r}")
    if policy in ("tpik", "paper"):
        return "paper", None
    if policy in ("equal", "noncoop", "centralized"):
        return policy, None
    if policy.startswith("leader-"):
        leader = policy[len("leader-"):]
        if leader not in agents:
            raise ValueError(f"policy {policy!r}: leader must be one of {list(agents)}")
        return "leader", leader
    raise ValueError(f"unknown policy {policy!r}; choose one of tpik, equal, "
                     + ", ".join(f"leader-{a}" for a in agents) + ", noncoop, centralized")


class ScriptedPolicy:
    """Drives the ``coop_env`` ParallelEnv: one decentralized :class:`CooperativeAgent` per
    agent + a :class:`controllers.channel.Channel` (or a reference policy).

    Args:
        env: the ParallelEnv (or anything whose ``.unwrapped`` has ``possible_agents``,
            ``obs_index``, ``control_hz`` or ``control_dt``, ``max_obstacles`` or ``K``).
        policy: ``"tpik"`` (= ``"paper"``, eq. 19 weighting), ``"equal"`` (all mu = 1),
            ``"leader-<agent>"`` (that agent imposes its velocity), ``"noncoop"`` (each agent
            executes its own Am solution: no coordination) or ``"centralized"`` (one TPIK over
            all robots' stacked ``ydot`` with the grasp constraint ``G ydot = 0``, eq. 8, on
            top, then every agent's joint limits, obstacle, manipulability, tool velocity
            tracking of ``xdot_ref`` and preferred pose; it reads all observations).
        mu0: eq. 19's mu0. channel_loss/delay/jitter/timeout: the channel (ideal by default).
        seed: seeds the channel (loss and jitter draws).
        squeeze: eq. 20 request speed [m/s] (> 0 squeezes, < 0 stretches; cooperative
            policies only).
        hold_gain: arm joint-position hold gain [1/s] (``DEFAULT_HOLD_GAIN``; all policies).
        theta: solver theta of every TPIK (``DEFAULT_THETA``).
        fast: the optimized per-cycle code (default); False runs the readable reference path
            of every agent (observation parsing, motion space by SVD, checked solver calls,
            diagnostics). Both give the same numbers bit for bit
            (``tests/test_policy_speedup_equivalence.py``); the fast one is ~1.5x quicker.
        controller_kwargs: to :class:`controllers.coordination.AgentTPIK` (vehicle_period,
            task_params, lam, eta, damping_level, velocity_limits).

    Reference policies: the mu correction is ignored (there is no fusion); ``xdot_coop`` in
    the diagnostics is the mean of the agents' commanded tool twists ``J_t,i ydot_i``
    (noncoop) or agent 0's ``tool_twist_cmd`` (centralized, where all agree exactly);
    ``mu``/``error_norm`` are eq. 19's values of the non-cooperative velocities (computed, not
    used).
    """

    def __init__(self, env, policy: str = "tpik", *, mu0: float = DEFAULT_MU0,
                 channel_loss: float = 0.0, channel_delay: float = 0.0,
                 channel_jitter: float = 0.0, channel_timeout: float = DEFAULT_TIMEOUT,
                 seed: int | None = None, squeeze: float = 0.0,
                 hold_gain: float = DEFAULT_HOLD_GAIN, theta: float = DEFAULT_THETA,
                 theta2: float | None = DEFAULT_THETA2, fast: bool = True,
                 arm_agreement: bool | None = None,
                 **controller_kwargs):
        from controllers.coordination import AgentTPIK

        u = getattr(env, "unwrapped", env)
        self.agents: list[str] = list(u.possible_agents)
        if len(self.agents) < 2:
            raise ValueError(f"cooperation needs at least 2 agents, got {self.agents}")
        self.obs_index = dict(u.obs_index)
        if hasattr(u, "control_dt"):
            self.dt = float(u.control_dt)
        else:
            self.dt = 1.0 / float(u.control_hz)
        K = getattr(u, "max_obstacles", None)
        self.max_obstacles = int(K if K is not None else u.K)
        self.policy = policy
        self.weighting, leader = _parse_policy(policy, self.agents)
        self.mu0 = float(mu0)
        if not (np.isfinite(self.mu0) and self.mu0 > 0):
            raise ValueError(f"mu0: must be finite and > 0, got {mu0}")
        self.channel = Channel(self.agents, loss=channel_loss, delay=channel_delay,
                               jitter=channel_jitter, timeout=channel_timeout, cycle=self.dt,
                               seed=seed)
        self._seed = seed
        self.fast = bool(fast)
        self.tpiks = [AgentTPIK(self.max_obstacles, self.obs_index, theta=theta,
                                fast=self.fast, **controller_kwargs) for _ in self.agents]
        if theta2 is not None and theta2 != theta:
            for t in self.tpiks:
                _split_theta_coordinator(t, float(theta2), controller_kwargs)
        coop = self.weighting in ("paper", "equal", "leader")
        self.cooperative_agents = [
            CooperativeAgent(a, self.channel, tpik=t, weighting=self.weighting if coop
                             else "paper", mu0=self.mu0, leader=leader,
                             squeeze=squeeze if coop else 0.0, obs_index=self.obs_index,
                             hold_gain=hold_gain, dt=self.dt, fast=self.fast,
                             arm_agreement=(DEFAULT_ARM_AGREEMENT if arm_agreement is None
                                            else arm_agreement) and coop)
            for a, t in zip(self.agents, self.tpiks, strict=True)]
        self._central = None
        if self.weighting == "centralized":
            self._central = _CentralizedTPIK(self.tpiks, theta=theta, theta2=theta2, **{
                k: v for k, v in controller_kwargs.items()
                if k in ("lam", "eta", "damping_level")})
        self._lower, self._upper = _joint_limits()
        # the tasks the diagnostics read, looked up once
        self._diag_tasks = [(t.hierarchy.tasks["manipulability"],
                             t.hierarchy.tasks["obstacle_avoidance"],
                             t.hierarchy.tasks["joint_limits"]) for t in self.tpiks]
        self._diag_y = np.empty(8)
        self._correction = np.zeros(len(self.agents))
        self.diagnostics = CycleDiagnostics.empty(len(self.agents))
        self._time = 0.0

    # ------------------------------------------------------------------------- episode
    def reset(self, observations: Mapping[str, np.ndarray], *, seed: int | None = None) -> None:
        """Start an episode: channel emptied (and re-seeded when ``seed`` is given), agents
        cooperating again, solvers' memory cleared. The correction is kept (set it again)."""
        self.channel.reset(seed)
        for ag, t in zip(self.cooperative_agents, self.tpiks, strict=True):
            ag.reset()
            t.coordinator.reset()
            t._last_obs = None
        self.set_mu_correction(self._correction)
        self._time = 0.0
        self.diagnostics = CycleDiagnostics.empty(len(self.agents))
        self._check_obs(observations)

    def set_mu_correction(self, correction) -> None:
        """Per-agent log-correction ``c_i``: ``mu_i <- mu_i exp(c_i)`` (mapping agent -> float
        or array (N,)); held until changed; None or zeros = the rule exactly. Each agent sends
        its own ``c_i`` in its packets. Ignored by noncoop/centralized (no fusion)."""
        n = len(self.agents)
        if correction is None:
            c = np.zeros(n)
        elif isinstance(correction, Mapping):
            unknown = set(correction) - set(self.agents)
            if unknown:
                raise ValueError(f"correction: unknown agents {sorted(unknown)}")
            c = np.array([float(correction.get(a, 0.0)) for a in self.agents])
        else:
            c = np.asarray(correction, dtype=np.float64).reshape(-1)
            if c.shape != (n,):
                raise ValueError(f"correction: expected {n} values, got shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("correction: values must be finite")
        self._correction = c.copy()
        for ag, ci in zip(self.cooperative_agents, c, strict=True):
            ag.set_correction(ci)

    def _check_obs(self, observations) -> list[np.ndarray]:
        try:
            return [np.asarray(observations[a], dtype=np.float64) for a in self.agents]
        except KeyError as exc:
            raise ValueError(f"observations lack agent {exc.args[0]!r}") from None

    # ------------------------------------------------------------------------- cycle
    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One control cycle: send phase for all agents, then receive/fuse/project/act.
        Returns ``{agent: ydot (8,)}`` and refreshes :attr:`diagnostics`."""
        obs = self._check_obs(observations)
        now = self._time
        agents = self.cooperative_agents
        for ag, o in zip(agents, obs, strict=True):  # phase 1 (also the reference policies)
            ag.communicate(o, now)
        if self.weighting == "noncoop":
            cmds = [ag._hold(ag.ydot_noncoop) for ag in agents]
            for ag in agents:
                ag.channel.receive(ag.name, now)
                ag._own = None
        elif self.weighting == "centralized":
            ydot = self._central.solve()
            cmds = []
            for i, ag in enumerate(agents):
                ag.channel.receive(ag.name, now)
                ag._own = None
                cmds.append(ag._hold(ydot[8 * i: 8 * i + 8]))
        else:
            cmds = [ag.act(now) for ag in agents]
        self._diagnose(obs, [ag.kinematic_command for ag in agents], now)
        d = self.diagnostics
        xa = next((ag.xtilde_arm for ag in agents if ag.xtilde_arm is not None
                   and ag.info.get("cooperating")), None)
        d.xdot_arm = d.xdot_coop.copy() if xa is None else xa.copy()
        self._time = now + self.dt
        return {a: c for a, c in zip(self.agents, cmds, strict=True)}

    def _diagnose(self, obs: list[np.ndarray], cmds: list[np.ndarray], now: float) -> None:
        """Fill :attr:`diagnostics`; ``cmds`` are the kinematic layer's commands (before the
        optional joint hold). ``fast``: the same values as :meth:`_diagnose_reference` with
        the per-agent work cut to the products and reads it needs."""
        if not self.fast:
            self._diagnose_reference(obs, cmds, now)
            return
        n = len(self.agents)
        ix = self.obs_index
        xref = obs[0][ix["xdot_ref"]].copy()
        X = np.empty((n, 6))
        T = np.empty((n, 6))
        S = np.empty((n, 6))
        am, ao, aj = np.empty(n), np.zeros(n), np.empty(n)
        manip = np.empty(n)
        Q = np.empty((n, _N_ARM))
        coop_flags = np.zeros(n, dtype=bool)
        y = self._diag_y
        q_sl = ix["q"]
        agents = self.cooperative_agents
        for i, (ag, t, (t_m, t_o, t_j)) in enumerate(zip(agents, self.tpiks, self._diag_tasks,
                                                        strict=True)):
            J = ag.tool_jacobian
            cmd = cmds[i]
            X[i] = ag.xdot_noncoop
            np.dot(J, cmd, out=S[i])
            # the arm part against the measured base (see _diagnose_reference)
            y[:_N_ARM] = cmd[:_N_ARM]
            y[_N_ARM:] = t.state.base_velocity
            np.dot(J, y, out=T[i])
            am[i] = t_m.activation[0]
            if t_o.dim:  # max over a few rows: the builtin on a list beats a numpy reduction
                ao[i] = max(t_o.activation.tolist())
            aj[i] = max(t_j.activation.tolist())
            manip[i] = t.state.mu
            Q[i] = obs[i][q_sl]
            coop_flags[i] = ag.info.get("cooperating", False)
        margin = np.minimum((Q - self._lower).min(axis=1), (self._upper - Q).min(axis=1))
        if n == 2:
            dT = T[0] - T[1]
            mismatch = float(np.sqrt(dT @ dT))
        else:
            mismatch = tool_velocity_mismatch(T)
        step = next((ag.step_result for ag in agents if ag.info.get("cooperating")), None)
        if self.weighting in ("noncoop", "centralized") or step is None:
            dX = X - xref
            e = np.sqrt(np.einsum("ij,ij->i", dX, dX))
        if self.weighting in ("noncoop", "centralized"):
            mu = self.mu0 + e
            xhat = S.mean(axis=0) if self.weighting == "noncoop" else T[0].copy()
            xcoop = xhat.copy()
            coop_flags[:] = [not ag.stopped for ag in agents]
        elif step is not None:
            mu, xhat, xcoop = step.mu.copy(), step.xhat.copy(), step.xtilde.copy()
            e = step.error_norm.copy()
        else:  # nobody cooperates (waiting or stopped): the safe stop commands zero
            mu, xhat, xcoop = self.mu0 + e, np.zeros(6), np.zeros(6)
        self.diagnostics = CycleDiagnostics(
            now, xref, X, xcoop, mu, e, am, ao, aj, manip, margin, T, coop_flags, S, xhat,
            mismatch)

    def _diagnose_reference(self, obs: list[np.ndarray], cmds: list[np.ndarray],
                            now: float) -> None:
        """The readable form of :meth:`_diagnose` (tests compare the two)."""
        n = len(self.agents)
        ix = self.obs_index
        xref = obs[0][ix["xdot_ref"]].copy()
        X = np.empty((n, 6))
        T = np.empty((n, 6))
        S = np.empty((n, 6))
        am, ao, aj = np.empty(n), np.zeros(n), np.empty(n)
        manip, margin = np.empty(n), np.empty(n)
        coop_flags = np.zeros(n, dtype=bool)
        y = np.empty(8)
        lo, hi, q_sl = self._lower, self._upper, ix["q"]
        for i, (ag, t) in enumerate(zip(self.cooperative_agents, self.tpiks, strict=True)):
            J = ag.tool_jacobian
            X[i] = ag.xdot_noncoop
            np.dot(J, cmds[i], out=S[i])
            # Algorithm 1: the arm part is solved against the *measured* base velocity, so the
            # tool twist an agent commands is J [qdot; v_measured] (the base set-point v1 is
            # reached only after the base's lag)
            y[:_N_ARM] = cmds[i][:_N_ARM]
            y[_N_ARM:] = t.state.base_velocity
            np.dot(J, y, out=T[i])
            tasks = t.hierarchy.tasks
            am[i] = tasks["manipulability"].activation[0]
            a_obs = tasks["obstacle_avoidance"].activation
            if a_obs.size:
                ao[i] = a_obs.max()
            aj[i] = tasks["joint_limits"].activation.max()
            manip[i] = t.state.mu
            q = obs[i][q_sl]
            margin[i] = min((q - lo).min(), (hi - q).min())
            coop_flags[i] = ag.info.get("cooperating", False)
        dX = X - xref
        e = np.sqrt(np.einsum("ij,ij->i", dX, dX))
        if n == 2:
            dT = T[0] - T[1]
            mismatch = float(np.sqrt(dT @ dT))
        else:
            mismatch = tool_velocity_mismatch(T)
        step = next((ag.step_result for ag in self.cooperative_agents
                     if ag.info.get("cooperating")), None)
        if self.weighting in ("noncoop", "centralized"):
            mu = self.mu0 + e
            xhat = S.mean(axis=0) if self.weighting == "noncoop" else T[0].copy()
            xcoop = xhat.copy()
            coop_flags[:] = [not ag.stopped for ag in self.cooperative_agents]
        elif step is not None:
            mu, xhat, xcoop = step.mu.copy(), step.xhat.copy(), step.xtilde.copy()
            e = step.error_norm.copy()
        else:  # nobody cooperates (waiting or stopped): the safe stop commands zero
            mu, xhat, xcoop = self.mu0 + e, np.zeros(6), np.zeros(6)
        # a fresh object each cycle: callers may keep it
        self.diagnostics = CycleDiagnostics(
            now, xref, X, xcoop, mu, e, am, ao, aj, manip, margin, T, coop_flags, S, xhat,
            mismatch)


def _split_theta_coordinator(tpik, theta2: float, solver_kwargs: dict):
    """Give ``tpik``'s Algorithm 1 a second compiled solver for TPIK 2 with ``theta2``.

    TPIK 1 (and Am) keep the solver's theta; TPIK 2 (vehicle constrained velocity on top, the
    arm alone against the measured base) uses ``theta2``, so that its arm part reproduces the
    tool twist of TPIK 1 instead of a damped one (module constant ``DEFAULT_THETA2``)."""
    from controllers._fast import TPIKSolver

    c = tpik.coordinator
    if c.backend != "fast":
        raise ValueError("theta2 needs the compiled backend")
    h = c.hierarchy
    kw = {k: v for k, v in solver_kwargs.items() if k != "theta"}
    solver1 = c._solver
    solver2 = TPIKSolver(8, (3,) + tuple(h.level_sizes), level_lams=[None] + h.level_lams,
                         level_thetas=[None] + h.level_thetas, theta=theta2, **kw)

    class _Switch:
        """The coordinator calls ``_solver.solve`` for TPIK 1 (vehicle level off) and TPIK 2
        (vehicle level on): dispatch on that level's activation."""

        def solve(self, a, J, xbar, out=None):
            s = solver2 if a[0] > 0.0 else solver1
            return s.solve(a, J, xbar, out=out)

        def solve_prepared(self, a, J, xbar, out=None):
            s = solver2 if a[0] > 0.0 else solver1
            return s.solve_prepared(a, J, xbar, out=out)

    c._solver = _Switch()


def _joint_limits() -> tuple[np.ndarray, np.ndarray]:
    from controllers.youbot import JOINT_LOWER, JOINT_UPPER

    return JOINT_LOWER, JOINT_UPPER


class _CentralizedTPIK:
    """One TPIK over the stacked control vector ``[ydot_1; ...; ydot_N]`` (8N): the grasp
    constraint ``G ydot = 0`` (eq. 8, equality, a = 1) on top, then, level by level, every
    agent's joint limits, obstacle avoidance, manipulability, tool velocity tracking of
    ``xdot_ref`` and preferred pose (block-diagonal Jacobians). Uses the agents' hierarchies
    as updated by their ``noncoop`` call of the same cycle (it reads all observations: this is
    the solution the paper discards for its communication cost).

    With the vehicle-arm coordination of Algorithm 1 applied to the stacked system (default):
    TPIK 1 as above gives the bases' velocities; TPIK 2 puts every base's measured velocity
    (vehicle constrained velocity, 3N rows) above the same stack and gives the arms'. Without
    it the commands satisfy ``G ydot = 0`` exactly but the lagging bases do not, and the grasps
    are loaded (measured: 2x the internal force of tpik in the teleop scenario)."""

    LEVELS = ("joint_limits", "obstacle_avoidance", "manipulability", "tool_velocity",
              "preferred_pose")

    def __init__(self, tpiks, *, theta: float, theta2: float | None = None,
                 coordination: bool = True, **solver_kwargs):
        from controllers._fast import TPIKSolver

        self.tpiks = tpiks
        self.coordination = bool(coordination)
        n = len(tpiks)
        h0 = tpiks[0].hierarchy
        self.rows = [h0.level_rows(name) for name in self.LEVELS]
        sizes = [3 * n, 6 * (n - 1)] + [n * (r.stop - r.start) for r in self.rows]
        R = sum(sizes)
        self.a = np.zeros(R)
        self.J = np.zeros((R, 8 * n))
        self.xbar = np.zeros(R)
        self._v0 = 3 * n  # first row of G
        self.a[self._v0: self._v0 + 6 * (n - 1)] = 1.0
        for i in range(n):  # vehicle constrained velocity rows: J = [0 I_3] of agent i
            self.J[3 * i: 3 * i + 3, 8 * i + _N_ARM: 8 * i + 8] = np.eye(3)
        lams = [None, None] + [h0.levels[h0.level_index[name]].lam for name in self.LEVELS]
        thetas = [None, None] + [h0.levels[h0.level_index[name]].theta for name in self.LEVELS]
        self.solver = TPIKSolver(8 * n, sizes, theta=theta, level_lams=lams,
                                 level_thetas=thetas, **solver_kwargs)
        self.solver2 = self.solver if theta2 is None else TPIKSolver(
            8 * n, sizes, theta=theta2, level_lams=lams, level_thetas=thetas, **solver_kwargs)
        self.ydot = np.zeros(8 * n)
        self.ydot1 = np.zeros(8 * n)
        self.ydot2 = np.zeros(8 * n)

    def solve(self) -> np.ndarray:
        n = len(self.tpiks)
        g0 = self._v0
        G = self.J[g0: g0 + 6 * (n - 1)]
        for k in range(n - 1):
            G[6 * k: 6 * k + 6, 8 * k: 8 * k + 8] = self.tpiks[k].state.tool_jacobian
            G[6 * k: 6 * k + 6, 8 * k + 8: 8 * k + 16] = -self.tpiks[k + 1].state.tool_jacobian
        r = g0 + 6 * (n - 1)
        for rows in self.rows:
            m = rows.stop - rows.start
            for i, t in enumerate(self.tpiks):
                h = t.hierarchy  # stacks hold action Am_velocity after noncoop()
                self.a[r: r + m] = h.activation[rows]
                self.J[r: r + m] = 0.0
                self.J[r: r + m, 8 * i: 8 * i + 8] = h.jacobian[rows]
                self.xbar[r: r + m] = h.reference_rate[rows]
                r += m
        self.a[:g0] = 0.0  # TPIK 1: vehicle level off
        self.solver.solve(self.a, self.J, self.xbar, out=self.ydot1)
        if not self.coordination:
            self.ydot[:] = self.ydot1
            return self.ydot
        self.a[:g0] = 1.0  # TPIK 2: the bases as measured on top
        for i, t in enumerate(self.tpiks):
            self.xbar[3 * i: 3 * i + 3] = t.state.base_velocity
        self.solver2.solve(self.a, self.J, self.xbar, out=self.ydot2)
        for i in range(n):
            self.ydot[8 * i: 8 * i + _N_ARM] = self.ydot2[8 * i: 8 * i + _N_ARM]
            self.ydot[8 * i + _N_ARM: 8 * i + 8] = self.ydot1[8 * i + _N_ARM: 8 * i + 8]
        return self.ydot
