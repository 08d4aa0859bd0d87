"""Kinematic model of one KUKA YouBot (holonomic base + 5-DOF arm), owned by ``controllers``.

Numbers from ``YOUBOT.md``; frames and names as in ``docs/architecture.md``:

- base pose ``eta = [x, y, psi]`` in the world, base frame at height 0.084 m;
- arm zero is the candle pose; joint axes z, y, y, y, z of their parent frames;
- ``tool`` site in ``link5`` at (0, 0, 0.0875), axes aligned with ``link5``;
- control vector ``ydot = [qdot_1..qdot_5, vx, vy, wz]``, base velocities in the BASE frame;
- twists ``[v; w]`` in the world frame, of the origin of the frame named.

An optional fixed tool offset (position and rotation of a frame relative to the ``tool`` site)
prolongs the tool frame, e.g. to the carried object's frame (paper section 3.1).

The hot kernels are plain loops compiled with numba; ``*_reference`` functions are the readable
numpy versions that the tests compare against. No MuJoCo here.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

BASE_HEIGHT = 0.084
ARM_BASE_OFFSET = np.array([0.143, 0.0, 0.046])
# Position of each link frame (= joint origin) in its parent frame, YOUBOT.md arm table.
LINK_OFFSETS = np.array(
    [
        [0.024, 0.0, 0.096],
        [0.033, 0.0, 0.019],
        [0.0, 0.0, 0.155],
        [0.0, 0.0, 0.135],
        [-0.002, 0.0, 0.130],
    ]
)
# Joint axis index in its parent frame: 2 = z, 1 = y.
JOINT_AXES = np.array([2, 1, 1, 1, 2], dtype=np.int64)
TOOL_SITE_OFFSET = np.array([0.0, 0.0, 0.0875])
JOINT_LOWER = np.array([-2.9496, -1.1345, -2.6354, -1.7890, -2.9234])
JOINT_UPPER = np.array([2.9496, 1.5708, 2.5482, 1.7890, 2.9234])
JOINT_VELOCITY_LIMIT = np.full(5, math.pi / 2)
BASE_LINEAR_SPEED_LIMIT = 0.8
BASE_ANGULAR_SPEED_LIMIT = 2.0

N_ARM = 5
N_DOF = 8
# Tikhonov term added to J^T J (5x5) before the Cholesky factorization of the manipulability
# kernel: it keeps the gradient finite at exact singularities (e.g. the candle pose) and changes
# mu by less than ~1e-6 there, by ~1e-8 relative where mu is near any useful threshold.
MANIPULABILITY_EPS = 1e-12


# --------------------------------------------------------------------------------------------
# numba kernels
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def _chain_kernel(q, eta, off_p, off_R, p_out, R_out, J_out, jp, jz, p_site):
    """Forward kinematics and the 6x8 Jacobian of the (offset) tool frame.

    Fills p_out (3), R_out (3x3), J_out (6x8), the joint origins jp (5x3) and world axes
    jz (5x3), and the tool-site origin p_site (3), all in the world frame.
    """
    c = math.cos(eta[2])
    s = math.sin(eta[2])
    # current frame: position p, rotation R (columns = axes in world)
    R = np.empty((3, 3))
    Rn = np.empty((3, 3))
    R[0, 0] = c
    R[0, 1] = -s
    R[0, 2] = 0.0
    R[1, 0] = s
    R[1, 1] = c
    R[1, 2] = 0.0
    R[2, 0] = 0.0
    R[2, 1] = 0.0
    R[2, 2] = 1.0
    px = eta[0] + c * 0.143
    py = eta[1] + s * 0.143
    pz = BASE_HEIGHT + 0.046
    offs = (
        (0.024, 0.0, 0.096),
        (0.033, 0.0, 0.019),
        (0.0, 0.0, 0.155),
        (0.0, 0.0, 0.135),
        (-0.002, 0.0, 0.130),
    )
    axes = (2, 1, 1, 1, 2)
    for i in range(5):
        ox, oy, oz = offs[i]
        px += R[0, 0] * ox + R[0, 1] * oy + R[0, 2] * oz
        py += R[1, 0] * ox + R[1, 1] * oy + R[1, 2] * oz
        pz += R[2, 0] * ox + R[2, 1] * oy + R[2, 2] * oz
        jp[i, 0] = px
        jp[i, 1] = py
        jp[i, 2] = pz
        ax = axes[i]
        jz[i, 0] = R[0, ax]
        jz[i, 1] = R[1, ax]
        jz[i, 2] = R[2, ax]
        cq = math.cos(q[i])
        sq = math.sin(q[i])
        if ax == 2:  # R <- R Rz(q)
            for r in range(3):
                a0 = R[r, 0]
                a1 = R[r, 1]
                Rn[r, 0] = a0 * cq + a1 * sq
                Rn[r, 1] = -a0 * sq + a1 * cq
                Rn[r, 2] = R[r, 2]
        else:  # R <- R Ry(q)
            for r in range(3):
                a0 = R[r, 0]
                a2 = R[r, 2]
                Rn[r, 0] = a0 * cq - a2 * sq
                Rn[r, 1] = R[r, 1]
                Rn[r, 2] = a0 * sq + a2 * cq
        for r in range(3):
            for k in range(3):
                R[r, k] = Rn[r, k]
    # tool site
    px += R[0, 2] * 0.0875
    py += R[1, 2] * 0.0875
    pz += R[2, 2] * 0.0875
    p_site[0] = px
    p_site[1] = py
    p_site[2] = pz
    # offset tool frame: p_o = p_t + R_t off_p, R_o = R_t off_R
    for r in range(3):
        p_out[r] = p_site[r] + R[r, 0] * off_p[0] + R[r, 1] * off_p[1] + R[r, 2] * off_p[2]
        for k in range(3):
            R_out[r, k] = R[r, 0] * off_R[0, k] + R[r, 1] * off_R[1, k] + R[r, 2] * off_R[2, k]
    # arm columns: [z_i x (p - p_i); z_i]
    for i in range(5):
        dx = p_out[0] - jp[i, 0]
        dy = p_out[1] - jp[i, 1]
        dz = p_out[2] - jp[i, 2]
        zx = jz[i, 0]
        zy = jz[i, 1]
        zz = jz[i, 2]
        J_out[0, i] = zy * dz - zz * dy
        J_out[1, i] = zz * dx - zx * dz
        J_out[2, i] = zx * dy - zy * dx
        J_out[3, i] = zx
        J_out[4, i] = zy
        J_out[5, i] = zz
    # base columns, velocities in the base frame: vx along R e_x, vy along R e_y, wz about z
    for r in range(6):
        J_out[r, 5] = 0.0
        J_out[r, 6] = 0.0
        J_out[r, 7] = 0.0
    J_out[0, 5] = c
    J_out[1, 5] = s
    J_out[0, 6] = -s
    J_out[1, 6] = c
    J_out[0, 7] = -(p_out[1] - eta[1])
    J_out[1, 7] = p_out[0] - eta[0]
    J_out[5, 7] = 1.0


@njit(cache=True)
def _arm_jacobian_kernel(jp, jz, p_site, Ja):
    """6x5 geometric Jacobian of the tool site w.r.t. qdot (world frame)."""
    for i in range(5):
        dx = p_site[0] - jp[i, 0]
        dy = p_site[1] - jp[i, 1]
        dz = p_site[2] - jp[i, 2]
        zx = jz[i, 0]
        zy = jz[i, 1]
        zz = jz[i, 2]
        Ja[0, i] = zy * dz - zz * dy
        Ja[1, i] = zz * dx - zx * dz
        Ja[2, i] = zx * dy - zy * dx
        Ja[3, i] = zx
        Ja[4, i] = zy
        Ja[5, i] = zz


@njit(cache=True)
def _manipulability_kernel(Ja, jp, jz, p_site, grad, G, K):
    """mu = prod sigma_i(Ja) = sqrt(det(Ja^T Ja)) and dmu/dq_j = mu trace(Ja^# dJa/dq_j).

    G (5x5) and K (5x6) are work buffers. dJa/dq_j is analytic for a serial chain of revolute
    joints: for column i with p = tool point,
      j <  i: d[z_i x (p - p_i)] = z_j x (z_i x (p - p_i)),  dz_i = z_j x z_i
      j >= i: d[z_i x (p - p_i)] = z_i x (z_j x (p - p_j)),  dz_i = 0.
    """
    # G = Ja^T Ja + eps I, lower Cholesky in place
    for a in range(5):
        for b in range(a + 1):
            acc = 0.0
            for r in range(6):
                acc += Ja[r, a] * Ja[r, b]
            G[a, b] = acc
        G[a, a] += MANIPULABILITY_EPS
    logdet = 0.0
    for k in range(5):
        d = G[k, k]
        for m in range(k):
            d -= G[k, m] * G[k, m]
        if d <= 0.0:  # only reachable through round-off when Ja loses rank
            d = MANIPULABILITY_EPS
        d = math.sqrt(d)
        G[k, k] = d
        logdet += math.log(d)
        for a in range(k + 1, 5):
            acc = G[a, k]
            for m in range(k):
                acc -= G[a, m] * G[k, m]
            G[a, k] = acc / d
    mu = math.exp(logdet)
    # K = G^{-1} Ja^T = Ja^#  (5x6): solve L L^T K = Ja^T column by column
    for r in range(6):
        for a in range(5):  # forward
            acc = Ja[r, a]
            for m in range(a):
                acc -= G[a, m] * K[m, r]
            K[a, r] = acc / G[a, a]
        for a in range(4, -1, -1):  # backward
            acc = K[a, r]
            for m in range(a + 1, 5):
                acc -= G[m, a] * K[m, r]
            K[a, r] = acc / G[a, a]
    # grad_j = mu * sum_{i, r} K[i, r] dJa[r, i]/dq_j
    for j in range(5):
        zjx = jz[j, 0]
        zjy = jz[j, 1]
        zjz = jz[j, 2]
        # z_j x (p - p_j), shared by all columns i <= j
        ex = p_site[0] - jp[j, 0]
        ey = p_site[1] - jp[j, 1]
        ez = p_site[2] - jp[j, 2]
        wx = zjy * ez - zjz * ey
        wy = zjz * ex - zjx * ez
        wz = zjx * ey - zjy * ex
        tr = 0.0
        for i in range(5):
            zix = jz[i, 0]
            ziy = jz[i, 1]
            ziz = jz[i, 2]
            if j < i:
                # u = z_i x (p - p_i) = linear column i
                ux = Ja[0, i]
                uy = Ja[1, i]
                uz = Ja[2, i]
                lx = zjy * uz - zjz * uy
                ly = zjz * ux - zjx * uz
                lz = zjx * uy - zjy * ux
                axx = zjy * ziz - zjz * ziy
                ayy = zjz * zix - zjx * ziz
                azz = zjx * ziy - zjy * zix
            else:
                lx = ziy * wz - ziz * wy
                ly = ziz * wx - zix * wz
                lz = zix * wy - ziy * wx
                axx = 0.0
                ayy = 0.0
                azz = 0.0
            tr += K[i, 0] * lx + K[i, 1] * ly + K[i, 2] * lz
            tr += K[i, 3] * axx + K[i, 4] * ayy + K[i, 5] * azz
        grad[j] = mu * tr
    return mu


# --------------------------------------------------------------------------------------------
# readable numpy references (tests compare the kernels against these)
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
# public API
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


class YouBotKinematics:
    """Forward kinematics, tool Jacobian and manipulability of one YouBot.

    Args:
        tool_offset_position: position (3) of the tool frame relative to the ``tool`` site,
            in the site's axes (default zero). The cooperative policy passes the grasp
            offset here to prolong the tool frame to the object frame (section 3.1).
        tool_offset_rotation: rotation (3x3) of the tool frame relative to the ``tool`` site
            (default identity).

    Every method also accepts a per-call offset. Outputs of the ``*_into`` style method
    :meth:`compute_into` are written into caller buffers (no allocation); the other methods
    return fresh arrays.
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
        self._zero3 = np.zeros(3)
        self._eye3 = np.eye(3)
        self._p = np.empty(3)
        self._R = np.empty((3, 3))
        self._J = np.empty((6, N_DOF))

    def set_tool_offset(self, position=None, rotation=None) -> None:
        """Set the default fixed offset of the tool frame w.r.t. the ``tool`` site."""
        self.tool_offset_position = (
            np.zeros(3) if position is None else _as_vector("tool offset position", position, 3)
        )
        self.tool_offset_rotation = (
            np.eye(3) if rotation is None else _as_rotation("tool offset rotation", rotation)
        )

    def _offset(self, position, rotation):
        p = self.tool_offset_position if position is None else _as_vector(
            "offset_position", position, 3
        )
        R = self.tool_offset_rotation if rotation is None else _as_rotation(
            "offset_rotation", rotation
        )
        return p, R

    def compute_into(self, q, eta, p_out, R_out, J_out, offset_position=None,
                     offset_rotation=None) -> None:
        """Fill tool position p_out (3), rotation R_out (3x3) and Jacobian J_out (6x8).

        No validation and no allocation: the fast path for control loops. q (5), eta (3)
        must be float64 arrays.
        """
        off_p, off_R = self._offset(offset_position, offset_rotation)
        _chain_kernel(q, eta, off_p, off_R, p_out, R_out, J_out, self._jp, self._jz,
                      self._p_site)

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
        p = np.empty(3)
        R = np.empty((3, 3))
        J = np.empty((6, N_DOF))
        self.compute_into(q, eta, p, R, J, offset_position, offset_rotation)
        return p, R, J

    def arm_jacobian(self, q, eta=None) -> np.ndarray:
        """6x5 Jacobian of the ``tool`` site (no offset) w.r.t. qdot, world frame (base frame
        when eta is None): the matrix whose singular values define the manipulability."""
        q = _as_vector("q", q, N_ARM)
        eta = np.zeros(3) if eta is None else _as_vector("eta", eta, 3)
        p = np.empty(3)
        R = np.empty((3, 3))
        J = np.empty((6, N_DOF))
        _chain_kernel(q, eta, np.zeros(3), np.eye(3), p, R, J, self._jp, self._jz,
                      self._p_site)
        Ja = np.empty((6, N_ARM))
        _arm_jacobian_kernel(self._jp, self._jz, self._p_site, Ja)
        return Ja

    def manipulability(self, q) -> tuple[float, np.ndarray]:
        """``(mu, dmu/dq (5,))``: mu = product of the singular values of the 6x5 arm Jacobian
        (TPIK.md section 5), gradient ``mu * trace(J^# dJ/dq_j)`` (analytic dJ/dq_j)."""
        q = _as_vector("q", q, N_ARM)
        grad = np.empty(N_ARM)
        mu = self.manipulability_into(q, grad)
        return mu, grad

    def manipulability_into(self, q, grad_out) -> float:
        """Fast path of :meth:`manipulability`: writes the gradient into grad_out (5)."""
        _chain_kernel(q, self._zero3, self._zero3, self._eye3, self._p, self._R, self._J,
                      self._jp, self._jz, self._p_site)
        _arm_jacobian_kernel(self._jp, self._jz, self._p_site, self._Ja)
        return _manipulability_kernel(self._Ja, self._jp, self._jz, self._p_site, grad_out,
                                      self._G, self._K)

    def update_state(self, state: YouBotState) -> None:
        """Fill the kinematic cache of ``state`` (tool pose, tool Jacobian, mu, gradient) from
        its q, eta in one pass, without allocation."""
        _chain_kernel(state.q, state.eta, self.tool_offset_position, self.tool_offset_rotation,
                      state.tool_position, state.tool_rotation, state.tool_jacobian,
                      self._jp, self._jz, self._p_site)
        # The arm Jacobian must be the tool site's, whatever the tool offset is.
        _arm_jacobian_kernel(self._jp, self._jz, self._p_site, self._Ja)
        state.mu = _manipulability_kernel(self._Ja, self._jp, self._jz, self._p_site,
                                          state.mu_gradient, self._G, self._K)


def quat_to_rotation(quat, out: np.ndarray | None = None) -> np.ndarray:
    """Rotation matrix of a quaternion ``(w, x, y, z)`` (normalized here; MuJoCo's order)."""
    w, x, y, z = (float(c) for c in quat)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (math.isfinite(n) and n > 1e-12):
        raise ValueError(f"quaternion must be finite and non-zero, got {quat!r}")
    w, x, y, z = w / n, x / n, y / n, z / n
    R = np.empty((3, 3)) if out is None else out
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    return R


@njit(cache=True)
def _quat_to_rotation_kernel(quat, out):
    """:func:`quat_to_rotation` compiled (the same operations in the same order); returns
    False, leaving ``out`` untouched, for a non-finite or zero quaternion."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (math.isfinite(n) and n > 1e-12):
        return False
    w, x, y, z = w / n, x / n, y / n, z / n
    out[0, 0] = 1 - 2 * (y * y + z * z)
    out[0, 1] = 2 * (x * y - w * z)
    out[0, 2] = 2 * (x * z + w * y)
    out[1, 0] = 2 * (x * y + w * z)
    out[1, 1] = 1 - 2 * (x * x + z * z)
    out[1, 2] = 2 * (y * z - w * x)
    out[2, 0] = 2 * (x * z - w * y)
    out[2, 1] = 2 * (y * z + w * x)
    out[2, 2] = 1 - 2 * (x * x + y * y)
    return True


def quat_to_rotation_into(quat: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Fast path of :func:`quat_to_rotation` for a float64 (4,) ``quat`` and a (3, 3)
    ``out`` (the control loop's); same result, same ValueError."""
    if not _quat_to_rotation_kernel(quat, out):
        raise ValueError(f"quaternion must be finite and non-zero, got {quat!r}")
    return out


@njit(cache=True)
def _obstacle_rows_kernel(rows, eta, out):
    for k in range(rows.shape[0]):
        out[k, 0] = eta[0] + rows[k, 0]
        out[k, 1] = eta[1] + rows[k, 1]
        out[k, 2] = rows[k, 2] if rows[k, 3] > 0.5 else -1.0


def obstacles_into(rows: np.ndarray, eta: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Fast path of :func:`obstacles_from_observation`: float64 ``rows`` (K, 4), ``eta`` (3,)
    and ``out`` (K, 3) of matching K, not checked; same values."""
    _obstacle_rows_kernel(rows, eta, out)
    return out


def obstacles_from_observation(rows, eta) -> np.ndarray:
    """World obstacle rows ``[cx, cy, radius]`` (K, 3) from the observation's rows
    ``(dx, dy, radius, valid)`` (K, 4): centre minus base position in world axes, see
    ``docs/architecture.md``. Rows with ``valid == 0`` get radius -1 (unused slot)."""
    rows = np.asarray(rows, dtype=np.float64)
    if rows.ndim == 1 and rows.size % 4 == 0:
        rows = rows.reshape(-1, 4)
    if rows.ndim != 2 or rows.shape[1] != 4:
        raise ValueError(f"obstacle rows must have shape (K, 4) (dx, dy, radius, valid), got "
                         f"{rows.shape}")
    eta = _as_vector("eta", eta, 3)
    out = np.empty((rows.shape[0], 3))
    out[:, 0] = eta[0] + rows[:, 0]
    out[:, 1] = eta[1] + rows[:, 1]
    out[:, 2] = np.where(rows[:, 3] > 0.5, rows[:, 2], -1.0)
    return out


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
        self.mu = 0.0
        self.mu_gradient = np.zeros(N_ARM)
        self.time = 0.0

    def update(self, q, eta, base_velocity=None, obstacles=None, time: float | None = None,
               validate: bool = True) -> YouBotState:
        """Copy the measurements in (validated unless ``validate=False``) and recompute the
        kinematic cache. Returns self."""
        if validate:
            q = _as_vector("q", q, N_ARM)
            eta = _as_vector("eta", eta, 3)
            if base_velocity is not None:
                base_velocity = _as_vector("base_velocity", base_velocity, 3)
        self.q[:] = q
        self.eta[:] = eta
        if base_velocity is not None:
            self.base_velocity[:] = base_velocity
        if obstacles is not None:
            obs = np.asarray(obstacles, dtype=np.float64)
            if obs.ndim != 2 or obs.shape[1] != 3:
                raise ValueError(f"obstacles must have shape (K, 3) [cx, cy, radius], got "
                                 f"{obs.shape}")
            if obs.shape[0] > self.obstacles.shape[0]:
                raise ValueError(f"{obs.shape[0]} obstacles given, state holds at most "
                                 f"{self.obstacles.shape[0]} (max_obstacles)")
            if validate and not np.all(np.isfinite(obs)):
                raise ValueError("obstacles must be finite")
            k = obs.shape[0]
            self.obstacles[:k] = obs
            self.obstacles[k:] = 0.0
            self.obstacles[k:, 2] = -1.0
        if time is not None:
            self.time = float(time)
        self.kinematics.update_state(self)
        return self
