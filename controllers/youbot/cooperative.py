"""The kinematic layer of one cooperating YouBot: what Algorithm 2 asks of an agent's own TPIK.

:class:`CooperativeYouBotTPIK` holds one agent's kinematic model, its tasks and its three
solvers, and serves the two solves of a control cycle (paper section 3.2):

- line 2: :meth:`~CooperativeYouBotTPIK.solve_am`, the agent's TPIK with action Am in velocity
  mode (joint limits, obstacle, manipulability, tool-velocity tracking of the desired object
  twist as o4 + o5, preferred pose), as if it were alone;
- line 12: :meth:`~CooperativeYouBotTPIK.solve_ac`, the vehicle-arm coordination (Algorithm 1:
  TPIK 1 for the base, TPIK 2 for the arm against the measured base velocity) with action Ac
  (the constrained tool velocity on top, then the safety and optimization tasks).

Both share one kinematic evaluation and one task update per cycle
(:meth:`~CooperativeYouBotTPIK.observe`). The tool frame is prolonged to the object frame by
the grasp offset in the observation (section 3.1), so every agent's tool twist is the object's.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from controllers.tpik import SolverSettings, TaskRows, VehicleArmCoordination
from controllers.youbot import _kernels as kn
from controllers.youbot.actions import make_cooperative_hierarchy
from controllers.youbot.kinematics import YouBotKinematics, YouBotState
from controllers.youbot.params import (
    BASE_COLUMNS,
    JOINT_VELOCITY_LIMIT,
    N_ARM,
    base_scale,
    command_scale,
)

__all__ = ["CooperativeYouBotTPIK"]

_CTV = "constrained_tool_velocity"


class CooperativeYouBotTPIK:
    """One cooperating YouBot's TPIKs (Algorithm 2 lines 2 and 12).

    Args:
        max_obstacles: K >= 1 obstacle slots of the observation (the obstacle-avoidance level
            has one row per slot; a hierarchy level cannot be empty).
        task_params: per-task constructor overrides (:func:`controllers.youbot.youbot_tasks`).
        level_regularization: per-level ``lam``/``theta`` overrides
            (:func:`controllers.youbot.level_regularization`).
        am, tpik1, tpik2: the regularization of the Am solve, of TPIK 1 and of TPIK 2 of
            Algorithm 1 (:class:`controllers.tpik.SolverSettings`; None: its defaults).
        velocity_limits: None or the (8,) velocity budget of every solve.
        vehicle_period: Algorithm 1's multi-rate option (TPIK 1 every this many cycles).
        tpik2_tool_level: None or ``(lam, theta)`` of TPIK 2's constrained-tool-velocity level
            alone (the cooperative policy's shared damping: TPIK 2 then tracks the agreed twist
            without the arm's own damping); None: ``tpik2``'s.
        dt: the control period [s] (the tasks' activation release limit, ``release_rate``).

    A cycle: :meth:`observe` (the agent's parsed observation), then :meth:`solve_am` and/or
    :meth:`solve_ac`. ``state`` (:class:`controllers.youbot.YouBotState`) and ``hierarchy``
    hold what the last :meth:`observe` computed.
    """

    def __init__(self, max_obstacles: int, *, task_params: Mapping[str, Mapping] | None = None,
                 level_regularization: Mapping[str, Mapping] | None = None,
                 am: SolverSettings | None = None, tpik1: SolverSettings | None = None,
                 tpik2: SolverSettings | None = None, velocity_limits=None,
                 vehicle_period: int = 1,
                 tpik2_tool_level: tuple[float, float] | None = None,
                 dt: float = 0.01) -> None:
        am, tpik1, tpik2 = (SolverSettings() if s is None else s for s in (am, tpik1, tpik2))
        self.dt = float(dt)
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt: must be > 0, got {dt!r}")
        if isinstance(max_obstacles, bool) or not isinstance(max_obstacles, int | np.integer) \
                or max_obstacles < 1:
            # the env accepts 0 (a learner of its own needs no obstacle rows); these
            # controllers' obstacle-avoidance level needs at least one
            raise ValueError(f"max_obstacles: the scripted controllers need max_obstacles >= 1 "
                             f"(one obstacle-avoidance row per observed obstacle slot), got "
                             f"{max_obstacles!r}; build the environment with max_obstacles >= 1")
        self.max_obstacles = int(max_obstacles)
        self.kinematics = YouBotKinematics()
        self.state = YouBotState(self.kinematics, max_obstacles=self.max_obstacles)
        self.hierarchy = make_cooperative_hierarchy(self.max_obstacles, task_params=task_params,
                                                    level_regularization=level_regularization)
        limits = {"velocity_limits": velocity_limits}
        self.am_solver = self.hierarchy.make_solver("Am_velocity", **am.kwargs(), **limits)
        self.coordination = VehicleArmCoordination.for_action(
            self.hierarchy, "Ac", vehicle_columns=BASE_COLUMNS,
            tpik1={**tpik1.kwargs(), **limits}, tpik2={**tpik2.kwargs(), **limits},
            vehicle_period=vehicle_period)
        if tpik2_tool_level is not None:
            # TPIK 2's levels: the vehicle constrained velocity on top, then Ac's
            level = 1 + self.hierarchy.stack("Ac", top=3).level_names.index(_CTV)
            self.coordination.tpik2.set_level_regularization(level, *tpik2_tool_level)
        self._tool_velocity = self.hierarchy.tasks["tool_velocity"]
        self._ctv = self.hierarchy.tasks[_CTV]
        self._ctv_rows = self.hierarchy.stack("Ac", top=3).level_rows(_CTV)
        self._scratch = TaskRows.zeros(6, 8)
        self._rows = [self.hierarchy.rows(n) for n in ("manipulability", "obstacle_avoidance",
                                                       "joint_limits")]
        # the ranges the joint-limit task keeps (mechanical or the driver's soft limits): a
        # joint at one of them is blocked for the arm agreement
        jl = self.hierarchy.tasks["joint_limits"]
        self.joint_lower, self.joint_upper = jl.lower, jl.upper
        self._lower, self._upper = self.joint_lower.tolist(), self.joint_upper.tolist()

    def reset(self) -> None:
        """Start an episode: Algorithm 1 forgets its last TPIK-1 solution, the release limit
        the activations it held."""
        self.coordination.reset()
        self.hierarchy.reset_release()

    # ----------------------------------------------------------------------------- cycle
    def observe(self, view) -> None:
        """Kinematics and every task from the agent's parsed observation ``view`` (attributes
        ``q``, ``base_pose``, ``base_vel``, ``obstacle_rows`` (K, 4), ``grasp_pos``,
        ``grasp_quat``, ``xdot_ref``; :class:`controllers.cooperation.AgentObservation`),
        already checked finite."""
        kin, st = self.kinematics, self.state
        if not kn.quat_to_rotation(view.grasp_quat, kin.tool_offset_rotation):
            raise ValueError(f"grasp_quat must be a non-zero quaternion, got {view.grasp_quat}")
        kin.tool_offset_position[:] = view.grasp_pos
        st.q[:] = view.q
        st.eta[:] = view.base_pose
        st.base_velocity[:] = view.base_vel
        rows = view.obstacle_rows
        if rows.shape[0] != self.max_obstacles:
            raise ValueError(f"observation has {rows.shape[0]} obstacle rows, the controller "
                             f"{self.max_obstacles}")
        kn.obstacle_rows(rows, st.eta, st.obstacles)
        kin.update_state(st)
        self._tool_velocity.twist[:] = view.xdot_ref
        self.hierarchy.update(st, dt=self.dt)

    def solve_am(self) -> np.ndarray:
        """Algorithm 2 line 2: ``ydot_i`` of action Am (velocity mode), a fresh (8,) array,
        scaled as a whole into what the robot can do (joint rate limits, the mecanum wheels'
        budget: :func:`controllers.youbot.params.command_scale`), so the tool twist it implies
        (eq. 16) is one the robot can produce."""
        ydot = self.am_solver.solve(*self.hierarchy.stack("Am_velocity").arrays)
        s = command_scale(ydot)
        if s < 1.0:
            ydot *= s
        return ydot

    @property
    def tool_jacobian(self) -> np.ndarray:
        """The 6x8 tool Jacobian of the object frame ``J_t,i`` (valid until the next
        :meth:`observe`)."""
        return self.state.tool_jacobian

    def solve_ac(self, xtilde: np.ndarray, xtilde_arm: np.ndarray | None = None,
                 base_velocity: np.ndarray | None = None) -> np.ndarray:
        """Algorithm 2 line 12: Algorithm 1 with action Ac tracking ``xtilde`` (6, the world
        twist of the object frame); a fresh (8,) array ``[qdot2; v1]``.

        ``xtilde_arm`` (optional): the twist TPIK 2 (the arm against the measured base
        velocity) tracks instead, TPIK 1 (the base) still tracking ``xtilde`` (the cooperative
        policy's arm agreement). ``base_velocity`` (optional): the base velocity TPIK 2
        compensates instead of the measured one (the cooperative policy's ``base_lead``)."""
        h, st = self.hierarchy, self.state
        self._ctv.twist[:] = xtilde  # finite: the TPIK kernel rejects anything else
        h.update_task(_CTV, st)
        stack = h.stack("Ac", top=3)
        arm_reference = None
        if xtilde_arm is not None:
            self._ctv.twist[:] = xtilde_arm
            rows = self._ctv.update(st, self._scratch)
            arm_reference = stack.reference_rate.copy()
            arm_reference[self._ctv_rows] = rows.reference_rate
        v = st.base_velocity if base_velocity is None else base_velocity
        ydot = self.coordination.solve(stack, v, arm_reference).copy()
        # what the drivers take: the arm's rates (TPIK 2, against the measured base) and the
        # base set-point (TPIK 1) each scaled into their limits, directions kept
        over = float(np.max(np.abs(ydot[:N_ARM]) / JOINT_VELOCITY_LIMIT))
        if over > 1.0:
            ydot[:N_ARM] /= over
        sb = base_scale(ydot[N_ARM:])
        if sb < 1.0:
            ydot[N_ARM:] *= sb
        return ydot

    def am_stack(self):
        """Action Am's stack of the last :meth:`observe` (the centralized reference policy
        assembles every agent's into one TPIK)."""
        return self.hierarchy.stack("Am_velocity")

    # ----------------------------------------------------------------------------- readings
    def activations(self) -> tuple[float, float, float]:
        """Largest activations of the last update: manipulability, obstacle avoidance (0 with
        no obstacle slot), joint limits."""
        am, ao, aj = (r.activation for r in self._rows)
        # max of a few Python floats: cheaper than three numpy reductions every cycle
        return am[0], max(ao.tolist(), default=0.0), max(aj.tolist())

    def joint_limit_activations(self) -> np.ndarray:
        """(5,) the joint-limit task's activations at the last update (a view: copy to keep)."""
        return self._rows[2].activation

    def joints_at_limit(self, q: np.ndarray, margin: float = 0.02) -> np.ndarray:
        """(5,) bool: arm joints within ``margin`` [rad] of (or beyond) a limit of the
        joint-limit task (mechanical, or the driver's with ``limits="driver"``)."""
        return (q <= self.joint_lower + margin) | (q >= self.joint_upper - margin)

    def joint_limit_margin(self) -> float:
        """Smallest distance [rad] of any arm joint to its limit at the last update."""
        return min(min(q - lo, hi - q) for q, lo, hi in
                   zip(self.state.q.tolist(), self._lower, self._upper, strict=True))
