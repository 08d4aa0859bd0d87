"""What RL clients rely on: infos they can batch (same keys from reset on, numbers only, no
shared arrays) and the ``obs_dtype`` option (float32 for learners, float64 for the controllers).
"""

from __future__ import annotations

import itertools
import warnings

import gymnasium
import numpy as np
import pytest

import coop_env
from coop_env.central import TEAM_INFO_KEYS
from coop_env.transport_env import END_REASONS, REWARD_TERMS


def _numeric(v) -> bool:
    if isinstance(v, np.ndarray):
        return v.dtype.kind in "fib" and v.dtype != object
    return type(v) in (bool, int, float)


def _arrays(info: dict) -> list[np.ndarray]:
    return [v for v in info.values() if isinstance(v, np.ndarray)]


def _no_sharing(arrays: list[np.ndarray]) -> None:
    for a, b in itertools.combinations(arrays, 2):
        assert not np.shares_memory(a, b)


def test_parallel_infos_have_the_same_numeric_keys_and_own_arrays_to_the_end():
    env = coop_env.parallel_env("obstacle", max_cycles=8)
    obs, infos = env.reset(seed=0)
    keys = set(infos["youbot_a"])
    assert keys >= {f"reward_{t}" for t in REWARD_TERMS} | {"end_reason", "collision", "time"}
    seen: list[np.ndarray] = []
    last = infos
    while env.agents:
        for info in last.values():
            assert set(info) == keys and all(_numeric(v) for v in info.values())
        arrays = [a for info in last.values() for a in _arrays(info)]
        _no_sharing(arrays + seen)  # not between agents, nor with an earlier step's
        seen += arrays
        obs, _, _, _, last = env.step({a: np.zeros(8) for a in env.agents})
    assert END_REASONS[last["youbot_a"]["end_reason"]] == "max_cycles"
    assert last["youbot_a"]["end_reason"] == last["youbot_b"]["end_reason"]


def test_central_info_is_flat_stacked_and_the_same_from_reset_on():
    env = gymnasium.make("coop_env/CoopTransportCentral-Obstacle-v0", max_cycles=5)
    _, info = env.reset(seed=0)
    keys = set(info)
    assert "agents" not in keys and set(TEAM_INFO_KEYS) <= keys
    assert info["grasp_wrench"].shape == (2, 6) and info["collision"].shape == (2,)
    assert info["collision"].dtype == bool and info["object_twist"].shape == (6,)
    par = env.unwrapped.par
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(16, np.float32))
        done = term or trunc
        assert set(info) == keys and all(_numeric(v) for v in info.values())
        _no_sharing(_arrays(info))
        assert info["grasp_force"].tolist() == [float(f) for f in par._forces[0]]
    assert END_REASONS[info["end_reason"]] == "max_cycles"


