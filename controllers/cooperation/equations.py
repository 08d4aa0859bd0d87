"""The cooperative coordination of N mobile manipulators holding one object (paper section 3):
eqs. 8-20 as pure functions that check their arguments.

Every agent evaluates them every control cycle with the data it holds: its own and the latest
received ``(xdot_t,j, H_j)`` of the others, in one fixed agent order, so that all agents compute
identical results.

Conventions
-----------
- Twists are ``[vx, vy, vz, wx, wy, wz]`` in the world frame, of the object frame origin <o>,
  to which every agent prolongs its tool frame (section 3.1). All agents' tool velocities are
  therefore velocities of the same frame and can be compared, fused and projected.
- ``H_list`` is a sequence of N motion-space matrices ``H_i`` (6x6), N >= 2.
- Stacked vectors of N twists are (N, 6) arrays: row i is agent i's partition of the paper's
  6N-vector ``[x_1; ...; x_N]``.

The chain of one cycle (Algorithm 2, ``docs/tpik.md`` section 8): :func:`motion_space` (eq. 9)
-> :func:`mu_weights` (eq. 19) -> :func:`fuse` (eq. 17) -> :func:`feasible_cooperative_velocity`
(eqs. 11, 18) [+ :func:`internal_wrench_velocity`, eq. 20]; :func:`cooperative_step` runs that
chain in one call (one SVD) and returns what a trace records. :func:`grasp_constraint_matrix`
(eq. 8) serves the centralized reference policy. The arithmetic itself is in
:mod:`controllers.cooperation._core`, shared with the agent's per-cycle path.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controllers.cooperation import _core
from controllers.cooperation._core import (
    RANK_ATOL,
    RANK_RTOL,
    WEIGHTINGS,
    CooperativeStep,
)

__all__ = [
    "RANK_ATOL",
    "RANK_RTOL",
    "WEIGHTINGS",
    "CooperativeStep",
    "as_array",
    "blkdiag",
    "constrained_motion_projector",
    "constraint_matrix",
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
]


# ---------------------------------------------------------------------------------------------
# input checking (every function names the argument that was wrong)
# ---------------------------------------------------------------------------------------------
def as_array(name: str, x, shape: tuple[int | None, ...]) -> np.ndarray:
    """Float64 array of the given shape (None = any size >= 1), finite, else ValueError naming
    ``name``."""
    if type(x) is np.ndarray and x.dtype == np.float64:
        a = x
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
    return np.ascontiguousarray(a)


def _as_h_list(H_list: Sequence) -> list[np.ndarray]:
    if isinstance(H_list, np.ndarray) and H_list.ndim == 3:
        H_list = list(H_list)
    if not isinstance(H_list, Sequence) or isinstance(H_list, str | bytes):
        raise ValueError("H_list: expected a sequence of 6x6 matrices")
    if len(H_list) < 2:
        raise ValueError(f"H_list: cooperation needs at least 2 agents, got {len(H_list)}")
    return [as_array(f"H_list[{i}]", H, (6, 6)) for i, H in enumerate(H_list)]


def _check_rtol(rtol: float) -> float:
    rtol = float(rtol)
    if not (np.isfinite(rtol) and 0.0 < rtol < 1.0):
        raise ValueError(f"rtol: must lie in (0, 1), got {rtol}")
    return rtol


# ---------------------------------------------------------------------------------------------
# linear algebra
# ---------------------------------------------------------------------------------------------
def moore_penrose(X, *, rtol: float = RANK_RTOL) -> np.ndarray:
    """Moore-Penrose pseudo-inverse ``X^#`` by SVD with the cooperation's rank tolerance:
    singular values ``s_k <= rtol * s_max`` count as exactly zero (not damped)."""
    return _core.moore_penrose(as_array("X", X, (None, None)), _check_rtol(rtol))


def blkdiag(*blocks) -> np.ndarray:
    """Block-diagonal matrix of the given 2-D blocks (e.g. ``H = blkdiag(H_1, ..., H_N)``);
    also takes one sequence of blocks: ``blkdiag(H_list)``."""
    if len(blocks) == 1 and not isinstance(blocks[0], np.ndarray):
        blocks = tuple(blocks[0])
    if len(blocks) == 0:
        raise ValueError("blocks: need at least one block")
    mats = [as_array(f"blocks[{i}]", b, (None, None)) for i, b in enumerate(blocks)]
    out = np.zeros((sum(m.shape[0] for m in mats), sum(m.shape[1] for m in mats)))
    r = c = 0
    for m in mats:
        out[r : r + m.shape[0], c : c + m.shape[1]] = m
        r += m.shape[0]
        c += m.shape[1]
    return out


# ---------------------------------------------------------------------------------------------
# eq. 9: motion space
# ---------------------------------------------------------------------------------------------
def motion_space(tool_jacobian, *, rtol: float = RANK_RTOL) -> np.ndarray:
    """Motion space ``H_i = J_t,i J_t,i^#`` of one agent's tool (eq. 9), 6x6.

    ``tool_jacobian`` is the 6 x n tool Jacobian (world-frame twist of the object frame <o> per
    unit of the agent's control vector). ``H_i`` is the orthogonal projector onto the range of
    ``J_t,i``: with ``J = U S V^T`` and rank r, ``H_i = U_r U_r^T``. When the rank is 6 the
    exact identity is returned (a read-only ``np.eye(6)``, found without an SVD when a compiled
    certificate shows that ``J`` is clearly full rank), which the projections recognise to skip
    work (``H_i = I`` is the common, non-defective case)."""
    return _core.motion_space(as_array("tool_jacobian", tool_jacobian, (6, None)),
                              _check_rtol(rtol))


# ---------------------------------------------------------------------------------------------
# eqs. 17 and 19: weights and fusion
# ---------------------------------------------------------------------------------------------
def tracking_errors(xdot_ref, xdot_noncoop) -> np.ndarray:
    """``||e_i|| = ||xbar_t - xdot_t,i||`` for every agent (eq. 19), shape (N,): the plain
    Euclidean norm of the 6-vector (m/s and rad/s mixed, as in the paper)."""
    xbar = as_array("xdot_ref", xdot_ref, (6,))
    X = as_array("xdot_noncoop", xdot_noncoop, (None, 6))
    return _core.fuse_and_weigh(xbar, X, _core.EQUAL, 1.0, 0, np.zeros(X.shape[0]))[0]


def _correction(correction, n: int) -> np.ndarray:
    return np.zeros(n) if correction is None else as_array("correction", correction, (n,))


def mu_weights(xdot_ref, xdot_noncoop, mu0: float, correction=None) -> np.ndarray:
    """Cooperation weights ``mu_i = (mu0 + ||xbar_t - xdot_t,i||) * exp(c_i)`` (eq. 19), (N,).

    Args:
        xdot_ref: desired object twist ``xbar_t`` (6,) from the reference generator.
        xdot_noncoop: non-cooperative tool twists ``xdot_t,i = J_t,i ydot_i`` (eq. 16), (N, 6).
        mu0: the paper's ``mu0 > 0``; it sets how much the agents' difficulty matters relative
            to an equal split (large mu0 -> equal weights).
        correction: optional per-agent log-correction ``c`` (N,), e.g. learned; ``c = 0`` is
            the paper's rule exactly. Must keep every ``mu_i`` finite.

    The agent with the larger tracking error gets the larger weight, so the fused velocity
    leans toward the agent in difficulty (paper, after eq. 19).
    """
    xbar = as_array("xdot_ref", xdot_ref, (6,))
    X = as_array("xdot_noncoop", xdot_noncoop, (None, 6))
    mu0 = _check_mu0(mu0)
    c = _correction(correction, X.shape[0])
    return _core.fuse_and_weigh(xbar, X, _core.PAPER, mu0, 0, c)[1]


def _check_mu0(mu0) -> float:
    mu0 = float(mu0)
    if not (np.isfinite(mu0) and mu0 > 0.0):
        raise ValueError(f"mu0: must be finite and > 0, got {mu0}")
    return mu0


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
    sum is positive. Only the ratios of the weights matter."""
    X = as_array("xdot_noncoop", xdot_noncoop, (None, 6))
    w = as_array("mu", mu, (X.shape[0],))
    if (w < 0.0).any():
        raise ValueError("mu: weights must be >= 0")
    if not w.max() > 0.0:
        raise ValueError("mu: at least one weight must be > 0")
    xhat = np.empty(6)
    _core.fusion(w, X, xhat)
    return xhat


# ---------------------------------------------------------------------------------------------
# eqs. 11, 18, 20: constraint matrix and projections
# ---------------------------------------------------------------------------------------------
def constraint_matrix(H_list: Sequence) -> np.ndarray:
    """Cartesian constraint matrix C, 6(N-1) x 6N (eq. 11 generalised to N agents).

    Block row k holds ``H_k`` in block column k and ``-H_{k+1}`` in block column k+1, so that
    ``C [x_1; ...; x_N] = 0`` iff ``H_1 x_1 = H_2 x_2 = ... = H_N x_N``. For N = 2 this is the
    paper's ``C = [H_a  -H_b]``."""
    return _core.constraint_matrix(_as_h_list(H_list))


def feasible_cooperative_velocities(xhat, H_list: Sequence, *, rtol: float = RANK_RTOL):
    """All N partitions of ``H (I - C^# C) [xhat; ...; xhat]`` (eq. 18), shape (N, 6).

    The partitions are equal (to rounding; see :func:`partition_spread`) and each lies in every
    agent's motion space."""
    xhat = as_array("xhat", xhat, (6,))
    Hs = _as_h_list(H_list)
    V = _core.row_space_basis(Hs, _check_rtol(rtol))
    X = np.tile(xhat, (len(Hs), 1))
    if V is None:
        return X  # H = I and (I - C^# C) [xhat; ...] = [xhat; ...]: nothing to remove
    return _core.apply_H(Hs, X - _core.apply_constraint_projector(X, V))


def feasible_cooperative_velocity(xhat, H_list: Sequence, *, rtol: float = RANK_RTOL):
    """Feasible cooperative tool twist ``xtilde_t`` (eq. 18), shape (6,): the orthogonal
    projection of the fused ``xhat_t`` (eq. 17) onto the intersection of all agents' motion
    spaces; ``xhat`` itself when all ``H_i = I``."""
    return feasible_cooperative_velocities(xhat, H_list, rtol=rtol)[0]


def internal_wrench_velocity(H_list: Sequence, xw, *, rtol: float = RANK_RTOL) -> np.ndarray:
    """Internal-wrench term ``H C^# C [xw_1; ...; xw_N]`` of eq. 20, shape (N, 6).

    ``xw`` (N, 6) are per-agent velocity requests (:func:`squeeze_requests`). Their projection
    lies in the internal-wrench subspace ``Span(H C^# C)``: it moves no agent's tool along the
    constrained motion, only against the grasp constraint, so that (after a transient) the
    agents squeeze or stretch the object. Agent i adds row i to its ``xtilde_t``."""
    Hs = _as_h_list(H_list)
    Xw = as_array("xw", xw, (len(Hs), 6))
    V = _core.row_space_basis(Hs, _check_rtol(rtol))
    return _core.apply_H(Hs, _core.apply_constraint_projector(Xw, V))


def constrained_motion_projector(H_list: Sequence, *, rtol: float = RANK_RTOL) -> np.ndarray:
    """The 6N x 6N matrix ``H (I - C^# C)`` of eqs. 15 and 18 (for tests and analysis): the
    orthogonal projector onto ``{[x; ...; x] : x in every agent's motion space}``."""
    Hs = _as_h_list(H_list)
    C = _core.constraint_matrix(Hs)
    return blkdiag(Hs) @ (np.eye(C.shape[1]) - _core.moore_penrose(C, _check_rtol(rtol)) @ C)


def internal_wrench_projector(H_list: Sequence, *, rtol: float = RANK_RTOL) -> np.ndarray:
    """The 6N x 6N matrix ``H C^# C`` of eq. 20 (for tests and analysis)."""
    Hs = _as_h_list(H_list)
    C = _core.constraint_matrix(Hs)
    return blkdiag(Hs) @ _core.moore_penrose(C, _check_rtol(rtol)) @ C


def partition_spread(stacked) -> float:
    """Largest norm of the difference between any partition and the first one, for (N, 6)."""
    Z = as_array("stacked", stacked, (None, 6))
    return float(np.sqrt(((Z - Z[0]) ** 2).sum(axis=1)).max())


def squeeze_requests(grasp_positions, object_centre, speed: float) -> np.ndarray:
    """Internal-wrench requests ``xw_i`` for eq. 20, shape (N, 6).

    The linear part of row i is ``speed`` times the unit vector from grasp point i toward the
    object centre (``speed > 0`` squeezes, ``speed < 0`` stretches); the angular part is zero.
    Positions are world-frame (N, 3) and (3,), in metres; ``speed`` in m/s."""
    P = as_array("grasp_positions", grasp_positions, (None, 3))
    c = as_array("object_centre", object_centre, (3,))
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
# eq. 8: the grasp constraint (the centralized reference policy)
# ---------------------------------------------------------------------------------------------
def grasp_constraint_matrix(tool_jacobians: Sequence) -> np.ndarray:
    """Grasp constraint matrix G, 6(N-1) x sum(n_i) (eq. 8 generalised to N agents).

    Block row k holds ``J_t,k`` and ``-J_t,k+1`` in the column blocks of agents k and k+1, so
    that ``G [ydot_1; ...; ydot_N] = 0`` iff all agents' tool twists ``J_t,i ydot_i`` agree."""
    if not isinstance(tool_jacobians, Sequence) or len(tool_jacobians) < 2:
        raise ValueError("tool_jacobians: need a sequence of at least 2 Jacobians (6 x n_i)")
    Js = [as_array(f"tool_jacobians[{i}]", J, (6, None)) for i, J in enumerate(tool_jacobians)]
    offsets = np.cumsum([0] + [J.shape[1] for J in Js])
    G = np.zeros((6 * (len(Js) - 1), int(offsets[-1])))
    for k in range(len(Js) - 1):
        G[6 * k : 6 * k + 6, offsets[k] : offsets[k + 1]] = Js[k]
        G[6 * k : 6 * k + 6, offsets[k + 1] : offsets[k + 2]] = -Js[k + 1]
    return G


# ---------------------------------------------------------------------------------------------
# one cycle of Algorithm 2, lines 7-11 (+ eq. 20), and the evaluation metric
# ---------------------------------------------------------------------------------------------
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
        xw: optional internal-wrench requests (N, 6) (:func:`squeeze_requests`), eq. 20.
    """
    xbar = as_array("xdot_ref", xdot_ref, (6,))
    X = as_array("xdot_noncoop", xdot_noncoop, (None, 6))
    n = X.shape[0]
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting: expected one of {WEIGHTINGS}, got {weighting!r}")
    mode = WEIGHTINGS.index(weighting)
    mu0 = _check_mu0(mu0) if weighting == "paper" else 1.0
    lead = 0
    if weighting == "leader":
        if leader is None:
            raise ValueError("leader: weighting 'leader' needs the leader's index")
        lead = int(leader_weights(n, leader).argmax())
    Hs = _as_h_list(H_list)
    if len(Hs) != n:
        raise ValueError(f"H_list: {len(Hs)} matrices for {n} agents")
    Xw = None if xw is None else as_array("xw", xw, (n, 6))
    return _core.cooperative_step(xbar, X, Hs, mode, mu0, lead, _correction(correction, n), Xw,
                                  _check_rtol(rtol))


def tool_velocity_mismatch(tool_twists) -> float:
    """Largest norm of the difference between two agents' tool twists ``J_t,i ydot_i``
    (N, 6): zero when the kinematic constraint of eq. 7 holds (evaluation metric)."""
    return _core.tool_velocity_mismatch(as_array("tool_twists", tool_twists, (None, 6)))
