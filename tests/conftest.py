"""Shared test set-up: headless OpenGL for the rendering tests.

``MUJOCO_GL=egl`` is set before anything imports mujoco. Tests that render are marked with
``needs_gl``: they skip on a developer machine without an OpenGL context, but under CI
(``CI`` set, as ``.ci/run`` runs) a missing context is an error, so headless rendering can never
silently go untested.
"""

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


def gl_available() -> bool:
    try:
        import mujoco

        r = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8)
        r.close()
        return True
    except Exception:  # no GL context on this machine
        return False


if not gl_available() and os.environ.get("CI"):
    raise RuntimeError("CI: no OpenGL context for the rendering tests (MUJOCO_GL="
                       f"{os.environ.get('MUJOCO_GL')!r}); install EGL (libegl1) or set MUJOCO_GL")

needs_gl = pytest.mark.skipif(not gl_available(), reason="no OpenGL context (set MUJOCO_GL)")


def import_or_skip(name: str, extra: str):
    """Import an optional client library: skip without it on a developer machine, but under CI
    (``CI`` set) a missing one is an error, so its integration test never silently goes
    unrun. Which step installs what: ``.ci/run``."""
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError as exc:
        if os.environ.get("CI"):
            raise RuntimeError(f"CI: {name} is not installed (pip install -e '.[{extra}]')") \
                from exc
        pytest.skip(f"{name} not installed (pip install -e '.[{extra}]')")


def record_inner_cycles(env, agents):
    """Wrap a learning env's ``env.par.step`` (the transport env's) so that every inner control
    cycle's actions and observations, stacked in ``agents``' order, are appended to the two lists
    returned: a learning env's zero action is checked against the scripted rule cycle by cycle.
    The caller appends the reset's observations itself."""
    import numpy as np

    acts, observations = [], []
    inner_step = env.par.step

    def step(actions):
        acts.append(np.stack([actions[k] for k in agents]))
        out = inner_step(actions)
        if out[0]:
            observations.append(np.stack([out[0][k] for k in agents]))
        return out

    env.par.step = step
    return acts, observations


def record_episode(par, policy, seed: int):
    """Play one seeded episode of ``policy`` on the transport env ``par``; every cycle's actions
    and observations (stacked in agent order, the reset's first) and the last cycle's infos: the
    reference a learning env's zero action must reproduce."""
    import numpy as np

    obs, _ = par.reset(seed=seed)
    policy.reset(obs, seed=seed)
    acts, observations = [], [np.stack([obs[a] for a in par.possible_agents])]
    infos = None
    while par.agents:
        a = policy.act(obs)
        acts.append(np.stack([a[k] for k in par.possible_agents]))
        obs, _, _, _, infos = par.step(a)
        if obs:
            observations.append(np.stack([obs[k] for k in par.possible_agents]))
    return np.array(acts), np.array(observations), infos
