"""Levels, actions over a unified hierarchy, and smooth action transitions (paper sections
2.4, 2.6 and 2.7; ``docs/tpik.md`` sections 5 and 6).

- A :class:`Level` stacks tasks of equal priority (optionally with its own ``lam``/``theta``).
- An :class:`Action` names the levels it uses, highest priority first.
- A :class:`TaskHierarchy` is the *unified* ordered list of levels of a mission (section 2.7:
  every action is obtained from it by deleting entries; one objective may appear at two
  priorities, as two levels sharing one task). :meth:`TaskHierarchy.update` computes every
  task once into the hierarchy's task buffer; :meth:`TaskHierarchy.stack` gathers the rows of
  one action (or of the unified list with the current transition factors) into that action's
  :class:`Stack`, the arrays a :class:`controllers.tpik.TPIKSolver` takes.
- When the action changes at ``t0``, eq. 4 multiplies every level's task activation by
  ``a_p``: 1 for a level in both actions, ``inc_bell(t - t0; 0, T)`` for an appearing level,
  ``dec_bell(t - t0; 0, T)`` for a disappearing one, 0 otherwise.

Typical cycle::

    h.update(state, time=t)              # every task once
    s = h.stack("Ac")                    # action Ac's rows, gathered
    ydot = solver.solve(*s.arrays)       # solver = h.make_solver("Ac", ...)

Stacks and task rows are views into buffers the hierarchy owns; copies of a hierarchy (pickle,
``copy.deepcopy``) rebuild them, so a copy works exactly like the original.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from controllers.tpik.activations import dec_bell_scalar, inc_bell_scalar
from controllers.tpik.solver import TPIKSolver
from controllers.tpik.task import Task, TaskRows, check_number

__all__ = ["Action", "Level", "Stack", "TaskHierarchy"]


@njit(cache=True)
def _gather(a, J, x, rows, levels, factors, use_factors, a_out, J_out, x_out):
    """Stack rows ``rows`` of the task buffer ``(a, J, x)`` into the outputs, the activations
    times the factor of each row's level when ``use_factors``."""
    for r in range(rows.shape[0]):
        src = rows[r]
        a_out[r] = a[src] * factors[levels[r]] if use_factors else a[src]
        x_out[r] = x[src]
        for c in range(J.shape[1]):
            J_out[r, c] = J[src, c]


@njit(cache=True)
def _hold_release(a, rows, rate, dt, prev):
    """``a[r] = max(a[r], prev - rate dt)`` on ``rows``; ``prev`` becomes the result."""
    for k in range(rows.shape[0]):
        r = rows[k]
        held = prev[k] - rate[k] * dt
        if a[r] < held:
            a[r] = held
        prev[k] = a[r]


class Level:
    """Tasks at one priority level (paper section 2.6: stacked ``A_k``, ``J_k``, ``xbar_k``).

    Args:
        name: unique name within a hierarchy.
        tasks: one or more :class:`controllers.tpik.Task`.
        lam, theta: optional regularization override of this level (give both or neither).
        eta_weight: the levels below pay ``eta * eta_weight^2`` for using the directions this
            level takes (the control-direction term, ``docs/tpik.md`` section 3); 1: eq. 3.
    """

    def __init__(self, name: str, tasks: Task | Sequence[Task], lam: float | None = None,
                 theta: float | None = None, eta_weight: float = 1.0):
        if isinstance(tasks, Task):
            tasks = [tasks]
        tasks = list(tasks)
        if not tasks or not all(isinstance(t, Task) for t in tasks):
            raise ValueError(f"level {name!r} needs one or more Task objects, got {tasks!r}")
        if len({t.n for t in tasks}) != 1:
            raise ValueError(f"level {name!r}: tasks over different control vectors")
        if (lam is None) != (theta is None):
            raise ValueError(f"level {name!r}: give both lam and theta, or neither")
        if lam is not None and not (math.isfinite(lam) and lam >= 0 and math.isfinite(theta)
                                    and theta > 0):
            raise ValueError(f"level {name!r}: need lam >= 0 and theta > 0, got {lam}, {theta}")
        eta_weight = check_number(f"level {name!r}: eta_weight", eta_weight)
        if not (math.isfinite(eta_weight) and eta_weight >= 0.0):
            raise ValueError(f"level {name!r}: eta_weight must be finite and >= 0, got "
                             f"{eta_weight!r}")
        self.eta_weight = eta_weight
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


