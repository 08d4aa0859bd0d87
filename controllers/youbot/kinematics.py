"""Kinematic model of one KUKA YouBot (holonomic base + 5-DOF arm), owned by ``controllers``.

Frames and names as in ``docs/architecture.md``; numbers from :mod:`youbot_description`
through :mod:`controllers.youbot.params`:

- base pose ``eta = [x, y, psi]`` in the world, base frame at height ``BASE_HEIGHT``;
- arm zero is the candle pose; joint axes z, y, y, y, z of their parent frames;
- ``tool`` site in ``link5`` at ``TOOL_SITE_OFFSET``, axes aligned with ``link5``;
- control vector ``ydot = [qdot_1..qdot_5, vx, vy, wz]``, base velocities in the BASE frame;
- twists ``[v; w]`` in the world frame, of the origin of the frame named.

An optional fixed tool offset (position and rotation of a frame relative to the ``tool`` site)
prolongs the tool frame, e.g. to the carried object's frame (paper section 3.1).

The per-cycle work is in compiled kernels (:mod:`controllers.youbot._kernels`); the
``*_reference`` functions here are the readable numpy versions the tests compare against.
No MuJoCo here (the tests check this model against MuJoCo's kinematics of ``coop_env``).
"""

from __future__ import annotations

import math

import numpy as np

from controllers.youbot import _kernels as kn
from controllers.youbot.params import (
    ARM_BASE_OFFSET,
    BASE_HEIGHT,
    GEOMETRY,
    JOINT_AXES,
    JOINT_LOWER,
    JOINT_UPPER,
    JOINT_VELOCITY_LIMIT,
    LINK_OFFSETS,
    N_ARM,
    N_DOF,
    TOOL_SITE_OFFSET,
)

__all__ = [
    "YouBotKinematics",
    "YouBotState",
    "joint_frames_reference",
    "manipulability_reference",
    "obstacles_from_observation",
    "quat_to_rotation",
    "tool_pose_jacobian_reference",
]


# --------------------------------------------------------------------------------------------
# readable numpy references (the tests compare the kernels against these)
# --------------------------------------------------------------------------------------------
def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    if axis == 2:
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    if axis == 1:
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def joint_frames_reference(q: np.ndarray, eta: np.ndarray):
    """World origins (5x3) and axes (5x3) of the arm joints, and the tool-site pose."""
    R = _rot(2, eta[2])
    p = np.array([eta[0], eta[1], BASE_HEIGHT]) + R @ ARM_BASE_OFFSET
    origins, axes = [], []
    for i in range(N_ARM):
        p = p + R @ LINK_OFFSETS[i]
        origins.append(p.copy())
        axes.append(R[:, JOINT_AXES[i]].copy())
        R = R @ _rot(int(JOINT_AXES[i]), q[i])
    p_site = p + R @ TOOL_SITE_OFFSET
    return np.array(origins), np.array(axes), p_site, R


def tool_pose_jacobian_reference(q, eta, offset_position=None, offset_rotation=None):
    """Numpy reference: (p, R, J 6x8) of the offset tool frame."""
    origins, axes, p_site, R_site = joint_frames_reference(np.asarray(q), np.asarray(eta))
    off_p = np.zeros(3) if offset_position is None else np.asarray(offset_position)
    off_R = np.eye(3) if offset_rotation is None else np.asarray(offset_rotation)
    p = p_site + R_site @ off_p
    R = R_site @ off_R
    J = np.zeros((6, N_DOF))
    for i in range(N_ARM):
        J[:3, i] = np.cross(axes[i], p - origins[i])
        J[3:, i] = axes[i]
    Rb = _rot(2, eta[2])
    J[:3, 5] = Rb[:, 0]
    J[:3, 6] = Rb[:, 1]
    J[:3, 7] = np.cross([0.0, 0.0, 1.0], p - np.array([eta[0], eta[1], BASE_HEIGHT]))
    J[5, 7] = 1.0
    return p, R, J


