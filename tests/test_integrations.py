"""The envs in the real RL clients: SB3 (central env, SuperSuit vector envs), TorchRL's
``PettingZooWrapper``, Gymnasium's ``RecordVideo``.

The code between ``# README: <name>`` and ``# /README`` markers is what README.md's section
"Using it from other RL libraries" shows, character for character
(:func:`test_the_readme_snippets_are_the_tested_code` keeps them identical).
"""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import numpy as np
from conftest import import_or_skip, needs_gl

ROOT = Path(__file__).resolve().parent.parent
SNIPPETS = ("sb3-central", "supersuit", "torchrl", "record-video")


def test_sb3_ppo_on_the_central_env():
    # README: sb3-central
    import gymnasium
    from stable_baselines3 import PPO

    import coop_env  # noqa: F401  (registers the ids)

    env = gymnasium.make("coop_env/CoopTransportCentral-Obstacle-v0", max_cycles=200)
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0)
    model.learn(total_timesteps=256)
    # /README
    assert model.num_timesteps == 256
    assert model.observation_space.dtype == np.float32


def test_supersuit_vector_env_with_sb3_ppo():
    import_or_skip("supersuit", "integration")
    # README: supersuit
    import supersuit as ss
    from stable_baselines3 import PPO

    import coop_env

    env = coop_env.parallel_env("obstacle", max_cycles=200, obs_dtype="float32")
    venv = ss.pettingzoo_env_to_vec_env_v1(env)  # one SB3 env per agent: a shared policy
    venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="stable_baselines3")
    # no seed= here: SuperSuit 3.11's SB3 wrapper has no seed(), which SB3 calls for it
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1)
    model.learn(total_timesteps=256)
    # /README
    assert model.num_timesteps == 256 and venv.num_envs == 4  # 2 copies x 2 agents
    # SuperSuit cloudpickled the env into each copy: the copies must simulate
    obs = venv.reset()
    first = obs.copy()
    rng = np.random.default_rng(0)
    low, high = venv.action_space.low, venv.action_space.high
    for _ in range(20):
        obs, rewards, dones, infos = venv.step(
            rng.uniform(low, high, (venv.num_envs, 8)).astype(np.float32))
    assert obs.dtype == np.float32 and np.isfinite(obs).all()
    moved = np.abs(obs - first).max(axis=1)
    assert (moved > 1e-3).all(), f"frozen observations in some vector slot: {moved}"
    assert set(infos[0]) >= {"grasp_force", "end_reason", "reward_tracking"}
    venv.close()


def test_sb3_subproc_vec_env_over_an_existing_env_simulates():
    """``SubprocVecEnv([lambda: env])`` cloudpickles the existing env into each worker."""
    import gymnasium
    from stable_baselines3.common.vec_env import SubprocVecEnv

    import coop_env  # noqa: F401

    env = gymnasium.make("coop_env/CoopTransportCentral-Obstacle-v0", max_cycles=50)
    env.reset(seed=0)  # a used env, not a fresh one
    # spawn: the worker gets the env by cloudpickle (fork would inherit it, copying nothing)
    venv = SubprocVecEnv([lambda: env], start_method="spawn")
    try:
        venv.seed(0)
        first = venv.reset()
        rng = np.random.default_rng(0)
        for _ in range(10):
            obs, *_ = venv.step(rng.uniform(-0.5, 0.5, (1, 16)).astype(np.float32))
        assert np.abs(obs - first).max() > 1e-3
    finally:
        venv.close()


def test_torchrl_pettingzoo_wrapper_specs_and_rollout_over_episode_ends():
    import_or_skip("torchrl", "integration")
    import torch

    # README: torchrl
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import MarlGroupMapType, check_env_specs

    import coop_env

    env = PettingZooWrapper(
        env=coop_env.parallel_env("obstacle", max_cycles=10, obs_dtype="float32"),
        group_map=MarlGroupMapType.ALL_IN_ONE_GROUP,  # one "agents" group: a shared policy
        seed=0,
    )
    check_env_specs(env)
    rollout = env.rollout(25, break_when_any_done=False)  # over two episode ends
    # /README
    obs = rollout["agents", "observation"]
    assert obs.shape == (25, 2, 55) and obs.dtype == torch.float32
    nxt = rollout["next"]
    done = nxt["done"].reshape(-1)
    assert done.tolist() == [k in (9, 19) for k in range(25)]
    info = nxt["agents", "info"]
    assert info["end_reason"][:, 0].tolist() == [4.0 if k in (9, 19) else 0.0 for k in range(25)]
    assert info["grasp_wrench"].shape == (25, 2, 6)
    # after each end the rollout went on in a new episode: time restarts at 0.01 s
    t = info["time"][:, 0]
    assert torch.allclose(t[[0, 10, 20]], torch.full((3,), 0.01))
    assert (obs[1:] - obs[:-1]).abs().amax() > 1e-3
    env.close()


