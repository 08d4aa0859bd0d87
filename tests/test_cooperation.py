"""Tests of controllers.cooperation (paper section 3, eqs. 8-20) against independent references.

References used: numpy's own pinv (not the module's SVD code), the literal matrix formulas of
the paper, and the orthogonal projector onto the intersection of the agents' motion spaces
(computed from the null space of the stacked ``I - H_i``), which is what eq. 18 must equal.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers import cooperation as coop


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def jacobian(g: np.random.Generator, rank: int = 6, n: int = 8) -> np.ndarray:
    """A random 6 x n tool Jacobian of the given rank."""
    return g.standard_normal((6, rank)) @ g.standard_normal((rank, n))


def literal_eq18(xhat: np.ndarray, Hs: list[np.ndarray]) -> np.ndarray:
    """H (I - C^# C) [xhat; ...; xhat] with numpy's pinv, built independently, (N, 6)."""
    n = len(Hs)
    C = np.zeros((6 * (n - 1), 6 * n))
    for k in range(n - 1):
        C[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = Hs[k]
        C[6 * k : 6 * k + 6, 6 * k + 6 : 6 * k + 12] = -Hs[k + 1]
    H = np.zeros((6 * n, 6 * n))
    for i, Hi in enumerate(Hs):
        H[6 * i : 6 * i + 6, 6 * i : 6 * i + 6] = Hi
    P = H @ (np.eye(6 * n) - np.linalg.pinv(C, rcond=1e-10) @ C)
    return (P @ np.tile(xhat, n)).reshape(n, 6)


def intersection_projector(Hs: list[np.ndarray]) -> np.ndarray:
    """Orthogonal projector onto the intersection of the ranges of the H_i."""
    A = np.vstack([np.eye(6) - H for H in Hs])
    _, s, Vt = np.linalg.svd(A)
    null = Vt[np.sum(s > 1e-9) :]
    return null.T @ null


# --------------------------------------------------------------------------------- eq. 9
def test_motion_space_full_rank_is_exact_identity():
    H = coop.motion_space(jacobian(rng(1)))
    assert np.array_equal(H, np.eye(6))


def test_motion_space_matches_numpy_pinv_for_defective_jacobian():
    g = rng(2)
    for rank in (1, 3, 5):
        J = jacobian(g, rank)
        H = coop.motion_space(J)
        np.testing.assert_allclose(H, J @ np.linalg.pinv(J, rcond=1e-10), atol=1e-10)
        np.testing.assert_allclose(H @ H, H, atol=1e-12)  # a projector
        np.testing.assert_allclose(H, H.T, atol=1e-12)
        assert round(np.trace(H)) == rank


def test_motion_space_tool_that_cannot_move_along_z():
    J = jacobian(rng(3))
    J[2] = 0.0  # no joint moves the tool along world z
    H = coop.motion_space(J)
    expected = np.eye(6)
    expected[2, 2] = 0.0
    np.testing.assert_allclose(H, expected, atol=1e-12)


def test_moore_penrose_matches_numpy():
    g = rng(4)
    for X in (g.standard_normal((6, 8)), jacobian(g, 4), g.standard_normal((12, 6))):
        np.testing.assert_allclose(coop.moore_penrose(X), np.linalg.pinv(X), atol=1e-10)


# --------------------------------------------------------------------------------- eqs. 17, 19
def test_mu_weights_formula():
    g = rng(5)
    xbar = g.standard_normal(6)
    X = g.standard_normal((3, 6))
    mu = coop.mu_weights(xbar, X, 0.1)
    np.testing.assert_allclose(mu, 0.1 + np.linalg.norm(xbar - X, axis=1))
    np.testing.assert_array_equal(coop.mu_weights(xbar, X, 0.1, np.zeros(3)), mu)
    c = np.array([0.5, -1.0, 2.0])
    np.testing.assert_allclose(coop.mu_weights(xbar, X, 0.1, c), mu * np.exp(c))


def test_fused_velocity_leans_toward_agent_in_difficulty():
    xbar = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.05])
    xa = xbar + np.array([0.0, 0.01, 0.0, 0.0, 0.0, 0.0])  # small error
    xb = xbar + np.array([-0.05, 0.08, 0.02, 0.0, 0.0, 0.0])  # large error (e.g. obstacle)
    X = np.stack([xa, xb])
    xhat = coop.fuse(coop.mu_weights(xbar, X, 0.01), X)
    assert np.linalg.norm(xhat - xb) < np.linalg.norm(xhat - xa)


def test_fused_velocity_tends_to_leader_as_error_ratio_grows():
    # ||e_a|| / ||e_b|| -> inf  =>  xhat -> xdot_a (paper, after eq. 19), measured relative
    # to the distance between the two velocities.
    xbar = np.zeros(6)
    d_a = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    d_b = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    fractions = []
    for eps in (1e-1, 1e-2, 1e-3, 1e-4):
        X = np.stack([xbar + d_a, xbar + eps * d_b])
        xhat = coop.fuse(coop.mu_weights(xbar, X, mu0=eps), X)
        fractions.append(np.linalg.norm(xhat - X[0]) / np.linalg.norm(X[1] - X[0]))
    assert all(b < a for a, b in zip(fractions, fractions[1:], strict=False))
    assert fractions[-1] < 3e-4


def test_fuse_invariant_to_weight_scale_and_identity_when_all_equal():
    g = rng(6)
    X = g.standard_normal((4, 6))
    mu = g.uniform(0.1, 2.0, 4)
    ref = (mu[:, None] * X).sum(0) / mu.sum()
    np.testing.assert_allclose(coop.fuse(mu, X), ref, atol=1e-14)
    for k in (1e-12, 3.0, 1e12, 1e300):
        np.testing.assert_allclose(coop.fuse(k * mu, X), ref, atol=1e-14)
    same = np.tile(X[0], (4, 1))
    np.testing.assert_allclose(coop.fuse(mu, same), X[0], atol=1e-15)
    np.testing.assert_allclose(coop.fuse(coop.equal_weights(4), X), X.mean(0), atol=1e-15)
    np.testing.assert_array_equal(coop.fuse(coop.leader_weights(4, 2), X), X[2])


