"""coop-env launch: one process per agent over real UDP, a simulator process (issue 13).

Lockstep runs equal the in-process ``coop-env evaluate`` bit for bit (obstacle and teleop, 2
and 3 agents); the kill drill (peers time out, the robot is held, no grasp breaks, JSON and
trace complete), the restart that rejoins only by the handshake, the simulator crash (agents
stop on their own), junk and strangers on the agents' ports during a keyed run, the real-time
mode through the impairment proxy, one-line usage errors. Every launch test checks that no
process and no socket is left behind.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time

import numpy as np
import pytest

from baselines.experiments.evaluate import evaluate
from baselines.launch._util import free_ports
from baselines.launch.launcher import (
    EXIT_AGENT_LOST,
    EXIT_OK,
    EXIT_SIM_LOST,
    EXIT_USAGE,
    main,
)
from controllers.cooperation.wire import KIND_DATAGRAM, KIND_PING, seal

KEY = "the team's key, 32 characters.."
TIMEOUT = 0.2  # the default time-out of the cooperation (ControllerConfig.timeout)


def launch(tmp_path, *argv: str) -> tuple[int, dict | None]:
    out = tmp_path / "out.json"
    code = main(["--no-progress", "--json", str(out), "--trace", str(tmp_path / "trace.npz"),
                 "--run-dir", str(tmp_path / "run"), "--startup-timeout", "60", *argv])
    data = json.loads(out.read_text()) if out.is_file() else None
    if data is not None:
        assert_nothing_left(data)
    return code, data


def assert_nothing_left(data: dict) -> None:
    """Every process of the launch is gone and every port it used can be bound again."""
    procs = data["launch"]["processes"]
    pids = [procs["simulator"]["pid"]] + [p["pid"] for ps in procs["agents"].values()
                                          for p in ps]
    if "proxy" in procs:
        pids.append(procs["proxy"]["pid"])
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    cfg = data["launch"]["launch_config"]
    udp = list(cfg["agents"].values()) + [a for r in cfg.get("routes", {}).values()
                                          for a in r.values()]
    for addr in udp:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1", int(addr.split(":")[1])))
        finally:
            s.close()
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is not a socket left
    try:
        s.bind(("127.0.0.1", int(cfg["simulator"].split(":")[1])))
        s.listen(1)
    finally:
        s.close()


def assert_same_run(data: dict, tmp_path, scenario: str, n: int, cycles: int,
                    env_kwargs: dict | None = None, policy_kwargs: dict | None = None) -> None:
    ref = evaluate(scenario, "tpik", 1, 0, n_agents=n, max_cycles=cycles, record_trace=True,
                   progress=False, env_kwargs=env_kwargs, policy_kwargs=policy_kwargs)
    assert data["episodes"] == ref["episodes"]
    assert data["summary"] == ref["summary"]
    trace = np.load(tmp_path / "trace.npz")
    for key, value in ref["trace"].items():
        np.testing.assert_array_equal(trace[key], value, err_msg=key)
    assert trace["alive"].all() and not trace["held"].any()
    for incs in data["launch"]["processes"]["agents"].values():
        assert incs[0]["stats"]["gather_expired"] == 0  # no lockstep wait ran out


@pytest.mark.parametrize("scenario,n", [("obstacle", 2), ("obstacle", 3), ("teleop", 2),
                                        ("teleop", 3)])
def test_lockstep_launch_is_the_in_process_run_bit_for_bit(tmp_path, scenario, n):
    cycles = 150
    code, data = launch(tmp_path, "--scenario", scenario, "--n-agents", str(n),
                        "--max-cycles", str(cycles))
    assert code == EXIT_OK and data["launch"]["status"] == "completed"
    assert_same_run(data, tmp_path, scenario, n, cycles)
    la = data["launch"]
    for link in la["links"].values():
        assert link["sent"] == link["accepted"] == cycles
    for a in la["agents"].values():
        assert not any(a["dropped"].values()) and a["deadline_misses"] == 0


def test_shared_damping_over_the_wire_is_the_in_process_run_bit_for_bit(tmp_path):
    """``--config shared_damping``: the arm damping rows travel in every datagram (datagram
    version 5, with the base response) and the three agents, one process each, agree exactly
    as they do in one process."""
    from baselines.experiments.episode import load_named_config

    cycles = 150
    code, data = launch(tmp_path, "--n-agents", "3", "--config", "shared_damping",
                        "--max-cycles", str(cycles))
    assert code == EXIT_OK and data["launch"]["status"] == "completed"
    assert_same_run(data, tmp_path, "obstacle", 3, cycles,
                    policy_kwargs={"config": load_named_config("shared_damping")})


def test_driver_limits_reach_the_simulators_env_and_every_agent(tmp_path):
    """``--driver-limits``: the simulator's env stops the arms at the driver's soft limits and
    the agents' joint-limit task uses that set (the handshake's facts carry it), and the launch
    is still ``coop-env evaluate --driver-limits`` bit for bit. (Its 150 cycles reach no joint
    limit: the facts' check is what tells the two sets apart.)"""
    import coop_env
    from baselines.launch.simulator import RemoteTeam
    from controllers.cooperation import DEFAULT_CONFIG, ControllerConfig

    spec = {"policy": "tpik", "config": DEFAULT_CONFIG.to_dict(), "mode": "lockstep",
            "run_id": "00000000000000aa", "lockstep_grace": 1.0, "watchdog": 1.0,
            "first_step_s": 1.0}
    for limits in ("driver", "mechanical"):
        env = coop_env.parallel_env("obstacle", max_cycles=10, arm_limits=limits)
        try:
            facts = RemoteTeam(env, spec, None, None).facts()
        finally:
            env.close()
        cfg = ControllerConfig.from_dict(facts["config"])
        assert cfg == DEFAULT_CONFIG.with_joint_limits(limits)
        assert cfg.task_params.get("joint_limits", {}).get("limits", "mechanical") == limits
    cycles = 150
    code, data = launch(tmp_path, "--driver-limits", "--max-cycles", str(cycles))
    assert code == EXIT_OK and data["launch"]["status"] == "completed"
    assert json.loads((tmp_path / "run" / "spec.json").read_text())["arm_limits"] == "driver"
    assert_same_run(data, tmp_path, "obstacle", 2, cycles, env_kwargs={"arm_limits": "driver"})


class Junk(threading.Thread):
    """Fires bad packets at the agents' UDP ports while a keyed launch runs."""

    def __init__(self, ports: dict[str, int], key: bytes, run_id: int) -> None:
        super().__init__(daemon=True)
        self.ports, self.key, self.run_id = ports, key, run_id
        self.stop = threading.Event()
        self.sent: dict[str, int] = {}

    def packets(self, name: str, rng: np.random.Generator) -> dict[str, bytes]:
        from controllers import Datagram

        peer = next(p for p in self.ports if p != name)
        dg = Datagram(peer, 10**6, 10**6, 0.0, np.ones(6), np.eye(6)).to_bytes()
        good = seal(KIND_DATAGRAM, peer, dg, run_id=self.run_id, key=self.key)
        return {
            "random": rng.bytes(int(rng.integers(1, 1200))),
            "truncated": good[:50],
            "oversized": good + bytes(2000),
            "version": good[:2] + b"\x07" + good[3:],
            "bad_tag": good[:60] + bytes([good[60] ^ 4]) + good[61:],
            "wrong_key": seal(KIND_DATAGRAM, peer, dg, run_id=self.run_id, key=b"w" * 32),
            "untagged": seal(KIND_DATAGRAM, peer, dg, run_id=self.run_id),
            "unknown_sender": seal(KIND_DATAGRAM, "mallory", dg, run_id=self.run_id,
                                   key=self.key),
            "other_run": seal(KIND_DATAGRAM, peer, dg, run_id=self.run_id ^ 1, key=self.key),
            "ping_flood": seal(KIND_PING, "mallory", bytes(12), run_id=self.run_id,
                               key=b"w" * 32),
        }

    def run(self) -> None:
        rng = np.random.default_rng(0)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            while not self.stop.is_set():
                for name, port in self.ports.items():
                    for kind, b in self.packets(name, rng).items():
                        s.sendto(b, ("127.0.0.1", port))
                        self.sent[kind] = self.sent.get(kind, 0) + 1
                time.sleep(0.005)
        finally:
            s.close()


def test_junk_and_strangers_on_the_wire_change_nothing_in_a_keyed_run(tmp_path):
    """HMAC on: forged, truncated, oversized, wrong-version, untagged, foreign and other-run
    packets reach the agents' sockets all run long; all are dropped and counted by reason, no
    agent crashes, and the run is still the in-process run bit for bit."""
    ports = free_ports(2)
    cfg = tmp_path / "launch_config.json"
    cfg.write_text(json.dumps({"agents": {"youbot_a": f"127.0.0.1:{ports[0]}",
                                          "youbot_b": f"127.0.0.1:{ports[1]}"}}))
    # the launcher draws the run's id: the junk carries another one (well-formed and tagged:
    # a replay from another launch, "session"); the rest fails earlier checks anyway
    junk = Junk({"youbot_a": ports[0], "youbot_b": ports[1]}, KEY.encode(), 0x5EED)
    junk.start()
    try:
        code, data = launch(tmp_path, "--key", KEY, "--launch-config", str(cfg),
                            "--max-cycles", "150")
    finally:
        junk.stop.set()
        junk.join(5.0)
    assert code == EXIT_OK
    assert data["launch"]["hmac"] is True
    assert_same_run(data, tmp_path, "obstacle", 2, 150)
    for a in ("youbot_a", "youbot_b"):
        d = data["launch"]["agents"][a]["dropped"]
        for reason in ("truncated", "oversized", "version", "bad_tag", "untagged",
                       "unknown_sender", "session"):
            assert d[reason] > 0, (a, reason, d)
        assert d["stale"] == 0 and d["own"] == 0
        # one socket per sender and receiver on loopback keeps its order: nothing overtaken
        assert data["launch"]["agents"][a]["reordered"] == 0


def test_kill_drill_then_restart_rejoins_only_by_the_handshake(tmp_path):
    """SIGKILL youbot_b at t = 0.5 s and start it again at t = 0.55 s, before youbot_a has
    timed out: a stops cooperating on its time-out, b's robot is held, no grasp breaks; the
    restarted b waits until a has stopped, and is admitted in a new epoch."""
    code, data = launch(tmp_path, "--max-cycles", "130", "--kill", "youbot_b@0.5",
                        "--restart", "youbot_b@0.55")
    assert code == EXIT_AGENT_LOST
    la = data["launch"]
    assert la["status"] == "agent_lost" and la["exit_code"] == EXIT_AGENT_LOST
    kill = next(f for f in la["faults"] if f["kind"] == "kill")
    assert kill["detected_at_s"] == pytest.approx(0.5)
    a = kill["peers"]["youbot_a"]
    assert a["timed_out"] == ["youbot_b"]  # the paper's time-out, nothing else told it
    assert TIMEOUT <= a["reaction_s"] <= TIMEOUT + 0.015
    ep = data["episodes"][0]
    assert ep["cycles"] == 130 and not ep["grasp_broken"] and ep["cooperation_stopped"]
    assert ep["grasp_force_max_N"] < 150.0
    # the rejoin: deferred while a still cooperated, admitted once it had stopped
    assert la["rejoin_deferrals"] and la["rejoin_deferrals"][0]["agent"] == "youbot_b"
    (rj,) = la["rejoins"]
    assert rj["agent"] == "youbot_b" and rj["epoch"] == 1 and rj["incarnation"] == 1
    assert rj["time"] >= a["stopped_at_s"] and rj["peers_stopped"] == ["youbot_a"]
    assert la["epochs"] == 2 and la["agents"]["youbot_b"]["incarnations"] == 2
    trace = np.load(tmp_path / "trace.npz")
    t = trace["t"]
    dead = (t >= 0.5 - 1e-9) & (t < rj["time"] - 1e-9)
    assert trace["held"][dead, 1].all() and not trace["alive"][dead, 1].any()
    assert not trace["held"][~dead].any()
    assert not trace["cooperating"][(t >= a["stopped_at_s"] - 1e-9) & dead].any()
    assert trace["cooperating"][t > rj["time"] + 0.005].all()  # cooperating again
    assert len(t) == 130 and set(trace.files) >= {"xdot_coop", "grasp_force", "alive"}
    procs = la["processes"]["agents"]["youbot_b"]
    assert procs[0]["killed_by_launcher"] and procs[0]["exit_code"] == -9
    assert procs[1]["exit_code"] == 0 and procs[1]["stats"]["epoch"] == 1


def test_simulator_crash_the_agents_stop_on_their_own(tmp_path):
    code, data = launch(tmp_path, "--max-cycles", "200", "--kill", "simulator@0.3")
    assert code == EXIT_SIM_LOST
    la = data["launch"]
    assert la["status"] == "simulator_lost" and data["episodes"] == []
    lost = la["simulator_lost"]
    assert lost["killed_by_launcher"] and lost["simulator_exit_code"] == -9
    for a in ("youbot_a", "youbot_b"):
        assert lost["agents"][a]["exit_code"] == 3
        assert 0.0 <= lost["agents"][a]["stopped_after_s"] < TIMEOUT
    assert not (tmp_path / "trace.npz").exists()  # the simulator's data died with it


def test_realtime_through_the_impairment_proxy(tmp_path):
    delay = 0.002
    code, data = launch(tmp_path, "--realtime", "--key", KEY, "--max-cycles", "100",
                        "--net-delay", str(delay), "--net-loss", "0.05", "--timeout", "1.0")
    assert code == EXIT_OK
    la = data["launch"]
    rt = la["realtime"]
    assert rt["deadline_ms"] == pytest.approx(9.0) and rt["period_ms"] == pytest.approx(10.0)
    assert rt["agent_cycles"] == 200
    assert 0 < rt["agent_cycles_on_time"] <= 200
    assert rt["tick_lateness_ms"]["n"] == 100
    for name, link in la["links"].items():
        p = link["proxy"]
        assert p["received"] == p["lost"] + p["forwarded"] + p["in_flight_at_end"], name
        assert link["accepted"] <= link["sent"]
        if "rtt_ms" in link:  # a probe crosses the proxy twice
            assert link["rtt_ms"]["p50"] >= 2 * delay * 1e3
    assert sum(link["proxy"]["lost"] for link in la["links"].values()) > 0


@pytest.mark.parametrize("argv,message", [
    (["--policy", "centralized"], "no per-agent form"),
    (["--policy", "residual:x.zip"], "issue 12"),
    (["--policy", "leader-nobody"], "leader must be one of"),
    (["--n-agents", "1"], "--n-agents"),
    (["--net-loss", "0.1"], "need --realtime"),
    (["--realtime", "--net-loss", "2"], "probability"),
    (["--kill", "youbot_z@1"], "not one of"),
    (["--kill", "youbot_b"], "AGENT@T"),
    (["--kill", "youbot_b@-1"], ">= 0"),
    (["--restart", "youbot_b@1"], "no --kill youbot_b before it"),
    (["--key", "short"], "at least 16"),
    (["--key-file", "/nonexistent/key"], "key file"),
    (["--config", "/nonexistent.json"], "no such file"),
])
def test_bad_input_gives_one_line_and_exit_2(tmp_path, capsys, argv, message):
    code = main(["--no-progress", "--run-dir", str(tmp_path / "run"), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == EXIT_USAGE
    assert message in err[0] and err[0].startswith("coop-env launch:"), err
    assert "Traceback" not in "\n".join(err)


def test_a_launch_config_off_the_loopback_is_refused(tmp_path, capsys):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"agents": {"youbot_a": "10.0.0.1:4000",
                                          "youbot_b": "127.0.0.1:4001"}}))
    assert main(["--no-progress", "--launch-config", str(cfg)]) == EXIT_USAGE
    assert "loopback" in capsys.readouterr().err


