"""Headless rendering (MUJOCO_GL=egl): rgb_array and depth_array frames."""

import numpy as np
import pytest
from conftest import needs_gl

import coop_env

pytestmark = needs_gl


def test_rgb_array_frames_show_the_scene_and_follow_it():
    env = coop_env.parallel_env("obstacle", render_mode="rgb_array", max_cycles=200)
    obs, _ = env.reset(seed=0)
    f0 = env.render()
    assert f0.shape == (480, 640, 3) and f0.dtype == np.uint8
    # the orange YouBots are in view: many strongly orange pixels
    orange = (f0[..., 0] > 180) & (f0[..., 1] > 70) & (f0[..., 1] < 170) & (f0[..., 2] < 90)
    assert orange.mean() > 0.01
    for _ in range(100):
        acts = {}
        for a in env.agents:
            psi = obs[a][12]
            acts[a] = np.r_[np.zeros(5), 0.5 * np.cos(psi), -0.5 * np.sin(psi), 0.0]
        obs, *_ = env.step(acts)
    f1 = env.render("ignored", mode="ignored")  # tolerant signature (RLlib passes arguments)
    orange1 = (f1[..., 0] > 180) & (f1[..., 1] > 70) & (f1[..., 1] < 170) & (f1[..., 2] < 90)
    assert orange1.mean() > 0.01  # the camera kept the robots in view after 0.5 m of travel
    assert not np.array_equal(f0, f1)
    env.close()


def test_depth_array_and_custom_size():
    env = coop_env.parallel_env("teleop", render_mode="depth_array", width=160, height=120)
    env.reset(seed=0)
    depth = env.render()
    assert depth.shape == (120, 160) and depth.dtype == np.float32
    assert np.all(np.isfinite(depth)) and depth.min() > 0.5 and depth.max() > depth.min()
    env.close()


def test_the_learning_env_renders_with_rllibs_argument_too():
    """RLlib's ``ParallelPettingZooEnv.render`` calls ``par_env.render(render_mode)``: the
    learning env's ``render()`` took no argument (TypeError); the transport env's takes any."""
    import pettingzoo

    env = pettingzoo.make("parallel", "coop_env/MuCorrection-Obstacle-v0", max_cycles=20,
                          conditions="nominal", render_mode="rgb_array", width=64, height=48)
    env.reset(seed=0)
    np.testing.assert_array_equal(env.render("rgb_array"), env.render())
    env.close()


def test_render_without_mode_returns_none():
    env = coop_env.parallel_env("teleop")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_frames_larger_than_the_models_default_buffer_render():
    """A full-HD frame (or any above the 1280 x 960 offscreen buffer the scene is built with)
    renders: the env grows the model's buffer. It used to fail at the first render with
    MuJoCo's "Image width 1920 > framebuffer width 1280 ... in the model XML"."""
    import gymnasium

    env = coop_env.parallel_env("obstacle", render_mode="rgb_array", width=1920, height=1080)
    env.reset(seed=0)
    assert env.render().shape == (1080, 1920, 3)
    env.close()
    depth = coop_env.parallel_env("teleop", render_mode="depth_array", width=200, height=1200)
    depth.reset(seed=0)
    assert depth.render().shape == (1200, 200)
    depth.close()
    reach = gymnasium.make("coop_env/YouBotReach-v0", render_mode="rgb_array", width=1600,
                           height=1000)
    reach.reset(seed=0)
    assert reach.render().shape == (1000, 1600, 3)
    reach.close()

