"""Vehicle-arm coordination (paper section 2.8, Algorithm 1; TPIK.md section 7).

1. TPIK 1 on the whole hierarchy: keep only the base part ``v1`` of ``ydot1``.
2. TPIK 2 with the non-reactive vehicle constrained velocity task on top (eqs. 5-6:
   ``J = [0 I_3]``, ``xbar = v`` measured): keep the arm part ``qdot2``, which compensates for
   a base that does not do what it was told.
3. Output ``[qdot2; v1]``.

Multi-rate option: TPIK 1 (the vehicle part) every ``vehicle_period``-th call only, TPIK 2 every
call (the arm at the higher rate).

Two forms: :func:`coordinated_tpik` (readable; ``solve_tpik`` tuples) and
:class:`CoordinatedTPIK` (preallocated stacks over a :class:`TaskHierarchy`, compiled solver).

Regularization matters here: ``theta`` acts on singular values of ``M`` (squares of the task's
own), and the arm alone has linear singular values of ~0.1 m/rad, so with the default
``theta = 1e-2`` TPIK 2 damps the tool-position level and does not reproduce TPIK 1 even when
the base does exactly ``v1`` (exact with ``lam = 0``; to ~1e-8 with ``theta = 1e-4``).
In the lagging-base test of ``tests/test_coordination.py`` the coordination lowers the mean
tool error either way, but its final error is lower only with the smaller theta.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controllers.solver import solve_tpik
from controllers.tasks.base import N_DOF

N_ARM = 5
VCV_JACOBIAN = np.hstack([np.zeros((3, N_ARM)), np.eye(3)])
"""Jacobian of the vehicle constrained velocity task (eq. 6) for the YouBot."""


def _check_v(base_velocity) -> np.ndarray:
    v = np.asarray(base_velocity, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"measured base velocity must be a finite (3,) vector, got "
                         f"{base_velocity!r}")
    return v


def coordinated_tpik(levels: Sequence, base_velocity, *, return_parts: bool = False,
                     **solver_kwargs):
    """Algorithm 1 with :func:`controllers.solve_tpik`.

    Args:
        levels: the action's ``(a, J, xbar[, lam, theta])`` levels (n = 8), highest first.
        base_velocity: measured base velocity ``v`` [vx, vy, wz] (base frame).
        return_parts: also return ``ydot1`` and ``ydot2``.
        solver_kwargs: passed to both ``solve_tpik`` calls (lam, theta, eta, damping_level,
            velocity_limits, backend).

    Returns:
        ``ydot = [qdot2; v1]`` (8,), or ``(ydot, ydot1, ydot2)``.
    """
    v = _check_v(base_velocity)
    levels = list(levels)
    ydot1 = solve_tpik(levels, **solver_kwargs)
    ydot2 = solve_tpik([(np.ones(3), VCV_JACOBIAN, v)] + levels, **solver_kwargs)
    ydot = np.concatenate([ydot2[:N_ARM], ydot1[N_ARM:]])
    return (ydot, ydot1, ydot2) if return_parts else ydot


class CoordinatedTPIK:
    """Algorithm 1 over a :class:`controllers.action.TaskHierarchy`, without allocation.

    The solver sees one stack: the vehicle constrained velocity level (3 rows) on top of the
    hierarchy's levels. TPIK 1 runs it with that level's activation at 0 (skipped), TPIK 2 at 1.

    Args:
        hierarchy: the action's hierarchy; call ``hierarchy.update(state)`` (or ``select``)
            before :meth:`solve` in every cycle.
        vehicle_period: run TPIK 1 every this many calls (1: every call); in between the last
            ``v1`` is kept.
        backend: "fast" (compiled :class:`controllers.TPIKSolver`) or "numpy"
            (:func:`controllers.solve_tpik`, the reference).
        solver_kwargs: lam, theta, eta, damping_level, velocity_limits of both TPIKs.

    Attributes after :meth:`solve`: ``ydot`` (the output), ``ydot1``, ``ydot2`` (8,) each;
    ``ydot1`` is the last TPIK-1 solution.
    """

    def __init__(self, hierarchy, *, vehicle_period: int = 1, backend: str = "fast",
                 **solver_kwargs):
        if int(vehicle_period) != vehicle_period or vehicle_period < 1:
            raise ValueError(f"vehicle_period must be a positive integer, got {vehicle_period!r}")
        if backend not in ("fast", "numpy"):
            raise ValueError(f"backend must be 'fast' or 'numpy', got {backend!r}")
        self.hierarchy = hierarchy
        self.vehicle_period = int(vehicle_period)
        self.backend = backend
        self.solver_kwargs = dict(solver_kwargs)
        R = len(hierarchy.activation)
        self.activation = np.zeros(R + 3)
        self.jacobian = np.zeros((R + 3, N_DOF))
        self.jacobian[:3] = VCV_JACOBIAN
        self.reference_rate = np.zeros(R + 3)
        self.ydot = np.zeros(N_DOF)
        self.ydot1 = np.zeros(N_DOF)
        self.ydot2 = np.zeros(N_DOF)
        self._calls = 0
        if backend == "fast":
            from controllers._fast import TPIKSolver

            self._solver = TPIKSolver(
                N_DOF, (3,) + tuple(hierarchy.level_sizes),
                level_lams=[None] + hierarchy.level_lams,
                level_thetas=[None] + hierarchy.level_thetas, **self.solver_kwargs)

    def reset(self) -> None:
        """Forget the last TPIK-1 solution (the next call runs TPIK 1)."""
        self._calls = 0
        self.ydot1[:] = 0.0

    def _solve(self, out: np.ndarray) -> None:
        if self.backend == "fast":
            # the stacks are this object's own arrays, of the solver's shapes
            self._solver.solve_prepared(self.activation, self.jacobian, self.reference_rate,
                                        out=out)
            return
        h = self.hierarchy
        levels = []
        if self.activation[0] > 0.0:
            levels.append((self.activation[:3], self.jacobian[:3], self.reference_rate[:3]))
        for k, lv in enumerate(h.levels):
            if h.transition_factor[k] == 0.0:
                continue
            r0, r1 = int(h.offsets[k]) + 3, int(h.offsets[k + 1]) + 3
            item = (self.activation[r0:r1], self.jacobian[r0:r1], self.reference_rate[r0:r1])
            levels.append(item if lv.lam is None else item + (lv.lam, lv.theta))
        out[:] = solve_tpik(levels, **self.solver_kwargs)

    def solve(self, base_velocity) -> np.ndarray:
        """``[qdot2; v1]`` for the hierarchy's current stacks and the measured base velocity
        ``v`` (base frame). Returns the internal ``ydot`` array (copy it to keep it)."""
        return self.solve_prepared(_check_v(base_velocity))

    def solve_prepared(self, v: np.ndarray, reference_rate1: np.ndarray | None = None
                       ) -> np.ndarray:
        """:meth:`solve` for a ``v`` known to be a finite float64 (3,) vector (no check).

        ``reference_rate1``: the hierarchy's reference rates for TPIK 1 only (finite, of the
        hierarchy's row count); TPIK 2 then uses the hierarchy's own. The cooperative policy's
        arm agreement drives the base (TPIK 1) with the cooperative velocity and the arm
        (TPIK 2) with the twist every arm can produce this cycle."""
        h = self.hierarchy
        self.activation[3:] = h.activation
        self.jacobian[3:] = h.jacobian
        self.reference_rate[3:] = h.reference_rate if reference_rate1 is None \
            else reference_rate1
        if self._calls % self.vehicle_period == 0:
            self.activation[:3] = 0.0
            self._solve(self.ydot1)
        self._calls += 1
        self.activation[:3] = 1.0
        self.reference_rate[:3] = v
        if reference_rate1 is not None:
            self.reference_rate[3:] = h.reference_rate
        self._solve(self.ydot2)
        self.ydot[:N_ARM] = self.ydot2[:N_ARM]
        self.ydot[N_ARM:] = self.ydot1[N_ARM:]
        return self.ydot


def benchmark_case(seed: int = 0):
    """One full coordinated control cycle on a seeded realistic single-YouBot state, as a
    zero-argument callable (the hook of ``coop-env bench tpik``): kinematic model (tool pose,
    6x8 tool Jacobian, manipulability and its gradient), every task of action Am, then
    Algorithm 1 (two compiled TPIKs, the second with the vehicle constrained velocity on top).
    The base lags its command, so TPIK 2 differs from TPIK 1."""
    from controllers.action import make_action_am
    from controllers.youbot import JOINT_LOWER, JOINT_UPPER, YouBotKinematics, YouBotState

    rng = np.random.default_rng(seed)
    hierarchy = make_action_am(max_obstacles=1)
    state = YouBotState(YouBotKinematics(), max_obstacles=1)
    # arm inside its range, one joint inside its limit band, an obstacle near the base
    q = 0.5 * (JOINT_LOWER + JOINT_UPPER) + rng.uniform(-0.4, 0.4, size=5)
    q[1] = JOINT_UPPER[1] - 0.1
    eta = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-np.pi, np.pi)])
    obstacles = np.array([[eta[0] + 0.7, eta[1] + 0.2, 0.15]])
    v = rng.uniform(-0.1, 0.1, size=3)
    state.update(q, eta, base_velocity=v, obstacles=obstacles)
    hierarchy.tasks["tool_position"].set_target(state.tool_position + rng.uniform(-0.3, 0.3, 3))
    hierarchy.tasks["tool_attitude"].set_target(state.tool_rotation)
    coordinator = CoordinatedTPIK(hierarchy, backend="fast")

    def cycle():
        state.update(q, eta, base_velocity=v, validate=False)
        hierarchy.update(state)
        return coordinator.solve(v)

    return cycle


# Observation layout of one agent (docs/architecture.md); env.unwrapped.obs_index overrides it.
DEFAULT_OBS_INDEX = {
    "q": slice(0, 5),
    "base_pose": slice(10, 13),
    "base_vel": slice(13, 16),
    "grasp_pos": slice(23, 26),
    "grasp_quat": slice(26, 30),
    "xdot_ref": slice(30, 36),
    "obstacles": slice(39, None),
}


class AgentTPIK:
    """The kinematic layer of one cooperating YouBot, from its observation alone (the two
    solvers that :class:`controllers.policy.CooperativeAgent` takes):

    - :meth:`noncoop` ``(obs) -> (ydot, tool_jacobian)``: Algorithm 2 line 2, the agent's own
      TPIK with action Am in velocity mode (joint limits, obstacle, manipulability, tool velocity
      tracking of the observation's ``xdot_ref`` as o4 + o5, preferred pose), and its 6x8 tool
      Jacobian prolonged to the object frame by the grasp offset in the observation
      (section 3.1);
    - :meth:`coop` ``(obs, xtilde) -> ydot``: line 12, the coordinated TPIK (Algorithm 1) with
      action Ac (constrained tracking of ``xtilde`` on top, then joint limits, obstacle,
      manipulability, preferred pose), the base's measured velocity from the observation.

    Both share one kinematic evaluation and one task update per observation (the unified
    hierarchy of :func:`controllers.action.make_cooperative_hierarchy`). Outputs are fresh
    arrays.

    Args:
        max_obstacles: K obstacle rows in the observation.
        obs_index: name -> slice (``env.unwrapped.obs_index``); default the documented layout.
        vehicle_period: multi-rate option of Algorithm 1.
        task_params: per-task constructor overrides (see ``youbot_tasks``).
        fast: parse the observation with compiled helpers, validate it once and call the
            solvers without re-checking their preallocated stacks (default); False: the
            readable reference path (:meth:`_observe_reference`, checked solver calls). The
            numbers are the same bit for bit.
        solver_kwargs: lam, theta, eta, damping_level, velocity_limits of every TPIK.
    """

    def __init__(self, max_obstacles: int, obs_index=None, *, vehicle_period: int = 1,
                 task_params=None, fast: bool = True, **solver_kwargs):
        from controllers.action import make_cooperative_hierarchy
        from controllers.youbot import YouBotKinematics, YouBotState

        self.obs_index = dict(DEFAULT_OBS_INDEX if obs_index is None else obs_index)
        missing = set(DEFAULT_OBS_INDEX) - set(self.obs_index)
        if missing:
            raise ValueError(f"obs_index lacks {sorted(missing)}")
        self.max_obstacles = int(max_obstacles)
        self.fast = bool(fast)
        self.kinematics = YouBotKinematics()
        self.state = YouBotState(self.kinematics, max_obstacles=self.max_obstacles)
        self.hierarchy = make_cooperative_hierarchy(self.max_obstacles, task_params=task_params)
        self._am_solver = self.hierarchy.make_solver(**solver_kwargs)
        self.coordinator = CoordinatedTPIK(self.hierarchy, vehicle_period=vehicle_period,
                                           **solver_kwargs)
        self._last_obs: np.ndarray | None = None
        ix = self.obs_index
        self._ix = tuple(ix[k] for k in ("q", "base_pose", "base_vel", "grasp_pos",
                                         "grasp_quat", "xdot_ref", "obstacles"))
        self._tool_velocity = self.hierarchy.tasks["tool_velocity"]
        self._constrained = self.hierarchy.tasks["constrained_tool_velocity"]
        self._observe_tasks = [t for t in self.hierarchy.tasks.values()
                               if t is not self._constrained]

    def _observe(self, obs) -> None:
        """Kinematics and every task from the observation, once per observation (Am and Ac
        of the same cycle share them). ``fast``: the same arithmetic with the validation done
        once and no intermediate arrays; else the readable path (:meth:`_observe_reference`)."""
        if not self.fast:
            self._observe_reference(obs)
            return
        obs = np.asarray(obs, dtype=np.float64)
        last = self._last_obs
        # exact comparison (the first entry, a joint angle, usually settles it at once); last
        # is finite, so a NaN in obs compares unequal and is rejected below
        if last is not None and obs.shape == last.shape and obs[0] == last[0] and \
                (obs == last).all():
            return  # same cycle: kinematics and tasks are up to date
        from controllers.youbot import obstacles_into, quat_to_rotation_into

        if not np.isfinite(obs).all():
            raise ValueError("observation contains non-finite values")
        q_sl, eta_sl, v_sl, gp_sl, gq_sl, xref_sl, obst_sl = self._ix
        rows = obs[obst_sl]
        if rows.size != 4 * self.max_obstacles:
            raise ValueError(f"observation has {rows.size / 4:g} obstacle rows, expected "
                             f"{self.max_obstacles}")
        kin = self.kinematics
        quat_to_rotation_into(obs[gq_sl], kin.tool_offset_rotation)  # raises before writing
        kin.tool_offset_position[:] = obs[gp_sl]
        st = self.state
        st.q[:] = obs[q_sl]
        eta = st.eta
        eta[:] = obs[eta_sl]
        st.base_velocity[:] = obs[v_sl]
        if rows.size:  # obstacles_from_observation, written into the state's slots
            obstacles_into(rows.reshape(-1, 4), eta, st.obstacles)
        kin.update_state(st)
        self._tool_velocity.twist[:] = obs[xref_sl]  # finite: checked above
        # The stacks are filled by select() in noncoop/coop (the hierarchy never transitions).
        # The constrained tool-velocity task is left to coop(), which sets its reference
        # first: Am_velocity does not use it (its rows have zero activation there).
        for task in self._observe_tasks:
            task.update(st)
        self._last_obs = obs.copy()

    def _observe_reference(self, obs) -> None:
        """The readable form of :meth:`_observe` (tests compare the two)."""
        from controllers.youbot import obstacles_from_observation, quat_to_rotation

        obs = np.asarray(obs, dtype=np.float64)
        if self._last_obs is not None and obs.shape == self._last_obs.shape and \
                np.array_equal(obs, self._last_obs):
            return  # same cycle: kinematics and tasks are up to date
        if not np.all(np.isfinite(obs)):
            raise ValueError("observation contains non-finite values")
        ix = self.obs_index
        rows = obs[ix["obstacles"]]
        if rows.size != 4 * self.max_obstacles:
            raise ValueError(f"observation has {rows.size / 4:g} obstacle rows, expected "
                             f"{self.max_obstacles}")
        R_grasp = quat_to_rotation(obs[ix["grasp_quat"]])  # validates before any change
        kin = self.kinematics
        kin.tool_offset_position[:] = obs[ix["grasp_pos"]]
        kin.tool_offset_rotation[:] = R_grasp
        eta = obs[ix["base_pose"]]
        obstacles = obstacles_from_observation(rows.reshape(-1, 4), eta) if rows.size else None
        self.state.update(obs[ix["q"]], eta, base_velocity=obs[ix["base_vel"]],
                          obstacles=obstacles, validate=False)  # finite: checked above
        self.hierarchy.tasks["tool_velocity"].set_reference(obs[ix["xdot_ref"]])
        self.hierarchy.update(self.state)
        self._last_obs = obs.copy()

    def noncoop(self, obs) -> tuple[np.ndarray, np.ndarray]:
        """``(ydot_i, J_t,i)``: the agent's TPIK with action Am (velocity mode), as if alone."""
        self._observe(obs)
        self.hierarchy.select("Am_velocity")
        if self.fast:  # the stacks have the solver's shapes by construction
            ydot = self._am_solver.solve_prepared(*self.hierarchy.stack)
        else:
            ydot = self._am_solver.solve(*self.hierarchy.stack)
        return ydot.copy(), self.state.tool_jacobian.copy()

    def coop(self, obs, xtilde, xtilde_arm=None) -> np.ndarray:
        """``ydot`` of Algorithm 1 with action Ac tracking ``xtilde`` (6, world twist of the
        object frame). ``xtilde_arm`` (optional): the twist that TPIK 2 (the arm, against the
        measured base velocity) tracks instead, TPIK 1 (the base) still tracking ``xtilde``
        (:func:`controllers.cooperation.agree_on_arm_motion`)."""
        self._observe(obs)
        task = self._constrained
        h = self.hierarchy
        reference1 = None
        if xtilde_arm is not None:  # TPIK 1's stack first, then TPIK 2's (the arm's twist)
            task.set_reference(xtilde)
            task.update(self.state)
            h.select("Ac")
            reference1 = h.reference_rate.copy()
            xtilde = xtilde_arm
        task.set_reference(xtilde)
        task.update(self.state)
        h.select("Ac")
        if self.fast or reference1 is not None:
            # the state's base velocity is finite (the observation was checked)
            return self.coordinator.solve_prepared(self.state.base_velocity, reference1).copy()
        return self.coordinator.solve(self.state.base_velocity).copy()
