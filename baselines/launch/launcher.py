"""``coop-env launch``: the agents as the robots run them, one process each.

::

    coop-env launch --scenario obstacle --n-agents 2 --policy tpik --lockstep \\
        --json out/launch.json --trace out/launch.npz
    coop-env launch --realtime --key-file team.key --net-delay 0.005 --net-loss 0.05
    coop-env launch --kill youbot_b@1.0 --max-cycles 200          # the fault drill
    coop-env launch --kill youbot_b@1.0 --restart youbot_b@1.5    # ... and the rejoin

The launcher starts a simulator process (:mod:`baselines.launch.simulator`, the MuJoCo
environment), one process per agent (:mod:`baselines.launch.agent`) and, with ``--net-*``, the
impairment proxy (:mod:`baselines.launch.proxy`), all on 127.0.0.1. Each is started with
``subprocess`` as ``sys.executable -m ...`` in a session of its own: every agent is a program
with a command line, as on a robot (a restart is the same command again), nothing of the
launcher's state is forked or pickled into it, and its process group can be killed whole. The
compiled kernels load from numba's on-disk cache (``cache=True``, nothing is compiled), so an
agent process is ready once numpy and numba are imported (about 1.2 s of CPU; 1.7-3.7 s on the
shared 2-core machine of ``docs/results/launch.md``); the JSON reports each one's start-up.

Ports: the simulator listens on a free TCP port; each agent binds the UDP port of the launch
config (``--launch-config FILE`` with fixed ports, or free ports picked by the launcher), and
with the proxy every directed link gets a proxy port of its own. The config is written to the
run folder (``--run-dir``; a temporary one is removed at the end unless ``--keep-run-dir``),
with the agents' and simulator's logs.

``--json``: what ``coop-env evaluate --json`` writes for one episode (``episodes``,
``summary``: the same metrics, by the same code) plus ``launch``: the processes (pids, exit
codes, start-up times), per agent the drops by reason, datagrams sent and accepted per link,
probe round trips, deadline misses and response times, the faults with their reaction times,
the rejoins, and in real time the deadline figures. ``--trace``: the same ``.npz`` as
``evaluate --trace`` plus ``alive``, ``held`` and ``on_time`` (T, N).

Exit status: 0 the episode ran with every agent; 2 bad input (one line on stderr); 3 an agent
process was lost during the run (the drill: its peers stopped, its robot was held, the JSON
and trace are complete); 4 the simulator was lost (the agents stopped on their own; the JSON
has the launch section only); 1 anything else (the run folder is kept and named).
"""

from __future__ import annotations

import argparse
import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from baselines._cli import ArgumentParser, check_outputs, check_ranges, output_path
from baselines.launch._util import child_env, free_ports
from baselines.launch.config import (
    LOOPBACK,
    MIN_KEY_BYTES,
    LaunchConfig,
    new_run_id,
    parse_fault,
    read_key,
)

