"""The one implementation of the cooperation's arithmetic (paper section 3), unchecked.

Private to :mod:`controllers.cooperation`: :mod:`~controllers.cooperation.equations` and
:mod:`~controllers.cooperation.arm_agreement` check their arguments and call these; the agent
(:mod:`~controllers.cooperation.agent`), whose inputs are checked where they enter, calls them
directly every control cycle.

Twists are ``[vx, vy, vz, wx, wy, wz]`` in the world frame, of the object frame origin; stacked
twists of N agents are (N, 6) arrays (row i: agent i's partition of the paper's 6N-vector).

Rank tolerance: Moore-Penrose inverses are computed by SVD and a singular value ``s_k`` counts
as non-zero when ``s_k > RANK_RTOL * s_max`` (and ``s_max > RANK_ATOL``). It is tiny on purpose:
eq. 9 is the exact motion space of the tool, so ``H_i = I`` until the Jacobian is singular to
working precision; near-singular Jacobians are the business of the TPIK's regularization and of
the weights, and a larger tolerance would only move the (unavoidable) jump of ``H_i`` at a
singularity to an arbitrary place.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numba import njit

from controllers._linalg import chol, chol_solve, gram, sym_eig
from controllers.tpik.reference import bell

#: Relative rank tolerance of every SVD-based pseudo-inverse of the cooperation.
RANK_RTOL = 1e-9
#: Absolute floor: a matrix whose largest singular value is below this has rank 0.
RANK_ATOL = 1e-12
#: The full-rank certificate of eq. 9: ``lambda_min(J J^T) > 1e-12 trace(J J^T)`` means
#: ``s_min > 1e-6 s_max`` (since ``s_max^2 <= trace``), three orders above RANK_RTOL: the
#: rounding of the Gram matrix and of its Cholesky factorization (~1e-15 relative) is far
#: below that margin, so a passed certificate never disagrees with the SVD's rank-6 verdict; a
#: failed one only sends the call to the SVD.
FULL_RANK_GRAM_RTOL = 1e-12
#: The certificate is used only for rank tolerances it covers with margin.
FULL_RANK_MAX_RTOL = 1e-8
#: Relative rank tolerance of the stacked arm constraints of the arm agreement. Its rows are
#: unit normals; two agents' normals closer than ~8 degrees (a singular value below 0.1 of the
#: largest) count as one constraint, solved in least squares, so the correction stays within
#: ~10 times the residual it removes instead of growing without bound.
ARM_AGREEMENT_RTOL = 0.1
#: The compiled arm normal is used when ``lambda_min(J_a^T J_a) > 1e-8 trace`` (``s_min >
#: 1e-4 s_max``): the projector it is read from is then accurate to ~1e-8; else the SVD decides.
ARM_GRAM_RTOL = 1e-8
#: ``(lam, theta)`` of TPIK 2's constrained-tool-velocity level under shared damping
#: (``ControllerConfig.shared_damping``): the agreed twist already carries the arms' damping, so
#: TPIK 2 only keeps a floor far below the YouBot arm's weakest squared singular value at its
#: working poses (about 1e-4), which still bounds the joint rates at an exact singularity.
SHARED_DAMPING_TOOL_LEVEL = (1e-6, 1e-5)
#: Number of arm columns of the 6 x 8 tool Jacobian (the base's three follow).
N_ARM_COLUMNS = 5

IDENTITY6 = np.eye(6)
IDENTITY6.setflags(write=False)

#: weighting modes of eq. 17's weights, as the kernels take them
WEIGHTINGS = ("paper", "equal", "leader")
PAPER, EQUAL, LEADER = 0, 1, 2


class CooperativeStep(NamedTuple):
    """What one agent computes from the exchanged data in one cycle (Algorithm 2 lines 7-11).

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


# ---------------------------------------------------------------------------------------------
# eq. 9
# ---------------------------------------------------------------------------------------------
@njit(cache=True)
def _clearly_full_rank(J, tau_rel):
    """True when ``G - tau I`` (``G = J J^T``, ``tau = tau_rel trace(G)``) has a Cholesky
    factorization with positive pivots, i.e. ``lambda_min(J J^T) > tau``."""
    m = J.shape[0]
    G = np.empty((m, m))
    tr = gram(J, G)
    if not tr > 1e-20:  # s_max >= sqrt(trace / m) must clear RANK_ATOL by far
        return False
    return chol(G, m, tau_rel * tr, np.empty((m, m)))