def test_the_simulator_refuses_a_stranger_without_the_key():
    """The simulator link's handshake: a HELLO whose MAC does not prove the key, or naming an
    agent outside the team, is answered with REJECT and the link closed."""
    import coop_env
    from baselines.launch import protocol as pr
    from baselines.launch.simulator import RemoteTeam, _Link
    from controllers.cooperation import DEFAULT_CONFIG

    env = coop_env.parallel_env("obstacle", max_cycles=10)
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    spec = {"policy": "tpik", "config": DEFAULT_CONFIG.to_dict(), "mode": "lockstep",
            "run_id": "00000000000000aa", "lockstep_grace": 1.0, "watchdog": 1.0,
            "first_step_s": 1.0}
    team = RemoteTeam(env, spec, listener, b"k" * 32)
    try:
        for hello in ({"name": "youbot_a", "run_id": spec["run_id"], "nonce": "n",
                       "mac": pr.handshake_mac(b"x" * 32, b"hello", "?", spec["run_id"],
                                               "youbot_a")},
                      {"name": "mallory", "run_id": spec["run_id"], "nonce": "n", "mac": ""}):
            ours, theirs = socket.socketpair()
            lk = _Link(ours)
            team.links.append(lk)
            team._handle(lk, pr.HELLO, hello)
            reader = pr.FrameReader()
            theirs.settimeout(2.0)
            reader.feed(theirs.recv(65536))
            ((kind, body),) = list(reader.frames())
            assert kind == pr.REJECT and lk.state == "closed"
            assert "MAC" in body["reason"] or "not an agent" in body["reason"]
            assert theirs.recv(10) == b""  # closed
            theirs.close()
        assert all(s.link is None for s in team.slots.values())
    finally:
        listener.close()
        env.close()


