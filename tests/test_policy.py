"""Tests of the draft decentralized agent (controllers.policy) with injected linear solvers."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import cooperation as coop
from controllers.channel import Channel
from controllers.policy import CooperativeAgent

DT = 0.01


def make_team(names, channel, biases, jacobians, **kw):
    """Agents whose Am solution tracks xdot_ref + bias_i exactly and whose Ac tracks xtilde."""
    agents = []
    for name, b, J in zip(names, biases, jacobians, strict=True):
        Jp = np.linalg.pinv(J)

        def noncoop(obs, Jp=Jp, J=J, b=b):
            return Jp @ (obs[30:36] + b), J

        def coop_solve(obs, xtilde, Jp=Jp):
            return Jp @ xtilde

        agents.append(CooperativeAgent(name, channel, noncoop, coop_solve, **kw))
    return agents


def cycle(agents, obs, now):
    for a in agents:
        a.communicate(obs, now)
    return [a.act(now) for a in agents]


def setup(n=2, channel_kw=None, **kw):
    g = np.random.default_rng(0)
    names = [f"youbot_{c}" for c in "abcd"[:n]]
    ch = Channel(names, **(channel_kw or {}))
    Js = [g.standard_normal((6, 8)) for _ in range(n)]
    biases = [0.05 * g.standard_normal(6) for _ in range(n)]
    obs = np.zeros(39)
    obs[30:36] = [0.1, 0.0, 0.0, 0.0, 0.0, 0.05]
    return make_team(names, ch, biases, Js, **kw), Js, biases, obs


@pytest.mark.parametrize("n", [2, 3])
def test_ideal_channel_agents_command_the_same_tool_twist(n):
    agents, Js, biases, obs = setup(n)
    ydots = cycle(agents, obs, 0.0)
    twists = np.stack([J @ y for J, y in zip(Js, ydots, strict=True)])
    assert coop.tool_velocity_mismatch(twists) < 1e-12
    X = obs[30:36] + np.stack(biases)
    expected = coop.fuse(coop.mu_weights(obs[30:36], X, 0.1), X)
    np.testing.assert_allclose(twists[0], expected, atol=1e-12)
    assert all(a.info["cooperating"] for a in agents)


def test_leader_imposes_its_velocity_and_correction_travels():
    agents, Js, biases, obs = setup(2, weighting="leader", leader="youbot_b")
    ydots = cycle(agents, obs, 0.0)
    np.testing.assert_allclose(Js[0] @ ydots[0], obs[30:36] + biases[1], atol=1e-12)
    agents, Js, biases, obs = setup(2)
    agents[1].set_correction(5.0)  # only b knows it; a must use it too
    cycle(agents, obs, 0.0)
    np.testing.assert_allclose(agents[0].step_result.mu, agents[1].step_result.mu)
    np.testing.assert_allclose(agents[0].step_result.mu[1] / agents[0].step_result.mu[0],
                               np.exp(5.0) * (0.1 + np.linalg.norm(biases[1]))
                               / (0.1 + np.linalg.norm(biases[0])))


def test_waits_for_first_packet_then_cooperates():
    agents, Js, _, obs = setup(2, channel_kw={"delay": DT, "cycle": DT})
    first = cycle(agents, obs, 0.0)
    assert all(np.array_equal(y, np.zeros(8)) for y in first)
    assert agents[0].info["waiting_for"] == ["youbot_b"]
    second = cycle(agents, obs, DT)
    assert all(a.info["cooperating"] for a in agents)
    assert np.linalg.norm(second[0]) > 0


def test_timeout_stops_cooperation_for_good():
    agents, _, _, obs = setup(2, channel_kw={"timeout": 0.05})
    ch = agents[0].channel
    for k in range(5):
        cycle(agents, obs, k * DT)
    ch.set_loss(1.0, sender="youbot_b")  # b's radio dies
    outs = [cycle(agents, obs, k * DT) for k in range(5, 15)]
    assert agents[0].stopped and not agents[0].info["cooperating"]
    assert agents[0].info["timed_out"] == ["youbot_b"]
    np.testing.assert_array_equal(outs[-1][0], np.zeros(8))
    ch.set_loss(0.0)
    cycle(agents, obs, 15 * DT)
    assert agents[0].stopped  # latched: the cooperation process was stopped
    np.testing.assert_array_equal(cycle(agents, obs, 16 * DT)[0], np.zeros(8))


def test_bad_construction_raises():
    ch = Channel(["a", "b"])
    with pytest.raises(ValueError, match="name"):
        CooperativeAgent("c", ch, None, None)
    with pytest.raises(ValueError, match="leader"):
        CooperativeAgent("a", ch, None, None, weighting="leader", leader="z")
