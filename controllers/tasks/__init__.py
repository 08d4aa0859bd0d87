"""Control tasks, one small class per file (paper sections 2.3-2.5, 2.8; TPIK.md section 5).

Every task fills ``activation`` (m,), ``jacobian`` (m, 8) and ``reference_rate`` (m,) from a
:class:`controllers.youbot.YouBotState` in :meth:`Task.update`.
"""

from controllers.tasks.base import Task, dec_bell_scalar, inc_bell_scalar, saturate
from controllers.tasks.joint_limits import JointLimitsTask
from controllers.tasks.manipulability import ManipulabilityTask
from controllers.tasks.obstacle_avoidance import ObstacleAvoidanceTask
from controllers.tasks.preferred_pose import PreferredPoseTask
from controllers.tasks.tool_attitude import ToolAttitudeTask, orientation_error
from controllers.tasks.tool_position import ToolPositionTask
from controllers.tasks.tool_velocity import ToolVelocityTask
from controllers.tasks.vehicle_velocity import VehicleConstrainedVelocityTask

__all__ = [
    "JointLimitsTask",
    "ManipulabilityTask",
    "ObstacleAvoidanceTask",
    "PreferredPoseTask",
    "Task",
    "ToolAttitudeTask",
    "ToolPositionTask",
    "ToolVelocityTask",
    "VehicleConstrainedVelocityTask",
    "dec_bell_scalar",
    "inc_bell_scalar",
    "orientation_error",
    "saturate",
]
