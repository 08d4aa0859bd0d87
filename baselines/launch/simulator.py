"""The simulator process: the MuJoCo environment, standing in for the robots' hardware.

::

    python -m baselines.launch.simulator --spec RUN/spec.json     (started by coop-env launch)

It owns the ``coop_env`` ParallelEnv and plays one episode with
:func:`baselines.experiments.episode.run_episode`, the runner of ``coop-env evaluate``, so the
metrics and the trace are computed by the same code. The policy it hands the runner is a
:class:`RemoteTeam`: each control cycle it sends every agent process its own observation over
that agent's simulator link (:mod:`baselines.launch.protocol`) and applies the commands that
come back; the agents' records come back with them and :func:`controllers.cooperation.diagnose`
turns them into the cycle's diagnostics, exactly as the in-process policy does.

Timing modes: ``lockstep`` advances when every live agent has answered (deterministic, as fast
as the machine allows); ``realtime`` sends the observations every 10 ms of wall-clock time and
applies whatever arrived by the deadline, 9 ms after the tick (:data:`SIM_RESERVE`: the last
millisecond is the physics step's): an agent whose command misses it is counted, and its robot
keeps its last command until the time-out has passed, then is held.

Faults (``spec["faults"]``): before the first cycle at or after a fault's time the simulator
reports it on stdout and, in lockstep, waits for the launcher's acknowledgement (so the kill
falls between two given cycles and the drill is reproducible). A dead agent's robot is held
(zero velocity) from the first cycle the simulator finds its link closed; its peers find out
on their own, by their time-out. The trace gets ``alive``, ``held`` and ``on_time`` (T, N).

The rejoin handshake (never silently mid-carry): a restarted agent process connects and
passes the challenge like any agent, builds its controller and reports READY, and then waits.
It is admitted only at the first cycle at which every live agent's last record says it has
stopped cooperating (its robot commanded to zero); at that cycle the simulator starts a new
cooperation epoch: every STEP carries the new epoch number, every agent restarts its
controller (``CooperativeAgent.reset``: sequence numbers from 1, waiting for every peer) and
its endpoint accepts only envelopes of the new epoch, so nothing the old process sent can
reach the new fusion. While any agent still cooperates the restarted one only waits (and the
JSON says so). With the noncoop policy there is no cooperation to protect and the agent is
admitted at once.

Events on stdout, one JSON object per line: ``listening``, ``ready``, ``progress``, ``fault``
(``ack`` expected on stdin in lockstep), ``agent_lost``, ``rejoined``, ``error``, ``done``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import secrets
import select
import socket
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from baselines.launch import protocol as pr
from baselines.launch._util import emit, exit_now, log, percentiles
from baselines.launch.config import read_key

__all__ = ["RemoteTeam", "main"]

_EPS = 1e-9
_HELLO_S = 10.0  # how long a new connection may take to say who it is
EXCHANGE_BUDGET = 0.3
"""Realtime: how long (a fraction of the period) an agent waits for its peers' datagrams of the
cycle before acting with the newest it holds: on this loopback they take about a millisecond,
and the command must still be computed and sent before the deadline."""
SIM_RESERVE = 0.1
"""Realtime: the last tenth of each control period (1 ms at 100 Hz) is the simulator's, for
the physics step and its bookkeeping; a command must arrive before it (the deadline), so that
the 100 Hz schedule holds whatever the agents do."""


class _Link:
    """One agent process's connection, from the challenge to its end."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.reader = pr.FrameReader()
        self.nonce = secrets.token_hex(16)
        self.state = "challenged"  # -> welcomed -> ready -> admitted -> closed
        self.name: str | None = None
        self.pid: int | None = None
        self.incarnation = 0
        self.startup_s: float | None = None
        self.bye: dict | None = None
        self.reply: pr.Reply | None = None
        self.t_step = 0.0
        self.created = time.monotonic()

    def fileno(self) -> int:
        return self.sock.fileno()