def manipulability_reference(q: np.ndarray) -> tuple[float, np.ndarray]:
    """Numpy reference: mu = prod of singular values of the 6x5 arm Jacobian, and its gradient
    dmu/dq_j = mu trace(J^# dJ/dq_j), with dJ/dq_j by central finite differences."""
    q = np.asarray(q, dtype=float)
    eta0 = np.zeros(3)
    J = tool_pose_jacobian_reference(q, eta0)[2][:, :N_ARM]
    mu = float(np.prod(np.linalg.svd(J, compute_uv=False)))
    Jp = np.linalg.pinv(J)
    grad = np.zeros(N_ARM)
    h = 1e-6
    for j in range(N_ARM):
        dq = np.zeros(N_ARM)
        dq[j] = h
        dJ = (
            tool_pose_jacobian_reference(q + dq, eta0)[2][:, :N_ARM]
            - tool_pose_jacobian_reference(q - dq, eta0)[2][:, :N_ARM]
        ) / (2 * h)
        grad[j] = mu * np.trace(Jp @ dJ)
    return mu, grad


# --------------------------------------------------------------------------------------------
# checked public helpers
# --------------------------------------------------------------------------------------------
def _as_vector(name: str, value, size: int) -> np.ndarray:
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def _as_rotation(name: str, value) -> np.ndarray:
    R = np.ascontiguousarray(value, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got {R.shape}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"{name} must be a rotation matrix (orthonormal, det +1)")
    return R


def quat_to_rotation(quat, out: np.ndarray | None = None) -> np.ndarray:
    """Rotation matrix of a quaternion ``(w, x, y, z)`` (normalized here; MuJoCo's order);
    ValueError for a non-finite or zero quaternion (``out`` is then left untouched)."""
    q = np.ascontiguousarray(quat, dtype=np.float64)
    if q.shape != (4,):
        raise ValueError(f"quaternion must have 4 entries (w, x, y, z), got shape {q.shape}")
    R = np.empty((3, 3)) if out is None else out
    if not kn.quat_to_rotation(q, R):
        raise ValueError(f"quaternion must be finite and non-zero, got {quat!r}")
    return R


def obstacles_from_observation(rows, eta) -> np.ndarray:
    """World obstacle rows ``[cx, cy, radius]`` (K, 3) from the observation's rows
    ``(dx, dy, radius, valid)`` (K, 4): centre minus base position in world axes, see
    ``docs/architecture.md``. Rows with ``valid == 0`` get radius -1 (unused slot)."""
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    if rows.ndim == 1 and rows.size % 4 == 0:
        rows = rows.reshape(-1, 4)
    if rows.ndim != 2 or rows.shape[1] != 4:
        raise ValueError(f"obstacle rows must have shape (K, 4) (dx, dy, radius, valid), got "
                         f"{rows.shape}")
    eta = _as_vector("eta", eta, 3)
    out = np.empty((rows.shape[0], 3))
    kn.obstacle_rows(rows, eta, out)
    return out