def rank(s: np.ndarray, rtol: float) -> int:
    if s.size == 0 or s[0] <= RANK_ATOL:
        return 0
    return int(np.count_nonzero(s > rtol * s[0]))


def moore_penrose(X: np.ndarray, rtol: float = RANK_RTOL) -> np.ndarray:
    U, s, Vt = np.linalg.svd(X, full_matrices=False)
    r = rank(s, rtol)
    return (Vt[:r].T / s[:r]) @ U[:, :r].T


def motion_space(J: np.ndarray, rtol: float = RANK_RTOL) -> np.ndarray:
    """``H = J J^#`` (eq. 9): the exact :data:`IDENTITY6` when ``J`` has rank 6 (the compiled
    certificate first, the SVD when it fails), else the projector ``U_r U_r^T``."""
    if rtol <= FULL_RANK_MAX_RTOL and _clearly_full_rank(J, FULL_RANK_GRAM_RTOL):
        return IDENTITY6
    if rank(np.linalg.svd(J, compute_uv=False), rtol) == J.shape[0]:
        return IDENTITY6
    U, s, _ = np.linalg.svd(J, full_matrices=False)
    Ur = U[:, :rank(s, rtol)]
    return Ur @ Ur.T


def is_identity(H: np.ndarray) -> bool:
    # motion_space returns exactly IDENTITY6 for a full-rank Jacobian, so exact comparison is
    # the cheap and reliable test; a nearly-identity H simply takes the general path
    return H is IDENTITY6 or bool(np.array_equal(H, IDENTITY6))


# ---------------------------------------------------------------------------------------------
# eqs. 17 and 19
# ---------------------------------------------------------------------------------------------
@njit(cache=True)
def fusion(mu, X, xhat):
    """Eq. 17: ``xhat = sum mu_i xdot_i / sum mu_i`` for weights ``mu >= 0`` (normalized by the
    largest first, so huge weights do not overflow). Returns False when no weight is > 0."""
    big = 0.0
    for i in range(mu.shape[0]):
        if mu[i] > big:
            big = mu[i]
    if not big > 0.0:
        return False
    total = 0.0
    for k in range(6):
        xhat[k] = 0.0
    for i in range(X.shape[0]):
        w = mu[i] / big
        total += w
        for k in range(6):
            xhat[k] += w * X[i, k]
    for k in range(6):
        xhat[k] /= total
    return True


@njit(cache=True)
def weights_and_fusion(xref, X, mode, mu0, leader, c, e, mu, xhat):
    """Eq. 19's tracking errors ``e_i = ||xbar_t - xdot_t,i||``, the weights (``mode``: PAPER
    ``mu0 + e_i``, EQUAL 1, LEADER one-hot on ``leader``) times ``exp(c_i)``, and eq. 17's
    fusion (:func:`fusion`). Returns False when the weights are not finite and positive in sum
    (nothing is fused then)."""
    n = X.shape[0]
    for i in range(n):
        acc = 0.0
        for k in range(6):
            d = X[i, k] - xref[k]
            acc += d * d
        e[i] = np.sqrt(acc)
    for i in range(n):
        if mode == PAPER:
            w = mu0 + e[i]
        elif mode == EQUAL:
            w = 1.0
        else:
            w = 1.0 if i == leader else 0.0
        if c[i] != 0.0:
            w *= np.exp(c[i])
        if not (np.isfinite(w) and w >= 0.0):
            return False
        mu[i] = w
    return fusion(mu, X, xhat)


