"""Faults (baselines.experiments.faults, controllers.cooperation.monitor): a fault that
outlasts its detection stops the whole team within a bounded time without breaking a grasp;
a short one is ridden through; healthy sloppy teams raise no false alarm; bad specs are named."""

from __future__ import annotations

import pytest

from baselines.experiments.episode import make_env, make_policy, run_episode
from baselines.experiments.faults import parse_fault

AGENTS = ["youbot_a", "youbot_b"]
T = 2.0  # fault onset [s]


def _run(*specs, cycles=450, **policy_kw):
    env = make_env("obstacle", max_cycles=cycles)
    policy = make_policy("tpik", env, seed=0, **policy_kw)
    faults = [parse_fault(s, AGENTS) for s in specs]
    metrics, _ = run_episode(env, policy, seed=0, faults=faults)
    env.close()
    return metrics, metrics["fault_reaction"], policy


@pytest.mark.parametrize("spec, detector, bound", [
    ("base-stall:youbot_b@2", ("youbot_b", "base"), 0.4),
    ("sensor-freeze:youbot_a@2+1", ("youbot_a", "sensor"), 0.1),
    ("link-down:youbot_b@2", None, 0.22),  # the channel time-out (0.2 s) and one cycle
])
def test_a_lasting_fault_stops_the_team_in_bounded_time(spec, detector, bound):
    m, r, policy = _run(spec)
    assert m["cooperation_stopped"] and not m["grasp_broken"]
    assert r["team_stop_after_s"] is not None and r["team_stop_after_s"] <= bound
    assert r["object_rest_after_s"] is not None and r["object_rest_after_s"] <= bound + 1.0
    assert r["internal_force_max_after_N"] < 15.0
    # every episode's JSON says who stopped first, why and when: the detector on its own
    # fault, the other agent on the detector's stop (or both on the silent link's time-out)
    stops = m["stops"]
    assert set(stops) == set(AGENTS)
    assert all(T <= v["time_s"] <= T + bound for v in stops.values())
    if detector is not None:
        who, what = detector
        assert r["detected"][who]["fault"] == what
        other = next(a for a in AGENTS if a != who)
        assert stops[who]["cause"] == f"fault: {what}"
        assert stops[other]["cause"] == f"peer stopped: {who}"
        assert stops[other]["time_s"] >= stops[who]["time_s"]  # ideal channel: same cycle
    else:
        assert r["detected"]["youbot_a"]["timed_out"] == ["youbot_b"]
        assert stops["youbot_a"]["cause"] == "timeout: youbot_b"


@pytest.mark.parametrize("spec", ["link-down:youbot_b@2+0.1", "sensor-freeze:youbot_a@2+0.03"])
def test_a_short_fault_is_ridden_through(spec):
    m, r, _ = _run(spec)
    assert not m["cooperation_stopped"] and r["team_stop_after_s"] is None
    assert m["stops"] == {}
    assert r["internal_force_max_after_N"] < 4.0  # as without the fault (3.0 N)


def test_a_stalled_arm_joint_stops_the_team_before_a_grasp_breaks():
    m, r, _ = _run("arm-stall:youbot_b:2@2", cycles=650)
    assert m["cooperation_stopped"] and not m["grasp_broken"]
    assert r["detected"]["youbot_b"]["fault"] == "arm joint 2"
    assert r["team_stop_after_s"] <= 3.0


def test_healthy_sloppy_teams_raise_no_false_alarm():
    env = make_env("obstacle", n_agents=3, randomize=True, base_time_constant=0.25,
                   base_noise=0.03, max_cycles=700)
    policy = make_policy("tpik", env, seed=1, channel_delay=0.05, channel_jitter=0.01,
                         channel_loss=0.3)
    m, _ = run_episode(env, policy, seed=1)
    assert m["cycles"] == 700 and not m["collision"]  # it ran: not ended at the start
    assert not m["cooperation_stopped"]
    assert all(ag.fault is None for ag in policy.cooperative_agents)


@pytest.mark.parametrize("spec, match", [
    ("base-stall:youbot_c@1", "unknown agent 'youbot_c'"),
    ("brake:youbot_a@1", "unknown kind 'brake'"),
    ("base-stall:youbot_a", "expected KIND:AGENT@T"),
    ("arm-stall:youbot_a@1", "needs a joint"),
    ("arm-stall:youbot_a:7@1", "joint must be 0..4"),
    ("link-down:youbot_a@1+0", "D > 0"),
    ("base-stall:youbot_a@1+2", "lasts for good"),
    ("link-down:youbot_a:2@1", "only arm-stall takes a joint"),
])
def test_bad_specs_are_named(spec, match):
    with pytest.raises(ValueError, match=match):
        parse_fault(spec, AGENTS)


def test_link_down_needs_a_channel():
    env = make_env("obstacle", max_cycles=5)
    with pytest.raises(ValueError, match="no channel"):
        run_episode(env, make_policy("noncoop", env), seed=0,
                    faults=[parse_fault("link-down:youbot_a@0", AGENTS)])
