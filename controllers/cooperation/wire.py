"""The agents' datagrams on a real network: an authenticated UDP envelope and one endpoint.

The paper's robots exchange ``(xdot_t,i, H_i)`` over UDP at 100 Hz, keep only the latest
packet and stop the cooperation on a time-out (section 4). :class:`UdpEndpoint` is what a
robot runs for that: one UDP socket, the peers' addresses from a configuration, ``send`` a
:class:`~controllers.cooperation.datagram.Datagram` to every peer and ``receive`` the list of
datagrams that arrived, every other packet dropped and counted by reason. What the agent makes
of what arrives (newest per peer, stale ones dropped, the time-out) stays in
:class:`~controllers.cooperation.agent.CooperativeAgent`; the simulated
:class:`~controllers.cooperation.channel.Channel` and this endpoint are interchangeable
transports for it.

Envelope, version 1 (little-endian), around the datagram's own versioned bytes::

    offset  size  field
    0       2     magic b"CW"
    2       1     envelope version (1)
    3       1     flags: bits 0-1 kind (0 datagram, 1 ping, 2 pong), bit 2 tagged
    4       16    sender id, ASCII, NUL-padded (must equal the datagram's sender)
    20      8     run id (uint64): the launch the packet belongs to
    28      4     epoch (uint32): the team's cooperation session (a rejoin starts a new one)
    32      2     payload length L (uint16)
    34      L     payload: Datagram.to_bytes() (kind 0), or a probe (kinds 1 and 2):
                  probe id (uint32), the pinger's monotonic clock [ns] (uint64)
    34+L    32    HMAC-SHA256(key, bytes 0 .. 34+L), present when tagged

With a key every packet carries the tag: a receiver with a key drops untagged packets and
packets whose tag does not verify, before it decodes anything else; the tag covers the sender
id, the run id and the epoch, so a packet cannot be re-attributed or replayed into another
launch or session. Without a key the envelope is only a frame (no protection against
anything but accidents). What this protects against and what it does not: ``README.md``,
"Running the agents as separate processes".

Drop reasons (:data:`DROP_REASONS`, counted in :attr:`UdpEndpoint.dropped`): ``truncated``,
``oversized``, ``magic``, ``version``, ``malformed`` (the envelope's, or the
:class:`~controllers.cooperation.datagram.DatagramError` reason of the datagram inside);
``untagged`` (a key is configured, the packet has no tag), ``tagged`` (no key configured, the
packet has one: the team is configured inconsistently), ``bad_tag``; ``own`` (the endpoint's
own id), ``unknown_sender`` (not in the configuration); ``session`` (another run id, or an
earlier epoch; datagrams of a later epoch, from a peer that switched first, are kept until
this endpoint switches too, at most 64).
Replayed and reordered datagrams of the current session pass the endpoint and are dropped by
the agent (``CooperativeAgent.dropped["stale"]``): sequence numbers are the agent's business.

Probes: :meth:`UdpEndpoint.ping` sends a ping to every peer; an endpoint answers a ping it
receives with a pong to that peer's configured address (never to the packet's source address,
so a forged ping cannot make it reflect traffic elsewhere), and the pinger records the round
trip (:attr:`UdpEndpoint.rtt`). Probes go through the same sockets, envelope and checks as the
datagrams.
"""

from __future__ import annotations

import hashlib
import hmac
import select
import socket
import struct
import time
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass

from controllers.cooperation.datagram import MAX_SIZE, NAME_BYTES, Datagram, DatagramError

__all__ = ["DROP_REASONS", "ENVELOPE_HEADER", "ENVELOPE_VERSION", "KIND_DATAGRAM", "KIND_PING",
           "KIND_PONG", "MAX_PACKET", "TAG_SIZE", "Envelope", "UdpEndpoint", "WireError",
           "open_envelope", "parse_address", "seal"]

MAGIC = b"CW"
ENVELOPE_VERSION = 1
_HEAD = struct.Struct("<2sBB16sQIH")  # magic, version, flags, sender, run id, epoch, length
ENVELOPE_HEADER = _HEAD.size
"""Size of the envelope's header (34 bytes)."""
TAG_SIZE = 32
KIND_DATAGRAM, KIND_PING, KIND_PONG = 0, 1, 2
_KIND_MASK = 0x03
_FLAG_TAGGED = 0x04
_KNOWN_FLAGS = _KIND_MASK | _FLAG_TAGGED
_PROBE = struct.Struct("<IQ")  # probe id, the pinger's monotonic clock [ns]
MAX_PACKET = ENVELOPE_HEADER + MAX_SIZE + TAG_SIZE
"""The largest valid packet (a datagram with 6 arm-constraint rows, tagged)."""
_RECV_BYTES = 65536  # read whole UDP payloads, so that oversized ones are seen as such
_U32, _U64 = 2**32, 2**64
_MAX_PENDING_PINGS = 256
_MAX_EARLY = 64  # datagrams of a later epoch kept until the switch (a few cycles' worth)

