"""The task-priority inverse kinematics library, robot-agnostic (paper section 2).

- :mod:`~controllers.tpik.activations`: the raised-cosine bells of eqs. 2 and 4, bands, and the
  action transition factor of section 2.7.
- :mod:`~controllers.tpik.task`: the :class:`Task` base (its rows: activation, Jacobian,
  reference rate).
- :mod:`~controllers.tpik.hierarchy`: :class:`Level`, :class:`Action`, :class:`TaskHierarchy`
  (the unified list with action transitions) and :class:`Stack` (one solve's inputs).
- :mod:`~controllers.tpik.solver`: :class:`TPIKSolver` and :func:`solve_tpik` (eq. 3, the
  compiled path by default).
- :mod:`~controllers.tpik.reference`: the readable numpy reference (:func:`regularized_pinv`,
  the recursion).
- :mod:`~controllers.tpik.coordination`: vehicle-arm coordination (Algorithm 1) with two
  explicit solvers.

The algorithm and its parameters: ``docs/tpik.md``.
"""

from controllers.tpik.activations import (
    action_transition,
    dec_bell,
    inc_bell,
    keep_above,
    keep_below,
    keep_inside,
)
from controllers.tpik.coordination import (
    VehicleArmCoordination,
    coordinated_tpik,
    vehicle_constrained_jacobian,
)
from controllers.tpik.hierarchy import Action, Level, Stack, TaskHierarchy
from controllers.tpik.reference import regularized_pinv
from controllers.tpik.solver import BACKENDS, LevelData, SolverSettings, TPIKSolver, solve_tpik
from controllers.tpik.task import (
    Task,
    TaskRows,
    check_bool,
    check_number,
    check_positive,
    check_release_rate,
    saturate,
    saturate_compiled,
)

__all__ = [
    "BACKENDS",
    "Action",
    "Level",
    "LevelData",
    "SolverSettings",
    "Stack",
    "TPIKSolver",
    "Task",
    "TaskHierarchy",
    "TaskRows",
    "VehicleArmCoordination",
    "action_transition",
    "check_bool",
    "check_number",
    "check_positive",
    "check_release_rate",
    "coordinated_tpik",
    "dec_bell",
    "inc_bell",
    "keep_above",
    "keep_below",
    "keep_inside",
    "regularized_pinv",
    "saturate",
    "saturate_compiled",
    "solve_tpik",
    "vehicle_constrained_jacobian",
]
