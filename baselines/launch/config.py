"""The launch configuration: who listens where, and the run's shared facts.

A small JSON file, the one thing every process of a launch reads (``coop-env launch`` writes
it into its run folder; ``--launch-config FILE`` supplies one with fixed ports)::

    {
      "version": 1,
      "run_id": "5f0c3a9d17e2b864",
      "simulator": "127.0.0.1:40100",
      "agents": {"youbot_a": "127.0.0.1:40101", "youbot_b": "127.0.0.1:40102"},
      "routes": {"youbot_a": {"youbot_b": "127.0.0.1:40111"},
                 "youbot_b": {"youbot_a": "127.0.0.1:40112"}},
      "key_file": "/tmp/coop-launch-x/key"
    }

``agents``: the UDP address each agent binds (and its peers send to); ``routes`` (optional):
where ``sender`` sends to reach ``receiver`` when that is not the receiver's own address (the
impairment proxy's port for that link); ``simulator``: the simulator's TCP address
(``127.0.0.1:0``: any free port, the launcher then tells the agents); ``run_id``: a random
64-bit number (hex) that every envelope carries, so packets of another launch are dropped;
``key_file`` (optional): the HMAC key, read by every process. Every address must be on the
loopback interface (127.0.0.1): nothing here is meant to be reachable from outside the
machine.
"""

from __future__ import annotations

import json
import math
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from controllers.cooperation.wire import parse_address

__all__ = ["LOOPBACK", "MIN_KEY_BYTES", "Fault", "LaunchConfig", "parse_fault", "read_key"]

LOOPBACK = "127.0.0.1"
MIN_KEY_BYTES = 16
CONFIG_VERSION = 1


def _loopback(what: str, value) -> tuple[str, int]:
    host, port = parse_address(value)
    if host != LOOPBACK:
        raise ValueError(f"{what}: {host}:{port} is not on the loopback interface; only "
                         f"{LOOPBACK} is allowed")
    return host, port


def _fmt(addr: tuple[str, int]) -> str:
    return f"{addr[0]}:{addr[1]}"