__all__ = ["EXIT_AGENT_LOST", "EXIT_FAILED", "EXIT_OK", "EXIT_SIM_LOST", "EXIT_USAGE",
           "build_parser", "main"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_AGENT_LOST, EXIT_SIM_LOST = 0, 1, 2, 3, 4
PROG = "coop-env launch"
_LOCKSTEP_WATCHDOG_S = 30.0  # lockstep has no real-time meaning: only a hung simulator


class UsageError(ValueError):
    """Bad input: one line, exit 2."""


class _Lines:
    """JSON event lines from a child's stdout pipe (non-blocking reads)."""

    def __init__(self, pipe) -> None:
        self.fd = pipe.fileno()
        self.buf = b""
        self.eof = False

    def next(self, timeout: float) -> dict | None:
        deadline = time.monotonic() + timeout
        while True:
            while b"\n" in self.buf:
                line, self.buf = self.buf.split(b"\n", 1)
                try:
                    msg = json.loads(line)
                except ValueError:
                    continue  # not an event (a library printing): ignored
                if isinstance(msg, dict):
                    return msg
            if self.eof:
                return None
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            r, _, _ = select.select([self.fd], [], [], remaining)
            if r:
                data = os.read(self.fd, 65536)
                if not data:
                    self.eof = True
                self.buf += data


class _Child:
    """One child process in its own session, its output in the run folder."""

    def __init__(self, role: str, cmd: list[str], log: Path, *, pipes: bool = False) -> None:
        self.role = role
        self.log_path = log
        self._log = open(log, "wb")  # noqa: SIM115 - closed in close()
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE if pipes else subprocess.DEVNULL,
            stdout=subprocess.PIPE if pipes else self._log, stderr=self._log, env=child_env(),
            start_new_session=True)
        self.pid = self.proc.pid
        self.lines = _Lines(self.proc.stdout) if pipes else None
        self.ended: float | None = None
        self.killed: float | None = None

    def poll(self) -> int | None:
        rc = self.proc.poll()
        if rc is not None and self.ended is None:
            self.ended = time.monotonic()
        return rc

    def signal(self, sig: int) -> None:
        try:
            os.killpg(self.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def kill_now(self) -> float:
        """SIGKILL and reap; returns when it was sent (monotonic)."""
        t = time.monotonic()
        self.killed = t
        self.signal(signal.SIGKILL)
        self.wait(10.0)
        return t

    def wait(self, timeout: float) -> int | None:
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None
        return self.poll()

    def write(self, obj) -> None:
        try:
            self.proc.stdin.write((json.dumps(obj) + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass

    def stop(self) -> None:
        """Make sure it is gone: SIGTERM, then SIGKILL (its whole process group)."""
        if self.poll() is None:
            self.signal(signal.SIGTERM)
            if self.wait(3.0) is None:
                self.kill_now()
        self.signal(signal.SIGKILL)  # anything it may have started in its group
        for f in (self.proc.stdin, self.proc.stdout):
            if f is not None:
                try:
                    f.close()
                except OSError:
                    pass
        self._log.close()

    def info(self) -> dict:
        self.poll()
        return {"pid": self.pid, "exit_code": self.proc.returncode,
                "killed_by_launcher": self.killed is not None}

    def tail(self, n: int = 5) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(f"  {self.role}: {ln}" for ln in lines[-n:])


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--scenario", choices=("obstacle", "teleop"), default="obstacle")
    p.add_argument("--n-agents", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--policy", default="tpik",
                   help="tpik | equal | leader-<agent> | noncoop (per agent; centralized has no "
                        "per-agent form)")
    p.add_argument("--max-cycles", type=int, default=None)
    p.add_argument("--randomize", action="store_true")
    p.add_argument("--mu0", type=float, default=None)
    p.add_argument("--timeout", type=float, default=None,
                   help="the agents' channel time-out [s] (default 0.2)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="controller parameters: a JSON file (controllers.cooperation."
                        "load_config) or a profile name (tuned, smooth, shared_damping, "
                        "shared_damping_ft)")
    p.add_argument("--no-arm-agreement", action="store_true")
    p.add_argument("--driver-limits", action="store_true",
                   help="the arms' drivers stop each joint at the KUKA driver's soft limits "
                        "(as coop-env evaluate --driver-limits); the agents' joint-limit task "
                        "follows the simulator's env unless --config names a set")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep",
                      help="advance when every live agent has answered (default; "
                           "deterministic, equal to coop-env evaluate)")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                      help="100 Hz on the wall clock; late agents are counted")
    p.set_defaults(mode="lockstep")
    key = p.add_mutually_exclusive_group()
    key.add_argument("--key", default=None, help="HMAC-SHA256 key of the team (text, "
                     f">= {MIN_KEY_BYTES} characters; visible in the process list: prefer "
                     "--key-file)")
    key.add_argument("--key-file", default=None, metavar="FILE", help="the key's bytes")
    p.add_argument("--net-loss", type=float, default=0.0,
                   help="impairment proxy: loss probability per datagram and link (realtime)")
    p.add_argument("--net-delay", type=float, default=0.0, help="proxy: delay [s] (realtime)")
    p.add_argument("--net-jitter", type=float, default=0.0,
                   help="proxy: extra delay ~ U[0, jitter) [s] (realtime)")
    p.add_argument("--exchange-budget", type=float, default=None, metavar="S",
                   help="realtime: how long an agent waits for its peers' datagrams of the "
                        "cycle before it acts with the newest it has [s] (default: 0.3 of a "
                        "control period)")
    p.add_argument("--kill", action="append", default=[], metavar="AGENT@T",
                   help="SIGKILL an agent's process (or 'simulator') at simulated time T")
    p.add_argument("--restart", action="append", default=[], metavar="AGENT@T",
                   help="start a killed agent again at T; it rejoins by the handshake")
    p.add_argument("--launch-config", default=None, metavar="FILE",
                   help="agents' UDP addresses (fixed ports); default: free ports")
    p.add_argument("--json", default=None, help="write episodes + summary + launch here")
    p.add_argument("--trace", default=None, help="write the episode's trace (.npz)")
    p.add_argument("--run-dir", default=None, help="folder for the launch config and logs")
    p.add_argument("--keep-run-dir", action="store_true")
    p.add_argument("--startup-timeout", type=float, default=90.0)
    p.add_argument("--no-progress", action="store_true")
    return p


def _config_dict(args) -> dict:
    from baselines.experiments.episode import load_named_config

    try:
        # a profile name (tuned, smooth, shared_damping, shared_damping_ft) or a file, as for
        # coop-env evaluate --config
        cfg = load_named_config(args.config)
        changes = {k: v for k, v in (("mu0", args.mu0), ("timeout", args.timeout))
                   if v is not None}
        if args.no_arm_agreement:
            changes["arm_agreement"] = False
        if changes:
            cfg = cfg.replace(**changes)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return cfg.to_dict()


def _check_args(args) -> None:
    from coop_env.scene import AGENT_LETTERS

    if args.n_agents < 2:
        raise UsageError("--n-agents must be >= 2")
    if args.n_agents > len(AGENT_LETTERS):  # said here, not by the simulator process
        raise UsageError(f"--n-agents must be <= {len(AGENT_LETTERS)}, got {args.n_agents}")
    if args.max_cycles is not None and args.max_cycles < 1:
        raise UsageError("--max-cycles must be >= 1")
    # said here: the simulator process would end on Gymnasium's error
    check_ranges(args, {"seed": (0, None, False)}, error=UsageError)
    for name in ("timeout", "startup_timeout"):
        v = getattr(args, name)
        # --startup-timeout 0 failed as "the simulator ended before 'listening'"
        if v is not None and not (0.0 < v < float("inf")):
            raise UsageError(f"--{name.replace('_', '-')} must be finite and > 0, got {v:g}")
    if args.policy.startswith("residual:"):
        raise UsageError("--policy residual:PATH is one model for the whole team (centralized); "
                         "per-agent learned policies plug in with issue 12")
    if args.policy == "centralized":
        raise UsageError("--policy centralized solves one TPIK over every robot's observation: "
                         "it has no per-agent form to launch")
    for name in ("net_loss", "net_delay", "net_jitter"):
        v = getattr(args, name)
        if not v >= 0.0 or v == float("inf"):
            raise UsageError(f"--{name.replace('_', '-')} must be finite and >= 0")
    if args.net_loss > 1.0:
        raise UsageError("--net-loss is a probability in [0, 1]")
    if (args.net_loss or args.net_delay or args.net_jitter) and args.mode != "realtime":
        raise UsageError("--net-loss/--net-delay/--net-jitter need --realtime (in lockstep, "
                         "coop-env evaluate's --channel-* is the reproducible equivalent)")
    if args.exchange_budget is not None and not 0.0 <= args.exchange_budget < 0.01:
        raise UsageError("--exchange-budget must be in [0, 0.01) s (within the control period)")
    if args.key is not None and len(args.key.encode()) < MIN_KEY_BYTES:
        raise UsageError(f"--key must have at least {MIN_KEY_BYTES} characters")
    check_outputs({"--json": args.json, "--trace": args.trace}, {"--run-dir": args.run_dir},
                  error=UsageError)


def _faults(args, agents: list[str]) -> list[dict]:
    try:
        faults = [parse_fault("kill", s, agents) for s in args.kill] + \
                 [parse_fault("restart", s, agents) for s in args.restart]
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    for f in faults:
        if f.kind == "restart" and not any(k.kind == "kill" and k.target == f.target and
                                           k.time < f.time for k in faults):
            raise UsageError(f"--restart {f.target}@{f.time:g}: no --kill {f.target} before it")
    return [f.to_dict() for f in sorted(faults, key=lambda f: f.time)]


def _key(args, run_dir: Path) -> str | None:
    """The team key, read once and copied (mode 0600) into the run folder for the children,
    which never see it on a command line."""
    if args.key_file is not None:
        try:
            key = read_key(args.key_file)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    elif args.key is not None:
        key = args.key.encode()
    else:
        return None
    path = run_dir / "key"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key)
    return str(path)


class Launch:
    """One launch: its processes, their events, the merged report."""

    def __init__(self, args, run_dir: Path) -> None:
        self.args = args
        self.run_dir = run_dir
        self.children: list[_Child] = []
        self.sim: _Child | None = None
        self.proxy: _Child | None = None
        self.agents: dict[str, list[_Child]] = {}
        self.agent_names: list[str] = []
        self.fault_log: list[dict] = []
        self.lost: list[str] = []
        self.proxy_stats: dict | None = None
        self.sim_killed: float | None = None
        self.bar = None
        self.messages: list[str] = []
        self.faults_planned: list[dict] = []

    def say(self, text: str) -> None:
        self.messages.append(text)
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr)

    def _spawn(self, role: str, module: str, argv: list[str], *, pipes: bool = False
               ) -> _Child:
        c = _Child(role, [sys.executable, "-m", module, *argv],
                   self.run_dir / f"{role}.log", pipes=pipes)
        self.children.append(c)
        return c

    def _spawn_agent(self, name: str) -> _Child:
        inc = len(self.agents.get(name, []))
        c = self._spawn(f"{name}.{inc}", "baselines.launch.agent",
                        ["--launch-config", str(self.run_dir / "launch.json"), "--name", name,
                         "--incarnation", str(inc), "--connect-timeout",
                         repr(self.args.startup_timeout),
                         "--stats", str(self.run_dir / f"{name}.{inc}.stats.json")])
        self.agents.setdefault(name, []).append(c)
        return c

    # ------------------------------------------------------------------------- run
    def run(self) -> tuple[int, dict]:
        from controllers.cooperation import parse_policy
        from coop_env.scene import agent_names

        args = self.args
        try:
            agents = agent_names(args.n_agents)
            parse_policy(args.policy, agents)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        self.agent_names = agents
        faults = _faults(args, agents)
        self.faults_planned = faults
        for old in [*self.run_dir.glob("*.stats.json"), self.run_dir / "result.json",
                    self.run_dir / "trace.npz"]:  # a reused run folder: nothing of before
            old.unlink(missing_ok=True)
        config = _config_dict(args)
        run_id = new_run_id()
        key_file = _key(args, self.run_dir)
        if args.launch_config:
            try:
                user = LaunchConfig.read(args.launch_config)
            except ValueError as exc:
                raise UsageError(str(exc)) from None
            if sorted(user.agents) != sorted(agents):
                raise UsageError(f"launch config {args.launch_config}: agents "
                                 f"{sorted(user.agents)}, the team is {agents}")
            addresses = {a: user.agents[a] for a in agents}
            sim_addr = user.simulator
        else:
            addresses = {a: (LOOPBACK, p) for a, p in zip(agents, free_ports(len(agents)),
                                                           strict=True)}
            sim_addr = (LOOPBACK, 0)
        if sim_addr[1] == 0:  # a fixed port, so that every process can start at once
            sim_addr = (LOOPBACK, free_ports(1, socket.SOCK_STREAM)[0])
        launch = LaunchConfig(addresses, sim_addr, {}, run_id, key_file)
        net = bool(args.net_loss or args.net_delay or args.net_jitter)
        if net:
            links = [(s, r) for s in agents for r in agents if s != r]
            for (s, r), p in zip(links, free_ports(len(links)), strict=True):
                launch.routes.setdefault(s, {})[r] = (LOOPBACK, p)
        launch.write(self.run_dir / "launch.json")
        self.launch_cfg = launch
        spec = {"scenario": args.scenario, "n_agents": args.n_agents, "seed": args.seed,
                "policy": args.policy, "max_cycles": args.max_cycles,
                "randomize": args.randomize, "config": config, "mode": args.mode,
                "arm_limits": "driver" if args.driver_limits else "mechanical",
                "listen": f"{sim_addr[0]}:{sim_addr[1]}", "run_id": f"{run_id:016x}",
                "key_file": key_file, "faults": faults,
                "exchange_budget": args.exchange_budget,
                # the proxy's worst latency sizes each agent's fusion history
                # (controllers.cooperation.history_cycles)
                "latency": float(args.net_delay + args.net_jitter) if net else 0.0,
                "trace": str(self.run_dir / "trace.npz") if args.trace else None,
                "result": str(self.run_dir / "result.json"),
                "progress_every": 25, "lockstep_grace": 5.0,
                "startup_timeout": args.startup_timeout, "reply_timeout": 30.0,
                "first_step_s": args.startup_timeout + 30.0,
                "watchdog": config["timeout"] if args.mode == "realtime"
                else _LOCKSTEP_WATCHDOG_S}
        (self.run_dir / "spec.json").write_text(json.dumps(spec, indent=1))
        # every process at once: the agents import while the simulator builds its scene, and
        # connect (retrying) once it listens
        self.sim = self._spawn("simulator", "baselines.launch.simulator",
                               ["--spec", str(self.run_dir / "spec.json")], pipes=True)
        if net:
            self.proxy = self._spawn(
                "proxy", "baselines.launch.proxy",
                ["--launch-config", str(self.run_dir / "launch.json"), "--loss",
                 repr(args.net_loss), "--delay", repr(args.net_delay), "--jitter",
                 repr(args.net_jitter), "--seed", str(args.seed)], pipes=True)
        for a in agents:
            self._spawn_agent(a)
        if self.proxy is not None:
            pe = self.proxy.lines.next(args.startup_timeout)
            if pe is None or pe.get("event") != "ready":
                raise RuntimeError(f"the impairment proxy did not start: {pe}\n"
                                   f"{self.proxy.tail()}")
        ev = self._sim_event(("listening", "error"), args.startup_timeout)
        if ev["event"] == "error":
            raise RuntimeError(f"simulator: {ev['message']}")
        self.max_cycles = int(ev["max_cycles"])
        return self._supervise(spec)

    def _sim_event(self, kinds: tuple[str, ...], timeout: float) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            ev = self.sim.lines.next(min(0.5, max(deadline - time.monotonic(), 0.0)))
            if ev is not None and ev.get("event") in kinds:
                return ev
            if ev is None and (self.sim.lines.eof or time.monotonic() > deadline):
                self.sim.wait(5.0)
                raise RuntimeError(f"the simulator ended before '{kinds[0]}' (exit "
                                   f"{self.sim.poll()})\n{self.sim.tail()}")

    def _supervise(self, spec: dict) -> tuple[int, dict]:
        args = self.args
        if not args.no_progress:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=self.max_cycles, desc=f"launch {args.scenario} "
                                f"{args.policy} {args.mode}", unit="cycle", mininterval=0.5)
            except ImportError:
                self.bar = None
        done = None
        last_cycle = 0
        t_start = time.monotonic()
        while True:
            ev = self.sim.lines.next(0.25)
            if ev is None:
                if self.sim.lines.eof:
                    break
                if last_cycle == 0 and time.monotonic() - t_start > 2 * args.startup_timeout:
                    raise RuntimeError("the agents did not start (see the run folder's logs)")
                continue
            kind = ev.get("event")
            if kind == "progress":
                if self.bar is not None:
                    self.bar.update(ev["cycle"] - last_cycle)
                last_cycle = ev["cycle"]
            elif kind == "fault":
                self._fault(ev)
            elif kind == "agent_lost":
                self.lost.append(ev["agent"])
                self.say(f"t={ev['time']:.2f} s: the simulator lost {ev['agent']} "
                         f"({ev['why']}); its robot is held")
            elif kind == "rejoined":
                self.say(f"t={ev['time']:.2f} s: {ev['agent']} rejoined (epoch {ev['epoch']}): "
                         "every agent restarted its controller")
            elif kind == "error":
                raise RuntimeError(f"simulator: {ev['message']}")
            elif kind == "done":
                done = ev
                break
        if self.bar is not None:
            self.bar.update(max(self.max_cycles - last_cycle, 0) if done else 0)
            self.bar.close()
            self.bar = None
        if done is None:
            return self._simulator_lost()
        self.sim.wait(30.0)
        for cs in self.agents.values():
            for c in cs:
                if c.poll() is None:
                    c.wait(10.0)
        self._stop_proxy()
        result = json.loads(Path(done["result"]).read_text())
        return self._report(result, spec)

    def _fault(self, ev: dict) -> None:
        target, kind = ev["target"], ev["kind"]
        rec = {"kind": kind, "target": target, "time": ev["time"], "cycle": ev["cycle"]}
        if kind == "kill" and target == "simulator":
            rec["killed_mono"] = self.sim.kill_now()
            self.sim_killed = rec["killed_mono"]
            self.say(f"t={ev['time']:.2f} s: SIGKILL simulator (pid {self.sim.pid})")
            self.fault_log.append(rec)
            return
        if kind == "kill":
            c = self.agents[target][-1]
            rec["pid"] = c.pid
            rec["killed_mono"] = c.kill_now()
            self.say(f"t={ev['time']:.2f} s: SIGKILL {target} (pid {c.pid})")
        else:
            c = self._spawn_agent(target)
            rec["pid"] = c.pid
            self.say(f"t={ev['time']:.2f} s: restarted {target} (pid {c.pid}); it waits for "
                     "the rejoin handshake")
        self.fault_log.append(rec)
        if self.args.mode == "lockstep":
            self.sim.write({"ack": ev["index"], "pid": rec["pid"]})

    def _stop_proxy(self) -> None:
        if self.proxy is None or self.proxy_stats is not None:
            return
        try:
            self.proxy.proc.stdin.close()
        except OSError:
            pass
        ev = self.proxy.lines.next(5.0)
        while ev is not None and ev.get("event") != "stats":
            ev = self.proxy.lines.next(5.0)
        self.proxy_stats = ev.get("links") if ev else None
        self.proxy.wait(5.0)

    def _simulator_lost(self) -> tuple[int, dict]:
        """The simulator is gone: the agents must stop on their own; wait for them (bounded
        by the watchdog), record when each exited, then end."""
        self.sim.wait(10.0)
        t_lost = self.sim_killed or time.monotonic()
        deadline = time.monotonic() + 10.0
        for cs in self.agents.values():
            c = cs[-1]
            while c.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
        exits = {}
        for a, cs in self.agents.items():
            c = cs[-1]
            try:
                stats = json.loads((self.run_dir / f"{a}.{len(cs) - 1}.stats.json").read_text())
            except (OSError, ValueError):
                stats = {}
            lost = stats.get("simulator_lost_mono")
            exits[a] = {"exit_code": c.poll(),
                        "stopped_after_s": None if lost is None else lost - t_lost,
                        "exit_after_s": None if c.ended is None else max(c.ended - t_lost, 0.0)}
        self._stop_proxy()
        self.say("the simulator was lost: " + ", ".join(
            f"{a} stopped after {e['stopped_after_s']:.3f} s and exited (status "
            f"{e['exit_code']})" if e["stopped_after_s"] is not None
            else f"{a} did not stop on its own (status {e['exit_code']})"
            for a, e in exits.items()))
        launch = self._launch_section(None)
        launch["status"] = "simulator_lost"
        launch["simulator_lost"] = {"killed_by_launcher": self.sim_killed is not None,
                                    "simulator_exit_code": self.sim.poll(), "agents": exits}
        return EXIT_SIM_LOST, {"episodes": [], "summary": None, "launch": launch}

    # ------------------------------------------------------------------------- report
    def _agent_stats(self) -> dict[str, list[dict]]:
        out: dict[str, list[dict]] = {}
        for a, cs in self.agents.items():
            for inc, c in enumerate(cs):
                path = self.run_dir / f"{a}.{inc}.stats.json"
                try:
                    stats = json.loads(path.read_text())
                except (OSError, ValueError):
                    stats = None  # SIGKILLed: a killed process reports nothing
                out.setdefault(a, []).append({**c.info(), "incarnation": inc,
                                              "stats": stats})
        return out

    def _launch_section(self, sim: dict | None) -> dict:
        args = self.args
        procs = self._agent_stats()
        launch: dict = {
            "mode": args.mode, "scenario": args.scenario, "policy": args.policy,
            "n_agents": args.n_agents, "seed": args.seed, "hmac": bool(args.key or
                                                                      args.key_file),
            "run_id": f"{self.launch_cfg.run_id:016x}",
            "launch_config": self.launch_cfg.to_dict(),
            "net": {"loss": args.net_loss, "delay_s": args.net_delay,
                    "jitter_s": args.net_jitter, "proxy": self.proxy is not None},
            "processes": {"launcher": {"pid": os.getpid()}, "simulator": self.sim.info(),
                          "agents": procs},
            "faults": self.fault_log,
        }
        if self.proxy is not None:
            launch["processes"]["proxy"] = self.proxy.info()
        agents: dict = {}
        for a, incs in procs.items():
            dropped: dict[str, int] = {}
            for p in incs:
                for k, v in ((p["stats"] or {}).get("dropped") or {}).items():
                    dropped[k] = dropped.get(k, 0) + v
            startup = [p["stats"]["startup_s"] for p in incs
                       if p["stats"] and p["stats"].get("startup_s") is not None]
            reordered = sum((p["stats"] or {}).get("reordered", 0) for p in incs)
            agents[a] = {"dropped": dropped, "reordered": reordered, "startup_s": startup,
                         "incarnations": len(incs)}
            if sim is not None:
                agents[a].update({k: v for k, v in sim["agents"][a].items()
                                  if k != "processes"})
        launch["agents"] = agents
        links: dict = {}
        for s in self.agent_names:
            for r in self.agent_names:
                if s == r:
                    continue
                sent = sum(((p["stats"] or {}).get("sent") or {}).get(r, 0)
                           for p in procs.get(s, []))
                acc = sum(((p["stats"] or {}).get("accepted") or {}).get(s, 0)
                          for p in procs.get(r, []))
                # a SIGKILLed process reports nothing: its counts are missing from these
                ends = procs.get(r, []) + procs.get(s, [])
                link = {"sent": sent, "accepted": acc,
                        "incomplete": any(p["stats"] is None for p in ends)}
                rtts = [((p["stats"] or {}).get("rtt_ms") or {}).get(r) for p in
                        procs.get(s, [])]
                rtts = [x for x in rtts if x and x["n"]]
                if rtts:
                    link["rtt_ms"] = rtts[-1]
                if self.proxy_stats is not None:
                    link["proxy"] = self.proxy_stats.get(f"{s}->{r}")
                links[f"{s}->{r}"] = link
        launch["links"] = links
        if sim is not None:
            launch["cycles"] = sim["cycles"]
            launch["epochs"] = sim["epochs"]
            launch["rejoins"] = sim["rejoins"]
            launch["rejoin_deferrals"] = sim["rejoin_deferrals"]
            launch["stop_events"] = sim["stop_events"]
            for f in launch["faults"]:
                self._reaction(f, sim)
            if "realtime" in sim:
                launch["realtime"] = sim["realtime"]
        return launch

    def _reaction(self, f: dict, sim: dict) -> None:
        """How long the team took to react to a kill: the simulator's detection and every
        peer's stop, in simulated and wall-clock time."""
        if f["kind"] != "kill" or f["target"] == "simulator":
            return
        lockstep = self.args.mode == "lockstep"
        deaths = [d for d in sim["agents"][f["target"]]["deaths"] if d["cycle"] >= f["cycle"]]
        if deaths:
            f["detected_at_s"] = deaths[0]["time"]
            if not lockstep:
                f["detected_after_wall_s"] = deaths[0]["mono"] - f["killed_mono"]
        peers = {}
        for p in self.agent_names:
            if p == f["target"]:
                continue
            ev = next((e for e in sim["stop_events"]
                       if e["agent"] == p and e["cycle"] >= f["cycle"]), None)
            peers[p] = None if ev is None else {
                "stopped_at_s": ev["time"], "reaction_s": ev["time"] - f["time"],
                "timed_out": ev["timed_out"], "peer_stopped": ev["peer_stopped"]}
            if ev is not None and not lockstep:  # lockstep wall time means nothing
                peers[p]["reaction_wall_s"] = ev["mono"] - f["killed_mono"]
        f["peers"] = peers
        done = [v for v in peers.values() if v is not None]
        if len(done) == len(peers) and done:
            f["team_stopped_after_s"] = max(v["reaction_s"] for v in done)
            if not lockstep:
                f["team_stopped_after_wall_s"] = max(v["reaction_wall_s"] for v in done)

    def _report(self, result: dict, spec: dict) -> tuple[int, dict]:
        from baselines.experiments.metrics import summarize

        episode = result["episode"]
        launch = self._launch_section(result["simulator"])
        fired = {f["index"] for f in result["simulator"]["faults"]}
        launch["faults_not_reached"] = [f for i, f in enumerate(self.faults_planned)
                                        if i not in fired]  # the episode ended before them
        lost = any(a["deaths"] for a in result["simulator"]["agents"].values())
        launch["status"] = "agent_lost" if lost else "completed"
        return (EXIT_AGENT_LOST if lost else EXIT_OK), {
            "episodes": [episode], "summary": summarize([episode]), "launch": launch}

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        for c in self.children:
            c.stop()