def fuse_and_weigh(xref: np.ndarray, X: np.ndarray, mode: int, mu0: float, leader: int,
                   c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(e, mu, xhat)`` of :func:`weights_and_fusion`, ValueError when the weights fail."""
    n = X.shape[0]
    e, mu, xhat = np.empty(n), np.empty(n), np.empty(6)
    if not weights_and_fusion(xref, X, mode, mu0, leader, c, e, mu, xhat):
        raise ValueError("correction: exp(c) overflows or underflows the weights mu")
    return e, mu, xhat


# ---------------------------------------------------------------------------------------------
# eqs. 11, 18, 20
# ---------------------------------------------------------------------------------------------
def constraint_matrix(Hs: Sequence[np.ndarray]) -> np.ndarray:
    """C, 6(N-1) x 6N: block row k holds ``H_k`` and ``-H_{k+1}`` (eq. 11 for N agents)."""
    n = len(Hs)
    C = np.zeros((6 * (n - 1), 6 * n))
    for k in range(n - 1):
        C[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = Hs[k]
        C[6 * k : 6 * k + 6, 6 * k + 6 : 6 * k + 12] = -Hs[k + 1]
    return C


def row_space_basis(Hs: Sequence[np.ndarray], rtol: float = RANK_RTOL) -> np.ndarray | None:
    """Orthonormal basis V_r (6N x r) of the row space of C, so ``C^# C = V_r V_r^T``; None
    when every ``H_i`` is the identity (then ``C^# C`` subtracts the partition mean)."""
    if all(is_identity(H) for H in Hs):
        return None
    _, s, Vt = np.linalg.svd(constraint_matrix(Hs), full_matrices=False)
    return Vt[: rank(s, rtol)].T


def apply_constraint_projector(Z: np.ndarray, V: np.ndarray | None) -> np.ndarray:
    """``C^# C z`` for a stacked (N, 6) z."""
    if V is None:
        return Z - Z.mean(axis=0)
    return (V @ (V.T @ Z.reshape(-1))).reshape(Z.shape)


def apply_H(Hs: Sequence[np.ndarray], Z: np.ndarray) -> np.ndarray:
    """``H z`` with ``H = blkdiag(H_1..H_N)``, for a stacked (N, 6) z."""
    out = np.empty_like(Z)
    for i, H in enumerate(Hs):
        out[i] = Z[i] if is_identity(H) else H @ Z[i]
    return out


def cooperative_step(xref: np.ndarray, X: np.ndarray, Hs: Sequence[np.ndarray], mode: int,
                     mu0: float, leader: int, c: np.ndarray, xw: np.ndarray | None,
                     rtol: float = RANK_RTOL) -> CooperativeStep:
    """Algorithm 2 lines 7-11 for N agents (+ eq. 20 when ``xw`` is given)."""
    e, mu, xhat = fuse_and_weigh(xref, X, mode, mu0, leader, c)
    n = X.shape[0]
    V = row_space_basis(Hs, rtol)  # one SVD for eqs. 18 and 20
    if V is None:
        stacked = np.empty((n, 6))
        stacked[:] = xhat
    else:
        T = np.broadcast_to(xhat, (n, 6))
        stacked = apply_H(Hs, T - apply_constraint_projector(T, V))
    refs = stacked.copy()
    if xw is not None:
        refs += apply_H(Hs, apply_constraint_projector(xw, V))
    return CooperativeStep(e, mu, xhat, stacked[0].copy(), refs)


# ---------------------------------------------------------------------------------------------
# the arm agreement (Algorithm 1 across agents)
# ---------------------------------------------------------------------------------------------
@njit(cache=True)
def _arm_normal(J, v, n_out):
    """Unit normal of ``range(J[:, :5])`` and ``n . (J[:, 5:] v)`` when the arm columns are
    clearly of rank 5: column j* of the projector ``P = I - J_a G^-1 J_a^T`` (``G = J_a^T J_a``)
    with the largest diagonal, normalized (``P = n n^T``). Returns (ok, c)."""
    G = np.empty((5, 5))
    tr = gram(J[:, :5].T, G)
    if not tr > 1e-20:
        return False, 0.0
    L = np.empty((5, 5))
    if not chol(G, 5, ARM_GRAM_RTOL * tr, L):
        return False, 0.0
    chol(G, 5, 0.0, L)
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
    chol_solve(L, 5, z, 1)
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


def arm_constraint(J: np.ndarray, v: np.ndarray, rtol: float = RANK_RTOL,
                   fast: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(N, c)``: the rows of ``N`` span the orthogonal complement of the arm's tool twists
    ``range(J[:, :5])``, ``c = N J[:, 5:] v``: the agent realises a twist ``x`` only if
    ``N x = c``. The compiled normal when the arm is clearly of rank 5 (``fast``), else the
    SVD."""
    if fast and rtol <= FULL_RANK_MAX_RTOL:
        n = np.empty(6)
        ok, c = _arm_normal(J, v, n)
        if ok:
            return n.reshape(1, 6), np.array([c])
    U, s, _ = np.linalg.svd(J[:, :N_ARM_COLUMNS], full_matrices=True)
    N = U[:, rank(s, rtol):].T.copy()
    return N, N @ (J[:, N_ARM_COLUMNS:] @ v)


@njit(cache=True)
def _certified_solve(G, m, tr, rtol, b):
    """``b <- G^-1 b`` for the symmetric m x m ``G`` (trace ``tr``) when ``lambda_min(G) >
    rtol^2 tr`` (no singular value below ``rtol s_max``: the pseudo-inverse truncates nothing);
    False (b untouched) otherwise."""
    L = np.empty((m, m))
    if not (tr > 0.0 and chol(G, m, rtol * rtol * tr, L)):
        return False
    chol(G, m, 0.0, L)
    chol_solve(L, m, b, 1)
    return True


@njit(cache=True)
def _agree(x, N, c, rtol, out):
    """``out = x + N^T (N N^T)^-1 (c - N x)`` when ``lambda_min(N N^T) > rtol^2 trace`` (then
    no singular value of N is below ``rtol s_max`` and this is the pseudo-inverse solution).
    Returns False (out untouched) otherwise."""
    m = N.shape[0]
    G = np.empty((m, m))
    tr = gram(N, G)
    lam = np.empty((m, 1))
    for i in range(m):
        acc = c[i]
        for k in range(6):
            acc -= N[i, k] * x[k]
        lam[i, 0] = acc
    if not _certified_solve(G, m, tr, rtol, lam):
        return False
    for k in range(6):
        acc = x[k]
        for i in range(m):
            acc += N[i, k] * lam[i, 0]
        out[k] = acc
    return True


def agree(x: np.ndarray, constraints: Sequence[tuple[np.ndarray, np.ndarray]],
          rtol: float = ARM_AGREEMENT_RTOL, fast: bool = True) -> np.ndarray:
    """``x + N^# (c - N x)`` over the stacked constraints (the nearest twist every arm can
    produce): a compiled Cholesky solve when it certifies that the pseudo-inverse truncates
    nothing (``fast``), the SVD otherwise."""
    if len(constraints) == 1:
        N, c = constraints[0]
    else:
        N = np.concatenate([N_i for N_i, _ in constraints])
        c = np.concatenate([c_i for _, c_i in constraints])
    if fast and N.shape[0] <= 6:
        out = np.empty(6)
        if _agree(x, np.ascontiguousarray(N), np.ascontiguousarray(c), float(rtol), out):
            return out
    return x + moore_penrose(N, rtol) @ (c - N @ x)


#: The joint-stop cost of the shared damping: a joint whose joint-limit activation ``a`` is
#: above :data:`JOINT_STOP_ACTIVATION` (its last stretch before the mechanical stop) adds
#: ``JOINT_STOP_COST beta^2 / (1.01 - a) qdot_j^2`` to its arm's cost, ``beta`` rising from 0
#: to 1 over that stretch. TPIK 2's joint-limit level sits below the constrained tool velocity
#: and has no room left once TPIK 2 tracks the agreed twist: without this the team can drive a
#: joint into its stop (docs/results/shared_damping.md).
JOINT_STOP_COST = 0.01
JOINT_STOP_ACTIVATION = 0.5


@njit(cache=True)
def any_in_last_stretch(joint_activation: np.ndarray) -> bool:
    """Whether a joint's activation is above :data:`JOINT_STOP_ACTIVATION` (compiled: the
    agent asks every cycle, and numpy's ``max`` costs more than the answer)."""
    for a in joint_activation:
        if a > JOINT_STOP_ACTIVATION:
            return True
    return False


def joint_stop_weights(joint_activation: np.ndarray, cost: float) -> np.ndarray:
    """(5,) the joint-stop weights ``cost beta^2 / (1.01 - a)`` of the joints in their last
    stretch before the stop (activation ``a`` above :data:`JOINT_STOP_ACTIVATION`; ``beta``
    rises from 0 to 1 over that stretch, so a weight grows from 0, continuously), 0 elsewhere."""
    a = np.asarray(joint_activation, dtype=np.float64)
    beta = np.clip((a - JOINT_STOP_ACTIVATION) / (1.0 - JOINT_STOP_ACTIVATION), 0.0, 1.0)
    return cost * beta * beta / (1.01 - a)


def joint_stop_rows(J: np.ndarray, v: np.ndarray, joint_activation: np.ndarray,
                    toward: np.ndarray, cost: float, allowed: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """``(S, d)``: one row per arm joint in its last stretch before its stop, for the
    one-sided joint-stop cost of the plain arm agreement (:func:`agree_joint_stops`).

    The arm produces a tool twist ``x`` against its base's velocity ``v`` with the rates
    ``qdot = J_a^+ (x - J_b v)``; joint ``j``'s row is ``sqrt(w_j) sigma_j e_j^T J_a^+`` and
    ``d_j`` its value at ``J_b v`` plus ``sqrt(w_j) r_j``, so that ``S_j x - d_j = sqrt(w_j)
    (sigma_j qdot_j - r_j)``: positive exactly when ``x`` drives the joint toward its stop
    (``toward`` (5,): ``sigma_j`` = +1 for the upper stop, -1 for the lower) faster than the
    ``allowed`` rate ``r_j`` >= 0 (default 0). ``w`` is :func:`joint_stop_weights`. No row
    (``(0, 6)``) when no joint is in its last stretch.
    """
    if not joint_activation.max() > JOINT_STOP_ACTIVATION:  # the common case, said quickly
        return np.zeros((0, 6)), np.zeros(0)
    w = joint_stop_weights(joint_activation, cost)
    sel = np.flatnonzero(w > 0.0)
    # a singular arm (s = 0) gets numpy's truncated pseudo-inverse: no rate along a direction
    # the arm cannot move in, hence no cost there (the arm constraint already excludes it)
    P = np.linalg.pinv(J[:, :N_ARM_COLUMNS])[sel]
    S = (np.asarray(toward, dtype=np.float64)[sel] * np.sqrt(w[sel]))[:, None] * P
    d = S @ (J[:, N_ARM_COLUMNS:] @ v)
    if allowed is not None:
        d = d + np.sqrt(w[sel]) * allowed[sel]
    return S, d


def arm_joint_stop_rows(J: np.ndarray, v: np.ndarray, joint_activation: np.ndarray,
                        q: np.ndarray, lower: np.ndarray, upper: np.ndarray, cost: float,
                        stop_time: float) -> tuple[np.ndarray, np.ndarray] | None:
    """What a cooperating agent sends: :func:`joint_stop_rows` for its arm at joint positions
    ``q`` within ``[lower, upper]`` (the joint-limit task's limits), each joint's stop the
    nearer one and its allowed rate ``gap / stop_time`` (none with ``stop_time`` 0); None when
    no joint is in its last stretch. A compiled kernel when the arm is clearly of rank 5 (its
    rows equal the reference's to rounding), the reference otherwise."""
    if not any_in_last_stretch(joint_activation):
        return None
    S = np.empty((N_ARM_COLUMNS, 6))
    d = np.empty(N_ARM_COLUMNS)
    m = _joint_stop_rows(J, v, joint_activation, q, lower, upper, float(cost),
                         float(stop_time), S, d)
    if m >= 0:
        return S[:m].copy(), d[:m].copy()
    toward = np.where(upper - q < q - lower, 1.0, -1.0)
    allowed = None
    if stop_time > 0.0:
        allowed = np.maximum(np.minimum(q - lower, upper - q), 0.0) / stop_time
    return joint_stop_rows(J, v, joint_activation, toward, cost, allowed)


@njit(cache=True)
def _joint_stop_rows(J, v, a, q, lower, upper, cost, stop_time, S, d):
    """Compiled :func:`arm_joint_stop_rows`: the rows ``sqrt(w_j) sigma_j (J_a G^-1 e_j)^T``
    (``G = J_a^T J_a``: ``J_a^+ = G^-1 J_a^T`` for an arm of rank 5) into ``S`` (5, 6) and ``d``
    (5,); returns their number, or -1 (declined: ``G`` not clearly positive definite)."""
    n = N_ARM_COLUMNS
    G = np.empty((n, n))
    tr = gram(J[:, :n].T, G)
    L = np.empty((n, n))
    if not (tr > 1e-20 and chol(G, n, FULL_RANK_GRAM_RTOL * tr, L)):
        return -1
    chol(G, n, 0.0, L)
    jb = _base_twist(J, v)  # J_b v
    y = np.empty((n, 1))
    m = 0
    for j in range(n):
        w = _stop_weight(a[j], cost, JOINT_STOP_ACTIVATION)
        if not w > 0.0:
            continue
        sw = math.sqrt(w)
        up = upper[j] - q[j]
        down = q[j] - lower[j]
        f = sw if up < down else -sw
        for i in range(n):
            y[i, 0] = 0.0
        y[j, 0] = 1.0
        chol_solve(L, n, y, 1)  # G^-1 e_j
        acc_d = 0.0
        for r in range(6):
            acc = 0.0
            for c in range(n):
                acc += J[r, c] * y[c, 0]
            S[m, r] = f * acc
            acc_d += S[m, r] * jb[r]
        if stop_time > 0.0:
            acc_d += sw * max(min(up, down), 0.0) / stop_time
        d[m] = acc_d
        m += 1
    return m


def agree_joint_stops(x: np.ndarray, constraints: Sequence[tuple[np.ndarray, np.ndarray]],
                      rows: Sequence[tuple[np.ndarray, np.ndarray]],
                      rtol: float = ARM_AGREEMENT_RTOL, fast: bool = True) -> np.ndarray:
    """The arm agreement with each arm's one-sided joint-stop cost (:func:`joint_stop_rows`).

    First the plain agreement ``z0`` (:func:`agree`). The rows whose joint ``z0`` drives toward
    its stop (``S_j z0 - d_j > 0``) then become costs of the damped agreement
    (:func:`agree_damped`): the twist ``z`` minimizing ``||z - x||^2 + sum ||S_j z - d_j||^2``
    over those rows, subject to every arm's constraint. A joint moving away from its stop costs
    nothing, so a joint that rests in its last stretch does not hold the team back. Without an
    active row the result is ``z0`` itself, bit for bit. At a row's switch-on ``S_j z0 = d_j``:
    the added cost's gradient vanishes at ``z0``, so ``z`` is continuous there too. The same in
    every agent that holds the same rows (a deterministic function of the fused cycle's data).
    """
    z0 = agree(x, constraints, rtol, fast)
    on = [S @ z0 - d > 0.0 for S, d in rows]  # (0,) for an arm without rows
    if not any(o.any() for o in on):
        return z0
    active = [(S[o], d[o]) for (S, d), o in zip(rows, on, strict=True)]
    return agree_damped(x, constraints, active, rtol, fast)


@njit(cache=True)
def _stop_weight(a, cost, stop_act):
    """One joint's joint-stop weight at activation ``a`` (:func:`joint_stop_weights`), for
    the compiled kernels: 0 outside its last stretch."""
    beta = (a - stop_act) / (1.0 - stop_act)
    if not beta > 0.0:
        return 0.0
    beta = min(beta, 1.0)
    return cost * beta * beta / (1.01 - a)


@njit(cache=True)
def _base_twist(J, v):
    """``J_b v`` (6,): the tool twist the base's velocity ``v`` gives (columns 5-7 of the
    6 x 8 tool Jacobian ``J``), for the compiled kernels."""
    jb = np.zeros(6)
    for r in range(6):
        acc = 0.0
        for c in range(3):
            acc += J[r, N_ARM_COLUMNS + c] * v[c]
        jb[r] = acc
    return jb


def arm_damping(J: np.ndarray, v: np.ndarray, lam: float, theta: float,
                joint_activation: np.ndarray | None = None, fast: bool = True
                ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`arm_damping_reference` through a compiled kernel (``fast``, the default; the
    reference when the kernel declines: an arm singular to working precision). The rows are
    those of the reference up to their order and signs: the cost ``S^T S``, ``S^T d`` is the
    same."""
    if fast:
        S = np.empty((N_ARM_COLUMNS, 6))
        d = np.empty(N_ARM_COLUMNS)
        use = joint_activation is not None
        a = joint_activation if use else _NO_ACTIVATION
        m = _arm_damping(J, v, float(lam), float(theta), a, use, JOINT_STOP_COST,
                         JOINT_STOP_ACTIVATION, S, d)
        if m >= 0:
            return S[:m].copy(), d[:m].copy()
    return arm_damping_reference(J, v, lam, theta, joint_activation)


_NO_ACTIVATION = np.zeros(N_ARM_COLUMNS)


@njit(cache=True)
def _arm_damping(J, v, lam, theta, a, use_a, stop_cost, stop_act, S, d):
    """Compiled :func:`arm_damping_reference`: writes the rows into ``S`` (5, 6) and ``d`` (5,),
    returns their number, or -1 (declined: an arm direction with s^2 below 1e-20)."""
    n = 5
    G = np.empty((n, n))
    gram(J[:, :n].T, G)  # J_a^T J_a
    w = np.empty(n)
    V = np.empty((n, n))
    T = np.empty((n, n))
    hv = np.empty(n)
    sym_eig(G, n, w, V, T, hv)
    p = np.zeros(n)
    for j in range(n):
        if w[j] < 1e-20:
            return -1
        if w[j] < theta:
            p[j] = lam * 0.5 * (1.0 + math.cos(math.pi * w[j] / theta))
    jb = _base_twist(J, v)  # J_b v
    wj = np.zeros(n)
    any_stop = False
    if use_a:
        for j in range(n):
            wj[j] = _stop_weight(a[j], stop_cost, stop_act)
            if wj[j] > 0.0:
                any_stop = True
    if not any_stop:
        m = 0
        for j in range(n):
            if w[j] < theta:
                # the row sqrt(p / s^2) u^T with u = J_a v_j / s
                f = math.sqrt(p[j]) / w[j]
                for r in range(6):
                    acc = 0.0
                    for c in range(n):
                        acc += J[r, c] * V[c, j]
                    S[m, r] = f * acc
                m += 1
    else:
        # W = V diag(p) V^T + diag(wj); S = W^(1/2) J_a^+, J_a^+ = V diag(1/s^2) V^T J_a^T
        W = np.empty((n, n))
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for q in range(n):
                    acc += V[i, q] * p[q] * V[j, q]
                W[i, j] = acc
            W[i, i] += wj[i]
        om = np.empty(n)
        E = np.empty((n, n))
        sym_eig(W, n, om, E, T, hv)
        R = np.empty((n, n))  # W^(1/2) V diag(1/s^2)
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for q in range(n):
                    acc += E[i, q] * math.sqrt(max(om[q], 0.0)) * E[j, q]
                R[i, j] = acc  # W^(1/2)
        RV = np.empty((n, n))
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for q in range(n):
                    acc += R[i, q] * V[q, j]
                RV[i, j] = acc / w[j]
        VJ = np.empty((n, 6))  # V^T J_a^T
        for j in range(n):
            for r in range(6):
                acc = 0.0
                for c in range(n):
                    acc += V[c, j] * J[r, c]
                VJ[j, r] = acc
        for i in range(n):  # S = RV V^T J_a^T
            for r in range(6):
                acc = 0.0
                for j in range(n):
                    acc += RV[i, j] * VJ[j, r]
                S[i, r] = acc
        m = n
    for i in range(m):
        acc = 0.0
        for r in range(6):
            acc += S[i, r] * jb[r]
        d[i] = acc
    return m


def arm_damping_reference(J: np.ndarray, v: np.ndarray, lam: float, theta: float,
                          joint_activation: np.ndarray | None = None
                          ) -> tuple[np.ndarray, np.ndarray]:
    """``(S, d)``: the cost the regularized solve of the arm alone puts on a tool twist ``x``,
    ``||S x - d||^2`` with ``d = S J_b v``.

    The regularized least-squares solve ``min ||J_a qdot - r||^2 + qdot^T V P V^T qdot`` (the
    bell ``P`` on the squared singular values ``s_j^2`` of ``J_a``, right singular vectors
    ``V``) returns the arm twist ``a`` that minimizes ``||a - r||^2 + sum_j (p_j / s_j^2)
    (u_j^T a)^2``: one row ``sqrt(p_j) / s_j u_j^T`` per singular direction inside the band
    (k rows, 0 <= k <= 5; ``u_j`` the left singular vectors), applied to ``a = x - J_b v``.

    ``joint_activation`` (5,): the joint-limit task's activations; joints near their stop add
    the joint-stop cost (:data:`JOINT_STOP_COST`) on their rate ``qdot_j = e_j^T J_a^+ a``. The
    cost is then ``a^T J_a^+T W J_a^+ a`` with ``W = V P V^T + diag(w)``, as five rows
    ``W^(1/2) J_a^+``.
    """
    U, s, Vt = np.linalg.svd(J[:, :N_ARM_COLUMNS], full_matrices=False)
    s2 = s * s
    Jb_v = J[:, N_ARM_COLUMNS:] @ v
    w = None
    if joint_activation is not None:
        w = joint_stop_weights(joint_activation, JOINT_STOP_COST)
        if not w.any():
            w = None
    if w is not None:
        W = (Vt.T * bell(s2, lam, theta)) @ Vt + np.diag(w)
        ev, E = np.linalg.eigh(W)
        # J_a^+ = V S^-1 U^T; a singular arm (s = 0) gets a very large but finite factor
        S = ((E * np.sqrt(np.maximum(ev, 0.0))) @ E.T) @ ((Vt.T / np.maximum(s, 1e-12)) @ U.T)
        return S, S @ Jb_v
    inside = s2 < theta
    if not inside.any():
        return np.zeros((0, 6)), np.zeros(0)
    # a singular arm (s = 0) gets a very large but finite weight: that direction is then
    # effectively a hard constraint of the agreement, as it is for the arm
    wr = np.sqrt(bell(s2[inside], lam, theta) / np.maximum(s2[inside], 1e-24))
    S = (U[:, inside] * wr).T.copy()
    return S, S @ Jb_v


def agree_damped(x: np.ndarray, constraints: Sequence[tuple[np.ndarray, np.ndarray]],
                 damping: Sequence[tuple[np.ndarray, np.ndarray]],
                 rtol: float = ARM_AGREEMENT_RTOL, fast: bool = True) -> np.ndarray:
    """:func:`agree_damped_reference` through a compiled Cholesky solve when it certifies that
    the pseudo-inverse truncates nothing (``fast``), the reference otherwise."""
    if fast:
        N = np.concatenate([N_i for N_i, _ in constraints])
        c = np.concatenate([c_i for _, c_i in constraints])
        if N.shape[0] <= 6:
            S = np.concatenate([S_i for S_i, _ in damping]) if damping else np.zeros((0, 6))
            d = np.concatenate([d_i for _, d_i in damping]) if damping else np.zeros(0)
            out = np.empty(6)
            if _agree_damped(x, np.ascontiguousarray(N), np.ascontiguousarray(c),
                             np.ascontiguousarray(S), np.ascontiguousarray(d), float(rtol), out):
                return out
    return agree_damped_reference(x, constraints, damping, rtol)


@njit(cache=True)
def _agree_damped(x, N, c, S, d, rtol, out):
    """Compiled :func:`agree_damped_reference` when ``lambda_min(N M^-1 N^T) > rtol^2
    trace`` (no singular value truncated); False (out untouched) otherwise."""
    M = np.zeros((6, 6))
    r = np.empty((6, 1))
    for i in range(6):
        M[i, i] = 1.0
        r[i, 0] = x[i]
    for q in range(S.shape[0]):
        for i in range(6):
            r[i, 0] += S[q, i] * d[q]
            for j in range(6):
                M[i, j] += S[q, i] * S[q, j]
    L = np.empty((6, 6))
    if not chol(M, 6, 0.0, L):
        return False
    chol_solve(L, 6, r, 1)  # z0
    k = N.shape[0]
    B = np.empty((6, k))  # M^-1 N^T
    for i in range(6):
        for j in range(k):
            B[i, j] = N[j, i]
    chol_solve(L, 6, B, k)
    K = np.empty((k, k))
    tr = 0.0
    for i in range(k):
        for j in range(k):
            acc = 0.0
            for q in range(6):
                acc += N[i, q] * B[q, j]
            K[i, j] = acc
        tr += K[i, i]
    lam = np.empty((k, 1))
    for i in range(k):
        acc = c[i]
        for q in range(6):
            acc -= N[i, q] * r[q, 0]
        lam[i, 0] = acc
    if not _certified_solve(K, k, tr, rtol, lam):
        return False
    for i in range(6):
        acc = r[i, 0]
        for j in range(k):
            acc += B[i, j] * lam[j, 0]
        out[i] = acc
    return True


def agree_damped_reference(x: np.ndarray, constraints: Sequence[tuple[np.ndarray, np.ndarray]],
                           damping: Sequence[tuple[np.ndarray, np.ndarray]],
                           rtol: float = ARM_AGREEMENT_RTOL) -> np.ndarray:
    """The arm agreement with the arms' damping shared (:func:`arm_damping`): the twist ``z``
    that minimizes ``||z - x||^2 + sum_i ||S_i z - d_i||^2`` subject to every ``N_i z = c_i``
    (in least squares, rank tolerance ``rtol``, when the stacked constraints cannot all hold).

    With ``M = I + sum S_i^T S_i`` and ``z0 = M^-1 (x + sum S_i^T d_i)``:
    ``z = z0 + M^-1 N^T (N M^-1 N^T)^# (c - N z0)``. Without damping rows it is :func:`agree`.
    """
    N = np.concatenate([N_i for N_i, _ in constraints])
    c = np.concatenate([c_i for _, c_i in constraints])
    M = np.eye(6)
    r = x.copy()
    for S, d in damping:
        M += S.T @ S
        r += S.T @ d
    Mi = np.linalg.inv(M)  # M >= I: well conditioned from below
    z0 = Mi @ r
    MiNt = Mi @ N.T
    K = N @ MiNt
    # K is symmetric positive semi-definite: its singular values are its eigenvalues, N's
    # squared when M = I, so the rank decision is agree()'s and the damped agreement reduces
    # to agree() without damping rows
    lam_ = moore_penrose(K, rtol * rtol) @ (c - N @ z0)
    return z0 + MiNt @ lam_


# ---------------------------------------------------------------------------------------------
# evaluation
# ---------------------------------------------------------------------------------------------
def tool_velocity_mismatch(T: np.ndarray) -> float:
    """Largest norm of the difference between two rows of (N, 6) ``T``."""
    if T.shape[0] == 2:
        d = T[0] - T[1]
        return float(np.sqrt(d @ d))
    d = T[:, None, :] - T[None, :, :]
    return float(np.sqrt(np.einsum("ijk,ijk->ij", d, d)).max())
