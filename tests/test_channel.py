"""Tests of controllers.channel: the agents' latest-only datagram channel (paper, section 4)."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.channel import Channel

AGENTS = ["youbot_a", "youbot_b"]
DT = 0.01  # the paper's 100 Hz


def run_cycles(ch: Channel, n: int, receiver="youbot_b", sender="youbot_a", start=0):
    """Send a counter from sender every cycle; record what the receiver holds each cycle."""
    seen = []
    for k in range(start, start + n):
        now = k * DT
        ch.send(sender, now, k)
        got = ch.receive(receiver, now)
        seen.append(got[sender].payload if sender in got else None)
    return seen


def test_ideal_channel_delivers_immediately_to_all_others():
    ch = Channel(["a", "b", "c"])
    payload = (np.arange(6.0), np.eye(6))
    assert ch.send("a", 0.5, payload) == 1
    for r in ("b", "c"):
        got = ch.receive(r, 0.5)
        assert set(got) == {"a"}
        p = got["a"]
        assert (p.sender, p.seq, p.sent_time, p.arrival_time) == ("a", 1, 0.5, 0.5)
        np.testing.assert_array_equal(p.payload[0], payload[0])
        np.testing.assert_array_equal(p.payload[1], payload[1])
    assert ch.receive("a", 0.5) == {}  # nobody listens to themselves
    assert ch.ideal


def test_payload_is_copied_at_send():
    ch = Channel(AGENTS, delay=0.02)
    buf = np.zeros(6)
    ch.send("youbot_a", 0.0, (buf,))
    buf[:] = 7.0  # the sender reuses its buffer
    p = ch.receive("youbot_b", 0.02)["youbot_a"]
    np.testing.assert_array_equal(p.payload[0], np.zeros(6))
    with pytest.raises(ValueError):
        p.payload[0][0] = 1.0  # read-only


def test_delay_delivers_after_the_delay():
    ch = Channel(AGENTS, delay=0.035)  # continuous arrival times
    seen = run_cycles(ch, 10)
    # the packet sent at cycle k arrives at k*DT + 0.035: seen at cycle k + 4
    assert seen[:4] == [None] * 4
    assert seen[4:] == list(range(6))


def test_delay_quantised_to_cycles():
    ch = Channel(AGENTS, delay=0.015, cycle=DT)  # rounded up to 2 cycles
    seen = run_cycles(ch, 6)
    assert seen == [None, None, 0, 1, 2, 3]
    assert ch.receive("youbot_b", 5 * DT)["youbot_a"].arrival_time == pytest.approx(5 * DT)


def test_loss_rate_statistically_right():
    p = 0.3
    ch = Channel(["a", "b", "c"], loss=p, seed=123)
    n = 5000
    for k in range(n):
        ch.send("a", k * DT, k)
    for r in ("b", "c"):
        s = ch.stats("a", r)
        assert s.sent == n
        # 5 standard deviations of a binomial: fails by chance with probability ~1e-6
        assert abs(s.lost / n - p) < 5 * np.sqrt(p * (1 - p) / n)
    # the links draw independently
    assert ch.stats("a", "b").lost != ch.stats("a", "c").lost


def test_jitter_never_reorders_what_the_receiver_sees():
    ch = Channel(AGENTS, delay=0.01, jitter=0.05, seed=7)
    seqs = []
    for k in range(400):
        now = k * DT
        ch.send("youbot_a", now, k)
        got = ch.receive("youbot_b", now)
        if "youbot_a" in got:
            seqs.append(got["youbot_a"].seq)
    assert seqs == sorted(seqs)
    s = ch.stats("youbot_a", "youbot_b")
    assert s.stale_dropped > 0  # jitter of 5 cycles does reorder packets in flight...
    assert s.delivered + s.stale_dropped + s.lost <= s.sent  # ... rest still in flight
    assert s.delivered > 0


def test_receiver_keeps_latest_when_nothing_new_arrives():
    ch = Channel(AGENTS, timeout=0.05)
    ch.send("youbot_a", 0.0, "hello")
    assert ch.receive("youbot_b", 0.0)["youbot_a"].payload == "hello"
    assert ch.receive("youbot_b", 0.03)["youbot_a"].payload == "hello"
    assert ch.silence("youbot_b", "youbot_a", 0.03) == pytest.approx(0.03)
    assert ch.age("youbot_b", "youbot_a", 0.03) == pytest.approx(0.03)
    assert not ch.is_timed_out("youbot_b", "youbot_a", 0.05)
    assert ch.is_timed_out("youbot_b", "youbot_a", 0.0601)


def test_timeout_flag_with_total_loss():
    timeout = 0.1
    ch = Channel(AGENTS, loss=1.0, timeout=timeout, seed=0)
    flags = []
    for k in range(30):
        now = k * DT
        for a in AGENTS:
            ch.send(a, now, k)
        assert ch.receive("youbot_a", now) == {}
        flags.append(ch.any_timed_out("youbot_a", now))
    # silence counted from reset (t = 0): time-out strictly after 0.1 s, i.e. from cycle 11
    assert flags == [False] * 11 + [True] * 19
    assert ch.timed_out_senders("youbot_a", 0.2) == ["youbot_b"]


def test_cut_link_times_out_then_recovers():
    ch = Channel(AGENTS, timeout=0.05)
    run_cycles(ch, 10)
    assert not ch.is_timed_out("youbot_b", "youbot_a", 9 * DT)
    ch.set_loss(1.0, sender="youbot_a")
    run_cycles(ch, 10, start=10)
    assert ch.is_timed_out("youbot_b", "youbot_a", 19 * DT)
    assert ch.silence("youbot_b", "youbot_a", 19 * DT) == pytest.approx(0.1)
    # the other direction is untouched
    ch.send("youbot_b", 19 * DT, 0)
    ch.receive("youbot_a", 19 * DT)
    assert not ch.is_timed_out("youbot_a", "youbot_b", 19 * DT)
    ch.set_loss(0.0)
    run_cycles(ch, 1, start=20)
    assert not ch.is_timed_out("youbot_b", "youbot_a", 20 * DT)


def lossy_trace(ch: Channel) -> list:
    return run_cycles(ch, 300)


def test_determinism_under_same_seed_and_reset():
    kw = dict(loss=0.2, delay=0.01, jitter=0.03)
    t1 = lossy_trace(Channel(AGENTS, seed=42, **kw))
    t2 = lossy_trace(Channel(AGENTS, seed=42, **kw))
    t3 = lossy_trace(Channel(AGENTS, seed=43, **kw))
    assert t1 == t2
    assert t1 != t3
    ch = Channel(AGENTS, seed=1, **kw)
    lossy_trace(ch)
    ch.reset(42)
    assert lossy_trace(ch) == t1
    assert ch.stats("youbot_a", "youbot_b").sent == 300  # reset cleared the counters


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"loss": -0.1}, "loss"),
        ({"loss": 1.5}, "loss"),
        ({"loss": float("nan")}, "loss"),
        ({"delay": -0.01}, "delay"),
        ({"jitter": -1.0}, "jitter"),
        ({"delay": float("inf")}, "delay"),
        ({"timeout": 0.0}, "timeout"),
        ({"cycle": 0.0}, "cycle"),
    ],
)
def test_invalid_parameters_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Channel(AGENTS, **kwargs)


def test_invalid_usage_raises():
    with pytest.raises(ValueError, match="agents"):
        Channel(["a"])
    with pytest.raises(ValueError, match="agents"):
        Channel(["a", "a"])
    ch = Channel(AGENTS)
    with pytest.raises(ValueError, match="sender"):
        ch.send("youbot_c", 0.0, None)
    with pytest.raises(ValueError, match="receiver"):
        ch.receive("nobody", 0.0)
    with pytest.raises(ValueError, match="now"):
        ch.send("youbot_a", float("nan"), None)
    with pytest.raises(ValueError, match="loss"):
        ch.set_loss(2.0)
