"""The KUKA YouBot in the controllers: its parameters, kinematic model, tasks and actions.

- :mod:`~controllers.youbot.params`: the robot's numbers (from :mod:`youbot_description`).
- :mod:`~controllers.youbot.kinematics`: :class:`YouBotKinematics` (tool pose, 6x8 tool
  Jacobian, manipulability and its gradient) and :class:`YouBotState`.
- :mod:`~controllers.youbot.tasks`: the tasks of actions Am and Ac, one class per file.
- :mod:`~controllers.youbot.actions`: Am, Ac and the hierarchies built from them.
- :mod:`~controllers.youbot.reach`: the single-robot reach policy.
- :mod:`~controllers.youbot.cooperative`: one cooperating agent's TPIKs (Algorithm 2).
"""

from controllers.youbot.actions import (
    COOPERATIVE_TASK_DEFAULTS,
    JOINT_LIMITS_ETA_WEIGHT,
    level_regularization,
    make_action_ac,
    make_action_am,
    make_cooperative_hierarchy,
    make_youbot_hierarchy,
    youbot_tasks,
)
from controllers.youbot.cooperative import CooperativeYouBotTPIK
from controllers.youbot.kinematics import (
    YouBotKinematics,
    YouBotState,
    obstacles_from_observation,
    quat_to_rotation,
)
from controllers.youbot.reach import ReachTPIKPolicy

__all__ = [
    "COOPERATIVE_TASK_DEFAULTS",
    "JOINT_LIMITS_ETA_WEIGHT",
    "CooperativeYouBotTPIK",
    "ReachTPIKPolicy",
    "YouBotKinematics",
    "YouBotState",
    "level_regularization",
    "make_action_ac",
    "make_action_am",
    "make_cooperative_hierarchy",
    "make_youbot_hierarchy",
    "obstacles_from_observation",
    "quat_to_rotation",
    "youbot_tasks",
]
