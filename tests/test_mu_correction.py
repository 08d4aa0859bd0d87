"""Decentralized learned mu correction (baselines.rl.mu_correction), its training presets."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pettingzoo
import pytest
import torch as th
from conftest import record_episode, record_inner_cycles

import coop_env  # noqa: F401  (registers the ids)
from baselines.rl import mu_correction as muc
from baselines.rl import residual as res
from baselines.tune.scenes import hard_conditions
from controllers import ScriptedPolicy
from coop_env.transport_env import CoopTransportEnv

th.set_num_threads(1)

SHORT = 300  # control cycles per test episode
PRETRAINED = Path(__file__).resolve().parents[1] / "baselines" / "pretrained"


def _scripted_run(seed, cond, *, max_cycles=SHORT, policy=None):
    """The rule (or ``policy(par)``) on one hard scene, every cycle's commands and observations:
    the conditions applied as ``coop-env tune`` does (a policy built with the channel)."""
    par = CoopTransportEnv("obstacle", randomize=True, max_cycles=max_cycles)
    res.apply_conditions(par, cond)
    channel = {k: cond[k] for k in ("channel_loss", "channel_delay", "channel_jitter")}
    pol = (ScriptedPolicy(par, "tpik", seed=seed, **channel) if policy is None
           else policy(par, channel))
    acts, observations, _ = record_episode(par, pol, seed)
    return acts, observations


def _env_run(env, scenario_seed, action_fn):
    """The learning env over one episode; every inner cycle's commands and observations."""
    acts, observations = record_inner_cycles(env, env.possible_agents)
    obs, _ = env.reset(options={"scenario_seed": scenario_seed})
    observations.append(np.stack([env._obs[k] for k in env.possible_agents]))
    feats, infos = [obs], None
    while env.agents:
        obs, _, _, _, infos = env.step(action_fn(obs))
        feats.append(obs)
    return np.array(acts), np.array(observations), feats, infos


