"""Headless safety: ``render_mode="human"`` without a display raises, never ends the process;
class-level metadata; PettingZoo's ``render_test`` and Gymnasium's full ``check_env`` pass here.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import warnings

import gymnasium
import pettingzoo
import pytest
from conftest import needs_gl
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import render_test

import coop_env
from baselines.rl.residual import MuResidualEnv
from coop_env import _display
from coop_env.central import CentralTransportEnv
from coop_env.reach import YouBotReachEnv
from coop_env.transport_env import CoopTransportEnv

SMALL = {"width": 64, "height": 48}


@pytest.fixture
def no_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)


@pytest.fixture
def broken_display(monkeypatch):
    """DISPLAY names an X server that does not exist: only the GLFW probe can tell."""
    monkeypatch.setenv("DISPLAY", ":917")
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    _display._probe_glfw.cache_clear()
    yield
    _display._probe_glfw.cache_clear()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="X11/Wayland variables")
def test_human_without_display_raises_a_clear_error(no_display):
    env = coop_env.parallel_env("teleop", render_mode="human", max_cycles=5)  # builds
    assert "human" in type(env).metadata["render_modes"]
    assert env.metadata["render_modes"] == ["rgb_array", "depth_array"]  # what renders here
    with pytest.raises(coop_env.NoDisplayError, match="needs a display.*DISPLAY"):
        env.reset(seed=0)  # human mode renders at reset
    assert isinstance(coop_env.NoDisplayError("x"), RuntimeError)
    assert not coop_env.human_render_available()
    central = gymnasium.make("coop_env/CoopTransportCentral-Teleop-v0", render_mode="human")
    with pytest.raises(coop_env.NoDisplayError):
        central.reset(seed=0)
    env.close()
    central.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="X11")
def test_unusable_display_is_found_by_the_probe_and_raises(broken_display):
    env = coop_env.parallel_env("teleop", render_mode="human", max_cycles=5)
    with pytest.raises(coop_env.NoDisplayError, match="GLFW could not be initialized"):
        env.reset(seed=0)
    # a checker that loops over the declared modes gets the exception, not a dead interpreter
    with pytest.raises(coop_env.NoDisplayError):
        render_test(lambda render_mode=None: coop_env.env("teleop", render_mode=render_mode,
                                                          max_cycles=5, **SMALL))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="X11/Wayland variables")
def test_the_interpreter_survives_human_mode_without_display():
    """In a fresh interpreter (nothing imported before): GLFW would abort the process."""
    code = textwrap.dedent("""
        import coop_env
        env = coop_env.parallel_env("teleop", render_mode="human")
        try:
            env.reset(seed=0)
        except coop_env.NoDisplayError as exc:
            print("caught:", exc)
    """)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=300, check=False)
    assert res.returncode == 0, res.stderr
    assert "caught: render_mode='human' needs a display" in res.stdout


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux: GLFW needs a display")
@pytest.mark.parametrize("make", ['coop_env.parallel_env("teleop", render_mode="rgb_array")',
                                  'gymnasium.make("coop_env/YouBotReach-v0", '
                                  'render_mode="rgb_array")'])
def test_offscreen_rendering_without_mujoco_gl_says_what_to_set(make):
    # without a display and without MUJOCO_GL, MuJoCo falls back to GLFW, which cannot make a
    # context: its FatalError about mjr_makeContext used to reach the user as it was. (One
    # env per process: a second context attempt after a failed one can abort inside MuJoCo.)
    code = textwrap.dedent(f"""
        import gymnasium
        import coop_env
        env = {make}
        env.reset(seed=0)
        try:
            env.render()
        except RuntimeError as exc:
            print("caught:", type(exc).__name__, exc)
        env.reset(seed=1)  # the env itself is still usable
        print("reset again")
    """)
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM")}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=300, check=False)
    assert res.returncode == 0, res.stderr
    assert "caught: NoDisplayError off-screen rendering could not create an OpenGL context " \
           "(MUJOCO_GL=<unset>)" in res.stdout, res.stdout
    assert "start Python with MUJOCO_GL=egl" in res.stdout and "reset again" in res.stdout


def test_every_env_class_has_class_level_metadata():
    for cls in (CoopTransportEnv, CentralTransportEnv, YouBotReachEnv, MuResidualEnv):
        assert "metadata" in vars(cls), cls
        assert cls.metadata["render_modes"] and cls.metadata["render_fps"] > 0
    assert CentralTransportEnv.metadata["render_modes"] == CoopTransportEnv.metadata[
        "render_modes"]
    for env_id in ("coop_env/CoopTransportCentral-Obstacle-v0", "coop_env/YouBotReach-v0",
                   "coop_env/MuResidual-Obstacle-v0"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # gymnasium.make warns on an undeclared mode
            env = gymnasium.make(env_id, render_mode="rgb_array", **SMALL)
        env.close()


@needs_gl
@pytest.mark.parametrize("scenario", ["teleop", "obstacle"])
def test_pettingzoo_render_test_passes_headless(no_display, scenario):
    render_test(lambda render_mode=None: coop_env.env(scenario, render_mode=render_mode,
                                                      max_cycles=20, **SMALL))


@needs_gl
def test_pettingzoo_render_test_passes_headless_on_the_learning_env(no_display):
    """The learning env refused ``render_mode="human"``, which ``render_test`` builds first;
    it takes the transport env's modes now, ``human`` with the same headless error."""
    def make(render_mode=None):
        return pettingzoo.make("aec", "coop_env/MuCorrection-Obstacle-v0", max_cycles=20,
                               conditions="nominal", render_mode=render_mode, **SMALL)

    render_test(make)
    assert "human" not in make(render_mode="human").metadata["render_modes"]  # not here
    with pytest.raises(coop_env.NoDisplayError):
        make(render_mode="human").reset(seed=0)


@needs_gl
@pytest.mark.parametrize("env_id", ["coop_env/CoopTransportCentral-Teleop-v0",
                                    "coop_env/YouBotReach-v0", "coop_env/MuResidual-Teleop-v0"])
def test_gymnasium_full_check_env_with_render_passes_headless(no_display, env_id):
    kw = dict(SMALL, max_cycles=30)
    env = gymnasium.make(env_id, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the unbounded observation Box warns, by design
        check_env(env.unwrapped)  # the render check included: each declared mode renders
        check_env(gymnasium.make(env_id, render_mode="rgb_array", **kw).unwrapped)
