"""One cooperating agent's observation, parsed once per cycle into a typed view.

The environment publishes its observation layout (``env.unwrapped.obs_index``: name -> slice,
derived from ``coop_env.layout.ObservationLayout``); the controllers never write slices of
their own. :class:`ObservationParser` checks a layout once and turns every observation into an
:class:`AgentObservation` of named views (no copies), after checking that the observation is
finite and has the layout's size.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from controllers._linalg import all_finite

__all__ = ["COOPERATIVE_OBSERVATION", "OPTIONAL_OBSERVATION", "AgentObservation",
           "ObservationParser"]

#: The entries a cooperating agent reads (``docs/architecture.md``, the observation table).
COOPERATIVE_OBSERVATION = ("q", "qdot", "base_pose", "base_vel", "object_pos", "object_quat",
                           "grasp_pos", "grasp_quat", "xdot_ref", "obstacles")
#: Entries read when the layout has them: the wrist force/torque sensor (an env option).
OPTIONAL_OBSERVATION = ("wrist_wrench",)


@dataclass(eq=False, slots=True)
class AgentObservation:
    """What one agent measured this cycle (read-only views into a private copy of its
    observation).

    Attributes:
        q (5): arm joints [rad]. qdot (5): their measured rates [rad/s]. base_pose (3):
        [x, y, psi], world. base_vel (3): measured [vx, vy, wz], base frame. object_pos (3),
        object_quat (4, w x y z): the object frame, world. grasp_pos (3), grasp_quat (4): the
        object frame in this agent's tool frame (the grasp it knows). xdot_ref (6): the desired
        object twist. obstacle_rows (K, 4): (dx, dy, radius, valid), obstacle centre minus base
        position (world axes). raw: the whole observation. wrist_wrench (6) or None: the wrist
        force/torque sensor's reading ``[f; tau]`` in the tool frame (what the gripper applies
        to the object), when the environment has the sensor on.
    """

    q: np.ndarray
    qdot: np.ndarray
    base_pose: np.ndarray
    base_vel: np.ndarray
    object_pos: np.ndarray
    object_quat: np.ndarray
    grasp_pos: np.ndarray
    grasp_quat: np.ndarray
    xdot_ref: np.ndarray
    obstacle_rows: np.ndarray
    raw: np.ndarray
    wrist_wrench: np.ndarray | None = None

    def tool_rotation(self) -> np.ndarray:
        """``R_world_tool = R_world_object R_tool_object^T`` from the measured object pose and
        the grasp transform."""
        from controllers.youbot.kinematics import quat_to_rotation

        return quat_to_rotation(self.object_quat) @ quat_to_rotation(self.grasp_quat).T

    def wrist_wrench_world(self) -> np.ndarray | None:
        """The sensor's reading rotated into the world frame (None without a sensor)."""
        if self.wrist_wrench is None:
            return None
        R = self.tool_rotation()
        return np.concatenate([R @ self.wrist_wrench[:3], R @ self.wrist_wrench[3:]])

    def grasp_point(self) -> np.ndarray:
        """World position of this agent's ``tool`` site (its grasp point):
        ``R_world_tool = R_world_object R_tool_object^T``,
        ``p_tool = p_o - R_world_tool p_o^tool``."""
        return self.object_pos - self.tool_rotation() @ self.grasp_pos


class ObservationParser:
    """Parses one agent's observation with the environment's layout.

    Args:
        obs_index: name -> slice (``env.unwrapped.obs_index``); it must hold the entries of
            :data:`COOPERATIVE_OBSERVATION`; K obstacle rows follow from ``obstacles``.
    """

    _SIZES = {"q": 5, "qdot": 5, "base_pose": 3, "base_vel": 3, "object_pos": 3, "object_quat": 4,
              "grasp_pos": 3, "grasp_quat": 4, "xdot_ref": 6}

    def __init__(self, obs_index: Mapping[str, slice]):
        missing = sorted(set(COOPERATIVE_OBSERVATION) - set(obs_index))
        if missing:
            raise ValueError(f"obs_index lacks {missing}")
        sl: dict[str, slice] = {}
        for name in COOPERATIVE_OBSERVATION:
            s = obs_index[name]
            if not isinstance(s, slice) or s.start is None or s.stop is None or \
                    s.step not in (None, 1):
                raise ValueError(f"obs_index[{name!r}] must be a slice with start and stop, "
                                 f"got {s!r}")
            size = s.stop - s.start
            want = self._SIZES.get(name)
            if (want is not None and size != want) or (name == "obstacles" and size % 4):
                raise ValueError(f"obs_index[{name!r}] spans {size} entries, expected "
                                 f"{want if want is not None else 'a multiple of 4'}")
            sl[name] = s
        self.obs_index = sl
        self.max_obstacles = (sl["obstacles"].stop - sl["obstacles"].start) // 4
        w = obs_index.get("wrist_wrench")
        if w is not None and (not isinstance(w, slice) or w.start is None
                              or w.stop is None or w.stop - w.start != 6):
            raise ValueError(f"obs_index['wrist_wrench'] must be a slice of 6 entries, got {w!r}")
        self._wrench = w
        self.size = max(s.stop for s in obs_index.values())
        self._order = tuple(sl[n] for n in COOPERATIVE_OBSERVATION)

    def parse(self, obs, who: str | None = None) -> AgentObservation:
        """The typed view of ``obs`` (a 1-D float array of the layout's size, finite);
        ValueError otherwise, naming the agent ``who`` when given. The views share the
        observation's memory (read-only)."""
        a = np.array(obs, dtype=np.float64)  # a private copy: the views must not change
        if a.ndim != 1 or a.shape[0] != self.size:
            raise ValueError(f"{_whose(who)} must be a 1-D array of {self.size} values, got "
                             f"shape {a.shape}")
        if not all_finite(a):
            raise ValueError(f"{_whose(who)} contains NaN or inf")
        a.setflags(write=False)
        q, qdot, pose, vel, opos, oquat, gpos, gquat, xref, obst = (a[s] for s in self._order)
        return AgentObservation(q, qdot, pose, vel, opos, oquat, gpos, gquat, xref,
                                obst.reshape(-1, 4), a,
                                None if self._wrench is None else a[self._wrench])


def _whose(who: str | None) -> str:
    """How an error names the observation: with its agent where the caller knows it."""
    return "observation" if who is None else f"observation of {who}"
