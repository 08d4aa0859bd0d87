"""controllers.cooperation.wire: the agents' datagrams on real UDP sockets (paper section 4).

The envelope's layout and its HMAC-SHA256 tag; every kind of bad packet dropped and counted by
reason, never raised; a fuzz of random bytes and mutated valid packets; what reaches the
fusion (nothing forged, nothing replayed: the commands stay bit for bit those of the
simulated channel); probes; the epoch switch; sockets closed.
"""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest

import coop_env
from controllers import Datagram, ScriptedPolicy
from controllers.cooperation import make_agent
from controllers.cooperation.datagram import MAX_SIZE
from controllers.cooperation.wire import (
    DROP_REASONS,
    ENVELOPE_HEADER,
    KIND_DATAGRAM,
    KIND_PING,
    MAX_PACKET,
    TAG_SIZE,
    UdpEndpoint,
    WireError,
    open_envelope,
    seal,
)

KEY = b"k" * 32
RUN = 0x1234_5678_9ABC_DEF0


def dgram(sender: str = "youbot_b", seq: int = 5, k: int = 1) -> Datagram:
    g = np.random.default_rng(seq)
    arm = None if k == 0 else (g.normal(size=(k, 6)), g.normal(size=k))
    return Datagram(sender, seq, seq, 0.05 * seq, g.normal(size=6), np.diag([1.0] * 5 + [0.0]),
                    log_correction=0.1, cooperating=True, arm_constraint=arm)


def endpoint(name: str = "youbot_a", key: bytes | None = KEY, epoch: int = 0,
             peers=("youbot_b",)) -> UdpEndpoint:
    # peers' addresses are never used by feed(); a closed port is fine
    return UdpEndpoint(name, ("127.0.0.1", 0), {p: ("127.0.0.1", 9) for p in peers}, key=key,
                       run_id=RUN, epoch=epoch)


def packet(dg: Datagram | None = None, *, key: bytes | None = KEY, run_id: int = RUN,
           epoch: int = 0, sender: str | None = None) -> bytes:
    dg = dgram() if dg is None else dg
    return seal(KIND_DATAGRAM, sender or dg.sender, dg.to_bytes(), run_id=run_id, epoch=epoch,
                key=key)


def test_the_envelope_layout_is_the_documented_one():
    dg = dgram()
    b = packet(dg, epoch=3)
    assert len(b) == ENVELOPE_HEADER + len(dg.to_bytes()) + TAG_SIZE
    assert b[:2] == b"CW" and b[2] == 1 and b[3] == KIND_DATAGRAM | 0x04
    assert b[4:20].rstrip(b"\0") == b"youbot_b"
    assert struct.unpack_from("<QIH", b, 20) == (RUN, 3, len(dg.to_bytes()))
    assert b[34:34 + len(dg.to_bytes())] == dg.to_bytes()
    import hashlib
    import hmac

    assert b[-32:] == hmac.new(KEY, b[:-32], hashlib.sha256).digest()
    env = open_envelope(b, key=KEY)
    assert (env.kind, env.sender, env.run_id, env.epoch) == (KIND_DATAGRAM, "youbot_b", RUN, 3)
    untagged = packet(dg, key=None)
    assert len(untagged) == len(b) - TAG_SIZE and untagged[3] == KIND_DATAGRAM
    assert MAX_PACKET == ENVELOPE_HEADER + MAX_SIZE + TAG_SIZE


def test_a_valid_datagram_comes_through_exactly():
    with endpoint() as ep:
        dg = dgram(k=3)
        got = ep.feed(packet(dg))
        assert got is not None and got.to_bytes() == dg.to_bytes()
        assert ep.accepted == {"youbot_b": 1} and not any(ep.dropped.values())


def _with_version(b: bytes, v: int) -> bytes:
    return b[:2] + bytes([v]) + b[3:]


def _tagged(body: bytes) -> bytes:
    import hashlib
    import hmac

    return body + hmac.new(KEY, body, hashlib.sha256).digest()


BAD = {
    "truncated": [b"", b"CW\x01", packet()[:ENVELOPE_HEADER + 10], packet()[:-1]],
    "oversized": [packet() + bytes(MAX_PACKET)],
    "magic": [b"XX" + packet()[2:]],
    "version": [_with_version(packet(), 2)],
    "malformed": [packet()[:3] + b"\x80" + packet()[4:],  # unknown flag bit
                  packet() + b"\0" * 5,  # longer than the length field says
                  packet(sender="youbot_c", key=KEY)],  # envelope/datagram sender mismatch
    "untagged": [packet(key=None)],
    "bad_tag": [packet(key=b"x" * 32), packet()[:-1] + bytes([packet()[-1] ^ 1]),
                packet()[:40] + bytes([packet()[40] ^ 0x10]) + packet()[41:]],
    "own": [packet(dgram("youbot_a"))],
    "unknown_sender": [packet(dgram("stranger"))],
    "session": [packet(run_id=RUN + 1), packet(run_id=0)],  # another launch's packets
}


