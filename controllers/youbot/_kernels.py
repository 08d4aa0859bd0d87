"""Compiled (numba) kinematics of one YouBot: forward kinematics and the tool Jacobian, the
arm Jacobian, the manipulability and its analytic gradient, quaternions, obstacle rows.

Private to :mod:`controllers.youbot`; the readable numpy references are in
:mod:`controllers.youbot.kinematics` and the tests compare the two. The robot's numbers come in
as arguments (:data:`controllers.youbot.params.GEOMETRY`), never as literals, so that
``youbot_description`` is the one place they are written.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Tikhonov term added to ``J^T J`` (5x5) before the Cholesky factorization of the
#: manipulability kernel: it keeps the gradient finite at exact singularities (e.g. the candle
#: pose) and changes mu by less than ~1e-6 there.
MANIPULABILITY_EPS = 1e-12


@njit(cache=True)
def chain(geo, axes, q, eta, off_p, off_R, p_out, R_out, J_out, jp, jz, p_site):
    """Forward kinematics and the 6x8 Jacobian of the (offset) tool frame.

    ``geo`` (8, 3) and ``axes`` (5,) are :data:`controllers.youbot.params.GEOMETRY` and
    ``JOINT_AXES``. Fills p_out (3), R_out (3x3), J_out (6x8), the joint origins jp (5x3) and
    world axes jz (5x3), and the tool-site origin p_site (3), all in the world frame.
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
    bx, by, bz = geo[0, 0], geo[0, 1], geo[0, 2]  # arm base offset in the base frame
    px = eta[0] + c * bx - s * by
    py = eta[1] + s * bx + c * by
    pz = geo[7, 0] + bz
    for i in range(5):
        ox, oy, oz = geo[1 + i, 0], geo[1 + i, 1], geo[1 + i, 2]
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
    tx, ty, tz = geo[6, 0], geo[6, 1], geo[6, 2]
    px += R[0, 0] * tx + R[0, 1] * ty + R[0, 2] * tz
    py += R[1, 0] * tx + R[1, 1] * ty + R[1, 2] * tz
    pz += R[2, 0] * tx + R[2, 1] * ty + R[2, 2] * tz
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
def site_jacobian(Ja, p_site, eta, J_out):
    """The 3x8 Jacobian of the tool site's world position with respect to ``[qdot; vx, vy,
    wz]`` (base velocities in the base frame): the arm Jacobian's linear rows, then
    ``R(psi)`` for the base translation and ``z x (p_site - p_base)`` for its yaw."""
    c = math.cos(eta[2])
    s = math.sin(eta[2])
    for r in range(3):
        for j in range(5):
            J_out[r, j] = Ja[r, j]
    J_out[0, 5] = c
    J_out[1, 5] = s
    J_out[2, 5] = 0.0
    J_out[0, 6] = -s
    J_out[1, 6] = c
    J_out[2, 6] = 0.0
    J_out[0, 7] = -(p_site[1] - eta[1])
    J_out[1, 7] = p_site[0] - eta[0]
    J_out[2, 7] = 0.0


@njit(cache=True)
def arm_jacobian(jp, jz, p_site, Ja):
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
def manipulability(Ja, jp, jz, p_site, grad, G, K):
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


@njit(cache=True)
def quat_to_rotation(quat, out):
    """Rotation matrix of a quaternion ``(w, x, y, z)`` (normalized here; MuJoCo's order) into
    ``out``; returns False, leaving ``out`` untouched, for a non-finite or zero quaternion."""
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


@njit(cache=True)
def obstacle_rows(rows, eta, out):
    """World obstacle rows ``[cx, cy, radius]`` (K, 3) from observation rows ``(dx, dy, radius,
    valid)`` (K, 4) (centre minus base position, world axes); invalid rows get radius -1."""
    for k in range(rows.shape[0]):
        out[k, 0] = eta[0] + rows[k, 0]
        out[k, 1] = eta[1] + rows[k, 1]
        out[k, 2] = rows[k, 2] if rows[k, 3] > 0.5 else -1.0
