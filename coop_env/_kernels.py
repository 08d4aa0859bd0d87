"""Compiled (numba) kernels of the environment's step path.

A control cycle of the env must cost little more than its physics (target: <= 25 % over raw
``mj_step``), and with N agents a dozen small numpy calls per cycle would already cost more
than the physics. These kernels do the per-cycle arithmetic in one call each, writing into
preallocated buffers. They mirror, line by line, the documented semantics in
:class:`coop_env.transport_env.CoopTransportEnv`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import youbot_description as yd

#: The mecanum base's wheel budget (``youbot_description``): every base command must satisfy
#: ``|vx| + |vy| + (l + w) |wz| <= r w_max``; compile-time constants of :func:`apply_actions`.
WHEEL_HALF_DISTANCE = float(yd.WHEEL_HALF_DISTANCE)
WHEEL_BUDGET = float(yd.WHEEL_RADIUS * yd.WHEEL_SPEED_LIMIT)

#: The order of the observation fields whose offsets :func:`observe` takes.
OBS_FIELDS = ("q", "qdot", "base_pose", "base_vel", "object_pos", "object_quat", "grasp_pos",
              "grasp_quat", "xdot_ref", "goal", "obstacles")


@njit(cache=True)
def apply_actions(act, low, high, noise, qpos, qpos_yaw, ctrl, act_base, act_arm, cmd,
                  qpos_arm, arm_lo, arm_hi, dt):
    """Check, clip and apply the (N, 8) actions; returns the first agent with a non-finite
    value, or -1 (then nothing was written).

    Each arm joint's rate is bounded so that one cycle ``dt`` at it ends no further out than
    its stop ``arm_lo`` / ``arm_hi`` (5,) (the driver's soft limits; -inf / inf: none), and a
    joint at or past a stop gets no command further out (the bounded value is written back
    into ``act``).

    Each base command is then scaled, direction kept, into what the four mecanum wheels can
    do (``|vx| + |vy| + (l + w) |wz| <= r w_max``; the clipped values are written back into
    ``act``), rotated from the base frame into the world-frame slide joints with the yaw at the
    start of the cycle; ``noise`` (N, 3) is added in the base frame first.
    """
    n = act.shape[0]
    for i in range(n):
        for k in range(8):
            if not math.isfinite(act[i, k]):
                return i
    for i in range(n):
        for k in range(8):
            v = act[i, k]
            if v < low[k]:
                v = low[k]
            elif v > high[k]:
                v = high[k]
            act[i, k] = v
        need = abs(act[i, 5]) + abs(act[i, 6]) + WHEEL_HALF_DISTANCE * abs(act[i, 7])
        if need > WHEEL_BUDGET:
            f = WHEEL_BUDGET / need
            for k in range(5, 8):
                act[i, k] *= f
        psi = qpos[qpos_yaw[i]]
        c, s = math.cos(psi), math.sin(psi)
        vx = act[i, 5] + noise[i, 0]
        vy = act[i, 6] + noise[i, 1]
        cmd[i, 0] = c * vx - s * vy
        cmd[i, 1] = s * vx + c * vy
        cmd[i, 2] = act[i, 7] + noise[i, 2]
        for k in range(3):
            ctrl[act_base[i, k]] = cmd[i, k]
        for k in range(5):
            v = act[i, k]
            qj = qpos[qpos_arm[i, k]]
            if v > 0.0 and qj + v * dt > arm_hi[k]:
                v = max(0.0, (arm_hi[k] - qj) / dt)
                act[i, k] = v
            elif v < 0.0 and qj + v * dt < arm_lo[k]:
                v = min(0.0, (arm_lo[k] - qj) / dt)
                act[i, k] = v
            ctrl[act_arm[i, k]] = v
    return -1


@njit(cache=True)
def measure(qvel, xmat, efc_j, efc_force, nv, obj_body, obj_dof, wrench, twist):
    """Grasp wrenches (N, 6) and object twist (6,), world frame.

    The weld rows come first in the efc arrays, 6 per weld in equality order; their
    generalized force on the object's free joint is ``J_rows^T f_rows``: entries 0:3 are the
    world force on the object, 3:6 the torque about its origin in the object frame.
    """
    n = wrench.shape[0]
    r = xmat[obj_body]
    for i in range(n):
        gen = np.zeros(6)
        for k in range(6):
            row = 6 * i + k
            f = efc_force[row]
            base = row * nv
            for j in range(6):
                gen[j] += efc_j[base + obj_dof[j]] * f
        for j in range(3):
            wrench[i, j] = gen[j]
        for j in range(3):
            wrench[i, 3 + j] = r[3 * j] * gen[3] + r[3 * j + 1] * gen[4] + r[3 * j + 2] * gen[5]
    for j in range(3):
        twist[j] = qvel[obj_dof[j]]
    w0, w1, w2 = qvel[obj_dof[3]], qvel[obj_dof[4]], qvel[obj_dof[5]]
    for j in range(3):  # free joint angular velocity is in the body frame
        twist[3 + j] = r[3 * j] * w0 + r[3 * j + 1] * w1 + r[3 * j + 2] * w2


@njit(cache=True)
def observe(qpos, qvel, xpos, xquat, qpos_arm, dof_arm, qpos_base, dof_base, obj_body,
            obst, grasp_pos, grasp_quat, xdot_ref, goal, box_half, off, obs, clearance):
    """Fill the (N, 39 + 4K) observations and clearances. ``off`` holds the start offsets of
    the layout's fields in :data:`OBS_FIELDS` order (``coop_env.layout.transport_layout``)."""
    n = obs.shape[0]
    m = obst.shape[0]
    key = np.empty(m)
    order = np.empty(m, dtype=np.int64)
    for i in range(n):
        o = obs[i]
        for k in range(5):
            o[off[0] + k] = qpos[qpos_arm[i, k]]
            o[off[1] + k] = qvel[dof_arm[i, k]]
        x, y, psi = qpos[qpos_base[i, 0]], qpos[qpos_base[i, 1]], qpos[qpos_base[i, 2]]
        o[off[2]], o[off[2] + 1], o[off[2] + 2] = x, y, psi
        c, s = math.cos(psi), math.sin(psi)
        vx, vy = qvel[dof_base[i, 0]], qvel[dof_base[i, 1]]
        o[off[3]] = c * vx + s * vy
        o[off[3] + 1] = -s * vx + c * vy
        o[off[3] + 2] = qvel[dof_base[i, 2]]
        for k in range(3):
            o[off[4] + k] = xpos[obj_body, k]
            o[off[6] + k] = grasp_pos[i, k]
            o[off[9] + k] = goal[k]
        for k in range(4):
            o[off[5] + k] = xquat[obj_body, k]
            o[off[7] + k] = grasp_quat[i, k]
        for k in range(6):
            o[off[8] + k] = xdot_ref[k]
        best = 100.0
        for j in range(m):
            dx, dy = obst[j, 0] - x, obst[j, 1] - y
            key[j] = math.hypot(dx, dy) - obst[j, 2]
            order[j] = j
            # base box (oriented) to circle: distance from the centre to the box minus r
            lx = abs(c * dx + s * dy) - box_half[0]
            ly = abs(-s * dx + c * dy) - box_half[1]
            out = math.hypot(max(lx, 0.0), max(ly, 0.0)) + min(max(lx, ly), 0.0) - obst[j, 2]
            if j == 0 or out < best:
                best = out
        clearance[i] = best
        for a in range(1, m):  # insertion sort, nearest surface first (stable)
            b = a
            while b > 0 and key[order[b - 1]] > key[order[b]]:
                order[b - 1], order[b] = order[b], order[b - 1]
                b -= 1
        for r in range(m):
            j = order[r]
            o[off[10] + 4 * r] = obst[j, 0] - x
            o[off[10] + 4 * r + 1] = obst[j, 1] - y
            o[off[10] + 4 * r + 2] = obst[j, 2]
            o[off[10] + 4 * r + 3] = 1.0


@njit(cache=True)
def grasp_forces(wrench, out):
    """The two force metrics of every grasp (``coop_env.metrics``) into ``out`` (2, N): row 0
    the grasp force ``||f_i||``, row 1 the internal force ``||f_i - mean_j f_j||``."""
    n = wrench.shape[0]
    m0, m1, m2 = 0.0, 0.0, 0.0
    for i in range(n):
        m0 += wrench[i, 0]
        m1 += wrench[i, 1]
        m2 += wrench[i, 2]
    m0, m1, m2 = m0 / n, m1 / n, m2 / n
    for i in range(n):
        f0, f1, f2 = wrench[i, 0], wrench[i, 1], wrench[i, 2]
        out[0, i] = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        d0, d1, d2 = f0 - m0, f1 - m1, f2 - m2
        out[1, i] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@njit(cache=True)
def load_summary(wrench, twist, xdot_ref, forces):
    """Fill ``forces`` (:func:`grasp_forces`) and return (largest grasp force, largest grasp
    torque, sum of the internal forces, ||twist - xdot_ref||)."""
    grasp_forces(wrench, forces)
    fmax, tmax, fint = 0.0, 0.0, 0.0
    for i in range(wrench.shape[0]):
        t = math.sqrt(wrench[i, 3] ** 2 + wrench[i, 4] ** 2 + wrench[i, 5] ** 2)
        fmax, tmax, fint = max(fmax, forces[0, i]), max(tmax, t), fint + forces[1, i]
    e = 0.0
    for k in range(6):
        e += (twist[k] - xdot_ref[k]) ** 2
    return fmax, tmax, fint, math.sqrt(e)


@njit(cache=True)
def position_loop(goal, z0, tilt0, gain, v_max, w_max, pos, mat, out):
    """Saturated position loop of :class:`coop_env.scenarios.GoalPositionLoop` (mat: 3x3)."""
    vx, vy = gain * (goal[0] - pos[0]), gain * (goal[1] - pos[1])
    speed = math.hypot(vx, vy)
    if speed > v_max:
        vx, vy = vx * v_max / speed, vy * v_max / speed
    out[0], out[1] = vx, vy
    out[2] = min(max(gain * (z0 - pos[2]), -v_max), v_max)
    yaw = math.atan2(mat[1, 0], mat[0, 0])
    e_yaw = (goal[2] - yaw + math.pi) % (2 * math.pi) - math.pi
    out[5] = min(max(gain * e_yaw, -w_max), w_max)
    # hold = Rz(yaw) tilt0; rotation error R_e = hold mat^T, as a rotation vector
    c, s = math.cos(yaw), math.sin(yaw)
    hold = np.empty((3, 3))
    for j in range(3):
        hold[0, j] = c * tilt0[0, j] - s * tilt0[1, j]
        hold[1, j] = s * tilt0[0, j] + c * tilt0[1, j]
        hold[2, j] = tilt0[2, j]
    re = np.zeros((3, 3))  # explicit loops: numba's @ needs scipy's BLAS
    for a in range(3):
        for b in range(3):
            for k in range(3):
                re[a, b] += hold[a, k] * mat[b, k]
    cos_a = min(max((re[0, 0] + re[1, 1] + re[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    angle = math.acos(cos_a)
    sin_a = math.sin(angle)
    scale = 0.5 if sin_a < 1e-9 else angle / (2.0 * sin_a)
    ex = scale * (re[2, 1] - re[1, 2])
    ey = scale * (re[0, 2] - re[2, 0])
    out[3] = min(max(gain * ex, -w_max), w_max)
    out[4] = min(max(gain * ey, -w_max), w_max)


@njit(cache=True)
def after_step(qpos, qvel, xpos, xquat, xmat, efc_j, efc_force, nv, obj_body, obj_dof, index,
               obst, grasp, goal, box_half, off, ref_old, ref_new, wrench, twist, forces, obs,
               clearance):
    """Everything a control cycle computes after ``mj_step``, in one compiled call.

    One numba dispatch costs about as much as the arithmetic it runs, so :func:`measure`,
    :func:`load_summary`, the goal error and :func:`observe` run here together (each exactly
    as when called alone). The load summary compares the twist with ``ref_old`` (the reference
    the cycle was driven by); the observations carry ``ref_new`` (the next cycle's).
    Each array argument adds ~0.1 us of dispatch, so the per-agent address arrays come packed
    as ``index`` (N, 16) = [qpos_arm | dof_arm | qpos_base | dof_base] and the grasp transform
    as ``grasp`` (N, 7) = [grasp_pos | grasp_quat].
    Returns ``(f_max, t_max, f_internal_sum, track, ex, ey, yaw_err)``; the caller takes the goal
    distance with Python's ``math.hypot``, whose correctly rounded result differs in the last
    bit from the C library's ``hypot`` that numba calls.
    """
    measure(qvel, xmat, efc_j, efc_force, nv, obj_body, obj_dof, wrench, twist)
    fmax, tmax, fint, track = load_summary(wrench, twist, ref_old, forces)
    ex, ey = goal[0] - xpos[obj_body, 0], goal[1] - xpos[obj_body, 1]
    r = xmat[obj_body]
    yaw_err = (goal[2] - math.atan2(r[3], r[0]) + math.pi) % (2 * math.pi) - math.pi
    observe(qpos, qvel, xpos, xquat, index[:, 0:5], index[:, 5:10], index[:, 10:13],
            index[:, 13:16], obj_body, obst, grasp[:, 0:3], grasp[:, 3:7], ref_new, goal,
            box_half, off, obs, clearance)
    return fmax, tmax, fint, track, ex, ey, yaw_err