@needs_gl
def test_record_video_writes_one_short_episode(tmp_path, monkeypatch):
    import_or_skip("moviepy", "video")
    import imageio.v2 as imageio

    monkeypatch.chdir(tmp_path)
    # README: record-video
    import gymnasium
    from gymnasium.wrappers import RecordVideo

    import coop_env  # noqa: F401

    env = gymnasium.make("coop_env/YouBotReach-v0", render_mode="rgb_array", max_cycles=30,
                         width=160, height=120)
    env = RecordVideo(env, video_folder="videos", episode_trigger=lambda k: True,
                      disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()  # writes the file
    # /README
    files = sorted((tmp_path / "videos").glob("*.mp4"))
    assert [f.name for f in files] == ["rl-video-episode-0.mp4"]
    frames = imageio.mimread(files[0], memtest=False)
    assert len(frames) == 31 and frames[0].shape == (120, 160, 3)  # reset + 30 steps
    assert max(float(f.std()) for f in frames) > 5.0  # a rendered scene, not a blank


@needs_gl
def test_sb3_renders_and_records_the_pettingzoo_vec_env(tmp_path):
    """``coop-env train``'s vector env of a PettingZoo id said ``render_mode`` "rgb_array", but
    ``render()`` raised a bare NotImplementedError (no ``get_images``), and so did SB3's
    ``VecVideoRecorder``."""
    import_or_skip("supersuit", "integration")
    from stable_baselines3.common.vec_env import VecVideoRecorder

    from baselines.rl.sb3 import make_vec_env

    venv = make_vec_env("coop_env/CoopTransport-Obstacle-v0", 2, seed=0,
                        env_kwargs={"max_cycles": 10, "obs_dtype": "float32",
                                    "render_mode": "rgb_array", "width": 64, "height": 48})
    venv.reset()
    images = venv.get_images()
    assert len(images) == venv.num_envs == 4 and all(f.shape == (48, 64, 3) for f in images)
    assert venv.render().shape == (96, 64, 3)  # one tile per copy, not one per agent
    import_or_skip("moviepy", "video")
    rec = VecVideoRecorder(venv, str(tmp_path), record_video_trigger=lambda k: k == 0,
                           video_length=5)
    rec.reset()
    for _ in range(6):
        rec.step(np.zeros((venv.num_envs, 8), np.float32))
    rec.close()
    assert [f.name for f in tmp_path.glob("*.mp4")] == ["rl-video-step-0-to-step-5.mp4"]


def test_render_fps_is_the_rate_of_the_steps():
    """``metadata["render_fps"]``, which RecordVideo writes the video at, is one frame per step
    of each instance: the control rate, over ``hold`` for the learning envs. It used to be the
    class's fixed 100 (20), so a video at another rate played too fast or too slow."""
    import gymnasium
    import pettingzoo

    import coop_env

    par = coop_env.parallel_env("teleop", control_hz=50.0)
    assert par.metadata["render_fps"] == 50 and coop_env.env("teleop").metadata["render_fps"] == 100
    assert type(par).metadata["render_fps"] == 100  # the class keeps the default rate
    assert coop_env.parallel_env("teleop", control_hz=125.0, physics_hz=500.0
                                 ).metadata["render_fps"] == 125
    for env_id, kw, fps in [("coop_env/CoopTransportCentral-Teleop-v0", {"control_hz": 50.0}, 50),
                            ("coop_env/YouBotReach-v0", {"control_hz": 50.0}, 50),
                            ("coop_env/YouBotReach-v0", {}, 100),
                            ("coop_env/MuResidual-Teleop-v0", {"hold": 10}, 10),
                            ("coop_env/MuResidual-Teleop-v0", {"hold": 3}, 100 / 3),
                            ("coop_env/MuResidual-Teleop-v0", {}, 20)]:
        env = gymnasium.make(env_id, **kw)
        assert env.metadata["render_fps"] == fps, (env_id, kw)
    for kw, fps in [({"hold": 2}, 50), ({}, 20), ({"hold": 5, "control_hz": 50.0}, 10)]:
        env = pettingzoo.make("parallel", "coop_env/MuCorrection-Teleop-v0", **kw)
        assert env.metadata["render_fps"] == fps, kw
        assert pettingzoo.make("aec", "coop_env/MuCorrection-Teleop-v0", **kw
                               ).metadata["render_fps"] == fps


def _marked(source: str) -> dict[str, str]:
    out = {}
    for m in re.finditer(r"\n( *)# README: (\S+)\n(.*?)\n *# /README", source, re.S):
        out[m.group(2)] = textwrap.dedent(m.group(3)).strip("\n")
    return out


def _readme_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text()
    head = "## Using it from other RL libraries"
    assert head in text, "README.md lacks the section " + head
    section = text.split(head, 1)[1].split("\n## ", 1)[0]
    return [b.strip("\n") for b in re.findall(r"```(?:python|bash)\n(.*?)```", section, re.S)]


def test_the_readme_snippets_are_the_tested_code():
    from test_rllib import README_SNIPPETS as RLLIB  # bash: the commands that test runs

    blocks = _readme_blocks()
    here = _marked(Path(__file__).read_text())
    assert set(here) == set(SNIPPETS) and set(RLLIB) == {"rllib-local", "rllib-cluster"}
    tested = {**here, **{k: v.strip("\n") for k, v in RLLIB.items()}}
    for name, code in tested.items():
        assert code in blocks, f"README.md does not show the tested snippet {name!r}:\n{code}"
    for b in blocks:
        assert b in tested.values(), f"README.md shows a snippet no test runs:\n{b}"
