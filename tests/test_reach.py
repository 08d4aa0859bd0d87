"""The single-robot reach scenario (coop_env.reach), its scripted TPIK policy
(controllers.reach) and its evaluation (baselines.experiments.evaluate_reach)."""

from __future__ import annotations

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede mujoco's import

import gymnasium
import mujoco
import numpy as np
import pytest

import coop_env  # noqa: F401  (registration)
from baselines.experiments import evaluate_reach
from controllers.youbot import ReachTPIKPolicy, YouBotKinematics, quat_to_rotation
from controllers.youbot.params import JOINT_LOWER, JOINT_UPPER
from coop_env.reach import END_REASONS, TARGET_MIN_MANIPULABILITY, YouBotReachEnv


@pytest.fixture(scope="module")
def env():
    e = YouBotReachEnv()
    yield e
    e.close()


def test_registered_and_spaces():
    e = gymnasium.make("coop_env/YouBotReach-v0", max_obstacles=2)
    obs, info = e.reset(seed=3)
    u = e.unwrapped
    assert obs.shape == e.observation_space.shape == (23 + 8,)
    assert e.action_space.shape == (8,)
    assert u.obs_index["obstacles"] == slice(23, 31)
    assert {"position_error", "attitude_error", "clearance", "collision", "success"} <= set(info)
    e.close()


def test_observation_layout_and_seeding(env):
    obs, _ = env.reset(seed=7)
    ix = env.obs_index
    pos, quat = env.target
    np.testing.assert_allclose(obs[ix["target_pos"]], pos)
    np.testing.assert_allclose(obs[ix["target_quat"]], quat)
    np.testing.assert_allclose(obs[ix["base_pose"]], 0.0, atol=1e-12)
    row = obs[ix["obstacles"]]
    ob = env.obstacles[0]
    np.testing.assert_allclose(row, [ob[0], ob[1], ob[2], 1.0])
    obs2, _ = env.reset(seed=7)
    np.testing.assert_array_equal(obs, obs2)
    obs3, _ = env.reset(seed=8)
    assert not np.allclose(obs3[ix["target_pos"]], obs[ix["target_pos"]])


def test_target_is_reachable_and_feasible(env):
    """The sampled target is the controllers' FK of a configuration inside the limits with
    manipulability above the documented bound (independent kinematic model)."""
    kin = YouBotKinematics()
    rng = np.random.default_rng(0)
    for _ in range(20):
        pos, quat, eta, q = env.sample_target(rng)
        assert np.all(q > JOINT_LOWER) and np.all(q < JOINT_UPPER) and q[2] > 0
        p, R = kin.tool_pose(q, eta)
        np.testing.assert_allclose(p, pos, atol=1e-9)
        np.testing.assert_allclose(R, quat_to_rotation(quat), atol=1e-9)
        assert kin.manipulability(q)[0] >= TARGET_MIN_MANIPULABILITY * (1 - 1e-6)
        assert 0.15 <= pos[2] <= 0.60


def test_obstacle_beside_straight_path(env):
    rng_obs = []
    for seed in range(10):
        env.reset(seed=seed)
        d = env.data
        mujoco.mj_kinematics(env.model, d)
        start = d.site_xpos[env._tool_site, :2]  # arm in the start pose at reset
        goal = env.target[0][:2]
        x, y, r = env.obstacles[0]
        u = (goal - start) / np.linalg.norm(goal - start)
        rel = np.array([x, y]) - start
        lateral = abs(u[0] * rel[1] - u[1] * rel[0]) - r
        along = float(u @ rel) / np.linalg.norm(goal - start)
        rng_obs.append((lateral, along))
        # the arm (thin) passes, the base (0.18 m half width) would not
        assert 0.10 - 1e-9 <= lateral <= 0.15 + 1e-9
        assert 0.35 - 1e-9 <= along <= 0.55 + 1e-9


