"""API conformance of the cooperative transport environment (PettingZoo, Gymnasium, SB3)."""

import warnings

import gymnasium
import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, state_test

import coop_env

SCENARIOS = ("teleop", "obstacle")


@pytest.mark.parametrize("n_agents", [2, 3])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_pettingzoo_suites(scenario, n_agents):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(coop_env.parallel_env(scenario, n_agents=n_agents, max_cycles=25),
                          num_cycles=50)
        parallel_seed_test(lambda: coop_env.parallel_env(
            scenario, n_agents=n_agents, max_cycles=25, randomize=True, base_noise=0.02),
            num_cycles=50)
        api_test(coop_env.env(scenario, n_agents=n_agents, max_cycles=25), num_cycles=50)
        state_test(coop_env.env(scenario, n_agents=n_agents, max_cycles=25),
                   coop_env.parallel_env(scenario, n_agents=n_agents, max_cycles=25))


def test_four_agents_build_and_step():
    env = coop_env.parallel_env("obstacle", n_agents=4, max_cycles=5)
    obs, _ = env.reset(seed=1)
    assert env.agents == ["youbot_a", "youbot_b", "youbot_c", "youbot_d"]
    obs, *_ = env.step({a: np.zeros(8) for a in env.agents})
    assert all(o.shape == (55,) and np.all(np.isfinite(o)) for o in obs.values())


def test_registries():
    p = pettingzoo.make("parallel", "coop_env/CoopTransport-Teleop-v0", max_cycles=7)
    assert p.scenario == "teleop" and p.max_cycles == 7
    a = pettingzoo.make("aec", "coop_env/CoopTransport-Obstacle-v0", n_agents=3)
    assert a.unwrapped.scenario == "obstacle" and len(a.possible_agents) == 3
    g = gymnasium.make("coop_env/CoopTransportCentral-Obstacle-v0", max_cycles=3)
    assert g.action_space.shape == (16,) and g.observation_space.shape == (110,)


@pytest.mark.parametrize("kind", ["parallel", "aec"])
@pytest.mark.parametrize("family", ["CoopTransport", "MuCorrection"])
def test_pettingzoo_ids_take_the_scenario_as_a_spec_kwarg(family, kind):
    """Every id's scenario is a spec kwarg that make(..., scenario=...) overrides, as for the
    Gymnasium ids; the CoopTransport ids used to bind it in the entry point, so that an
    override raised TypeError ("multiple values for argument 'scenario'")."""
    pid = f"coop_env/{family}-Obstacle-v0"
    assert pettingzoo.spec(kind, pid).kwargs == {"scenario": "obstacle"}
    env = pettingzoo.make(kind, pid, scenario="teleop", max_cycles=10)
    assert env.unwrapped.scenario == "teleop"
    assert pettingzoo.make(kind, pid, max_cycles=10).unwrapped.scenario == "obstacle"


def test_reimporting_coop_env_registers_nothing_twice():
    import importlib

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # PettingZoo warns "Overriding environment ..."
        importlib.reload(coop_env)
    assert pettingzoo.make("parallel", "coop_env/CoopTransport-Teleop-v0").scenario == "teleop"


@pytest.mark.parametrize("scenario", ["Teleop", "Obstacle"])
def test_central_view_check_env(scenario):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gymnasium.make(f"coop_env/CoopTransportCentral-{scenario}-v0", max_cycles=30)
        check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped)


