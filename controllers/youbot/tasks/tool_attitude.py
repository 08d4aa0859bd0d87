"""o5: tool attitude control with the versor-lemma error (paper section 2.4; ``docs/tpik.md``
section 5)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from controllers.tpik import Task, check_positive, saturate_compiled
from controllers.youbot.params import N_DOF


@njit(cache=True)
def _versor_lemma_kernel(R1, R2, rho):
    sx = 0.0
    sy = 0.0
    sz = 0.0
    tr = 0.0
    for i in range(3):
        ax, ay, az = R1[0, i], R1[1, i], R1[2, i]
        bx, by, bz = R2[0, i], R2[1, i], R2[2, i]
        sx += ay * bz - az * by
        sy += az * bx - ax * bz
        sz += ax * by - ay * bx
        tr += ax * bx + ay * by + az * bz
    sx *= 0.5
    sy *= 0.5
    sz *= 0.5
    cth = max(-1.0, min(1.0, 0.5 * (tr - 1.0)))
    sth = math.sqrt(sx * sx + sy * sy + sz * sz)
    th = math.atan2(sth, cth)
    if cth >= 0.0:
        # th in [0, pi/2]: th / sin(th) is well conditioned (-> 1 as th -> 0)
        k = th / sth if sth > 1e-12 else 1.0
        rho[0] = k * sx
        rho[1] = k * sy
        rho[2] = k * sz
        return
    # th > pi/2: a a^T = (sym(R2 R1^T) - cos(th) I) / (1 - cos(th)), 1 - cos(th) > 1
    best = -1.0
    col = 0
    aa = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            e_rc = 0.0
            e_cr = 0.0
            for m in range(3):
                e_rc += R2[r, m] * R1[c, m]
                e_cr += R2[c, m] * R1[r, m]
            v = 0.5 * (e_rc + e_cr)
            if r == c:
                v -= cth
            aa[r, c] = v / (1.0 - cth)
        if aa[r, r] > best:
            best = aa[r, r]
            col = r
    scale = 1.0 / math.sqrt(max(best, 1e-300))
    ax = aa[0, col] * scale
    ay = aa[1, col] * scale
    az = aa[2, col] * scale
    if ax * sx + ay * sy + az * sz < 0.0:  # sign from the versor lemma (sin th >= 0)
        ax, ay, az = -ax, -ay, -az
    n = math.sqrt(ax * ax + ay * ay + az * az)
    rho[0] = th * ax / n
    rho[1] = th * ay / n
    rho[2] = th * az / n


def orientation_error(R1: np.ndarray, R2: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Rotation vector ``rho = th * a`` (world frame) such that ``R2 = Rot(a, th) R1``, by the
    versor lemma: ``a sin(th) = 0.5 sum_i r1_i x r2_i``, ``cos(th) = (sum_i r1_i . r2_i - 1) / 2``
    (r_i: columns). For ``th > pi/2`` (sin th -> 0 near pi) the axis comes from the symmetric
    part of ``R2 R1^T = cos(th) I + (1 - cos th) a a^T + sin(th) [a]x``, its sign from the
    versor lemma.
    """
    rho = np.empty(3) if out is None else out
    _versor_lemma_kernel(np.ascontiguousarray(R1, dtype=np.float64),
                         np.ascontiguousarray(R2, dtype=np.float64), rho)
    return rho


@njit(cache=True)
def _tool_attitude_kernel(R, tool_J, target, gain, max_rate, x, a, J, xbar):
    _versor_lemma_kernel(R, target, x)
    for r in range(3):
        a[r] = 1.0
        xbar[r] = gain * x[r]
        for c in range(J.shape[1]):
            J[r, c] = tool_J[3 + r, c]
    saturate_compiled(xbar, max_rate)


class ToolAttitudeTask(Task):
    """Bring the tool frame's orientation to ``target`` (3x3 rotation, world): 3 rows.

    ``x`` = the rotation vector error ``rho`` from the current to the target orientation
    (versor lemma, :func:`orientation_error`), ``J = `` angular rows of the tool Jacobian
    (the tool's angular velocity drives ``R`` toward ``target``), activation 1, reference rate
    ``gain * rho`` saturated at ``max_rate`` [rad/s] (direction preserving).
    """

    name = "tool_attitude"

    def __init__(self, target=None, gain: float = 1.0, max_rate: float = 0.5):
        super().__init__(3, N_DOF)
        self.gain = check_positive("gain", gain)
        self.max_rate = check_positive("max_rate", max_rate, allow_inf=True)
        self.target = np.eye(3)
        if target is not None:
            self.set_target(target)

    def set_target(self, target) -> None:
        R = np.asarray(target, dtype=float)
        if (R.shape != (3, 3) or not np.all(np.isfinite(R))
                or not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0):
            raise ValueError("tool attitude target must be a 3x3 rotation matrix")
        self.target[:] = R

    @property
    def error(self) -> np.ndarray:
        """Rotation vector from the current to the target orientation at the last update."""
        return self.x

    def _fill(self, state, activation, jacobian, reference_rate) -> None:
        _tool_attitude_kernel(state.tool_rotation, state.tool_jacobian, self.target, self.gain,
                              self.max_rate, self.x, activation, jacobian, reference_rate)