def test_zero_correction_is_the_scripted_rule_cycle_by_cycle_on_a_hard_scene():
    seed = 10  # even: a training scene
    env = muc.MuCorrectionEnv("obstacle", max_cycles=SHORT)
    acts, obs, feats, infos = _env_run(env, seed, lambda o: {a: np.zeros(1, np.float32)
                                                            for a in o})
    cond = hard_conditions(seed)
    assert env.conditions == cond and cond["channel_loss"] > 0 and cond["channel_delay"] > 0
    ref_acts, ref_obs = _scripted_run(seed, cond)
    assert acts.shape == ref_acts.shape == (SHORT, 2, 8)
    np.testing.assert_array_equal(acts, ref_acts)
    np.testing.assert_array_equal(obs, ref_obs)
    info = infos["youbot_a"]
    assert info["cycles"] == SHORT and info["channel_loss"] == cond["channel_loss"]
    # the features are those of each agent: finite, bounded, different per agent
    f = np.array([[o[a] for a in env.possible_agents] for o in feats])
    assert f.shape == (SHORT // 5 + 1, 2, muc.N_FEATURES) and f.dtype == np.float32
    assert np.isfinite(f).all() and np.abs(f).max() <= res.OBS_BOUND
    assert not np.array_equal(f[-1, 0], f[-1, 1])
    names = list(muc.FEATURE_NAMES)
    assert f[5:, :, names.index("fusion_age")].max() > 0  # the channel's delay is seen


class _LinearModel:
    """A deterministic stand-in for a trained model: tanh of a fixed map, batched."""

    def __init__(self) -> None:
        import gymnasium as gym

        g = np.random.default_rng(0)
        self.W = 0.5 * g.standard_normal((1, muc.N_FEATURES)).astype(np.float32)
        self.observation_space = gym.spaces.Box(-10, 10, (muc.N_FEATURES,), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (1,), np.float32)
        self.calls = 0

    def predict(self, obs, deterministic=True):
        self.calls += 1
        return np.tanh(np.asarray(obs) @ self.W.T).astype(np.float32), None


def test_deployed_policy_is_the_learning_env_with_a_nonzero_model():
    seed = 12
    model = _LinearModel()
    env = muc.MuCorrectionEnv("obstacle", hold=4, beta=0.8, max_cycles=SHORT)
    acts, obs, _, infos = _env_run(
        env, seed, lambda o: dict(zip(env.possible_agents, model.predict(
            np.stack([o[a] for a in env.possible_agents]))[0], strict=True)))
    assert infos["youbot_a"]["correction"] != 0.0
    cond = hard_conditions(seed)
    deployed, made = _LinearModel(), []

    def policy(par, ch):
        made.append(muc.MuCorrectionPolicy(deployed, par, hold=4, beta=0.8, seed=seed, **ch))
        return made[0]

    ref_acts, ref_obs = _scripted_run(seed, cond, policy=policy)
    np.testing.assert_array_equal(acts, ref_acts)
    np.testing.assert_array_equal(obs, ref_obs)
    assert deployed.calls == SHORT // 4  # one batched call per learner step for both agents
    # the weights are the rule's times exp(beta a_i), a_i each agent's own (the correction
    # changes the commands only once the agents' own twists differ: near the obstacle)
    pol = made[0]
    d = pol.diagnostics
    a = pol.last_action
    assert a[0] != a[1]
    np.testing.assert_allclose(d.mu, (pol.inner.mu0 + d.error_norm) * np.exp(0.8 * a),
                               rtol=1e-12)


def test_common_mode_has_no_effect_on_the_commands():
    """Equal corrections of both agents change no weight ratio: the same fusion (up to
    rounding), as the module docstring says."""
    seed = 14
    env = muc.MuCorrectionEnv("obstacle", conditions="nominal", max_cycles=100)
    zero, _, _, _ = _env_run(env, seed, lambda o: {a: np.zeros(1, np.float32) for a in o})
    env2 = muc.MuCorrectionEnv("obstacle", conditions="nominal", max_cycles=100)
    common, _, _, info = _env_run(env2, seed, lambda o: {a: np.full(1, 0.7, np.float32)
                                                         for a in o})
    np.testing.assert_allclose(common, zero, rtol=0, atol=1e-9)
    i = info["youbot_a"]
    assert i["reward_correction"] == 0.0 and i["reward_correction_change"] == 0.0
    assert i["reward_correction_common"] == pytest.approx(-0.05 * 0.7**2, rel=1e-6)


def test_parallel_api_and_registry():
    from pettingzoo.test import parallel_api_test

    for scenario in ("Obstacle", "Teleop"):
        env = pettingzoo.make("parallel", f"coop_env/MuCorrection-{scenario}-v0", max_cycles=60)
        assert isinstance(env, muc.MuCorrectionEnv)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            parallel_api_test(env, num_cycles=15)
    aec = pettingzoo.make("aec", "coop_env/MuCorrection-Obstacle-v0", max_cycles=10)
    aec.reset(seed=1)
    assert aec.agents == ["youbot_a", "youbot_b"]
    o = aec.observe("youbot_a")
    assert o.shape == (muc.N_FEATURES,) and o.dtype == np.float32
    # the spaces by agent, as the transport env has them; an unknown agent is named
    par = aec.unwrapped
    assert par.observation_spaces["youbot_b"] is par.observation_space("youbot_b")
    assert par.action_spaces["youbot_a"] is par.action_space("youbot_a")
    with pytest.raises(KeyError, match="unknown agent 'youbot_z'"):
        par.observation_space("youbot_z")
    with pytest.raises(KeyError, match="unknown agent 'youbot_z'"):
        par.action_space("youbot_z")


def test_pettingzoos_module_checker_finds_the_constructors():
    """``max_cycles_test(mod)`` calls ``mod.env`` and ``mod.parallel_env`` (the module had no
    ``env``); it counts learner steps, and ``max_cycles`` control cycles, hence ``hold=1``.
    The module itself cannot be handed over: its constructors' default ``hold=5`` ends a
    4-cycle episode at the first learner step, and the checker passes ``max_cycles`` alone."""
    import functools
    import types

    from pettingzoo.test import max_cycles_test

    # the module-level env builds the AEC form of the parallel env: same agents, spaces and
    # first observations
    kw = {"hold": 1, "conditions": "nominal", "max_cycles": 20}
    aec, par = muc.env(**kw), muc.parallel_env(**kw)
    assert isinstance(aec, pettingzoo.AECEnv) and isinstance(aec.unwrapped, muc.MuCorrectionEnv)
    assert aec.possible_agents == par.possible_agents == ["youbot_a", "youbot_b"]
    for a in par.possible_agents:
        assert aec.observation_space(a) == par.observation_space(a)
        assert aec.action_space(a) == par.action_space(a)
    aec.reset(seed=3)
    obs, _ = par.reset(seed=3)
    for a in par.possible_agents:
        np.testing.assert_array_equal(aec.observe(a), obs[a])
    aec.close()
    par.close()
    max_cycles_test(types.SimpleNamespace(
        env=functools.partial(muc.env, hold=1, conditions="nominal"),
        parallel_env=functools.partial(muc.parallel_env, hold=1, conditions="nominal")))


def test_seeded_determinism_and_seed_splits():
    def rollout(split, seed):
        env = muc.MuCorrectionEnv("obstacle", seed_split=split, max_cycles=40)
        obs, info = env.reset(seed=seed)
        out = [obs["youbot_a"]]
        g = np.random.default_rng(0)
        while env.agents:
            obs, r, *_ = env.step({a: g.uniform(-1, 1, 1) for a in env.agents})
            out.append(obs["youbot_b"])
        return env.scenario_seed, np.array(out), r

    s1, o1, r1 = rollout("train", 5)
    s2, o2, r2 = rollout("train", 5)
    assert s1 == s2 and s1 % 2 == 0
    np.testing.assert_array_equal(o1, o2)
    assert r1 == r2
    s3, _, _ = rollout("eval", 5)
    assert s3 % 2 == 1 and s3 > 2 * res.HELDOUT_BLOCK
    env = muc.MuCorrectionEnv("obstacle", max_cycles=10)
    with pytest.raises(ValueError, match="scenario_seed"):
        env.reset(options={"scenario_seed": 3})  # odd: not a training scene
    # a bad seed is named (was numpy's "expected non-negative integer", or SeedSequence's
    # TypeError for 3.0); numpy integers stay taken
    for bad in (-1, 3.0, "3"):
        with pytest.raises(ValueError, match=f"seed must be an int >= 0, got {bad!r}"):
            env.reset(seed=bad)
    a, _ = env.reset(seed=np.int64(4))
    b, _ = env.reset(seed=4)
    np.testing.assert_array_equal(a["youbot_a"], b["youbot_a"])


@pytest.mark.parametrize("actions, match", [
    ({"youbot_a": [np.nan], "youbot_b": [0.0]}, "youbot_a.*NaN"),
    ({"youbot_a": [0.0]}, "no action for agent 'youbot_b'"),
    ({"youbot_a": [0.0], "youbot_b": [0.0, 1.0]}, "youbot_b.*shape"),
    ({"youbot_a": "x", "youbot_b": [0.0]}, "youbot_a.*not numeric"),
    # np.asarray(None, float) is NaN: was "contains NaN or inf" (an AEC step(None), e.g.)
    ({"youbot_a": [0.0], "youbot_b": None}, "youbot_b': not numeric, got None"),
    ({"youbot_a": [0.0], "youbot_b": [0.0], "youbot_z": [0.0]}, "unknown agents"),
    ([0.0, 0.0], "dict"),
    # numpy cast these unsaid: the imaginary part dropped (a ComplexWarning), "1" read as 1.0
    ({"youbot_a": np.array([0.5 + 1j]), "youbot_b": [0.0]}, "youbot_a': not numeric"),
    ({"youbot_a": [0.0], "youbot_b": np.array(["1"])}, "youbot_b': not numeric"),
])
def test_bad_actions_raise_naming_the_agent(actions, match):
    env = muc.MuCorrectionEnv("obstacle", max_cycles=20)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match), warnings.catch_warnings():
        warnings.simplefilter("error")  # a ComplexWarning is no refusal
        env.step(actions)
    env.step({"youbot_a": [5.0], "youbot_b": [-5.0]})  # still usable; out of range: clipped
    assert env.team.last_action.tolist() == [1.0, -1.0]


