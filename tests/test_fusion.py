"""The delay-consistent fusion (controllers.cooperation.agent): agents that fuse the same
control cycle compute bitwise the same cooperative velocity; on an ideal channel it is the
paper's rule; cycle stamps that do not line up fall back to the latest datagrams."""

from __future__ import annotations

import numpy as np
import pytest
from _linear_team import cycle, setup

import coop_env
from controllers import ControllerConfig, Datagram, ScriptedPolicy
from controllers.cooperation._core import IDENTITY6
from controllers.cooperation.agent import HISTORY, history_cycles
from coop_env.transport_env import END_REASONS


def _run(n_agents, fusion, cycles, **channel):
    env = coop_env.parallel_env("obstacle", n_agents=n_agents, randomize=True)
    obs, _ = env.reset(seed=11)
    pol = ScriptedPolicy(env, "tpik", config=ControllerConfig(fusion=fusion), seed=3, **channel)
    pol.reset(obs, seed=3)
    out = []
    for _ in range(cycles):
        act = pol.act(obs)
        out.append((act, [ag.record for ag in pol.cooperative_agents]))
        obs, *_ = env.step(act)
    return out, pol


def test_consistent_fusion_is_the_paper_rule_on_an_ideal_channel():
    a, _ = _run(2, "consistent", 120)
    b, _ = _run(2, "latest", 120)
    for (act_a, recs), (act_b, _) in zip(a, b, strict=True):
        for k in act_a:
            np.testing.assert_array_equal(act_a[k], act_b[k])
        assert all(r.fusion_age == 0 for r in recs if r.cooperating)


@pytest.mark.parametrize("n_agents", [2, 3])
def test_agents_fusing_the_same_cycle_agree_bitwise(n_agents):
    channel = dict(channel_delay=0.03, channel_jitter=0.01, channel_loss=0.2)
    out, pol = _run(n_agents, "consistent", 150, **channel)
    same = 0
    for _, recs in out:
        fused = {}
        for r in recs:
            if r.cooperating and r.fusion_cycle is not None:
                fused.setdefault(r.fusion_cycle, []).append(r)
        for group in fused.values():
            for r in group[1:]:
                np.testing.assert_array_equal(r.step.xtilde, group[0].step.xtilde)
                np.testing.assert_array_equal(r.xdot_arm, group[0].xdot_arm)
                same += 1
    assert same > 50
    assert not pol.stopped
    ages = [r.fusion_age for _, recs in out for r in recs if r.cooperating]
    assert min(ages) >= 3  # 30 ms of delay: the team fuses a cycle at least 3 cycles old
    # no common cycle only while the first datagrams come in over the lossy links
    assert all(r.fusion_cycle is not None for _, recs in out[20:] for r in recs)
    assert sum(ag.fusion_fallbacks for ag in pol.cooperative_agents) <= 3 * n_agents
    # the paper's rule on the same channel: every agent fuses its own fresh velocity with its
    # peers' stale ones, and the agents' cooperative velocities differ
    out_l, _ = _run(n_agents, "latest", 150, **channel)
    diff = max(np.abs(recs[0].step.xtilde - recs[1].step.xtilde).max()
               for _, recs in out_l if recs[0].cooperating and recs[1].cooperating)
    assert diff > 1e-4


def test_datagrams_overtaken_on_the_link_still_fill_the_history():
    # 20 ms of delay and up to 50 ms of jitter, no loss: datagrams overtake each other, and
    # one that arrives after a later one is not the latest, but its cycle is still needed.
    # With three agents, a hole in one peer's history where the other peer lacks the next
    # cycle pushed the fused cycle back (up to 13 cycles, where every datagram is in after 7)
    channel = dict(channel_delay=0.02, channel_jitter=0.05, channel_loss=0.0)
    out, pol = _run(3, "consistent", 150, **channel)
    assert all(ag.reordered > 0 for ag in pol.cooperative_agents)
    assert all(ag.dropped["stale"] == 0 for ag in pol.cooperative_agents)
    ages = [r.fusion_age for _, recs in out[20:] for r in recs]
    assert max(ages) <= 7  # ceil((20 + 50) ms / 10 ms): the newest cycle that all of have
    fused = {}
    for _, recs in out:
        for r in recs:
            if r.cooperating and r.fusion_cycle is not None:
                fused.setdefault(r.fusion_cycle, []).append(r)
    assert sum(len(g) > 1 for g in fused.values()) > 50
    for group in fused.values():  # and the agents that fuse a cycle still agree bitwise
        for r in group[1:]:
            np.testing.assert_array_equal(r.step.xtilde, group[0].step.xtilde)


