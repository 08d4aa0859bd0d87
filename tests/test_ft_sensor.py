"""The wrist force/torque sensor option of the environment and the internal-force regulation
that reads it (controllers.cooperation.force): readings against the welds' wrenches, seeded
noise and bias, the paper-exact default without a sensor, and the regulation's effect."""

from __future__ import annotations

import numpy as np
import pytest

import coop_env
from controllers import ControllerConfig, ScriptedPolicy
from controllers.cooperation.force import ForceRegulation, ForceRegulator, internal_forces


def _episode(cycles, ft_sensor=None, gain=None, scenario="obstacle", integral_gain=None):
    env = coop_env.parallel_env(scenario, max_cycles=cycles, ft_sensor=ft_sensor)
    obs, _ = env.reset(seed=0)
    reg = {} if gain is None else {"gain": gain}
    if integral_gain is not None:
        reg["integral_gain"] = integral_gain
    cfg = ControllerConfig(force_regulation=ForceRegulation(**reg))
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


def test_the_integral_term_lowers_the_force_of_the_proportional_law():
    # the paper's obstacle scene with exact sensors: the squeeze that lasts is integrated away
    _, f_p, *_ = _episode(600, ft_sensor=True, integral_gain=0.0)
    _, f_pi, *_ = _episode(600, ft_sensor=True)
    rms = [float(np.sqrt(np.mean(f[100:] ** 2))) for f in (f_p, f_pi)]
    assert rms[1] < 0.8 * rms[0]


def test_regulator_law_deadband_cap_and_rate_limit():
    s = ForceRegulation(gain=0.01, deadband=1.0, max_speed=0.03, rate=1.0, integral_gain=0.0)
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
    settings = ForceRegulation(gain=0.01, deadband=1.0, max_speed=1.0, rate=1e6,
                               integral_gain=0.0)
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


def _closed_loop(settings, cycles=300, f0=6.0, stiffness=300.0):
    """A two-agent loop as the welds close it on an ideal channel: the internal force along x
    is the servos' answer to a constant disagreement (``f0`` N) plus ``stiffness`` N per m/s
    of the agents' requests of the cycle before (eq. 20 projects the difference)."""
    reg = [ForceRegulator(settings, 0.01) for _ in range(2)]
    req = np.zeros((2, 6))
    out = []
    for k in range(cycles):
        f = f0 + stiffness * 0.5 * (req[0, 0] - req[1, 0])
        W = np.zeros((2, 6))
        W[0, 0], W[1, 0] = f, -f
        # each agent's squeeze direction, toward the object's centre between them
        req = np.array([r.update(W, i, 0, k, np.array([-1.0 if i == 0 else 1.0, 0.0, 0.0]))
                        for i, r in enumerate(reg)])
        out.append(f)
    return np.array(out)


def test_the_integral_term_removes_a_lasting_internal_force():
    # the proportional law leaves f0 / (1 + g k) of a lasting disagreement; the integral
    # drives it to the deadband, with no overshoot past the opposite side
    p_only = _closed_loop(ForceRegulation(integral_gain=0.0))
    pi = _closed_loop(ForceRegulation())  # the default: gain 0.002, integral_gain 0.1
    assert p_only[-1] == pytest.approx(1.0 + 5.0 / 1.6, rel=0.05)  # 1 N deadband, gk = 0.6
    assert pi[-1] < 1.05 and pi[-1] > 0.95
    assert np.all(pi > -1.0)


