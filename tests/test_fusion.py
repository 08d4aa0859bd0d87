"""The delay-consistent fusion (controllers.cooperation.agent): agents that fuse the same
control cycle compute bitwise the same cooperative velocity; on an ideal channel it is the
paper's rule; cycle stamps that do not line up fall back to the latest datagrams."""

from __future__ import annotations

import numpy as np
import pytest

import coop_env
from controllers import ControllerConfig, Datagram, ScriptedPolicy
from controllers.cooperation._core import IDENTITY6
from tests.test_policy import cycle, setup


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


def test_fusion_must_be_named():
    with pytest.raises(ValueError, match="fusion: expected one of"):
        ControllerConfig(fusion="newest")
