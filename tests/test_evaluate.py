"""baselines.experiments: the evaluate CLI's JSON and trace, the metrics and their summary,
the policy factory."""

from __future__ import annotations

import json

import numpy as np
import pytest

from baselines.experiments import episode as ep
from baselines.experiments import evaluate as ev
from baselines.experiments.metrics import summarize
from controllers.cooperation import ControllerConfig


def test_the_trace_goes_to_the_path_given_even_without_npz(tmp_path):
    # numpy's savez_compressed appends ".npz" to a name without it: --trace run/trace wrote
    # run/trace.npz, and the file asked for did not exist
    tr = tmp_path / "trace"
    assert ev.main(["--max-cycles", "3", "--trace", str(tr), "--no-progress"]) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["trace"]
    with np.load(tr) as data:
        assert len(data.files) > 0


def test_cli_writes_json_and_trace(tmp_path):
    js, tr = tmp_path / "out.json", tmp_path / "trace.npz"
    rc = ev.main(["--scenario", "obstacle", "--policy", "tpik", "--episodes", "2", "--seed", "5",
                  "--max-cycles", "40", "--json", str(js), "--trace", str(tr), "--no-progress"])
    assert rc == 0
    data = json.loads(js.read_text())
    eps = data["episodes"]
    assert [e["seed"] for e in eps] == [5, 6]
    for key in ("success", "collision", "grasp_broken", "cooperation_stopped", "time_to_goal_s",
                "min_clearance_m", "min_manipulability", "grasp_force_max_N",
                "grasp_force_rms_N", "internal_force_max_N", "internal_force_rms_N",
                "internal_force_mean_N", "tool_velocity_mismatch_max", "leader_share"):
        assert key in eps[0], key
    assert set(eps[0]["min_clearance_m"]) == {"youbot_a", "youbot_b"}
    assert eps[0]["time_to_goal_s"] is None and eps[0]["end_reason"] == "max_cycles"
    assert abs(sum(eps[0]["leader_share"].values()) - 1.0) < 1e-12
    s = data["summary"]
    assert s["episodes"] == 2 and s["success_rate"] == 0.0
    assert np.isclose(s["internal_force_max_N"],
                      np.mean([e["internal_force_max_N"] for e in eps]))
    t = np.load(tr)
    T, N = 40, 2
    shapes = {"t": (T,), "xdot_ref": (T, 6), "xdot_noncoop": (T, N, 6), "xdot_coop": (T, 6),
              "mu": (T, N), "error_norm": (T, N), "act_manipulability": (T, N),
              "act_obstacle": (T, N), "act_joint_limits": (T, N), "internal_force": (T, N),
              "grasp_force": (T, N),
              "clearance": (T, N), "object_pos": (T, 3), "xdot_arm": (T, 6)}
    for k, shape in shapes.items():
        assert t[k].shape == shape, k
        assert np.all(np.isfinite(t[k])), k
    np.testing.assert_allclose(np.diff(t["t"]), 0.01)
    assert list(t["agents"]) == ["youbot_a", "youbot_b"]
    # trace and metrics agree, and the internal force is the grasp force less the load share
    assert np.isclose(t["internal_force"].max(), eps[0]["internal_force_max_N"])
    assert np.isclose(t["grasp_force"].max(), eps[0]["grasp_force_max_N"])
    F = t["grasp_wrench"][:, :, :3]
    np.testing.assert_allclose(t["internal_force"],
                               np.linalg.norm(F - F.mean(axis=1, keepdims=True), axis=2),
                               atol=1e-12)
    np.testing.assert_allclose(t["grasp_force"], np.linalg.norm(F, axis=2), atol=1e-12)
    assert np.isclose(t["clearance"][:, 1].min(), eps[0]["min_clearance_m"]["youbot_b"])
    # the continuity metric, recomputed from the trace: the per-cycle change of the cooperative
    # velocity's linear part beyond the reference's (the first cycle waits for the peers)
    coop = t["cooperating"].all(axis=1)
    dev = t["xdot_coop"][:, :3] - t["xdot_ref"][:, :3]
    both = coop[1:] & coop[:-1]
    jumps = np.linalg.norm(np.diff(dev, axis=0), axis=1)[both]
    assert jumps.size > 30
    assert np.isclose(eps[0]["xdot_coop_jump_max"], jumps.max(), rtol=0, atol=1e-12)
    assert eps[0]["xdot_coop_jump_max"] > 0
    k = int(np.flatnonzero(both)[np.argmax(jumps)]) + 1
    assert np.isclose(eps[0]["xdot_coop_jump_time_s"], t["t"][k])
    assert np.isclose(s["worst_xdot_coop_jump"], max(e["xdot_coop_jump_max"] for e in eps))


