"""What one control cycle of a team computed, for traces, plots, metrics and learning.

:func:`diagnose` assembles a :class:`CycleDiagnostics` from the agents'
:class:`~controllers.cooperation.agent.AgentRecord` of the cycle; every policy uses it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controllers.cooperation import _core
from controllers.cooperation.agent import AgentRecord

__all__ = ["CycleDiagnostics", "diagnose"]

_N_ARM = 5


@dataclass
class CycleDiagnostics:
    """One cycle of a team (arrays in team order; twists ``[vx vy vz wx wy wz]``, world frame,
    of the object frame origin)."""

    time: float
    xdot_ref: np.ndarray            # (6,)   desired object velocity (reference generator)
    xdot_noncoop: np.ndarray        # (N,6)  each agent's non-cooperative J_t,i ydot_i (eq. 16)
    xdot_coop: np.ndarray           # (6,)   feasible cooperative velocity xtilde (eq. 18)
    mu: np.ndarray                  # (N,)   weights actually used (after the correction)
    error_norm: np.ndarray          # (N,)   ||xbar_t - xdot_t,i||
    act_manipulability: np.ndarray  # (N,)
    act_obstacle: np.ndarray        # (N,)   largest over obstacle rows
    act_joint_limits: np.ndarray    # (N,)   largest over joints
    manipulability: np.ndarray      # (N,)   mu of the arm (product of singular values)
    joint_limit_margin: np.ndarray  # (N,)   smallest distance of any joint to its limit, rad
    tool_twist_cmd: np.ndarray      # (N,6)  J_t,i [qdot; v_measured]: the tool twist each agent
    #                                        commands (Algorithm 1 solves the arm against the
    #                                        measured base velocity)
    cooperating: np.ndarray         # (N,) bool  False while waiting and once an agent stopped
    tool_twist_sent: np.ndarray     # (N,6)  J_t,i ydot_i with the base set-point v1
    xhat: np.ndarray                # (6,)   fused twist (eq. 17)
    tool_velocity_mismatch: float   # largest ||tool_twist_cmd_i - tool_twist_cmd_j||
    xdot_arm: np.ndarray            # (6,)   the twist the arms tracked (TPIK 2): the arm
    #                                        agreement's, else xdot_coop
    fusion_age: np.ndarray          # (N,)   cycles between now and the oldest datagram each
    #                                        agent fused (0 on an ideal channel)

    @classmethod
    def empty(cls, n: int) -> CycleDiagnostics:
        z = np.zeros
        return cls(0.0, z(6), z((n, 6)), z(6), z(n), z(n), z(n), z(n), z(n), z(n), z(n),
                   z((n, 6)), np.zeros(n, dtype=bool), z((n, 6)), z(6), 0.0, z(6), z(n))


def diagnose(records: Sequence[AgentRecord], kind: str, mu0: float) -> CycleDiagnostics:
    """The team's diagnostics from this cycle's records (team order).

    ``kind``: ``"cooperative"`` (weights, fusion and projection from the first cooperating
    agent's step; zeros while nobody cooperates), ``"noncoop"`` (the fused twist is the mean of
    the commanded tool twists) or ``"centralized"`` (agent 0's commanded twist; all agree);
    for the last two, ``mu``/``error_norm`` are eq. 19's values of the non-cooperative
    velocities (computed, not used)."""
    n = len(records)
    xref = np.array(records[0].view.xdot_ref)
    X = np.empty((n, 6))
    T = np.empty((n, 6))
    S = np.empty((n, 6))
    act = np.empty((3, n))
    manip = np.empty(n)
    margin = np.empty(n)
    coop = np.zeros(n, dtype=bool)
    age = np.zeros(n)
    y = np.empty(8)
    for i, r in enumerate(records):
        J, cmd = r.tool_jacobian, r.command
        X[i] = r.xdot_noncoop
        np.dot(J, cmd, out=S[i])
        y[:_N_ARM] = cmd[:_N_ARM]
        y[_N_ARM:] = r.view.base_vel
        np.dot(J, y, out=T[i])
        act[:, i] = r.activations
        manip[i] = r.manipulability
        margin[i] = r.joint_limit_margin
        coop[i] = r.cooperating if kind == "cooperative" else not r.stopped
        age[i] = r.fusion_age
    mismatch = _core.tool_velocity_mismatch(T)
    step = next((r.step for r in records if r.cooperating and r.step is not None), None)
    if kind == "cooperative" and step is not None:
        mu, e, xhat, xcoop = step.mu.copy(), step.error_norm.copy(), step.xhat.copy(), \
            step.xtilde.copy()
        arm = next((r.xdot_arm for r in records if r.cooperating and r.xdot_arm is not None),
                   None)
        xarm = xcoop.copy() if arm is None else arm.copy()
    else:
        dX = X - xref
        e = np.sqrt(np.einsum("ij,ij->i", dX, dX))
        mu = mu0 + e
        if kind == "noncoop":
            xhat = S.mean(axis=0)
        elif kind == "centralized":
            xhat = T[0].copy()
        else:  # nobody cooperates (waiting or stopped): the safe stop commands zero
            xhat = np.zeros(6)
        xcoop, xarm = xhat.copy(), xhat.copy()
    return CycleDiagnostics(records[0].time, xref, X, xcoop, mu, e, act[0].copy(),
                            act[1].copy(), act[2].copy(), manip, margin, T, coop, S, xhat,
                            mismatch, xarm, age)