@pytest.mark.parametrize("env_id", ["coop_env/YouBotReach-v0", "coop_env/MuResidual-Obstacle-v0"])
def test_gymnasium_infos_have_the_same_numeric_keys_from_reset_on(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gymnasium.make(env_id, max_cycles=15)
    _, info = env.reset(seed=0)
    keys = set(info)
    assert {"end_reason", "time"} <= keys and info["end_reason"] == 0
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
        done = term or trunc
        assert set(info) == keys and all(_numeric(v) for v in info.values()), info
        _no_sharing(_arrays(info))
    assert info["end_reason"] > 0


def test_obs_dtype_defaults_float64_for_the_controllers_float32_for_learners():
    par = coop_env.parallel_env("teleop")
    assert par.observation_space("youbot_a").dtype == np.float64
    assert par.action_space("youbot_a").dtype == np.float64
    central = gymnasium.make("coop_env/CoopTransportCentral-Teleop-v0")
    assert central.observation_space.dtype == np.float32 == central.action_space.dtype
    assert gymnasium.make("coop_env/MuResidual-Teleop-v0").observation_space.dtype == np.float32
    assert gymnasium.make("coop_env/YouBotReach-v0").observation_space.dtype == np.float64


def test_obs_dtype_float32_rounds_the_float64_values_and_accepts_both_action_dtypes():
    e64 = coop_env.parallel_env("obstacle", max_cycles=20)
    e32 = coop_env.parallel_env("obstacle", max_cycles=20, obs_dtype="float32")
    assert e32.observation_space("youbot_a").dtype == np.float32
    assert e32.action_space("youbot_a").dtype == np.float32
    o64, _ = e64.reset(seed=1)
    o32, _ = e32.reset(seed=1)
    # float32 actions into a float64 env: taken exactly as their float64 values
    f32_in = coop_env.parallel_env("obstacle", max_cycles=20)
    f64_in = coop_env.parallel_env("obstacle", max_cycles=20)
    f32_in.reset(seed=1)
    f64_in.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(10):
        for a in o64:
            assert o32[a].dtype == np.float32 and e32.observation_space(a).contains(o32[a])
            np.testing.assert_array_equal(o32[a], o64[a].astype(np.float32))
        act = {a: rng.uniform(-0.5, 0.5, 8) for a in e64.agents}
        o64, *_ = e64.step(act)
        o32, *_ = e32.step(act)
        act32 = {a: v.astype(np.float32) for a, v in act.items()}
        p32, *_ = f32_in.step(act32)
        p64, *_ = f64_in.step({a: v.astype(np.float64) for a, v in act32.items()})
        for a in p32:
            np.testing.assert_array_equal(p32[a], p64[a])
    central = gymnasium.make("coop_env/CoopTransportCentral-Teleop-v0", obs_dtype="float64")
    obs, _ = central.reset(seed=0)
    assert obs.dtype == np.float64 and central.observation_space.contains(obs)
    obs, *_ = central.step(np.zeros(16, np.float32))  # a float32 action in a float64 space
    assert obs.dtype == np.float64
    res = gymnasium.make("coop_env/MuResidual-Teleop-v0", obs_dtype="float64", max_cycles=10)
    obs, _ = res.reset(seed=0)
    assert obs.dtype == np.float64 and np.array_equal(obs, obs.astype(np.float32))
    reach = gymnasium.make("coop_env/YouBotReach-v0", obs_dtype="float32")
    obs, _ = reach.reset(seed=0)
    assert obs.dtype == np.float32 and reach.observation_space.contains(obs)


@pytest.mark.parametrize("bad", ["float16", "int32", "double precision", None])
def test_bad_obs_dtype_is_a_one_line_error(bad):
    with pytest.raises(ValueError, match="obs_dtype must be one of"):
        coop_env.parallel_env("teleop", obs_dtype=bad)
    with pytest.raises(ValueError, match="obs_dtype must be one of"):
        gymnasium.make("coop_env/CoopTransportCentral-Teleop-v0", obs_dtype=bad)


GYM_IDS = ["coop_env/CoopTransportCentral-Obstacle-v0", "coop_env/MuResidual-Teleop-v0",
           "coop_env/YouBotReach-v0"]


@pytest.mark.parametrize("env_id", GYM_IDS)
def test_np_random_seed_reports_the_reset_seed(env_id):
    """Gymnasium's ``env.np_random_seed`` (and a vector env's, per copy) is the seed of the last
    seeded reset; the reach env used to assign ``np_random`` directly, which reads -1."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gymnasium.make(env_id, max_cycles=15)
        env.reset(seed=5)
        assert env.unwrapped.np_random_seed == 5
        env.reset()  # an unseeded reset keeps the generator and its seed
        assert env.unwrapped.np_random_seed == 5
        env.reset(seed=7)
        assert env.np_random_seed == 7
        vec = gymnasium.make_vec(env_id, num_envs=2, max_cycles=15)
        vec.reset(seed=3)
        assert vec.np_random_seed == (3, 4)
        vec.close()