def test_observation_layout_matches_contract():
    env = coop_env.parallel_env("obstacle", max_obstacles=4)
    idx = env.unwrapped.obs_index
    expected = [("q", 0, 5), ("qdot", 5, 10), ("base_pose", 10, 13), ("base_vel", 13, 16),
                ("object_pos", 16, 19), ("object_quat", 19, 23), ("grasp_pos", 23, 26),
                ("grasp_quat", 26, 30), ("xdot_ref", 30, 36), ("goal", 36, 39),
                ("obstacles", 39, 55)]
    assert [(k, s.start, s.stop) for k, s in idx.items()] == expected
    obs, infos = env.reset(seed=0)
    o = obs["youbot_b"]
    d, m = env.unwrapped.data, env.unwrapped.model
    np.testing.assert_allclose(o[idx["base_pose"]],
                               d.qpos[[m.joint(f"youbot_b/{j}").qposadr[0]
                                       for j in ("base_x", "base_y", "base_yaw")]])
    np.testing.assert_allclose(o[idx["object_pos"]], d.body("object").xpos)
    np.testing.assert_allclose(o[idx["goal"]], [4.0, 0.0, 0.0])
    # obstacle row: centre minus base position, radius, valid flag; then zero rows
    rows = o[idx["obstacles"]].reshape(4, 4)
    base = o[idx["base_pose"]]
    # default obstacle: halfway along b's path, shifted 0.15 m outward (scenarios.py)
    np.testing.assert_allclose(rows[0], [2.0 - base[0], -0.8075736 - 0.15 - base[1], 0.15, 1.0],
                               atol=1e-6)
    assert np.all(rows[1:] == 0)
    # grasp transform: object frame seen from the tool frame reproduces the object position
    tool = d.site("youbot_b/tool")
    np.testing.assert_allclose(tool.xpos + tool.xmat.reshape(3, 3) @ o[idx["grasp_pos"]],
                               d.body("object").xpos, atol=1e-9)
    for info in infos.values():
        assert set(info) >= {"grasp_wrench", "clearance", "collision", "time"}
        assert info["grasp_wrench"].shape == (6,)


def _markdown_tables(text: str) -> list[str]:
    """The markdown tables of a text (or docstring), indentation removed."""
    tables, current = [], []
    for line in text.splitlines() + [""]:
        if line.strip().startswith("|"):
            current.append(line.strip())
        elif current:
            tables.append("\n".join(current))
            current = []
    return tables


def test_the_documented_observation_tables_are_the_layouts():
    """docs/architecture.md and the env docstrings show the layouts the code uses."""
    from pathlib import Path

    from coop_env.layout import reach_layout, transport_layout
    from coop_env.reach import YouBotReachEnv
    from coop_env.transport_env import CoopTransportEnv

    docs = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"
    assert transport_layout(4).markdown() in _markdown_tables(docs.read_text())
    assert transport_layout(4).markdown() in _markdown_tables(CoopTransportEnv.__doc__)
    assert reach_layout(1).markdown() in _markdown_tables(YouBotReachEnv.__doc__)
    env = coop_env.parallel_env("obstacle", max_obstacles=2)
    assert env.unwrapped.obs_index == transport_layout(2).slices
    assert env.observation_space("youbot_a").shape == (transport_layout(2).size,)


def _zero(env):
    return {a: np.zeros(8) for a in env.agents}


@pytest.mark.parametrize("bad, match", [
    ({"youbot_a": np.zeros(8)}, "youbot_b"),
    ({"youbot_a": np.zeros(8), "youbot_b": np.zeros(7)}, "youbot_b.*shape"),
    ({"youbot_a": np.r_[np.nan, np.zeros(7)], "youbot_b": np.zeros(8)}, "youbot_a.*NaN"),
    ({"youbot_a": np.zeros(8), "youbot_b": np.r_[np.zeros(7), np.inf]}, "youbot_b.*inf"),
    ({"youbot_a": np.zeros(8), "youbot_b": np.zeros(8), "youbot_z": np.zeros(8)}, "youbot_z"),
    ({"youbot_a": ["x"] * 8, "youbot_b": np.zeros(8)}, "youbot_a"),
    ({"youbot_a": np.zeros(8), "youbot_b": None}, r"youbot_b.*numeric array of shape \(8,\), "
                                                  r"got NoneType"),
    ({"youbot_a": "01234567", "youbot_b": np.zeros(8)}, "youbot_a.*got str"),
    ({"youbot_a": np.zeros(8), "youbot_b": np.full(8, 0.1 + 1j)}, "youbot_b.*must be real"),
    ({"youbot_a": [0.0] * 7 + [1j], "youbot_b": np.zeros(8)}, "youbot_a.*must be real"),
    # numpy parsed these as numbers
    ({"youbot_a": np.zeros(8), "youbot_b": np.array(["1"] * 8)}, "youbot_b.*not numeric"),
    ({"youbot_a": ["0"] * 8, "youbot_b": np.zeros(8)}, "youbot_a.*not numeric"),
])
def test_bad_actions_raise_and_leave_env_usable(bad, match):
    env = coop_env.parallel_env("teleop", max_cycles=10)
    env.reset(seed=0)
    env.step(_zero(env))
    before = env.unwrapped.state().copy()
    with pytest.raises(ValueError, match=match):
        env.step(bad)
    np.testing.assert_array_equal(env.unwrapped.state(), before)
    obs, *_ = env.step(_zero(env))
    assert all(np.all(np.isfinite(o)) for o in obs.values())


