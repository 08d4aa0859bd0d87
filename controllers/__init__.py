"""Kinematic control layer: the paper's task-priority inverse kinematics (section 2) as a library.

Never imports ``coop_env`` or ``mujoco`` (see ``docs/architecture.md``).
"""

from controllers._fast import TPIKSolver
from controllers.action import (
    Action,
    Level,
    TaskHierarchy,
    make_action_ac,
    make_action_am,
    make_cooperative_hierarchy,
    make_youbot_hierarchy,
)
from controllers.activations import (
    action_transition,
    dec_bell,
    inc_bell,
    keep_above,
    keep_below,
    keep_inside,
)
from controllers.coordination import AgentTPIK, CoordinatedTPIK, coordinated_tpik
from controllers.solver import LevelData, regularized_pinv, solve_tpik
from controllers.youbot import YouBotKinematics, YouBotState

__all__ = [
    "Action",
    "AgentTPIK",
    "CoordinatedTPIK",
    "Level",
    "LevelData",
    "TPIKSolver",
    "TaskHierarchy",
    "YouBotKinematics",
    "YouBotState",
    "coordinated_tpik",
    "make_action_ac",
    "make_action_am",
    "make_cooperative_hierarchy",
    "make_youbot_hierarchy",
    "action_transition",
    "dec_bell",
    "inc_bell",
    "keep_above",
    "keep_below",
    "keep_inside",
    "regularized_pinv",
    "solve_tpik",
]
