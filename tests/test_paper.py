"""The paper's two experiments (section 4, Figs. 6 and 8), reproduced on the default scenarios.

Each claim of the paper is asserted on a seeded episode of
``baselines.experiments.episode.run_episode`` (the numbers that ``coop-env evaluate`` reports).
Episodes are shortened where the claim allows: the teleop phase that drives youbot_b toward its
singularity is the first 4.5 s of the default profile; the obstacle episodes run to the goal (~29 s
simulated, ~3 s wall).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("coop_env")

from baselines.experiments.episode import make_env, make_policy, run_episode  # noqa: E402
from baselines.experiments.evaluate import evaluate  # noqa: E402
from coop_env.scenarios import DEFAULT_TELEOP_PROFILE  # noqa: E402

A, B = 0, 1  # youbot_a, youbot_b in possible_agents order


def episode(scenario, policy="tpik", *, cycles=None, seed=0, env_kw=None, **policy_kw):
    env = make_env(scenario, max_cycles=cycles, **(env_kw or {}))
    pol = make_policy(policy, env, **policy_kw)
    metrics, trace = run_episode(env, pol, seed=seed, record_trace=True)
    env.close()
    return metrics, trace


@pytest.fixture(scope="module")
def teleop():
    # the first two segments: hold still, then the pure tilt that lifts b's end (4.5 s)
    return episode("teleop", cycles=450)


@pytest.fixture(scope="module")
def teleop_noncoop():
    return episode("teleop", "noncoop", cycles=450)


@pytest.fixture(scope="module")
def obstacle():
    return episode("obstacle")


def test_teleop_profile_phase_has_no_linear_z():
    """The tilt phase of the default profile asks for a pure rotation: the z the cooperative
    velocity shows below is not the operator's."""
    assert DEFAULT_TELEOP_PROFILE[1][1][:3] == (0.0, 0.0, 0.0)
    assert DEFAULT_TELEOP_PROFILE[1][1][3] != 0.0


def test_teleop_b_nears_singularity_activation_rises_never_reaches_one(teleop):
    m, tr = teleop
    act_b = tr["act_manipulability"][:, B]
    assert act_b.max() > 0.2  # the manipulability task of b activates ...
    assert act_b.max() < 1.0  # ... but never fully: b is kept off the singularity
    assert m["min_manipulability"]["youbot_b"] < 0.5 * tr["manipulability"][0, B]


def test_teleop_fusion_follows_the_agent_in_difficulty(teleop):
    """Fig. 6: while b's tracking error exceeds a's, the cooperative velocity is closer to
    b's non-cooperative velocity than to a's; and the cooperative velocity acquires a linear z
    the (pure-rotation) reference does not have."""
    _, tr = teleop
    e = tr["error_norm"]
    window = e[:, B] > e[:, A] + 5e-3
    assert window.sum() > 50  # half a second at least
    xc, xn = tr["xdot_coop"][window], tr["xdot_noncoop"][window]
    d_a = np.linalg.norm(xc - xn[:, A], axis=1)
    d_b = np.linalg.norm(xc - xn[:, B], axis=1)
    assert np.all(d_b < d_a)
    ref_z = tr["xdot_ref"][window, 2]
    np.testing.assert_array_equal(ref_z, 0.0)
    assert np.abs(tr["xdot_coop"][window, 2]).max() > 0.01


def test_teleop_tpik_agrees_and_loads_grasps_less_than_noncoop(teleop, teleop_noncoop):
    m, tr = teleop
    mn, trn = teleop_noncoop
    mm = tr["tool_velocity_mismatch"]
    # zero up to the regularization: the tilt is the arm's alone, and TPIK 2 of Algorithm 1
    # damps the arm-only tool level (docs/cooperation.md)
    assert np.median(mm) < 0.5 * np.median(trn["tool_velocity_mismatch"])
    assert np.median(mm) < 0.02
    # the internal part proper (each grasp force less its share of the load) and the grasp
    # force itself (load included: ~3 N per grasp carry the bar)
    assert m["internal_force_max_N"] < 0.4 * mn["internal_force_max_N"]
    assert m["grasp_force_max_N"] < mn["grasp_force_max_N"]
    assert not (m["grasp_broken"] or m["collision"] or m["cooperation_stopped"])