def test_every_action_of_the_space_steps_at_the_largest_beta():
    """A beta the env took made valid actions overflow exp(beta a) (centred: up to 2 beta)
    mid-step: "exp(c) overflows or underflows the weights mu" with beta = 1000."""
    env = muc.MuCorrectionEnv("obstacle", max_cycles=30, beta=res.MAX_BETA,
                              conditions="nominal", n_agents=3)
    env.reset(seed=0)
    for a in ([1.0, -1.0, -1.0], [-1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]):
        obs, rew, *_ = env.step(dict(zip(env.possible_agents, np.array(a)[:, None], strict=True)))
        assert all(np.isfinite(o).all() for o in obs.values()) and np.isfinite(rew["youbot_a"])
    with pytest.raises(ValueError, match=r"beta: must be a number in \[0, 100\]"):
        muc.MuCorrectionPolicy(None, env.par, beta=1000.0)


@pytest.mark.parametrize("kw, match", [
    ({"hold": 0}, "hold"), ({"beta": float("nan")}, "beta"), ({"seed_split": "test"}, "split"),
    ({"beta": 1e3}, "beta"),
    # strings were parsed, a number or None a bare AttributeError / TypeError
    ({"mu0": "0.01"}, "mu0: must be a number"),
    ({"conditions": "nominal", "channel_loss": "0.1"}, "channel_loss: must be a number"),
    ({"conditions": "nominal", "channel_delay": None}, "channel_delay: must be a number"),
    ({"reward_weights": 5}, "reward_weights: expected a dict"),
    ({"policy_kwargs": 5}, "policy_kwargs: expected a dict"),
    ({"conditions": "easy"}, "conditions"), ({"channel_loss": 0.1}, "hard distribution"),
    ({"reward_weights": {"speed": 1.0}}, "reward_weights"),
    ({"config": "no-such-profile"}, "config: no such file 'no-such-profile'"),
    # the scripted controllers' own need, on a scene without the cylinder; with it, the env
    # refuses first (its cylinder would have no observation row)
    ({"max_obstacles": 0, "obstacles": []}, "max_obstacles >= 1"),
    ({"max_obstacles": 0}, "max_obstacles=0: the obstacle scenario's cylinder"),
])
def test_bad_arguments_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        muc.MuCorrectionEnv("obstacle", **kw)


