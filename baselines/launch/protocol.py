"""The simulator link: what the simulator process and one agent process say to each other.

The simulator stands in for the robots' hardware: each agent process gets its own robot's
observation from it and gives back its velocity command. The link is one TCP connection per
agent on the loopback interface (reliable and ordered, like a robot's internal bus, and a dead
peer shows as an end of stream at once); the agents' exchange with each other is the UDP of
:mod:`controllers.cooperation.wire`, not this.

Frames: ``u32 length`` (of what follows the kind), ``u8 kind``, body. Handshake and lifecycle
frames carry JSON; the per-cycle frames are binary, every number a float64 as computed, so
that the lockstep mode reproduces the in-process run bit for bit::

    agent connects          simulator -> CHALLENGE {nonce, run_id, version}
                            agent     -> HELLO {name, pid, incarnation, nonce, mac}
                            simulator -> WELCOME {facts, mac} or REJECT {reason}
                            agent     -> READY {startup_s}
    every control cycle     simulator -> STEP: cycle, epoch, now, live mask, observation
                            agent     -> REPLY: cycle, epoch, command, the cycle's record
    end                     simulator -> STOP {}

With a key, HELLO's ``mac`` is HMAC-SHA256 over the simulator's nonce, the run id and the
agent's name, and WELCOME's over the agent's nonce and the same: each side proves it holds the
key before the other acts on anything it says (:func:`handshake_mac`).

STEP body: ``<IIdI`` (cycle, epoch, now [s], live mask: bit i set while agent i of the team
is alive and admitted), then the observation (float64). REPLY body: ``<IIBIIIiI`` (cycle,
epoch, flags, the team masks of ``timed_out``, ``peer_stopped``, ``waiting_for``, the record's
``fusion_cycle`` (-1: None) and ``fusion_age``), then float64:
the command sent to the robot (8) and the :class:`~controllers.cooperation.agent.AgentRecord`
essentials that :func:`controllers.cooperation.diagnose` reads (``time``, ``ydot_noncoop`` (8),
``tool_jacobian`` (48), ``xdot_noncoop`` (6), ``activations`` (3), ``manipulability``,
``joint_limit_margin``, the kinematic layer's ``command`` (8)), then, if flagged, the cycle's
:class:`~controllers.cooperation.equations.CooperativeStep` (``error_norm`` (N), ``mu`` (N),
``xhat`` (6), ``xtilde`` (6), ``references`` (6 N)) and ``xdot_arm`` (6). Flags: bit 0
cooperating, bit 1 stopped, bit 2 step, bit 3 xdot_arm.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import socket
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controllers.cooperation.agent import AgentRecord
from controllers.cooperation.equations import CooperativeStep
from controllers.cooperation.view import AgentObservation

__all__ = ["BYE", "CHALLENGE", "HELLO", "PROTOCOL_VERSION", "READY", "REJECT", "REPLY", "STEP",
           "STOP", "WELCOME", "FrameReader", "LinkClosed", "Reply", "Step", "handshake_mac",
           "pack_reply", "pack_step", "send_frame", "send_json", "unpack_reply", "unpack_step"]

PROTOCOL_VERSION = 1
CHALLENGE, HELLO, WELCOME, REJECT, READY, STEP, REPLY, STOP, BYE = range(1, 10)
_JSON_KINDS = {CHALLENGE, HELLO, WELCOME, REJECT, READY, STOP, BYE}
_FRAME = struct.Struct("<IB")
MAX_FRAME = 1 << 20  # far above any frame of this protocol: a larger length is an error
_STEP = struct.Struct("<IIdI")
_REPLY = struct.Struct("<IIBIIIiI")
_COOP, _STOPPED, _HAS_STEP, _HAS_ARM = 1, 2, 4, 8
_RECORD_FLOATS = 8 + 1 + 8 + 48 + 6 + 3 + 1 + 1 + 8  # command, then the record essentials


class LinkClosed(ConnectionError):
    """The other end closed the link (or sent something this protocol cannot read)."""


def handshake_mac(key: bytes | None, role: bytes, nonce: str, run_id: str, name: str) -> str:
    """HMAC-SHA256 (hex) proving ``key`` to the other side; "" without a key."""
    if key is None:
        return ""
    msg = b"\0".join((role, nonce.encode(), run_id.encode(), name.encode()))
    return hmac.new(key, msg, hashlib.sha256).hexdigest()


def send_frame(sock: socket.socket, kind: int, body: bytes) -> None:
    """One frame, whole (blocking)."""
    sock.sendall(_FRAME.pack(len(body), kind) + body)


def send_json(sock: socket.socket, kind: int, obj) -> None:
    send_frame(sock, kind, json.dumps(obj).encode())


class FrameReader:
    """Reassembles frames from a stream socket: :meth:`feed` takes bytes, :meth:`frames`
    yields ``(kind, body)``; JSON frames come decoded."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> None:
        self._buf += data

    def frames(self):
        buf = self._buf
        while len(buf) >= _FRAME.size:
            length, kind = _FRAME.unpack_from(buf)
            if length > MAX_FRAME or not CHALLENGE <= kind <= BYE:
                raise LinkClosed(f"bad frame header (kind {kind}, {length} bytes)")
            end = _FRAME.size + length
            if len(buf) < end:
                return
            body = bytes(buf[_FRAME.size:end])
            del buf[:end]
            if kind in _JSON_KINDS:
                try:
                    body = json.loads(body)
                except ValueError:
                    raise LinkClosed(f"frame kind {kind}: not JSON") from None
            yield kind, body