def test_obstacle_b_avoids_fusion_follows_b_goal_reached(obstacle):
    """Fig. 8: b's obstacle-avoidance activation rises, its tracking error exceeds a's, the
    cooperative velocity follows b's; nobody collides; the goal is reached."""
    m, tr = obstacle
    assert m["success"] and m["end_reason"] == "goal" and not m["collision"]
    assert tr["act_obstacle"][:, B].max() > 0.5
    assert tr["act_obstacle"][:, A].max() == 0.0
    e = tr["error_norm"]
    assert e[:, B].max() > 0.1 and e[:, B].max() > 5 * e[:, A].max()
    window = e[:, B] > e[:, A] + 0.02
    assert window.sum() > 100
    xc, xn = tr["xdot_coop"][window], tr["xdot_noncoop"][window]
    assert np.all(np.linalg.norm(xc - xn[:, B], axis=1) < np.linalg.norm(xc - xn[:, A], axis=1))
    assert min(m["min_clearance_m"].values()) > 0.05
    assert np.median(tr["tool_velocity_mismatch"]) < 5e-3


def test_obstacle_ensemble_deviates_from_the_obstacle_free_path(obstacle):
    """The same run without the obstacle goes straight; with it the object leaves the line."""
    m, tr = obstacle
    free_m, free_tr = episode("obstacle", env_kw={"obstacles": []})
    assert free_m["success"]
    assert free_m["path_deviation_max_m"] < 0.01
    assert m["path_deviation_max_m"] > 0.03
    # pointwise: at equal x along the path, the lateral offset differs by centimetres
    x_free, y_free = free_tr["object_pos"][:, 0], free_tr["object_pos"][:, 1]
    y_at = np.interp(tr["object_pos"][:, 0], x_free, y_free)
    assert np.abs(tr["object_pos"][:, 1] - y_at).max() > 0.03


def test_obstacle_noncoop_loads_grasps_more_than_tpik(obstacle):
    m, _ = obstacle
    mn, trn = episode("obstacle", "noncoop", cycles=1500)
    assert m["internal_force_max_N"] < 0.4 * mn["internal_force_max_N"]
    assert m["grasp_force_max_N"] < 0.5 * mn["grasp_force_max_N"]
    assert mn["tool_velocity_mismatch_mean"] > 3 * m["tool_velocity_mismatch_mean"]


@pytest.mark.parametrize("scenario", ["teleop", "obstacle"])
def test_three_agents_cooperate(scenario):
    m, tr = episode(scenario, cycles=300, env_kw={"n_agents": 3})
    assert tr["mu"].shape[1] == 3
    assert not (m["collision"] or m["grasp_broken"] or m["cooperation_stopped"])
    assert np.median(tr["tool_velocity_mismatch"]) < 0.02
    mn, _ = episode(scenario, "noncoop", cycles=300, env_kw={"n_agents": 3})
    assert m["internal_force_max_N"] < mn["internal_force_max_N"]


def test_lossy_channel_obstacle_and_timeout_stop_in_evaluate():
    """A lossy, delayed channel still cooperates (the agents use the latest packet); a channel
    that loses everything stops the cooperation at the time-out (reported in the JSON)."""
    res = evaluate("obstacle", "tpik", 1, 0, channel_loss=0.2, channel_delay=0.01,
                   max_cycles=400, progress=False)
    ep = res["episodes"][0]
    assert not ep["cooperation_stopped"] and not ep["collision"]
    assert ep["grasp_force_max_N"] < 30.0
    res = evaluate("obstacle", "tpik", 1, 0, channel_loss=1.0, channel_timeout=0.1,
                   max_cycles=60, progress=False, record_trace=True)
    ep, tr = res["episodes"][0], res["trace"]
    assert ep["cooperation_stopped"] and not ep["success"]
    assert res["summary"]["cooperation_stopped_rate"] == 1.0
    assert not tr["cooperating"].any()  # never heard anyone: waits, then stops
    # zero commands (exactly zero: tests/test_policy.py); only the bases' last coasting shows
    assert np.abs(tr["tool_twist_cmd"][-1]).max() < 0.01
