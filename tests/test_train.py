"""Residual SB3 training infrastructure (baselines.rl.train, baselines.rl.sb3) on a toy env.

The toy env is a 1-D point that must reach zero; the "scripted policy" is doing nothing and the
action is the correction, so a zero-correction policy never succeeds and a trained one does.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from baselines.rl import train as train_mod
from baselines.rl.sb3 import ResidualPPO, ResidualSAC, load_model, make_vec_env

th.set_num_threads(1)

TOY_ID = "coop_env_test/Point1D-v0"


class Point1D(gym.Env):
    """x in [-1, 1]; x <- x + 0.2 a; reward -|x|; success (termination) when |x| < 0.05."""

    metadata = {"render_modes": []}

    def __init__(self, start: float = 0.8, max_steps: int = 30) -> None:
        self.observation_space = spaces.Box(-2.0, 2.0, (1,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.start, self.max_steps = start, max_steps
        self.x, self.t = 0.0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        sign = 1.0 if self.np_random.random() < 0.5 else -1.0
        self.x = sign * self.start * (0.5 + 0.5 * self.np_random.random())
        self.t = 0
        return np.array([self.x], np.float32), {}

    def step(self, action):
        a = float(np.clip(action[0], -1.0, 1.0))
        self.x = float(np.clip(self.x + 0.2 * a, -2.0, 2.0))
        self.t += 1
        success = abs(self.x) < 0.05
        reward = -abs(self.x) + (1.0 if success else 0.0)
        return (
            np.array([self.x], np.float32),
            reward,
            success,
            self.t >= self.max_steps,
            {"is_success": success},
        )


if TOY_ID not in gym.registry:
    gym.register(TOY_ID, entry_point=Point1D)

SMALL = [
    "--env", TOY_ID, "--net-arch", "16", "16", "--n-envs", "1", "--no-progress",
    "--batch-size", "64", "--learning-starts", "64", "--eval-episodes", "5",
]  # fmt: skip


def _args(tmp_path, *extra: str) -> train_mod.TrainArgs:
    return train_mod.parse_args([*SMALL, "--out", str(tmp_path), *extra])


def _zero_rollout_return(model, env_seed: int = 0) -> float:
    env = Point1D()
    obs, _ = env.reset(seed=env_seed)
    total, done = 0.0, False
    while not done:
        act, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, _ = env.step(act)
        total += r
        done = term or trunc
    return total


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_fresh_model_outputs_exactly_zero_correction(algo):
    venv = make_vec_env(TOY_ID, 1, seed=0)
    cls = ResidualSAC if algo == "sac" else ResidualPPO
    model = cls("MlpPolicy", venv, initial_std=0.05, seed=0,
                policy_kwargs={"net_arch": [16, 16]})
    obs = np.linspace(-2, 2, 41, dtype=np.float32)[:, None]
    act, _ = model.predict(obs, deterministic=True)
    assert np.all(act == 0.0)
    # the exploration noise is small: stochastic actions stay within a few initial stds
    th.manual_seed(0)
    sampled, _ = model.predict(obs, deterministic=False)
    assert 0 < np.abs(sampled).max() < 0.05 * 5
    assert np.std(sampled) == pytest.approx(0.05, rel=0.4)
    venv.close()


def test_sac_initial_std_with_gsde_is_log_std_init():
    venv = make_vec_env(TOY_ID, 1, seed=0)
    model = ResidualSAC("MlpPolicy", venv, use_sde=True, initial_std=0.1, seed=0,
                        policy_kwargs={"net_arch": [8]})
    assert th.allclose(model.actor.log_std, th.full_like(model.actor.log_std, np.log(0.1)))
    act, _ = model.predict(np.zeros((3, 1), np.float32), deterministic=True)
    assert np.all(act == 0.0)
    venv.close()


def test_sac_never_takes_uniform_random_warmup_actions(tmp_path):
    # SB3's own warm-up samples U(-1, 1) actions until learning_starts; ours keeps the small,
    # zero-mean policy noise: every stored action must be small.
    venv = make_vec_env(TOY_ID, 1, seed=0)
    model = ResidualSAC("MlpPolicy", venv, learning_starts=10_000, initial_std=0.02, seed=0,
                        policy_kwargs={"net_arch": [8]})
    model.learn(300)
    stored = model.replay_buffer.actions[: model.replay_buffer.pos]
    assert stored.shape[0] == 300
    assert np.abs(stored).max() < 0.15
    venv.close()


def test_burn_in_freezes_actor_but_trains_critic_and_prefill_is_zero():
    venv = make_vec_env(TOY_ID, 1, seed=1)
    model = ResidualSAC("MlpPolicy", venv, learning_starts=0, burn_in_steps=10_000, batch_size=32,
                        seed=1, policy_kwargs={"net_arch": [8]})
    added = model.prefill_zero_correction(100)
    assert added == 100 and model.replay_buffer.pos == 100
    assert np.all(model.replay_buffer.actions[:100] == 0.0)
    assert model.num_timesteps == 0
    actor0 = [p.detach().clone() for p in model.actor.parameters()]
    critic0 = [p.detach().clone() for p in model.critic.parameters()]
    ent0 = model.log_ent_coef.detach().clone()
    model.learn(200)
    assert model._n_updates > 100
    assert all(th.equal(a, b) for a, b in zip(actor0, model.actor.parameters(), strict=True))
    assert th.equal(ent0, model.log_ent_coef)
    assert not all(th.equal(a, b) for a, b in zip(critic0, model.critic.parameters(), strict=True))
    # after the burn-in the actor learns
    model.burn_in_steps = model._n_updates
    model.learn(50, reset_num_timesteps=False)
    assert not all(th.equal(a, b) for a, b in zip(actor0, model.actor.parameters(), strict=True))
    venv.close()


def test_train_smoke_saves_reloads_evaluates_and_learns(tmp_path, capsys):
    out = tmp_path / "run"
    rc = train_mod.main([*SMALL, "--out", str(out), "--timesteps", "1500", "--seed", "3",
                         "--eval-freq", "750", "--checkpoint-freq", "500",
                         "--prefill-steps", "100", "--burn-in", "100",
                         # a wider start and a faster rate so that 1500 steps suffice to learn
                         "--initial-std", "0.3", "--learning-rate", "1e-3"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "env steps/s with n_envs=1" in printed
    assert (out / "model.zip").exists()
    assert (out / "checkpoints" / "model_1000_steps.zip").exists()
    assert (out / "checkpoints" / "model_replay_buffer_500_steps.pkl").exists()
    assert (out / "eval" / "evaluations.npz").exists()
    assert list((out / "tb").glob("events.out.tfevents.*"))
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["status"] == "done" and cfg["num_timesteps"] == 1500
    assert cfg["env_steps_per_s"] > 0 and cfg["prefilled_transitions"] == 100

    model = load_model(out / "model.zip")
    assert isinstance(model, ResidualSAC) and model.burn_in_steps == 100
    obs = np.linspace(-1, 1, 9, dtype=np.float32)[:, None]
    # the learned correction moves the point towards zero (the zero correction never does)
    act, _ = model.predict(obs, deterministic=True)
    assert np.all(np.sign(act[:, 0][obs[:, 0] > 0.2]) == -1)
    assert np.all(np.sign(act[:, 0][obs[:, 0] < -0.2]) == 1)
    zero = ResidualSAC("MlpPolicy", make_vec_env(TOY_ID, 1), policy_kwargs={"net_arch": [16]})
    assert _zero_rollout_return(model) > _zero_rollout_return(zero) + 5.0
    evals = np.load(out / "eval" / "evaluations.npz")
    assert evals["timesteps"].tolist() == [750, 1500]


def test_resume_continues_the_timestep_counter(tmp_path):
    first = tmp_path / "a"
    assert train_mod.main([*SMALL, "--out", str(first), "--timesteps", "400",
                           "--eval-freq", "0", "--checkpoint-freq", "200"]) == 0
    ckpt = first / "checkpoints" / "model_400_steps.zip"
    assert ckpt.exists()
    second = tmp_path / "b"
    assert train_mod.main([*SMALL, "--progress", "--out", str(second), "--timesteps", "700",
                           "--eval-freq", "0", "--checkpoint-freq", "100",
                           "--resume", str(ckpt)]) == 0
    cfg = json.loads((second / "config.json").read_text())
    assert cfg["start_timesteps"] == 400 and cfg["num_timesteps"] == 700
    assert (second / "checkpoints" / "model_500_steps.zip").exists()
    model = load_model(second / "model.zip")
    assert model.num_timesteps == 700
    # The checkpointed replay buffer came along. SB3 calls the checkpoint callback after the
    # env step but before storing that step's transition, so a checkpoint at step k holds one
    # transition less than k: 399 from the first run, then 299 more.
    old = load_model(ckpt)
    old.load_replay_buffer(first / "checkpoints" / "model_replay_buffer_400_steps.pkl")
    resumed = load_model(second / "checkpoints" / "model_700_steps.zip")
    resumed.load_replay_buffer(second / "checkpoints" / "model_replay_buffer_700_steps.pkl")
    assert old.replay_buffer.size() == 399
    assert resumed.replay_buffer.size() == 399 + 299
    assert np.array_equal(resumed.replay_buffer.observations[:399],
                          old.replay_buffer.observations[:399])
    # asking for fewer total steps than the checkpoint holds is an error naming timesteps
    assert train_mod.main([*SMALL, "--out", str(tmp_path / "c"), "--timesteps", "300",
                           "--eval-freq", "0", "--resume", str(ckpt)]) == 2


def test_ppo_trains_with_parallel_envs(tmp_path):
    out = tmp_path / "ppo"
    rc = train_mod.main([*SMALL, "--out", str(out), "--algo", "ppo", "--n-envs", "2",
                         "--n-steps", "64", "--n-epochs", "2", "--timesteps", "256",
                         "--eval-freq", "128", "--checkpoint-freq", "0"])
    assert rc == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["n_envs"] == 2 and cfg["num_timesteps"] == 256
    model = load_model(out / "model.zip")
    assert isinstance(model, ResidualPPO)


def test_config_json_round_trips(tmp_path):
    args = _args(tmp_path, "--env-kwargs", '{"start": 0.5}', "--beta", "0.7",
                 "--net-arch", "32", "8", "--algo", "ppo", "--eval-seed", "99")
    assert args.env_kwargs == {"start": 0.5} and args.beta == 0.7 and args.net_arch == [32, 8]
    assert train_mod.TrainArgs.from_json(args.to_json()) == args
    # and as written by train(), wrapped with run facts
    train_mod._write_config(tmp_path, args, {"status": "x"})
    assert train_mod.load_config(tmp_path) == args


def test_bad_arguments_raise_naming_them(tmp_path):
    with pytest.raises(ValueError, match="^timesteps"):
        train_mod.validate(_args(tmp_path, "--timesteps", "0"))
    with pytest.raises(ValueError, match="burn_in"):
        train_mod.validate(_args(tmp_path, "--algo", "ppo", "--burn-in", "5"))
    with pytest.raises(ValueError, match="^resume"):
        train_mod.validate(_args(tmp_path, "--resume", str(tmp_path / "missing.zip")))
    with pytest.raises(ValueError, match="^gradient_steps"):
        train_mod.validate(_args(tmp_path, "--gradient-steps", "0"))
    train_mod.validate(_args(tmp_path, "--gradient-steps", "-1"))
    with pytest.raises(ValueError, match="initial_std"):
        train_mod.validate(_args(tmp_path, "--initial-std", "0"))
    with pytest.raises(ValueError, match="config"):
        train_mod.TrainArgs.from_dict({"nope": 1})
    with pytest.raises(SystemExit):
        train_mod.parse_args(["--env-kwargs", "[1, 2]"])
    with pytest.raises(ValueError, match="^env: unknown"):
        make_vec_env("no_such_module/Nothing-v0", 1)
    with pytest.raises(ValueError, match="^n_envs"):
        make_vec_env(TOY_ID, 0)


def test_training_is_deterministic_under_a_seed():
    def run(seed: int) -> list[th.Tensor]:
        venv = make_vec_env(TOY_ID, 1, seed=seed)
        model = ResidualSAC("MlpPolicy", venv, learning_starts=32, batch_size=32, seed=seed,
                            initial_std=0.3, policy_kwargs={"net_arch": [8]})
        model.learn(150)
        venv.close()
        return [p.detach().clone() for p in model.actor.parameters()]

    a, b, c = run(5), run(5), run(6)
    assert all(th.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(th.equal(x, y) for x, y in zip(a, c, strict=True))


def test_make_vec_env_in_spawned_workers_and_with_a_module_prefix():
    """Workers started with spawn (macOS' and Windows' default) or forkserver are fresh
    interpreters: gym.make("coop_env/...") failed there (the namespace not imported, the
    worker died: ConnectionResetError in the parent), and the documented "module:EnvId" form
    was refused by the id check in the parent ("unknown Gymnasium id")."""
    from baselines.rl.sb3 import ensure_registered

    ensure_registered("coop_env:coop_env/MuResidual-Teleop-v0")
    with pytest.raises(ValueError, match="^env: unknown"):
        ensure_registered("no_such_module:coop_env/MuResidual-Teleop-v0")
    with pytest.raises(ValueError, match="^env: unknown"):
        ensure_registered("coop_env:coop_env/Nothing-v0")
    venv = make_vec_env("coop_env/CoopTransportCentral-Teleop-v0", 2, seed=0,
                        start_method="spawn", env_kwargs={"max_cycles": 5})
    try:
        obs = venv.reset()
        assert obs.shape == (2, 110)
        obs, *_ = venv.step(np.zeros((2, 16), np.float32))
        assert np.isfinite(obs).all()
    finally:
        venv.close()