@pytest.mark.parametrize("reason", sorted(BAD))
def test_every_bad_packet_is_dropped_with_its_reason(reason):
    with endpoint(peers=("youbot_b", "youbot_c")) as ep:
        for b in BAD[reason]:
            assert ep.feed(b) is None
        assert ep.dropped[reason] == len(BAD[reason]), ep.dropped
        assert sum(ep.dropped.values()) == len(BAD[reason])
        assert not any(ep.accepted.values())


def test_a_bad_datagram_inside_a_valid_tagged_envelope_is_dropped_by_the_decoder_reason():
    good = dgram().to_bytes()
    cases = {"version": good[:2] + b"\x09" + good[3:], "magic": b"ZZ" + good[2:],
             "truncated": good[:100], "malformed": good[:-8] + struct.pack("<d", float("nan"))}
    with endpoint() as ep:
        for reason, inner in cases.items():
            head = struct.pack("<2sBB16sQIH", b"CW", 1, KIND_DATAGRAM | 0x04, b"youbot_b", RUN,
                               0, len(inner))
            assert ep.feed(_tagged(head + inner)) is None
            assert ep.dropped[reason] == 1, (reason, ep.dropped)


def test_a_keyless_endpoint_drops_tagged_packets_and_reads_untagged_ones():
    with endpoint(key=None) as ep:
        assert ep.feed(packet()) is None and ep.dropped["tagged"] == 1
        assert ep.feed(packet(key=None)) is not None


def _mutations(rng: np.random.Generator, good: bytes, n: int):
    """Valid packets with one random mutation each: bit flips, byte overwrites, truncation,
    extension, splices with random bytes."""
    for _ in range(n):
        b = bytearray(good)
        op = rng.integers(5)
        if op == 0:
            for i in rng.integers(len(b), size=rng.integers(1, 4)):
                b[i] ^= 1 << int(rng.integers(8))
        elif op == 1:
            i = int(rng.integers(len(b)))
            b[i] = (b[i] + int(rng.integers(1, 256))) % 256
        elif op == 2:
            b = b[:int(rng.integers(len(b)))]
        elif op == 3:
            b += rng.bytes(int(rng.integers(1, 600)))
        else:
            i = int(rng.integers(len(b)))
            b[i:i + 8] = rng.bytes(8)
        yield bytes(b)


def test_fuzz_random_bytes_and_mutated_packets_never_crash_and_never_pass_the_tag():
    rng = np.random.default_rng(7)
    good = packet(dgram(k=2))
    junk = [rng.bytes(int(n)) for n in rng.integers(0, 1400, size=1500)]
    junk += [b"CW\x01" + rng.bytes(int(n)) for n in rng.integers(0, 900, size=500)]
    junk += list(_mutations(rng, good, 2000))
    with endpoint() as ep:
        for b in junk:
            assert ep.feed(b) is None
        assert sum(ep.dropped.values()) == len(junk)
        assert set(ep.dropped) == set(DROP_REASONS)
        assert not any(ep.accepted.values())
        assert ep.feed(good) is not None  # still working


def test_fuzz_without_a_key_every_packet_is_a_datagram_or_a_counted_drop():
    rng = np.random.default_rng(8)
    good = packet(dgram(k=2), key=None)
    junk = list(_mutations(rng, good, 3000)) + [rng.bytes(int(n))
                                                 for n in rng.integers(0, 1400, size=500)]
    with endpoint(key=None) as ep:
        out = [ep.feed(b) for b in junk]
        ok = [d for d in out if d is not None]
        assert all(isinstance(d, Datagram) for d in ok)
        assert len(ok) + sum(ep.dropped.values()) + ep.held == len(junk)
        assert ep.dropped["truncated"] and ep.dropped["malformed"]