@pytest.mark.parametrize("bad, match", [
    (np.r_[np.nan, np.zeros(7)], "youbot_a.*NaN"), (np.zeros(7), "youbot_a.*shape"),
    (None, "youbot_a.*got NoneType"), ("01234567", "youbot_a.*got str"),
    (np.full(8, 0.1 + 1j), "youbot_a.*must be real"),
])
def test_a_bad_aec_action_is_refused_at_its_own_step_and_leaves_the_env_usable(bad, match):
    """PettingZoo's parallel_to_aec stored the first agent's bad action and stepped the
    parallel env only at the last agent's step: the error came there, naming the first agent,
    and the stored action made every later step raise it again (only reset helped)."""
    def play(env, refuse: bool) -> list[np.ndarray]:
        env.reset(seed=0)
        out = []
        for k, agent in enumerate(env.agent_iter(6)):
            if refuse and k == 2:  # youbot_a, at the second cycle
                with pytest.raises(ValueError, match=match):
                    env.step(bad)
                assert env.agent_selection == agent  # its turn still
            env.step(np.full(8, 0.1 * k))
            out.append(env.observe("youbot_a").copy())
        return out

    for make in (coop_env.env, coop_env.raw_env):
        np.testing.assert_array_equal(play(make("teleop", max_cycles=10), True),
                                      play(make("teleop", max_cycles=10), False))
    # the parallel env's check is step's: the same error, nothing changed
    env = coop_env.parallel_env("teleop", max_cycles=10)
    env.reset(seed=0)
    before = env.state().copy()
    with pytest.raises(ValueError, match=match):
        env.check_action("youbot_a", bad)
    with pytest.raises(ValueError, match=match):
        env.step({"youbot_a": bad, "youbot_b": np.zeros(8)})
    np.testing.assert_array_equal(env.state(), before)
    with pytest.raises(ValueError, match="unknown agents"):
        env.check_action("youbot_z", np.zeros(8))


@pytest.mark.parametrize("kind", ["parallel", "central", "reach"])
def test_a_refused_nonfinite_action_leaves_the_noise_generator_as_it_was(kind):
    """With base_noise > 0 the noise used to be drawn before the NaN/inf check, so an episode
    went on differently after a refused action than without it."""
    def run(refuse_first: bool):
        if kind == "parallel":
            env = coop_env.parallel_env("teleop", base_noise=0.05)
            zero = {a: np.zeros(8) for a in env.possible_agents}
            bad = {**zero, "youbot_b": np.r_[np.zeros(7), np.nan]}
        else:
            env_id = ("coop_env/CoopTransportCentral-Teleop-v0" if kind == "central"
                      else "coop_env/YouBotReach-v0")
            env = gymnasium.make(env_id, base_noise=0.05).unwrapped
            zero = np.zeros(env.action_space.shape)
            bad = np.r_[zero[:-1], np.inf]
        env.reset(seed=0)
        if refuse_first:
            with pytest.raises(ValueError, match="NaN or inf"):
                env.step(bad)
        out = []
        for _ in range(4):
            obs = env.step(zero)[0]
            out.append(np.concatenate(list(obs.values())) if kind == "parallel" else obs)
        return np.array(out)

    np.testing.assert_array_equal(run(True), run(False))


@pytest.mark.parametrize("env_id", ["coop_env/CoopTransportCentral-Obstacle-v0",
                                    "coop_env/YouBotReach-v0", "coop_env/MuResidual-Obstacle-v0"])