def test_config_may_be_a_profile_name():
    """A saved training config names the profile, so it stays valid from any directory."""
    from baselines.experiments.episode import config_file
    from controllers.cooperation import load_config

    want = load_config(config_file("tuned"))
    env = muc.MuCorrectionEnv("obstacle", config="tuned")
    assert all(a.config == want for a in env.team.inner.cooperative_agents)
    assert env.team.inner.cooperative_agents[0].config.mu0 != load_config(None).mu0


def test_episode_end_and_step_after_end():
    env = muc.MuCorrectionEnv("obstacle", max_cycles=12)
    env.reset(seed=0)
    n = 0
    while env.agents:
        obs, rew, term, trunc, infos = env.step({a: [0.0] for a in env.agents})
        n += 1
    assert n == 3 and trunc == {"youbot_a": True, "youbot_b": True} and set(obs) == set(rew)
    assert infos["youbot_a"]["end_reason"] > 0 and infos["youbot_a"]["cycles"] == 12
    assert rew["youbot_a"] == pytest.approx(sum(v for k, v in infos["youbot_a"].items()
                                                if k.startswith("reward_")))
    with pytest.raises(ValueError, match="after the episode ended"):
        env.step({a: [0.0] for a in env.possible_agents})


def test_a_bad_aec_action_is_refused_at_its_own_step():
    """It was refused only at the last agent's step, and stayed stored (coop_env.aec)."""
    aec = pettingzoo.make("aec", "coop_env/MuCorrection-Obstacle-v0", max_cycles=20,
                          conditions="nominal")
    aec.reset(seed=0)
    for bad, match in ((np.array([np.nan]), "youbot_a': contains NaN"),
                       (None, "youbot_a': not numeric"), (np.zeros(2), "youbot_a': expected")):
        with pytest.raises(ValueError, match=match):
            aec.step(bad)
        assert aec.agent_selection == "youbot_a"
    aec.step(np.zeros(1, np.float32))
    aec.step(np.zeros(1, np.float32))  # the cycle steps the parallel env
    assert aec.agent_selection == "youbot_a" and aec.infos["youbot_a"]["cycles"] == 5