def _write_outputs(args, out: dict, run_dir: Path) -> None:
    if args.json:
        path = output_path(args.json, PROG)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(out, indent=2))
        os.replace(tmp, path)
    src = run_dir / "trace.npz"
    if args.trace and src.is_file():
        path = output_path(args.trace, PROG)
        tmp = path.with_name(path.name + ".tmp")
        shutil.copyfile(src, tmp)
        os.replace(tmp, path)


def _print_summary(out: dict) -> None:
    if out.get("summary") is not None:
        print(json.dumps(out["summary"], indent=2))
    la = out["launch"]
    lines = [f"launch: {la['mode']}, {la['n_agents']} agents, policy {la['policy']}, "
             f"hmac {'on' if la['hmac'] else 'off'}, status {la['status']}"]
    for a, s in la["agents"].items():
        drops = {k: v for k, v in s["dropped"].items() if v}
        resp = s.get("response_ms") or {}
        startup = ", ".join(f"{t:.2f}" for t in s["startup_s"]) or "-"
        lines.append(f"  {a}: start-up {startup} s, "
                     f"response p50 {_ms(resp.get('p50'))} p99 {_ms(resp.get('p99'))}, "
                     f"misses {s.get('deadline_misses', 0)}, dropped {drops or 'none'}")
    for name, link in la["links"].items():
        rtt = link.get("rtt_ms")
        lost = " (without a killed process's counts)" if link["incomplete"] else ""
        lines.append(f"  {name}: sent {link['sent']}, accepted {link['accepted']}{lost}"
                     + (f", rtt p50 {_ms(rtt['p50'])} p99 {_ms(rtt['p99'])}" if rtt else ""))
    rt = la.get("realtime")
    if rt:
        lines.append(f"  realtime: {rt['agent_cycles_on_time']}/{rt['agent_cycles']} agent "
                     f"cycles within {rt['deadline_ms']:.0f} ms, tick lateness p99 "
                     f"{_ms(rt['tick_lateness_ms']['p99'])}, overruns {rt['overruns']}")
    for f in la["faults"]:
        if f["kind"] == "kill" and "peers" in f:
            for p, v in f["peers"].items():
                lines.append(f"  kill {f['target']}@{f['time']:g}: {p} " + (
                    "never stopped" if v is None else
                    f"stopped at t={v['stopped_at_s']:.2f} s (reaction {v['reaction_s']:.2f} s"
                    " simulated" + (f", {v['reaction_wall_s']:.3f} s wall"
                                    if "reaction_wall_s" in v else "")
                    + f"; time-out on {v['timed_out'] or '-'}, stop from "
                    f"{v['peer_stopped'] or '-'})"))
    for r in la.get("rejoins", []):
        lines.append(f"  rejoin: {r['agent']} at t={r['time']:.2f} s, epoch {r['epoch']}, "
                     f"peers stopped {r['peers_stopped']}")
    print("\n".join(lines))


