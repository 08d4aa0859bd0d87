"""Regularized pseudo-inverse and TPIK solver (paper eq. 3, docs/tpik.md sections 3-4).

Both backends of ``solve_tpik`` (the numpy reference and the compiled default) are checked
against independent references (Moore-Penrose, closed forms, priority and continuity
properties, the Appendix property); the compiled solver is also checked against the numpy
reference on random hierarchies, with a tolerance.
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import pytest

from controllers import LevelData, TPIKSolver, regularized_pinv, solve_tpik
from controllers._linalg import jacobi as _jacobi
from controllers._linalg import tridiag_qr as _tridiag_qr
from controllers.tpik.solver import BACKENDS

reference = partial(solve_tpik, backend="reference")


@pytest.fixture(params=["reference", "compiled"])
def solve(request):
    """solve_tpik with one backend: the properties below hold for both."""
    return partial(solve_tpik, backend=request.param)

N = 8
AM_SIZES = (5, 1, 1, 3, 3, 5)  # action Am: joint limits, obstacle, mu, position, attitude, pose
AM_LAMS = [None, None, 1e-6, None, None, None]
AM_THETAS = [None, None, 1e-4, None, None, None]
CONVENTIONS = [
    pytest.param(10.0, True, id="matlab-eta10-damping"),
    pytest.param(1.0, False, id="cpp-eta1-nodamping"),
]


def _split(a, J, xbar, sizes, lams=None, thetas=None):
    off = np.concatenate([[0], np.cumsum(sizes)])
    levels = []
    for k in range(len(sizes)):
        s = slice(off[k], off[k + 1])
        lv = (a[s], J[s], xbar[s])
        if lams is not None and lams[k] is not None:
            lv = lv + (lams[k], thetas[k])
        levels.append(lv)
    return levels


def _bell_pinv_gain(sigma, lam, theta):
    """sigma * s+ with s = sigma^2: the regularized inverse's gain on one singular direction."""
    s = sigma**2
    if s <= 1e-8:
        return 0.0
    p = lam * 0.5 * (1 + math.cos(math.pi * s / theta)) if s <= theta else 0.0
    return sigma * s / (s * s + p)


# ---------------------------------------------------------------- regularized_pinv


def test_regularized_pinv_is_moore_penrose_for_well_conditioned_full_rank():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((3, N))
    P = regularized_pinv(X, np.ones(3), np.eye(N))
    np.testing.assert_allclose(P, np.linalg.pinv(X), atol=1e-12)
    assert P.shape == (N, 3)


def test_regularized_pinv_bell_damping_against_closed_form():
    # X = U diag(sigma) V^T with singular values on both sides of sqrt(theta) = 0.1
    rng = np.random.default_rng(1)
    U, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    V, _ = np.linalg.qr(rng.standard_normal((N, N)))
    sigma = np.array([2.0, 0.3, 0.05, 1e-5])
    X = U @ np.diag(sigma) @ V[:, :4].T
    lam, theta = 1e-4, 1e-2
    P = regularized_pinv(X, np.ones(4), np.eye(N), lam=lam, theta=theta)
    gains = [_bell_pinv_gain(s, lam, theta) for s in sigma]
    np.testing.assert_allclose(P, V[:, :4] @ np.diag(gains) @ U.T, atol=1e-12)
    # the damped direction is well below the plain inverse 1/sigma, the tiny one is dropped
    assert gains[2] < 0.5 / sigma[2] and gains[3] == 0.0


def test_regularized_pinv_fractional_activation_single_row():
    # one row x, activation a with a|x|^2 > theta: X^{#,a,I} = a^2 x / (a |x|^2) = a x / |x|^2
    x = np.array([[1.0, 2.0, 0.0, -1.0, 0.5, 0.0, 0.0, 1.0]])
    for a in (1.0, 0.6, 0.1):
        P = regularized_pinv(x, [a], np.eye(N))
        np.testing.assert_allclose(P[:, 0], a * x[0] / (x[0] @ x[0]), atol=1e-14)


def _removed_fraction(a, g, lam, theta):
    """c(a) of docs/tpik.md section 4.1: how much of direction g a one-row level with
    activation a removes from the levels below (Q = I - P X along g)."""
    P = regularized_pinv(g[None], [a], np.eye(N), lam=lam, theta=theta)
    u = g / np.linalg.norm(g)
    return float(u @ (P @ g[None]) @ u)


