"""The paper's kinematic control layer as a library (sections 2 and 3).

- :mod:`controllers.tpik`: task-priority inverse kinematics, robot-agnostic: activations,
  tasks, levels and actions, the regularized solver, vehicle-arm coordination (Algorithm 1).
- :mod:`controllers.youbot`: the KUKA YouBot: parameters, kinematic model, tasks, actions Am
  and Ac, the single-robot reach policy, one cooperating agent's TPIKs.
- :mod:`controllers.cooperation`: the cooperative coordination policy (Algorithm 2): eqs.
  8-20, the datagram, the channel, the agent, the scripted policies.

The most used names are importable from here. ``controllers`` never imports ``coop_env`` or
``mujoco`` (``docs/architecture.md``): it is a library a roboticist could put on a real robot.
"""

from controllers.cooperation import (
    Channel,
    ControllerConfig,
    CooperativeAgent,
    CycleDiagnostics,
    Datagram,
    DatagramError,
    ScriptedPolicy,
)
from controllers.tpik import (
    Action,
    Level,
    LevelData,
    SolverSettings,
    Task,
    TaskHierarchy,
    TaskRows,
    TPIKSolver,
    VehicleArmCoordination,
    action_transition,
    coordinated_tpik,
    dec_bell,
    inc_bell,
    keep_above,
    keep_below,
    keep_inside,
    regularized_pinv,
    solve_tpik,
)
from controllers.youbot import (
    CooperativeYouBotTPIK,
    ReachTPIKPolicy,
    YouBotKinematics,
    YouBotState,
    make_action_ac,
    make_action_am,
    make_cooperative_hierarchy,
    make_youbot_hierarchy,
)

__version__ = "0.2.0"

__all__ = [
    "Action",
    "Channel",
    "ControllerConfig",
    "CooperativeAgent",
    "CooperativeYouBotTPIK",
    "CycleDiagnostics",
    "Datagram",
    "DatagramError",
    "Level",
    "LevelData",
    "ReachTPIKPolicy",
    "ScriptedPolicy",
    "SolverSettings",
    "TPIKSolver",
    "Task",
    "TaskHierarchy",
    "TaskRows",
    "VehicleArmCoordination",
    "YouBotKinematics",
    "YouBotState",
    "action_transition",
    "coordinated_tpik",
    "dec_bell",
    "inc_bell",
    "keep_above",
    "keep_below",
    "keep_inside",
    "make_action_ac",
    "make_action_am",
    "make_cooperative_hierarchy",
    "make_youbot_hierarchy",
    "regularized_pinv",
    "solve_tpik",
]
