"""Communication channel between cooperating agents (paper, section 4).

The paper's agents exchange ``(xdot_t,i, H_i)`` every control cycle over unreliable UDP
datagrams and use only the latest packet received; when no packet arrives for longer than a
time-out, cooperation stops. There is no clock synchronisation between agents. ``Channel``
simulates that, for N agents, in one object shared by the agents' controllers (each
controller only calls ``send`` with its own name and ``receive`` with its own name, so it sees
nothing it would not see over a real network).

Model (per directed link sender -> receiver, independent draws):
- ``loss``: each packet is lost with this probability (Bernoulli).
- ``delay`` + ``jitter``: a packet sent at ``t`` arrives at ``t + delay + u``, with
  ``u ~ Uniform[0, jitter)``. With ``cycle`` set, the latency is rounded *up* to a whole number
  of control cycles (a packet is seen at the first cycle at or after its arrival); otherwise
  arrival times are continuous.
- Latest only: every sender numbers its packets. A receiver keeps, per sender, the packet with
  the highest sequence number that has arrived; a packet that arrives after a newer one (jitter
  reorders them) is dropped, as a UDP receiver does with a sequence number.
- Time-out: measured on the receiver's clock alone, as the time since the latest packet from a
  sender *arrived* (or since ``reset`` if none has): ``silence``, ``is_timed_out``.

Usage, one control cycle at time ``now`` (all agents send, then all receive)::

    channel = Channel(["youbot_a", "youbot_b"], delay=0.01, loss=0.1, timeout=0.2, seed=0)
    for name in agents:
        channel.send(name, now, (xdot_t[name], H[name]))
    for name in agents:
        latest = channel.receive(name, now)          # {sender: Packet}, others only
        stop = channel.any_timed_out(name, now)

With the default (ideal) parameters a packet sent at ``now`` is received at the same ``now``.
Random draws come from one ``numpy.random.Generator``; the draws per packet and link are made
in a fixed order (loss, then jitter, for receivers in agent order), so a run is reproducible
from its seed whatever the parameters.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Channel", "LinkStats", "Packet"]

# Two times closer than this (s) are the same instant: control times are sums of float cycles.
_TIME_EPS = 1e-9


@dataclass(frozen=True)
class Packet:
    """One datagram as the receiver holds it.

    ``payload`` is what the sender passed (numpy arrays copied and made read-only at ``send``);
    ``sent_time`` is the sender's time stamp (informative only: the agents share no clock);
    ``arrival_time`` is when it reached the receiver; ``seq`` the sender's sequence number.
    """

    sender: str
    seq: int
    sent_time: float
    arrival_time: float
    payload: Any


@dataclass
class LinkStats:
    """Counters of one directed link (for ``infos`` and traces)."""

    sent: int = 0
    lost: int = 0
    delivered: int = 0
    stale_dropped: int = 0


@dataclass
class _Link:
    loss: float
    in_flight: list[Packet] = field(default_factory=list)
    latest: Packet | None = None
    stats: LinkStats = field(default_factory=LinkStats)


#: Immutable scalar types a payload passes through unchanged (checked first: the common case).
_ATOMIC = frozenset({float, int, bool, str, type(None), np.float64, np.bool_, np.int64})


def _freeze(payload: Any) -> Any:
    """Copy numpy arrays (also inside tuples/lists) so a sender reusing buffers cannot change a
    packet in flight, and make them read-only so a receiver cannot either."""
    kind = type(payload)
    if kind in _ATOMIC:
        return payload
    if kind is tuple:  # the cooperative agents' datagrams
        return tuple([_freeze(p) for p in payload])
    if isinstance(payload, np.ndarray):
        a = payload.copy()
        a.setflags(write=False)
        return a
    if isinstance(payload, tuple | list):
        return type(payload)(_freeze(p) for p in payload)
    if isinstance(payload, dict):
        return {k: _freeze(v) for k, v in payload.items()}
    return payload


def _check_time(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {value}")
    return v


def _check_nonneg(name: str, value: float) -> float:
    v = _check_time(name, value)
    if v < 0.0:
        raise ValueError(f"{name}: must be >= 0, got {value}")
    return v


def _check_probability(name: str, value: float) -> float:
    v = float(value)
    if not (0.0 <= v <= 1.0):  # also rejects NaN
        raise ValueError(f"{name}: must be a probability in [0, 1], got {value}")
    return v


class Channel:
    """Simulated unreliable, latest-only datagram channel between named agents.

    Args:
        agents: agent names (at least 2, unique), e.g. ``env.possible_agents``.
        loss: packet loss probability of every link, in [0, 1].
        delay: constant latency, s (>= 0).
        jitter: extra latency drawn uniformly in [0, jitter), s (>= 0).
        timeout: silence (s, > 0, may be ``inf``) after which ``is_timed_out`` is True.
        cycle: control period, s; when given, latencies are rounded up to whole cycles.
        seed: seed of the generator (or a ``numpy.random.Generator`` to use as is).
        start_time: the time of the (implicit) first ``reset``; silence is counted from it.
    """

    def __init__(
        self,
        agents: Sequence[str],
        *,
        loss: float = 0.0,
        delay: float = 0.0,
        jitter: float = 0.0,
        timeout: float = 0.25,
        cycle: float | None = None,
        seed: int | np.random.Generator | None = None,
        start_time: float = 0.0,
    ) -> None:
        names = [str(a) for a in agents]
        if len(names) < 2:
            raise ValueError(f"agents: need at least 2 agents, got {len(names)}")
        if len(set(names)) != len(names):
            raise ValueError(f"agents: names must be unique, got {names}")
        self.agents: tuple[str, ...] = tuple(names)
        self.loss = _check_probability("loss", loss)
        self.delay = _check_nonneg("delay", delay)
        self.jitter = _check_nonneg("jitter", jitter)
        timeout = float(timeout)
        if not (timeout > 0.0):  # inf allowed (never time out); NaN rejected
            raise ValueError(f"timeout: must be > 0, got {timeout}")
        self.timeout = timeout
        if cycle is not None:
            cycle = _check_nonneg("cycle", cycle)
            if cycle == 0.0:
                raise ValueError("cycle: must be > 0 (or None for continuous arrival times)")
        self.cycle = cycle
        self._seed = seed
        self.reset(seed, start_time=start_time)

    # ----------------------------------------------------------------------------- state
    def reset(self, seed: int | np.random.Generator | None = None, *, start_time: float = 0.0):
        """Empty all links and sequence numbers; restart the silence clock at ``start_time``.

        ``seed`` (int or Generator) re-seeds the generator; ``None`` keeps the current generator
        running (Gymnasium's convention), except at construction where it seeds from entropy.
        Per-link loss set with ``set_loss`` returns to the constructor's ``loss``.
        """
        if seed is not None or not hasattr(self, "_rng"):
            self._rng = seed if isinstance(seed, np.random.Generator) else (
                np.random.default_rng(seed))
        self._start_time = _check_time("start_time", start_time)
        self._seq = dict.fromkeys(self.agents, 0)
        self._links: dict[tuple[str, str], _Link] = {
            (s, r): _Link(self.loss) for s in self.agents for r in self.agents if s != r
        }

    def set_loss(self, loss: float, *, sender: str | None = None, receiver: str | None = None):
        """Change the loss probability of the links from ``sender`` to ``receiver`` (None: all),
        e.g. ``set_loss(1.0, sender="youbot_b")`` cuts b off (tests of the time-out stop)."""
        p = _check_probability("loss", loss)
        if sender is not None:
            self._check_agent("sender", sender)
        if receiver is not None:
            self._check_agent("receiver", receiver)
        for (s, r), link in self._links.items():
            if (sender is None or s == sender) and (receiver is None or r == receiver):
                link.loss = p

    # ----------------------------------------------------------------------------- traffic
    def send(self, sender: str, now: float, payload: Any) -> int:
        """Broadcast ``payload`` from ``sender`` at time ``now`` to every other agent.

        Returns the packet's sequence number (1, 2, ...). Each link draws its own loss and
        latency. Arrays in the payload are copied (see ``Packet``).
        """
        self._check_agent("sender", sender)
        now = _check_time("now", now)
        self._seq[sender] += 1
        seq = self._seq[sender]
        frozen = _freeze(payload)
        for receiver in self.agents:
            if receiver == sender:
                continue
            link = self._links[(sender, receiver)]
            link.stats.sent += 1
            # draw both numbers always, so the stream does not depend on the parameters
            u_loss, u_jitter = self._rng.random(2)
            if u_loss < link.loss:
                link.stats.lost += 1
                continue
            latency = self.delay + self.jitter * u_jitter
            if self.cycle is not None:
                latency = math.ceil(latency / self.cycle - _TIME_EPS) * self.cycle
            link.in_flight.append(Packet(sender, seq, now, now + latency, frozen))
        return seq

    def receive(self, receiver: str, now: float) -> dict[str, Packet]:
        """The latest packet (highest sequence number) from each other agent that has arrived
        at ``receiver`` by ``now``; senders never heard from are absent.

        The result is the receiver's memory: it still holds the latest packet when nothing new
        arrived this cycle (check ``silence`` / ``is_timed_out`` for staleness).
        """
        self._check_agent("receiver", receiver)
        now = _check_time("now", now)
        out: dict[str, Packet] = {}
        for sender in self.agents:
            if sender == receiver:
                continue
            link = self._links[(sender, receiver)]
            if link.in_flight:
                self._deliver(link, now)
            if link.latest is not None:
                out[sender] = link.latest
        return out

    def _deliver(self, link: _Link, now: float) -> None:
        still: list[Packet] = []
        arrived = []
        for p in link.in_flight:
            (arrived if p.arrival_time <= now + _TIME_EPS else still).append(p)
        link.in_flight = still
        # in arrival order: a packet older than the one held is stale (UDP with a sequence no.)
        arrived.sort(key=lambda p: (p.arrival_time, p.seq))
        for p in arrived:
            if link.latest is None or p.seq > link.latest.seq:
                link.latest = p
                link.stats.delivered += 1
            else:
                link.stats.stale_dropped += 1

    # ----------------------------------------------------------------------------- time-out
    def silence(self, receiver: str, sender: str, now: float) -> float:
        """Seconds since the latest packet from ``sender`` arrived at ``receiver`` (since
        ``reset`` if none has), on the receiver's clock. Call after ``receive`` at ``now``;
        it does not take in packets itself."""
        self._check_agent("receiver", receiver)
        self._check_agent("sender", sender)
        if sender == receiver:
            raise ValueError("sender: an agent does not listen to itself")
        latest = self._links[(sender, receiver)].latest
        last = self._start_time if latest is None else latest.arrival_time
        return _check_time("now", now) - last

    def age(self, receiver: str, sender: str, now: float) -> float | None:
        """``now - sent_time`` of the latest packet held (None if none): the information's age,
        which a real agent could only know with synchronised clocks (diagnostics)."""
        self._check_agent("receiver", receiver)
        self._check_agent("sender", sender)
        latest = self._links[(sender, receiver)].latest if sender != receiver else None
        return None if latest is None else _check_time("now", now) - latest.sent_time

    def is_timed_out(self, receiver: str, sender: str, now: float) -> bool:
        """True when ``receiver`` has heard nothing from ``sender`` for longer than the
        time-out: the agent must stop cooperating (section 4)."""
        return self.silence(receiver, sender, now) > self.timeout + _TIME_EPS

    def timed_out_senders(self, receiver: str, now: float) -> list[str]:
        """The senders that ``receiver`` has not heard from for longer than the time-out."""
        return [s for s in self.agents if s != receiver and self.is_timed_out(receiver, s, now)]

    def any_timed_out(self, receiver: str, now: float) -> bool:
        """True when ``receiver`` misses any other agent (cooperation needs all of them)."""
        return bool(self.timed_out_senders(receiver, now))

    # ----------------------------------------------------------------------------- stats
    def stats(self, sender: str, receiver: str) -> LinkStats:
        """Counters of the link ``sender -> receiver`` (a copy)."""
        self._check_agent("sender", sender)
        self._check_agent("receiver", receiver)
        if sender == receiver:
            raise ValueError("receiver: an agent has no link to itself")
        s = self._links[(sender, receiver)].stats
        return LinkStats(s.sent, s.lost, s.delivered, s.stale_dropped)

    @property
    def ideal(self) -> bool:
        """True when every link delivers every packet at once."""
        return self.delay == 0.0 and self.jitter == 0.0 and all(
            link.loss == 0.0 for link in self._links.values())

    def _check_agent(self, what: str, name: str) -> None:
        if name not in self._seq:
            raise ValueError(f"{what}: unknown agent {name!r}, expected one of {self.agents}")

    def __repr__(self) -> str:
        return (f"Channel(agents={list(self.agents)}, loss={self.loss}, delay={self.delay}, "
                f"jitter={self.jitter}, timeout={self.timeout}, cycle={self.cycle})")
