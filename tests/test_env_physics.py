"""Physics of the scene: the firm grasp, the internal wrench, base command frames, collisions."""

import numpy as np
import pytest

import coop_env
from coop_env.transport_env import END_REASONS


def _drive(env, obs, v_world, steps, arm=None):
    """Command every base the same world-frame velocity (rotated into each base frame)."""
    for _ in range(steps):
        acts = {}
        for a in env.agents:
            psi = obs[a][12]
            c, s = np.cos(psi), np.sin(psi)
            act = np.zeros(8)
            act[5] = c * v_world[0] + s * v_world[1]
            act[6] = -s * v_world[0] + c * v_world[1]
            if arm is not None:
                act[:5] = arm(a)
            acts[a] = act
        obs, rew, term, trunc, infos = env.step(acts)
    return obs, infos


def _weld_error(env):
    d, h = env.unwrapped.data, env.unwrapped.scene
    return np.max(np.linalg.norm(d.site_xpos[h.tool_site] - d.site_xpos[h.grasp_site], axis=1))


@pytest.mark.parametrize("n_agents", [2, 3])
def test_consistent_commands_carry_the_object(n_agents):
    env = coop_env.parallel_env("teleop", n_agents=n_agents, max_cycles=1000)
    obs, _ = env.reset(seed=0)
    p0 = obs["youbot_a"][16:19].copy()
    obs, infos = _drive(env, obs, (0.2, 0.1), 200)  # 2 s
    p1 = obs["youbot_a"][16:19]
    # the object followed the bases (first-order lag of 0.05 s costs 0.05 s of travel)
    np.testing.assert_allclose(p1[:2] - p0[:2], [0.2 * 1.95, 0.1 * 1.95], atol=0.02)
    assert _weld_error(env) < 1e-3
    # internal load stays small: each grasp carries its share of the object weight
    weight = env.unwrapped.model.body("object").mass[0] * 9.81
    for info in infos.values():
        assert np.linalg.norm(info["grasp_wrench"][:3]) < weight
    total_fz = sum(info["grasp_wrench"][2] for info in infos.values())
    assert total_fz == pytest.approx(weight, rel=0.1)  # the grasps hold the object up


def test_conflicting_commands_load_grasp_wrench():
    env = coop_env.parallel_env("teleop", max_cycles=1000, wrench_limit=(1e6, 1e6))
    obs, infos0 = env.reset(seed=0)
    f0 = np.linalg.norm(infos0["youbot_a"]["grasp_wrench"][:3])
    for _ in range(20):
        # both bases drive "forward" in their own frames: toward each other (squeeze)
        acts = {a: np.r_[np.zeros(5), 0.3, 0.0, 0.0] for a in env.agents}
        obs, _, _, _, infos = env.step(acts)
    fa = infos["youbot_a"]["grasp_wrench"][:3]
    fb = infos["youbot_b"]["grasp_wrench"][:3]
    assert np.linalg.norm(fa) > 20 * max(f0, 1.0)
    # squeezing: youbot_a (at +y) pushes the object toward -y, youbot_b toward +y, and the
    # internal forces nearly cancel (the object barely accelerates)
    assert fa[1] < -20 and fb[1] > 20
    assert abs(fa[1] + fb[1]) < 0.1 * abs(fa[1])


def test_overload_terminates():
    env = coop_env.parallel_env("teleop", max_cycles=1000)
    env.reset(seed=0)
    for _ in range(200):
        acts = {a: np.r_[np.zeros(5), -0.8, 0.0, 0.0] for a in env.agents}  # pull apart
        _, rew, term, _, infos = env.step(acts)
        if any(term.values()):
            break
    assert all(term.values())
    assert END_REASONS[infos["youbot_a"]["end_reason"]] == "overload"
    assert rew["youbot_a"] < -9


def test_base_command_is_in_the_base_frame():
    env = coop_env.parallel_env("teleop", max_cycles=1000, wrench_limit=(1e6, 1e6))
    obs, _ = env.reset(seed=0)
    # youbot_a faces -y: base-frame +vx is world -y
    acts = {"youbot_a": np.r_[np.zeros(5), 0.1, 0, 0], "youbot_b": np.zeros(8)}
    _, _, _, _, infos = env.step(acts)
    np.testing.assert_allclose(infos["youbot_a"]["base_cmd_world"], [0, -0.1, 0], atol=1e-12)


def test_measured_base_velocity_in_base_frame():
    env = coop_env.parallel_env("teleop", max_cycles=1000)
    obs, _ = env.reset(seed=0)
    obs, _ = _drive(env, obs, (0.1, 0.0), 50)
    # youbot_a has yaw -pi/2: its base y axis is world +x; youbot_b's is world -x. (The finite
    # servo gains let the load on the arms nudge the bases by a few mm/s.)
    np.testing.assert_allclose(obs["youbot_a"][13:16], [0.0, 0.1, 0.0], atol=5e-3)
    np.testing.assert_allclose(obs["youbot_b"][13:16], [0.0, -0.1, 0.0], atol=5e-3)