def test_regularization_with_lam_theta_squared_enters_a_level_gently():
    # the closed form a s^2 / (s^2 + p(s)), s = a |g|^2, against the pseudo-inverse, and the
    # bound on dc/da that lam = theta^2 gives (2.3; lam = 100 theta^2 reaches 11.6): the
    # manipulability level's parameters must keep the output from jumping as it fades
    from controllers.youbot.actions import MANIPULABILITY_LAM, MANIPULABILITY_THETA

    lam, theta = MANIPULABILITY_LAM, MANIPULABILITY_THETA
    assert lam == pytest.approx(theta**2)
    a_grid = np.linspace(1e-4, 1.0, 4001)
    for g2 in (0.3 * theta, 3.2 * theta, 30 * theta):  # |g|^2 around the band
        g = np.zeros(N)
        g[:5] = np.sqrt(g2 / 5.0)
        c = np.array([_removed_fraction(a, g, lam, theta) for a in a_grid])
        s = a_grid * g2
        p = np.where(s <= theta, lam * 0.5 * (1 + np.cos(np.pi * np.minimum(s / theta, 1))), 0)
        np.testing.assert_allclose(c, a_grid * s**2 / (s**2 + p), rtol=1e-9, atol=1e-12)
        assert np.diff(c).max() / np.diff(a_grid)[0] < 2.35
        np.testing.assert_allclose(c[a_grid * g2 > theta], a_grid[a_grid * g2 > theta])
    # the former lam = 1e-6 (100 theta^2) is what made the obstacle run's velocity jump
    g = np.zeros(N)
    g[:5] = np.sqrt(3.2 * theta / 5.0)
    c_old = np.array([_removed_fraction(a, g, 1e-6, theta) for a in a_grid])
    assert np.diff(c_old).max() / np.diff(a_grid)[0] > 10.0


def test_regularized_pinv_eta_term_penalizes_used_directions():
    # Q = projector on the first 4 coordinates: (I - Q) marks the last 4 as used
    rng = np.random.default_rng(2)
    X = rng.standard_normal((5, N))
    Q = np.diag([1.0] * 4 + [0.0] * 4)
    a = np.ones(5)
    P0 = regularized_pinv(X, a, Q, eta=0.0)
    P10 = regularized_pinv(X, a, Q, eta=10.0)
    np.testing.assert_allclose(P0, np.linalg.pinv(X), atol=1e-12)
    # closed form: (X^T X + eta (I - Q))^{-1} X^T (full rank, all eigenvalues > theta)
    M = X.T @ X + 10.0 * (np.eye(N) - Q)
    assert np.linalg.eigvalsh(M).min() > 1e-2
    np.testing.assert_allclose(P10, np.linalg.solve(M, X.T), atol=1e-12)
    assert np.linalg.norm(P10[4:]) < 0.5 * np.linalg.norm(P0[4:])


# ---------------------------------------------------------------- solve_tpik: references


@pytest.mark.parametrize("eta,damping", CONVENTIONS)
def test_one_full_rank_task_gives_moore_penrose(eta, damping, solve):
    rng = np.random.default_rng(3)
    for m in (1, 3, 6, 8):
        J = rng.standard_normal((m, N))
        xbar = rng.standard_normal(m)
        y = solve([(np.ones(m), J, xbar)], eta=eta, damping_level=damping)
        np.testing.assert_allclose(y, np.linalg.pinv(J) @ xbar, atol=1e-10)


def test_single_fractional_row_closed_form_without_damping(solve):
    # Q = I: y = P W xbar with P = a x / |x|^2 and W = x^T P = a, so y = a^2 xbar x / |x|^2
    x = np.array([0.5, -1.0, 2.0, 0.0, 1.0, 0.0, 0.3, 0.0])
    for a in (1.0, 0.7, 0.2):
        y = solve([([a], x[None], [1.5])], eta=1.0, damping_level=False)
        np.testing.assert_allclose(y, a * a * 1.5 * x / (x @ x), atol=1e-14)


