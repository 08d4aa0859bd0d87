"""Cooperative coordination of N mobile manipulators holding one object (paper, section 3).

Pure functions on numpy arrays; no state. Every agent calls them every control cycle with the
data it holds: its own and the latest received ``(xdot_t,j, H_j)`` of the others, in one fixed
agent order (``possible_agents``) so that all agents compute bit-identical results.

Conventions
-----------
- Twists are ``[vx, vy, vz, wx, wy, wz]`` in the world frame, of the object frame origin <o>,
  to which every agent prolongs its tool frame (section 3.1). All agents' tool velocities are
  therefore velocities of the same frame and can be compared, fused and projected.
- ``H_list`` is a sequence of N motion-space matrices ``H_i`` (6x6), N >= 2.
- Stacked vectors of N twists are (N, 6) arrays: row i is agent i's partition of the paper's
  6N-vector ``[x_1; ...; x_N]``.

The chain of one cycle (Algorithm 2, TPIK.md section 8):
``motion_space`` (eq. 9) -> ``mu_weights`` (eq. 19) -> ``fuse`` (eq. 17) ->
``feasible_cooperative_velocity`` (eqs. 11, 18) [+ ``internal_wrench_velocity``, eq. 20];
``cooperative_step`` runs that chain in one validated call (one SVD) and returns what a trace
records. ``grasp_constraint_matrix`` (eq. 8) serves the centralized reference policy.

Rank tolerance
--------------
Moore-Penrose inverses here are computed by SVD, and a singular value ``s_k`` counts as
non-zero when ``s_k > RANK_RTOL * s_max`` (and ``s_max > RANK_ATOL``). The tolerance is tiny on
purpose: eq. 9 is the exact motion space of the tool, so ``H_i = I`` (exactly, see
``motion_space``) until the Jacobian is singular to working precision. Near-singular (but
non-singular) Jacobians are the business of the TPIK's regularization and of the mu weights,
not of ``H_i``; a larger tolerance would only move the (unavoidable) jump of ``H_i`` at a
singularity to an arbitrary place.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numba import njit

from controllers._fast import _chol, _chol_solve

__all__ = [
    "RANK_ATOL",
    "RANK_RTOL",
    "blkdiag",
    "constrained_motion_projector",
    "constraint_matrix",
    "CooperativeStep",
    "cooperative_step",
    "equal_weights",
    "feasible_cooperative_velocities",
    "feasible_cooperative_velocity",
    "fuse",
    "grasp_constraint_matrix",
    "internal_wrench_projector",
    "internal_wrench_velocity",
    "leader_weights",
    "moore_penrose",
    "motion_space",
    "mu_weights",
    "partition_spread",
    "squeeze_requests",
    "tool_velocity_mismatch",
    "tracking_errors",
    "arm_motion_constraint",
    "agree_on_arm_motion",
    "ARM_AGREEMENT_RTOL",
    "WEIGHTINGS",
]

#: Relative rank tolerance of every SVD-based pseudo-inverse in this module.
RANK_RTOL = 1e-9
#: Absolute floor: a matrix whose largest singular value is below this has rank 0.
RANK_ATOL = 1e-12

_EYE6 = np.eye(6)
_EYE6.setflags(write=False)


# ---------------------------------------------------------------------------------------------
# input checking (every public function names the argument that was wrong)
# ---------------------------------------------------------------------------------------------
def _as_array(name: str, x, shape: tuple[int | None, ...]) -> np.ndarray:
    """Float64 array of the given shape (None = any size >= 1), finite, else ValueError."""
    if type(x) is np.ndarray and x.dtype == np.float64:
        a = x  # the hot path: no conversion
    else:
        try:
            a = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}: not convertible to a float array ({exc})") from None
    sh = a.shape
    if len(sh) != len(shape) or not all(
        d >= 1 if s is None else d == s for d, s in zip(sh, shape, strict=False)
    ):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {sh}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return a


def _as_h_list(H_list: Sequence) -> list[np.ndarray]:
    if isinstance(H_list, np.ndarray) and H_list.ndim == 3:
        H_list = list(H_list)
    if not isinstance(H_list, Sequence) or isinstance(H_list, str | bytes):
        raise ValueError("H_list: expected a sequence of 6x6 matrices")
    if len(H_list) < 2:
        raise ValueError(f"H_list: cooperation needs at least 2 agents, got {len(H_list)}")
    return [_as_array(f"H_list[{i}]", H, (6, 6)) for i, H in enumerate(H_list)]


def _is_identity(H: np.ndarray) -> bool:
    # motion_space returns exactly np.eye(6) for a full-rank Jacobian, so exact comparison is
    # the cheap and reliable test; a nearly-identity H simply takes the general path.
    return H is _EYE6 or bool(np.array_equal(H, _EYE6))


# ---------------------------------------------------------------------------------------------
# linear algebra
# ---------------------------------------------------------------------------------------------
def _rank(s: np.ndarray, rtol: float) -> int:
    if s.size == 0 or s[0] <= RANK_ATOL:
        return 0
    return int(np.count_nonzero(s > rtol * s[0]))


def moore_penrose(X, *, rtol: float = RANK_RTOL) -> np.ndarray:
    """Moore-Penrose pseudo-inverse ``X^#`` by SVD with the module's rank tolerance.

    Singular values ``s_k <= rtol * s_max`` are treated as exactly zero (not damped).
    """
    X = _as_array("X", X, (None, None))
    U, s, Vt = np.linalg.svd(X, full_matrices=False)
    r = _rank(s, rtol)
    return (Vt[:r].T / s[:r]) @ U[:, :r].T


def blkdiag(*blocks) -> np.ndarray:
    """Block-diagonal matrix of the given 2-D blocks (e.g. ``H = blkdiag(H_1, ..., H_N)``).

    Also takes one sequence of blocks: ``blkdiag(H_list)``.
    """
    if len(blocks) == 1 and not isinstance(blocks[0], np.ndarray):
        blocks = tuple(blocks[0])
    if len(blocks) == 0:
        raise ValueError("blocks: need at least one block")
    mats = [_as_array(f"blocks[{i}]", b, (None, None)) for i, b in enumerate(blocks)]
    rows = sum(m.shape[0] for m in mats)
    cols = sum(m.shape[1] for m in mats)
    out = np.zeros((rows, cols))
    r = c = 0
    for m in mats:
        out[r : r + m.shape[0], c : c + m.shape[1]] = m
        r += m.shape[0]
        c += m.shape[1]
    return out


# ---------------------------------------------------------------------------------------------
# eq. 9: motion space
# ---------------------------------------------------------------------------------------------
#: Relative threshold of the full-rank certificate on the eigenvalues of ``G = J J^T``:
#: ``lambda_min(G) > 1e-12 trace(G)`` means
#: ``s_min^2 > 1e-12 s_max^2`` since ``s_max^2 <= trace(G)``, i.e. ``s_min > 1e-6 s_max``,
#: three orders above RANK_RTOL. The rounding of G and of the Cholesky factorization (~1e-15
#: trace(G) relative) and of LAPACK's singular values (~1e-16 s_max) are far below that
#: margin, so a passed certificate never disagrees with the SVD's rank-6 verdict; a failed one
#: only sends the call to the SVD.
_FULL_RANK_GRAM_RTOL = 1e-12
#: The certificate is used only for rank tolerances it covers with margin.
_FULL_RANK_MAX_RTOL = 1e-8


@njit(cache=True)
def _gram(A, G):
    """``G = A A^T`` (both triangles) for the m x n ``A``; returns ``trace(G)``."""
    m, n = A.shape
    tr = 0.0
    for i in range(m):
        for j in range(i + 1):
            acc = 0.0
            for k in range(n):
                acc += A[i, k] * A[j, k]
            G[i, j] = acc
            G[j, i] = acc
        tr += G[i, i]
    return tr


@njit(cache=True)
def _clearly_full_rank_kernel(J, tau_rel):
    """True when ``G - tau I`` (``G = J J^T``, 6x6, ``tau = tau_rel trace(G)``) has a Cholesky
    factorization with positive pivots, i.e. ``lambda_min(J J^T) > tau``."""
    m = J.shape[0]
    G = np.empty((m, m))
    tr = _gram(J, G)
    # s_max >= sqrt(trace / m) must clear RANK_ATOL by far
    if not tr > 1e-20:
        return False
    # the solver's Cholesky of G - tau I (reads the lower triangle only)
    return _chol(G, m, tau_rel * tr, np.empty((m, m)))


def _clearly_full_rank(J: np.ndarray) -> bool:
    """Cheap sufficient test that the 6 x n Jacobian has rank 6 under ``RANK_RTOL``."""
    return bool(_clearly_full_rank_kernel(J, _FULL_RANK_GRAM_RTOL))


def motion_space(tool_jacobian, *, rtol: float = RANK_RTOL, fast: bool = True) -> np.ndarray:
    """Motion space ``H_i = J_t,i J_t,i^#`` of one agent's tool (eq. 9), 6x6.

    ``tool_jacobian`` is the 6 x n tool Jacobian (world-frame twist of the object frame <o>
    per unit of the agent's control vector). ``H_i`` is the orthogonal projector onto the
    range of ``J_t,i``: with ``J = U S V^T`` and rank r, ``H_i = U_r U_r^T``. When the rank is
    6 the exact identity is returned (a read-only ``np.eye(6)``), which downstream functions
    recognise to skip the projection (``H_i = I`` is the common, non-defective case).

    ``fast`` (default): first try a compiled certificate of full rank (a Cholesky of
    ``J J^T`` shifted by ``1e-12 trace``, see ``_FULL_RANK_GRAM_RTOL``) that returns the
    identity without the SVD when ``J`` is clearly full rank; the SVD decides otherwise. The
    result is the same as with ``fast=False`` (SVD only).
    """
    J = _as_array("tool_jacobian", tool_jacobian, (6, None))
    # The per-cycle hot path: a compiled certificate that J is far from rank-deficient decides
    # "rank 6" without the SVD (the answer the SVD would give; see _FULL_RANK_RTOL).
    if fast and rtol <= _FULL_RANK_MAX_RTOL and _clearly_full_rank(J):
        return _EYE6
    # singular values alone are cheaper; U is needed only in the (rare) defective case
    if _rank(np.linalg.svd(J, compute_uv=False), rtol) == 6:
        return _EYE6
    U, s, _ = np.linalg.svd(J, full_matrices=False)
    Ur = U[:, : _rank(s, rtol)]
    return Ur @ Ur.T


# ---------------------------------------------------------------------------------------------
# eqs. 17 and 19: weights and fusion
# ---------------------------------------------------------------------------------------------
def tracking_errors(xdot_ref, xdot_noncoop) -> np.ndarray:
    """``||e_i|| = ||xbar_t - xdot_t,i||`` for every agent (eq. 19), shape (N,).

    The norm is the plain Euclidean norm of the 6-vector (m/s and rad/s mixed, as in the paper).
    """
    xbar = _as_array("xdot_ref", xdot_ref, (6,))
    X = _as_array("xdot_noncoop", xdot_noncoop, (None, 6))
    d = X - xbar
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def mu_weights(xdot_ref, xdot_noncoop, mu0: float, correction=None) -> np.ndarray:
    """Cooperation weights ``mu_i = (mu0 + ||xbar_t - xdot_t,i||) * exp(c_i)`` (eq. 19), (N,).

    Args:
        xdot_ref: desired object twist ``xbar_t`` (6,) from the reference generator.
        xdot_noncoop: non-cooperative tool twists ``xdot_t,i = J_t,i ydot_i`` (eq. 16), (N, 6).
        mu0: the paper's ``mu0 > 0``; it sets how much the agents' difficulty matters relative
            to an equal split (large mu0 -> equal weights).
        correction: optional per-agent log-correction ``c`` (N,), e.g. from residual learning;
            ``c = 0`` is the paper's rule exactly. Must keep every ``mu_i`` finite.

    The agent with the larger tracking error gets the larger weight, so the fused velocity
    leans toward the agent in difficulty (paper, after eq. 19).
    """
    e = tracking_errors(xdot_ref, xdot_noncoop)
    mu0 = float(mu0)
    if not (np.isfinite(mu0) and mu0 > 0.0):
        raise ValueError(f"mu0: must be finite and > 0, got {mu0}")
    mu = mu0 + e
    if correction is not None:
        c = _as_array("correction", correction, (e.shape[0],))
        with np.errstate(over="ignore"):
            mu = mu * np.exp(c)
        if not (np.isfinite(mu).all() and (mu > 0.0).all()):
            raise ValueError("correction: exp(c) overflows or underflows the weights mu")
    return mu


def equal_weights(n_agents: int) -> np.ndarray:
    """Equal weights (the ``equal`` policy): eq. 17 becomes the plain mean."""
    if int(n_agents) < 1:
        raise ValueError(f"n_agents: must be >= 1, got {n_agents}")
    return np.ones(int(n_agents))


def leader_weights(n_agents: int, leader: int) -> np.ndarray:
    """One-hot weights (the ``leader-<agent>`` policy): eq. 17 returns the leader's velocity."""
    n = int(n_agents)
    if n < 1:
        raise ValueError(f"n_agents: must be >= 1, got {n_agents}")
    if not 0 <= int(leader) < n:
        raise ValueError(f"leader: index {leader} out of range for {n} agents")
    mu = np.zeros(n)
    mu[int(leader)] = 1.0
    return mu


def fuse(mu, xdot_noncoop) -> np.ndarray:
    """Cooperative tool twist ``xhat_t = sum_i mu_i xdot_t,i / sum_i mu_i`` (eq. 17, N agents).

    The paper requires ``mu_i > 0``; zeros are accepted too (``leader_weights``) as long as the
    sum is positive. Only the ratios of the weights matter.
    """
    X = _as_array("xdot_noncoop", xdot_noncoop, (None, 6))
    w = _as_array("mu", mu, (X.shape[0],))
    if (w < 0.0).any():
        raise ValueError("mu: weights must be >= 0")
    scale = w.max()
    if scale <= 0.0:
        raise ValueError("mu: at least one weight must be > 0")
    w = w / scale  # only ratios matter; normalising keeps huge weights from overflowing
    return (w @ X) / w.sum()


# ---------------------------------------------------------------------------------------------
# eqs. 11, 18, 20: constraint matrix and projections
# ---------------------------------------------------------------------------------------------
def constraint_matrix(H_list: Sequence) -> np.ndarray:
    """Cartesian constraint matrix C, 6(N-1) x 6N (eq. 11 generalised to N agents).

    Block row k holds ``H_k`` in block column k and ``-H_{k+1}`` in block column k+1, so that
    ``C [x_1; ...; x_N] = 0`` iff ``H_1 x_1 = H_2 x_2 = ... = H_N x_N``. For N = 2 this is the
    paper's ``C = [H_a  -H_b]``.
    """
    return _build_constraint_matrix(_as_h_list(H_list))


def _build_constraint_matrix(Hs: list[np.ndarray]) -> np.ndarray:
    n = len(Hs)
    C = np.zeros((6 * (n - 1), 6 * n))
    for k in range(n - 1):
        C[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = Hs[k]
        C[6 * k : 6 * k + 6, 6 * k + 6 : 6 * k + 12] = -Hs[k + 1]
    return C


def _row_space_basis(Hs: list[np.ndarray], rtol: float) -> np.ndarray | None:
    """Orthonormal basis V_r (6N x r) of the row space of C, so ``C^# C = V_r V_r^T``.

    None when every H_i is the identity: then C^# C has the closed form used by the callers.
    """
    if all(_is_identity(H) for H in Hs):
        return None
    C = _build_constraint_matrix(Hs)
    _, s, Vt = np.linalg.svd(C, full_matrices=False)
    return Vt[: _rank(s, rtol)].T


def _apply_constraint_projector(Z: np.ndarray, V: np.ndarray | None) -> np.ndarray:
    """``C^# C z`` for a stacked (N, 6) z."""
    if V is None:
        # All H_i = I: ker(C) = {x_1 = ... = x_N}, so C^# C z subtracts the partition mean.
        return Z - Z.mean(axis=0)
    return (V @ (V.T @ Z.reshape(-1))).reshape(Z.shape)


def _apply_H(Hs: list[np.ndarray], Z: np.ndarray) -> np.ndarray:
    """``H z`` with ``H = blkdiag(H_1..H_N)``, for a stacked (N, 6) z."""
    out = np.empty_like(Z)
    for i, H in enumerate(Hs):
        out[i] = Z[i] if _is_identity(H) else H @ Z[i]
    return out


def feasible_cooperative_velocities(xhat, H_list: Sequence, *, rtol: float = RANK_RTOL):
    """All N partitions of ``H (I - C^# C) [xhat; ...; xhat]`` (eq. 18), shape (N, 6).

    The partitions are equal (to rounding; see ``partition_spread``) and each lies in every
    agent's motion space. Exposed for tests and diagnostics; the policy needs one partition,
    ``feasible_cooperative_velocity``.
    """
    xhat = _as_array("xhat", xhat, (6,))
    Hs = _as_h_list(H_list)
    V = _row_space_basis(Hs, rtol)
    X = np.tile(xhat, (len(Hs), 1))
    if V is None:
        return X  # H = I and (I - C^# C) [xhat; ...] = [xhat; ...]: nothing to remove
    return _apply_H(Hs, X - _apply_constraint_projector(X, V))


def feasible_cooperative_velocity(xhat, H_list: Sequence, *, rtol: float = RANK_RTOL):
    """Feasible cooperative tool twist ``xtilde_t`` (eq. 18), shape (6,).

    Projects the fused twist ``xhat_t`` (eq. 17) onto the constrained motion subspace
    ``Span(H (I - C^# C))`` and returns its first partition (all are equal). The result is the
    orthogonal projection of ``xhat`` onto the intersection of all agents' motion spaces:
    when all ``H_i = I`` it is ``xhat`` itself.
    """
    return feasible_cooperative_velocities(xhat, H_list, rtol=rtol)[0]


def internal_wrench_velocity(H_list: Sequence, xw, *, rtol: float = RANK_RTOL) -> np.ndarray:
    """Internal-wrench term ``H C^# C [xw_1; ...; xw_N]`` of eq. 20, shape (N, 6).

    ``xw`` (N, 6) are per-agent velocity requests (e.g. ``squeeze_requests``). Their projection
    lies in the internal-wrench subspace ``Span(H C^# C)``: it moves no agent's tool along the
    constrained motion, only against the grasp constraint, so that (after a transient) the
    agents squeeze or stretch the object. Agent i adds row i to its ``xtilde_t``; unlike eq. 18
    the rows differ (that is the point).
    """
    Hs = _as_h_list(H_list)
    Xw = _as_array("xw", xw, (len(Hs), 6))
    V = _row_space_basis(Hs, rtol)
    return _apply_H(Hs, _apply_constraint_projector(Xw, V))


def constrained_motion_projector(H_list: Sequence, *, rtol: float = RANK_RTOL) -> np.ndarray:
    """The 6N x 6N matrix ``H (I - C^# C)`` of eqs. 15 and 18 (for tests and analysis).

    It equals the orthogonal projector onto ``{[x; ...; x] : x in every agent's motion space}``
    and is symmetric and idempotent.
    """
    Hs = _as_h_list(H_list)
    C = _build_constraint_matrix(Hs)
    return blkdiag(Hs) @ (np.eye(C.shape[1]) - moore_penrose(C, rtol=rtol) @ C)


def internal_wrench_projector(H_list: Sequence, *, rtol: float = RANK_RTOL) -> np.ndarray:
    """The 6N x 6N matrix ``H C^# C`` of eq. 20 (for tests and analysis)."""
    Hs = _as_h_list(H_list)
    C = _build_constraint_matrix(Hs)
    return blkdiag(Hs) @ moore_penrose(C, rtol=rtol) @ C


def partition_spread(stacked) -> float:
    """Largest norm of the difference between any partition and the first one, for (N, 6)."""
    Z = _as_array("stacked", stacked, (None, 6))
    return float(np.sqrt(((Z - Z[0]) ** 2).sum(axis=1)).max())


def squeeze_requests(grasp_positions, object_centre, speed: float) -> np.ndarray:
    """Internal-wrench requests ``xw_i`` for eq. 20, shape (N, 6).

    The linear part of row i is ``speed`` times the unit vector from grasp point i toward the
    object centre (``speed > 0`` squeezes, ``speed < 0`` stretches); the angular part is zero.
    Positions are world-frame (N, 3) and (3,), in metres; ``speed`` in m/s.
    """
    P = _as_array("grasp_positions", grasp_positions, (None, 3))
    c = _as_array("object_centre", object_centre, (3,))
    speed = float(speed)
    if not np.isfinite(speed):
        raise ValueError(f"speed: must be finite, got {speed}")
    d = c - P
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    if (dist < 1e-9).any():
        raise ValueError("grasp_positions: a grasp point coincides with object_centre")
    out = np.zeros((P.shape[0], 6))
    out[:, :3] = speed * d / dist[:, None]
    return out


# ---------------------------------------------------------------------------------------------
# eq. 8: reference for the centralized policy
# ---------------------------------------------------------------------------------------------
def grasp_constraint_matrix(tool_jacobians: Sequence) -> np.ndarray:
    """Grasp constraint matrix G, 6(N-1) x sum(n_i) (eq. 8 generalised to N agents).

    Block row k holds ``J_t,k`` and ``-J_t,k+1`` in the column blocks of agents k and k+1, so
    that ``G [ydot_1; ...; ydot_N] = 0`` iff all agents' tool twists ``J_t,i ydot_i`` agree.
    The ``centralized`` reference policy puts the equality task ``(a = 1, J = G, xbar = 0)``
    at the top of one TPIK over the stacked control vector (the other tasks' Jacobians are
    placed with ``blkdiag`` or by column offsets).
    """
    if not isinstance(tool_jacobians, Sequence) or len(tool_jacobians) < 2:
        raise ValueError("tool_jacobians: need a sequence of at least 2 Jacobians (6 x n_i)")
    Js = [_as_array(f"tool_jacobians[{i}]", J, (6, None)) for i, J in enumerate(tool_jacobians)]
    offsets = np.cumsum([0] + [J.shape[1] for J in Js])
    G = np.zeros((6 * (len(Js) - 1), int(offsets[-1])))
    for k in range(len(Js) - 1):
        G[6 * k : 6 * k + 6, offsets[k] : offsets[k + 1]] = Js[k]
        G[6 * k : 6 * k + 6, offsets[k + 1] : offsets[k + 2]] = -Js[k + 1]
    return G


# ---------------------------------------------------------------------------------------------
# one cycle of Algorithm 2, lines 7-11 (+ eq. 20), and the evaluation metric
# ---------------------------------------------------------------------------------------------
WEIGHTINGS = ("paper", "equal", "leader")


class CooperativeStep(NamedTuple):
    """What one agent computes from the exchanged data in one cycle (trace-ready).

    Attributes:
        error_norm: ``||xbar_t - xdot_t,i||`` per agent (N,) (eq. 19).
        mu: the weights used (N,) (after the correction, if any).
        xhat: fused cooperative twist (6,) (eq. 17).
        xtilde: feasible cooperative twist (6,) (eq. 18), common to all agents.
        references: per-agent tool-velocity references (N, 6) for the top task of action Ac:
            ``xtilde`` in every row, plus row i of the internal-wrench term (eq. 20) when
            requests were given.
    """

    error_norm: np.ndarray
    mu: np.ndarray
    xhat: np.ndarray
    xtilde: np.ndarray
    references: np.ndarray


def cooperative_step(
    xdot_ref,
    xdot_noncoop,
    H_list: Sequence,
    *,
    weighting: str = "paper",
    mu0: float = 0.1,
    leader: int | None = None,
    correction=None,
    xw=None,
    rtol: float = RANK_RTOL,
) -> CooperativeStep:
    """Algorithm 2, lines 7-11, for N agents: weights, fusion, projection (+ eq. 20).

    Args:
        xdot_ref: ``xbar_t`` (6,). xdot_noncoop: ``xdot_t,i`` (N, 6), agent order.
        H_list: the N motion spaces (eq. 9), same order.
        weighting: ``"paper"`` (eq. 19 with ``mu0``), ``"equal"`` (all mu = 1) or ``"leader"``
            (one-hot on index ``leader``: that agent imposes its velocity).
        correction: optional per-agent log-correction c (N,): ``mu_i * exp(c_i)``.
        xw: optional internal-wrench requests (N, 6) (``squeeze_requests``), eq. 20.
    """
    # validate once, then the same arithmetic as mu_weights / fuse without re-checking
    xbar = _as_array("xdot_ref", xdot_ref, (6,))
    X = _as_array("xdot_noncoop", xdot_noncoop, (None, 6))
    n = X.shape[0]
    d = X - xbar
    e = np.sqrt(np.einsum("ij,ij->i", d, d))
    if weighting == "paper":
        mu0 = float(mu0)
        if not (np.isfinite(mu0) and mu0 > 0.0):
            raise ValueError(f"mu0: must be finite and > 0, got {mu0}")
        mu = mu0 + e
    elif weighting == "equal":
        mu = equal_weights(n)
    elif weighting == "leader":
        if leader is None:
            raise ValueError("leader: weighting 'leader' needs the leader's index")
        mu = leader_weights(n, leader)
    else:
        raise ValueError(f"weighting: expected one of {WEIGHTINGS}, got {weighting!r}")
    if correction is not None:
        c = _as_array("correction", correction, (n,))
        with np.errstate(over="ignore"):
            mu = mu * np.exp(c)
        if not (np.isfinite(mu).all() and mu.max() > 0.0):
            raise ValueError("correction: exp(c) overflows or underflows the weights mu")
    w = mu / mu.max()
    xhat = (w @ X) / w.sum()  # eq. 17
    Hs = _as_h_list(H_list)
    if len(Hs) != n:
        raise ValueError(f"H_list: {len(Hs)} matrices for {n} agents")
    V = _row_space_basis(Hs, rtol)  # one SVD for eqs. 18 and 20
    T = np.broadcast_to(xhat, (n, 6))
    stacked = T if V is None else _apply_H(Hs, T - _apply_constraint_projector(T, V))
    refs = stacked.copy()
    if xw is not None:
        Xw = _as_array("xw", xw, (n, 6))
        refs += _apply_H(Hs, _apply_constraint_projector(Xw, V))
    return CooperativeStep(e, mu, xhat, stacked[0].copy(), refs)


# ---------------------------------------------------------------------------------------------
# Algorithm 1 across agents: what every arm can do this cycle
# ---------------------------------------------------------------------------------------------
#: Relative rank tolerance of the stacked arm constraints in :func:`agree_on_arm_motion`. Its
#: rows are unit normals; two agents' normals closer than ~8 degrees (a singular value below
#: 0.1 of the largest) count as one constraint, solved in least squares, so the correction
#: stays within ~10 times the residual it removes instead of growing without bound.
ARM_AGREEMENT_RTOL = 0.1

#: Number of arm columns of the 6 x 8 tool Jacobian (the base's three follow).
_N_ARM_COLS = 5


#: The compiled normal of :func:`arm_motion_constraint` is used when
#: ``lambda_min(J_a^T J_a) > 1e-8 trace`` (``s_min > 1e-4 s_max``): the projector it is read
#: from is then accurate to ~1e-8; otherwise the SVD decides (rank and basis).
_ARM_GRAM_RTOL = 1e-8


@njit(cache=True)
def _arm_normal_kernel(J, v, n_out):
    """Unit normal of ``range(J[:, :5])`` and ``n . (J[:, 5:] v)`` when the arm columns are
    clearly of rank 5: column j* of the projector ``P = I - J_a G^-1 J_a^T`` (``G = J_a^T J_a``)
    with the largest diagonal, normalized (``P = n n^T``). Returns (ok, c)."""
    G = np.empty((5, 5))
    tr = _gram(J[:, :5].T, G)
    if not tr > 1e-20:
        return False, 0.0
    L = np.empty((5, 5))
    if not _chol(G, 5, _ARM_GRAM_RTOL * tr, L):
        return False, 0.0
    _chol(G, 5, 0.0, L)
    # diag of P: 1 - a_j^T G^-1 a_j (a_j: row j of J_a), by forward substitution
    best, jstar = -1.0, 0
    w = np.empty(5)
    for j in range(6):
        for i in range(5):
            t = J[j, i]
            for q in range(i):
                t -= L[i, q] * w[q]
            w[i] = t / L[i, i]
        d = 1.0
        for i in range(5):
            d -= w[i] * w[i]
        if d > best:
            best, jstar = d, j
    z = np.empty((5, 1))
    for i in range(5):
        z[i, 0] = J[jstar, i]
    _chol_solve(L, 5, z, 1)
    norm = 0.0
    for k in range(6):
        acc = 1.0 if k == jstar else 0.0
        for i in range(5):
            acc -= J[k, i] * z[i, 0]
        n_out[k] = acc
        norm += acc * acc
    norm = np.sqrt(norm)
    c = 0.0
    for k in range(6):
        n_out[k] /= norm
        b = J[k, 5] * v[0] + J[k, 6] * v[1] + J[k, 7] * v[2]
        c += n_out[k] * b
    return True, c


def arm_motion_constraint(tool_jacobian, base_velocity, *, rtol: float = RANK_RTOL,
                          fast: bool = True):
    """The tool twists this agent's arm can produce this cycle, as linear equations.

    Algorithm 1 solves the arm part (TPIK 2) against the *measured* base velocity ``v``: the
    tool then moves at ``J_b v + J_a qdot`` (``J_a``, ``J_b``: the arm and base columns of the
    6x8 tool Jacobian, prolonged to the object frame). A 5-joint arm spans only a 5-D subspace
    of twists, so while the base has not reached its set-point the agent can realise a twist
    ``x`` only if ``N (x - J_b v) = 0``, where the rows of ``N`` span the orthogonal complement
    of ``range(J_a)`` (one row for a non-singular YouBot arm; more at arm singularities).

    Returns:
        ``(N, c)``: ``N`` (k, 6) with orthonormal rows, ``c = N J_b v`` (k,), ``k >= 1``.
        The rows are determined up to sign (and, for k > 1, rotation within the complement).

    ``fast`` (default): a compiled normal from the arm's Gram matrix when the arm is clearly
    of rank 5 (``_ARM_GRAM_RTOL``), else (and with ``fast=False``) the SVD.
    """
    J = _as_array("tool_jacobian", tool_jacobian, (6, 8))
    v = _as_array("base_velocity", base_velocity, (3,))
    return _arm_constraint_unchecked(J, v, rtol, fast and rtol <= _FULL_RANK_MAX_RTOL)


def _arm_constraint_unchecked(J: np.ndarray, v: np.ndarray, rtol: float = RANK_RTOL,
                              fast: bool = True):
    """:func:`arm_motion_constraint` for inputs known to be finite float64 (6, 8) and (3,)
    (the policy's per-cycle path: its Jacobian comes from a checked observation)."""
    if fast:
        n = np.empty(6)
        ok, c = _arm_normal_kernel(J, v, n)
        if ok:
            return n.reshape(1, 6), np.array([c])
    U, s, _ = np.linalg.svd(J[:, :_N_ARM_COLS], full_matrices=True)
    N = U[:, _rank(s, rtol):].T.copy()
    return N, N @ (J[:, _N_ARM_COLS:] @ v)


@njit(cache=True)
def _agree_kernel(x, N, c, rtol, out):
    """``out = x + N^T (N N^T)^-1 (c - N x)`` when ``lambda_min(N N^T) > rtol^2 trace`` (then
    no singular value of N is below ``rtol s_max`` and this is the pseudo-inverse solution).
    Returns False (out untouched) otherwise."""
    m = N.shape[0]
    G = np.empty((m, m))
    tr = _gram(N, G)
    L = np.empty((m, m))
    if not (tr > 0.0 and _chol(G, m, rtol * rtol * tr, L)):
        return False
    _chol(G, m, 0.0, L)
    lam = np.empty((m, 1))
    for i in range(m):
        acc = c[i]
        for k in range(6):
            acc -= N[i, k] * x[k]
        lam[i, 0] = acc
    _chol_solve(L, m, lam, 1)
    for k in range(6):
        acc = x[k]
        for i in range(m):
            acc += N[i, k] * lam[i, 0]
        out[k] = acc
    return True


def _agree_unchecked(x: np.ndarray, constraints: Sequence, rtol: float = ARM_AGREEMENT_RTOL,
                     fast: bool = True) -> np.ndarray:
    """:func:`agree_on_arm_motion` for a finite float64 ``x`` and valid constraints (the
    policy's per-cycle path)."""
    if len(constraints) == 1:
        N, c = constraints[0]
    else:
        N = np.vstack([N_i for N_i, _ in constraints])
        c = np.concatenate([c_i for _, c_i in constraints])
    if fast and N.shape[0] <= 6:
        out = np.empty(6)
        if _agree_kernel(x, N, c, float(rtol), out):
            return out
    return x + moore_penrose(N, rtol=rtol) @ (c - N @ x)


def agree_on_arm_motion(xtilde, constraints: Sequence, *, rtol: float = ARM_AGREEMENT_RTOL,
                        fast: bool = True) -> np.ndarray:
    """The twist closest to ``xtilde`` that every agent's arm can produce this cycle.

    ``constraints`` holds each agent's ``(N_i, c_i)`` of :func:`arm_motion_constraint`. The
    result is ``xtilde + N^# (c - N xtilde)`` over the stacked rows (the least-squares,
    minimum-change correction; rank tolerance ``rtol`` relative to the largest singular value
    of the stack). When every base does what its TPIK 1 asked, ``xtilde`` already satisfies
    every constraint (the Appendix property) and is returned unchanged up to rounding.
    Agents that track it with TPIK 2 then command the same tool twist (eq. 7) even while their
    bases lag, instead of each arm's best effort differing from the others'.

    ``fast`` (default): a compiled Cholesky solve of the normal equations when it certifies
    that the pseudo-inverse truncates nothing; the SVD otherwise (and with ``fast=False``).
    """
    x = _as_array("xtilde", xtilde, (6,))
    if not isinstance(constraints, Sequence) or len(constraints) < 1:
        raise ValueError("constraints: expected a non-empty sequence of (N_i, c_i)")
    checked = []
    for i, item in enumerate(constraints):
        try:
            N_i, c_i = item
        except (TypeError, ValueError):
            raise ValueError(f"constraints[{i}]: expected a pair (N_i, c_i)") from None
        N_i = _as_array(f"constraints[{i}][0]", N_i, (None, 6))
        checked.append((N_i, _as_array(f"constraints[{i}][1]", c_i, (N_i.shape[0],))))
    return _agree_unchecked(x, checked, rtol, fast)


def tool_velocity_mismatch(tool_twists) -> float:
    """Largest norm of the difference between two agents' tool twists ``J_t,i ydot_i``
    (N, 6): zero when the kinematic constraint of eq. 7 holds (evaluation metric)."""
    T = _as_array("tool_twists", tool_twists, (None, 6))
    d = T[:, None, :] - T[None, :, :]
    return float(np.sqrt(np.einsum("ijk,ijk->ij", d, d)).max())
