"""The scripted policy's fast path (``fast=True``, the default) against its readable reference
path (``fast=False``): the speed-ups must not change a single number.

A residual-learning model is trained on top of the scripted policy, so the optimized
per-cycle code (compiled observation kernels, the full-rank certificate that skips the SVD of
eq. 9, prepared solver calls, the leaner diagnostics) must give the actions and diagnostics of
the readable code bit for bit, over whole closed-loop runs (any difference would grow along the
trajectory and show up here).
"""

from __future__ import annotations

import numpy as np
import pytest

import coop_env
from controllers import cooperation as coop
from controllers.policy import ScriptedPolicy
from controllers.youbot import (
    obstacles_from_observation,
    obstacles_into,
    quat_to_rotation,
    quat_to_rotation_into,
)

DIAGNOSTICS = ("xdot_ref", "xdot_noncoop", "xdot_coop", "mu", "error_norm",
               "act_manipulability", "act_obstacle", "act_joint_limits", "manipulability",
               "joint_limit_margin", "tool_twist_cmd", "cooperating", "tool_twist_sent", "xhat",
               "tool_velocity_mismatch", "xdot_arm")


def run_both(scenario, policy, cycles, *, n_agents=2, seed=0, env_kw=None, correction=False,
             **policy_kw):
    """Closed loop of the fast and of the reference policy, each on its own env (same seed);
    asserts bitwise equality of actions and diagnostics every cycle. Returns the number of
    cycles in which the agents cooperated (so a test can check it exercised the fusion)."""
    envs = [coop_env.parallel_env(scenario, n_agents=n_agents, max_cycles=cycles + 10,
                                  **(env_kw or {})) for _ in range(2)]
    obs = [e.reset(seed=seed)[0] for e in envs]
    pols = [ScriptedPolicy(e, policy, seed=seed, fast=fast, **policy_kw)
            for e, fast in zip(envs, (True, False), strict=True)]
    for p, o in zip(pols, obs, strict=True):
        p.reset(o, seed=seed)
    cooperating = 0
    for k in range(cycles):
        if correction:
            c = 0.4 * np.sin(0.05 * k + np.arange(n_agents))
            for p in pols:
                p.set_mu_correction(c)
        acts = [p.act(o) for p, o in zip(pols, obs, strict=True)]
        for a in pols[0].agents:
            np.testing.assert_array_equal(acts[0][a], acts[1][a], err_msg=f"cycle {k} {a}")
        d_fast, d_ref = pols[0].diagnostics, pols[1].diagnostics
        for name in DIAGNOSTICS:
            np.testing.assert_array_equal(getattr(d_fast, name), getattr(d_ref, name),
                                          err_msg=f"cycle {k} diagnostics {name}")
        cooperating += int(d_fast.cooperating.all())
        obs = [e.step(a)[0] for e, a in zip(envs, acts, strict=True)]
        assert envs[0].agents and envs[1].agents, "episode ended early: lengthen max_cycles"
    for e in envs:
        e.close()
    return cooperating


def test_fast_path_is_bitwise_the_reference_obstacle_two_agents():
    # past the obstacle's activation band: youbot_b's obstacle task is active in this run
    assert run_both("obstacle", "tpik", 300) > 250


def test_fast_path_is_bitwise_the_reference_teleop_three_agents_lossy_with_correction():
    n = run_both("teleop", "tpik", 200, n_agents=3, seed=3, env_kw={"randomize": True},
                 correction=True, channel_loss=0.2, channel_delay=0.01)
    assert n > 100


@pytest.mark.parametrize("policy", ["noncoop", "centralized", "leader-youbot_b"])
def test_fast_path_is_bitwise_the_reference_other_policies(policy):
    run_both("obstacle", policy, 120)


def test_fast_path_is_bitwise_the_reference_with_squeeze():
    # eq. 20 request: the general cooperative_step path (projection) instead of the full-rank
    # shortcut
    assert run_both("teleop", "tpik", 100, squeeze=0.02) > 80


def jacobian_with_singular_values(g, s):
    U, _ = np.linalg.qr(g.normal(size=(6, 6)))
    V, _ = np.linalg.qr(g.normal(size=(8, 8)))
    S = np.zeros((6, 8))
    S[:, :6] = np.diag(s)
    return U @ S @ V.T


@pytest.mark.parametrize("ratio", [1.0, 1e-2, 1e-5, 1e-7, 1e-8, 1e-9, 1e-10, 1e-13, 0.0])
def test_full_rank_certificate_never_disagrees_with_the_svd(ratio):
    g = np.random.default_rng(7)
    for _ in range(30):
        scale = 10.0 ** g.uniform(-3, 2)
        s = scale * np.sort(g.uniform(0.5, 2.0, 6))[::-1]
        s[-1] = ratio * s[0]
        J = jacobian_with_singular_values(g, s)
        sv = np.linalg.svd(J, compute_uv=False)
        svd_full = sv[0] > coop.RANK_ATOL and np.count_nonzero(sv > coop.RANK_RTOL * sv[0]) == 6
        certified = coop._clearly_full_rank(J)
        if certified:
            assert svd_full, f"certificate passed a rank-deficient J (ratio {ratio})"
        if ratio >= 1e-5:  # comfortably full rank: the SVD must actually be skipped
            assert certified
        if ratio <= 1e-7:  # too close to call with margin: left to the SVD
            assert not certified
        # either way motion_space answers as the SVD does
        H = coop.motion_space(J)
        if svd_full:
            assert H is coop._EYE6
        else:
            assert not np.array_equal(H, np.eye(6))


def test_full_rank_certificate_rejects_zero_and_tiny_jacobians():
    assert not coop._clearly_full_rank(np.zeros((6, 8)))
    assert not coop._clearly_full_rank(1e-13 * np.eye(6, 8))


def test_compiled_observation_helpers_match_the_readable_ones():
    g = np.random.default_rng(3)
    out = np.empty((3, 3))
    for _ in range(50):
        q = g.normal(size=4) * 10.0 ** g.uniform(-3, 3)
        np.testing.assert_array_equal(quat_to_rotation_into(q, out), quat_to_rotation(q))
        rows = np.column_stack([g.normal(size=(3, 3)), g.integers(0, 2, 3).astype(float)])
        eta = g.normal(size=3)
        got = obstacles_into(rows, eta, np.empty((3, 3)))
        np.testing.assert_array_equal(got, obstacles_from_observation(rows, eta))
    for bad in (np.zeros(4), np.array([np.nan, 1.0, 0.0, 0.0])):
        with pytest.raises(ValueError, match="quaternion"):
            quat_to_rotation_into(bad, out)
