"""The YouBot's actions of the paper: Am (section 2.4) and Ac (section 3.2, step 8), over
unified hierarchies of the YouBot tasks (``docs/tpik.md`` sections 5-6).

- :func:`youbot_tasks`: one instance of every task, with per-task parameter overrides.
- :func:`make_action_am` / :func:`make_action_ac`: a hierarchy holding exactly that action.
- :func:`make_youbot_hierarchy`: the unified list with Am, its velocity form and Ac (for
  missions that switch between them with the transitions of section 2.7).
- :func:`make_cooperative_hierarchy`: what one cooperating agent solves every cycle: action
  ``Am_velocity`` (Algorithm 2 line 2) and ``Ac`` (line 12), sharing every task but the two
  tool-velocity levels.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType

from controllers.tpik import Action, Level, Task, TaskHierarchy, check_number
from controllers.youbot.tasks import (
    JointLimitsTask,
    ManipulabilityTask,
    ObstacleAvoidanceTask,
    PreferredPoseTask,
    ToolAttitudeTask,
    ToolPositionTask,
    ToolVelocityTask,
)

__all__ = [
    "AC_LEVELS",
    "AM_LEVELS",
    "AM_VELOCITY_LEVELS",
    "COOPERATIVE_LEVELS",
    "COOPERATIVE_TASK_DEFAULTS",
    "JOINT_LIMITS_ETA_WEIGHT",
    "MANIPULABILITY_LAM",
    "MANIPULABILITY_THETA",
    "UNIFIED_LEVELS",
    "level_regularization",
    "make_action_ac",
    "make_action_am",
    "make_cooperative_hierarchy",
    "make_youbot_hierarchy",
    "youbot_tasks",
]

#: Regularization of the manipulability level (``docs/tpik.md`` section 4): its gradient row
#: is small (|dmu/dq|^2 ~ 1e-4), so its band is theta = 1e-4; lam = theta^2 as on every other
#: level, since a larger lam switches the level on within the last few percent of its band
#: (the output's jumps of ``docs/results/continuity.md``).
MANIPULABILITY_LAM = 1e-8
MANIPULABILITY_THETA = 1e-4
#: The joint-limit level's weight in the control-direction term (``docs/tpik.md`` sections 3
#: and 4.1): the levels below pay eta * 0.2^2 = 0.4, not eta = 10, for keeping a joint that
#: has entered its band. At full activation the joint is held as before; in between the tool
#: level hands the joint over across the band instead of within its first few percent, which
#: was the largest per-cycle jump of the cooperative velocity left in the obstacle scenes
#: (youbot_b's wrist pitch, ``docs/results/continuity.md``).
JOINT_LIMITS_ETA_WEIGHT = 0.2

# ---------------------------------------------------------------------------------------------
AM_LEVELS = ("joint_limits", "obstacle_avoidance", "manipulability", "tool_position",
             "tool_attitude", "preferred_pose")
"""Action Am (section 2.4): o1 joint limits, o2 obstacle avoidance, o3 manipulability,
o4 tool position, o5 tool attitude, o6 preferred pose."""
AM_VELOCITY_LEVELS = ("joint_limits", "obstacle_avoidance", "manipulability", "tool_velocity",
                      "preferred_pose")
"""Am with o4 + o5 non-reactive (teleoperation, the cooperative phase): tool velocity tracking."""
AC_LEVELS = ("constrained_tool_velocity", "joint_limits", "obstacle_avoidance", "manipulability",
             "preferred_pose")
"""Action Ac (section 3.2, step 8): constrained tool velocity on top, then the safety and
optimization objectives."""
UNIFIED_LEVELS = ("constrained_tool_velocity", "joint_limits", "obstacle_avoidance",
                  "manipulability", "tool_position", "tool_attitude", "tool_velocity",
                  "preferred_pose")


def youbot_tasks(max_obstacles: int = 1, task_params: Mapping[str, Mapping] | None = None
                 ) -> dict[str, Task]:
    """One instance of every YouBot task, keyed by level name. ``task_params`` maps a name to
    constructor keyword arguments, e.g. ``{"tool_position": {"gain": 2.0}}``."""
    params = {k: dict(v) for k, v in (task_params or {}).items()}
    unknown = set(params) - set(UNIFIED_LEVELS)
    if unknown:
        raise ValueError(f"unknown task names in task_params: {sorted(unknown)}")
    tasks: dict[str, Task] = {
        "constrained_tool_velocity": ToolVelocityTask(**params.get(
            "constrained_tool_velocity", {})),
        "joint_limits": JointLimitsTask(**params.get("joint_limits", {})),
        "obstacle_avoidance": ObstacleAvoidanceTask(
            max_obstacles=max_obstacles, **params.get("obstacle_avoidance", {})),
        "manipulability": ManipulabilityTask(**params.get("manipulability", {})),
        "tool_position": ToolPositionTask(**params.get("tool_position", {})),
        "tool_attitude": ToolAttitudeTask(**params.get("tool_attitude", {})),
        "tool_velocity": ToolVelocityTask(**params.get("tool_velocity", {})),
        "preferred_pose": PreferredPoseTask(**params.get("preferred_pose", {})),
    }
    for name, t in tasks.items():
        t.name = name
    return tasks


def level_regularization(overrides: Mapping[str, Mapping] | None = None
                         ) -> dict[str, tuple[float | None, float | None, float]]:
    """Per-level ``(lam, theta, eta_weight)`` of the YouBot hierarchies: the manipulability
    level's (:data:`MANIPULABILITY_LAM`, :data:`MANIPULABILITY_THETA`), every other level the
    solver's (None); every ``eta_weight`` 1 (eq. 3 as written) but the joint-limit level's
    (:data:`JOINT_LIMITS_ETA_WEIGHT`); ``overrides`` maps a level
    name to ``{"lam": ..., "theta": ..., "eta_weight": ...}`` (any of them; a level without
    its own lam/theta needs both). Unknown level names or keys and bad values raise ValueError
    naming them."""
    out: dict[str, tuple[float | None, float | None, float]] = {
        n: (None, None, 1.0) for n in UNIFIED_LEVELS + ("constrained_tool_velocity",)}
    out["manipulability"] = (MANIPULABILITY_LAM, MANIPULABILITY_THETA, 1.0)
    out["joint_limits"] = (None, None, JOINT_LIMITS_ETA_WEIGHT)
    keys = {"lam", "theta", "eta_weight"}
    if overrides is not None and not isinstance(overrides, Mapping):
        # a config file's "level_regularization": 3 or [..] had no .items(): AttributeError
        raise ValueError(f"level_regularization: expected a mapping of level names to "
                         f"{{'lam', 'theta', 'eta_weight'}}, got {overrides!r}")
    for name, kw in (overrides or {}).items():
        if name not in out:
            raise ValueError(f"level_regularization: unknown level {name!r}; known: "
                             f"{sorted(out)}")
        lam0, theta0, w0 = out[name]
        if not isinstance(kw, Mapping) or not kw or set(kw) - keys:
            raise ValueError(f"level_regularization[{name!r}]: expected a mapping with any of "
                             f"'lam', 'theta', 'eta_weight', got {kw!r}")
        if lam0 is None and ({"lam", "theta"} & set(kw)) and not {"lam", "theta"} <= set(kw):
            raise ValueError(f"level_regularization[{name!r}]: give both 'lam' and 'theta' "
                             f"(this level has no own values to keep one of), got {kw!r}")
        where = f"level_regularization[{name!r}]"
        lam = None if "lam" not in kw and lam0 is None else \
            check_number(f"{where}.lam", kw.get("lam", lam0))
        theta = None if "theta" not in kw and theta0 is None else \
            check_number(f"{where}.theta", kw.get("theta", theta0))
        w = check_number(f"{where}.eta_weight", kw.get("eta_weight", w0))
        if lam is not None and not (math.isfinite(lam) and lam >= 0.0 and math.isfinite(theta)
                                    and theta > 0.0):
            raise ValueError(f"level_regularization[{name!r}]: need lam >= 0 and theta > 0, "
                             f"got {lam}, {theta}")
        if not (math.isfinite(w) and w >= 0.0):
            raise ValueError(f"level_regularization[{name!r}]: eta_weight must be finite and "
                             f">= 0, got {kw.get('eta_weight')!r}")
        out[name] = (lam, theta, w)
    return out


def _levels_for(names: Sequence[str], tasks: Mapping[str, Task],
                regularization: Mapping[str, Mapping] | None = None) -> list[Level]:
    reg = level_regularization(regularization)
    return [Level(n, tasks[n], lam=reg[n][0], theta=reg[n][1], eta_weight=reg[n][2])
            for n in names]


def make_youbot_hierarchy(max_obstacles: int = 1, initial: str = "Am",
                          transition_time: float = 1.0,
                          task_params: Mapping[str, Mapping] | None = None) -> TaskHierarchy:
    """The unified hierarchy of one YouBot with the actions ``Am``, ``Am_velocity`` and
    ``Ac`` (levels: :data:`UNIFIED_LEVELS`)."""
    tasks = youbot_tasks(max_obstacles, task_params)
    return TaskHierarchy(
        _levels_for(UNIFIED_LEVELS, tasks),
        [Action("Am", AM_LEVELS), Action("Am_velocity", AM_VELOCITY_LEVELS),
         Action("Ac", AC_LEVELS)],
        transition_time=transition_time, initial=initial)


COOPERATIVE_LEVELS = ("constrained_tool_velocity", "joint_limits", "obstacle_avoidance",
                      "manipulability", "tool_velocity", "preferred_pose")
"""Unified list of a cooperating agent: Am in velocity mode and Ac share every task but the
two tool-velocity levels."""


#: Where a cooperating agent's tasks differ from the tasks' own defaults (which the single
#: robot keeps). The manipulability activation falls at most 0.2 per second (the release limit,
#: ``docs/tpik.md`` section 2), so that the tool-velocity level takes back the weak direction
#: that the manipulability level held over half a second instead of a few cycles: the
#: cooperative velocity's largest per-cycle jumps (``docs/results/continuity.md``). A key given
#: in ``task_params`` overrides its entry here (``"release_rate": null``: no limit).
COOPERATIVE_TASK_DEFAULTS: Mapping[str, Mapping] = MappingProxyType({
    "manipulability": MappingProxyType({"release_rate": 0.2}),
})


def make_cooperative_hierarchy(max_obstacles: int = 1,
                               task_params: Mapping[str, Mapping] | None = None,
                               level_regularization: Mapping[str, Mapping] | None = None
                               ) -> TaskHierarchy:
    """The unified hierarchy of one cooperating YouBot (section 3.2): actions ``Am_velocity``
    (Algorithm 2 line 2) and ``Ac`` (line 12) over :data:`COOPERATIVE_LEVELS`, with the
    task parameters :data:`COOPERATIVE_TASK_DEFAULTS` under ``task_params``
    (``level_regularization``: per-level ``lam``/``theta`` overrides,
    :func:`level_regularization`)."""
    params = {k: dict(v) for k, v in COOPERATIVE_TASK_DEFAULTS.items()}
    for name, kw in (task_params or {}).items():
        params.setdefault(name, {}).update(kw)
    tasks = youbot_tasks(max_obstacles, params)
    tasks = {n: tasks[n] for n in COOPERATIVE_LEVELS}
    return TaskHierarchy(_levels_for(COOPERATIVE_LEVELS, tasks, level_regularization),
                         [Action("Am_velocity", AM_VELOCITY_LEVELS), Action("Ac", AC_LEVELS)])


def make_action_am(max_obstacles: int = 1, velocity_mode: bool = False,
                   task_params: Mapping[str, Mapping] | None = None) -> TaskHierarchy:
    """A hierarchy holding exactly action Am (section 2.4; levels of 5, K, 1, 3, 3, 5 rows), or
    with ``velocity_mode`` its non-reactive form (tool velocity tracking as o4 + o5)."""
    tasks = youbot_tasks(max_obstacles, task_params)
    names = AM_VELOCITY_LEVELS if velocity_mode else AM_LEVELS
    return TaskHierarchy(_levels_for(names, tasks), [Action("Am", names)])


def make_action_ac(max_obstacles: int = 1,
                   task_params: Mapping[str, Mapping] | None = None) -> TaskHierarchy:
    """A hierarchy holding exactly action Ac (section 3.2, step 8): constrained tool velocity
    tracking (6 rows) on top, then joint limits, obstacle avoidance, manipulability, preferred
    pose. Set the twist with ``h.tasks["constrained_tool_velocity"].set_reference(x)``."""
    tasks = youbot_tasks(max_obstacles, task_params)
    return TaskHierarchy(_levels_for(AC_LEVELS, tasks), [Action("Ac", AC_LEVELS)])