class _Slot:
    """What the simulator keeps about one robot's agent across its processes."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.link: _Link | None = None
        self.last_record = None
        self.last_command = np.zeros(8)
        self.last_reply_mono = -math.inf
        self.stopped = False
        self.response_ms: list[float] = []
        self.misses = 0
        self.late = 0
        self.deaths: list[dict] = []
        self.held_since: float | None = None
        self.processes: list[dict] = []
        self.deferred = False


class RemoteTeam:
    """The agent processes as one policy for :func:`run_episode` (module docstring)."""

    def __init__(self, env, spec: dict, listener: socket.socket, key: bytes | None) -> None:
        from controllers.cooperation import ObservationParser, parse_policy

        u = env.unwrapped
        self.env = env
        self.agents = list(u.possible_agents)
        self.obs_index = dict(u.obs_index)
        self.parser = ObservationParser(self.obs_index)
        self.dt = 1.0 / float(u.control_hz)
        self.spec = spec
        self.policy = spec["policy"]
        kind = parse_policy(self.policy, self.agents)[0]
        self.kind = "noncoop" if kind == "noncoop" else "cooperative"
        from controllers.cooperation import ControllerConfig

        # the agents' joint-limit task on the set the env's drivers enforce, as ScriptedPolicy
        # does in process (the facts carry it to every agent)
        self.config = ControllerConfig.from_dict(spec["config"]).with_joint_limits(
            getattr(u, "arm_limits", "mechanical"))
        self.mu0 = self.config.mu0
        self.lockstep = spec["mode"] == "lockstep"
        self.listener = listener
        self.key = key
        self.run_id = spec["run_id"]
        self.slots = {a: _Slot(a) for a in self.agents}
        self.links: list[_Link] = []
        self.faults = sorted(enumerate(spec.get("faults", [])), key=lambda f: f[1]["time"])
        self.fired: list[dict] = []
        self.rejoins: list[dict] = []
        self.deferrals: list[dict] = []
        self.stop_events: list[dict] = []
        self.epoch = 0
        self.cycle = 0
        self._time = 0.0
        self._diag = None
        self._pending = None
        self.alive_log: list[list[bool]] = []
        self.held_log: list[list[bool]] = []
        self.on_time_log: list[list[bool]] = []
        self.lateness_ms: list[float] = []
        self.overruns = 0
        self.warmup_obs: list[float] = []
        self._t0: float | None = None
        self._next_tick = self._tick = self._deadline = 0.0

    # ------------------------------------------------------------------------- links
    def facts(self) -> dict:
        """What every agent learns at the handshake (the env's published facts)."""
        return {"team": self.agents,
                "obs_index": {k: [s.start, s.stop] for k, s in self.obs_index.items()},
                "obs_size": self.parser.size, "dt": self.dt, "policy": self.policy,
                "config": self.config.to_dict(), "mode": self.spec["mode"],
                "lockstep_grace": self.spec["lockstep_grace"],
                "exchange_budget": EXCHANGE_BUDGET * self.dt
                if self.spec.get("exchange_budget") is None else self.spec["exchange_budget"],
                "watchdog": self.spec["watchdog"], "first_step_s": self.spec["first_step_s"],
                "ping": not self.lockstep, "warmup_obs": self.warmup_obs,
                "latency": float(self.spec.get("latency", 0.0))}

    def _poll(self, timeout: float) -> None:
        """Accept connections, read every link, handle complete frames; waits up to
        ``timeout`` seconds for something to happen."""
        now = time.monotonic()
        for lk in self.links:  # a connection that never says who it is is not kept
            if lk.state == "challenged" and now - lk.created > _HELLO_S:
                self._close(lk, f"no HELLO within {_HELLO_S:.0f} s")
        socks = [self.listener, *[lk for lk in self.links if lk.state != "closed"]]
        try:
            r, _, _ = select.select(socks, [], [], max(timeout, 0.0))
        except InterruptedError:
            return
        for s in r:
            if s is self.listener:
                try:
                    conn, _ = self.listener.accept()
                except (BlockingIOError, InterruptedError):
                    continue
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                lk = _Link(conn)
                self.links.append(lk)
                try:
                    pr.send_json(conn, pr.CHALLENGE, {"version": pr.PROTOCOL_VERSION,
                                                      "nonce": lk.nonce,
                                                      "run_id": self.run_id})
                    conn.setblocking(False)
                except OSError:
                    self._close(lk, "gone before the challenge")
                continue
            lk = s
            try:
                data = lk.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if not data:
                self._close(lk, "end of stream")
                continue
            lk.reader.feed(data)
            try:
                for kind, body in lk.reader.frames():
                    self._handle(lk, kind, body)
            except (pr.LinkClosed, KeyError, TypeError, ValueError) as exc:
                self._close(lk, f"protocol error: {exc}")

    def _send(self, lk: _Link, kind: int, body: bytes) -> bool:
        lk.sock.setblocking(True)
        try:
            pr.send_frame(lk.sock, kind, body)
            return True
        except OSError:
            self._close(lk, "send failed")
            return False
        finally:
            if lk.state != "closed":
                lk.sock.setblocking(False)

    def _reject(self, lk: _Link, reason: str) -> None:
        self._send(lk, pr.REJECT, json.dumps({"reason": reason}).encode())
        log("simulator", f"refused a connection: {reason}")
        self._close(lk, "refused")

    def _handle(self, lk: _Link, kind: int, body) -> None:
        if lk.state == "challenged" and kind == pr.HELLO:
            name = body.get("name")
            if name not in self.slots:
                return self._reject(lk, f"{name!r} is not an agent of this team {self.agents}")
            if body.get("run_id") != self.run_id:
                return self._reject(lk, "another launch (run id)")
            want = pr.handshake_mac(self.key, b"hello", lk.nonce, self.run_id, name)
            if self.key is not None and not _equal(body.get("mac", ""), want):
                return self._reject(lk, f"{name}: bad handshake MAC (wrong or no key)")
            slot = self.slots[name]
            if slot.link is not None and slot.link.state != "closed":
                return self._reject(lk, f"{name} is already connected")
            if self.cycle > 0 and not slot.deaths:
                return self._reject(lk, f"{name} cannot join a running episode it never left")
            lk.name, lk.pid = name, int(body.get("pid", 0))
            lk.incarnation = int(body.get("incarnation", 0))
            slot.link = lk
            facts = self.facts()
            facts["mac"] = pr.handshake_mac(self.key, b"welcome", str(body.get("nonce", "")),
                                            self.run_id, name)
            if self._send(lk, pr.WELCOME, json.dumps(facts).encode()):
                lk.state = "welcomed"
        elif lk.state == "welcomed" and kind == pr.READY:
            lk.state = "ready"
            lk.startup_s = float(body.get("startup_s", 0.0))
        elif lk.state == "admitted" and kind == pr.REPLY:
            i = self.agents.index(lk.name)
            rep = pr.unpack_reply(body, self.agents, self._views[i])
            slot = self.slots[lk.name]
            t = time.monotonic()
            if rep.cycle == self.cycle and rep.epoch == self.epoch and lk.reply is None and \
                    (self.lockstep or t <= self._deadline):
                lk.reply = rep
                slot.response_ms.append((t - lk.t_step) * 1e3)
            else:
                slot.late += 1  # past the deadline, or for an earlier cycle: not applied
        elif kind == pr.BYE and lk.state == "stopping":
            lk.bye = body
        else:
            raise pr.LinkClosed(f"frame kind {kind} in state {lk.state}")

    def _close(self, lk: _Link, why: str) -> None:
        if lk.state == "closed":
            return
        was = lk.state
        lk.state = "closed"
        try:
            lk.sock.close()
        except OSError:
            pass
        if lk.name is None:
            return
        slot = self.slots[lk.name]
        slot.processes.append({"pid": lk.pid, "incarnation": lk.incarnation,
                               "startup_s": lk.startup_s, "end": why,
                               "stats": lk.bye})
        if was == "admitted" and why != "stopped":
            death = {"time": self._time, "cycle": self.cycle, "mono": time.monotonic(),
                     "why": why}
            slot.deaths.append(death)
            emit("agent_lost", agent=lk.name, time=self._time, cycle=self.cycle, why=why)
            log("simulator", f"{lk.name} lost at t={self._time:.2f} s ({why}): its robot is "
                             "held")
        elif was in ("welcomed", "ready") and self.cycle > 0:
            slot.deaths.append({"time": self._time, "cycle": self.cycle,
                                "mono": time.monotonic(), "why": f"{why} before admission"})

    def wait_ready(self, timeout: float) -> None:
        """Until every agent has connected and reported READY."""
        deadline = time.monotonic() + timeout
        while not all(s.link is not None and s.link.state == "ready"
                      for s in self.slots.values()):
            if time.monotonic() > deadline:
                missing = [a for a, s in self.slots.items()
                           if s.link is None or s.link.state != "ready"]
                raise TimeoutError(f"agents {missing} not ready after {timeout:.0f} s")
            self._poll(0.05)
        for s in self.slots.values():
            s.link.state = "admitted"

    # ------------------------------------------------------------------------- policy
    def reset(self, observations=None, *, seed: int | None = None) -> None:
        self._time = 0.0
        self.cycle = 0

    @property
    def diagnostics(self):
        if self._pending is not None:
            from controllers.cooperation import diagnose

            self._diag = diagnose(self._pending, self.kind, self.mu0)
            self._pending = None
        return self._diag

    @property
    def stopped(self) -> bool:
        """True once a live agent has stopped cooperating or an agent is gone."""
        return any(s.stopped or s.deaths for s in self.slots.values())

    def _fire_faults(self, now: float) -> None:
        while self.faults and self.faults[0][1]["time"] <= now + _EPS:
            index, f = self.faults.pop(0)
            rec = dict(f, index=index, at_time=now, cycle=self.cycle, mono=time.monotonic())
            self.fired.append(rec)
            emit("fault", index=index, kind=f["kind"], target=f["target"], time=now,
                 cycle=self.cycle)
            if not self.lockstep:
                continue
            ack = _read_ack(index)
            rec.update(ack)
            slot = self.slots.get(f["target"])
            if f["kind"] == "kill" and slot is not None:
                # the process is dead (the launcher waited for it): find its link closed now,
                # before this cycle, so that the drill does not depend on scheduling
                deadline = time.monotonic() + 5.0
                while slot.link is not None and slot.link.state != "closed" and \
                        time.monotonic() < deadline:
                    self._poll(0.01)
            elif f["kind"] == "restart" and slot is not None:
                deadline = time.monotonic() + self.spec["startup_timeout"]
                while not (slot.link is not None and slot.link.state == "ready") and \
                        time.monotonic() < deadline:
                    self._poll(0.02)

    def _admit(self, now: float) -> None:
        joining = [s for s in self.slots.values()
                   if s.link is not None and s.link.state == "ready"]
        if not joining:
            return
        live = [s for s in self.slots.values()
                if s.link is not None and s.link.state == "admitted"]
        if self.kind == "cooperative" and not all(s.stopped for s in live):
            for s in joining:
                if not s.deferred:
                    log("simulator", f"{s.name} ready to rejoin at t={now:.2f} s: deferred "
                                     "while a peer still cooperates")
                    s.deferred = True
                    self.deferrals.append({"agent": s.name, "time": now})
            return
        self.epoch += 1
        for s in joining:
            s.link.state = "admitted"
            s.stopped = False
            s.deferred = False
            self.rejoins.append({"agent": s.name, "time": now, "cycle": self.cycle,
                                 "epoch": self.epoch, "incarnation": s.link.incarnation,
                                 "peers_stopped": [p.name for p in live]})
            emit("rejoined", agent=s.name, time=now, epoch=self.epoch)
            log("simulator", f"{s.name} admitted at t={now:.2f} s: epoch {self.epoch}, every "
                             "agent restarts its controller")
        for s in live:
            s.stopped = False

    def _placeholder(self, i: int, view, command: np.ndarray, stopped: bool):
        """The record of an agent that did not answer this cycle: its last one (or zeros)
        with this cycle's view and time, the command its robot got, not cooperating."""
        from controllers.cooperation import AgentRecord

        slot = self.slots[self.agents[i]]
        last = slot.last_record
        if last is None:
            z = np.zeros
            return AgentRecord(self._time, view, z(8), z((6, 8)), z(6), (0.0, 0.0, 0.0), 0.0,
                               0.0, command.copy(), False, stopped)
        return AgentRecord(self._time, view, last.ydot_noncoop, last.tool_jacobian,
                           last.xdot_noncoop, last.activations, last.manipulability,
                           last.joint_limit_margin, command.copy(), False, stopped)

    def act(self, observations) -> dict[str, np.ndarray]:
        now = self._time
        if self.cycle % self.spec["progress_every"] == 0:
            emit("progress", cycle=self.cycle, time=now)
            _check_launcher()
        self._fire_faults(now)
        self._poll(0.0)
        self._admit(now)
        self._views = [self.parser.parse(observations[a]) for a in self.agents]
        slots = [self.slots[a] for a in self.agents]
        live = [s.link is not None and s.link.state == "admitted" for s in slots]
        mask = sum(1 << i for i, ok in enumerate(live) if ok)
        if not self.lockstep:
            self._wait_tick()
        t_send = time.monotonic()
        for s, ok in zip(slots, live, strict=True):
            if ok:
                s.link.reply = None
                s.link.t_step = t_send
                self._send(s.link, pr.STEP, pr.pack_step(self.cycle, self.epoch, now, mask,
                                                         observations[s.name]))
        if self.lockstep:
            deadline = t_send + self.spec["reply_timeout"]
        else:  # the period's end, less what the physics step and bookkeeping need
            deadline = self._tick + (1.0 - SIM_RESERVE) * self.dt
        self._deadline = deadline
        while True:
            waiting = [s for s in slots if s.link is not None and s.link.state == "admitted"
                       and s.link.reply is None and live[self.agents.index(s.name)]]
            remaining = deadline - time.monotonic()
            if not waiting or remaining <= 0:
                break
            self._poll(remaining)
        if self.lockstep:
            for s in waiting:  # hung: treated as dead (its link is closed, its robot held)
                self._close(s.link, f"no answer within {self.spec['reply_timeout']:.0f} s")
        cmds, records, alive, held, on_time = {}, [], [], [], []
        mono = time.monotonic()
        for i, s in enumerate(slots):
            lk = s.link
            ok = lk is not None and lk.state == "admitted" and live[i]
            if ok and lk.reply is not None:
                rep = lk.reply
                cmd, rec = rep.command, rep.record
                s.last_record, s.last_command, s.last_reply_mono = rec, cmd, mono
                if rec.stopped and not s.stopped:
                    self.stop_events.append({"agent": s.name, "time": now, "cycle": self.cycle,
                                             "mono": mono, "timed_out": list(rec.timed_out),
                                             "peer_stopped": list(rec.peer_stopped)})
                s.stopped = rec.stopped
                is_held = False
            else:
                if ok:  # alive, but its answer missed the deadline (realtime)
                    s.misses += 1
                recent = ok and mono - s.last_reply_mono <= self.config.timeout
                cmd = s.last_command if recent else np.zeros(8)
                is_held = not recent
                rec = self._placeholder(i, self._views[i], cmd, s.stopped or not ok)
            if is_held and s.held_since is None:
                s.held_since = now
            elif not is_held:
                s.held_since = None
            cmds[s.name] = cmd
            records.append(rec)
            alive.append(ok)
            held.append(is_held)
            on_time.append(ok and lk.reply is not None)
        self.alive_log.append(alive)
        self.held_log.append(held)
        self.on_time_log.append(on_time)
        self._pending = records
        self.cycle += 1
        self._time = now + self.dt
        return cmds

    def _wait_tick(self) -> None:
        """Realtime: until this cycle's tick on the wall clock (links served meanwhile)."""
        t = time.monotonic()
        if self._t0 is None:
            self._t0 = t
            self._next_tick = t
        tick = self._next_tick
        while t < tick:
            self._poll(tick - t)
            t = time.monotonic()
        late = t - tick
        self.lateness_ms.append(late * 1e3)
        if late > self.dt:  # a stall longer than a period: re-anchor, do not burst
            self.overruns += 1
            tick = t
        self._tick = tick
        self._next_tick = tick + self.dt

    def finish(self) -> None:
        """STOP every agent and collect its BYE (bounded), then close every link."""
        for s in self.slots.values():
            if s.link is not None and s.link.state in ("admitted", "ready", "welcomed"):
                if self._send(s.link, pr.STOP, b"{}"):
                    s.link.state = "stopping"  # its end of stream is now the normal end
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and any(
                s.link is not None and s.link.state != "closed" and s.link.bye is None
                for s in self.slots.values()):
            self._poll(0.05)
        for lk in self.links:
            self._close(lk, "stopped")

    # ------------------------------------------------------------------------- report
    def report(self) -> dict:
        """The simulator's side of the launch statistics."""
        out: dict = {"mode": self.spec["mode"], "cycles": self.cycle, "epochs": self.epoch + 1,
                     "faults": self.fired, "rejoins": self.rejoins,
                     "rejoin_deferrals": self.deferrals,
                     "stop_events": self.stop_events, "agents": {}}
        for a, s in self.slots.items():
            out["agents"][a] = {
                "processes": s.processes, "deaths": s.deaths, "held_since": s.held_since,
                "response_ms": percentiles(s.response_ms), "deadline_misses": s.misses,
                "late_replies": s.late, "stopped_at_end": s.stopped}
        if not self.lockstep:
            resp = [s.response_ms for s in self.slots.values()]
            on = np.array(self.on_time_log, dtype=bool)
            alive = np.array(self.alive_log, dtype=bool)
            agent_cycles = int(alive.sum())
            out["realtime"] = {
                "deadline_ms": round((1.0 - SIM_RESERVE) * self.dt * 1e3, 9),
                "period_ms": round(self.dt * 1e3, 9),
                "agent_cycles": agent_cycles,
                "agent_cycles_on_time": int(on.sum()),
                "fraction_on_time": float(on.sum() / agent_cycles) if agent_cycles else None,
                "cycles_all_on_time": int(np.all(on | ~alive, axis=1).sum()),
                "response_ms_all": percentiles([v for r in resp for v in r]),
                "tick_lateness_ms": percentiles(self.lateness_ms),
                "overruns": self.overruns}
        return out


def _equal(a, b: str) -> bool:
    import hmac

    return isinstance(a, str) and hmac.compare_digest(a.encode(), b.encode())


class _Stdin:
    """The launcher's acknowledgements, one JSON object per line on stdin (read unbuffered,
    so that ``select`` tells the truth)."""

    def __init__(self) -> None:
        self.buf = b""
        self.eof = False

    def _read(self) -> None:
        data = os.read(0, 4096)
        if not data:
            self.eof = True
        self.buf += data

    def line(self) -> bytes:
        """The next line (blocking); SystemExit when the launcher is gone."""
        while b"\n" not in self.buf:
            if self.eof:
                raise SystemExit("the launcher is gone")
            self._read()
        line, self.buf = self.buf.split(b"\n", 1)
        return line

    def check(self) -> None:
        """SystemExit if the launcher has gone (stdin at its end): no orphan simulator."""
        r, _, _ = select.select([0], [], [], 0)
        if r:
            self._read()
        if self.eof:
            raise SystemExit("the launcher is gone")


_STDIN = _Stdin()


def _read_ack(index: int) -> dict:
    """Block until the launcher acknowledges fault ``index``."""
    while True:
        try:
            msg = json.loads(_STDIN.line())
        except ValueError:
            continue
        if isinstance(msg, dict) and msg.get("ack") == index:
            return {k: v for k, v in msg.items() if k != "ack"}


def _check_launcher() -> None:
    _STDIN.check()


def run(spec: dict) -> int:
    from baselines.experiments.episode import make_env, run_episode
    from controllers.cooperation import parse_policy

    try:
        env = make_env(spec["scenario"], n_agents=spec["n_agents"],
                       randomize=spec.get("randomize", False), max_cycles=spec["max_cycles"],
                       arm_limits=spec.get("arm_limits", "mechanical"))
        agents = list(env.unwrapped.possible_agents)
        kind = parse_policy(spec["policy"], agents)[0]
        if kind == "centralized":
            raise ValueError("--policy centralized solves one TPIK over every robot's "
                             "observation: it has no per-agent form to launch")
        key = read_key(spec["key_file"]) if spec.get("key_file") else None
    except ValueError as exc:
        emit("error", message=str(exc))
        return 2
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    # the usual for a server: its closed connections' TIME_WAIT does not hold the port (two
    # listeners on one port are still refused on Linux)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        host, port = spec["listen"].split(":")
        listener.bind((host, int(port)))
    except OSError as exc:
        emit("error", message=f"simulator: cannot listen on {spec['listen']}: {exc.strerror}")
        listener.close()
        return 2
    listener.listen(16)
    listener.setblocking(False)
    team = RemoteTeam(env, spec, listener, key)
    obs, _ = env.reset(seed=spec["seed"])
    team.warmup_obs = [float(v) for v in obs[agents[0]]]
    host, port = listener.getsockname()
    emit("listening", address=f"{host}:{port}", agents=agents, dt=team.dt,
         max_cycles=env.unwrapped.max_cycles)
    try:
        try:
            team.wait_ready(spec["startup_timeout"])
        except TimeoutError as exc:
            emit("error", message=str(exc))
            return 1
        emit("ready", startup_s={a: s.link.startup_s for a, s in team.slots.items()})
        result, arrays = run_episode(env, team, seed=spec["seed"],
                                     record_trace=bool(spec.get("trace")))
        team.finish()
        if arrays is not None:
            arrays["alive"] = np.array(team.alive_log, dtype=bool)
            arrays["held"] = np.array(team.held_log, dtype=bool)
            arrays["on_time"] = np.array(team.on_time_log, dtype=bool)
            tmp = f"{spec['trace']}.tmp.npz"
            np.savez_compressed(tmp, **arrays)
            os.replace(tmp, spec["trace"])
        out = {"episode": result, "simulator": team.report()}
        tmp = f"{spec['result']}.tmp"
        Path(tmp).write_text(json.dumps(out, indent=1))
        os.replace(tmp, spec["result"])
        emit("done", result=spec["result"])
        return 0
    finally:
        for lk in team.links:
            team._close(lk, "stopped")
        listener.close()
        env.close()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m baselines.launch.simulator")
    p.add_argument("--spec", required=True, help="the run's spec (JSON, written by the launcher)")
    args = p.parse_args(argv)
    spec = json.loads(Path(args.spec).read_text())
    return run(spec)


if __name__ == "__main__":
    exit_now(main())