def test_conventions_differ_only_with_fractional_activations(solve):
    rng = np.random.default_rng(4)
    J1, J2 = rng.standard_normal((2, N)), rng.standard_normal((3, N))
    x1, x2 = rng.standard_normal(2), rng.standard_normal(3)
    binary = [(np.ones(2), J1, x1), (np.ones(3), J2, x2)]
    y_m = solve(binary, eta=10.0, damping_level=True)
    y_c = solve(binary, eta=1.0, damping_level=False)
    np.testing.assert_allclose(y_m, y_c, atol=1e-10)
    frac = [(np.array([1.0, 0.5]), J1, x1), (np.array([0.3, 1.0, 1.0]), J2, x2)]
    y_m = solve(frac, eta=10.0, damping_level=True)
    y_c = solve(frac, eta=1.0, damping_level=False)
    assert np.abs(y_m - y_c).max() > 1e-2 * np.abs(y_m).max()
    # each switch on its own changes the result too
    assert np.abs(solve(frac, eta=10.0, damping_level=False) - y_m).max() > 1e-3
    assert np.abs(solve(frac, eta=1.0, damping_level=True) - y_m).max() > 1e-3


@pytest.mark.parametrize("eta,damping", CONVENTIONS)
def test_strict_priority_with_binary_activations(eta, damping, solve):
    rng = np.random.default_rng(5)
    J1, x1 = rng.standard_normal((3, N)), rng.standard_normal(3)
    J2, x2 = rng.standard_normal((2, N)), rng.standard_normal(2)
    top = (np.ones(3), J1, x1)
    second = (np.ones(2), J2, x2)
    # levels 1 + 2 are jointly feasible (5 <= 8 rows): both achieved exactly, whatever is below
    for trial in range(6):
        m3 = int(rng.integers(1, 6))
        lower = [(rng.integers(0, 2, m3).astype(float), rng.standard_normal((m3, N)),
                  10 * rng.standard_normal(m3))]  # fmt: skip
        if trial % 2:
            lower.append((np.ones(4), rng.standard_normal((4, N)), rng.standard_normal(4)))
        y = solve([top, second, *lower], eta=eta, damping_level=damping)
        np.testing.assert_allclose(J1 @ y, x1, atol=1e-10)
        np.testing.assert_allclose(J2 @ y, x2, atol=1e-10)
    # an infeasible lower level (conflicting with the top one) still leaves the top one alone
    conflict = (np.ones(3), J1, -x1)
    y = solve([top, conflict], eta=eta, damping_level=damping)
    np.testing.assert_allclose(J1 @ y, x1, atol=1e-10)


@pytest.mark.parametrize("eta,damping", CONVENTIONS)
def test_inactive_level_changes_nothing(eta, damping, solve):
    rng = np.random.default_rng(6)
    lv1 = (np.array([1.0, 0.4]), rng.standard_normal((2, N)), rng.standard_normal(2))
    lv3 = (np.ones(3), rng.standard_normal((3, N)), rng.standard_normal(3))
    off = (np.zeros(4), rng.standard_normal((4, N)), rng.standard_normal(4))
    y = solve([lv1, lv3], eta=eta, damping_level=damping)
    y_off = solve([lv1, off, lv3], eta=eta, damping_level=damping)
    np.testing.assert_array_equal(y, y_off)


