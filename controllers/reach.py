"""Scripted TPIK policy of the single-robot reach scenario (paper section 2.4, action Am;
section 2.8, Algorithm 1).

Action Am in the paper's priority order: o1 arm joint limits, o2 vehicle obstacle avoidance,
o3 arm manipulability, o4 tool position, o5 tool attitude, o6 arm preferred pose, then the
damping level. With ``coordination=True`` (default) the output is Algorithm 1's ``[qdot2; v1]``
(:class:`controllers.coordination.CoordinatedTPIK`): the arm part is recomputed with the
measured base velocity on top, so the arm compensates for a base that does not do what it was
told; ``coordination=False`` sends the plain TPIK output ``ydot1``.

The policy reads the environment's documented observation (``env.unwrapped.obs_index`` of
``coop_env/YouBotReach-v0``): it does not import the environment.

Regularization: ``theta = 1e-4`` by default instead of the solver's ``1e-2``. ``theta`` acts on
the singular values of ``M = J^T A J + ...`` (squares of the task's own), and the arm alone has
linear singular values of ~0.1 m/rad, so with ``theta = 1e-2`` TPIK 2 (base velocity fixed by
the top level) damps the tool-position level and the coordinated output does not reproduce
TPIK 1 even when the base tracks its command perfectly (``controllers/coordination.py``).

``eta = 0`` by default instead of the authors' 10 (MATLAB) or 1 (C++). Algorithm 1 rests on the
Appendix property: TPIK 2, given the base velocity TPIK 1 asked for, returns TPIK 1's arm part.
With the control-direction term (eta > 0) that fails as soon as a task is partly active (a
joint in its limit band, the obstacle band): the arm parts differ by 0.29 rad/s (eta = 10) or
0.19 rad/s (eta = 1) in the state of ``tests/test_coordination.py``, by 2e-15 with eta = 0. The
coordinated output then mixes two different solutions, and one of 12 seeded targets stalled
0.11 rad from its attitude with a base that tracked perfectly. Measured on the 50 seeded
targets of the README (``coop-env evaluate --scenario reach --episodes 50 --seed 0``):
eta = 10: 49/50 reached, mean final errors 6.0 mm / 0.012 rad, smallest joint margin 0.083 rad;
eta = 0: 50/50, 6.0 mm / 0.007 rad, 0.035 rad; no collision and manipulability above its
threshold with both. (The cooperative policy keeps eta = 10: there the term is what holds the
manipulability task against the tool-velocity level, ``controllers/policy.py``.)
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from controllers.action import make_action_am
from controllers.coordination import CoordinatedTPIK
from controllers.youbot import (
    BASE_ANGULAR_SPEED_LIMIT,
    BASE_LINEAR_SPEED_LIMIT,
    JOINT_VELOCITY_LIMIT,
    YouBotKinematics,
    YouBotState,
    obstacles_from_observation,
    quat_to_rotation,
)

#: Observation layout of ``coop_env/YouBotReach-v0`` with one obstacle row.
DEFAULT_REACH_OBS_INDEX = {
    "q": slice(0, 5),
    "base_pose": slice(10, 13),
    "base_vel": slice(13, 16),
    "target_pos": slice(16, 19),
    "target_quat": slice(19, 23),
    "obstacles": slice(23, 27),
}

REACH_PREFERRED_POSE = (0.0, 0.2, 0.9, 0.8, 0.0)
"""Preferred arm pose (o6) of the reach policy: the environment's start pose, bent on the
``q3 > 0`` elbow branch. (The library default ``(0, 0.8, -1.4, 1.2, 0)`` lies on the other
branch: reaching it from the start would cross the elbow singularity ``q3 = 0``, where the
manipulability objective blocks the arm.)"""

REACH_PREFERRED_POSE_PARAMS = {"preferred": REACH_PREFERRED_POSE, "joints": (0, 1, 2),
                               "gain": 1.0, "max_rate": 0.5}
"""o6 of the reach policy: only joints 1-3 (heading of the arm, shoulder and elbow). Joint 4 and
5 are left to the tool attitude: a preferred value for them conflicts with the target's pitch
and roll, and since the reference rate is saturated as a whole vector (direction preserving),
a large roll error on joint 5 would also shrink the shoulder/elbow components to nothing,
leaving the arm to stretch toward the target instead of the base driving there."""

VELOCITY_LIMITS = np.concatenate([JOINT_VELOCITY_LIMIT,
                                  [BASE_LINEAR_SPEED_LIMIT, BASE_LINEAR_SPEED_LIMIT,
                                   BASE_ANGULAR_SPEED_LIMIT]])
"""The action bounds, used as the solver's velocity budget (TPIK.md section 4) so that the
environment never clips (clipping would break the priorities)."""


class ReachTPIKPolicy:
    """Action Am with vehicle-arm coordination for ``coop_env/YouBotReach-v0``.

    Call it with an observation; it returns the action ``ydot`` (8,) (a fresh array).
    One kinematic evaluation, one task update and one (plain) or two (coordinated) compiled
    TPIK solves per call; no per-cycle allocation beyond the returned copy.

    Args:
        max_obstacles: K obstacle rows in the observation.
        obs_index: name -> slice (``env.unwrapped.obs_index``); default the documented layout
            with K = 1.
        coordination: Algorithm 1 on (default) or the plain TPIK output.
        vehicle_period: multi-rate option of Algorithm 1 (TPIK 1 every this many calls).
        task_params: per-task constructor overrides (see ``controllers.action.youbot_tasks``);
            the preferred pose defaults to :data:`REACH_PREFERRED_POSE_PARAMS`.
        lam, theta, eta: solver regularization (defaults 1e-4, 1e-4, 0; see module docstring).
        velocity_limits: solver velocity budget (default :data:`VELOCITY_LIMITS`; None: none).

    Attributes after a call: ``state`` (:class:`controllers.YouBotState`), ``hierarchy``
    (its tasks hold the errors and activations), ``ydot1`` (TPIK 1), and :meth:`diagnostics`.
    """

    def __init__(self, max_obstacles: int = 1, obs_index: Mapping[str, slice] | None = None, *,
                 coordination: bool = True, vehicle_period: int = 1,
                 task_params: Mapping[str, Mapping] | None = None, lam: float = 1e-4,
                 theta: float = 1e-4, eta: float = 0.0, velocity_limits=VELOCITY_LIMITS):
        if int(max_obstacles) != max_obstacles or max_obstacles < 1:
            raise ValueError(f"max_obstacles must be a positive integer, got {max_obstacles!r}")
        self.max_obstacles = int(max_obstacles)
        if obs_index is None:
            obs_index = dict(DEFAULT_REACH_OBS_INDEX)
            obs_index["obstacles"] = slice(23, 23 + 4 * self.max_obstacles)
        self.obs_index = dict(obs_index)
        missing = set(DEFAULT_REACH_OBS_INDEX) - set(self.obs_index)
        if missing:
            raise ValueError(f"obs_index lacks {sorted(missing)}")
        self.coordination = bool(coordination)
        self.kinematics = YouBotKinematics()
        self.state = YouBotState(self.kinematics, max_obstacles=self.max_obstacles)
        params = {"preferred_pose": dict(REACH_PREFERRED_POSE_PARAMS)}
        for name, kw in (task_params or {}).items():
            params[name] = {**params.get(name, {}), **dict(kw)}
        self.hierarchy = make_action_am(self.max_obstacles, task_params=params)
        kw = {"lam": lam, "theta": theta, "eta": eta, "velocity_limits": velocity_limits}
        self.coordinator = CoordinatedTPIK(self.hierarchy, vehicle_period=vehicle_period, **kw)
        self._plain = self.hierarchy.make_solver(**kw)
        self.ydot1 = np.zeros(8)
        self._R_target = np.eye(3)
        self._obst = np.zeros((self.max_obstacles, 3))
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
        rows = obs[ix["obstacles"]]
        if rows.size != 4 * self.max_obstacles:
            raise ValueError(f"observation has {rows.size / 4:g} obstacle rows, expected "
                             f"{self.max_obstacles}")
        quat_to_rotation(obs[ix["target_quat"]], out=self._R_target)
        h = self.hierarchy
        h.tasks["tool_position"].set_target(obs[ix["target_pos"]])
        h.tasks["tool_attitude"].target[:] = self._R_target  # a rotation by construction
        eta = obs[ix["base_pose"]]
        self._obst[:] = obstacles_from_observation(rows.reshape(-1, 4), eta)
        self.state.update(obs[ix["q"]], eta, base_velocity=obs[ix["base_vel"]],
                          obstacles=self._obst, time=self.time, validate=False)
        h.update(self.state)

    def __call__(self, obs) -> np.ndarray:
        self._observe(obs)
        if self.coordination:
            ydot = self.coordinator.solve(self.state.base_velocity)
            self.ydot1[:] = self.coordinator.ydot1
        else:
            ydot = self._plain.solve(*self.hierarchy.stack)
            self.ydot1[:] = ydot
        self.time += self.dt
        return ydot.copy()

    def diagnostics(self) -> dict[str, float]:
        """Task errors and activations of the last call: ``mu``, ``position_error`` (m),
        ``attitude_error`` (rad, versor-lemma angle), ``act_joint_limits`` (largest joint-limit
        activation), ``act_obstacle`` (largest obstacle activation), ``act_manipulability``,
        ``obstacle_distance`` (smallest ``d`` of the obstacle task, m)."""
        t = self.hierarchy.tasks
        obst = t["obstacle_avoidance"]
        valid = self.state.obstacles[:, 2] >= 0
        return {
            "mu": float(self.state.mu),
            "position_error": float(np.linalg.norm(t["tool_position"].error)),
            "attitude_error": float(np.linalg.norm(t["tool_attitude"].error)),
            "act_joint_limits": float(t["joint_limits"].activation.max()),
            "act_obstacle": float(obst.activation.max()),
            "act_manipulability": float(t["manipulability"].activation[0]),
            "obstacle_distance": float(obst.x[valid].min()) if valid.any() else 100.0,
        }