# --------------------------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------------------------
class YouBotKinematics:
    """Forward kinematics, tool Jacobian and manipulability of one YouBot.

    Args:
        tool_offset_position: position (3) of the tool frame relative to the ``tool`` site,
            in the site's axes (default zero). The cooperative policy sets the grasp offset
            here to prolong the tool frame to the object frame (section 3.1).
        tool_offset_rotation: rotation (3x3) of the tool frame relative to the ``tool`` site
            (default identity).

    Every query method also accepts a per-call offset and returns fresh arrays;
    :meth:`update_state` fills a :class:`YouBotState` without allocating (the control loops'
    path).
    """

    n_arm = N_ARM
    n = N_DOF
    base_height = BASE_HEIGHT
    joint_lower = JOINT_LOWER
    joint_upper = JOINT_UPPER
    joint_velocity_limit = JOINT_VELOCITY_LIMIT

    def __init__(self, tool_offset_position=None, tool_offset_rotation=None):
        self.tool_offset_position = np.zeros(3)
        self.tool_offset_rotation = np.eye(3)
        self.set_tool_offset(tool_offset_position, tool_offset_rotation)
        self._jp = np.empty((N_ARM, 3))
        self._jz = np.empty((N_ARM, 3))
        self._p_site = np.empty(3)
        self._G = np.empty((N_ARM, N_ARM))
        self._K = np.empty((N_ARM, 6))
        self._Ja = np.empty((6, N_ARM))

    def set_tool_offset(self, position=None, rotation=None) -> None:
        """Set the fixed offset of the tool frame w.r.t. the ``tool`` site (None: zero /
        identity)."""
        self.tool_offset_position[:] = (
            0.0 if position is None else _as_vector("tool offset position", position, 3))
        self.tool_offset_rotation[:] = (
            np.eye(3) if rotation is None else _as_rotation("tool offset rotation", rotation))

    def _offset(self, position, rotation):
        p = self.tool_offset_position if position is None else _as_vector(
            "offset_position", position, 3)
        R = self.tool_offset_rotation if rotation is None else _as_rotation(
            "offset_rotation", rotation)
        return p, R

    def tool_pose(self, q, eta, offset_position=None, offset_rotation=None):
        """Tool frame pose in the world: ``(p (3,), R (3, 3))``."""
        p, R, _ = self.tool_pose_jacobian(q, eta, offset_position, offset_rotation)
        return p, R

    def tool_jacobian(self, q, eta, offset_position=None, offset_rotation=None) -> np.ndarray:
        """6x8 Jacobian: world twist ``[v; w]`` of the tool frame origin w.r.t.
        ``ydot = [qdot; vx, vy, wz]`` (base velocities in the base frame)."""
        return self.tool_pose_jacobian(q, eta, offset_position, offset_rotation)[2]

    def tool_pose_jacobian(self, q, eta, offset_position=None, offset_rotation=None):
        """``(p, R, J)`` in one pass."""
        q = _as_vector("q", q, N_ARM)
        eta = _as_vector("eta", eta, 3)
        off_p, off_R = self._offset(offset_position, offset_rotation)
        p, R, J = np.empty(3), np.empty((3, 3)), np.empty((6, N_DOF))
        kn.chain(GEOMETRY, JOINT_AXES, q, eta, off_p, off_R, p, R, J, self._jp, self._jz,
                 self._p_site)
        return p, R, J

    def arm_jacobian(self, q, eta=None) -> np.ndarray:
        """6x5 Jacobian of the ``tool`` site (no offset) w.r.t. qdot, world frame (base frame
        when eta is None): the matrix whose singular values define the manipulability."""
        q = _as_vector("q", q, N_ARM)
        eta = np.zeros(3) if eta is None else _as_vector("eta", eta, 3)
        p, R, J = np.empty(3), np.empty((3, 3)), np.empty((6, N_DOF))
        kn.chain(GEOMETRY, JOINT_AXES, q, eta, np.zeros(3), np.eye(3), p, R, J, self._jp,
                 self._jz, self._p_site)
        Ja = np.empty((6, N_ARM))
        kn.arm_jacobian(self._jp, self._jz, self._p_site, Ja)
        return Ja

    def manipulability(self, q) -> tuple[float, np.ndarray]:
        """``(mu, dmu/dq (5,))``: mu = product of the singular values of the 6x5 arm Jacobian
        (``docs/tpik.md`` section 5), gradient ``mu * trace(J^# dJ/dq_j)`` (analytic)."""
        Ja = self.arm_jacobian(q)
        grad = np.empty(N_ARM)
        mu = kn.manipulability(Ja, self._jp, self._jz, self._p_site, grad, self._G, self._K)
        return mu, grad

    def update_state(self, state: YouBotState) -> None:
        """Fill the kinematic cache of ``state`` (tool pose, tool Jacobian, mu, gradient) from
        its q and eta in one pass, without allocation."""
        kn.chain(GEOMETRY, JOINT_AXES, state.q, state.eta, self.tool_offset_position,
                 self.tool_offset_rotation, state.tool_position, state.tool_rotation,
                 state.tool_jacobian, self._jp, self._jz, self._p_site)
        # the arm Jacobian is the tool site's, whatever the tool offset is
        kn.arm_jacobian(self._jp, self._jz, self._p_site, self._Ja)
        state.site_position[:] = self._p_site
        kn.site_jacobian(self._Ja, self._p_site, state.eta, state.site_jacobian)
        state.mu = kn.manipulability(self._Ja, self._jp, self._jz, self._p_site,
                                     state.mu_gradient, self._G, self._K)