@pytest.mark.parametrize("eta,damping", CONVENTIONS)
def test_continuity_as_activation_fades(eta, damping, solve):
    rng = np.random.default_rng(7)
    J1, x1 = rng.standard_normal((2, N)), rng.standard_normal(2)
    J2, x2 = rng.standard_normal((3, N)), rng.standard_normal(3)
    J3, x3 = rng.standard_normal((5, N)), rng.standard_normal(5)

    def solve_at(a):
        levels = [(np.ones(2), J1, x1), (np.array([1.0, a, 1.0]), J2, x2), (np.ones(5), J3, x3)]
        return solve(levels, eta=eta, damping_level=damping)

    without = solve(
        [(np.ones(2), J1, x1), (np.ones(2), J2[[0, 2]], x2[[0, 2]]), (np.ones(5), J3, x3)],
        eta=eta, damping_level=damping,
    )  # fmt: skip
    sweep = np.linspace(1.0, 0.0, 2001)
    ys = np.array([solve_at(a) for a in sweep])
    steps = np.linalg.norm(np.diff(ys, axis=0), axis=1)
    scale = np.abs(ys).max()
    # no jumps: every step of 1/2000 in activation moves the solution by a small amount
    assert steps.max() < 0.02 * scale
    np.testing.assert_allclose(ys[-1], without, atol=1e-12)
    # and the solution approaches the one without the task as a -> 0+ (at rate O(a) once
    # a |x|^2 is deep inside the damping band)
    errs = [np.linalg.norm(solve_at(a) - without) for a in (1e-5, 1e-7, 1e-9)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-7 * scale


def test_appendix_property_exact_for_binary_and_lam_zero(solve):
    """Paper Appendix: moving an equality task to the top, with its achieved velocity as the
    reference, leaves the solution unchanged (exactly: binary activations, lambda = 0)."""
    rng = np.random.default_rng(8)
    J1, x1 = rng.standard_normal((2, N)), rng.standard_normal(2)
    J2, x2 = rng.standard_normal((3, N)), rng.standard_normal(3)
    J2[2] *= 0.01  # small singular value: the regularization would act on this level
    J3, x3 = rng.standard_normal((4, N)), rng.standard_normal(4)

    def moved_diff(a1, lam, eta, damping):
        levels = [(a1, J1, x1), (np.ones(3), J2, x2), (np.array([1.0, 0, 1, 0]), J3, x3)]
        y = solve(levels, lam=lam, eta=eta, damping_level=damping)
        y_top = solve([(np.ones(3), J2, J2 @ y), *levels], lam=lam, eta=eta,
                           damping_level=damping)  # fmt: skip
        return np.abs(y_top - y).max()

    for eta, damping in ((10.0, True), (1.0, False)):
        assert moved_diff(np.ones(2), 0.0, eta, damping) < 1e-10
        # only approximately otherwise: regularization acting ...
        assert 1e-9 < moved_diff(np.ones(2), 1e-4, eta, damping) < 0.5
        # ... or a fractional activation
        assert 1e-6 < moved_diff(np.array([1.0, 0.4]), 0.0, eta, damping) < 2.0


@pytest.mark.parametrize("eta,damping", CONVENTIONS)
def test_singular_jacobian_gives_finite_bounded_output(eta, damping, solve):
    rng = np.random.default_rng(9)
    base = rng.standard_normal((3, N))
    xbar = np.array([1.0, -2.0, 0.5])
    norms = []
    direction = rng.standard_normal(N)
    for eps in (1e-1, 1e-2, 1e-3, 1e-5, 1e-8, 0.0):
        J = base.copy()
        J[2] = J[0] + eps * direction  # rank 2 in the limit
        y = solve([(np.ones(3), J, xbar)], eta=eta, damping_level=damping)
        assert np.all(np.isfinite(y))
        norms.append(np.linalg.norm(y))
        if eps == 1e-8:
            # Moore-Penrose grows like 1/eps here ...
            assert np.linalg.norm(np.linalg.pinv(J) @ xbar) > 1e6
    # ... while the regularized inverse stays bounded
    assert max(norms) < 50 * np.linalg.norm(xbar)
    # all-zero Jacobian and repeated levels
    y = solve([(np.ones(2), np.zeros((2, N)), [1.0, 1.0]), (1.0, base, xbar),
                    (1.0, base, xbar)], eta=eta, damping_level=damping)  # fmt: skip
    assert np.all(np.isfinite(y)) and np.linalg.norm(y) < 1e3


@pytest.mark.parametrize("eta,damping", CONVENTIONS)
def test_saturation_keeps_every_variable_inside_bounds(eta, damping, solve):
    rng = np.random.default_rng(10)
    for _ in range(40):
        J = rng.standard_normal((sum(AM_SIZES), N))
        a = rng.choice([0.0, 0.5, 1.0], size=sum(AM_SIZES))
        xbar = 20 * rng.standard_normal(sum(AM_SIZES))
        limits = rng.uniform(0.1, 1.5, N)
        levels = _split(a, J, xbar, AM_SIZES, AM_LAMS, AM_THETAS)
        y = solve(levels, eta=eta, damping_level=damping, velocity_limits=limits)
        assert np.all(np.abs(y) <= limits * (1 + 1e-12))
        free = solve(levels, eta=eta, damping_level=damping)
        assert np.any(np.abs(free) > limits)  # the test case does exercise saturation


def test_saturation_is_direction_preserving_and_inactive_when_slow(solve):
    rng = np.random.default_rng(11)
    J, xbar = rng.standard_normal((3, N)), rng.standard_normal(3)
    limits = np.full(N, 0.05)
    lv = [(np.ones(3), J, 100 * xbar)]
    free = solve(lv, damping_level=False)
    sat = solve(lv, damping_level=False, velocity_limits=limits)
    np.testing.assert_allclose(sat, free * np.min(limits / np.abs(free)), atol=1e-14)
    slow = [(np.ones(3), J, 1e-4 * xbar), (np.ones(2), rng.standard_normal((2, N)), [1e-4, 0])]
    np.testing.assert_allclose(
        solve(slow, velocity_limits=np.ones(N)), solve(slow), atol=1e-15
    )


def test_level_overrides_and_leveldata(solve):
    rng = np.random.default_rng(12)
    x = rng.standard_normal(N)
    x *= 0.05 / np.linalg.norm(x)  # s = |x|^2 = 2.5e-3: inside the default theta band
    lv = [(np.ones(1), x[None], [1.0])]
    y_default = solve(lv, damping_level=False)
    y_small = solve([(np.ones(1), x[None], [1.0], 1e-6, 1e-4)], damping_level=False)
    y_nt = solve([LevelData(np.ones(1), x[None], np.array([1.0]), 1e-6, 1e-4)],
                      damping_level=False)  # fmt: skip
    np.testing.assert_allclose(y_small, np.linalg.pinv(x[None]) @ [1.0], atol=1e-10)
    np.testing.assert_array_equal(y_small, y_nt)
    assert np.linalg.norm(y_default) < 0.9 * np.linalg.norm(y_small)


# ---------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "kwargs,levels,match",
    [
        ({}, [], "empty"),
        ({}, [(np.ones(2), np.ones((2, N)), np.ones(3))], "reference_rate"),
        ({}, [(np.ones(3), np.ones((2, N)), np.ones(2))], "activation"),
        ({}, [(np.array([1.0, 1.2]), np.ones((2, N)), np.ones(2))], r"\[0, 1\]"),
        ({}, [(np.array([1.0, -0.1]), np.ones((2, N)), np.ones(2))], r"\[0, 1\]"),
        ({}, [(np.array([1.0, np.nan]), np.ones((2, N)), np.ones(2))], "finite"),
        ({}, [(np.ones(2), np.full((2, N), np.inf), np.ones(2))], "finite"),
        ({}, [(np.ones(2), np.ones((2, N)), [1.0, np.nan])], "finite"),
        ({}, [(np.ones(2), np.ones(N), np.ones(2))], "2-D"),
        ({}, [(1.0, np.ones((1, N)), [1.0]), (1.0, np.ones((1, 7)), [1.0])], "jacobian"),
        ({}, [(1.0, np.ones((1, N)))], "level 0"),
        ({}, [(1.0, np.ones((1, N)), [1.0], 1e-4)], "level 0"),
        ({}, [(1.0, np.ones((1, N)), [1.0], 1e-4, None)], "both"),
        ({}, [(1.0, np.ones((1, N)), [1.0], -1.0, 1e-2)], "lam"),
        ({"lam": -1e-4}, [(1.0, np.ones((1, N)), [1.0])], "lam"),
        ({"theta": 0.0}, [(1.0, np.ones((1, N)), [1.0])], "theta"),
        ({"eta": float("nan")}, [(1.0, np.ones((1, N)), [1.0])], "eta"),
        ({"velocity_limits": np.ones(3)}, [(1.0, np.ones((1, N)), [1.0])], "velocity_limits"),
        ({"velocity_limits": -np.ones(N)}, [(1.0, np.ones((1, N)), [1.0])], "velocity_limits"),
        ({"backend": "gpu"}, [(1.0, np.ones((1, N)), [1.0])], "backend"),
    ],
)
def test_solve_tpik_bad_inputs_raise(kwargs, levels, match):
    with pytest.raises(ValueError, match=match):
        solve_tpik(levels, **kwargs)