def test_the_gymnasium_envs_refuse_complex_and_string_actions(env_id):
    """numpy cast them unsaid: complex values lost their imaginary part (only a ComplexWarning),
    strings were parsed ("1" -> 1.0); the parallel env refused both already."""
    env = gymnasium.make(env_id, max_cycles=20).unwrapped
    env.reset(seed=0)
    n = env.action_space.shape[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ComplexWarning is no refusal
        for bad in (np.full(n, 0.1 + 1j), np.array(["0"] * n), ["0"] * n, None):
            with pytest.raises(ValueError, match="real numbers|not numeric"):
                env.step(bad)
    env.step(np.zeros(n, env.action_space.dtype))  # still usable


def test_step_before_the_first_reset_is_refused():
    env = coop_env.parallel_env("teleop", max_cycles=10)
    with pytest.raises(ValueError, match=r"call reset\(\) first"):
        env.step({a: np.zeros(8) for a in env.possible_agents})
    env.reset(seed=0)
    env.step(_zero(env))


def test_out_of_bound_actions_are_clipped():
    e1 = coop_env.parallel_env("teleop", max_cycles=10)
    e2 = coop_env.parallel_env("teleop", max_cycles=10)
    e1.reset(seed=0)
    e2.reset(seed=0)
    big = np.array([10, -10, 10, -10, 10, 5, -5, 50.0])
    clipped = np.clip(big, e1.action_space("youbot_a").low, e1.action_space("youbot_a").high)
    o1, *_ = e1.step({"youbot_a": big, "youbot_b": np.zeros(8)})
    o2, *_ = e2.step({"youbot_a": clipped, "youbot_b": np.zeros(8)})
    np.testing.assert_array_equal(o1["youbot_a"], o2["youbot_a"])


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="scenario"):
        coop_env.parallel_env("fly")
    with pytest.raises(ValueError, match="obstacle_near"):
        coop_env.parallel_env("obstacle", obstacle_near="youbot_q")
    with pytest.raises(ValueError, match="integer multiple"):
        coop_env.parallel_env("obstacle", physics_hz=450, control_hz=100)
    with pytest.raises(ValueError, match="max_obstacles"):
        coop_env.parallel_env("obstacle", obstacles=[(1, 1, 0.1)] * 5)
    # the obstacle scenario without a row for its cylinder used to drop the cylinder unsaid
    with pytest.raises(ValueError, match="max_obstacles=0: the obstacle scenario's cylinder"):
        coop_env.parallel_env("obstacle", max_obstacles=0)
    env = coop_env.parallel_env("obstacle", max_obstacles=0, obstacles=[])  # asked for: fine
    env.reset(seed=0)
    assert env.obstacles.shape == (0, 3)
    # bool("no") is True: a string (a JSON "false" in --env-kwargs) drew randomized scenes
    for bad in ("no", "false", 1, None):
        with pytest.raises(ValueError, match="randomize must be a bool"):
            coop_env.parallel_env("obstacle", randomize=bad)
    assert coop_env.parallel_env("obstacle", randomize=np.bool_(True)).randomize is True
    with pytest.raises(ValueError, match="goal"):
        coop_env.parallel_env("obstacle", goal=(1.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="keyboard"):
        coop_env.parallel_env("teleop", reference="keyboard")
    with pytest.raises(ValueError, match="n_agents"):
        coop_env.parallel_env("teleop", n_agents=0)
    with pytest.raises(ValueError, match="n_agents must be an int.*got True"):
        coop_env.parallel_env("teleop", n_agents=True)  # bool is an int: it built one robot
    with pytest.raises(ValueError, match="max_obstacles must be a non-negative int, got True"):
        coop_env.parallel_env("teleop", max_obstacles=True)  # and one obstacle slot
    with pytest.raises(ValueError, match="max_cycles must be a positive int, got True"):
        coop_env.parallel_env("teleop", max_cycles=True)  # and a one-cycle episode
    # a string or None (a JSON "100" in --env-kwargs) was numpy's TypeError naming nothing
    for kw in ({"control_hz": "100"}, {"physics_hz": None}, {"base_noise": "0"},
               {"arm_kv": "x"}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            coop_env.parallel_env("teleop", **kw)
    with pytest.raises(ValueError, match=r"obstacles must be rows .*shape \(k, 3\).*\(1, 2\)"):
        coop_env.parallel_env("obstacle", obstacles=[(1, 2)])
    with pytest.raises(ValueError, match="obstacles must be rows"):
        coop_env.parallel_env("obstacle", obstacles=[(1, 2, 0.1), (1,)])
    with pytest.raises(ValueError, match="position_loop: unknown key 'bogus'"):
        coop_env.parallel_env("obstacle", position_loop={"bogus": 1})
    for tol in [(-1, 0), (0.05, 0.0), (0.05, np.inf), (0.05,)]:
        with pytest.raises(ValueError, match="goal_tolerance"):
            coop_env.parallel_env("obstacle", goal_tolerance=tol)
    # a NaN limit was taken: no force overload ever, and every reward NaN
    for lim in [(np.nan, 30.0), (150.0, np.nan), (np.inf, 30.0), (-1, 30.0), (150.0,)]:
        with pytest.raises(ValueError, match="wrench_limit must be .*finite and > 0"):
            coop_env.parallel_env("obstacle", wrench_limit=lim)


def test_options_that_the_scene_would_not_use_are_refused():
    # they used to be ignored: a teleop env given a goal still played the operator's profile
    with pytest.raises(ValueError, match="goal: the teleop scenario has no goal"):
        coop_env.parallel_env("teleop", goal=(4.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="profile: only the 'profile' reference"):
        coop_env.parallel_env("obstacle", profile=[(1.0, [0.1, 0, 0, 0, 0, 0])])
    with pytest.raises(ValueError, match="position_loop: only the 'position_loop' reference"):
        coop_env.parallel_env("teleop", position_loop={"gain": 1.0})
    # obstacle_near places the obstacle scenario's default cylinder: nothing to place in teleop
    # (coop-env evaluate --scenario teleop --obstacle-near ... ran as if not given) or when
    # obstacles= replaces it
    with pytest.raises(ValueError, match="obstacle_near: the teleop scenario has no default"):
        coop_env.parallel_env("teleop", obstacle_near="youbot_a")
    with pytest.raises(ValueError, match="obstacle_near: obstacles= replaces"):
        coop_env.parallel_env("obstacle", obstacle_near="youbot_a", obstacles=[(1, 2, 0.1)])
    assert coop_env.parallel_env("teleop").obstacle_near == "youbot_b"  # the default is fine
    # where the reference does use them, they are taken
    env = coop_env.parallel_env("obstacle", reference="profile",
                                profile=[(1.0, [0.1, 0, 0, 0, 0, 0])])
    assert env.reference_kind == "profile"
    assert coop_env.parallel_env("obstacle", goal=(4.0, 0.2, 0.0)).reference_kind == \
        "position_loop"


@pytest.mark.parametrize("bad", [0, -5, 640.5, "640", None])
def test_bad_frame_sizes_are_refused_at_construction(bad):
    # they used to be taken (int(640.5) silently) and fail, if at all, at the first render
    with pytest.raises(ValueError, match="width must be a positive int"):
        coop_env.parallel_env("teleop", width=bad)
    with pytest.raises(ValueError, match="height must be a positive int"):
        gymnasium.make("coop_env/YouBotReach-v0", height=bad)
    assert coop_env.parallel_env("teleop", width=320.0, height=np.int64(240)).width == 320


@pytest.mark.parametrize("tau", [0.002, 0.001, 0.0, -0.05, float("nan")])
def test_a_base_time_constant_within_one_physics_step_is_refused(tau):
    # kv = M / tau integrated at the physics step: at or below one step the base is no lag
    # at all, and the team stopped on a false arm-joint fault (obstacle, 3 robots, 0.002 s)
    with pytest.raises(ValueError, match=r"base_time_constant.*physics step 1/physics_hz = "
                                         r"0\.002 s"):
        coop_env.parallel_env("obstacle", n_agents=3, base_time_constant=tau)
    with pytest.raises(ValueError, match="base_time_constant"):
        gymnasium.make("coop_env/YouBotReach-v0", base_time_constant=tau)
    # the limit follows the physics rate
    coop_env.parallel_env("obstacle", base_time_constant=0.002, physics_hz=1000)
    with pytest.raises(ValueError, match="base_time_constant must be a number"):
        coop_env.parallel_env("obstacle", base_time_constant="fast")


def test_seeded_rollouts_are_deterministic_over_many_steps():
    def rollout(seed):
        env = coop_env.parallel_env("obstacle", max_cycles=400, randomize=True, base_noise=0.05)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(123)
        trace = [env.unwrapped.state().copy()]
        for _ in range(300):
            acts = {a: 0.2 * rng.standard_normal(8) for a in env.agents}
            obs, *_ = env.step(acts)
            if not env.agents:
                break
            trace.append(env.unwrapped.state().copy())
        return np.array(trace)

    a, b, c = rollout(5), rollout(5), rollout(6)
    assert a.shape[0] > 100
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[: len(c)][:1], c[:1])  # another seed: another layout


def test_truncation_and_time():
    env = coop_env.parallel_env("teleop", max_cycles=3)
    env.reset(seed=0)
    for _ in range(3):
        _, _, term, trunc, infos = env.step(_zero(env))
    assert all(trunc.values()) and not any(term.values())
    assert infos["youbot_a"]["time"] == pytest.approx(0.03)
    assert env.agents == []
    with pytest.raises(ValueError, match="reset"):
        env.step({})