def test_a_fixed_robot_is_the_nominal_one_and_refused_where_the_episodes_draw_it():
    """``base_time_constant`` / ``base_noise`` given to the env were replaced, unsaid, by every
    scene's conditions (``"nominal"``: 0.05 s and no noise)."""
    for conditions in ("hard", "imperfect"):
        with pytest.raises(ValueError, match=f"base_noise: conditions='{conditions}' draws "
                                             f"them.*conditions='nominal' plays"):
            muc.MuCorrectionEnv("obstacle", max_cycles=10, conditions=conditions,
                                base_noise=0.01)
    env = muc.MuCorrectionEnv("obstacle", max_cycles=10, conditions="nominal",
                              base_time_constant=0.2, base_noise=0.01)
    _, infos = env.reset(seed=0)
    assert infos["youbot_a"]["base_time_constant"] == 0.2
    assert infos["youbot_b"]["base_noise"] == 0.01 and env.par.base_noise == 0.01
    ref = CoopTransportEnv("obstacle", base_time_constant=0.2)  # the servo gains of 0.2 s
    np.testing.assert_array_equal(env.par.model.actuator_gainprm, ref.model.actuator_gainprm)


def test_policy_kwargs_that_the_envs_own_arguments_set_are_refused():
    """The env's channel (the scene's, under "hard") and config replaced these, unsaid; a mu0
    there was a TypeError ("multiple values for keyword argument 'mu0'")."""
    for pk in ({"channel_delay": 0.1}, {"mu0": 0.05}):
        with pytest.raises(ValueError, match=f"policy_kwargs: {next(iter(pk))}: set by"):
            muc.MuCorrectionEnv("obstacle", max_cycles=10, conditions="nominal",
                                policy_kwargs=pk)
    with pytest.raises(ValueError, match="policy_kwargs: config: set by"):
        muc.MuCorrectionEnv("obstacle", max_cycles=10, config="tuned",
                            policy_kwargs={"config": "smooth"})


def test_step_before_the_first_reset_says_so():
    # it said "after the episode ended" of an env that had not begun one
    env = muc.MuCorrectionEnv("obstacle", max_cycles=12)
    with pytest.raises(ValueError, match=r"before reset\(\)"):
        env.step({a: [0.0] for a in env.possible_agents})
    env.reset(seed=0)
    env.step({a: [0.0] for a in env.agents})  # usable once reset


def test_mu_learned_zero_is_tpik_in_evaluate_and_in_a_hard_compare(tmp_path):
    from baselines.experiments import compare
    from baselines.experiments.evaluate import evaluate

    kw = dict(episodes=1, seed=res.heldout_seeds(1, start=9)[0], randomize=True, max_cycles=150,
              progress=False)
    tpik = evaluate("obstacle", "tpik", **kw)
    zero = evaluate("obstacle", "mu-learned:zero", **kw)
    assert zero["episodes"] == tpik["episodes"]
    out = tmp_path / "cmp"
    assert compare.main(["--hard", "--episodes", "2", "--max-cycles", "120", "--no-plots",
                         "--n-resamples", "200", "--policies", "tpik,mu-learned:zero",
                         "--out", str(out)]) == 0
    eps = json.loads((out / "episodes.json").read_text())
    a, b = eps["tpik"], eps["mu-learned:zero"]
    assert [e["conditions"]["channel_loss"] for e in a] == \
        [hard_conditions(s)["channel_loss"] for s in res.heldout_seeds(2)]
    for x, y in zip(a, b, strict=True):
        assert x == y