def test_regularized_pinv_bad_inputs_raise():
    X = np.ones((2, N))
    with pytest.raises(ValueError, match="Q"):
        regularized_pinv(X, np.ones(2), np.eye(N - 1))
    with pytest.raises(ValueError, match="activation"):
        regularized_pinv(X, np.array([0.5, 2.0]), np.eye(N))
    with pytest.raises(ValueError, match="X"):
        regularized_pinv(np.array([1.0, np.nan]), np.ones(1), np.eye(2))


def test_tpik_solver_bad_inputs_raise():
    s = TPIKSolver(N, AM_SIZES)
    R = sum(AM_SIZES)
    a, J, xbar = np.ones(R), np.ones((R, N)), np.zeros(R)
    with pytest.raises(ValueError, match="activation"):
        s.solve(np.ones(R - 1), J, xbar)
    with pytest.raises(ValueError, match="jacobian"):
        s.solve(a, np.ones((R, N + 1)), xbar)
    with pytest.raises(ValueError, match="reference_rate"):
        s.solve(a, J, np.zeros(R + 1))
    bad = a.copy()
    bad[4] = 1.5
    with pytest.raises(ValueError, match="activation"):
        s.solve(bad, J, xbar)
    bad[4] = np.nan
    with pytest.raises(ValueError, match="activation"):
        s.solve(bad, J, xbar)
    Jb = J.copy()
    Jb[7, 2] = np.inf
    with pytest.raises(ValueError, match="jacobian"):
        s.solve(a, Jb, xbar)
    xb = xbar.copy()
    xb[0] = np.nan
    with pytest.raises(ValueError, match="reference_rate"):
        s.solve(a, J, xb)
    with pytest.raises(ValueError, match="level_sizes"):
        TPIKSolver(N, (3, 0))
    with pytest.raises(ValueError, match="level_lams"):
        TPIKSolver(N, (3, 2), level_lams=[1e-6])
    with pytest.raises(ValueError, match="theta"):
        TPIKSolver(N, (3, 2), theta=0.0)
    with pytest.raises(ValueError, match="velocity_limits"):
        TPIKSolver(N, (3, 2), velocity_limits=np.zeros(N))