@dataclass
class LaunchConfig:
    """The parsed launch configuration (module docstring)."""

    agents: dict[str, tuple[str, int]]
    simulator: tuple[str, int] = (LOOPBACK, 0)
    routes: dict[str, dict[str, tuple[str, int]]] = field(default_factory=dict)
    run_id: int = 0
    key_file: str | None = None

    def route(self, sender: str, receiver: str) -> tuple[str, int]:
        """Where ``sender`` sends to reach ``receiver``."""
        return self.routes.get(sender, {}).get(receiver, self.agents[receiver])

    def peers(self, name: str) -> dict[str, tuple[str, int]]:
        """``name``'s peers and the addresses it sends to."""
        return {p: self.route(name, p) for p in self.agents if p != name}

    def to_dict(self) -> dict:
        out = {"version": CONFIG_VERSION, "run_id": f"{self.run_id:016x}",
               "simulator": _fmt(self.simulator),
               "agents": {a: _fmt(v) for a, v in self.agents.items()}}
        if self.routes:
            out["routes"] = {s: {r: _fmt(v) for r, v in rs.items()}
                             for s, rs in self.routes.items()}
        if self.key_file is not None:
            out["key_file"] = self.key_file
        return out

    def write(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_dict(cls, data, *, where: str = "launch config") -> LaunchConfig:
        """Check and parse; ValueError names what is wrong."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}: expected a JSON object")
        known = {"version", "run_id", "simulator", "agents", "routes", "key_file"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{where}: unknown key {unknown[0]!r}; known: {sorted(known)}")
        if data.get("version", CONFIG_VERSION) != CONFIG_VERSION:
            raise ValueError(f"{where}: version {data.get('version')!r}, this launcher reads "
                             f"{CONFIG_VERSION}")
        agents = data.get("agents")
        if not isinstance(agents, Mapping) or len(agents) < 2:
            raise ValueError(f"{where}: 'agents' must map at least 2 agent names to addresses")
        try:
            parsed = {str(a): _loopback(f"{where}: agent {a}", v) for a, v in agents.items()}
            sim = _loopback(f"{where}: simulator", data.get("simulator", f"{LOOPBACK}:0"))
            routes: dict[str, dict[str, tuple[str, int]]] = {}
            raw_routes = data.get("routes", {})
            if not isinstance(raw_routes, Mapping):
                raise ValueError(f"{where}: 'routes' must map sender -> receiver -> address")
            for s, rs in raw_routes.items():
                if s not in parsed or not isinstance(rs, Mapping):
                    raise ValueError(f"{where}: routes: unknown sender {s!r}")
                for r, v in rs.items():
                    if r not in parsed or r == s:
                        raise ValueError(f"{where}: routes[{s!r}]: bad receiver {r!r}")
                    routes.setdefault(s, {})[r] = _loopback(f"{where}: route {s}->{r}", v)
        except ValueError as exc:
            msg = str(exc)
            raise ValueError(msg if msg.startswith(where) else f"{where}: {msg}") from None
        ports = [p for _, p in parsed.values() if p]
        if len(set(ports)) != len(ports):
            raise ValueError(f"{where}: two agents bind the same port")
        if any(p == 0 for _, p in parsed.values()):
            raise ValueError(f"{where}: every agent needs a fixed port (its peers send there)")
        try:
            run_id = int(str(data.get("run_id", "0")), 16)
        except ValueError:
            raise ValueError(f"{where}: run_id must be hexadecimal") from None
        if not 0 <= run_id < 2**64:
            raise ValueError(f"{where}: run_id must fit 64 bits")
        key_file = data.get("key_file")
        if key_file is not None and not isinstance(key_file, str):
            raise ValueError(f"{where}: key_file must be a path")
        return cls(parsed, sim, routes, run_id, key_file)

    @classmethod
    def read(cls, path: str | Path) -> LaunchConfig:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"launch config: no such file {str(path)!r}")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"launch config {path}: not valid JSON ({exc})") from None
        return cls.from_dict(data, where=f"launch config {path}")


def new_run_id() -> int:
    """A random 64-bit run id (never 0, the in-process default)."""
    return secrets.randbits(64) or 1


def read_key(path: str | Path) -> bytes:
    """The HMAC key in a key file: its bytes, one trailing newline removed; at least
    :data:`MIN_KEY_BYTES`."""
    path = Path(path)
    try:
        key = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"key file {str(path)!r}: {exc.strerror}") from None
    if key.endswith(b"\n"):
        key = key[:-1]
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"key file {str(path)!r}: the key has {len(key)} bytes, at least "
                         f"{MIN_KEY_BYTES} are needed")
    return key


@dataclass(frozen=True)
class Fault:
    """A fault of the drill: ``kind`` ``kill`` (SIGKILL the process of ``target``, an agent or
    ``simulator``) or ``restart`` (start the killed agent ``target`` again) at simulated time
    ``time`` [s]."""

    kind: str
    target: str
    time: float

    def to_dict(self) -> dict:
        return {"kind": self.kind, "target": self.target, "time": self.time}


def parse_fault(kind: str, spec: str, agents: Sequence[str]) -> Fault:
    """``AGENT@T`` (``simulator@T`` too for ``kill``) as a :class:`Fault`; ValueError names
    what is wrong."""
    opt = f"--{kind}"
    if not isinstance(spec, str) or spec.count("@") != 1:
        raise ValueError(f"{opt} {spec!r}: expected AGENT@T, e.g. {agents[-1]}@1.0")
    target, t = spec.split("@")
    allowed = list(agents) + (["simulator"] if kind == "kill" else [])
    if target not in allowed:
        raise ValueError(f"{opt} {spec!r}: {target!r} is not one of {allowed}")
    try:
        time = float(t)
    except ValueError:
        raise ValueError(f"{opt} {spec!r}: T must be a time in seconds") from None
    if not (math.isfinite(time) and time >= 0.0):
        raise ValueError(f"{opt} {spec!r}: T must be >= 0")
    return Fault(kind, target, time)