def test_run_episode_is_deterministic_and_seeded():
    env = ep.make_env("obstacle", max_cycles=30, randomize=True)
    pol = ep.make_policy("tpik", env, channel_loss=0.3)
    m1, t1 = ep.run_episode(env, pol, seed=3, record_trace=True)
    m2, t2 = ep.run_episode(env, pol, seed=3, record_trace=True)
    m3, _ = ep.run_episode(env, pol, seed=4)
    assert m1 == m2
    np.testing.assert_array_equal(t1["xdot_coop"], t2["xdot_coop"])
    assert m3["internal_force_max_N"] != m1["internal_force_max_N"]


def test_the_release_limit_starts_every_episode_afresh():
    # the held activations belong to one episode: a policy played twice on the same seed gives
    # the same run, although the first run ends with both manipulability tasks partly active
    env = ep.make_env("teleop", max_cycles=400)
    pol = ep.make_policy("tpik", env)
    m1, t1 = ep.run_episode(env, pol, seed=0, record_trace=True)
    assert t1["act_manipulability"][-1].min() > 0.1
    m2, t2 = ep.run_episode(env, pol, seed=0, record_trace=True)
    assert m1 == m2
    np.testing.assert_array_equal(t1["act_manipulability"], t2["act_manipulability"])


def test_summarize_rates_and_means():
    base = {"success": True, "collision": False, "grasp_broken": False,
            "cooperation_stopped": False, "time_to_goal_s": 10.0, "duration_s": 10.0,
            "grasp_force_max_N": 4.0, "grasp_force_rms_N": 3.0,
            "internal_force_max_N": 1.0, "internal_force_rms_N": 0.5,
            "internal_force_mean_N": 0.4,
            "tool_velocity_mismatch_max": 0.1, "tool_velocity_mismatch_mean": 0.01,
            "path_deviation_max_m": 0.1, "min_clearance_m": {"a": 0.2},
            "min_manipulability": {"a": 0.004}, "leader_share": {"a": 1.0},
            "max_act_manipulability": {"a": 0.5}, "max_act_obstacle": {"a": 0.5}}
    other = dict(base, success=False, time_to_goal_s=None, internal_force_max_N=8.0,
                 min_clearance_m={"a": 0.1})
    s = summarize([base, other])
    assert s["success_rate"] == 0.5 and s["collision_rate"] == 0.0
    assert s["time_to_goal_s"] == 10.0  # over the episodes that reached the goal
    assert s["internal_force_max_N"] == 4.5
    assert np.isclose(s["min_clearance_m"]["a"], 0.15) and s["worst_clearance_m"] == 0.1
    with pytest.raises(ValueError, match="no episodes"):
        summarize([])


def test_bad_input_errors():
    env = ep.make_env("obstacle", max_cycles=5)
    with pytest.raises(ValueError, match="unknown policy"):
        ep.make_policy("greedy", env)
    with pytest.raises(ValueError, match="PATH"):
        ep.make_policy("residual:", env)
    with pytest.raises(ValueError, match="scenario"):
        ep.make_env("reach")
    with pytest.raises(ValueError, match="episodes"):
        ev.evaluate("obstacle", "tpik", 0, 0)
    assert ev.main(["--scenario", "obstacle", "--episodes", "0"]) == 2
    assert ev.main(["--scenario", "obstacle", "--policy", "nope", "--no-progress",
                    "--max-cycles", "2"]) == 2


def test_cli_dispatch_and_reach_delegation(monkeypatch):
    """``coop-env evaluate`` reaches this module; ``--scenario reach`` goes to
    baselines.experiments.evaluate_reach.main with the other arguments."""
    from baselines import cli

    seen = {}
    import baselines.experiments.evaluate_reach as er

    monkeypatch.setattr(er, "main", lambda argv: seen.setdefault("argv", argv) and 0)
    assert cli.main(["evaluate", "--scenario", "reach", "--episodes", "3"]) == 0
    assert seen["argv"] == ["--episodes", "3"]


def test_residual_spec_is_delegated(monkeypatch):
    import baselines.rl.residual as res

    env = ep.make_env("obstacle", max_cycles=5)
    calls = {}
    monkeypatch.setattr(res, "make_residual_policy",
                        lambda path, e, **kw: calls.update(path=path, env=e, kw=kw) or "P")
    assert ep.make_policy("residual:run/model.zip", env, mu0=0.2) == "P"
    assert calls == {"path": "run/model.zip", "env": env, "kw": {"mu0": 0.2}}


def test_three_agents_and_lossy_channel_through_evaluate():
    res = ev.evaluate("teleop", "tpik", 1, 0, n_agents=3, channel_loss=0.2, channel_delay=0.01,
                      channel_jitter=0.01, max_cycles=60, progress=False, record_trace=True)
    tr = res["trace"]
    assert tr["mu"].shape == (60, 3) and tr["xdot_noncoop"].shape == (60, 3, 6)
    assert set(res["episodes"][0]["leader_share"]) == {"youbot_a", "youbot_b", "youbot_c"}
    assert not res["episodes"][0]["cooperation_stopped"]