@dataclass(frozen=True, slots=True)
class Step:
    cycle: int
    epoch: int
    now: float
    live: int
    obs: np.ndarray


@dataclass(frozen=True, slots=True)
class Reply:
    cycle: int
    epoch: int
    command: np.ndarray
    record: AgentRecord


def pack_step(cycle: int, epoch: int, now: float, live: int, obs: np.ndarray) -> bytes:
    return _STEP.pack(cycle, epoch, now, live) + np.ascontiguousarray(obs, "<f8").tobytes()


def unpack_step(body: bytes, size: int) -> Step:
    if len(body) != _STEP.size + 8 * size:
        raise LinkClosed(f"STEP of {len(body)} bytes, expected {_STEP.size + 8 * size}")
    cycle, epoch, now, live = _STEP.unpack_from(body)
    obs = np.frombuffer(body, "<f8", size, _STEP.size).astype(np.float64)
    return Step(cycle, epoch, now, live, obs)


def _mask(names: Sequence[str], team: Sequence[str]) -> int:
    return sum(1 << team.index(a) for a in names if a in team)


def _names(mask: int, team: Sequence[str]) -> tuple[str, ...]:
    return tuple(a for i, a in enumerate(team) if mask >> i & 1)


def pack_reply(cycle: int, epoch: int, command: np.ndarray, rec: AgentRecord,
               team: Sequence[str]) -> bytes:
    """A REPLY: the command and the record essentials (module docstring)."""
    team = list(team)
    flags = (_COOP if rec.cooperating else 0) | (_STOPPED if rec.stopped else 0)
    parts = [np.asarray(command, np.float64).ravel(), [rec.time], rec.ydot_noncoop,
             np.asarray(rec.tool_jacobian).ravel(), rec.xdot_noncoop, rec.activations,
             [rec.manipulability, rec.joint_limit_margin], rec.command]
    if rec.step is not None:
        s = rec.step
        flags |= _HAS_STEP
        parts += [s.error_norm, s.mu, s.xhat, s.xtilde, np.asarray(s.references).ravel()]
    if rec.xdot_arm is not None:
        flags |= _HAS_ARM
        parts.append(rec.xdot_arm)
    fusion_cycle = -1 if rec.fusion_cycle is None else int(rec.fusion_cycle)
    head = _REPLY.pack(cycle, epoch, flags, _mask(rec.timed_out, team),
                       _mask(rec.peer_stopped, team), _mask(rec.waiting_for, team),
                       fusion_cycle, int(rec.fusion_age))
    return head + np.concatenate([np.asarray(p, np.float64).ravel() for p in parts]).astype(
        "<f8").tobytes()


def unpack_reply(body: bytes, team: Sequence[str], view: AgentObservation) -> Reply:
    """A REPLY as the command and an :class:`AgentRecord` whose ``view`` is ``view`` (the
    observation the simulator sent for this cycle, parsed there)."""
    team = list(team)
    n = len(team)
    if len(body) < _REPLY.size:
        raise LinkClosed(f"REPLY of {len(body)} bytes")
    cycle, epoch, flags, m_out, m_stop, m_wait, f_cycle, f_age = _REPLY.unpack_from(body)
    want = _RECORD_FLOATS + (12 + 8 * n if flags & _HAS_STEP else 0) + (
        6 if flags & _HAS_ARM else 0)
    if len(body) != _REPLY.size + 8 * want:
        raise LinkClosed(f"REPLY of {len(body)} bytes, expected {_REPLY.size + 8 * want}")
    f = np.frombuffer(body, "<f8", want, _REPLY.size).astype(np.float64)
    at = 0

    def take(k: int) -> np.ndarray:
        nonlocal at
        out = f[at:at + k].copy()
        at += k
        return out

    command = take(8)
    time_ = float(take(1)[0])
    ydot, J, xdot, act, mm, rec_cmd = take(8), take(48).reshape(6, 8), take(6), take(3), \
        take(2), take(8)
    step = None
    if flags & _HAS_STEP:
        step = CooperativeStep(take(n), take(n), take(6), take(6), take(6 * n).reshape(n, 6))
    arm = take(6) if flags & _HAS_ARM else None
    rec = AgentRecord(time_, view, ydot, J, xdot, (float(act[0]), float(act[1]), float(act[2])),
                      float(mm[0]), float(mm[1]), command=rec_cmd,
                      cooperating=bool(flags & _COOP), stopped=bool(flags & _STOPPED),
                      timed_out=_names(m_out, team), peer_stopped=_names(m_stop, team),
                      waiting_for=_names(m_wait, team), step=step, xdot_arm=arm,
                      fusion_cycle=None if f_cycle < 0 else f_cycle, fusion_age=f_age)
    return Reply(cycle, epoch, command, rec)
