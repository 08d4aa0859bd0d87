"""Residual mu-learning environments and the deployed residual policy (baselines.rl.residual)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import record_episode, record_inner_cycles

import coop_env  # noqa: F401  (registers the ids)
from baselines.rl import residual as res
from controllers import ScriptedPolicy
from coop_env.transport_env import END_REASONS, CoopTransportEnv

th.set_num_threads(1)

SHORT = 300  # control cycles per test episode (3 s): keeps every test fast


def _run_scripted(seed, *, max_cycles=SHORT, conditions=None, policy=None, **env_kw):
    """Drive a CoopTransportEnv with a policy; record every cycle's actions and observations."""
    par = CoopTransportEnv("obstacle", randomize=True, max_cycles=max_cycles, **env_kw)
    if conditions is not None:
        res.apply_conditions(par, conditions)
    pol = ScriptedPolicy(par, "tpik") if policy is None else policy(par)
    return record_episode(par, pol, seed)


def _record_learning_env(env: res.MuResidualEnv, scenario_seed: int, action_fn):
    """Run the learning env for one episode, recording every inner control cycle."""
    acts, observations = record_inner_cycles(env, env.agents)
    obs, info = env.reset(options={"scenario_seed": scenario_seed})
    observations.append(np.stack([env._obs[k] for k in env.agents]))
    feats, done, last = [obs], False, info
    while not done:
        obs, _, term, trunc, last = env.step(action_fn(obs))
        feats.append(obs)
        done = term or trunc
    return np.array(acts), np.array(observations), np.array(feats), last


@pytest.mark.parametrize("imperfect", [False, True])
def test_zero_action_reproduces_the_scripted_policy_cycle_by_cycle(imperfect):
    """Every cycle's actions and observations, bit for bit; with imperfections over the whole
    episode (to its end at the goal or the learning env's length limit)."""
    seed = 6  # an even (training) scenario seed
    imp = res.DEFAULT_IMPERFECTIONS if imperfect else None
    cycles = res.DEFAULT_MAX_CYCLES["obstacle"] if imperfect else SHORT
    env = res.MuResidualEnv("obstacle", hold=5, imperfections=imp, max_cycles=cycles)
    acts, obs, _, last = _record_learning_env(env, seed, lambda o: np.zeros(2, np.float32))
    cond = res.episode_conditions(seed, imp)
    ref_acts, ref_obs, ref_infos = _run_scripted(seed, conditions=cond, max_cycles=cycles)
    assert acts.shape == ref_acts.shape and acts.shape[1:] == (2, 8)
    np.testing.assert_array_equal(acts, ref_acts)
    np.testing.assert_array_equal(obs, ref_obs)
    assert last["cycles"] == len(ref_acts) and "is_success" in last
    assert last["end_reason"] == ref_infos["youbot_a"]["end_reason"]
    if not imperfect:
        assert last["cycles"] == SHORT
    else:
        assert last["is_success"] == (END_REASONS[last["end_reason"]] == "goal")
        assert cond["base_time_constant"] != 0.05 and cond["base_noise"] > 0
        nominal_acts, _, _ = _run_scripted(seed)
        assert not np.array_equal(nominal_acts, ref_acts)  # the imperfections act


def test_correction_scales_the_rule_weights_by_exp_beta_a():
    beta = 0.7
    env = res.MuResidualEnv("obstacle", beta=beta, imperfections=None, max_cycles=SHORT)
    env.reset(options={"scenario_seed": 2})
    a = np.array([0.5, -1.0], np.float32)
    for _ in range(3):
        _, _, _, _, info = env.step(a)
        d = env.policy.diagnostics
        rule = env.policy.mu0 + d.error_norm
        np.testing.assert_allclose(info["mu"], rule * np.exp(beta * a.astype(np.float64)),
                                   rtol=1e-12)
    # out-of-range actions are clipped to [-1, 1]
    env.step(np.array([5.0, -5.0], np.float32))
    d = env.policy.diagnostics
    np.testing.assert_allclose(d.mu, (env.policy.mu0 + d.error_norm) * np.exp([beta, -beta]),
                               rtol=1e-12)