def test_forged_replayed_and_foreign_packets_never_reach_the_fusion():
    """Two agents exchange through endpoints while junk, replays and strangers' packets pour
    in: every command is bit for bit the one of the in-process policy's ideal channel."""
    env = coop_env.parallel_env("obstacle", max_cycles=40)
    u = env.unwrapped
    ref = ScriptedPolicy(env, "tpik")
    agents = list(u.possible_agents)
    wired = {a: make_agent(a, agents, u.obs_index, "tpik", dt=1.0 / u.control_hz)
             for a in agents}
    eps = {a: endpoint(a, peers=[p for p in agents if p != a]) for a in agents}
    rng = np.random.default_rng(3)
    obs, _ = env.reset(seed=0)
    ref.reset(obs, seed=0)
    for ag in wired.values():
        ag.reset(0.0)
    last: dict[str, bytes] = {}
    now = 0.0  # the policy's clock: a sum of control periods
    try:
        for _ in range(40):
            want = ref.act(obs)
            sent = {a: wired[a].send(obs[a], now) for a in agents}
            pk = {a: seal(KIND_DATAGRAM, a, sent[a].to_bytes(), run_id=RUN, key=KEY)
                  for a in agents}
            for a in agents:
                peer = next(p for p in agents if p != a)
                feed = list(_mutations(rng, pk[peer], 5))
                feed += [rng.bytes(int(rng.integers(0, 900))),
                         seal(KIND_DATAGRAM, peer, sent[peer].to_bytes(), run_id=RUN,
                              key=b"w" * 32),  # a stranger without the key
                         seal(KIND_DATAGRAM, "youbot_z", sent[peer].to_bytes(), run_id=RUN,
                              key=KEY)]
                if peer in last:
                    feed.append(last[peer])  # a replay of the previous cycle
                feed += [pk[peer], pk[peer]]  # the real one, then a duplicate
                received = [d for d in map(eps[a].feed, feed) if d is not None]
                got = wired[a].act(obs[a], received, now)
                np.testing.assert_array_equal(got, want[a])
            last = pk
            obs, *_ = env.step(want)
            now += 1.0 / u.control_hz
        for a in agents:
            assert wired[a].dropped["stale"] == 39 + 40  # the replays and the duplicates
            assert eps[a].dropped["bad_tag"] > 0 and eps[a].dropped["unknown_sender"] == 40
    finally:
        for ep in eps.values():
            ep.close()
        env.close()


def test_two_endpoints_over_loopback_and_the_probe_round_trip():
    a = UdpEndpoint("youbot_a", ("127.0.0.1", 0), {"youbot_b": ("127.0.0.1", 9)}, key=KEY)
    b = UdpEndpoint("youbot_b", ("127.0.0.1", 0), {"youbot_a": a.address}, key=KEY)
    try:
        a.peers["youbot_b"] = b.address
        dg = dgram("youbot_a")
        a.send(dg)
        got = []
        deadline = time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            got = b.receive(timeout=0.1)
        assert [d.to_bytes() for d in got] == [dg.to_bytes()]
        a.ping()
        deadline = time.monotonic() + 2.0
        while not a.rtt["youbot_b"] and time.monotonic() < deadline:
            b.receive(timeout=0.05)  # answers the ping
            a.receive(timeout=0.05)  # takes the pong
        assert len(a.rtt["youbot_b"]) == 1 and 0 < a.rtt["youbot_b"][0] < 2.0
        # a pong nobody asked for, and a forged ping answered only to the configured address
        assert b.feed(seal(2, "youbot_a", struct.pack("<IQ", 99, 1), key=KEY)) is None
        assert b.rtt == {"youbot_a": []}
        with pytest.raises(ValueError):
            a.send(dgram("youbot_b"))  # not its own datagram
    finally:
        a.close()
        b.close()


def test_sending_to_a_closed_port_is_counted_not_raised():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    closed = s.getsockname()
    s.close()
    with UdpEndpoint("youbot_a", ("127.0.0.1", 0), {"youbot_b": closed}) as ep:
        for _ in range(5):
            ep.send(dgram("youbot_a"))
            ep.receive(timeout=0.01)
        assert ep.sent == {"youbot_b": 5}


def test_a_later_epoch_is_kept_until_the_switch_and_an_earlier_one_dropped():
    with endpoint(epoch=1) as ep:
        assert ep.feed(packet(epoch=2)) is None and not any(ep.dropped.values())
        assert ep.feed(packet(epoch=0)) is None and ep.dropped["session"] == 1
        ep.epoch = 2
        got = ep.receive()
        assert len(got) == 1 and got[0].seq == 5
        assert ep.receive() == []


def test_the_endpoint_releases_its_port():
    ep = endpoint()
    port = ep.address[1]
    ep.close()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
    finally:
        s.close()


def test_open_envelope_raises_wire_errors_with_reasons():
    with pytest.raises(WireError) as e:
        open_envelope(b"CW")
    assert e.value.reason == "truncated"
    with pytest.raises(ValueError):
        seal(KIND_PING, "a" * 17, b"")
    with pytest.raises(ValueError):
        seal(KIND_DATAGRAM, "youbot_a", bytes(MAX_SIZE + 1))
