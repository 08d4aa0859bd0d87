"""Faults (baselines.experiments.faults, controllers.cooperation.monitor): a fault that
outlasts its detection stops the whole team within a bounded time without breaking a grasp;
a short one is ridden through; healthy sloppy teams raise no false alarm; bad specs are named;
the graceful stop (``ControllerConfig.stop_ramp``) ramps a time-out down and keeps a fault's
stop immediate."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from _linear_team import DT, cycle, setup

from baselines.experiments.episode import make_env, make_policy, run_episode
from baselines.experiments.faults import FaultInjector, parse_fault
from controllers.cooperation import ControllerConfig, Datagram, load_config
from controllers.cooperation._core import IDENTITY6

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


@pytest.mark.parametrize("spec, time, duration", [
    # an exponent's "+" was taken for the separator: T = "2e", "T and D must be numbers"
    ("base-stall:youbot_a@2e+0", 2.0, None),
    ("link-down:youbot_a@1e+1+5", 10.0, 5.0),
    ("link-down:youbot_a@1+2e+0", 1.0, 2.0),
    ("sensor-freeze:youbot_b@1e-3+1.5E-2", 0.001, 0.015),
    ("link-down:youbot_a@.5+1.", 0.5, 1.0),
])
def test_times_in_any_float_notation(spec, time, duration):
    f = parse_fault(spec, AGENTS)
    assert (f.time, f.duration) == (time, duration)
    assert parse_fault(f.spec, AGENTS) == f  # the spec it reports reads back


def test_two_freezes_of_one_robot_each_hold_its_onset_observation():
    """Two sensor-freeze faults of one robot: each holds the observation of its own onset
    (before, the one not active released the other's every cycle: nothing froze)."""
    faults = [parse_fault(s, AGENTS) for s in ("sensor-freeze:youbot_a@0.1+0.05",
                                               "sensor-freeze:youbot_a@0+0.03")]
    injector = FaultInjector(faults, AGENTS, policy=None)
    seen = [injector.observations({a: np.array([float(k)]) for a in AGENTS}, k * DT)
            for k in range(20)]
    assert [o["youbot_a"][0] for o in seen] == [0, 0, 0, 3, 4, 5, 6, 7, 8, 9, 10, 10, 10, 10,
                                                10, 15, 16, 17, 18, 19]
    assert [o["youbot_b"][0] for o in seen] == list(range(20))


def test_waiting_for_the_first_datagrams_is_no_stop():
    """A fault at t = 0 over a delayed link: the agents command zero while they wait for
    their peers' first datagrams, which the reaction counted as the team's stop at 0 s (and
    the object at rest 0.03 s later, before it had moved). The stop is the time-out's."""
    env = make_env("obstacle", max_cycles=60)
    policy = make_policy("tpik", env, seed=0, channel_delay=0.02)
    metrics, _ = run_episode(env, policy, seed=0,
                             faults=[parse_fault("link-down:youbot_b@0", AGENTS)])
    env.close()
    r = metrics["fault_reaction"]
    assert r["first_stop_after_s"] == pytest.approx(0.21, abs=0.015)
    assert r["team_stop_after_s"] >= r["first_stop_after_s"]
    assert r["object_rest_after_s"] >= r["team_stop_after_s"]


def test_a_fault_between_two_cycles_is_refused():
    """A fault that holds no control cycle was never applied, yet the report named it: it is
    refused, naming the spec; one that holds a single cycle runs."""
    env = make_env("obstacle", max_cycles=3)
    policy = make_policy("tpik", env)
    with pytest.raises(ValueError, match="link-down:youbot_a@0.001\\+0.001.*never act"):
        run_episode(env, policy, seed=0,
                    faults=[parse_fault("link-down:youbot_a@1e-3+1e-3", AGENTS)])
    FaultInjector([parse_fault("link-down:youbot_a@0.005+0.01", AGENTS),
                   parse_fault("sensor-freeze:youbot_b@0.01+0.005", AGENTS)], AGENTS, policy)


def test_link_down_needs_a_channel():
    env = make_env("obstacle", max_cycles=5)
    with pytest.raises(ValueError, match="no channel"):
        run_episode(env, make_policy("noncoop", env), seed=0,
                    faults=[parse_fault("link-down:youbot_a@0", AGENTS)])


# ---------------------------------------------------------------------------------------------
# The graceful stop (ControllerConfig.stop_ramp), on the linear stand-in layer of test_policy:
# its Ac solution tracks the given twist exactly, so J_i ydot_i is what agent i commands
# ---------------------------------------------------------------------------------------------
RAMP = 0.2  # [s], 20 cycles


def _staggered_stops(stop_ramp, cycles=60):
    """b's radio dies after cycle 4: a times out, b hears a's stop one cycle later. Returns
    the agents, the commanded tool twists (cycles, 2, 6) and the times."""
    agents, ch, Js, _, obs = setup(2, timeout=0.05, stop_ramp=stop_ramp)
    twists, times = [], []
    for k in range(cycles):
        if k == 5:
            ch.set_loss(1.0, sender="youbot_b")
        out = cycle(agents, ch, obs, k * DT)
        twists.append([J @ y for J, y in zip(Js, out, strict=True)])
        times.append(k * DT)
    return agents, np.array(twists), np.array(times)


def test_the_graceful_stop_bounds_the_mismatch_of_staggered_stops():
    agents, x, t = _staggered_stops(RAMP)
    a, b = agents
    assert a.stop_cause == "timeout: youbot_b" and b.stop_cause == "peer stopped: youbot_a"
    assert math.isclose(b.stop_time - a.stop_time, DT)  # staggered by one cycle
    ref = x[int(round(a.stop_time / DT)) - 1, 0]  # what both tracked last (the same data)
    np.testing.assert_allclose(x[int(round(a.stop_time / DT)) - 1, 1], ref, atol=1e-12)
    mismatch = np.linalg.norm(x[:, 0] - x[:, 1], axis=1)
    # the agents decay the same velocity a cycle apart: they differ by |v| dt / T at most
    # (the paper's stop: |v|, one agent at zero and the other at full speed)
    assert mismatch.max() <= np.linalg.norm(ref) * DT / RAMP * (1 + 1e-9) + 1e-12
    for i, ag in enumerate(agents):
        for k, tk in enumerate(t):
            if tk < ag.stop_time - 1e-9:
                continue
            scale = 1.0 - (tk - ag.stop_time) / RAMP
            if scale > 1e-9:  # the ramp: the last velocity scaled down linearly
                np.testing.assert_allclose(x[k, i], scale * ref, atol=1e-12)
            else:  # reached zero by T, and zero for good
                assert not x[k, i].any(), (ag.name, tk)
    assert not x[-1].any() and t[-1] > b.stop_time + RAMP


def test_no_ramp_is_the_papers_immediate_stop():
    agents, x, t = _staggered_stops(0.0)
    _, x_ramp, _ = _staggered_stops(RAMP)
    for i, ag in enumerate(agents):
        k = int(round(ag.stop_time / DT))
        assert not x[k:, i].any()  # zeros from the stop cycle on, exactly
        np.testing.assert_array_equal(x[:k, i], x_ramp[:k, i])  # the same until then
    mismatch = np.linalg.norm(x[:, 0] - x[:, 1], axis=1)
    assert mismatch.max() > 0.5 * np.linalg.norm(x[4, 0])  # one stopped, the other at speed


def test_a_fault_stop_is_immediate_and_cuts_a_ramp():
    agents, ch, Js, _, obs = setup(2, timeout=0.05, stop_ramp=RAMP)
    a, b = agents
    for k in range(5):
        cycle(agents, ch, obs, k * DT)
    ch.set_loss(1.0, sender="youbot_b")
    k = 5
    while not a.stopped:
        out = cycle(agents, ch, obs, k * DT)
        k += 1
    assert np.any(out[0]) and not a.fault_stop  # a time-out: a ramps down
    # b's monitor stops b on a fault: its datagram says so, and a stops at once
    dg = Datagram("youbot_b", 10_000, 10_000, k * DT, np.zeros(6), IDENTITY6,
                  cooperating=False, fault_stop=True)
    a.send(obs, k * DT)
    np.testing.assert_array_equal(a.act(obs, [dg], k * DT), np.zeros(8))
    assert a.fault_stop and a.send(obs, (k + 1) * DT).fault_stop  # and tells the others
    np.testing.assert_array_equal(a.act(obs, [], (k + 1) * DT), np.zeros(8))
    # a cooperating agent that hears a fault stop does not ramp either
    agents, ch, _, _, obs = setup(2, stop_ramp=RAMP)
    for k in range(3):
        cycle(agents, ch, obs, k * DT)
    a = agents[0]
    a.send(obs, 3 * DT)
    np.testing.assert_array_equal(a.act(obs, [dg], 3 * DT), np.zeros(8))
    assert a.stop_cause == "peer stopped: youbot_b" and a.fault_stop


def test_the_graceful_stop_keeps_a_stall_stop_immediate_on_the_env():
    """A base stall stops the team as without the ramp (the monitor's fault is a fault
    stop, which the peer obeys at once), to the bit."""
    _, r0, _ = _run("base-stall:youbot_b@2")
    _, r1, _ = _run("base-stall:youbot_b@2", config=ControllerConfig(stop_ramp=0.5))
    assert r1 == r0


def test_the_graceful_stop_brings_a_silent_team_to_rest_on_the_env():
    m, r, policy = _run("link-down:youbot_b@2", config=ControllerConfig(stop_ramp=0.5))
    assert m["cooperation_stopped"] and not m["grasp_broken"] and not m["collision"]
    # the time-out (0.2 s and a cycle), then the ramp, then zero for good
    assert 0.5 < r["team_stop_after_s"] <= 0.22 + 0.5 + 0.01
    assert r["object_rest_after_s"] <= r["team_stop_after_s"] + 0.5
    assert r["internal_force_max_after_N"] < 15.0
    assert not any(ag.fault_stop for ag in policy.cooperative_agents)


@pytest.mark.parametrize("value", [-0.1, float("nan"), float("inf"), "abc", None])
def test_bad_stop_ramps_are_named(value):
    with pytest.raises(ValueError, match="stop_ramp"):
        ControllerConfig(stop_ramp=value)
    with pytest.raises(ValueError, match="stop_ramp"):
        load_config({"stop_ramp": value})


def test_the_stop_ramp_config_loads():
    root = Path(__file__).resolve().parents[1]
    assert load_config(root / "docs/results/configs/stop_ramp_0.5.json").stop_ramp == 0.5
    assert ControllerConfig().stop_ramp == 0.0