# ---------------------------------------------------------------- compiled path


@pytest.mark.parametrize("solver", [_tridiag_qr, _jacobi])
def test_compiled_eigensolvers_match_numpy(solver):
    rng = np.random.default_rng(13)
    for t in range(300):
        k = int(rng.integers(1, 11))
        B = rng.standard_normal((int(rng.integers(1, k + 1)), k))
        M = B.T @ B * 10.0 ** rng.uniform(-6, 3)
        if t % 5 == 0:
            M = np.diag(rng.choice([0.0, 1.0, 2.0], k))  # repeated and zero eigenvalues
        A = M.copy()
        w, V, hv = np.empty(k), np.empty((k, k)), np.empty(k)
        if solver is _jacobi:
            solver(A, k, w, V)
        else:
            assert solver(A, k, w, V, hv)
        scale = max(np.abs(M).max(), 1e-300)
        np.testing.assert_allclose(V @ np.diag(w) @ V.T, M, atol=1e-13 * scale)
        np.testing.assert_allclose(V.T @ V, np.eye(k), atol=1e-13)
        np.testing.assert_allclose(np.sort(w), np.linalg.eigvalsh(M), atol=1e-13 * scale)


def _random_case(rng, t):
    if t % 3 == 0:
        sizes = AM_SIZES
    else:
        sizes = tuple(int(s) for s in rng.integers(1, 7, size=int(rng.integers(1, 7))))
    n = N if t % 3 == 0 else int(rng.integers(2, 13))
    R = sum(sizes)
    J = rng.standard_normal((R, n)) * 10.0 ** rng.uniform(-1, 1)
    if t % 4 == 1:  # rank-deficient: repeated and zero rows, a near-singular level
        J[R // 2] = J[0]
        J[-1] = 0.0
        J[R // 3] = J[1] + 1e-7 * rng.standard_normal(n)
    a = rng.choice([0.0, 1.0, 0.5, 1e-3, 0.97], size=R) if t % 5 else np.ones(R)
    if t % 6 == 2:  # a whole level off
        a[: sizes[0]] = 0.0
    xbar = rng.standard_normal(R) * (20.0 if t % 2 else 1.0)
    limits = rng.uniform(0.1, 2.0, n) if t % 2 else None
    eta, damping = [(10.0, True), (1.0, False), (10.0, False), (1.0, True)][t % 4]
    lams = [None] * len(sizes)
    thetas = [None] * len(sizes)
    if len(sizes) > 2:
        lams[2], thetas[2] = 1e-6, 1e-4
    return sizes, n, a, J, xbar, limits, eta, damping, lams, thetas


def test_compiled_solver_matches_reference_on_random_hierarchies():
    rng = np.random.default_rng(14)
    worst = 0.0
    for t in range(240):
        sizes, n, a, J, xbar, limits, eta, damping, lams, thetas = _random_case(rng, t)
        levels = _split(a, J, xbar, sizes, lams, thetas)
        ref = reference(levels, eta=eta, damping_level=damping, velocity_limits=limits)
        solver = TPIKSolver(n, sizes, eta=eta, damping_level=damping, velocity_limits=limits,
                            level_lams=lams, level_thetas=thetas)  # fmt: skip
        fast = solver.solve(a, J, xbar)
        err = np.abs(fast - ref).max() / (1.0 + np.abs(ref).max())
        worst = max(worst, err)
        assert err < 1e-10, (t, err)
        # the reusable solver gives the same answer again (no state leaks between solves)
        out = np.empty(n)
        np.testing.assert_array_equal(solver.solve(a, J, xbar, out=out), fast)
        if t % 10 == 0:
            np.testing.assert_array_equal(
                solve_tpik(levels, eta=eta, damping_level=damping, velocity_limits=limits), fast)
    assert worst < 1e-10


def test_set_level_regularization_is_the_constructor_s_per_level_value():
    """A level's lam/theta set on a built solver (TPIK 2's tool level under shared damping)
    gives bit for bit what a solver built with that value gives, on both backends."""
    rng = np.random.default_rng(17)
    for t in range(20):
        sizes, n, a, J, xbar, limits, eta, damping, lams, thetas = _random_case(rng, t)
        level = int(rng.integers(len(sizes)))
        kw = dict(eta=eta, damping_level=damping, velocity_limits=limits)
        built = TPIKSolver(n, sizes, level_lams=lams, level_thetas=thetas, **kw)
        built.set_level_regularization(level, 1e-6, 1e-5)
        lams2, thetas2 = list(lams), list(thetas)
        lams2[level], thetas2[level] = 1e-6, 1e-5
        want = TPIKSolver(n, sizes, level_lams=lams2, level_thetas=thetas2, **kw)
        np.testing.assert_array_equal(built.solve(a, J, xbar), want.solve(a, J, xbar))
        assert built.level_lams == want.level_lams and built.level_thetas == want.level_thetas
    with pytest.raises(ValueError, match="level"):
        built.set_level_regularization(len(sizes), 1e-6, 1e-5)
    with pytest.raises(ValueError, match="level_thetas"):
        built.set_level_regularization(0, 1e-6, 0.0)


def test_compiled_solver_continuity_sweep_matches_reference():
    rng = np.random.default_rng(15)
    R = sum(AM_SIZES)
    J, xbar = rng.standard_normal((R, N)), rng.standard_normal(R)
    a = np.ones(R)
    a[:5] = 0.0
    solver = TPIKSolver(N, AM_SIZES, level_lams=AM_LAMS, level_thetas=AM_THETAS)
    for act in np.linspace(0.0, 1.0, 41):
        a[1] = act  # a joint limit entering
        a[6] = 1.0 - act  # the manipulability task leaving
        ref = reference(_split(a, J, xbar, AM_SIZES, AM_LAMS, AM_THETAS))
        np.testing.assert_allclose(solver.solve(a, J, xbar), ref, atol=1e-10)


def test_reference_backend_of_the_solver_class_matches_the_compiled_one():
    rng = np.random.default_rng(16)
    for t in range(30):
        sizes, n, a, J, xbar, limits, eta, damping, lams, thetas = _random_case(rng, t)
        kw = dict(eta=eta, damping_level=damping, velocity_limits=limits, level_lams=lams,
                  level_thetas=thetas)
        ref = TPIKSolver(n, sizes, backend="reference", **kw).solve(a, J, xbar)
        np.testing.assert_allclose(TPIKSolver(n, sizes, **kw).solve(a, J, xbar), ref,
                                   atol=1e-10 * (1 + np.abs(ref).max()))
    with pytest.raises(ValueError, match="backend"):
        TPIKSolver(N, AM_SIZES, backend="fast")


def test_solve_tpik_names_the_level_with_bad_values_on_the_compiled_path():
    levels = [(np.ones(2), np.ones((2, N)), np.zeros(2)),
              (np.array([0.5, np.nan]), np.ones((2, N)), np.zeros(2))]
    with pytest.raises(ValueError, match="level 1"):
        solve_tpik(levels)
    # the cached solver is still usable afterwards
    levels[1] = (np.array([0.5, 0.5]), np.ones((2, N)), np.zeros(2))
    assert np.isfinite(solve_tpik(levels)).all()


# ---------------------------------------------------------------- per-level eta weights


def test_eta_weights_of_one_are_eq_3_to_the_bit_and_compiled_matches_reference():
    """Every weight 1 is the unweighted recursion bit for bit; any weights: the compiled solver
    equals the numpy reference's weighted sum D (docs/tpik.md section 3)."""
    rng = np.random.default_rng(23)
    for t in range(120):
        sizes, n, a, J, xbar, limits, eta, damping, lams, thetas = _random_case(rng, t)
        kw = dict(eta=eta, damping_level=damping, velocity_limits=limits, level_lams=lams,
                  level_thetas=thetas)
        plain = TPIKSolver(n, sizes, **kw).solve(a, J, xbar)
        ones = TPIKSolver(n, sizes, level_eta_weights=[1.0] * len(sizes), **kw)
        np.testing.assert_array_equal(ones.solve(a, J, xbar), plain)
        w = rng.choice([0.0, 0.1, 0.3, 1.0, 2.0], size=len(sizes))
        fast = TPIKSolver(n, sizes, level_eta_weights=w, **kw).solve(a, J, xbar)
        ref = TPIKSolver(n, sizes, level_eta_weights=w, backend="reference", **kw).solve(
            a, J, xbar)
        err = np.abs(fast - ref).max() / (1.0 + np.abs(ref).max())
        assert err < 1e-10, (t, err)


def test_eta_weight_of_the_only_level_above_scales_eta_by_its_square():
    """With one level above, the level below pays eta w^2 (I - Q)^T (I - Q): the same solve as
    eta w^2 with unit weights (an identity independent of how D is accumulated)."""
    rng = np.random.default_rng(24)
    for backend in BACKENDS:
        for w in (0.0, 0.2, 0.5, 3.0):
            J = rng.standard_normal((4, N))
            a = np.array([0.3, 0.05, 1.0, 0.6])
            xbar = rng.standard_normal(4)
            weighted = TPIKSolver(N, (2, 2), eta=10.0, damping_level=False,
                                  level_eta_weights=[w, 1.0], backend=backend)
            scaled = TPIKSolver(N, (2, 2), eta=10.0 * w * w, damping_level=False,
                                backend=backend)
            np.testing.assert_allclose(weighted.solve(a, J, xbar), scaled.solve(a, J, xbar),
                                       atol=1e-10)


def test_a_small_eta_weight_spreads_a_partly_active_level_s_entry():
    """The joint-limit entry of docs/results/continuity.md in miniature: a one-joint level
    above a tool level whose weak direction (singular value 0.15) runs mostly through that
    joint, and a request along it. The tool twist is the same at activation 0 and 1 for both
    weights (the priority is unchanged; at 1 the joint is held), but with weight 1 the lower
    level gives the direction up within a small activation, with weight 0.2 over a wide range:
    its largest slope is a quarter."""
    rng = np.random.default_rng(26)
    n = 5
    U, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    V, _ = np.linalg.qr(rng.standard_normal((n, n)))
    Jt = U @ np.diag([1.5, 0.9, 0.15]) @ V[:, :3].T
    xt = U[:, 2] * 0.1
    k = int(np.argmax(np.abs(V[:, 2])))
    J = np.vstack([np.eye(n)[k:k + 1], Jt])
    grid = np.linspace(0.0, 1.0, 201)
    twists, joints = {}, {}
    for w in (1.0, 0.2):
        s = TPIKSolver(n, (1, 3), eta=10.0, level_eta_weights=[w, 1.0])
        ys = np.array([s.solve(np.array([a, 1.0, 1.0, 1.0]), J, np.concatenate([[0.0], xt]))
                       for a in grid])
        twists[w], joints[w] = ys @ Jt.T, ys[:, k]
    for end in (0, -1):
        np.testing.assert_allclose(twists[0.2][end], twists[1.0][end], atol=1e-12)
    assert abs(joints[1.0][-1]) < 1e-12 and abs(joints[1.0][0]) > 0.3
    assert np.linalg.norm(twists[1.0][-1]) < 0.1 * np.linalg.norm(xt)  # the direction is lost
    slope = {w: np.linalg.norm(np.diff(t, axis=0), axis=1).max() / (grid[1] - grid[0])
             for w, t in twists.items()}
    assert slope[0.2] < 0.35 * slope[1.0], slope


def test_eta_weight_bad_values_raise():
    with pytest.raises(ValueError, match="level_eta_weights"):
        TPIKSolver(N, (3, 2), level_eta_weights=[1.0])
    with pytest.raises(ValueError, match=r"level_eta_weights\[1\]"):
        TPIKSolver(N, (3, 2), level_eta_weights=[1.0, -0.5])
    with pytest.raises(ValueError, match=r"level_eta_weights\[0\]"):
        TPIKSolver(N, (3, 2), level_eta_weights=[math.nan, 1.0])
    s = TPIKSolver(N, (3, 2))
    with pytest.raises(ValueError, match=r"level_eta_weights\[1\]"):
        s.set_level_regularization(1, 1e-4, 1e-2, eta_weight=math.inf)
    s.set_level_regularization(1, 1e-4, 1e-2, eta_weight=0.5)
    assert s.level_eta_weights == (1.0, 0.5)