def test_make_agent_builds_the_in_process_agents():
    """The per-agent factory builds what the in-process policies run: the noncoop agent alone
    gives NoncoopPolicy's commands; centralized has no per-agent form."""
    import coop_env
    from controllers import ScriptedPolicy
    from controllers.cooperation import NoncoopAgent, make_agent

    env = coop_env.parallel_env("teleop", max_cycles=20)
    u = env.unwrapped
    agents = list(u.possible_agents)
    ref = ScriptedPolicy(env, "noncoop")
    mine = [make_agent(a, agents, u.obs_index, "noncoop") for a in agents]
    assert all(isinstance(m, NoncoopAgent) and m.send(None, 0.0) is None for m in mine)
    obs, _ = env.reset(seed=0)
    ref.reset(obs)
    try:
        for k in range(20):
            want = ref.act(obs)
            for m in mine:
                np.testing.assert_array_equal(m.act(obs[m.name], [], 0.01 * k), want[m.name])
            obs, *_ = env.step(want)
        with pytest.raises(ValueError, match="centralized"):
            make_agent("youbot_a", agents, u.obs_index, "centralized")
    finally:
        env.close()


def test_the_simulator_link_carries_a_record_exactly():
    """A REPLY round trip gives back every field of the record the diagnostics read."""
    import dataclasses

    import coop_env
    from baselines.launch import protocol as pr
    from controllers import ScriptedPolicy

    env = coop_env.parallel_env("obstacle", max_cycles=5)
    pol = ScriptedPolicy(env, "tpik")
    obs, _ = env.reset(seed=0)
    pol.reset(obs)
    try:
        for _ in range(3):
            act = pol.act(obs)
            obs, *_ = env.step(act)
        for ag in pol.cooperative_agents:
            rec = ag.record
            rep = pr.unpack_reply(pr.pack_reply(7, 2, act[ag.name], rec, pol.agents),
                                  pol.agents, rec.view)
            assert (rep.cycle, rep.epoch) == (7, 2)
            np.testing.assert_array_equal(rep.command, act[ag.name])
            for f in dataclasses.fields(rec):
                if f.name in ("view", "xdot_team"):
                    continue
                mine, theirs = getattr(rec, f.name), getattr(rep.record, f.name)
                if f.name == "step":
                    for x, y in zip(mine, theirs, strict=True):
                        np.testing.assert_array_equal(x, y)
                else:
                    np.testing.assert_array_equal(np.asarray(mine), np.asarray(theirs),
                                                  err_msg=f.name)
        step = pr.unpack_step(pr.pack_step(3, 1, 0.03, 0b11, obs["youbot_a"]),
                              obs["youbot_a"].size)
        assert (step.cycle, step.epoch, step.now, step.live) == (3, 1, 0.03, 3)
        np.testing.assert_array_equal(step.obs, obs["youbot_a"])
        with pytest.raises(pr.LinkClosed):
            pr.unpack_step(b"short", 55)
    finally:
        env.close()


