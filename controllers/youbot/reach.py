"""Scripted TPIK policy of the single-robot reach scenario (paper section 2.4, action Am;
section 2.8, Algorithm 1).

Action Am in the paper's priority order: o1 arm joint limits, o2 vehicle obstacle avoidance,
o3 arm manipulability, o4 tool position, o5 tool attitude, o6 arm preferred pose, then the
damping level. With ``coordination=True`` (default) the output is Algorithm 1's ``[qdot2; v1]``
(:class:`controllers.tpik.VehicleArmCoordination`): the arm part is recomputed with the
measured base velocity on top, so the arm compensates for a base that does not do what it was
told; ``coordination=False`` sends the plain TPIK output ``ydot1``.

The policy reads the environment's published observation layout (``env.unwrapped.obs_index``
of ``coop_env/YouBotReach-v0``); it does not import the environment.

Regularization (why these defaults: ``docs/tpik.md`` section 7 and ``docs/results/reach.md``):
``theta = 1e-4`` (TPIK 2 works on the arm alone, whose tool-level singular values are ~0.1,
squared ~1e-2: the solver's default theta would damp it) and ``eta = 0`` (the Appendix property
that Algorithm 1 rests on holds with partly active tasks only without the control-direction
term).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from controllers.tpik import VehicleArmCoordination
from controllers.youbot import _kernels as kn
from controllers.youbot.actions import make_action_am
from controllers.youbot.kinematics import YouBotKinematics, YouBotState
from controllers.youbot.params import BASE_COLUMNS, VELOCITY_LIMITS

__all__ = ["REACH_OBSERVATION", "REACH_PREFERRED_POSE", "REACH_PREFERRED_POSE_PARAMS",
           "ReachTPIKPolicy"]

#: The observation entries the reach policy reads (the environment says where they are).
REACH_OBSERVATION = ("q", "base_pose", "base_vel", "target_pos", "target_quat", "obstacles")

REACH_PREFERRED_POSE = (0.0, 0.2, 0.9, 0.8, 0.0)
"""Preferred arm pose (o6) of the reach policy: the environment's start pose, bent on the
``q3 > 0`` elbow branch. (The library default ``(0, 0.8, -1.4, 1.2, 0)`` lies on the other
branch: reaching it from the start would cross the elbow singularity ``q3 = 0``, where the
manipulability objective blocks the arm.)"""

REACH_PREFERRED_POSE_PARAMS = {"preferred": REACH_PREFERRED_POSE, "joints": (0, 1, 2),
                               "gain": 1.0, "max_rate": 0.5}
"""o6 of the reach policy: only joints 1-3 (heading of the arm, shoulder and elbow). Joints 4
and 5 are left to the tool attitude: a preferred value for them conflicts with the target's
pitch and roll, and since the reference rate is saturated as a whole vector (direction
preserving), a large roll error on joint 5 would also shrink the shoulder and elbow components,
leaving the arm to stretch toward the target instead of the base driving there."""


class ReachTPIKPolicy:
    """Action Am with vehicle-arm coordination for ``coop_env/YouBotReach-v0``.

    Call it with an observation; it returns the action ``ydot`` (8,) (a fresh array).

    Args:
        obs_index: name -> slice of the observation (``env.unwrapped.obs_index``); it must
            have the entries of :data:`REACH_OBSERVATION`; K obstacle rows follow from the size
            of ``obstacles``.
        coordination: Algorithm 1 on (default) or the plain TPIK output.
        vehicle_period: multi-rate option of Algorithm 1 (TPIK 1 every this many calls).
        task_params: per-task constructor overrides (see ``controllers.youbot.youbot_tasks``);
            the preferred pose defaults to :data:`REACH_PREFERRED_POSE_PARAMS`.
        lam, theta, eta: solver regularization (defaults 1e-4, 1e-4, 0; module docstring).
        velocity_limits: solver velocity budget (default the action bounds, so that the
            environment never clips: clipping would break the priorities; None: none).

    Attributes after a call: ``state`` (:class:`controllers.youbot.YouBotState`),
    ``hierarchy`` (its task rows and tasks hold the errors and activations), ``ydot1``
    (TPIK 1), and :meth:`diagnostics`.
    """

    def __init__(self, obs_index: Mapping[str, slice], *, coordination: bool = True,
                 vehicle_period: int = 1, task_params: Mapping[str, Mapping] | None = None,
                 lam: float = 1e-4, theta: float = 1e-4, eta: float = 0.0,
                 velocity_limits=VELOCITY_LIMITS):
        missing = sorted(set(REACH_OBSERVATION) - set(obs_index))
        if missing:
            raise ValueError(f"obs_index lacks {missing}")
        self.obs_index = {k: obs_index[k] for k in REACH_OBSERVATION}
        sl = self.obs_index["obstacles"]
        k = -1 if sl.stop is None else sl.stop - (sl.start or 0)
        if k < 4 or k % 4:
            raise ValueError(f"obs_index['obstacles'] must span 4 K entries, K >= 1, got {sl}")
        self.max_obstacles = k // 4
        self.coordination = bool(coordination)
        self.kinematics = YouBotKinematics()
        self.state = YouBotState(self.kinematics, max_obstacles=self.max_obstacles)
        # the base rows only: the arm's reach rows (and the outer-pass rows, which are about
        # a held object besides) mix arm and base columns, and a partly active mixed row
        # breaks Algorithm 1's premise even with eta = 0 (the regularization acts in the
        # whole space in TPIK 1, with the base pinned in TPIK 2), which this policy relies on
        # (docs/tpik.md section 7)
        params = {"preferred_pose": dict(REACH_PREFERRED_POSE_PARAMS),
                  "obstacle_avoidance": {"arm": False, "outer_pass": False}}
        for name, kw in (task_params or {}).items():
            params[name] = {**params.get(name, {}), **dict(kw)}
        self.hierarchy = make_action_am(self.max_obstacles, task_params=params)
        kw = {"lam": lam, "theta": theta, "eta": eta, "velocity_limits": velocity_limits}
        self.coordinator = VehicleArmCoordination.for_action(
            self.hierarchy, "Am", vehicle_columns=BASE_COLUMNS, tpik1=kw,
            vehicle_period=vehicle_period)
        self._plain = self.hierarchy.make_solver("Am", **kw)
        self.ydot1 = np.zeros(8)
        self._R_target = np.eye(3)
        self.time = 0.0
        self.dt = 0.01

    def reset(self) -> None:
        """Forget the previous episode (call at every env reset)."""
        self.coordinator.reset()
        self.time = 0.0

    def _observe(self, obs) -> None:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim != 1 or not np.all(np.isfinite(obs)):
            raise ValueError("observation must be a finite 1-D array")
        ix = self.obs_index
        rows = np.ascontiguousarray(obs[ix["obstacles"]]).reshape(-1, 4)
        if rows.shape[0] != self.max_obstacles:
            raise ValueError(f"observation has {rows.shape[0]} obstacle rows, expected "
                             f"{self.max_obstacles}")
        if not kn.quat_to_rotation(np.ascontiguousarray(obs[ix["target_quat"]]),
                                   self._R_target):
            raise ValueError("target_quat must be a non-zero quaternion")
        h = self.hierarchy
        h.tasks["tool_position"].set_target(obs[ix["target_pos"]])
        h.tasks["tool_attitude"].target[:] = self._R_target  # a rotation by construction
        st = self.state
        st.q[:] = obs[ix["q"]]
        st.eta[:] = obs[ix["base_pose"]]
        st.base_velocity[:] = obs[ix["base_vel"]]
        kn.obstacle_rows(rows, st.eta, st.obstacles)
        st.time = self.time
        self.kinematics.update_state(st)
        h.update(st)

    def __call__(self, obs) -> np.ndarray:
        self._observe(obs)
        if self.coordination:
            ydot = self.coordinator.solve(self.hierarchy.stack("Am", top=3),
                                          self.state.base_velocity)
            self.ydot1[:] = self.coordinator.ydot1
        else:
            ydot = self._plain.solve(*self.hierarchy.stack("Am").arrays)
            self.ydot1[:] = ydot
        self.time += self.dt
        return ydot.copy()

    def diagnostics(self) -> dict[str, float]:
        """Task errors and activations of the last call: ``mu``, ``position_error`` (m),
        ``attitude_error`` (rad, versor-lemma angle), ``act_joint_limits`` (largest joint-limit
        activation), ``act_obstacle`` (largest obstacle activation), ``act_manipulability``,
        ``obstacle_distance`` (smallest ``d`` of the obstacle task, m)."""
        h = self.hierarchy
        t = h.tasks
        valid = self.state.obstacles[:, 2] >= 0
        return {
            "mu": float(self.state.mu),
            "position_error": float(np.linalg.norm(t["tool_position"].error)),
            "attitude_error": float(np.linalg.norm(t["tool_attitude"].error)),
            "act_joint_limits": float(h.rows("joint_limits").activation.max()),
            "act_obstacle": float(h.rows("obstacle_avoidance").activation.max()),
            "act_manipulability": float(h.rows("manipulability").activation[0]),
            "obstacle_distance": (float(t["obstacle_avoidance"].x[valid].min()) if valid.any()
                                  else 100.0),
        }