def test_the_integral_grows_once_per_fused_cycle_and_stays_within_the_cap():
    s = ForceRegulation(gain=1e-12, integral_gain=0.5, deadband=1.0, max_speed=0.03, rate=1e6,
                        integral_directions="all")
    reg = ForceRegulator(s, 0.01)
    W = np.zeros((2, 6))
    W[0, 0], W[1, 0] = 3.0, -3.0
    step = 0.5 * 0.01 * 2.0  # gain * dt * the force beyond the deadband
    assert reg.update(W, 0, 0, (7, 7))[0] == pytest.approx(-step, rel=1e-9)
    # the same fused cycle again (nothing new arrived over a lossy link): held, not summed
    assert reg.update(W, 0, 0, (7, 7))[0] == pytest.approx(-step, rel=1e-9)
    assert reg.update(W, 0, 0, (8, 8))[0] == pytest.approx(-2 * step, rel=1e-9)
    W[0, 0], W[1, 0] = 0.5, -0.5  # inside the deadband: the integral holds
    assert reg.update(W, 0, 0, (9, 9))[0] == pytest.approx(-2 * step, rel=1e-9)
    W[0, 0], W[1, 0] = 500.0, -500.0
    for k in range(10, 200):
        v = reg.update(W, 0, 0, (k, k))
    assert np.linalg.norm(reg.integral) == pytest.approx(0.03, rel=1e-12)  # anti-windup
    assert np.linalg.norm(v) == pytest.approx(0.03, rel=1e-12)
    # a peer without a reading: the integral restarts, the request decays at the rate limit
    slow = ForceRegulator(s.replace(rate=1.0), 0.01)
    for k in range(100):
        slow.update(W, 0, 0, k)
    before = slow.request[0]
    after = slow.update(None, 0, 0)[0]
    assert after - before == pytest.approx(0.01, rel=1e-9) and not np.any(slow.integral)
    assert not ForceRegulation(gain=0.0).enabled  # gain 0: off, the integral term too
    # along an axis, the integral keeps only the force's component on it (the squeeze)
    along = ForceRegulator(s.replace(integral_directions="squeeze"), 0.01)
    W = np.zeros((2, 6))
    W[0, :2], W[1, :2] = (3.0, 4.0), (-3.0, -4.0)  # 5 N, 4 N of it across the axis
    along.update(W, 0, 0, 1, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(along.integral, [-0.5 * 0.01 * 0.8 * 3.0, 0.0, 0.0], rtol=1e-12)
    along.update(W, 0, 0, 2, None)  # a grasp over the centre has no squeeze direction: held
    np.testing.assert_allclose(along.integral, [-0.5 * 0.01 * 0.8 * 3.0, 0.0, 0.0], rtol=1e-12)
    with pytest.raises(ValueError, match="integral_directions"):
        ForceRegulation(integral_directions="radial")
    with pytest.raises(ValueError, match="integral_gain"):
        ForceRegulation(integral_gain=float("nan"))


def _teleop_peak(config, cycles=800, n_agents=4):
    env = coop_env.parallel_env("teleop", n_agents=n_agents, ft_sensor=True, max_cycles=cycles)
    obs, _ = env.reset(seed=0)
    pol = ScriptedPolicy(env, "tpik", config=config, seed=0)
    pol.reset(obs, seed=0)
    peak = 0.0
    while env.agents:
        obs, _, _, _, infos = env.step(pol.act(obs))
        peak = max(peak, max(float(infos[a]["internal_force"]) for a in pol.agents))
    env.close()
    return peak


def test_the_shared_damping_ft_profile_is_shared_damping_with_halved_regulation_and_wide_bands():
    import json

    from baselines.experiments.episode import PROFILES, load_named_config

    base = json.loads(PROFILES["shared_damping"].read_text())
    prof = json.loads(PROFILES["shared_damping_ft"].read_text())
    assert prof["force_regulation"] == {"gain": 0.001, "integral_gain": 0.05}
    assert prof["task_params"]["joint_limits"] == {"delta": [0.4] * 5}
    rest = {k: v for k, v in prof.items() if k != "force_regulation"}
    rest["task_params"] = {k: v for k, v in prof["task_params"].items() if k != "joint_limits"}
    assert rest == base
    cfg = load_named_config("shared_damping_ft")
    assert cfg.shared_damping and cfg.force_regulation.gain == 0.001
    # shared damping leaves TPIK 2 only a floor of regularization, so the arms answer a request
    # along their weak directions more stiffly and the default regulation's loop oscillates
    # there (four robots, the paper's teleop profile); the profile's halved gains do not
    oscillating = _teleop_peak(load_named_config("shared_damping"))
    assert oscillating > 15.0
    assert _teleop_peak(cfg) < 5.0