def test_bad_arguments_and_actions():
    with pytest.raises(ValueError, match="base_noise"):
        YouBotReachEnv(base_noise=-1.0)
    with pytest.raises(ValueError, match="render_mode"):
        YouBotReachEnv(render_mode="human")
    with pytest.raises(ValueError, match="target"):
        YouBotReachEnv(target=([0, 0], [1, 0, 0, 0]))
    # bool("no") is True, and True is the int 1: both were taken unsaid
    for bad in ("no", 0, None):
        with pytest.raises(ValueError, match="terminate_on_success must be a bool"):
            YouBotReachEnv(terminate_on_success=bad)
    with pytest.raises(ValueError, match="max_obstacles must be a positive int, got True"):
        YouBotReachEnv(max_obstacles=True)
    # numpy's isfinite raised a TypeError naming nothing for these
    for kw in ({"control_hz": "100"}, {"position_tolerance": "x"}, {"success_hold": None}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            YouBotReachEnv(**kw)
    for bad in (2.0, (1.0, 2.0, 3.0), ("a", "b")):
        with pytest.raises(ValueError, match="target_distance must be"):
            YouBotReachEnv(target_distance=bad)
    with pytest.raises(ValueError, match="target_distance: only drawn targets use it"):
        YouBotReachEnv(target=([1.8, 0.0, 0.3], [1, 0, 0, 0]), target_distance=(2.0, 2.5))
    e = YouBotReachEnv()
    e.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        e.step(np.zeros(7))
    with pytest.raises(ValueError, match="NaN"):
        e.step(np.full(8, np.nan))
    # numpy's "could not convert string to float" named no action
    with pytest.raises(ValueError, match="action must be real numbers, got 'x'"):
        e.step("x")
    e.step(np.zeros(8))  # still usable
    pol = ReachTPIKPolicy(e.obs_index)
    with pytest.raises(ValueError, match="finite"):
        pol(np.full(27, np.nan))


def test_driving_into_the_obstacle_is_a_collision():
    e = YouBotReachEnv(obstacles=[(0.8, 0.0, 0.15)])
    e.reset(seed=0)
    action = np.zeros(8)
    action[5] = 0.5
    for _ in range(300):
        _, reward, terminated, truncated, info = e.step(action)
        if terminated:
            break
    assert terminated and info["collision"] and END_REASONS[info["end_reason"]] == "collision"
    # the arm reaches 0.55 m ahead of the base: it touches first, the base box is still clear
    assert reward < -9 and 0.0 < info["clearance"] < 0.8 - 0.15 - 0.285


def test_lagging_base_tracks_slower():
    """base_time_constant is the servo's first-order lag: 63 % of a step after tau."""
    speeds = {}
    for tau in (0.05, 0.5):
        e = YouBotReachEnv(base_time_constant=tau, obstacles=[])
        obs, _ = e.reset(seed=0)
        a = np.zeros(8)
        a[5] = 0.4
        for _ in range(int(round(0.5 * 100))):  # 0.5 s
            obs, *_ = e.step(a)
        speeds[tau] = obs[e.obs_index["base_vel"]][0]
    assert speeds[0.05] == pytest.approx(0.4, rel=0.02)
    assert speeds[0.5] == pytest.approx(0.4 * (1 - np.exp(-1)), rel=0.1)


def test_scripted_policy_reaches_targets():
    """Done-when of issue 3 on a small seeded set: success, no collision, joint limits never
    left, manipulability above its threshold (0.003) throughout."""
    out = evaluate_reach.evaluate("tpik", 6, seed=1, progress=False)
    s = out["summary"]
    assert s["success_rate"] >= 5 / 6
    assert s["collisions"] == 0
    assert s["min_joint_margin"] > 0.0 and s["max_joint_limit_activation"] < 1.0
    assert s["manipulability_below_threshold"] == 0
    ok = [e for e in out["episodes"] if e["success"]]
    assert all(e["final_position_error"] < 0.01 and e["final_attitude_error"] < 0.05
               for e in ok)


def test_evaluate_cli_writes_json_and_plot(tmp_path):
    js = tmp_path / "r.json"
    rc = evaluate_reach.main(["--episodes", "1", "--seed", "2", "--json", str(js),
                              "--plots", str(tmp_path / "plots"), "--no-progress",
                              "--no-coordination", "--base-time-constant", "0.1"])
    assert rc == 0
    data = json.loads(js.read_text())
    assert data["config"]["coordination"] is False
    assert data["config"]["base_time_constant"] == 0.1
    ep = data["episodes"][0]
    for k in ("success", "final_position_error", "final_attitude_error", "min_clearance",
              "min_manipulability", "max_joint_limit_activation", "time"):
        assert k in ep
    png = tmp_path / "plots" / "reach_episode_2.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert evaluate_reach.main(["--episodes", "0"]) == 2


def test_rgb_array_render_shows_the_scene():
    e = YouBotReachEnv(render_mode="rgb_array", width=160, height=120)
    e.reset(seed=1)
    try:
        img = e.render()
    except Exception as exc:  # no OpenGL context on this machine
        e.close()
        pytest.skip(f"no OpenGL context: {exc}")
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert img.std() > 10  # not a blank frame
    e.close()
