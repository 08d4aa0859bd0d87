"""A simulated network between cooperating agents (paper section 4: unreliable datagrams).

:class:`Channel` is the transport only: each datagram an agent sends is broadcast to every other
agent, and each directed link loses it or delays it on its own. What a receiver makes of what
arrives (keep the latest per sender, drop older ones, stop on a time-out) is the agent's
business (:class:`controllers.cooperation.CooperativeAgent`), exactly as on a real robot, whose
controller sees only what its socket hands it. The same agent code runs over real UDP sockets
(``coop-env launch``).

Model (per directed link sender -> receiver, independent draws):

- ``loss``: each datagram is lost with this probability (Bernoulli).
- ``delay`` + ``jitter``: a datagram sent at ``t`` arrives at ``t + delay + u``,
  ``u ~ Uniform[0, jitter)``. With ``cycle`` set, the latency is rounded *up* to a whole number
  of control cycles (a datagram is seen at the first cycle at or after its arrival); otherwise
  arrival times are continuous. Jitter can reorder datagrams; the receiver sees them in arrival
  order.

Usage, one control cycle at time ``now`` (all agents send, then all receive)::

    channel = Channel(["youbot_a", "youbot_b"], delay=0.01, loss=0.1, cycle=0.01, seed=0)
    for agent in agents:
        channel.send(agent.send(obs[agent.name], now), now)
    for agent in agents:
        ydot = agent.act(obs[agent.name], channel.receive(agent.name, now), now)

With the default (ideal) parameters a datagram sent at ``now`` arrives at the same ``now``.
Random draws come from one ``numpy.random.Generator``, two per datagram and link in a fixed
order (loss, then jitter, for receivers in agent order), so a run is reproducible from its seed
whatever the parameters. ``serialize=True`` sends every datagram through its byte layout
(:meth:`Datagram.to_bytes` / :meth:`Datagram.from_bytes`), as a socket would.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controllers.cooperation.datagram import Datagram
from controllers.tpik import check_number

__all__ = ["Channel", "LinkStats"]

# Two times closer than this (s) are the same instant: control times are sums of float cycles.
_TIME_EPS = 1e-9


@dataclass
class LinkStats:
    """Counters of one directed link."""

    sent: int = 0
    lost: int = 0
    delivered: int = 0


@dataclass
class _Link:
    loss: float
    in_flight: list[tuple[float, int, Datagram | bytes]] = field(default_factory=list)
    stats: LinkStats = field(default_factory=LinkStats)


def check_nonneg(name: str, value: float) -> float:
    """A delay or jitter [s]: finite and >= 0, else ValueError naming ``name``."""
    v = check_number(name, value)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name}: must be finite and >= 0, got {value}")
    return v


def check_probability(name: str, value: float) -> float:
    """A loss rate: in [0, 1], else ValueError naming ``name``."""
    v = check_number(name, value)
    if not (0.0 <= v <= 1.0):  # also rejects NaN
        raise ValueError(f"{name}: must be a probability in [0, 1], got {value}")
    return v


class Channel:
    """Simulated unreliable datagram network between named agents.

    Args:
        agents: agent names (at least 2, unique), e.g. ``env.possible_agents``.
        loss: datagram loss probability of every link, in [0, 1].
        delay: constant latency, s (>= 0).
        jitter: extra latency drawn uniformly in [0, jitter), s (>= 0).
        cycle: control period, s; when given, latencies are rounded up to whole cycles.
        seed: seed of the generator (or a ``numpy.random.Generator`` to use as is).
        serialize: carry bytes instead of objects (the datagrams' byte layout end to end).
    """

    def __init__(self, agents: Sequence[str], *, loss: float = 0.0, delay: float = 0.0,
                 jitter: float = 0.0, cycle: float | None = None,
                 seed: int | np.random.Generator | None = None, serialize: bool = False):
        names = [str(a) for a in agents]
        if len(names) < 2:
            raise ValueError(f"agents: need at least 2 agents, got {len(names)}")
        if len(set(names)) != len(names):
            raise ValueError(f"agents: names must be unique, got {names}")
        self.agents: tuple[str, ...] = tuple(names)
        self.loss = check_probability("loss", loss)
        self.delay = check_nonneg("delay", delay)
        self.jitter = check_nonneg("jitter", jitter)
        if cycle is not None:
            cycle = check_nonneg("cycle", cycle)
            if cycle == 0.0:
                raise ValueError("cycle: must be > 0 (or None for continuous arrival times)")
        self.cycle = cycle
        self.serialize = bool(serialize)
        self._rng = np.random.default_rng()
        self.reset(seed)

    def reset(self, seed: int | np.random.Generator | None = None) -> None:
        """Empty every link and zero the counters; per-link loss returns to ``loss``.

        ``seed`` (int or Generator) re-seeds the generator; None keeps it running (Gymnasium's
        convention)."""
        if seed is not None:
            self._rng = seed if isinstance(seed, np.random.Generator) else (
                np.random.default_rng(seed))
        self._order = 0
        self._links: dict[tuple[str, str], _Link] = {
            (s, r): _Link(self.loss) for s in self.agents for r in self.agents if s != r}
        self._from = {s: [(r, self._links[(s, r)]) for r in self.agents if r != s]
                      for s in self.agents}
        self._to = {r: [self._links[(s, r)] for s in self.agents if s != r]
                    for r in self.agents}

    def configure(self, *, loss: float | None = None, delay: float | None = None,
                  jitter: float | None = None) -> None:
        """Change the channel's parameters between episodes (None keeps one); every link's
        loss returns to ``loss``. Datagrams in flight keep their arrival times."""
        if loss is not None:
            self.loss = check_probability("loss", loss)
            for link in self._links.values():
                link.loss = self.loss
        if delay is not None:
            self.delay = check_nonneg("delay", delay)
        if jitter is not None:
            self.jitter = check_nonneg("jitter", jitter)

    def set_loss(self, loss: float, *, sender: str | None = None,
                 receiver: str | None = None) -> None:
        """Change the loss probability of the links from ``sender`` to ``receiver`` (None:
        all), e.g. ``set_loss(1.0, sender="youbot_b")`` cuts b off."""
        p = check_probability("loss", loss)
        for name, what in ((sender, "sender"), (receiver, "receiver")):
            if name is not None:
                self._check_agent(what, name)
        for (s, r), link in self._links.items():
            if (sender is None or s == sender) and (receiver is None or r == receiver):
                link.loss = p

    def send(self, datagram: Datagram, now: float) -> None:
        """Broadcast ``datagram`` from its sender at time ``now`` to every other agent; each
        link draws its own loss and latency."""
        if not isinstance(datagram, Datagram):
            raise ValueError(f"datagram: expected a Datagram, got {type(datagram).__name__}")
        self._check_agent("datagram.sender", datagram.sender)
        now = float(now)
        if not math.isfinite(now):
            raise ValueError(f"now: must be finite, got {now}")
        payload = datagram.to_bytes() if self.serialize else datagram
        links = self._from[datagram.sender]
        # two numbers per link always (loss, then jitter, receivers in agent order), so the
        # stream does not depend on the parameters; one call draws them all
        draws = self._rng.random(2 * len(links)).tolist()
        for k, (_, link) in enumerate(links):
            link.stats.sent += 1
            u_loss, u_jitter = draws[2 * k], draws[2 * k + 1]
            if u_loss < link.loss:
                link.stats.lost += 1
                continue
            latency = self.delay + self.jitter * u_jitter
            if self.cycle is not None:
                latency = math.ceil(latency / self.cycle - _TIME_EPS) * self.cycle
            self._order += 1
            link.in_flight.append((now + latency, self._order, payload))

    def receive(self, receiver: str, now: float) -> list[Datagram]:
        """The datagrams that have arrived at ``receiver`` by ``now`` and were not received
        before, in arrival order (sending order among equal arrival times)."""
        self._check_agent("receiver", receiver)
        now = float(now)
        out: list[tuple[float, int, Datagram | bytes]] = []
        for link in self._to[receiver]:
            if not link.in_flight:
                continue
            still = []
            for item in link.in_flight:
                (out if item[0] <= now + _TIME_EPS else still).append(item)
            link.stats.delivered += len(link.in_flight) - len(still)
            link.in_flight = still
        if len(out) > 1:
            out.sort(key=lambda item: (item[0], item[1]))
        if self.serialize:
            return [Datagram.from_bytes(p) for _, _, p in out]
        return [p for _, _, p in out]

    def stats(self, sender: str, receiver: str) -> LinkStats:
        """Counters of the link ``sender -> receiver`` (a copy)."""
        self._check_agent("sender", sender)
        self._check_agent("receiver", receiver)
        if sender == receiver:
            raise ValueError("receiver: an agent has no link to itself")
        s = self._links[(sender, receiver)].stats
        return LinkStats(s.sent, s.lost, s.delivered)

    @property
    def ideal(self) -> bool:
        """True when every link delivers every datagram at once."""
        return self.delay == 0.0 and self.jitter == 0.0 and all(
            link.loss == 0.0 for link in self._links.values())

    def _check_agent(self, what: str, name: str) -> None:
        if name not in self.agents:
            raise ValueError(f"{what}: unknown agent {name!r}, expected one of {self.agents}")

    def __repr__(self) -> str:
        return (f"Channel(agents={list(self.agents)}, loss={self.loss}, delay={self.delay}, "
                f"jitter={self.jitter}, cycle={self.cycle}, serialize={self.serialize})")