def test_a_correction_changes_the_trajectory():
    env = res.MuResidualEnv("obstacle", imperfections=None, max_cycles=SHORT)
    zero, _, _, _ = _record_learning_env(env, 4, lambda o: np.zeros(2, np.float32))
    env2 = res.MuResidualEnv("obstacle", imperfections=None, max_cycles=SHORT)
    tilted, _, _, _ = _record_learning_env(env2, 4, lambda o: np.array([1, -1], np.float32))
    assert np.abs(zero - tilted).max() > 1e-6


@pytest.mark.parametrize("env_id", ["coop_env/MuResidual-Obstacle-v0",
                                    "coop_env/MuResidual-Teleop-v0"])
def test_check_env_passes(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(env_id, max_cycles=50)
    check_env(env.unwrapped, warn=True, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert env.action_space.shape == (2,)
    assert len(env.unwrapped.feature_names) == obs.shape[0] == 27


def test_seed_splits_are_disjoint_by_construction():
    train = res.MuResidualEnv("obstacle", seed_split="train", max_cycles=5)
    ev = res.MuResidualEnv("obstacle", seed_split="eval", max_cycles=5)
    train.reset(seed=3)
    ev.reset(seed=3)
    tr_seeds, ev_seeds = [train.scenario_seed], [ev.scenario_seed]
    for _ in range(15):
        tr_seeds.append(train.reset()[1]["scenario_seed"])
        ev_seeds.append(ev.reset()[1]["scenario_seed"])
    held = res.heldout_seeds(50)
    assert all(s % 2 == 0 for s in tr_seeds)
    assert all(s % 2 == 1 and s >= 2 * res.HELDOUT_BLOCK + 1 for s in ev_seeds)
    assert all(s % 2 == 1 and s < 2 * res.HELDOUT_BLOCK for s in held)
    assert not set(res.train_seeds(100)) & set(held)
    assert len(set(tr_seeds)) == len(tr_seeds)
    # reproducible from the reset seed
    again = res.MuResidualEnv("obstacle", seed_split="train", max_cycles=5)
    again.reset(seed=3)
    assert again.scenario_seed == tr_seeds[0]
    with pytest.raises(ValueError, match="scenario_seed"):
        train.reset(options={"scenario_seed": 3})
    with pytest.raises(ValueError, match="scenario_seed"):
        ev.reset(options={"scenario_seed": 4})
    with pytest.raises(ValueError, match="n, start"):
        res.heldout_seeds(10, start=res.HELDOUT_BLOCK - 5)


def test_conditions_are_deterministic_and_in_range():
    a = res.episode_conditions(11)
    assert a == res.episode_conditions(11) and a != res.episode_conditions(13)
    lo, hi = res.DEFAULT_IMPERFECTIONS["base_time_constant"]
    assert lo <= a["base_time_constant"] <= hi
    assert res.episode_conditions(11, None) == res.NOMINAL_CONDITIONS
    with pytest.raises(ValueError, match="imperfections"):
        res.episode_conditions(1, {"base_time_constant": (0.0, 0.1)})
    with pytest.raises(ValueError, match="unknown keys"):
        res.episode_conditions(1, {"wheel_slip": (0.0, 0.1)})


def test_failure_ends_the_episode_with_the_penalty_and_no_success():
    from coop_env.scene import default_layout

    bases, _ = default_layout(2)
    x, y = bases[1, :2]  # youbot_b's base: an obstacle right in front of it
    env = res.MuResidualEnv("obstacle", randomize=False, imperfections=None,
                            obstacles=[(x + 0.25, y, 0.1)], max_cycles=SHORT)
    env.reset(seed=0)
    done, info = False, {}
    while not done:
        _, r, term, trunc, info = env.step(np.zeros(2, np.float32))
        done = term or trunc
    assert term and END_REASONS[info["end_reason"]] == "collision"
    assert info["is_success"] is False
    assert info["reward_failure"] == -res.DEFAULT_REWARD_WEIGHTS["failure"]
    assert r == pytest.approx(sum(v for k, v in info.items() if k.startswith("reward_")))
    with pytest.raises(ValueError, match="after the episode ended"):
        env.step(np.zeros(2, np.float32))


def test_reward_terms_and_observation_are_finite_and_documented():
    env = res.MuResidualEnv("obstacle", max_cycles=SHORT)
    obs, _ = env.reset(seed=0)
    a = np.array([0.3, -0.2], np.float32)
    _, r, _, _, info = env.step(a)
    terms = {k[len("reward_"):] for k in info if k.startswith("reward_")}
    assert terms == set(res.DEFAULT_REWARD_WEIGHTS) | {"correction_change"}
    assert info["reward_correction"] == pytest.approx(-0.05 * np.mean(a**2), rel=1e-6)
    assert info["reward_correction_change"] == pytest.approx(
        -0.05 * np.mean(a**2), rel=1e-6)
    assert np.isfinite(r)
    obs2, _, _, _, info = env.step(a)
    names = env.feature_names
    np.testing.assert_allclose(obs2[names.index("youbot_a/last_action")], 0.3, rtol=1e-6)
    assert info["reward_correction_change"] == 0.0
    assert np.all(np.abs(obs2) <= res.OBS_BOUND) and np.isfinite(obs2).all()


@pytest.mark.parametrize("bad, match", [
    (np.array([np.nan, 0.0]), "NaN"), (np.zeros(3), "shape"), ("x", "action"),
])
def test_bad_actions_raise(bad, match):
    env = res.MuResidualEnv("obstacle", max_cycles=20)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(bad)


def test_a_fixed_robot_is_the_nominal_one_and_refused_where_the_episodes_draw_it():
    """``base_time_constant`` / ``base_noise`` given to the env were replaced, unsaid, by every
    episode's conditions: the drawn imperfections, or the nominal 0.05 s and no noise."""
    with pytest.raises(ValueError, match="base_time_constant: imperfections draws them per "
                                         "episode.*imperfections=None plays a fixed robot"):
        res.MuResidualEnv("obstacle", max_cycles=10, base_time_constant=0.2)
    env = res.MuResidualEnv("obstacle", max_cycles=10, imperfections=None,
                            base_time_constant=0.2, base_noise=0.01)
    _, info = env.reset(seed=0)
    assert env.conditions == {"base_time_constant": 0.2, "base_noise": 0.01}
    assert info["base_time_constant"] == 0.2 and info["base_noise"] == 0.01
    assert env.par.base_noise == 0.01
    ref = CoopTransportEnv("obstacle", base_time_constant=0.2)  # the servo gains of 0.2 s
    np.testing.assert_array_equal(env.par.model.actuator_gainprm, ref.model.actuator_gainprm)


def test_policy_kwargs_that_the_envs_own_arguments_set_are_refused():
    """The env's channel_* (and mu0, when given) replaced these, unsaid."""
    with pytest.raises(ValueError, match="policy_kwargs: channel_loss: set by the env's own"):
        res.MuResidualEnv("obstacle", max_cycles=10, policy_kwargs={"channel_loss": 0.5})
    with pytest.raises(ValueError, match="policy_kwargs: mu0: set by the env's own"):
        res.MuResidualEnv("obstacle", max_cycles=10, mu0=0.02, policy_kwargs={"mu0": 0.05})
    env = res.MuResidualEnv("obstacle", max_cycles=10, policy_kwargs={"mu0": 0.05})
    assert env.policy.mu0 == 0.05  # no env argument: taken


def test_step_before_the_first_reset_says_so():
    # it said "after the episode ended" of an env that had not begun one
    env = res.MuResidualEnv("obstacle", max_cycles=20)
    with pytest.raises(ValueError, match=r"before reset\(\)"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    env.step(np.zeros(2))  # usable once reset


def test_every_action_of_the_space_steps_at_the_largest_beta():
    """A beta the env took made valid actions overflow (or underflow) exp(beta a) mid-step:
    "exp(c) overflows or underflows the weights mu" at a = -1 with beta = 1000."""
    env = res.MuResidualEnv("obstacle", max_cycles=30, beta=res.MAX_BETA, imperfections=None)
    env.reset(seed=0)
    for a in ([-1.0, -1.0], [1.0, -1.0], [1.0, 1.0]):
        obs, reward, *_ = env.step(np.array(a))
        assert np.isfinite(obs).all() and np.isfinite(reward)
    with pytest.raises(ValueError, match=r"beta: must be a number in \[0, 100\], got 1000"):
        res.MuResidualEnv("obstacle", beta=1000)


@pytest.mark.parametrize("kw, match", [
    ({"hold": 0}, "hold"), ({"beta": float("nan")}, "beta"), ({"seed_split": "test"}, "split"),
    ({"beta": 1e3}, "beta"), ({"beta": True}, "beta"),
    # strings were parsed, a number or None a bare AttributeError / TypeError
    ({"mu0": "0.01"}, "mu0: must be a number"), ({"channel_delay": None}, "channel_delay"),
    ({"reward_weights": {"progress": "1"}}, r"reward_weights\['progress'\]: must be a number"),
    ({"reward_weights": 5}, "reward_weights: expected a dict"),
    ({"policy_kwargs": 5}, "policy_kwargs: expected a dict"),
    ({"reward_weights": {"speed": 1.0}}, "reward_weights"),
    # the scripted controllers' own need, on a scene without the cylinder; with it, the env
    # refuses first (its cylinder would have no observation row)
    ({"max_obstacles": 0, "obstacles": []}, "max_obstacles >= 1"),
    ({"max_obstacles": 0}, "max_obstacles=0: the obstacle scenario's cylinder"),
])
def test_bad_arguments_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        res.MuResidualEnv("obstacle", **kw)


def test_residual_zero_policy_gives_exactly_the_tpik_trajectory():
    seed = res.heldout_seeds(1, start=3)[0]
    ref_acts, ref_obs, _ = _run_scripted(seed)
    acts, obs, _ = _run_scripted(seed, policy=lambda par: res.make_residual_policy("zero", par))
    np.testing.assert_array_equal(acts, ref_acts)
    np.testing.assert_array_equal(obs, ref_obs)


class _LinearModel:
    """A deterministic 'trained model' with non-zero corrections (tanh of a fixed map)."""

    def __init__(self, dim: int, n: int) -> None:
        g = np.random.default_rng(0)
        self.W = 0.5 * g.standard_normal((n, dim)).astype(np.float32)
        self.observation_space = gym.spaces.Box(-10, 10, (dim,), np.float32)

    def predict(self, obs, deterministic=True):
        return np.tanh(self.W @ obs).astype(np.float32), None


def test_deployed_policy_reproduces_the_learning_env_with_a_nonzero_model():
    seed = 8
    env = res.MuResidualEnv("obstacle", hold=4, beta=0.8, imperfections=None, max_cycles=SHORT)
    model = _LinearModel(env.observation_space.shape[0], 2)
    acts, obs, _, _ = _record_learning_env(env, seed, lambda o: model.predict(o)[0])
    ref_acts, ref_obs, _ = _run_scripted(
        seed, policy=lambda par: res.ResidualPolicy(model, par, hold=4, beta=0.8))
    np.testing.assert_array_equal(acts, ref_acts)
    np.testing.assert_array_equal(obs, ref_obs)
    zero_acts, _, _ = _run_scripted(seed)
    assert np.abs(zero_acts - ref_acts).max() > 1e-6


def test_train_save_reload_evaluate_and_resume(tmp_path):
    from baselines.rl import train as train_mod

    env_kwargs = json.dumps({"max_cycles": 100, "imperfections": None})
    common = ["--env", "coop_env/MuResidual-Obstacle-v0", "--algo", "sac", "--n-envs", "1",
              "--net-arch", "16", "16", "--batch-size", "32", "--learning-starts", "20",
              "--buffer-size", "2000", "--eval-freq", "0", "--no-progress",
              "--env-kwargs", env_kwargs, "--beta", "0.5", "--initial-std", "0.3"]
    out = tmp_path / "run"
    assert train_mod.main([*common, "--timesteps", "80", "--checkpoint-freq", "40",
                           "--out", str(out)]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["num_timesteps"] == 80 and cfg["env_steps_per_s"] > 0
    ckpt = out / "checkpoints" / "model_40_steps.zip"
    assert ckpt.exists()

    # reload through the evaluate path: hold/beta come from config.json
    par = CoopTransportEnv("obstacle", randomize=True, max_cycles=100)
    pol = res.make_residual_policy(out / "model.zip", par)
    assert pol.beta == 0.5 and pol.hold == 5
    # the deployed policy reproduces the learning env driven by the same model
    env = res.MuResidualEnv("obstacle", beta=0.5, imperfections=None, max_cycles=100)
    acts, _, _, _ = _record_learning_env(
        env, 10, lambda o: pol.model.predict(o, deterministic=True)[0])
    ref_acts, _, _ = _run_scripted(
        10, max_cycles=100, policy=lambda p: res.make_residual_policy(out, p))
    np.testing.assert_array_equal(acts, ref_acts)
    assert np.abs(pol.model.predict(np.ones(27, np.float32), deterministic=True)[0]).max() > 0
    # the committed-model layout: baselines/pretrained/NAME.zip beside NAME.json (config)
    pre = tmp_path / "pretrained"
    pre.mkdir()
    (pre / "mu.zip").write_bytes((out / "model.zip").read_bytes())
    (pre / "mu.json").write_text((out / "config.json").read_text())
    pol2 = res.make_residual_policy(pre / "mu.zip", par)
    assert pol2.beta == 0.5
    feat = np.linspace(-1, 1, 27).astype(np.float32)
    np.testing.assert_array_equal(pol2.model.predict(feat, deterministic=True)[0],
                                  pol.model.predict(feat, deterministic=True)[0])
    from baselines.experiments.evaluate import evaluate

    ev = evaluate("obstacle", f"residual:{out / 'model.zip'}", episodes=1, seed=11,
                  randomize=True, max_cycles=100, progress=False)
    assert ev["episodes"][0]["cycles"] == 100 and ev["summary"]["success_rate"] == 0.0

    # resume from the checkpoint continues the counter to the new total
    out2 = tmp_path / "resumed"
    assert train_mod.main([*common, "--timesteps", "120", "--checkpoint-freq", "0",
                           "--resume", str(ckpt), "--out", str(out2)]) == 0
    cfg2 = json.loads((out2 / "config.json").read_text())
    assert cfg2["start_timesteps"] == 40 and cfg2["num_timesteps"] == 120


def test_evaluate_residual_zero_gives_exactly_the_tpik_results():
    from baselines.experiments.evaluate import evaluate

    kw = dict(episodes=2, seed=res.heldout_seeds(1, start=7)[0], randomize=True, max_cycles=200,
              progress=False)
    tpik = evaluate("obstacle", "tpik", **kw)
    zero = evaluate("obstacle", "residual:zero", **kw)
    assert zero["episodes"] == tpik["episodes"]
    assert zero["summary"] == tpik["summary"]


def test_make_residual_policy_rejects_a_missing_model_and_a_wrong_observation_size(tmp_path):
    par = CoopTransportEnv("obstacle", max_cycles=10)
    with pytest.raises(ValueError, match="no model"):
        res.make_residual_policy(tmp_path / "nothing.zip", par)
    with pytest.raises(ValueError, match="observation shape"):
        res.ResidualPolicy(_LinearModel(30, 2), par)
    with pytest.raises(ValueError, match="hold"):
        res.make_residual_policy("zero", par, hold=0)


@pytest.mark.parametrize("bad", [2.5, "4", True, None, -2])
def test_scenario_seed_option_must_be_a_whole_number(bad):
    """``options["scenario_seed"]`` went through int(): 2.5 played scene 2, "4" scene 4 and
    True scene 1, silently; both learning envs now refuse what is not a whole number >= 0."""
    from baselines.rl import mu_correction as muc

    env = res.MuResidualEnv("teleop", seed_split="train", max_cycles=5)
    par = muc.MuCorrectionEnv("teleop", seed_split="train", max_cycles=5)
    for e in (env, par):
        with pytest.raises(ValueError, match="scenario_seed"):
            e.reset(options={"scenario_seed": bad})
    assert env.reset(options={"scenario_seed": 4.0})[1]["scenario_seed"] == 4
    assert par.reset(options={"scenario_seed": np.int64(6)})[1]["youbot_a"]["scenario_seed"] == 6