DROP_REASONS = ("truncated", "oversized", "magic", "version", "malformed", "untagged",
                "tagged", "bad_tag", "own", "unknown_sender", "session")


class WireError(ValueError):
    """A packet that is not a valid envelope for this endpoint; ``reason`` is one of
    :data:`DROP_REASONS`."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"packet {reason}: {message}")
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Envelope:
    """A checked envelope: who sent it, in which launch and session, and its payload."""

    kind: int
    sender: str
    run_id: int
    epoch: int
    payload: bytes


def _name_bytes(name: str) -> bytes:
    if not isinstance(name, str) or not name or not name.isascii() or len(name) > NAME_BYTES \
            or "\0" in name:
        raise ValueError(f"sender id: a non-empty ASCII name of at most {NAME_BYTES} "
                         f"characters, got {name!r}")
    return name.encode("ascii")


def _check_key(key: bytes | None) -> bytes | None:
    if key is None:
        return None
    if not isinstance(key, bytes | bytearray) or not key:
        raise ValueError("key: non-empty bytes or None")
    return bytes(key)


def seal(kind: int, sender: str, payload: bytes, *, run_id: int = 0, epoch: int = 0,
         key: bytes | None = None) -> bytes:
    """The envelope around ``payload`` (module docstring), tagged when ``key`` is given."""
    if kind not in (KIND_DATAGRAM, KIND_PING, KIND_PONG):
        raise ValueError(f"kind: 0, 1 or 2, got {kind!r}")
    if not 0 <= int(run_id) < _U64 or not 0 <= int(epoch) < _U32:
        raise ValueError(f"run_id must fit 64 bits and epoch 32 bits, got {run_id}, {epoch}")
    if len(payload) > MAX_SIZE:
        raise ValueError(f"payload: at most {MAX_SIZE} bytes, got {len(payload)}")
    key = _check_key(key)
    flags = kind | (_FLAG_TAGGED if key is not None else 0)
    head = _HEAD.pack(MAGIC, ENVELOPE_VERSION, flags, _name_bytes(sender), int(run_id),
                      int(epoch), len(payload))
    body = head + bytes(payload)
    if key is None:
        return body
    return body + hmac.new(key, body, hashlib.sha256).digest()


def open_envelope(data: bytes | bytearray | memoryview, *, key: bytes | None = None
                  ) -> Envelope:
    """Check the envelope's frame and, with ``key``, its tag; :class:`WireError` names what
    was wrong. Who may send and which session is current are the endpoint's checks."""
    buf = bytes(data)
    size = len(buf)
    if size < ENVELOPE_HEADER:
        raise WireError("truncated", f"{size} bytes, the envelope header alone has "
                                     f"{ENVELOPE_HEADER}")
    if size > MAX_PACKET:
        raise WireError("oversized", f"{size} bytes, at most {MAX_PACKET}")
    magic, version, flags, raw, run_id, epoch, length = _HEAD.unpack_from(buf)
    if magic != MAGIC:
        raise WireError("magic", f"starts with {magic!r}, expected {MAGIC!r}")
    if version != ENVELOPE_VERSION:
        raise WireError("version", f"envelope version {version}, this endpoint reads "
                                   f"{ENVELOPE_VERSION}")
    kind = flags & _KIND_MASK
    if flags & ~_KNOWN_FLAGS or kind not in (KIND_DATAGRAM, KIND_PING, KIND_PONG):
        raise WireError("malformed", f"flags {flags:#04x}")
    tagged = bool(flags & _FLAG_TAGGED)
    want = ENVELOPE_HEADER + length + (TAG_SIZE if tagged else 0)
    if size != want:
        raise WireError("truncated" if size < want else "malformed",
                        f"{size} bytes, {want} for a payload of {length}")
    name = raw.rstrip(b"\0")
    if not name or b"\0" in name or not name.isascii():
        raise WireError("malformed", f"sender id {raw!r}")
    key = _check_key(key)
    if key is not None:
        if not tagged:
            raise WireError("untagged", "this endpoint requires an HMAC tag")
        body, tag = buf[:-TAG_SIZE], buf[-TAG_SIZE:]
        if not hmac.compare_digest(hmac.new(key, body, hashlib.sha256).digest(), tag):
            raise WireError("bad_tag", "the HMAC-SHA256 tag does not verify")
    elif tagged:
        raise WireError("tagged", "a tagged packet, and this endpoint has no key")
    payload = buf[ENVELOPE_HEADER:ENVELOPE_HEADER + length]
    return Envelope(kind, name.decode("ascii"), run_id, epoch, payload)


