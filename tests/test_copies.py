"""Copies of every registered env simulate exactly like the original (pickle, cloudpickle,
deepcopy; fresh and mid-episode; after ``render()``).

The envs cache views into ``MjData`` for the step path; a copied view is a detached array, so a
copy that kept them would write its controls and read its observations through stale buffers
(SuperSuit cloudpickles every env it vectorizes; ``SubprocVecEnv([lambda: env])`` pickles one
that exists). Each check here runs the original and its copy side by side with the same actions
and asks for bitwise-equal observations, rewards, flags and infos, across an episode end (the
copied generator then draws the next scene).
"""

from __future__ import annotations

import copy
import pickle
import warnings

import cloudpickle
import gymnasium
import numpy as np
import pettingzoo
import pytest
from conftest import needs_gl

import coop_env  # noqa: F401  (registers the ids)

PZ_IDS = ["coop_env/CoopTransport-Teleop-v0", "coop_env/CoopTransport-Obstacle-v0"]
GYM_IDS = ["coop_env/CoopTransportCentral-Teleop-v0", "coop_env/CoopTransportCentral-Obstacle-v0",
           "coop_env/YouBotReach-v0", "coop_env/MuResidual-Teleop-v0",
           "coop_env/MuResidual-Obstacle-v0"]
# (api, id): every registered env
ALL = ([("parallel", i) for i in PZ_IDS] + [("aec", i) for i in PZ_IDS]
       + [("gymnasium", i) for i in GYM_IDS])

COPIES = {
    "pickle": lambda e: pickle.loads(pickle.dumps(e)),
    "cloudpickle": lambda e: pickle.loads(cloudpickle.dumps(e)),
    "deepcopy": copy.deepcopy,
}


def make(api: str, env_id: str, **kw):
    """Short episodes (an episode end inside every rollout) and randomized scenes where the env
    has them (the copied generator must draw the same next scene)."""
    if api in ("parallel", "aec"):
        return pettingzoo.make(api, env_id, max_cycles=6, randomize=True, base_noise=0.01, **kw)
    if "MuResidual" in env_id:
        kw.setdefault("max_cycles", 20)  # 4 learner steps of hold 5
    elif "Reach" in env_id:
        kw.setdefault("max_cycles", 6)
        kw.setdefault("base_noise", 0.01)
    else:
        kw.update(max_cycles=6, randomize=True, base_noise=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gymnasium.make(env_id, **kw)


def _flat(x, out: list) -> None:
    """Everything an env returned, flattened in a fixed order, for a bitwise comparison."""
    if isinstance(x, dict):
        for k in sorted(x, key=str):
            out.append(k)
            _flat(x[k], out)
    elif isinstance(x, list | tuple):
        for v in x:
            _flat(v, out)
    elif isinstance(x, np.ndarray):
        out.append((x.dtype.str, x.shape, x.tobytes()))
    else:
        out.append((type(x).__name__, x))


class Runner:
    """Drives one env of any API with given actions; every call returns what it produced."""

    def __init__(self, api: str, env):
        self.api, self.env = api, env

    def reset(self, seed=None) -> list:
        out: list = []
        _flat(self.env.reset(seed=seed), out)
        if self.api == "aec":
            _flat(self.env.last(), out)
        return out

    def step(self, rng: np.random.Generator) -> list:
        e, out = self.env, []
        if self.api == "parallel":
            if not e.agents:
                return self.reset()
            acts = {a: rng.uniform(-0.5, 0.5, 8) for a in e.agents}
            res = e.step(acts)
        elif self.api == "aec":
            if not e.agents:
                return self.reset()
            *_, term, trunc, _ = e.last()
            act = None if term or trunc else rng.uniform(-0.5, 0.5, 8)
            e.step(act)
            res = (e.agent_selection, e.last()) if e.agents else ()
        else:
            shape = e.action_space.shape
            res = e.step(rng.uniform(-0.5, 0.5, shape).astype(e.action_space.dtype))
            if res[2] or res[3]:
                _flat(res, out)
                return out + self.reset()
        _flat(res, out)
        return out


def _check_same(a: Runner, b: Runner, steps: int, seed: int) -> None:
    ra, rb_ = np.random.default_rng(seed), np.random.default_rng(seed)
    for k in range(steps):
        assert a.step(ra) == b.step(rb_), f"step {k}: the copy diverged from the original"


@pytest.mark.parametrize(("api", "env_id"), ALL, ids=[f"{a}-{i.split('/')[1]}" for a, i in ALL])
def test_copies_continue_bitwise_like_the_original(api, env_id):
    for name, dup in COPIES.items():
        # fresh: copied before the first reset
        orig = make(api, env_id)
        twin = dup(orig)
        a, b = Runner(api, orig), Runner(api, twin)
        assert a.reset(seed=3) == b.reset(seed=3), name
        _check_same(a, b, 12, seed=5)
        # mid-episode: copied after some steps; both then go on (over an episode end)
        orig = make(api, env_id)
        a = Runner(api, orig)
        a.reset(seed=4)
        rng = np.random.default_rng(6)
        for _ in range(3):
            a.step(rng)
        b = Runner(api, dup(orig))
        _check_same(a, b, 12, seed=7)
        orig.close()


@needs_gl
@pytest.mark.parametrize(("api", "env_id", "methods"), [
    ("parallel", PZ_IDS[1], ("pickle", "cloudpickle", "deepcopy")),
    ("gymnasium", GYM_IDS[1], ("cloudpickle",)), ("gymnasium", GYM_IDS[2], ("deepcopy",)),
    ("gymnasium", GYM_IDS[4], ("pickle", "deepcopy"))])
def test_copy_after_render_works_and_renders_the_same(api, env_id, methods):
    # the renderers are dropped by the same __getstate__ / __reduce__ for every method; each
    # GL context costs about a second here, hence not every method for every env
    for name in methods:
        dup = COPIES[name]
        orig = make(api, env_id, render_mode="rgb_array", width=64, height=48)
        a = Runner(api, orig)
        a.reset(seed=2)
        frame = orig.render()
        twin = dup(orig)  # the renderer is dropped, not copied
        b = Runner(api, twin)
        np.testing.assert_array_equal(twin.render(), frame, err_msg=name)
        _check_same(a, b, 5, seed=8)
        np.testing.assert_array_equal(twin.render(), orig.render(), err_msg=name)
        twin.close()
        orig.close()
