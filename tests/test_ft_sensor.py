"""The wrist force/torque sensor option of the environment and the internal-force regulation
that reads it (controllers.cooperation.force): readings against the welds' wrenches, seeded
noise and bias, the paper-exact default without a sensor, and the regulation's effect."""

from __future__ import annotations

import numpy as np
import pytest

import coop_env
from controllers import ControllerConfig, ScriptedPolicy
from controllers.cooperation.force import ForceRegulation, ForceRegulator, internal_forces


def _episode(cycles, ft_sensor=None, gain=None, scenario="obstacle"):
    env = coop_env.parallel_env(scenario, max_cycles=cycles, ft_sensor=ft_sensor)
    obs, _ = env.reset(seed=0)
    cfg = ControllerConfig() if gain is None else \
        ControllerConfig(force_regulation=ForceRegulation(gain=gain))
    pol = ScriptedPolicy(env, "tpik", config=cfg, seed=0)
    pol.reset(obs, seed=0)
    acts, forces = [], []
    while env.agents:
        a = pol.act(obs)
        acts.append(np.concatenate([a[k] for k in pol.agents]))
        obs, _, _, _, infos = env.step(a)
        forces.append([infos[k]["internal_force"] for k in pol.agents])
    return np.array(acts), np.array(forces), env, obs, infos


def test_the_layout_has_the_sensor_only_when_asked():
    plain = coop_env.parallel_env("teleop")
    ft = coop_env.parallel_env("teleop", ft_sensor=True)
    assert "wrist_wrench" not in plain.unwrapped.obs_index
    assert ft.unwrapped.obs_index["wrist_wrench"] == slice(plain.unwrapped.obs_dim,
                                                          plain.unwrapped.obs_dim + 6)
    assert ft.observation_space("youbot_a").shape == (plain.unwrapped.obs_dim + 6,)


def test_readings_are_the_welds_wrenches_in_the_tool_frame():
    _, _, env, obs, infos = _episode(30, ft_sensor=True)
    u = env.unwrapped
    d, h = u.data, u.scene
    for i, a in enumerate(u.possible_agents):
        r = obs[a][u.obs_index["wrist_wrench"]]
        R_tool = d.site_xmat[h.tool_site[i]].reshape(3, 3)
        np.testing.assert_allclose(R_tool @ r[:3], infos[a]["grasp_wrench"][:3], atol=1e-9)


def test_noise_and_bias_are_seeded():
    opts = {"noise": (0.5, 0.02), "bias": (1.0, 0.05)}
    runs = []
    for _ in range(2):
        env = coop_env.parallel_env("teleop", ft_sensor=opts, max_cycles=10)
        obs, _ = env.reset(seed=3)
        runs.append(obs["youbot_a"][env.unwrapped.obs_index["wrist_wrench"]])
    np.testing.assert_array_equal(runs[0], runs[1])
    exact = coop_env.parallel_env("teleop", ft_sensor=True, max_cycles=10)
    obs, _ = exact.reset(seed=3)
    assert np.abs(runs[0] - obs["youbot_a"][exact.unwrapped.obs_index["wrist_wrench"]]).max() \
        > 0.05


@pytest.mark.parametrize("bad", [{"noise": 1.0}, {"nois": (1, 1)}, {"bias": (-1, 0)}, "yes"])
def test_bad_sensor_options_are_named(bad):
    with pytest.raises(ValueError, match="ft_sensor"):
        coop_env.parallel_env("teleop", ft_sensor=bad)


def test_without_a_sensor_the_policy_is_the_papers():
    a, _, *_ = _episode(120, ft_sensor=None)  # the default regulation gain, no sensor
    b, _, *_ = _episode(120, ft_sensor=None, gain=0.0)
    np.testing.assert_array_equal(a, b)


def test_the_regulation_lowers_the_internal_force_it_measures():
    _, f_off, *_ = _episode(600, ft_sensor=True, gain=0.0)
    _, f_on, *_ = _episode(600, ft_sensor=True)
    rms = [float(np.sqrt(np.mean(f[100:] ** 2))) for f in (f_off, f_on)]
    assert rms[1] < 0.9 * rms[0]


def test_regulator_law_deadband_cap_and_rate_limit():
    s = ForceRegulation(gain=0.01, deadband=1.0, max_speed=0.03, rate=1.0)
    reg = ForceRegulator(s, 0.01)
    W = np.zeros((2, 6))
    W[0, 0], W[1, 0] = 3.0, -3.0  # 3 N of internal force along x on each
    np.testing.assert_allclose(internal_forces(W)[:, 0], [3.0, -3.0])
    out = [reg.update(W, 0) for _ in range(10)]
    # each step moves at most rate * dt = 0.01 m/s; the target is -0.01 (3 - 1) = -0.02 m/s
    np.testing.assert_allclose(out[0][:3], [-0.01, 0, 0], atol=1e-12)
    np.testing.assert_allclose(out[-1][:3], [-0.02, 0, 0], atol=1e-12)
    W[0, 0], W[1, 0] = 0.5, -0.5  # inside the deadband: back to zero, at the rate limit
    np.testing.assert_allclose(reg.update(W, 0)[:3], [-0.01, 0, 0], atol=1e-12)
    np.testing.assert_allclose(reg.update(W, 0), 0.0, atol=1e-12)
    reg.reset()
    W[0, 0], W[1, 0] = 100.0, -100.0
    for _ in range(20):
        v = reg.update(W, 0)
    assert np.isclose(np.linalg.norm(v), 0.03)  # capped
    with pytest.raises(ValueError, match="gain"):
        ForceRegulation(gain=-1.0)


def test_the_gain_shrinks_with_the_fused_cycles_age():
    # the loop closes through the channel twice (2 a + 1 cycles): the gain safe at a = 0
    # scaled by 3 / (4 a + 3); age_scaling=False keeps the fixed gain at every age
    W = np.zeros((2, 6))
    W[0, 0], W[1, 0] = 3.0, -3.0
    settings = ForceRegulation(gain=0.01, deadband=1.0, max_speed=1.0, rate=1e6)
    for age in (0, 1, 6, 15):
        reg = ForceRegulator(settings, 0.01)
        v = reg.update(W, 0, age)[0]
        assert v == pytest.approx(-0.01 * 2.0 * 3.0 / (4 * age + 3), rel=1e-12)
        fixed = ForceRegulator(settings.replace(age_scaling=False), 0.01)
        assert fixed.update(W, 0, age)[0] == pytest.approx(-0.02, rel=1e-12)
    with pytest.raises(ValueError, match="age"):
        ForceRegulator(settings, 0.01).update(W, 0, -1)
    with pytest.raises(ValueError, match="age_scaling: must be true or false"):
        ForceRegulation(age_scaling="no")
    cfg = ControllerConfig.from_dict({"force_regulation": {"age_scaling": False}})
    assert cfg.force_regulation.age_scaling is False and cfg.force_regulation.gain == 0.002