def parse_address(value: str | tuple[str, int]) -> tuple[str, int]:
    """``"host:port"`` or ``(host, port)`` as ``(host, port)``; ValueError otherwise."""
    if isinstance(value, tuple | list) and len(value) == 2:
        host, port = value
    elif isinstance(value, str) and value.count(":") == 1:
        host, port = value.split(":")
    else:
        raise ValueError(f"address: expected 'host:port', got {value!r}")
    try:
        port = int(port)
    except (TypeError, ValueError):
        raise ValueError(f"address {value!r}: the port must be an integer") from None
    if not isinstance(host, str) or not host or not 0 <= port < 65536:
        raise ValueError(f"address {value!r}: expected a host and a port in [0, 65535]")
    return host, port


class UdpEndpoint:
    """One agent's UDP socket: datagrams out to every peer, checked datagrams in.

    Args:
        name: this agent's id (the envelope's sender id; ``own`` packets are dropped).
        address: where to bind, ``"host:port"`` or ``(host, port)`` (port 0: any free one).
        peers: peer id -> the address to send to (the peer's socket, or a relay in front of
            it); only these ids are accepted as senders.
        key: the team's HMAC-SHA256 key (None: untagged envelopes).
        run_id, epoch: the launch and the cooperation session this endpoint belongs to;
            packets of any other are dropped (``session``). :attr:`epoch` may be changed (a
            rejoin handshake).

    Counters: :attr:`sent` and :attr:`accepted` (datagrams per peer), :attr:`dropped` (per
    reason, :data:`DROP_REASONS`), :attr:`held` (of a later epoch, kept for the switch),
    :attr:`send_errors` (per peer), :attr:`rtt` (seconds, per peer, from :meth:`ping`).
    """

    def __init__(self, name: str, address: str | tuple[str, int],
                 peers: Mapping[str, str | tuple[str, int]], *, key: bytes | None = None,
                 run_id: int = 0, epoch: int = 0) -> None:
        self.name = name
        _name_bytes(name)
        self.peers: dict[str, tuple[str, int]] = {}
        for p, addr in peers.items():
            _name_bytes(p)
            if p == name:
                raise ValueError(f"peers: {name!r} is this endpoint itself")
            self.peers[p] = parse_address(addr)
        self.key = _check_key(key)
        if not 0 <= int(run_id) < _U64:
            raise ValueError(f"run_id: a 64-bit unsigned integer, got {run_id!r}")
        self.run_id = int(run_id)
        self.epoch = epoch
        self.sent = dict.fromkeys(self.peers, 0)
        self.accepted = dict.fromkeys(self.peers, 0)
        self.send_errors = dict.fromkeys(self.peers, 0)
        self.dropped = dict.fromkeys(DROP_REASONS, 0)
        self.rtt: dict[str, list[float]] = {p: [] for p in self.peers}
        self.pings_sent = 0
        self._pending: OrderedDict[tuple[str, int], int] = OrderedDict()
        self._probe_id = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind(parse_address(address))
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)

    # ------------------------------------------------------------------------- lifecycle
    @property
    def epoch(self) -> int:
        """The cooperation session whose packets are accepted (and stamped on sent ones)."""
        return self._epoch

    @epoch.setter
    def epoch(self, value: int) -> None:
        value = int(value)
        if not 0 <= value < _U32:
            raise ValueError(f"epoch: a 32-bit unsigned integer, got {value}")
        self._epoch = value
        if not hasattr(self, "_early"):
            self._early: list[Envelope] = []
            self._released: list[Datagram] = []
            return
        keep = []
        for env in self._early:  # datagrams that arrived before this endpoint's switch
            if env.epoch == value:
                try:
                    self._released.append(self._datagram(env))
                except (WireError, DatagramError) as exc:
                    self.dropped[exc.reason] += 1
            elif env.epoch > value:
                keep.append(env)
            else:
                self.dropped["session"] += 1
        self._early = keep

    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)``."""
        return self._sock.getsockname()

    def fileno(self) -> int:
        """The socket's descriptor (for ``select``)."""
        return self._sock.fileno()

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> UdpEndpoint:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------- out
    def _send_to(self, peer: str, packet: bytes) -> None:
        try:
            self._sock.sendto(packet, self.peers[peer])
        except OSError:  # e.g. a full buffer: UDP drops, so does this endpoint (counted)
            self.send_errors[peer] += 1

    def send(self, datagram: Datagram) -> None:
        """Send ``datagram`` (this endpoint's own) to every peer."""
        if not isinstance(datagram, Datagram):
            raise ValueError(f"datagram: expected a Datagram, got {type(datagram).__name__}")
        if datagram.sender != self.name:
            raise ValueError(f"datagram.sender {datagram.sender!r} is not this endpoint "
                             f"({self.name!r})")
        packet = seal(KIND_DATAGRAM, self.name, datagram.to_bytes(), run_id=self.run_id,
                      epoch=self._epoch, key=self.key)
        for p in self.peers:
            self._send_to(p, packet)
            self.sent[p] += 1

    def ping(self) -> None:
        """Send a probe to every peer; its pong adds a round-trip sample to :attr:`rtt`."""
        for p in self.peers:
            self._probe_id = (self._probe_id + 1) % _U32
            t = time.monotonic_ns()
            self._pending[(p, self._probe_id)] = t
            while len(self._pending) > _MAX_PENDING_PINGS:  # lost probes are forgotten
                self._pending.popitem(last=False)
            self._send_to(p, seal(KIND_PING, self.name, _PROBE.pack(self._probe_id, t),
                                  run_id=self.run_id, epoch=self._epoch, key=self.key))
            self.pings_sent += 1

    # ------------------------------------------------------------------------- in
    def feed(self, packet: bytes | bytearray | memoryview) -> Datagram | None:
        """Take in one received packet: the :class:`Datagram` it carries, or None (dropped
        and counted, or a probe, answered or recorded). Never raises on bad input."""
        try:
            env = open_envelope(packet, key=self.key)
            if env.sender == self.name:
                raise WireError("own", "a packet with this endpoint's own id")
            if env.sender not in self.peers:
                raise WireError("unknown_sender", f"sender {env.sender!r} is not configured")
            if env.run_id == self.run_id and env.epoch > self._epoch and \
                    env.kind == KIND_DATAGRAM:
                # a peer already in the next epoch (it heard of it first): kept until this
                # endpoint gets there, so the cycle of a switch loses nothing
                if len(self._early) >= _MAX_EARLY:
                    raise WireError("session", "too many datagrams of a later epoch")
                self._early.append(env)
                return None
            if env.run_id != self.run_id or env.epoch != self._epoch:
                raise WireError("session", f"run {env.run_id:#x} epoch {env.epoch}, this "
                                           f"endpoint is in run {self.run_id:#x} epoch "
                                           f"{self._epoch}")
            if env.kind == KIND_DATAGRAM:
                return self._datagram(env)
            if len(env.payload) != _PROBE.size:
                raise WireError("malformed", f"a probe of {len(env.payload)} bytes")
            probe_id, t = _PROBE.unpack(env.payload)
            if env.kind == KIND_PING:
                self._send_to(env.sender, seal(KIND_PONG, self.name, env.payload,
                                               run_id=self.run_id, epoch=self._epoch,
                                               key=self.key))
            else:
                sent = self._pending.pop((env.sender, probe_id), None)
                if sent == t:  # a pong of a probe this endpoint sent and still waits for
                    self.rtt[env.sender].append((time.monotonic_ns() - t) * 1e-9)
            return None
        except (WireError, DatagramError) as exc:
            self.dropped[exc.reason] += 1
            return None

    def _datagram(self, env: Envelope) -> Datagram:
        dg = Datagram.from_bytes(env.payload)
        if dg.sender != env.sender:
            raise WireError("malformed", f"datagram sender {dg.sender!r} in an envelope from "
                                         f"{env.sender!r}")
        self.accepted[env.sender] += 1
        return dg

    def receive(self, timeout: float = 0.0) -> list[Datagram]:
        """The datagrams that arrived, in arrival order: waits up to ``timeout`` seconds for
        the first packet, then takes in every packet already queued."""
        out: list[Datagram] = self._released
        self._released = []
        if out:
            timeout = 0.0
        if timeout > 0.0:
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return out
        while True:
            try:
                packet = self._sock.recv(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # e.g. an ICMP error reported on the socket: read on next call
                return out
            dg = self.feed(packet)
            if dg is not None:
                out.append(dg)

    @property
    def held(self) -> int:
        """Datagrams of a later epoch kept for the switch (neither accepted nor dropped)."""
        return len(self._early)

    def stats(self) -> dict:
        """The counters as plain values."""
        return {"sent": dict(self.sent), "accepted": dict(self.accepted),
                "dropped": dict(self.dropped), "send_errors": dict(self.send_errors),
                "held_for_next_epoch": self.held,
                "pings_sent": self.pings_sent,
                "pongs": {p: len(v) for p, v in self.rtt.items()}}

    def __repr__(self) -> str:
        return (f"UdpEndpoint({self.name!r}, {self.address}, peers={list(self.peers)}, "
                f"tagged={self.key is not None}, run={self.run_id:#x}, epoch={self._epoch})")