def test_cycle_stamps_that_do_not_line_up_fall_back_to_the_latest():
    agents, ch, *_, obs = setup(2)
    cycle(agents, ch, obs, 0.0)
    assert agents[0].fusion_fallbacks == 0 and agents[0].record.fusion_cycle == 1
    # a fresh team where b's stamps are 1000 cycles off (e.g. started long before a)
    agents, ch, *_, obs = setup(2)
    a, b = agents
    dg = b.send(obs, 0.0)
    odd = Datagram(dg.sender, dg.seq, dg.cycle + 1000, dg.send_time, dg.xdot, IDENTITY6)
    a.send(obs, 0.0)
    cmd = a.act(obs, [odd], 0.0)
    assert a.fusion_fallbacks == 1 and a.record.cooperating and np.all(np.isfinite(cmd))
    assert a.record.fusion_cycle is None
    # the latest rule: a's own current datagram with b's odd one
    np.testing.assert_array_equal(a.record.xdot_team[1], odd.xdot)


def test_history_covers_the_latency_and_the_time_out():
    assert history_cycles(0.0, 0.2, 0.01) == HISTORY  # the defaults: as before
    assert history_cycles(0.12, 0.2, 0.01) == HISTORY  # every recorded channel
    assert history_cycles(0.8, 5.0, 0.01) == 80 + 1 + 500
    assert history_cycles(0.8, float("inf"), 0.01) == 80 + 1 + HISTORY
    with pytest.raises(ValueError, match="latency"):
        history_cycles(float("nan"), 0.2, 0.01)


def _delayed(delay, cycles):
    env = coop_env.parallel_env("obstacle", n_agents=2, max_cycles=cycles)
    pol = ScriptedPolicy(env, "tpik", channel_delay=delay, channel_timeout=5.0)
    obs, infos = env.reset(seed=0)
    pol.reset(obs, seed=0)
    while env.agents and not pol.stopped:
        obs, _, _, _, infos = env.step(pol.act(obs))
    return pol, infos


def test_a_delay_longer_than_the_minimum_history_still_finds_the_common_cycle():
    # 0.8 s = 80 cycles in flight: a 64-cycle history never held a cycle of both agents, fell
    # back to the latest datagrams every cycle and stopped on a stalled arm joint
    pol, _ = _delayed(0.8, 300)
    assert not pol.stopped
    for ag in pol.cooperative_agents:
        assert ag.history_length == history_cycles(0.8, 5.0, 0.01)
        assert ag.fusion_fallbacks == 0
        assert ag.record.cooperating and ag.record.fusion_age == 80
    # the channel reconfigured between episodes (compare does): the history follows it
    pol.channel.configure(delay=0.0)
    pol.reset()
    assert all(ag.history_length == history_cycles(0.0, 5.0, 0.01)
               for ag in pol.cooperative_agents)


def test_a_delay_of_64_cycles_reaches_the_goal():
    pol, infos = _delayed(0.64, 3000)
    assert not pol.stopped
    assert END_REASONS[infos["youbot_a"]["end_reason"]] == "goal"
    assert all(ag.fusion_fallbacks == 0 for ag in pol.cooperative_agents)


def test_fusion_must_be_named():
    with pytest.raises(ValueError, match="fusion: expected one of"):
        ControllerConfig(fusion="newest")
