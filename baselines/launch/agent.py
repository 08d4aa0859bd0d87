"""One agent process: the control code of one robot behind its own sockets and clock.

::

    python -m baselines.launch.agent --launch-config RUN/launch.json --name youbot_a

The wrapper is thin: socket I/O (the simulator link, :mod:`baselines.launch.protocol`, and
the agents' UDP, :class:`controllers.cooperation.UdpEndpoint`), the clock and the lifecycle.
The controller is the one the in-process policies run, built by :func:`build_controller` from
the facts the simulator sends at the handshake, and driven through its two phases exactly as
:class:`controllers.cooperation.CooperativePolicy` drives it (paper section 3.2, Algorithm 2)::

    datagram = agent.send(obs, now)           # lines 1-5, then the datagram goes out over UDP
    ydot = agent.act(obs, received, now)      # lines 6-13, with what arrived

Per cycle: the simulator's STEP brings the observation; the agent sends its datagram to every
peer, gathers what arrives, acts, and returns the command and its record in a REPLY. What it
gathers before acting depends on the timing mode:

- lockstep: ``now`` is the simulated time of the STEP, and the agent waits until every peer
  the simulator reports alive has sent this cycle's datagram (a wall-clock grace bounds the
  wait; each expiry is counted, as it would break the equivalence). With every datagram of the
  cycle in hand, the run is the in-process run with the ideal channel.
- realtime: ``now`` is the agent's own monotonic clock, and it waits for the live peers'
  datagrams of this cycle at most the exchange budget (0.3 of a control period by default)
  after the STEP arrived, then acts with what it holds (the paper's "latest packet"); the
  time-out is then real time.

In both modes the STEP's live mask only bounds the wait; the controller never sees it and
finds a lost peer by its own time-out, as on the robots.

The stop on a time-out is the controller's (``CooperativeAgent.act``); the wrapper adds only
what a robot's process must do around it: it exits when the simulator (its robot) is lost
(end of stream, or silence longer than the watchdog) with status 3, answers the peers' probes
while it waits, restarts its controller (``reset``) when the simulator announces a new
cooperation epoch (the rejoin handshake, :mod:`baselines.launch.simulator`), and writes its
counters to ``--stats`` when it ends, however it ends short of SIGKILL.

Exit status: 0 done (STOP), 1 failure, 2 bad arguments or configuration, 3 simulator lost,
4 refused by the simulator.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import select
import signal
import socket
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from baselines.launch import protocol as pr
from baselines.launch._util import exit_now, log, percentiles
from baselines.launch.config import LaunchConfig, read_key

__all__ = ["EXIT_FAILED", "EXIT_OK", "EXIT_REJECTED", "EXIT_SIM_LOST", "EXIT_USAGE",
           "AgentProcess", "build_controller", "main"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_SIM_LOST, EXIT_REJECTED = 0, 1, 2, 3, 4
_CONNECT_S = 20.0  # how long to retry while the simulator starts (it may start after us)
_HANDSHAKE_S = 60.0  # a restarted agent may wait long for its WELCOME on a loaded machine


def build_controller(name: str, facts: dict):
    """The agent's controller from the handshake's facts: the one place a policy is built.
    Scripted policies come from :func:`controllers.cooperation.make_agent`; a learned
    per-agent policy (issue 12) is one more branch here."""
    from controllers.cooperation import ControllerConfig, make_agent

    obs_index = {k: slice(int(a), int(b)) for k, (a, b) in facts["obs_index"].items()}
    config = ControllerConfig.from_dict(facts["config"], where="simulator's config")
    return make_agent(name, facts["team"], obs_index, facts["policy"], config=config,
                      dt=float(facts["dt"]), latency=float(facts.get("latency", 0.0)))


def warm_up(name: str, facts: dict, obs) -> None:
    """Run a throwaway copy of the controller through both phases once, so that every compiled
    kernel is loaded from numba's on-disk cache before the first timed cycle."""
    import numpy as np

    from controllers.cooperation import Datagram

    agent = build_controller(name, facts)
    obs = np.asarray(obs, dtype=np.float64)
    agent.reset(0.0)
    dg = agent.send(obs, 0.0)
    received = []
    if dg is not None:  # the peers as copies of itself: the fusion and Ac solve run
        received = [Datagram.from_bytes(Datagram(
            p, 1, 1, 0.0, dg.xdot, dg.motion_space, log_correction=dg.log_correction,
            cooperating=True, arm_constraint=dg.arm_constraint).to_bytes())
            for p in agent.peers]
    agent.act(obs, received, 0.0)