class Stack:
    """The stacked rows of some levels: the inputs of one TPIK solve.

    Attributes:
        level_names, level_sizes, level_lams, level_thetas, level_eta_weights: per level,
            highest priority first.
        offsets: level k's rows are ``offsets[k]:offsets[k+1]``.
        activation (R,), jacobian (R, n), reference_rate (R,): the rows.
        top: rows reserved above the levels for a caller's own top level (Algorithm 1 puts the
            vehicle constrained velocity there); ``full_activation`` etc. include them.
    """

    _VIEWS = ("activation", "jacobian", "reference_rate")

    def __init__(self, levels: Sequence[Level], n: int, top: int = 0):
        self.level_names = tuple(lv.name for lv in levels)
        self.level_sizes = tuple(lv.dim for lv in levels)
        self.level_lams = tuple(lv.lam for lv in levels)
        self.level_thetas = tuple(lv.theta for lv in levels)
        self.level_eta_weights = tuple(lv.eta_weight for lv in levels)
        self.offsets = np.concatenate([[0], np.cumsum(self.level_sizes)]).astype(np.int64)
        self.n = int(n)
        self.top = int(top)
        R = int(self.offsets[-1])
        self.full_activation = np.zeros(R + self.top)
        self.full_jacobian = np.zeros((R + self.top, self.n))
        self.full_reference_rate = np.zeros(R + self.top)
        self._bind()

    def _bind(self) -> None:
        t = self.top
        self.activation = self.full_activation[t:]
        self.jacobian = self.full_jacobian[t:]
        self.reference_rate = self.full_reference_rate[t:]

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind()

    @property
    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(activation, jacobian, reference_rate)``, for :meth:`TPIKSolver.solve`."""
        return self.activation, self.jacobian, self.reference_rate

    def level_rows(self, name: str) -> slice:
        """Rows of level ``name`` (without the top rows)."""
        k = self.level_names.index(name)
        return slice(int(self.offsets[k]), int(self.offsets[k + 1]))

    def levels(self, include_inactive: bool = False) -> list[tuple]:
        """The levels as :func:`controllers.tpik.solve_tpik` tuples (views), highest first;
        all-zero levels are left out unless ``include_inactive``."""
        out = []
        for k, _ in enumerate(self.level_names):
            r0, r1 = int(self.offsets[k]), int(self.offsets[k + 1])
            a = self.activation[r0:r1]
            if not include_inactive and not a.any():
                continue
            item = (a, self.jacobian[r0:r1], self.reference_rate[r0:r1])
            lam = self.level_lams[k]
            out.append(item if lam is None else item + (lam, self.level_thetas[k]))
        return out

    def make_solver(self, *, with_top: bool = False, **kwargs) -> TPIKSolver:
        """A :class:`TPIKSolver` of this stack's shape (``with_top``: the top rows as one more
        level above the others, with the solver-wide regularization); ``kwargs`` go to its
        constructor (lam, theta, eta, damping_level, velocity_limits, backend)."""
        sizes, lams, thetas = self.level_sizes, self.level_lams, self.level_thetas
        weights = self.level_eta_weights
        if with_top:
            if not self.top:
                raise ValueError("with_top: this stack reserves no top rows")
            sizes, lams, thetas = (self.top,) + sizes, (None,) + lams, (None,) + thetas
            weights = (1.0,) + weights
        return TPIKSolver(self.n, sizes, level_lams=lams, level_thetas=thetas,
                          level_eta_weights=weights, **kwargs)


class TaskHierarchy:
    """The unified list of levels with its actions and the current action transition.

    Args:
        levels: the unified list, highest priority first (unique names).
        actions: the actions of the mission; each must list levels in the unified order.
        transition_time: T of the action transitions [s].
        initial: name of the initial action (default the first one); no transition at start.

    Attributes:
        tasks: name -> task (each updated once per :meth:`update`, even if in two levels).
        levels, actions, level_index.
        transition_factor (n_levels,): ``a_p`` of every level at the last :meth:`update`.
    """

    def __init__(self, levels: Sequence[Level], actions: Sequence[Action],
                 transition_time: float = 1.0, initial: str | None = None):
        self.levels = list(levels)
        names = [lv.name for lv in self.levels]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"level names must be distinct and non-empty, got {names!r}")
        if len({lv.tasks[0].n for lv in self.levels}) != 1:
            raise ValueError("all levels must act on the same control vector")
        self.n = self.levels[0].tasks[0].n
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
        # the task buffer: every task's rows once, in the order of self.tasks
        self._task_start: dict[str, int] = {}
        r = 0
        for name, t in tasks.items():
            self._task_start[name] = r
            r += t.dim
        self._buffer = TaskRows.zeros(r, self.n)
        self._stacks: dict[tuple[str | None, int], tuple[Stack, np.ndarray, np.ndarray]] = {}
        self.transition_factor = np.zeros(len(self.levels))
        self._current: Action | None = None
        self._previous: Action | None = None
        self._t0 = 0.0
        self._factors_valid = False
        # the activation release limit (:meth:`update`): the rows of the tasks that have one,
        # their largest fall per second, and their activations of the last limited update
        rel = [(r, t.dim, float(t.release_rate))
               for t, r in zip(tasks.values(), self._task_start.values(), strict=True)]
        rel = [(r, m, rate) for r, m, rate in rel if math.isfinite(rate)]
        self._release_rows = np.concatenate(
            [np.arange(r, r + m) for r, m, _ in rel]).astype(np.int64) if rel else None
        self._release_rate = np.concatenate(
            [np.full(m, rate) for _, m, rate in rel]) if rel else None
        self._release_prev: np.ndarray | None = None
        self._bind()
        self.set_action(initial or next(iter(self.actions)), time=0.0, transition=False)

    # -- views into the task buffer (rebuilt on unpickling) -----------------------------------
    def _bind(self) -> None:
        a, J, x = self._buffer
        self._task_rows = {
            name: TaskRows(a[r:r + t.dim], J[r:r + t.dim], x[r:r + t.dim])
            for (name, t), r in zip(self.tasks.items(), self._task_start.values(), strict=True)}
        self._update_list = [(t, self._task_rows[name]) for name, t in self.tasks.items()]

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("_task_rows", "_update_list")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind()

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
        self._factors_valid = False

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
    @property
    def has_release_limit(self) -> bool:
        """Whether a task of this hierarchy has a finite ``release_rate``."""
        return self._release_rows is not None

    def reset_release(self) -> None:
        """Forget the activations the release limit holds (a new episode)."""
        self._release_prev = None

    def update(self, state, time: float | None = None, dt: float | None = None) -> None:
        """Compute every task once from ``state`` and the transition factors at ``time``
        (default ``state.time``).

        ``dt`` [s], the time since the last update: where given, the activation of every task
        row with a finite ``release_rate`` (per second) falls at most ``release_rate * dt``
        below its value of the last such update, ``a_k = max(a(x_k), a_{k-1} - r dt)``; it
        rises as fast as eq. 2 says (``docs/tpik.md`` section 2). Call it once per cycle; the
        first update after :meth:`reset_release` is not limited."""
        for task, rows in self._update_list:
            task.update(state, rows)
        if dt is not None and self._release_rows is not None:
            self._limit_release(float(dt))
        if not self._factors_valid:  # constant outside a transition: computed once
            t = state.time if time is None else time
            self.transition_factors(t, self.transition_factor)
            self._factors_valid = self._previous is None or \
                t - self._t0 >= self.transition_time

    def _limit_release(self, dt: float) -> None:
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt: must be a finite number >= 0, got {dt!r}")
        if self._release_prev is None:  # the first update: nothing to hold yet
            self._release_prev = self._buffer.activation[self._release_rows].copy()
            return
        _hold_release(self._buffer.activation, self._release_rows, self._release_rate, dt,
                      self._release_prev)

    def update_task(self, name: str, state) -> TaskRows:
        """Recompute one task (e.g. after changing its reference) and return its rows."""
        return self.tasks[name].update(state, self._task_rows[name])

    def rows(self, name: str) -> TaskRows:
        """The rows of task ``name`` at its last update (views: copy them to keep them)."""
        return self._task_rows[name]

    def stack(self, action: str | None = None, *, top: int = 0) -> Stack:
        """The rows of ``action`` gathered from the tasks' last update into that action's own
        :class:`Stack` (the same object every call, refilled; activations times 1), or, with
        ``action=None``, the unified list with the transition factors of the last
        :meth:`update` (levels outside the transition have zero activation). ``top``: rows
        reserved above the levels (:class:`Stack`)."""
        key = (action, int(top))
        entry = self._stacks.get(key)
        if entry is None:
            entry = self._stacks[key] = self._new_stack(action, int(top))
        stack, row_task, row_level = entry
        a, J, x = self._buffer
        _gather(a, J, x, row_task, row_level, self.transition_factor, action is None,
                stack.activation, stack.jacobian, stack.reference_rate)
        return stack

    def _new_stack(self, action: str | None, top: int):
        if action is None:
            levels = self.levels
        else:
            if action not in self.actions:
                raise ValueError(f"unknown action {action!r}; known: {list(self.actions)}")
            levels = [self.levels[self.level_index[n]] for n in self.actions[action].levels]
        stack = Stack(levels, self.n, top)
        row_task = np.concatenate([np.arange(self._task_start[t.name],
                                             self._task_start[t.name] + t.dim)
                                   for lv in levels for t in lv.tasks]).astype(np.int64)
        row_level = np.concatenate([np.full(lv.dim, self.level_index[lv.name])
                                    for lv in levels]).astype(np.int64)
        return stack, row_task, row_level

    def make_solver(self, action: str | None = None, *, top: int = 0, **kwargs) -> TPIKSolver:
        """A :class:`TPIKSolver` for :meth:`stack` ``(action, top=top)`` (with the top rows as
        its first level when ``top``); ``kwargs`` go to its constructor."""
        key = (action, int(top))
        if key not in self._stacks:
            self._stacks[key] = self._new_stack(action, int(top))
        return self._stacks[key][0].make_solver(with_top=bool(top), **kwargs)