def test_cli_no_arm_agreement_runs_the_paper_as_stated(tmp_path):
    """The start-up transient (reference step, resting bases): the paper's Algorithm 2 lets the
    arms' commanded twists differ; the default arm agreement keeps them together."""
    mm = {}
    for flag in ([], ["--no-arm-agreement"]):
        js = tmp_path / f"out{len(flag)}.json"
        assert ev.main(["--scenario", "obstacle", "--max-cycles", "20", "--json", str(js),
                        "--no-progress", "--no-reference-accel", *flag]) == 0
        mm[bool(flag)] = json.loads(js.read_text())["episodes"][0]["tool_velocity_mismatch_max"]
    assert mm[True] > 0.15 and mm[False] < 0.25 * mm[True]
    assert ev.main(["--policy", "residual:x.zip", "--no-arm-agreement", "--no-progress"]) == 2


def test_driver_limits_reach_the_env_and_the_scripted_controller(tmp_path, monkeypatch):
    """``--driver-limits`` sets the env's ``arm_limits``; a scripted policy on such an env puts
    its joint-limit task on the same set (its blocked-joint test too), unless its config names
    a set; on the default env its config stays the defaults."""
    import coop_env
    from controllers import ScriptedPolicy
    from controllers.cooperation import DEFAULT_CONFIG, ControllerConfig
    from controllers.youbot.params import DRIVER_JOINT_UPPER, JOINT_UPPER

    seen = {}
    real = ev.evaluate

    def spy(*a, **kw):
        seen.update(env=kw["env_kwargs"])
        return real(*a, **kw)

    monkeypatch.setattr(ev, "evaluate", spy)
    js = tmp_path / "d.json"
    assert ev.main(["--scenario", "teleop", "--max-cycles", "20", "--driver-limits",
                    "--json", str(js), "--no-progress"]) == 0
    assert seen["env"]["arm_limits"] == "driver"
    assert json.loads(js.read_text())["episodes"][0]["end_reason"] in ("max_cycles", "goal")

    driver_env = coop_env.parallel_env("teleop", arm_limits="driver")
    pol = ScriptedPolicy(driver_env, "tpik")
    assert pol.config.task_params["joint_limits"]["limits"] == "driver"
    np.testing.assert_array_equal(pol.tpiks[0].joint_upper, DRIVER_JOINT_UPPER)
    mech = ControllerConfig(task_params={"joint_limits": {"limits": "mechanical"}})
    np.testing.assert_array_equal(
        ScriptedPolicy(driver_env, "tpik", config=mech).tpiks[0].joint_upper, JOINT_UPPER)
    assert ScriptedPolicy(coop_env.parallel_env("teleop"), "tpik").config == DEFAULT_CONFIG


@pytest.mark.parametrize("scenario, now, before", [("teleop", 0.006, 0.011),
                                                    ("obstacle", 0.025, 0.030)])
def test_the_release_limit_spreads_the_manipulability_level_s_exit(scenario, now, before):
    # docs/results/continuity.md: the manipulability activation falls at most 0.2 per second
    # (the default), so the tool-velocity level takes its weak direction back over half a
    # second. Measured: teleop 0.0120 -> 0.0044 m/s per cycle (within the 0.01 target), the
    # obstacle run 0.0342 -> 0.0203 (its largest jump is then the wrist's joint-limit entry)
    env = ep.make_env(scenario)
    metrics, _ = ep.run_episode(env, ep.make_policy("tpik", env), seed=0)
    assert metrics["success"] and not metrics["collision"]
    assert 0 < metrics["xdot_coop_jump_max"] <= now
    old = ep.make_policy("tpik", env, config=ControllerConfig(
        task_params={"manipulability": {"release_rate": None}}))
    unlimited, _ = ep.run_episode(env, old, seed=0)
    assert unlimited["xdot_coop_jump_max"] > before
    # it only ever keeps the task more active: the arms' smallest manipulability is no lower
    assert min(metrics["min_manipulability"].values()) >= \
        min(unlimited["min_manipulability"].values()) - 2e-4


@pytest.mark.parametrize("scenario", ["obstacle", "teleop"])
def test_smooth_profile_meets_the_continuity_target_in_the_paper_scenarios(scenario):
    # docs/results/continuity.md: the wider manipulability and joint-limit bands slow the
    # activations that make the tool-velocity level give up its weak direction, so the paper's
    # scenarios keep xdot_coop_jump_max within 0.01 m/s per cycle (the default: 0.020 and 0.004)
    from controllers.cooperation import load_config

    cfg = load_config(ep.config_file("smooth"))
    assert cfg.task_params["manipulability"]["delta"] == 0.012
    assert cfg.task_params["joint_limits"]["delta"] == 0.5
    env = ep.make_env(scenario)
    metrics, _ = ep.run_episode(env, ep.make_policy("tpik", env, config=cfg), seed=0)
    assert metrics["success"] and not metrics["collision"]
    assert 0 < metrics["xdot_coop_jump_max"] <= 0.01
    # the manipulability task stays in charge: the arms keep further from the singular poses
    assert min(metrics["min_manipulability"].values()) > 0.008