class SimulatorLost(Exception):
    """The simulator link ended or fell silent."""


class AgentProcess:
    """The lifecycle of one agent process (module docstring)."""

    def __init__(self, name: str, launch: LaunchConfig, *, key: bytes | None = None,
                 incarnation: int = 0, stats_path: str | None = None,
                 connect_timeout: float = _CONNECT_S) -> None:
        from controllers.cooperation import UdpEndpoint

        self.t_start = time.monotonic()
        if name not in launch.agents:
            raise ValueError(f"--name {name!r} is not in the launch config's agents "
                             f"{list(launch.agents)}")
        self.name = name
        self.launch = launch
        self.key = key
        self.incarnation = int(incarnation)
        self.stats_path = stats_path
        self.connect_timeout = float(connect_timeout)
        self.endpoint = UdpEndpoint(name, launch.agents[name], launch.peers(name), key=key,
                                    run_id=launch.run_id)
        self.sock: socket.socket | None = None
        self.reader = pr.FrameReader()
        self.frames: list = []
        self.pending: list = []  # datagrams that arrived while no cycle was running
        self.agent = None
        self.epoch: int | None = None
        self.cycles = 0
        self.exit_reason = "starting"
        self.startup_s: float | None = None
        self.gather_expired = 0
        self.gather_ms: list[float] = []
        self.compute_ms: list[float] = []
        self.clock0 = 0.0
        self.lost_mono: float | None = None

    # ------------------------------------------------------------------------- link
    def _connect(self) -> None:
        deadline = time.monotonic() + self.connect_timeout
        while True:
            try:
                self.sock = socket.create_connection(self.launch.simulator, timeout=5.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.setblocking(False)

    def _send(self, kind: int, body: bytes) -> None:
        self.sock.setblocking(True)
        try:
            pr.send_frame(self.sock, kind, body)
        except OSError as exc:
            raise SimulatorLost(f"sending failed ({exc})") from None
        finally:
            self.sock.setblocking(False)

    def _next_frame(self, timeout: float):
        """The next frame from the simulator; meanwhile the UDP socket is serviced (probes
        answered, datagrams kept for the next cycle). SimulatorLost on end of stream or after
        ``timeout`` seconds of silence."""
        deadline = time.monotonic() + timeout
        while not self.frames:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise SimulatorLost(f"no word from the simulator for {timeout:.2f} s")
            r, _, _ = select.select([self.sock, self.endpoint], [], [], remaining)
            if self.endpoint in r:
                self.pending += self.endpoint.receive()
            if self.sock in r:
                try:
                    data = self.sock.recv(65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError as exc:
                    raise SimulatorLost(f"link error ({exc})") from None
                if not data:
                    raise SimulatorLost("end of stream")
                self.reader.feed(data)
                try:
                    self.frames += list(self.reader.frames())
                except pr.LinkClosed as exc:
                    raise SimulatorLost(str(exc)) from None
        return self.frames.pop(0)

    def _handshake(self) -> dict:
        kind, body = self._next_frame(_HANDSHAKE_S)
        if kind != pr.CHALLENGE or body.get("version") != pr.PROTOCOL_VERSION:
            raise SimulatorLost(f"unexpected first frame (kind {kind})")
        run = f"{self.launch.run_id:016x}"
        nonce = secrets.token_hex(16)
        self._send(pr.HELLO, json.dumps({
            "name": self.name, "pid": os.getpid(), "incarnation": self.incarnation,
            "run_id": run, "nonce": nonce,
            "mac": pr.handshake_mac(self.key, b"hello", body["nonce"], run, self.name),
        }).encode())
        kind, facts = self._next_frame(_HANDSHAKE_S)
        if kind == pr.REJECT:
            raise PermissionError(facts.get("reason", "refused"))
        if kind != pr.WELCOME:
            raise SimulatorLost(f"unexpected frame (kind {kind}) in the handshake")
        want = pr.handshake_mac(self.key, b"welcome", nonce, run, self.name)
        if self.key is not None and not _equal(facts.get("mac", ""), want):
            raise PermissionError("the simulator did not prove the key")
        return facts

    # ------------------------------------------------------------------------- cycle
    def _clock(self) -> float:
        return time.monotonic() - self.clock0

    def _gather(self, cycle: int, need: set[str], budget: float) -> list:
        """This cycle's datagrams: what is pending plus what arrives until every peer in
        ``need`` has sent one of cycle >= ``cycle``, or ``budget`` seconds have passed."""
        got, self.pending = self.pending, []
        t0 = time.monotonic()
        deadline = t0 + budget

        def mark(dgs) -> None:
            for d in dgs:
                if d.sender in need and d.cycle >= cycle:
                    need.discard(d.sender)

        mark(got)
        while need:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.gather_expired += 1
                break
            new = self.endpoint.receive(timeout=remaining)
            mark(new)
            got += new
        self.gather_ms.append((time.monotonic() - t0) * 1e3)
        return got

    def _run_cycles(self, facts: dict) -> None:
        lockstep = facts["mode"] == "lockstep"
        team = list(facts["team"])
        size = int(facts["obs_size"])
        budget = float(facts["lockstep_grace"] if lockstep else facts["exchange_budget"])
        watchdog = float(facts["watchdog"])
        ping = bool(facts.get("ping", False))
        me = team.index(self.name)
        first = True
        while True:
            kind, body = self._next_frame(float(facts["first_step_s"]) if first else watchdog)
            first = False
            if kind == pr.STOP:
                return
            if kind != pr.STEP:
                raise SimulatorLost(f"unexpected frame (kind {kind})")
            t_recv = time.monotonic()
            step = pr.unpack_step(body, size)
            if self.epoch is None and not lockstep:
                self.clock0 = t_recv
            if step.epoch != self.epoch:
                # a new cooperation epoch (the start, or a rejoin the simulator admitted):
                # the controller starts afresh and the old epoch's datagrams are refused
                self.agent.reset(step.now if lockstep else self._clock())
                if self.endpoint.epoch != step.epoch:
                    self.pending.clear()  # accepted under the old epoch: never to the fusion
                self.endpoint.epoch = step.epoch
                if self.epoch is not None:
                    log(self.name, f"epoch {step.epoch} at t={step.now:.2f} s: controller "
                                   "reset (rejoin handshake)")
                self.epoch = step.epoch
            now = step.now if lockstep else self._clock()
            dg = self.agent.send(step.obs, now)
            received = self.pending
            if dg is not None:
                self.endpoint.send(dg)
                need = {a for i, a in enumerate(team) if step.live >> i & 1 and i != me}
                received = self._gather(dg.cycle, need, budget)
            else:
                self.pending = []
            ydot = self.agent.act(step.obs, received, now if lockstep else self._clock())
            self._send(pr.REPLY, pr.pack_reply(step.cycle, step.epoch, ydot, self.agent.record,
                                               team))
            self.compute_ms.append((time.monotonic() - t_recv) * 1e3)
            self.cycles += 1
            if ping:  # after the reply: the peers are likely waiting too and answer at once
                self.endpoint.ping()

    # ------------------------------------------------------------------------- lifecycle
    def run(self) -> int:
        try:
            self._connect()
            facts = self._handshake()
            self.agent = build_controller(self.name, facts)
            warm_up(self.name, facts, facts["warmup_obs"])
            self.startup_s = time.monotonic() - self.t_start
            self._send(pr.READY, json.dumps({"startup_s": self.startup_s}).encode())
            log(self.name, f"ready in {self.startup_s:.2f} s (pid {os.getpid()}, incarnation "
                           f"{self.incarnation}, UDP {self.endpoint.address[1]})")
            self.exit_reason = "running"
            self._run_cycles(facts)
            self.exit_reason = "done"
            self._send(pr.BYE, json.dumps(self.stats()).encode())
            return EXIT_OK
        except SimulatorLost as exc:
            self.exit_reason = "simulator_lost"
            self.lost_mono = time.monotonic()
            log(self.name, f"simulator lost ({exc}): stopped, exiting")
            return EXIT_SIM_LOST
        except PermissionError as exc:
            self.exit_reason = "rejected"
            log(self.name, f"refused: {exc}")
            return EXIT_REJECTED
        except OSError as exc:
            self.exit_reason = "failed"
            log(self.name, f"cannot reach the simulator at {self.launch.simulator}: {exc}")
            return EXIT_FAILED
        finally:
            self.close()

    def stats(self) -> dict:
        """This process's counters: drops by reason (the endpoint's and the controller's),
        datagrams per peer, probe round trips, waits and compute times."""
        ep = self.endpoint.stats()
        dropped = dict(ep["dropped"])
        if self.agent is not None:
            for k, v in self.agent.dropped.items():
                dropped[k] = dropped.get(k, 0) + v
        return {
            "name": self.name, "pid": os.getpid(), "incarnation": self.incarnation,
            "exit_reason": self.exit_reason, "startup_s": self.startup_s,
            "simulator_lost_mono": self.lost_mono,
            "cycles": self.cycles, "epoch": self.epoch, "dropped": dropped,
            # overtaken on the link, kept for the consistent fusion's history only
            "reordered": 0 if self.agent is None else self.agent.reordered,
            "sent": ep["sent"], "accepted": ep["accepted"], "send_errors": ep["send_errors"],
            "pings_sent": ep["pings_sent"],
            "rtt_ms": {p: percentiles(v, 1e3) for p, v in self.endpoint.rtt.items()},
            "gather_expired": self.gather_expired,
            "gather_ms": percentiles(self.gather_ms),
            "cycle_ms": percentiles(self.compute_ms),
        }

    def close(self) -> None:
        if self.stats_path:
            try:
                tmp = f"{self.stats_path}.tmp"
                Path(tmp).write_text(json.dumps(self.stats(), indent=1))
                os.replace(tmp, self.stats_path)
            except OSError as exc:
                log(self.name, f"cannot write {self.stats_path}: {exc}")
        if self.sock is not None:
            self.sock.close()
        self.endpoint.close()


def _equal(a: str, b: str) -> bool:
    import hmac

    return isinstance(a, str) and hmac.compare_digest(a.encode(), b.encode())


def _terminate(signum, frame) -> None:  # SIGTERM: end like a STOP, stats written
    raise SystemExit(EXIT_FAILED)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m baselines.launch.agent",
                                description="one cooperating agent's process")
    p.add_argument("--name", required=True, help="this agent's name")
    p.add_argument("--launch-config", default=None, metavar="FILE",
                   help="the launch config (peers' addresses, simulator, run id, key file)")
    p.add_argument("--listen", default=None, metavar="HOST:PORT",
                   help="this agent's UDP address (overrides the config)")
    p.add_argument("--peer", action="append", default=[], metavar="NAME=HOST:PORT",
                   help="a peer's address (repeat; overrides the config)")
    p.add_argument("--simulator", default=None, metavar="HOST:PORT")
    p.add_argument("--run-id", default=None, metavar="HEX")
    p.add_argument("--key-file", default=None, metavar="FILE")
    p.add_argument("--incarnation", type=int, default=0,
                   help="how many times this agent's process was started before")
    p.add_argument("--stats", default=None, metavar="FILE", help="write counters here at exit")
    p.add_argument("--connect-timeout", type=float, default=_CONNECT_S,
                   help="how long to retry connecting to the simulator [s]")
    return p


def _launch_config(args) -> LaunchConfig:
    data: dict = {}
    if args.launch_config:
        data = LaunchConfig.read(args.launch_config).to_dict()
    agents = dict(data.get("agents", {}))
    if args.listen:
        agents[args.name] = args.listen
    for spec in args.peer:
        if spec.count("=") != 1:
            raise ValueError(f"--peer {spec!r}: expected NAME=HOST:PORT")
        n, addr = spec.split("=")
        agents[n] = addr
        data.get("routes", {}).get(args.name, {}).pop(n, None)
    data["agents"] = agents
    for key, value in (("simulator", args.simulator), ("run_id", args.run_id),
                       ("key_file", args.key_file)):
        if value is not None:
            data[key] = value
    if "simulator" not in data or data["simulator"].endswith(":0"):
        raise ValueError("the simulator's address is needed (--simulator or the config)")
    return LaunchConfig.from_dict(data)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        launch = _launch_config(args)
        key = read_key(launch.key_file) if launch.key_file else None
        proc = AgentProcess(args.name, launch, key=key, incarnation=args.incarnation,
                            stats_path=args.stats, connect_timeout=args.connect_timeout)
    except OSError as exc:  # the UDP port is taken
        print(f"agent {args.name}: cannot bind its UDP socket: {exc.strerror}", file=sys.stderr)
        return EXIT_USAGE
    except ValueError as exc:
        print(f"agent {args.name}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return proc.run()


if __name__ == "__main__":
    exit_now(main())