# --------------------------------------------------------------------------------- eqs. 11, 18
def test_constraint_matrix_structure():
    g = rng(7)
    Hs = [coop.motion_space(jacobian(g, r)) for r in (6, 5, 4)]
    C = coop.constraint_matrix(Hs)
    assert C.shape == (12, 18)
    x = g.standard_normal(6)
    P = intersection_projector(Hs)
    # C [x; x; x] = 0 for x in all motion spaces; not for a generic x
    np.testing.assert_allclose(C @ np.tile(P @ x, 3), 0.0, atol=1e-12)
    assert np.linalg.norm(C @ np.tile(x, 3)) > 1e-3
    np.testing.assert_array_equal(coop.constraint_matrix([np.eye(6)] * 2), np.hstack(
        [np.eye(6), -np.eye(6)]))
    np.testing.assert_array_equal(coop.blkdiag(Hs)[6:12, 6:12], Hs[1])
    assert coop.blkdiag(Hs).shape == (18, 18)


def test_identity_motion_spaces_pass_fused_velocity_unchanged():
    xhat = rng(8).standard_normal(6)
    for n in (2, 3, 4):
        Hs = [np.eye(6)] * n
        np.testing.assert_array_equal(coop.feasible_cooperative_velocity(xhat, Hs), xhat)
        np.testing.assert_allclose(literal_eq18(xhat, Hs), np.tile(xhat, (n, 1)), atol=1e-14)


@pytest.mark.parametrize("n", [2, 3, 4])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_projection_matches_literal_eq18_and_intersection(n, seed):
    g = rng(100 + seed)
    ranks = g.integers(3, 7, n)
    ranks[0] = 6  # mix of full-rank and defective agents
    ranks[1] = g.integers(3, 6)
    Hs = [coop.motion_space(jacobian(g, int(r))) for r in ranks]
    xhat = g.standard_normal(6)
    stacked = coop.feasible_cooperative_velocities(xhat, Hs)
    np.testing.assert_allclose(stacked, literal_eq18(xhat, Hs), atol=1e-10)
    # all partitions equal (paper after eq. 13 / eq. 18)
    assert coop.partition_spread(stacked) < 1e-12
    xt = coop.feasible_cooperative_velocity(xhat, Hs)
    # ... equal to the projection of xhat onto the intersection of the motion spaces
    np.testing.assert_allclose(xt, intersection_projector(Hs) @ xhat, atol=1e-10)
    # ... and feasible by every agent
    for H in Hs:
        np.testing.assert_allclose(H @ xt, xt, atol=1e-12)
    # idempotent as a map
    np.testing.assert_allclose(coop.feasible_cooperative_velocity(xt, Hs), xt, atol=1e-12)


def test_projector_is_symmetric_idempotent():
    g = rng(9)
    Hs = [coop.motion_space(jacobian(g, r)) for r in (5, 4, 6)]
    P = coop.constrained_motion_projector(Hs)
    np.testing.assert_allclose(P @ P, P, atol=1e-12)
    np.testing.assert_allclose(P, P.T, atol=1e-12)
    W = coop.internal_wrench_projector(Hs)
    np.testing.assert_allclose(W @ W, W, atol=1e-12)
    # Span(H) splits orthogonally into constrained-motion and internal-wrench subspaces
    np.testing.assert_allclose(P @ W, 0.0, atol=1e-12)
    np.testing.assert_allclose(P + W, coop.blkdiag(Hs), atol=1e-12)


def test_defective_z_agent_removes_z_from_cooperative_velocity():
    g = rng(10)
    Ja = jacobian(g)
    Jb = jacobian(g)
    Jb[2] = 0.0  # agent b cannot move its tool along world z
    Hs = [coop.motion_space(Ja), coop.motion_space(Jb)]
    xhat = np.array([0.1, -0.2, 0.3, 0.01, 0.02, 0.03])
    xt = coop.feasible_cooperative_velocity(xhat, Hs)
    expected = xhat.copy()
    expected[2] = 0.0
    np.testing.assert_allclose(xt, expected, atol=1e-12)


def test_same_defect_in_both_agents():
    g = rng(11)
    Js = [jacobian(g), jacobian(g)]
    for J in Js:
        J[5] = 0.0  # neither can yaw the object
    Hs = [coop.motion_space(J) for J in Js]
    xhat = g.standard_normal(6)
    xt = coop.feasible_cooperative_velocity(xhat, Hs)
    np.testing.assert_allclose(xt, np.r_[xhat[:5], 0.0], atol=1e-12)
    np.testing.assert_allclose(literal_eq18(xhat, Hs)[1], xt, atol=1e-12)


# --------------------------------------------------------------------------------- eq. 20
@pytest.mark.parametrize("n", [2, 3])
def test_internal_wrench_term_lies_in_internal_subspace(n):
    g = rng(12 + n)
    Hs = [coop.motion_space(jacobian(g, r)) for r in ([6, 5, 4][:n])]
    xw = g.standard_normal((n, 6))
    w = coop.internal_wrench_velocity(Hs, xw)
    P = coop.constrained_motion_projector(Hs)
    C = coop.constraint_matrix(Hs)
    np.testing.assert_allclose(P.T @ w.ravel(), 0.0, atol=1e-12)  # orthogonal to motion
    kernel = np.eye(6 * n) - np.linalg.pinv(C, rcond=1e-10) @ C
    np.testing.assert_allclose(kernel @ w.ravel(), 0.0, atol=1e-12)  # annihilated
    W = coop.internal_wrench_projector(Hs)
    np.testing.assert_allclose(W @ w.ravel(), w.ravel(), atol=1e-12)  # in Span(H C^# C)
    assert np.linalg.norm(w) > 1e-3