def test_collision_with_obstacle_terminates_and_clearance_shrinks():
    env = coop_env.parallel_env("obstacle", max_cycles=1000)
    obs, infos = env.reset(seed=0)
    c0 = infos["youbot_b"]["clearance"]
    assert c0 == pytest.approx(2.0 - 0.18 - 0.15)  # default obstacle 2 m ahead of youbot_b
    assert infos["youbot_a"]["clearance"] > c0
    end = None
    for _ in range(1500):
        acts = {}
        for a in env.agents:
            psi = obs[a][12]
            acts[a] = np.r_[np.zeros(5), 0.8 * np.cos(psi), -0.8 * np.sin(psi), 0.0]
        obs, _, term, _, infos = env.step(acts)
        if any(term.values()):
            end = infos
            break
    assert end is not None and END_REASONS[end["youbot_b"]["end_reason"]] == "collision"
    assert end["youbot_b"]["collision"] and not end["youbot_a"]["collision"]
    assert end["youbot_b"]["clearance"] < 0.01


def test_base_noise_makes_base_sloppy_but_seeded():
    def run(noise, seed):
        env = coop_env.parallel_env("teleop", max_cycles=100, base_noise=noise)
        env.reset(seed=seed)
        for _ in range(30):
            obs, *_ = env.step({a: np.zeros(8) for a in env.agents})
        return obs["youbot_a"][10:13]

    quiet = run(0.0, 1)
    np.testing.assert_allclose(run(0.05, 1), run(0.05, 1))
    assert np.linalg.norm(run(0.05, 1) - quiet) > 1e-3


@pytest.mark.parametrize("cmd", [(0.8, 0.8, 2.0), (0.8, 0.0, 0.0), (0.4, -0.3, 1.0)])
def test_base_commands_are_scaled_into_the_mecanum_wheel_budget(cmd):
    """A free YouBot (the reach env) commanded a corner twist moves at the largest multiple of
    it the wheels can turn (|vx| + |vy| + 0.386 |wz| <= 0.8 m/s), direction kept."""
    from coop_env.reach import YouBotReachEnv

    env = YouBotReachEnv(max_cycles=200, terminate_on_success=False)
    obs, _ = env.reset(seed=0)
    ix = env.obs_index["base_vel"]
    v = np.array(cmd)
    for _ in range(60):  # 0.6 s, many base time constants
        obs, *_ = env.step(np.r_[np.zeros(5), v])
    measured = obs[ix]
    need = abs(v[0]) + abs(v[1]) + 0.386 * abs(v[2])
    expected = v * min(1.0, 0.8 / need)
    np.testing.assert_allclose(measured, expected, atol=0.02)


def test_driver_soft_limits_stop_the_arm_inside_the_mechanical_range():
    """With ``arm_limits="driver"`` a joint driven outward stops at the KUKA driver's soft
    limit (within one cycle's travel at full speed) and can be driven back in; with the
    default it goes on to the model's hard stop."""
    from coop_env import robot as rb
    from coop_env.reach import YouBotReachEnv

    lo, hi = rb.ARM_LIMIT_SETS["driver"]
    mech = rb.ARM_JOINT_LIMITS
    for joint, sign in ((1, 1.0), (2, -1.0)):
        ends = {}
        for limits in ("driver", "mechanical"):
            env = YouBotReachEnv(max_cycles=400, terminate_on_success=False, arm_limits=limits)
            obs, _ = env.reset(seed=0)
            ix = env.obs_index["q"]
            act = np.zeros(8)
            act[joint] = sign * np.pi / 2
            for _ in range(250):  # 2.5 s at full speed: more than the joint's whole range
                obs, *_ = env.step(act)
            ends[limits] = obs[ix][joint]
            if limits == "driver":
                soft = hi[joint] if sign > 0 else lo[joint]
                assert abs(ends[limits] - soft) < 0.03
                back = obs[ix][joint]
                for _ in range(10):  # inward is allowed at the limit
                    obs, *_ = env.step(-act)
                assert sign * (back - obs[ix][joint]) > 0.1
        hard = mech[joint][1] if sign > 0 else mech[joint][0]
        assert abs(ends["mechanical"] - hard) < 0.03
        assert sign * (hard - ends["driver"]) > 0.05


def test_arm_limits_must_name_a_set():
    from coop_env.reach import YouBotReachEnv

    with pytest.raises(ValueError, match="arm_limits"):
        coop_env.parallel_env("teleop", arm_limits="soft")
    with pytest.raises(ValueError, match="arm_limits"):
        YouBotReachEnv(arm_limits=None)
