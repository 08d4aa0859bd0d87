"""controllers.cooperation.Channel: the simulated network between agents (paper section 4).

The channel is transport only (loss, delay, jitter, per directed link); what a receiver keeps
(the latest datagram per sender, time-outs) is the agent's and is tested in test_policy.py."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.cooperation import Channel, Datagram
from controllers.cooperation._core import IDENTITY6

AGENTS = ["youbot_a", "youbot_b"]
DT = 0.01  # the paper's 100 Hz


def dg(sender: str, seq: int, value: float = 0.0) -> Datagram:
    return Datagram(sender, seq, seq, seq * DT, np.full(6, value), IDENTITY6)


def run_cycles(ch: Channel, n: int, receiver="youbot_b", sender="youbot_a", start=0):
    """Send a counter from sender every cycle; return, per cycle, the seqs that arrived."""
    seen = []
    for k in range(start, start + n):
        ch.send(dg(sender, k + 1, float(k)), k * DT)
        seen.append([d.seq - 1 for d in ch.receive(receiver, k * DT)])
    return seen


def test_ideal_channel_delivers_at_once_to_every_other_agent():
    ch = Channel(["a", "b", "c"])
    d = Datagram("a", 1, 1, 0.5, np.arange(6.0), IDENTITY6)
    ch.send(d, 0.5)
    for r in ("b", "c"):
        got = ch.receive(r, 0.5)
        assert got == [d]
        assert ch.receive(r, 0.5) == []  # delivered once
    assert ch.receive("a", 0.5) == []  # nobody listens to themselves
    assert ch.ideal
    assert ch.stats("a", "b").sent == 1 and ch.stats("a", "b").delivered == 1


def test_delay_delivers_after_the_delay():
    ch = Channel(AGENTS, delay=0.035)  # continuous arrival times
    seen = run_cycles(ch, 10)
    # the datagram sent at cycle k arrives at k*DT + 0.035: seen at cycle k + 4
    assert seen[:4] == [[]] * 4
    assert seen[4:] == [[k] for k in range(6)]


def test_delay_quantised_to_cycles():
    ch = Channel(AGENTS, delay=0.015, cycle=DT)  # rounded up to 2 cycles
    seen = run_cycles(ch, 6)
    assert seen == [[], [], [0], [1], [2], [3]]
    assert not ch.ideal


def test_loss_rate_statistically_right():
    ch = Channel(AGENTS, loss=0.3, seed=1)
    n = 4000
    for k in range(n):
        ch.send(dg("youbot_a", k + 1), k * DT)
        ch.receive("youbot_b", k * DT)
    st = ch.stats("youbot_a", "youbot_b")
    assert st.sent == n and st.lost + st.delivered == n
    # binomial: mean 0.3 n, std sqrt(n 0.3 0.7) ~ 29
    assert abs(st.lost - 0.3 * n) < 4 * np.sqrt(n * 0.21)


def test_jitter_reorders_and_the_receiver_sees_arrival_order():
    ch = Channel(AGENTS, delay=0.01, jitter=0.05, seed=3)
    arrived = []
    for k in range(400):
        ch.send(dg("youbot_a", k + 1), k * DT)
        arrived += [d.seq for d in ch.receive("youbot_b", k * DT)]
    for k in range(400, 420):  # drain what is in flight
        arrived += [d.seq for d in ch.receive("youbot_b", k * DT)]
    assert sorted(arrived) == list(range(1, 401))  # nothing lost, nothing duplicated
    assert arrived != sorted(arrived)  # jitter reordered some


def test_per_link_loss_cuts_one_sender_and_reset_restores_it():
    ch = Channel(["a", "b", "c"])
    ch.set_loss(1.0, sender="b")
    ch.send(dg("b", 1), 0.0)
    ch.send(dg("a", 1), 0.0)
    assert [d.sender for d in ch.receive("c", 0.0)] == ["a"]
    assert ch.stats("b", "c").lost == 1
    ch.reset()
    ch.send(dg("b", 2), 0.0)
    assert [d.sender for d in ch.receive("c", 0.0)] == ["b"]


def test_determinism_under_the_same_seed_and_independence_from_the_parameters():
    def arrivals(**kw):
        ch = Channel(AGENTS, cycle=DT, seed=11, **kw)
        return [tuple(d.seq for d in ch.receive("youbot_b", k * DT))
                for k in range(300) if ch.send(dg("youbot_a", k + 1), k * DT) is None]

    assert arrivals(loss=0.2, jitter=0.03) == arrivals(loss=0.2, jitter=0.03)
    # the loss draws do not depend on the jitter: the same datagrams are lost
    lost_a = {s for s in range(1, 301)} - {s for t in arrivals(loss=0.2) for s in t}
    got_j = {s for t in arrivals(loss=0.2, jitter=0.03) for s in t}
    assert lost_a.isdisjoint(got_j) and lost_a


def test_serialized_channel_carries_the_byte_layout_exactly():
    ch_obj = Channel(AGENTS, seed=2)
    ch_bytes = Channel(AGENTS, seed=2, serialize=True)
    d = Datagram("youbot_a", 5, 9, 0.05, np.array([0.1, -0.2, 0.3, 0.0, 0.01, 1.0]),
                 np.diag([1.0, 1, 1, 1, 1, 0]), 0.7, np.full(6, 0.01), False,
                 (np.array([[0.0, 0, 0, 0, 0, 1]]), np.array([0.25])))
    ch_obj.send(d, 0.0)
    ch_bytes.send(d, 0.0)
    (a,), (b,) = ch_obj.receive("youbot_b", 0.0), ch_bytes.receive("youbot_b", 0.0)
    assert a is d and b is not d
    assert b.to_bytes() == d.to_bytes()


@pytest.mark.parametrize("kwargs,name", [
    ({"loss": 1.5}, "loss"), ({"loss": float("nan")}, "loss"), ({"delay": -0.1}, "delay"),
    ({"jitter": float("inf")}, "jitter"), ({"cycle": 0.0}, "cycle")])
def test_invalid_parameters_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Channel(AGENTS, **kwargs)


def test_invalid_usage_raises():
    with pytest.raises(ValueError, match="agents"):
        Channel(["a"])
    with pytest.raises(ValueError, match="unique"):
        Channel(["a", "a"])
    ch = Channel(AGENTS)
    with pytest.raises(ValueError, match="Datagram"):
        ch.send((np.zeros(6), np.eye(6)), 0.0)
    with pytest.raises(ValueError, match="sender"):
        ch.send(dg("zed", 1), 0.0)
    with pytest.raises(ValueError, match="now"):
        ch.send(dg("youbot_a", 1), float("nan"))
    with pytest.raises(ValueError, match="receiver"):
        ch.receive("zed", 0.0)
    with pytest.raises(ValueError, match="receiver"):
        ch.stats("youbot_a", "youbot_a")