class YouBotState:
    """What the tasks read in one control cycle: the measured configuration plus the kinematic
    results, computed once per cycle by :meth:`update` so several tasks share them.

    Attributes:
        q (5), eta (3): arm joints and base pose [x, y, psi] (world).
        base_velocity (3): measured base velocity [vx, vy, wz] in the base frame.
        obstacles (K, 3): obstacle rows [cx, cy, radius] in the world (vertical cylinders);
            K may be 0. Rows with radius < 0 are ignored (unused slots).
        tool_position (3), tool_rotation (3x3), tool_jacobian (6x8): tool frame (with the
            kinematics' tool offset) and its Jacobian.
        site_position (3), site_jacobian (3x8): the tool site (the gripper, without the tool
            offset) and the Jacobian of its position (the arm's reach, for the obstacle task).
        mu (float), mu_gradient (5): manipulability of the tool site and its gradient.
        time (float): control time [s], used by action transitions.
    """

    def __init__(self, kinematics: YouBotKinematics, max_obstacles: int = 0):
        self.kinematics = kinematics
        self.q = np.zeros(N_ARM)
        self.eta = np.zeros(3)
        self.base_velocity = np.zeros(3)
        self.obstacles = np.zeros((max_obstacles, 3))
        self.obstacles[:, 2] = -1.0
        self.tool_position = np.zeros(3)
        self.tool_rotation = np.eye(3)
        self.tool_jacobian = np.zeros((6, N_DOF))
        self.site_position = np.zeros(3)
        self.site_jacobian = np.zeros((3, N_DOF))
        self.mu = 0.0
        self.mu_gradient = np.zeros(N_ARM)
        self.time = 0.0

    @property
    def max_obstacles(self) -> int:
        return self.obstacles.shape[0]

    def update(self, q, eta, base_velocity=None, obstacles=None,
               time: float | None = None) -> YouBotState:
        """Copy the (checked) measurements in and recompute the kinematic cache. Returns
        self."""
        self.q[:] = _as_vector("q", q, N_ARM)
        self.eta[:] = _as_vector("eta", eta, 3)
        if base_velocity is not None:
            self.base_velocity[:] = _as_vector("base_velocity", base_velocity, 3)
        if obstacles is not None:
            obs = np.asarray(obstacles, dtype=np.float64)
            if obs.ndim != 2 or obs.shape[1] != 3:
                raise ValueError(f"obstacles must have shape (K, 3) [cx, cy, radius], got "
                                 f"{obs.shape}")
            if obs.shape[0] > self.max_obstacles:
                raise ValueError(f"{obs.shape[0]} obstacles given, state holds at most "
                                 f"{self.max_obstacles} (max_obstacles)")
            if not np.all(np.isfinite(obs)):
                raise ValueError("obstacles must be finite")
            k = obs.shape[0]
            self.obstacles[:k] = obs
            self.obstacles[k:] = 0.0
            self.obstacles[k:, 2] = -1.0
        if time is not None:
            self.time = float(time)
        self.kinematics.update_state(self)
        return self