def test_config_may_be_a_profile_name():
    """``--config smooth`` names the shipped profile, as for ``coop-env evaluate``; the agents
    get its activation bands, its joint-limit level's eta weight and the rest of the
    defaults."""
    import argparse

    from baselines.launch.launcher import _config_dict
    from controllers.cooperation import DEFAULT_CONFIG, ControllerConfig

    args = argparse.Namespace(config="smooth", mu0=None, timeout=None, no_arm_agreement=False)
    cfg = ControllerConfig.from_dict(_config_dict(args))
    assert cfg.task_params["manipulability"]["delta"] == 0.012
    assert cfg.task_params["joint_limits"]["delta"] == 0.5
    assert cfg.level_regularization["joint_limits"]["eta_weight"] == 1.0
    assert cfg.replace(task_params=DEFAULT_CONFIG.task_params,
                       level_regularization=DEFAULT_CONFIG.level_regularization) == DEFAULT_CONFIG


def test_an_agent_process_sizes_its_fusion_history_from_the_proxy_latency():
    """The launcher passes the impairment proxy's worst latency (delay + jitter) through the
    handshake, so an agent process keeps as many cycles as the in-process policy would
    (controllers.cooperation.history_cycles); without a proxy it keeps the minimum."""
    import coop_env
    from baselines.launch.agent import build_controller
    from controllers.cooperation import DEFAULT_CONFIG
    from controllers.cooperation.agent import HISTORY, history_cycles

    u = coop_env.parallel_env("obstacle").unwrapped
    facts = {"team": list(u.possible_agents), "policy": "tpik", "dt": 0.01,
             "obs_index": {k: [s.start, s.stop] for k, s in u.obs_index.items()},
             "config": DEFAULT_CONFIG.replace(timeout=2.0).to_dict()}
    agent = build_controller("youbot_a", {**facts, "latency": 0.75})
    assert agent.history_length == history_cycles(0.75, 2.0, 0.01) > HISTORY
    assert build_controller("youbot_a", facts).history_length == history_cycles(0.0, 2.0, 0.01)
