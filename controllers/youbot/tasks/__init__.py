"""The YouBot's control tasks, one small class per file (paper sections 2.3-2.5, 2.8;
``docs/tpik.md`` section 5). Each fills its rows (activation, Jacobian over
``ydot = [qdot_1..5, vx, vy, wz]``, reference rate) from a
:class:`controllers.youbot.YouBotState`.
"""

from controllers.youbot.tasks.joint_limits import JointLimitsTask
from controllers.youbot.tasks.manipulability import ManipulabilityTask
from controllers.youbot.tasks.obstacle_avoidance import ObstacleAvoidanceTask
from controllers.youbot.tasks.preferred_pose import PreferredPoseTask
from controllers.youbot.tasks.tool_attitude import ToolAttitudeTask, orientation_error
from controllers.youbot.tasks.tool_position import ToolPositionTask
from controllers.youbot.tasks.tool_velocity import ToolVelocityTask
from controllers.youbot.tasks.vehicle_velocity import VehicleConstrainedVelocityTask

__all__ = [
    "JointLimitsTask",
    "ManipulabilityTask",
    "ObstacleAvoidanceTask",
    "PreferredPoseTask",
    "ToolAttitudeTask",
    "ToolPositionTask",
    "ToolVelocityTask",
    "VehicleConstrainedVelocityTask",
    "orientation_error",
]