def _ms(v) -> str:
    return "-" if v is None else f"{v:.2f} ms"


def _final_line(code: int, out: dict | None) -> str:
    if code == EXIT_OK:
        return f"{PROG}: completed, every agent alive to the end (exit 0)"
    la = (out or {}).get("launch", {})
    if code == EXIT_AGENT_LOST:
        parts = []
        for f in la.get("faults", []):
            if f["kind"] == "kill" and f["target"] != "simulator":
                t = f.get("team_stopped_after_s")
                parts.append(f"{f['target']} killed at t={f['time']:g} s, peers stopped "
                             + (f"{t:.2f} s later" if t is not None else "(not all)"))
        held = [a for a, s in la.get("agents", {}).items() if s.get("held_since") is not None]
        return (f"{PROG}: an agent process was lost ({'; '.join(parts) or 'unplanned'}); "
                f"robots held at the end: {held or 'none'}; grasp broken: "
                f"{bool(out['summary'] and out['summary']['grasp_broken_rate'])} (exit 3)")
    if code == EXIT_SIM_LOST:
        return f"{PROG}: the simulator was lost; the agents stopped on their own (exit 4)"
    if code == 130:
        return f"{PROG}: interrupted; every process stopped (exit 130)"
    return f"{PROG}: failed (exit {code})"


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _check_args(args)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    temp = args.run_dir is None
    run_dir = Path(tempfile.mkdtemp(prefix="coop-launch-") if temp else args.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    launch = Launch(args, run_dir)
    previous = signal.getsignal(signal.SIGTERM)
    code, out = EXIT_FAILED, None

    def _term(signum, frame):
        raise KeyboardInterrupt

    if previous is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _term)
    try:
        code, out = launch.run()
    except UsageError as exc:  # found while starting (a fault's agent, a launch config)
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        code = EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; stopping every process", file=sys.stderr)
        code = 130
    except (RuntimeError, OSError, TimeoutError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        for c in launch.children:
            tail = c.tail()
            if tail:
                print(tail, file=sys.stderr)
        code = EXIT_FAILED
    finally:
        launch.close()
        if previous is signal.SIG_DFL:
            signal.signal(signal.SIGTERM, previous)
    if out is not None:
        out["launch"]["exit_code"] = code
        out["launch"]["run_dir"] = None if temp and not args.keep_run_dir else str(run_dir)
        _write_outputs(args, out, run_dir)
        _print_summary(out)
    if code != EXIT_USAGE:  # a usage error is its one line above
        print(_final_line(code, out), file=sys.stderr)
    if temp and not args.keep_run_dir and code in (EXIT_OK, EXIT_AGENT_LOST, EXIT_SIM_LOST,
                                                    EXIT_USAGE):
        shutil.rmtree(run_dir, ignore_errors=True)
    elif code not in (EXIT_OK, EXIT_USAGE):
        print(f"{PROG}: logs in {run_dir}", file=sys.stderr)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