def test_train_smoke_saves_reloads_evaluates_and_resumes(tmp_path, capsys):
    from baselines.experiments.evaluate import evaluate
    from baselines.rl import train as train_mod

    env_kwargs = json.dumps({"max_cycles": 100})
    common = ["--env", "coop_env/MuCorrection-Obstacle-v0", "--algo", "sac", "--n-envs", "1",
              "--net-arch", "16", "16", "--batch-size", "32", "--learning-starts", "40",
              "--buffer-size", "2000", "--prefill-steps", "10", "--burn-in", "10",
              "--eval-episodes", "2", "--no-progress", "--env-kwargs", env_kwargs,
              "--eval-env-kwargs", json.dumps({"seed_split": "eval", "max_cycles": 100}),
              "--beta", "0.5", "--initial-std", "0.3"]
    out = tmp_path / "run"
    assert train_mod.main([*common, "--timesteps", "120", "--eval-freq", "60",
                           "--checkpoint-freq", "60", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "the env alone" in printed and "2 vector slots" in printed
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["num_timesteps"] == 120 and cfg["vector_slots"] == 2
    assert cfg["env_only_steps_per_s"] > cfg["env_steps_per_s"] > 0
    assert 0 < cfg["env_time_fraction"] < 1
    assert (out / "eval" / "evaluations.npz").exists()
    ckpt = out / "checkpoints" / "model_60_steps.zip"
    assert ckpt.exists() and ckpt.with_name("model_replay_buffer_60_steps.pkl").exists()
    # reload as the deployed policy: hold and beta from config.json; the committed layout too
    par = CoopTransportEnv("obstacle", randomize=True, max_cycles=100)
    pol = muc.make_mu_correction_policy(out, par)
    assert (pol.beta, pol.hold) == (0.5, 5)
    pre = tmp_path / "pretrained"
    pre.mkdir()
    (pre / "mu.zip").write_bytes((out / "model.zip").read_bytes())
    (pre / "mu.json").write_text((out / "config.json").read_text())
    assert muc.make_mu_correction_policy(pre / "mu.zip", par).beta == 0.5
    feats = np.linspace(-1, 1, 2 * muc.N_FEATURES, dtype=np.float32).reshape(2, -1)
    a, _ = pol.model.predict(feats, deterministic=True)
    assert a.shape == (2, 1) and np.abs(a).max() > 0  # trained away from the zero start
    ev = evaluate("obstacle", f"mu-learned:{pre / 'mu.zip'}", episodes=1, seed=11,
                  randomize=True, max_cycles=50, progress=False)
    assert ev["episodes"][0]["cycles"] == 50
    # resume: the counter continues to the new total
    out2 = tmp_path / "resumed"
    assert train_mod.main([*common, "--timesteps", "160", "--eval-freq", "0",
                           "--checkpoint-freq", "0", "--resume", str(ckpt),
                           "--out", str(out2)]) == 0
    cfg2 = json.loads((out2 / "config.json").read_text())
    assert cfg2["start_timesteps"] == 60 and cfg2["num_timesteps"] == 160


def _committed_args(name: str) -> dict:
    return json.loads((PRETRAINED / f"{name}.json").read_text())["args"]


@pytest.mark.parametrize("preset, committed", [("mu-residual", "mu_residual_obstacle"),
                                               ("mu-correction", "mu_correction_obstacle")])
def test_preset_run_saves_the_committed_models_configuration(tmp_path, preset, committed):
    """Every option a preset run saves equals the committed model's (``out`` aside: where the
    run was written)."""
    from baselines.rl import train as train_mod

    out = tmp_path / preset
    assert train_mod.main(["--preset", preset, "--dry-run", "--out", str(out)]) == 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["status"] == "dry-run" and saved["preset"] == preset
    args, want = saved["args"], _committed_args(committed)
    assert set(args) == set(want)
    # "resume" records how a run was continued after an interruption (the committed
    # mu-correction model: 50k agent-steps, then resumed from that checkpoint), not an option
    # of its configuration
    for key in sorted(set(want) - {"out", "resume"}):
        assert args[key] == want[key], key
    # options on the command line override the preset
    out2 = tmp_path / "override"
    assert train_mod.main(["--preset", preset, "--seed", "7", "--dry-run",
                           "--out", str(out2)]) == 0
    args2 = json.loads((out2 / "config.json").read_text())["args"]
    assert args2["seed"] == 7 and args2["net_arch"] == want["net_arch"]


@pytest.mark.parametrize("how", ["pickle", "cloudpickle", "deepcopy"])
def test_copies_continue_bitwise_and_obs_dtype(how):
    import copy
    import pickle

    import cloudpickle

    env = muc.MuCorrectionEnv("obstacle", max_cycles=60)
    env.reset(seed=3)
    act = {"youbot_a": [0.4], "youbot_b": [-0.3]}
    for _ in range(4):
        env.step(act)
    dup = {"pickle": lambda e: pickle.loads(pickle.dumps(e)),
           "cloudpickle": lambda e: cloudpickle.loads(cloudpickle.dumps(e)),
           "deepcopy": copy.deepcopy}[how](env)
    while env.agents:
        a, b = env.step(act), dup.step(act)
        for k in env.possible_agents:
            np.testing.assert_array_equal(a[0][k], b[0][k])
        assert a[1] == b[1] and a[4] == b[4]
    f64 = muc.MuCorrectionEnv("obstacle", max_cycles=10, obs_dtype="float64")
    o64, _ = f64.reset(options={"scenario_seed": 8})
    o32, _ = muc.MuCorrectionEnv("obstacle", max_cycles=10).reset(
        options={"scenario_seed": 8})
    assert o64["youbot_a"].dtype == np.float64 and f64.action_space("youbot_a").dtype == np.float64
    np.testing.assert_array_equal(o64["youbot_a"], o32["youbot_a"].astype(np.float64))


def test_supersuit_vec_env_keeps_how_the_episode_ended():
    """SuperSuit's auto-reset would merge the reset infos over the last step's."""
    from baselines.rl.sb3 import make_vec_env

    venv = make_vec_env("coop_env/MuCorrection-Obstacle-v0", 1, seed=0,
                        env_kwargs={"max_cycles": 30})
    assert venv.num_envs == 2  # one slot per agent
    venv.reset()
    for _ in range(6):
        _, _, dones, infos = venv.step(np.zeros((2, 1), np.float32))
    assert dones.all()
    for info in infos:
        assert info["cycles"] == 30 and info["end_reason"] > 0 and "episode" in info
        assert info["TimeLimit.truncated"] is True and "terminal_observation" in info
    venv.close()


def test_frame_skip_wrappers_draw_from_the_envs_seeded_np_random():
    """PettingZoo's and SuperSuit's frame_skip read ``env.unwrapped.np_random`` (seeded by
    ``reset(seed)``, as the transport env's); the env had none (AttributeError at the first
    step). Its stream is its own: the scenario seeds stay those of the seed."""
    import supersuit as ss
    from pettingzoo.utils.wrappers import FrameSkipParallelV1

    def run(wrap, seed):
        env = wrap(pettingzoo.make("parallel", "coop_env/MuCorrection-Teleop-v0",
                                   max_cycles=60))
        _, infos = env.reset(seed=seed)
        cycles = []
        while env.agents:
            _, _, _, _, infos = env.step({a: np.zeros(1, np.float32) for a in env.agents})
            cycles.append(infos["youbot_a"]["cycles"])
        return infos["youbot_a"]["scenario_seed"], cycles

    plain = run(lambda e: e, 3)
    for wrap in (lambda e: FrameSkipParallelV1(e, (1, 3)), lambda e: ss.frame_skip_v0(e, (1, 3))):
        a, b, c = run(wrap, 3), run(wrap, 3), run(wrap, 4)
        assert a == b and a[0] == plain[0] and a[1][-1] == 60  # seeded; the same scene
        assert len(a[1]) < len(plain[1]) and c[0] != a[0]