def test_squeeze_two_agents_full_rank():
    grasps = np.array([[1.0, 0.0, 0.5], [-1.0, 0.0, 0.5]])
    centre = np.array([0.0, 0.0, 0.5])
    xw = coop.squeeze_requests(grasps, centre, 0.02)
    np.testing.assert_allclose(xw[0], [-0.02, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(xw[1], [0.02, 0, 0, 0, 0, 0])
    w = coop.internal_wrench_velocity([np.eye(6), np.eye(6)], xw)
    np.testing.assert_allclose(w, xw, atol=1e-15)  # opposite requests are purely internal
    # a common component of the requests is a motion, not a squeeze: it is removed
    w2 = coop.internal_wrench_velocity([np.eye(6), np.eye(6)], xw + [0.1, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(w2, xw, atol=1e-15)
    stretch = coop.squeeze_requests(grasps, centre, -0.02)
    np.testing.assert_allclose(stretch, -xw)


# --------------------------------------------------------------------------------- eq. 8
def test_grasp_constraint_matrix():
    g = rng(13)
    Js = [jacobian(g), jacobian(g, 5), jacobian(g)]
    G = coop.grasp_constraint_matrix(Js)
    assert G.shape == (12, 24)
    # independent identity: G = C(I, ..., I) blkdiag(J_1..J_N)
    np.testing.assert_allclose(G, coop.constraint_matrix([np.eye(6)] * 3) @ coop.blkdiag(Js))
    # any ydot in ker(G) moves all tools with the same twist
    _, s, Vt = np.linalg.svd(G)
    y = Vt[-1]
    assert np.linalg.norm(G @ y) < 1e-12
    twists = [J @ y[8 * i : 8 * i + 8] for i, J in enumerate(Js)]
    np.testing.assert_allclose(twists[0], twists[1], atol=1e-12)
    np.testing.assert_allclose(twists[1], twists[2], atol=1e-12)


# --------------------------------------------------------------------------------- errors
def test_bad_inputs_raise_naming_argument():
    xbar = np.zeros(6)
    X = np.zeros((2, 6))
    bad = np.full(6, np.nan)
    with pytest.raises(ValueError, match="xhat"):
        coop.feasible_cooperative_velocity(bad, [np.eye(6)] * 2)
    with pytest.raises(ValueError, match=r"H_list\[1\]"):
        coop.feasible_cooperative_velocity(xbar, [np.eye(6), np.eye(5)])
    with pytest.raises(ValueError, match="H_list"):
        coop.constraint_matrix([np.eye(6)])
    with pytest.raises(ValueError, match="tool_jacobian"):
        coop.motion_space(np.zeros((5, 8)))
    with pytest.raises(ValueError, match="tool_jacobian"):
        coop.motion_space(np.full((6, 8), np.inf))
    with pytest.raises(ValueError, match="mu0"):
        coop.mu_weights(xbar, X, 0.0)
    with pytest.raises(ValueError, match="xdot_noncoop"):
        coop.mu_weights(xbar, np.zeros((2, 5)), 0.1)
    with pytest.raises(ValueError, match="xdot_ref"):
        coop.mu_weights(bad, X, 0.1)
    with pytest.raises(ValueError, match="correction"):
        coop.mu_weights(xbar, X, 0.1, np.zeros(3))
    with pytest.raises(ValueError, match="correction"):
        coop.mu_weights(xbar, X, 0.1, np.array([1000.0, 0.0]))
    with pytest.raises(ValueError, match="mu"):
        coop.fuse(np.array([-1.0, 2.0]), X)
    with pytest.raises(ValueError, match="mu"):
        coop.fuse(np.zeros(2), X)
    with pytest.raises(ValueError, match="xw"):
        coop.internal_wrench_velocity([np.eye(6)] * 2, np.zeros((3, 6)))
    with pytest.raises(ValueError, match="grasp_positions"):
        coop.squeeze_requests(np.zeros((2, 3)), np.zeros(3), 0.01)
    with pytest.raises(ValueError, match="tool_jacobians"):
        coop.grasp_constraint_matrix([np.zeros((6, 8))])
    with pytest.raises(ValueError, match="leader"):
        coop.leader_weights(2, 2)


# --------------------------------------------------------------------------------- one cycle
def test_cooperative_step_equals_the_chain_of_functions():
    g = rng(20)
    xbar = g.standard_normal(6)
    X = xbar + 0.1 * g.standard_normal((3, 6))
    Hs = [coop.motion_space(jacobian(g, r)) for r in (6, 5, 6)]
    c = np.array([0.3, 0.0, -0.2])
    step = coop.cooperative_step(xbar, X, Hs, mu0=0.05, correction=c)
    mu = coop.mu_weights(xbar, X, 0.05, c)
    np.testing.assert_allclose(step.mu, mu)
    np.testing.assert_allclose(step.error_norm, np.linalg.norm(X - xbar, axis=1))
    np.testing.assert_allclose(step.xhat, coop.fuse(mu, X))
    np.testing.assert_allclose(step.xtilde, coop.feasible_cooperative_velocity(step.xhat, Hs),
                               atol=1e-14)
    np.testing.assert_allclose(step.references, np.tile(step.xtilde, (3, 1)), atol=1e-12)
    # with internal-wrench requests, row i adds agent i's part of eq. 20
    xw = g.standard_normal((3, 6))
    step_w = coop.cooperative_step(xbar, X, Hs, mu0=0.05, correction=c, xw=xw)
    np.testing.assert_allclose(
        step_w.references - step_w.xtilde, coop.internal_wrench_velocity(Hs, xw), atol=1e-12)


def test_cooperative_step_weightings():
    g = rng(21)
    xbar = np.zeros(6)
    X = g.standard_normal((2, 6))
    Hs = [np.eye(6)] * 2
    eq = coop.cooperative_step(xbar, X, Hs, weighting="equal")
    np.testing.assert_allclose(eq.xtilde, X.mean(0), atol=1e-15)
    lead = coop.cooperative_step(xbar, X, Hs, weighting="leader", leader=1)
    np.testing.assert_array_equal(lead.xtilde, X[1])
    with pytest.raises(ValueError, match="weighting"):
        coop.cooperative_step(xbar, X, Hs, weighting="boss")
    with pytest.raises(ValueError, match="leader"):
        coop.cooperative_step(xbar, X, Hs, weighting="leader")
    with pytest.raises(ValueError, match="H_list"):
        coop.cooperative_step(xbar, X, [np.eye(6)] * 3)


def test_tool_velocity_mismatch():
    g = rng(22)
    T = g.standard_normal((4, 6))
    brute = max(np.linalg.norm(T[i] - T[j]) for i in range(4) for j in range(4))
    assert coop.tool_velocity_mismatch(T) == pytest.approx(brute)
    assert coop.tool_velocity_mismatch(np.tile(T[0], (3, 1))) == 0.0


def test_real_youbot_candle_pose_is_defective():
    # The YouBot at the candle pose (q = 0): the tool Jacobian loses rank (4 of 6), so an agent
    # there restricts the cooperative velocity to its motion space (the case eq. 18 handles).
    from controllers.youbot import YouBotKinematics

    kin = YouBotKinematics()
    J_b = kin.tool_jacobian(np.zeros(5), np.zeros(3))
    J_a = kin.tool_jacobian(np.array([0.3, 1.0, -1.2, 0.8, 0.2]), np.array([1.0, 0.0, 0.0]))
    H_a, H_b = coop.motion_space(J_a), coop.motion_space(J_b)
    assert np.array_equal(H_a, np.eye(6))
    assert round(np.trace(H_b)) == 4
    xhat = np.array([0.05, 0.02, 0.03, 0.0, 0.1, 0.2])
    xt = coop.feasible_cooperative_velocity(xhat, [H_a, H_b])
    np.testing.assert_allclose(xt, H_b @ xhat, atol=1e-12)
    np.testing.assert_allclose(H_b @ xt, xt, atol=1e-12)
    assert np.linalg.norm(xt) < np.linalg.norm(xhat)
    # the result is reachable by b: J_b ydot = xt has an exact solution
    y = np.linalg.lstsq(J_b, xt, rcond=None)[0]
    np.testing.assert_allclose(J_b @ y, xt, atol=1e-10)


# ---------------------------------------------------------------------------------------------
# arm agreement (Algorithm 1 across agents)
# ---------------------------------------------------------------------------------------------
def test_arm_motion_constraint_describes_exactly_what_the_arm_can_add():
    g = rng(11)
    for _ in range(20):
        J = jacobian(g)
        v = g.standard_normal(3)
        N, c = coop.arm_motion_constraint(J, v)
        assert N.shape == (1, 6)  # a 5-column arm of full rank leaves one direction out
        np.testing.assert_allclose(N @ N.T, np.eye(1), atol=1e-12)
        np.testing.assert_allclose(N @ J[:, :5], 0.0, atol=1e-12)
        # every twist the arm can produce on top of the base's satisfies it ...
        x = J[:, 5:] @ v + J[:, :5] @ g.standard_normal(5)
        np.testing.assert_allclose(N @ x, c, atol=1e-10)
        # ... and one with a component outside the arm's range does not
        assert abs(N @ (x + N[0]) - c[0]) > 0.5


def test_arm_motion_constraint_grows_at_an_arm_singularity():
    g = rng(12)
    J = jacobian(g)
    J[:, 4] = J[:, 3]  # two arm columns equal: rank 4
    N, c = coop.arm_motion_constraint(J, np.zeros(3))
    assert N.shape == (2, 6)
    np.testing.assert_allclose(c, 0.0)
    np.testing.assert_allclose(N @ J[:, :5], 0.0, atol=1e-10)


@pytest.mark.parametrize("n_agents", [2, 3])
def test_agree_on_arm_motion_is_the_nearest_feasible_twist(n_agents):
    g = rng(13 + n_agents)
    for _ in range(20):
        Js = [jacobian(g) for _ in range(n_agents)]
        vs = [g.standard_normal(3) for _ in range(n_agents)]
        cons = [coop.arm_motion_constraint(J, v) for J, v in zip(Js, vs, strict=True)]
        xt = g.standard_normal(6)
        x = coop.agree_on_arm_motion(xt, cons)
        # every arm can produce it exactly against its base's velocity: the least-squares
        # arm rates reproduce it
        for J, v in zip(Js, vs, strict=True):
            qdot = np.linalg.lstsq(J[:, :5], x - J[:, 5:] @ v, rcond=None)[0]
            np.testing.assert_allclose(J[:, :5] @ qdot + J[:, 5:] @ v, x, atol=1e-9)
        # the smallest change: it lies along the constraint normals (independent reference:
        # the affine projection by numpy's lstsq)
        N = np.vstack([n for n, _ in cons])
        c = np.concatenate([c for _, c in cons])
        ref = xt + np.linalg.lstsq(N, c - N @ xt, rcond=None)[0]
        np.testing.assert_allclose(x, ref, atol=1e-10)


def test_agree_on_arm_motion_keeps_a_twist_every_arm_already_produces():
    """When every base does what TPIK 1 asked, the cooperative velocity is feasible for every
    arm and passes unchanged (the policy is then the paper's)."""
    g = rng(20)
    xt = g.standard_normal(6)
    cons = []
    for _ in range(2):
        J = jacobian(g)
        ydot = np.linalg.pinv(J) @ xt  # a command that realises xt with base and arm
        cons.append(coop.arm_motion_constraint(J, ydot[5:]))
    np.testing.assert_allclose(coop.agree_on_arm_motion(xt, cons), xt, atol=1e-12)


def test_agree_on_arm_motion_bounded_when_constraints_nearly_coincide():
    n1 = np.array([[1.0, 0, 0, 0, 0, 0]])
    n2 = np.array([[np.cos(1e-4), np.sin(1e-4), 0, 0, 0, 0]])
    # contradictory right-hand sides for nearly parallel normals: least squares, not 1e4 m/s
    x = coop.agree_on_arm_motion(np.zeros(6), [(n1, np.array([0.1])), (n2, np.array([-0.1]))])
    assert np.linalg.norm(x) < 0.2


def test_arm_agreement_inputs_are_checked():
    J = jacobian(rng(21))
    with pytest.raises(ValueError, match="tool_jacobian"):
        coop.arm_motion_constraint(J[:, :7], np.zeros(3))
    with pytest.raises(ValueError, match="base_velocity"):
        coop.arm_motion_constraint(J, [0.0, np.nan, 0.0])
    N, c = coop.arm_motion_constraint(J, np.zeros(3))
    with pytest.raises(ValueError, match="xtilde"):
        coop.agree_on_arm_motion(np.zeros(5), [(N, c)])
    with pytest.raises(ValueError, match="constraints"):
        coop.agree_on_arm_motion(np.zeros(6), [])
    with pytest.raises(ValueError, match=r"constraints\[1\]"):
        coop.agree_on_arm_motion(np.zeros(6), [(N, c), (N, np.zeros(3))])
    with pytest.raises(ValueError, match=r"constraints\[0\]"):
        coop.agree_on_arm_motion(np.zeros(6), [N])


def test_arm_agreement_compiled_paths_equal_the_svd():
    g = rng(30)
    for _ in range(50):
        Js = [jacobian(g) for _ in range(2)]
        vs = [g.standard_normal(3) for _ in range(2)]
        cons, ref = [], []
        for J, v in zip(Js, vs, strict=True):
            N, c = coop.arm_motion_constraint(J, v)
            Nr, cr = coop.arm_motion_constraint(J, v, fast=False)
            sign = np.sign(N[0] @ Nr[0])  # a normal is defined up to its sign
            np.testing.assert_allclose(N, sign * Nr, atol=1e-9)
            np.testing.assert_allclose(c, sign * cr, atol=1e-9)
            cons.append((N, c))
            ref.append((Nr, cr))
        xt = g.standard_normal(6)
        np.testing.assert_allclose(coop.agree_on_arm_motion(xt, cons),
                                   coop.agree_on_arm_motion(xt, ref, fast=False), atol=1e-9)


# ---------------------------------------------------------------------------------------------
# shared damping (the arm agreement with the arms' regularization applied to the team twist)
# ---------------------------------------------------------------------------------------------
def weak_arm_jacobian(g: np.random.Generator, weakest: float) -> np.ndarray:
    """A random 6 x 8 tool Jacobian whose arm columns have the smallest singular value
    ``weakest`` (the others 0.5 to 2)."""
    J = jacobian(g)
    U, _ = np.linalg.qr(g.normal(size=(6, 5)))
    V, _ = np.linalg.qr(g.normal(size=(5, 5)))
    J[:, :5] = U @ np.diag([2.0, 1.4, 1.0, 0.5, weakest]) @ V.T
    return J


def literal_bell(s2: np.ndarray, lam: float, theta: float) -> np.ndarray:
    return np.array([lam * 0.5 * (1 + np.cos(np.pi * x / theta)) if x < theta else 0.0
                     for x in s2])


@pytest.mark.parametrize("weakest", [0.011, 0.02, 0.05])
def test_arm_damping_is_the_cost_that_the_regularized_arm_solve_minimizes(weakest):
    """Independent reference: the regularized least-squares arm rates (the solver's bell on
    the squared singular values) and the arm twist they give; the shared-damping cost must have
    that twist as its minimizer over the arm's range."""
    g = rng(40)
    lam, theta = 1e-4, 1e-3
    for _ in range(10):
        J = weak_arm_jacobian(g, weakest)
        Ja, Jb = J[:, :5], J[:, 5:]
        v, r = g.standard_normal(3), g.standard_normal(6)
        _, s, Vt = np.linalg.svd(Ja)
        P = Vt.T @ np.diag(literal_bell(s * s, lam, theta)) @ Vt
        qdot = np.linalg.solve(Ja.T @ Ja + P, Ja.T @ (r - Jb @ v))
        achieved = Jb @ v + Ja @ qdot
        S, d = coop.arm_damping(J, v, lam=lam, theta=theta)
        assert S.shape == ((1, 6) if weakest ** 2 < theta else (0, 6))
        # minimize ||x - r||^2 + ||S x - d||^2 over the twists the arm can produce, x = Jb v +
        # Ja y: numpy's least squares on the stacked system
        A = np.vstack([Ja, S @ Ja])
        y = np.linalg.lstsq(A, np.concatenate([r - Jb @ v, d - S @ Jb @ v]), rcond=None)[0]
        np.testing.assert_allclose(Jb @ v + Ja @ y, achieved, atol=1e-9)


def test_the_joint_stop_cost_weighs_the_joint_rate_that_a_twist_needs():
    """Independent reference: the cost of a twist is the damped arm's cost plus the joint-stop
    weight times the squared rate of that joint in the arm's exact solution."""
    from controllers.cooperation._core import JOINT_STOP_ACTIVATION, JOINT_STOP_COST

    g = rng(45)
    lam, theta = 1e-4, 1e-3
    J = weak_arm_jacobian(g, 0.011)
    Ja, Jb = J[:, :5], J[:, 5:]
    v = g.standard_normal(3)
    act = np.array([0.0, 0.3, 0.95, 0.0, 0.7])  # joints 2 and 4 beyond the stretch's start
    S, d = coop.arm_damping(J, v, lam=lam, theta=theta, joint_activation=act)
    _, s, Vt = np.linalg.svd(Ja)
    P = Vt.T @ np.diag(literal_bell(s * s, lam, theta)) @ Vt
    beta = np.clip((act - JOINT_STOP_ACTIVATION) / (1 - JOINT_STOP_ACTIVATION), 0, 1)
    w = JOINT_STOP_COST * beta ** 2 / (1.01 - act)
    assert w[2] > w[4] > 0 and w[0] == w[1] == w[3] == 0
    for _ in range(5):
        qdot = g.standard_normal(5)
        x = Jb @ v + Ja @ qdot  # a twist the arm produces with these rates
        want = qdot @ P @ qdot + np.sum(w * qdot ** 2)
        assert float(np.sum((S @ x - d) ** 2)) == pytest.approx(want, rel=1e-8)
    # without a joint near its stop: the weak-direction rows alone
    S0, _ = coop.arm_damping(J, v, lam=lam, theta=theta, joint_activation=np.full(5, 0.4))
    assert S0.shape == (1, 6)
    with pytest.raises(ValueError, match="joint_activation"):
        coop.arm_damping(J, v, joint_activation=np.full(5, 1.5))


@pytest.mark.parametrize("n_agents", [2, 3, 4])
def test_shared_damping_agreement_solves_its_kkt_system(n_agents):
    g = rng(50 + n_agents)
    for _ in range(10):
        Js = [weak_arm_jacobian(g, 0.01 + 0.01 * i) for i in range(n_agents)]
        vs = [g.standard_normal(3) for _ in range(n_agents)]
        cons = [coop.arm_motion_constraint(J, v) for J, v in zip(Js, vs, strict=True)]
        damp = [coop.arm_damping(J, v) for J, v in zip(Js, vs, strict=True)]
        xt = g.standard_normal(6)
        z = coop.agree_on_arm_motion(xt, cons, damping=damp)
        # independent reference: the KKT system of min ||z - xt||^2 + sum ||S z - d||^2 s.t.
        # N z = c, solved by numpy
        N = np.vstack([n for n, _ in cons])
        c = np.concatenate([c for _, c in cons])
        M = np.eye(6) + sum(S.T @ S for S, _ in damp)
        rhs = xt + sum(S.T @ d for S, d in damp)
        K = np.block([[M, N.T], [N, np.zeros((n_agents, n_agents))]])
        ref = np.linalg.solve(K, np.concatenate([rhs, c]))[:6]
        np.testing.assert_allclose(z, ref, atol=1e-9)
        np.testing.assert_allclose(N @ z, c, atol=1e-9)  # every arm can still produce it
        # the arms' weak directions are asked for less than by the plain agreement
        plain = coop.agree_on_arm_motion(xt, cons)
        # z minimizes distance + cost; plain the distance alone under the same constraints
        cost_z, cost_plain = (sum(float(np.sum((S @ x - d) ** 2)) for S, d in damp)
                              for x in (z, plain))
        assert cost_z <= cost_plain + 1e-12


def test_shared_damping_compiled_paths_equal_numpys():
    """The compiled kernels against the numpy references: the same cost (rows may differ in
    order and sign), the same agreed twist; with and without joints near their stops."""
    g = rng(70)
    for trial in range(40):
        n_agents = 2 + trial % 3
        Js = [weak_arm_jacobian(g, float(g.uniform(0.003, 0.05))) for _ in range(n_agents)]
        vs = [g.standard_normal(3) for _ in range(n_agents)]
        acts = [None if trial % 2 else g.uniform(0, 1, 5) for _ in range(n_agents)]
        damp, ref = [], []
        for J, v, a in zip(Js, vs, acts, strict=True):
            S, d = coop.arm_damping(J, v, joint_activation=a)
            Sr, dr = coop.arm_damping(J, v, joint_activation=a, fast=False)
            np.testing.assert_allclose(S.T @ S, Sr.T @ Sr, rtol=1e-7, atol=1e-9)
            np.testing.assert_allclose(S.T @ d, Sr.T @ dr, rtol=1e-7, atol=1e-9)
            damp.append((S, d))
            ref.append((Sr, dr))
        cons = [coop.arm_motion_constraint(J, v) for J, v in zip(Js, vs, strict=True)]
        xt = g.standard_normal(6)
        np.testing.assert_allclose(coop.agree_on_arm_motion(xt, cons, damping=damp),
                                   coop.agree_on_arm_motion(xt, cons, damping=ref, fast=False),
                                   rtol=1e-7, atol=1e-9)


def test_shared_damping_without_weak_directions_is_the_plain_agreement():
    g = rng(60)
    Js = [weak_arm_jacobian(g, 0.5) for _ in range(3)]  # 0.25 > theta: no damping row
    vs = [g.standard_normal(3) for _ in range(3)]
    cons = [coop.arm_motion_constraint(J, v) for J, v in zip(Js, vs, strict=True)]
    damp = [coop.arm_damping(J, v) for J, v in zip(Js, vs, strict=True)]
    assert all(S.shape == (0, 6) for S, _ in damp)
    xt = g.standard_normal(6)
    np.testing.assert_allclose(coop.agree_on_arm_motion(xt, cons, damping=damp),
                               coop.agree_on_arm_motion(xt, cons), atol=1e-12)


def test_shared_damping_inputs_are_checked():
    J = weak_arm_jacobian(rng(61), 0.01)
    cons = [coop.arm_motion_constraint(J, np.zeros(3))]
    with pytest.raises(ValueError, match="one .S_i, d_i. per constraint"):
        coop.agree_on_arm_motion(np.zeros(6), cons, damping=[])
    with pytest.raises(ValueError, match=r"damping\[0\]"):
        coop.agree_on_arm_motion(np.zeros(6), cons, damping=[(np.ones((1, 5)), np.ones(1))])
    with pytest.raises(ValueError, match="lam, theta"):
        coop.arm_damping(J, np.zeros(3), theta=0.0)
    with pytest.raises(ValueError, match="shared_damping: needs arm_agreement"):
        coop.ControllerConfig(shared_damping=True, arm_agreement=False)


def test_joint_stop_rows_measure_the_rate_toward_the_stop():
    """Independent reference: for a twist the arm produces with rates ``qdot``, each row's
    residual is ``sqrt(w_j) sigma_j qdot_j`` (w the joint-stop weight, sigma the stop's side),
    for the joints in their last stretch only."""
    g = rng(80)
    J = weak_arm_jacobian(g, 0.05)
    Ja, Jb = J[:, :5], J[:, 5:]
    v = g.standard_normal(3)
    act = np.array([0.2, 0.6, 0.99, 0.5, 0.8])  # joints 1, 2, 4 (0-based) in the stretch
    toward = np.array([1.0, -1.0, 1.0, -1.0, -1.0])
    S, d = coop.arm_joint_stops(J, v, act, toward, cost=0.03)
    assert S.shape == (3, 6) and d.shape == (3,)
    beta = (act - 0.5) / 0.5
    w = 0.03 * beta ** 2 / (1.01 - act)
    for _ in range(5):
        qdot = g.standard_normal(5)
        x = Jb @ v + Ja @ qdot
        want = (np.sqrt(w) * toward * qdot)[[1, 2, 4]]
        np.testing.assert_allclose(S @ x - d, want, rtol=1e-9, atol=1e-12)
    S0, d0 = coop.arm_joint_stops(J, v, np.full(5, 0.5), toward, cost=0.03)
    assert S0.shape == (0, 6) and d0.shape == (0,)
    # an allowed rate toward the stop: the residual counts only the rate beyond it
    r = np.array([0.0, 0.2, 0.1, 0.0, 0.3])
    Sr, dr = coop.arm_joint_stops(J, v, act, toward, cost=0.03, allowed_rate=r)
    np.testing.assert_array_equal(Sr, S)
    qdot = g.standard_normal(5)
    x = Jb @ v + Ja @ qdot
    want = (np.sqrt(w) * (toward * qdot - r))[[1, 2, 4]]
    np.testing.assert_allclose(Sr @ x - dr, want, rtol=1e-9, atol=1e-12)


def test_the_agents_compiled_joint_stop_rows_equal_the_reference():
    """What an agent sends (a compiled kernel: the activation check, each joint's nearer stop,
    its allowed rate gap / time, J_a^+ through the Gram matrix) against the numpy reference
    with those signs and rates spelled out; None without a joint in its last stretch."""
    from controllers.cooperation import _core

    g = rng(84)
    lower, upper = np.full(5, -2.0), np.full(5, 2.0)
    for trial in range(40):
        J = weak_arm_jacobian(g, float(g.uniform(0.01, 0.5)))
        v = g.standard_normal(3)
        q = g.uniform(-2.1, 2.1, 5)  # some beyond a limit: a gap of 0
        act = g.uniform(0.0, 1.0, 5) if trial else np.full(5, 0.3)
        stop_time = (0.0, 0.1)[trial % 2]
        got = _core.arm_joint_stop_rows(J, v, act, q, lower, upper, 0.03, stop_time)
        if not (act > 0.5).any():
            assert got is None
            continue
        toward = np.where(upper - q < q - lower, 1.0, -1.0)
        allowed = np.maximum(np.minimum(q - lower, upper - q), 0.0) / stop_time \
            if stop_time else None
        S, d = coop.arm_joint_stops(J, v, act, toward, cost=0.03, allowed_rate=allowed)
        np.testing.assert_allclose(got[0], S, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(got[1], d, rtol=1e-9, atol=1e-12)


def _joint_stop_team(g, n_agents=3):
    Js = [weak_arm_jacobian(g, 0.05 + 0.02 * i) for i in range(n_agents)]
    vs = [g.standard_normal(3) for _ in range(n_agents)]
    cons = [coop.arm_motion_constraint(J, v) for J, v in zip(Js, vs, strict=True)]
    return Js, vs, cons


def test_the_joint_stop_agreement_is_one_sided():
    """A joint that the plain agreement moves away from its stop costs nothing (the plain
    agreement, bit for bit); one it drives toward its stop is slowed, and the result solves
    the damped agreement's KKT system with that joint's row (numpy's solve)."""
    g = rng(81)
    act = np.array([0.0, 0.9, 0.0, 0.0, 0.0])
    for _ in range(10):
        Js, vs, cons = _joint_stop_team(g)
        xt = g.standard_normal(6)
        plain = coop.agree_on_arm_motion(xt, cons)
        rate = np.linalg.lstsq(Js[0][:, :5], plain - Js[0][:, 5:] @ vs[0], rcond=None)[0][1]
        away = np.full(5, -np.sign(rate))  # joint 1 of agent 0 leaves its stop
        rows = [coop.arm_joint_stops(Js[0], vs[0], act, away, cost=0.1)] + \
            [(np.zeros((0, 6)), np.zeros(0))] * 2
        assert np.array_equal(coop.agree_on_arm_motion(xt, cons, joint_stops=rows), plain)
        into = -away
        rows[0] = coop.arm_joint_stops(Js[0], vs[0], act, into, cost=0.1)
        z = coop.agree_on_arm_motion(xt, cons, joint_stops=rows)
        S, d = rows[0]
        N = np.vstack([n for n, _ in cons])
        c = np.concatenate([c for _, c in cons])
        K = np.block([[np.eye(6) + S.T @ S, N.T], [N, np.zeros((3, 3))]])
        ref = np.linalg.solve(K, np.concatenate([xt + S.T @ d, c]))[:6]
        np.testing.assert_allclose(z, ref, atol=1e-9)
        np.testing.assert_allclose(N @ z, c, atol=1e-9)  # every arm can still produce it
        rate_z = np.linalg.lstsq(Js[0][:, :5], z - Js[0][:, 5:] @ vs[0], rcond=None)[0][1]
        assert abs(rate_z) < abs(rate)  # slowed toward its stop


def test_the_joint_stop_agreement_is_continuous_where_a_row_switches_on():
    """Along a line of cooperative velocities on which the plain agreement's rate of the joint
    changes sign, the agreed twist has no jump at the switch (the row's cost has zero gradient
    there), and none where the activation enters the last stretch (beta^2)."""
    g = rng(82)
    Js, vs, cons = _joint_stop_team(g)
    act = np.array([0.0, 0.0, 0.95, 0.0, 0.0])
    toward = np.ones(5)
    rows = [coop.arm_joint_stops(Js[0], vs[0], act, toward, cost=1.0)] + \
        [(np.zeros((0, 6)), np.zeros(0))] * 2
    S, d = rows[0]
    x0, u = g.standard_normal(6), g.standard_normal(6)
    r = [float((S @ coop.agree_on_arm_motion(x0 + t * u, cons) - d)[0]) for t in (0.0, 1.0)]
    t_star = r[0] / (r[0] - r[1])  # the plain residual is affine in t
    eps = 1e-7
    lo, hi = (coop.agree_on_arm_motion(x0 + t * u, cons, joint_stops=rows)
              for t in (t_star - eps, t_star + eps))
    assert np.linalg.norm(hi - lo) < 10 * eps * np.linalg.norm(u)
    # far past the switch the cost acts: a visible change from the plain agreement
    t_far = t_star + 2.0 * np.sign(r[1] - r[0])
    far = coop.agree_on_arm_motion(x0 + t_far * u, cons, joint_stops=rows)
    assert np.linalg.norm(far - coop.agree_on_arm_motion(x0 + t_far * u, cons)) > 1e-3
    # entering the stretch: the change from the plain agreement grows from 0 as beta^2
    xt = x0 + t_far * u
    plain = coop.agree_on_arm_motion(xt, cons)
    change = []
    for a in (0.5 + 1e-4, 0.5 + 1e-2):
        edge = [coop.arm_joint_stops(Js[0], vs[0], np.array([0, 0, a, 0, 0]), toward,
                                     cost=1.0)] + [(np.zeros((0, 6)), np.zeros(0))] * 2
        change.append(np.linalg.norm(coop.agree_on_arm_motion(xt, cons, joint_stops=edge) - plain))
    assert 0.0 < change[0] < 2e-4 * change[1]  # (1e-4 / 1e-2)^2 = 1e-4


def test_joint_stop_inputs_are_checked():
    J = weak_arm_jacobian(rng(83), 0.05)
    cons = [coop.arm_motion_constraint(J, np.zeros(3))]
    rows = [coop.arm_joint_stops(J, np.zeros(3), np.full(5, 0.9), np.ones(5), cost=0.1)]
    with pytest.raises(ValueError, match="toward"):
        coop.arm_joint_stops(J, np.zeros(3), np.full(5, 0.9), np.zeros(5), cost=0.1)
    with pytest.raises(ValueError, match="joint_activation"):
        coop.arm_joint_stops(J, np.zeros(3), np.full(5, 1.5), np.ones(5), cost=0.1)
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="cost"):
            coop.arm_joint_stops(J, np.zeros(3), np.full(5, 0.9), np.ones(5), cost=bad)
    with pytest.raises(ValueError, match="give one"):
        coop.agree_on_arm_motion(np.zeros(6), cons, damping=rows, joint_stops=rows)
    with pytest.raises(ValueError, match="joint_stops: expected one"):
        coop.agree_on_arm_motion(np.zeros(6), cons, joint_stops=rows * 2)
    with pytest.raises(ValueError, match="allowed_rate"):
        coop.arm_joint_stops(J, np.zeros(3), np.full(5, 0.9), np.ones(5), cost=0.1,
                             allowed_rate=np.full(5, -0.1))
    for key in ("joint_stop_cost", "joint_stop_time"):
        for bad in (-0.1, np.nan, np.inf, "0.1", True, None):
            with pytest.raises(ValueError, match=key):
                coop.ControllerConfig(**{key: bad})


# ---------------------------------------------------------------------------------------------
# the compiled full-rank certificate of eq. 9 (the agent's per-cycle path)
# ---------------------------------------------------------------------------------------------
def jacobian_with_singular_values(g, s):
    U, _ = np.linalg.qr(g.normal(size=(6, 6)))
    V, _ = np.linalg.qr(g.normal(size=(8, 8)))
    S = np.zeros((6, 8))
    S[:, :6] = np.diag(s)
    return U @ S @ V.T


@pytest.mark.parametrize("ratio", [1.0, 1e-2, 1e-5, 1e-7, 1e-8, 1e-9, 1e-10, 1e-13, 0.0])
def test_full_rank_certificate_never_disagrees_with_the_svd(ratio):
    from controllers.cooperation import _core

    g = np.random.default_rng(7)
    for _ in range(30):
        scale = 10.0 ** g.uniform(-3, 2)
        s = scale * np.sort(g.uniform(0.5, 2.0, 6))[::-1]
        s[-1] = ratio * s[0]
        J = jacobian_with_singular_values(g, s)
        sv = np.linalg.svd(J, compute_uv=False)
        svd_full = sv[0] > coop.RANK_ATOL and np.count_nonzero(sv > coop.RANK_RTOL * sv[0]) == 6
        certified = _core._clearly_full_rank(J, _core.FULL_RANK_GRAM_RTOL)
        if certified:
            assert svd_full, f"certificate passed a rank-deficient J (ratio {ratio})"
        if ratio >= 1e-5:  # comfortably full rank: the SVD must actually be skipped
            assert certified
        if ratio <= 1e-7:  # too close to call with margin: left to the SVD
            assert not certified
        # either way motion_space answers as the SVD does
        H = coop.motion_space(J)
        if svd_full:
            assert H is _core.IDENTITY6
        else:
            assert not np.array_equal(H, np.eye(6))
            np.testing.assert_allclose(H, J @ np.linalg.pinv(J, rcond=coop.RANK_RTOL),
                                       atol=1e-8)


def test_full_rank_certificate_rejects_zero_and_tiny_jacobians():
    from controllers.cooperation import _core

    for J in (np.zeros((6, 8)), 1e-13 * np.eye(6, 8)):
        assert not _core._clearly_full_rank(J, _core.FULL_RANK_GRAM_RTOL)
