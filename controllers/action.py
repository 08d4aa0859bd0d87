"""Levels, actions over a unified hierarchy, and smooth action transitions (paper sections
2.4, 2.6 and 2.7; TPIK.md sections 5 and 6).

- A :class:`Level` stacks tasks of equal priority (optionally with its own ``lam``/``theta``).
- A :class:`TaskHierarchy` is the *unified* ordered list of levels of a mission (section 2.7:
  every action is obtained from it by deleting entries; one objective may appear twice, at two
  priorities, as two levels sharing a task). It owns preallocated stacked arrays
  ``activation`` (R,), ``jacobian`` (R, 8), ``reference_rate`` (R,) over all its levels, which
  feed the compiled :class:`controllers.TPIKSolver` directly (levels outside the action have zero
  activation and are skipped by the solver).
- An :class:`Action` names the levels of the unified list that it uses, in the same order.
- When the action changes at ``t0``, eq. 4 multiplies every level's task activation by
  ``a_p``: 1 for a level in both actions, ``inc_bell(t - t0; 0, T)`` for an appearing level,
  ``dec_bell(t - t0; 0, T)`` for a disappearing one, 0 otherwise.

Typical cycle::

    h = make_action_am(max_obstacles=1)           # or make_youbot_hierarchy(...)
    h.tasks["tool_position"].set_target(p_goal)
    state.update(q, eta, v, obstacles, time=t)    # kinematics once per cycle
    h.update(state)                               # every task once, stacks filled
    ydot = solver.solve(*h.stack)                 # solver = h.make_solver(...)
    # or the readable path: solve_tpik(h.solver_levels(), ...)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from controllers.tasks import (
    JointLimitsTask,
    ManipulabilityTask,
    ObstacleAvoidanceTask,
    PreferredPoseTask,
    Task,
    ToolAttitudeTask,
    ToolPositionTask,
    ToolVelocityTask,
)
from controllers.tasks.base import N_DOF, dec_bell_scalar, inc_bell_scalar

# Regularization of the manipulability level (TPIK.md section 4): its gradient row is small.
MANIPULABILITY_LAM = 1e-6
MANIPULABILITY_THETA = 1e-4


class Level:
    """Tasks at one priority level (paper section 2.6: stacked ``A_k``, ``J_k``, ``xbar_k``).

    Args:
        name: unique name within a hierarchy.
        tasks: one or more :class:`controllers.tasks.Task`.
        lam, theta: optional regularization override of this level (give both or neither).
    """

    def __init__(self, name: str, tasks: Task | Sequence[Task], lam: float | None = None,
                 theta: float | None = None):
        if isinstance(tasks, Task):
            tasks = [tasks]
        tasks = list(tasks)
        if not tasks or not all(isinstance(t, Task) for t in tasks):
            raise ValueError(f"level {name!r} needs one or more Task objects, got {tasks!r}")
        if (lam is None) != (theta is None):
            raise ValueError(f"level {name!r}: give both lam and theta, or neither")
        if lam is not None and not (math.isfinite(lam) and lam >= 0 and math.isfinite(theta)
                                    and theta > 0):
            raise ValueError(f"level {name!r}: need lam >= 0 and theta > 0, got {lam}, {theta}")
        self.name = str(name)
        self.tasks = tasks
        self.lam = None if lam is None else float(lam)
        self.theta = None if theta is None else float(theta)
        self.dim = sum(t.dim for t in tasks)
        if self.dim == 0:
            raise ValueError(f"level {name!r} has no rows")

    def __repr__(self) -> str:
        return f"Level({self.name!r}, {[t.name for t in self.tasks]}, dim={self.dim})"


class Action:
    """An action (paper section 2.4): an ordered list of level names of a unified hierarchy,
    highest priority first."""

    def __init__(self, name: str, levels: Sequence[str]):
        levels = tuple(str(n) for n in levels)
        if not levels or len(set(levels)) != len(levels):
            raise ValueError(f"action {name!r} needs distinct level names, got {levels!r}")
        self.name = str(name)
        self.levels = levels

    def __repr__(self) -> str:
        return f"Action({self.name!r}, {list(self.levels)})"


class TaskHierarchy:
    """The unified list of levels with the current action and its transition (section 2.7).

    Args:
        levels: the unified list, highest priority first (unique names).
        actions: the actions of the mission; each must list levels in the unified order.
        transition_time: T of the action transitions [s].
        initial: name of the initial action (default the first one); no transition at start.

    Attributes:
        tasks: name -> task (each task updated once per :meth:`update`, even if shared).
        levels, actions, level_sizes, offsets (level k rows: ``offsets[k]:offsets[k+1]``).
        activation (R,), jacobian (R, 8), reference_rate (R,): the stacks (:attr:`stack`).
        transition_factor (n_levels,): the current ``a_p`` of every level.
    """

    def __init__(self, levels: Sequence[Level], actions: Sequence[Action],
                 transition_time: float = 1.0, initial: str | None = None):
        self.levels = list(levels)
        names = [lv.name for lv in self.levels]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"level names must be distinct and non-empty, got {names!r}")
        self.level_index = {n: k for k, n in enumerate(names)}
        self.actions: dict[str, Action] = {}
        for action in actions:
            self.add_action(action)
        if not self.actions:
            raise ValueError("a hierarchy needs at least one action")
        if not (math.isfinite(transition_time) and transition_time > 0):
            raise ValueError(f"transition_time must be > 0, got {transition_time!r}")
        self.transition_time = float(transition_time)
        tasks: dict[str, Task] = {}
        for lv in self.levels:
            for t in lv.tasks:
                if t.name in tasks and tasks[t.name] is not t:
                    raise ValueError(f"two different tasks are named {t.name!r}")
                tasks[t.name] = t
        self.tasks = tasks
        self._unique_tasks = list(tasks.values())
        self.level_sizes = tuple(lv.dim for lv in self.levels)
        self.offsets = np.concatenate([[0], np.cumsum(self.level_sizes)]).astype(np.int64)
        R = int(self.offsets[-1])
        self.activation = np.zeros(R)
        self.jacobian = np.zeros((R, N_DOF))
        self.reference_rate = np.zeros(R)
        self.transition_factor = np.zeros(len(self.levels))
        # Fast gather: the tasks' own arrays become views into one buffer of this hierarchy,
        # so filling the stacks is three np.take calls. A task already bound to another
        # hierarchy keeps its arrays; then this hierarchy copies task by task.
        rows = sum(t.dim for t in self._unique_tasks)
        self._task_a = np.zeros(rows)
        self._task_J = np.zeros((rows, N_DOF))
        self._task_xbar = np.zeros(rows)
        self._fast_gather = all(getattr(t, "_bound_to", None) in (None, self)
                                for t in self._unique_tasks)
        start = {}
        r = 0
        for t in self._unique_tasks:
            start[id(t)] = r
            if self._fast_gather:
                sl = slice(r, r + t.dim)
                self._task_a[sl] = t.activation
                self._task_J[sl] = t.jacobian
                self._task_xbar[sl] = t.reference_rate
                t.activation = self._task_a[sl]
                t.jacobian = self._task_J[sl]
                t.reference_rate = self._task_xbar[sl]
                t._bound_to = self
            r += t.dim
        self._row_task = np.concatenate(
            [np.arange(start[id(t)], start[id(t)] + t.dim) for lv in self.levels
             for t in lv.tasks]).astype(np.int64)
        self._row_level = np.concatenate(
            [np.full(lv.dim, k) for k, lv in enumerate(self.levels)]).astype(np.int64)
        self._row_factor = np.zeros(R)
        # Without shared tasks the stacks' rows are the task buffer's rows: share J and xbar.
        self._identity_rows = self._fast_gather and np.array_equal(self._row_task,
                                                                   np.arange(R))
        if self._identity_rows:
            self.jacobian = self._task_J
            self.reference_rate = self._task_xbar
        # (row start, row end, task) of every task in every level, for the slow gather
        self._slots: list[list[tuple[int, int, Task]]] = []
        for k, lv in enumerate(self.levels):
            r = int(self.offsets[k])
            slots = []
            for t in lv.tasks:
                slots.append((r, r + t.dim, t))
                r += t.dim
            self._slots.append(slots)
        self._select_factors: dict[str, np.ndarray] = {}
        self._select_row_factors: dict[str, np.ndarray] = {}
        self._current: Action | None = None
        self._previous: Action | None = None
        self._t0 = 0.0
        self.set_action(initial or next(iter(self.actions)), time=0.0, transition=False)

    # -- actions ------------------------------------------------------------------------------
    def add_action(self, action: Action) -> None:
        """Register an action; its levels must exist and appear in the unified order."""
        idx = []
        for n in action.levels:
            if n not in self.level_index:
                raise ValueError(f"action {action.name!r}: unknown level {n!r}; levels are "
                                 f"{list(self.level_index)}")
            idx.append(self.level_index[n])
        if idx != sorted(idx):
            raise ValueError(f"action {action.name!r} must list its levels in the unified "
                             f"order {list(self.level_index)}")
        self.actions[action.name] = action

    @property
    def action(self) -> Action:
        """The current action."""
        return self._current

    def set_action(self, action: str | Action, time: float, transition: bool = True) -> None:
        """Switch to ``action`` at ``time`` (t0 of section 2.7). ``transition=False`` switches
        at once (a_p = 1 on its levels, 0 elsewhere). Setting the current action again does
        nothing."""
        if isinstance(action, Action):
            if action.name not in self.actions:
                self.add_action(action)
            action = action.name
        if action not in self.actions:
            raise ValueError(f"unknown action {action!r}; known: {list(self.actions)}")
        new = self.actions[action]
        if self._current is new:
            return
        self._previous = self._current if transition else None
        self._current = new
        self._t0 = float(time)

    def transition_factors(self, time: float, out: np.ndarray | None = None) -> np.ndarray:
        """``a_p`` of every level at ``time`` (eq. 4, section 2.7)."""
        out = np.zeros(len(self.levels)) if out is None else out
        out[:] = 0.0
        elapsed = max(float(time) - self._t0, 0.0)
        T = self.transition_time
        current = self._current.levels
        if self._previous is None:  # initial action, or a switch without transition
            for n in current:
                out[self.level_index[n]] = 1.0
            return out
        previous = self._previous.levels
        for n in current:
            out[self.level_index[n]] = 1.0 if n in previous else inc_bell_scalar(elapsed, 0.0, T)
        for n in previous:
            if n not in current:
                out[self.level_index[n]] = dec_bell_scalar(elapsed, 0.0, T)
        return out

    # -- per cycle ----------------------------------------------------------------------------
    def update(self, state, time: float | None = None) -> None:
        """Update every task once from ``state`` and fill the stacks for the current action
        at ``time`` (default ``state.time``), transitions included."""
        for t in self._unique_tasks:
            t.update(state)
        self.transition_factors(state.time if time is None else time, self.transition_factor)
        self._gather(self.transition_factor)

    def select(self, action: str | Action) -> None:
        """Refill the stacks for another action without recomputing the tasks (a_p = 1 on its
        levels, 0 elsewhere). The cooperative policy solves Am and Ac in the same cycle this
        way; :meth:`update` restores the current action."""
        name = action.name if isinstance(action, Action) else action
        if name not in self.actions:
            raise ValueError(f"unknown action {name!r}; known: {list(self.actions)}")
        factors = self._select_factors.get(name)
        if factors is None:
            factors = np.zeros(len(self.levels))
            for n in self.actions[name].levels:
                factors[self.level_index[n]] = 1.0
            self._select_factors[name] = factors
        self.transition_factor[:] = factors
        row_factor = self._select_row_factors.get(name) if self._identity_rows else None
        if row_factor is None:
            self._gather(factors)
            if self._identity_rows:
                self._select_row_factors[name] = self._row_factor.copy()
            return
        # identity rows: the stacks' J and xbar are the task buffer and the activation is
        # task_a * row factor, as _gather computes it (the same product, bit for bit)
        np.multiply(self._task_a, row_factor, out=self.activation)

    def _gather(self, factors: np.ndarray) -> None:
        a, J, xbar = self.activation, self.jacobian, self.reference_rate
        if self._fast_gather:
            np.take(factors, self._row_level, out=self._row_factor)
            np.take(self._task_a, self._row_task, out=a)
            a *= self._row_factor
            if self._identity_rows:  # jacobian and reference_rate are the task buffer
                return
            np.take(self._task_J, self._row_task, axis=0, out=J)
            np.take(self._task_xbar, self._row_task, out=xbar)
            return
        for k, slots in enumerate(self._slots):
            f = factors[k]
            for r0, r1, t in slots:
                np.multiply(t.activation, f, out=a[r0:r1])
                J[r0:r1] = t.jacobian
                xbar[r0:r1] = t.reference_rate

    @property
    def stack(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(activation, jacobian, reference_rate)`` over all levels, for ``TPIKSolver.solve``."""
        return self.activation, self.jacobian, self.reference_rate

    @property
    def level_lams(self) -> list[float | None]:
        return [lv.lam for lv in self.levels]

    @property
    def level_thetas(self) -> list[float | None]:
        return [lv.theta for lv in self.levels]

    def solver_levels(self, include_inactive: bool = False) -> list[tuple]:
        """The filled levels as ``solve_tpik`` tuples ``(a, J, xbar)`` or
        ``(a, J, xbar, lam, theta)`` (views of the stacks), highest priority first; levels with
        ``a_p = 0`` are left out unless ``include_inactive``."""
        out = []
        for k, lv in enumerate(self.levels):
            if self.transition_factor[k] == 0.0 and not include_inactive:
                continue
            r0, r1 = int(self.offsets[k]), int(self.offsets[k + 1])
            item = (self.activation[r0:r1], self.jacobian[r0:r1], self.reference_rate[r0:r1])
            out.append(item if lv.lam is None else item + (lv.lam, lv.theta))
        return out

    def level_rows(self, name: str) -> slice:
        """Rows of level ``name`` in the stacks."""
        k = self.level_index[name]
        return slice(int(self.offsets[k]), int(self.offsets[k + 1]))

    def make_solver(self, **kwargs):
        """A compiled :class:`controllers.TPIKSolver` for the stacks of this hierarchy, with
        the per-level lam/theta overrides; ``kwargs`` go to its constructor (lam, theta, eta,
        damping_level, velocity_limits)."""
        from controllers._fast import TPIKSolver

        return TPIKSolver(N_DOF, self.level_sizes, level_lams=self.level_lams,
                          level_thetas=self.level_thetas, **kwargs)


# ---------------------------------------------------------------------------------------------
# the YouBot actions of the paper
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


def _levels_for(names: Sequence[str], tasks: Mapping[str, Task]) -> list[Level]:
    out = []
    for n in names:
        if n == "manipulability":
            out.append(Level(n, tasks[n], lam=MANIPULABILITY_LAM, theta=MANIPULABILITY_THETA))
        else:
            out.append(Level(n, tasks[n]))
    return out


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


def make_cooperative_hierarchy(max_obstacles: int = 1,
                               task_params: Mapping[str, Mapping] | None = None
                               ) -> TaskHierarchy:
    """The unified hierarchy of one cooperating YouBot (section 3.2): actions ``Am_velocity``
    (Algorithm 2 line 2) and ``Ac`` (line 12) over :data:`COOPERATIVE_LEVELS`."""
    tasks = youbot_tasks(max_obstacles, task_params)
    tasks = {n: tasks[n] for n in COOPERATIVE_LEVELS}
    return TaskHierarchy(_levels_for(COOPERATIVE_LEVELS, tasks),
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
