"""The cooperative coordination policy of N mobile manipulators (paper section 3).

- :mod:`~controllers.cooperation.equations`: eqs. 8-20 as checked pure functions.
- :mod:`~controllers.cooperation.arm_agreement`: Algorithm 1 across agents.
- :mod:`~controllers.cooperation.base_response`: :class:`BaseResponseEstimator`, each agent's
  model of its base, for the arm agreement over a delayed link.
- :mod:`~controllers.cooperation.datagram`: :class:`Datagram`, what agents exchange, with its
  versioned byte layout.
- :mod:`~controllers.cooperation.channel`: :class:`Channel`, a simulated lossy, delayed network.
- :mod:`~controllers.cooperation.wire`: :class:`UdpEndpoint`, the real network: datagrams over
  UDP in an envelope with an optional HMAC-SHA256 tag.
- :mod:`~controllers.cooperation.view`: one agent's observation as a typed view.
- :mod:`~controllers.cooperation.agent`: :class:`CooperativeAgent` (``send`` / ``act``).
- :mod:`~controllers.cooperation.config`: :class:`ControllerConfig`.
- :mod:`~controllers.cooperation.diagnostics`: :class:`CycleDiagnostics`.
- :mod:`~controllers.cooperation.policies`: :class:`ScriptedPolicy` and the policies it builds;
  :func:`make_agent`, one agent of a policy (what one process per robot runs).
"""

from controllers.cooperation.agent import AgentRecord, CooperativeAgent, JointHold, solve_alone
from controllers.cooperation.arm_agreement import (
    ARM_AGREEMENT_RTOL,
    agree_on_arm_motion,
    arm_damping,
    arm_joint_stops,
    arm_motion_constraint,
)
from controllers.cooperation.base_response import BaseResponseEstimator, predict_offset
from controllers.cooperation.channel import Channel, LinkStats
from controllers.cooperation.config import DEFAULT_CONFIG, ControllerConfig, load_config
from controllers.cooperation.datagram import Datagram, DatagramError
from controllers.cooperation.diagnostics import CycleDiagnostics, diagnose
from controllers.cooperation.equations import (
    RANK_ATOL,
    RANK_RTOL,
    WEIGHTINGS,
    CooperativeStep,
    blkdiag,
    constrained_motion_projector,
    constraint_matrix,
    cooperative_step,
    equal_weights,
    feasible_cooperative_velocities,
    feasible_cooperative_velocity,
    fuse,
    grasp_constraint_matrix,
    internal_wrench_projector,
    internal_wrench_velocity,
    leader_weights,
    moore_penrose,
    motion_space,
    mu_weights,
    partition_spread,
    squeeze_requests,
    tool_velocity_mismatch,
    tracking_errors,
)
from controllers.cooperation.policies import (
    POLICIES,
    CentralizedPolicy,
    CooperativePolicy,
    NoncoopAgent,
    NoncoopPolicy,
    ScriptedPolicy,
    agent_tpik,
    make_agent,
    parse_policy,
)
from controllers.cooperation.view import AgentObservation, ObservationParser
from controllers.cooperation.wire import UdpEndpoint, WireError

__all__ = [
    "ARM_AGREEMENT_RTOL",
    "DEFAULT_CONFIG",
    "POLICIES",
    "RANK_ATOL",
    "RANK_RTOL",
    "WEIGHTINGS",
    "AgentObservation",
    "AgentRecord",
    "BaseResponseEstimator",
    "CentralizedPolicy",
    "Channel",
    "ControllerConfig",
    "CooperativeAgent",
    "CooperativePolicy",
    "CooperativeStep",
    "CycleDiagnostics",
    "Datagram",
    "DatagramError",
    "JointHold",
    "LinkStats",
    "NoncoopAgent",
    "NoncoopPolicy",
    "ObservationParser",
    "ScriptedPolicy",
    "UdpEndpoint",
    "WireError",
    "agent_tpik",
    "agree_on_arm_motion",
    "arm_damping",
    "arm_joint_stops",
    "arm_motion_constraint",
    "blkdiag",
    "constrained_motion_projector",
    "constraint_matrix",
    "cooperative_step",
    "diagnose",
    "equal_weights",
    "feasible_cooperative_velocities",
    "feasible_cooperative_velocity",
    "fuse",
    "grasp_constraint_matrix",
    "internal_wrench_projector",
    "internal_wrench_velocity",
    "leader_weights",
    "load_config",
    "make_agent",
    "moore_penrose",
    "motion_space",
    "mu_weights",
    "parse_policy",
    "partition_spread",
    "predict_offset",
    "solve_alone",
    "squeeze_requests",
    "tool_velocity_mismatch",
    "tracking_errors",
]
