"""The decentralized agent (controllers.cooperation.CooperativeAgent) with an injected linear
kinematic layer, and the scripted policies on the coop_env environment (channel, time-out stop,
eq. 20, the reference policies, the arm agreement)."""

from __future__ import annotations

import numpy as np
import pytest
from _linear_team import DT, IX, LAYOUT, LinearTPIK, cycle, setup

from controllers import cooperation as coop
from controllers.cooperation import (
    ControllerConfig,
    CooperativeAgent,
    Datagram,
    ObservationParser,
)
from controllers.cooperation._core import IDENTITY6


@pytest.mark.parametrize("n", [2, 3])
def test_ideal_channel_agents_command_the_same_tool_twist(n):
    agents, ch, Js, biases, obs = setup(n)
    ydots = cycle(agents, ch, obs, 0.0)
    twists = np.stack([J @ y for J, y in zip(Js, ydots, strict=True)])
    assert coop.tool_velocity_mismatch(twists) < 1e-12
    xref = obs[IX["xdot_ref"]]
    X = xref + np.stack(biases)
    expected = coop.fuse(coop.mu_weights(xref, X, 0.1), X)
    np.testing.assert_allclose(twists[0], expected, atol=1e-12)
    assert all(a.record.cooperating for a in agents)


@pytest.mark.parametrize("weighting,leader", [("paper", None), ("equal", None),
                                              ("leader", "youbot_b")])
def test_the_agents_step_is_the_checked_cooperative_step(weighting, leader):
    """With every H_i = I and no eq. 20 request the agent skips the projection; its result is
    cooperative_step's (with and without a correction)."""
    agents, ch, Js, biases, obs = setup(3, weighting=weighting, leader=leader)
    agents[2].set_correction(0.7)
    cycle(agents, ch, obs, 0.0)
    X = agents[0].record.xdot_team  # J_i ydot_i as the agents computed them
    xref = obs[IX["xdot_ref"]]
    np.testing.assert_allclose(X, xref + np.stack(biases), atol=1e-12)
    ref = coop.cooperative_step(xref, X, [np.eye(6)] * 3, weighting=weighting, mu0=0.1,
                                leader=None if leader is None else 1,
                                correction=[0.0, 0.0, 0.7])
    for a in agents:
        for got, want in zip(a.record.step, ref, strict=True):
            np.testing.assert_array_equal(got, want)


def test_leader_imposes_its_velocity_and_correction_travels():
    agents, ch, Js, biases, obs = setup(2, weighting="leader", leader="youbot_b")
    ydots = cycle(agents, ch, obs, 0.0)
    np.testing.assert_allclose(Js[0] @ ydots[0], obs[IX["xdot_ref"]] + biases[1], atol=1e-12)
    agents, ch, Js, biases, obs = setup(2)
    agents[1].set_correction(5.0)  # only b knows it; a must use it too
    cycle(agents, ch, obs, 0.0)
    mu_a, mu_b = agents[0].record.step.mu, agents[1].record.step.mu
    np.testing.assert_allclose(mu_a, mu_b)
    np.testing.assert_allclose(mu_a[1] / mu_a[0], np.exp(5.0) * (0.1 + np.linalg.norm(biases[1]))
                               / (0.1 + np.linalg.norm(biases[0])))


def test_waits_for_first_datagram_then_cooperates():
    agents, ch, Js, _, obs = setup(2, channel_kw={"delay": DT, "cycle": DT})
    first = cycle(agents, ch, obs, 0.0)
    assert all(np.array_equal(y, np.zeros(8)) for y in first)
    assert agents[0].record.waiting_for == ("youbot_b",)
    second = cycle(agents, ch, obs, DT)
    assert all(a.record.cooperating for a in agents)
    assert np.linalg.norm(second[0]) > 0


def test_timeout_stops_cooperation_for_good():
    agents, ch, _, _, obs = setup(2, timeout=0.05)
    for k in range(5):
        cycle(agents, ch, obs, k * DT)
    ch.set_loss(1.0, sender="youbot_b")  # b's radio dies
    outs = [cycle(agents, ch, obs, k * DT) for k in range(5, 15)]
    assert agents[0].stopped and not agents[0].record.cooperating
    assert agents[0].record.timed_out == ("youbot_b",)
    np.testing.assert_array_equal(outs[-1][0], np.zeros(8))
    ch.set_loss(0.0)
    cycle(agents, ch, obs, 15 * DT)
    assert agents[0].stopped  # latched: the cooperation process was stopped
    np.testing.assert_array_equal(cycle(agents, ch, obs, 16 * DT)[0], np.zeros(8))


def test_stop_propagates_to_the_agent_that_was_cut_off():
    """b's radio dies: a times out and stops; b still hears a, learns a stopped, stops too."""
    agents, ch, _, _, obs = setup(2, timeout=0.05)
    for k in range(3):
        cycle(agents, ch, obs, k * DT)
    ch.set_loss(1.0, sender="youbot_b")
    for k in range(3, 14):
        out = cycle(agents, ch, obs, k * DT)
    assert agents[0].stopped and agents[1].stopped
    assert agents[1].record.peer_stopped == ("youbot_a",)
    np.testing.assert_array_equal(out[1], np.zeros(8))


def test_the_receiver_keeps_the_newest_datagram_and_counts_what_it_drops():
    agents, _, _, _, obs = setup(3)
    a = agents[0]
    new = Datagram("youbot_b", 5, 5, 0.0, np.ones(6), IDENTITY6)
    old = Datagram("youbot_b", 4, 4, 0.0, np.zeros(6), IDENTITY6)
    replay = Datagram("youbot_b", 5, 5, 0.0, np.full(6, 9.0), IDENTITY6)
    stranger = Datagram("mallory", 1, 1, 0.0, np.zeros(6), IDENTITY6)
    mine = Datagram("youbot_a", 1, 1, 0.0, np.zeros(6), IDENTITY6)
    a.receive([new, old, replay, stranger, mine], 0.0)
    assert a.latest["youbot_b"] is new
    # the overtaken one is not the latest, but fills its cycle in the fusion's history; the
    # replay of a held cycle is dropped
    assert a.dropped == {"foreign": 1, "own": 1, "stale": 1} and a.reordered == 1
    assert a.history["youbot_b"] == {5: new, 4: old}
    late = Datagram("youbot_b", 3, 3, 0.0, np.zeros(6), IDENTITY6)
    a.history_length = 2  # full: an overtaken cycle older than every held one is not kept
    a.receive([late], 0.0)
    assert a.dropped["stale"] == 2 and 3 not in a.history["youbot_b"]


def test_silence_is_measured_on_the_receivers_clock_from_arrival():
    """A peer whose datagrams arrive late but regularly never times out; silence counts from
    the last arrival (or from reset when nothing ever arrived)."""
    agents, ch, _, _, obs = setup(2, timeout=0.05, channel_kw={"delay": 0.2, "cycle": DT})
    outs = [cycle(agents, ch, obs, k * DT) for k in range(5)]
    assert not agents[0].stopped and agents[0].record.waiting_for == ("youbot_b",)
    for k in range(5, 20):
        cycle(agents, ch, obs, k * DT)
    # nothing arrived within 0.05 s of the reset: the agent stopped before the first datagram
    assert agents[0].stopped and agents[0].record.timed_out == ("youbot_b",)
    assert all(np.array_equal(y, np.zeros(8)) for y in outs[-1])
    agents, ch, _, _, obs = setup(2, timeout=0.05, channel_kw={"delay": 0.04, "cycle": DT})
    for k in range(60):
        cycle(agents, ch, obs, k * DT)
    assert not agents[0].stopped and agents[0].record.cooperating


def test_act_without_send_solves_phase_one_itself():
    agents, ch, Js, _, obs = setup(2)
    for ag in agents:
        ch.send(ag.send(obs, 0.0), 0.0)
    ref = [ag.act(obs, ch.receive(ag.name, 0.0), 0.0) for ag in agents]
    agents2, ch2, _, _, _ = setup(2)
    sent = [ag.send(obs, 0.0) for ag in agents2]
    y = agents2[0].act(obs.copy(), sent[1:], 0.0)  # another observation object: re-solved
    np.testing.assert_allclose(y, ref[0], atol=1e-12)


def test_bad_construction_raises():
    tpik = LinearTPIK(np.eye(6, 8), np.zeros(6))
    with pytest.raises(ValueError, match="name"):
        CooperativeAgent("c", ["a", "b"], tpik, IX)
    with pytest.raises(ValueError, match="leader"):
        CooperativeAgent("a", ["a", "b"], tpik, IX, weighting="leader", leader="z")
    with pytest.raises(ValueError, match="mu0"):
        ControllerConfig(mu0=0.0)
    with pytest.raises(ValueError, match="weighting"):
        CooperativeAgent("a", ["a", "b"], tpik, IX, weighting="best")
    with pytest.raises(ValueError, match="obs_index lacks"):
        CooperativeAgent("a", ["a", "b"], tpik, {"q": slice(0, 5)})
    with pytest.raises(ValueError, match="team"):
        CooperativeAgent("a", ["a"], tpik, IX)
    agent = CooperativeAgent("a", ["a", "b"], tpik, IX)
    with pytest.raises(ValueError, match="observation"):
        agent.send(np.zeros(LAYOUT.size + 1), 0.0)
    with pytest.raises(ValueError, match="observation of a contains NaN"):
        agent.send(np.full(LAYOUT.size, np.nan), 0.0)


# ---------------------------------------------------------------------------------------------
# ScriptedPolicy on the environment
# ---------------------------------------------------------------------------------------------
import coop_env  # noqa: E402
from controllers import ScriptedPolicy  # noqa: E402
from controllers.cooperation import make_agent  # noqa: E402


@pytest.mark.parametrize("spec", ["tpik", "noncoop", "centralized"])
def test_a_bad_observation_names_its_agent_and_leaves_the_policy_usable(spec):
    """A NaN in one robot's observation: the error says whose (it said "observation" only),
    and the next good cycle commands what a policy that never saw the bad one commands."""
    def fresh():
        env = coop_env.parallel_env("obstacle", n_agents=3)
        obs, _ = env.reset(seed=0)
        pol = ScriptedPolicy(env, spec, seed=0)
        pol.reset(obs, seed=0)
        return env, obs, pol

    env, obs, pol = fresh()
    bad = {k: v.copy() for k, v in obs.items()}
    bad["youbot_c"][0] = np.nan
    with pytest.raises(ValueError, match="observation of youbot_c contains NaN or inf"):
        pol.act(bad)
    with pytest.raises(ValueError, match="observation of youbot_c"):
        pol.reset(bad)
    got = pol.act(obs)
    env2, obs2, pol2 = fresh()
    want = pol2.act(obs2)
    assert all(np.array_equal(got[a], want[a]) for a in want)
    env.close()
    env2.close()


def run(env, policy, cycles, seed=0, on_cycle=None):
    obs, _ = env.reset(seed=seed)
    policy.reset(obs, seed=seed)
    out = []
    for k in range(cycles):
        if on_cycle is not None:
            on_cycle(k, policy)
        act = policy.act(obs)
        obs, _, term, trunc, infos = env.step(act)
        out.append((act, policy.diagnostics, infos))
        if any(term.values()) or any(trunc.values()):
            break
    return out


@pytest.fixture(scope="module")
def obstacle_env():
    # the reference's raw start step (reference_accel=None): the tests below are about it
    return coop_env.parallel_env("obstacle", max_cycles=3000, reference_accel=None)


def test_policy_names_and_correction_validated(obstacle_env):
    with pytest.raises(ValueError, match="unknown policy"):
        ScriptedPolicy(obstacle_env, "best")
    with pytest.raises(ValueError, match="leader"):
        ScriptedPolicy(obstacle_env, "leader-youbot_z")
    for kw, match in [({"channel_delay": None}, "channel_delay: must be a number, got None"),
                      ({"channel_loss": "lots"}, "channel_loss: must be a number"),
                      ({"channel_jitter": -1.0}, "channel_jitter: must be finite and >= 0"),
                      ({"channel_timeout": "abc"}, "channel_timeout: must be a number"),
                      ({"channel_timeout": 0.0}, "channel_timeout: must be > 0")]:
        for policy in ("tpik", "noncoop"):
            with pytest.raises(ValueError, match=match):
                ScriptedPolicy(obstacle_env, policy, **kw)
    p = ScriptedPolicy(obstacle_env, "tpik")
    with pytest.raises(ValueError, match="correction"):
        p.set_mu_correction([0.0])
    with pytest.raises(ValueError, match="unknown agents"):
        p.set_mu_correction({"youbot_z": 1.0})
    with pytest.raises(ValueError, match="finite"):
        p.set_mu_correction([np.nan, 0.0])
    obs, _ = obstacle_env.reset(seed=0)
    p.reset(obs)
    with pytest.raises(ValueError, match="youbot_b"):
        p.act({"youbot_a": obs["youbot_a"]})


@pytest.mark.parametrize("policy", ["tpik", "noncoop", "centralized"])
def test_an_env_without_obstacle_rows_is_refused_at_construction(policy):
    # the env takes max_obstacles=0 (a learner of its own needs no rows); the scripted
    # controllers' obstacle-avoidance level cannot be empty
    env = coop_env.parallel_env("teleop", max_obstacles=0)
    with pytest.raises(ValueError, match=r"max_obstacles >= 1.*got 0"):
        ScriptedPolicy(env, policy)
    with pytest.raises(ValueError, match=r"max_obstacles >= 1"):
        make_agent("youbot_a", env.possible_agents, env.obs_index, "tpik")


def test_diagnostics_shapes_and_agreement(obstacle_env):
    p = ScriptedPolicy(obstacle_env, "tpik")
    steps = run(obstacle_env, p, 30)
    act, d, _ = steps[-1]
    assert set(act) == set(p.agents) and all(a.shape == (8,) for a in act.values())
    assert d.xdot_noncoop.shape == (2, 6) and d.tool_twist_cmd.shape == (2, 6)
    assert d.cooperating.all() and np.isclose(d.time, 29 * 0.01)
    # obstacle scenario start: the position loop asks for +x at v_max; both agents agree
    v_max = obstacle_env.unwrapped.reference.v_max
    np.testing.assert_allclose(d.xdot_coop[0], v_max, atol=2e-3)
    # after the bases' start-up transient the commanded tool twists agree (eq. 7)
    assert max(s[1].tool_velocity_mismatch for s in steps[25:]) < 5e-3
    # eq. 19 weights
    np.testing.assert_allclose(d.mu, p.mu0 + d.error_norm)


def test_correction_shifts_the_fusion_toward_the_boosted_agent():
    env = coop_env.parallel_env("teleop", max_cycles=400)
    base = run(env, ScriptedPolicy(env, "tpik"), 300)
    p = ScriptedPolicy(env, "tpik")
    p.set_mu_correction({"youbot_a": 3.0})
    boosted = run(env, p, 300)
    k = int(np.argmax([s[1].error_norm[1] - s[1].error_norm[0] for s in base]))
    d0, d1 = base[k][1], boosted[k][1]
    assert d0.error_norm[1] > d0.error_norm[0] + 0.01  # b in trouble at that cycle
    # with a's weight x e^3 the fused velocity moves toward a's own velocity
    dist = [np.linalg.norm(d.xdot_coop - d.xdot_noncoop[0]) for d in (d0, d1)]
    assert dist[1] < 0.5 * dist[0]
    assert np.isclose(d1.mu[0], (p.mu0 + d1.error_norm[0]) * np.exp(3.0))


def test_timeout_safe_stop_on_the_env(obstacle_env):
    """b's packets stop arriving at cycle 20: after the time-out every agent stops
    cooperating and commands exactly zero (safe stop), and stays stopped."""
    p = ScriptedPolicy(obstacle_env, "tpik", channel_timeout=0.1)

    def cut(k, policy):
        if k == 20:
            policy.channel.set_loss(1.0, sender="youbot_b")

    steps = run(obstacle_env, p, 60, on_cycle=cut)
    coop_flags = np.array([s[1].cooperating for s in steps])
    assert coop_flags[:20].all()
    first_stop = int(np.argmax(~coop_flags.all(axis=1)))
    assert 28 <= first_stop <= 33  # 0.1 s of silence + one cycle
    assert not coop_flags[first_stop + 2:].any()
    for act, _, _ in steps[first_stop + 2:]:
        for a in act.values():
            np.testing.assert_array_equal(a, np.zeros(8))


def test_lossy_channel_still_cooperates():
    env = coop_env.parallel_env("obstacle", max_cycles=200)
    p = ScriptedPolicy(env, "tpik", channel_loss=0.3, channel_delay=0.02, channel_jitter=0.01,
                       seed=3)
    steps = run(env, p, 200)
    assert steps[-1][1].cooperating.all()
    stats = p.channel.stats("youbot_a", "youbot_b")
    assert 0.2 < stats.lost / stats.sent < 0.4
    # the agents work from stale packets: their commands drift apart a little, but far less
    # than the object speed
    assert np.median([s[1].tool_velocity_mismatch for s in steps[10:]]) < 0.03


@pytest.mark.parametrize("policy", ["centralized", "noncoop", "leader-youbot_b", "equal"])
def test_reference_policies_run_three_agents(policy):
    env = coop_env.parallel_env("obstacle", n_agents=3, max_cycles=80)
    p = ScriptedPolicy(env, policy)
    steps = run(env, p, 80)
    d = steps[-1][1]
    assert d.xdot_noncoop.shape == (3, 6) and np.all(np.isfinite(d.xdot_coop))
    if policy == "centralized":  # G ydot = 0 in both TPIKs: the commanded tool twists agree
        assert max(s[1].tool_velocity_mismatch for s in steps) < 1e-9
        np.testing.assert_allclose(d.xdot_coop, d.tool_twist_cmd[0])
    if policy == "leader-youbot_b":
        np.testing.assert_allclose(d.mu, [0.0, 1.0, 0.0])


def _compression(infos, obs, agents, idx):
    """Mean compressive force along the grasp lines [N]: each gripper's force on the object
    projected on the unit vector from its grasp point toward the object centre."""
    parser = ObservationParser(idx)
    c = 0.0
    for a in agents:
        view = parser.parse(obs[a])
        u = view.object_pos - view.grasp_point()
        u /= np.linalg.norm(u)
        c += float(np.asarray(infos[a]["grasp_wrench"][:3]) @ u)
    return c / len(agents)


@pytest.mark.parametrize("n_agents", [2, 3])
def test_eq20_squeeze_and_stretch_change_the_measured_internal_force(n_agents):
    """eq. 20 with xw_i toward the object centre (sent in the packets): squeezing raises the
    compressive internal force along the grasp lines measured by the welds, stretching lowers
    it, compared with the same episode without requests."""
    prof = [(1.0, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))]
    env = coop_env.parallel_env("teleop", profile=prof, n_agents=n_agents, max_cycles=100)
    idx = env.unwrapped.obs_index
    result = {}
    for squeeze in (0.0, 0.02, -0.02):
        p = ScriptedPolicy(env, "tpik", squeeze=squeeze)
        obs, _ = env.reset(seed=0)
        p.reset(obs, seed=0)
        comp = []
        for _ in range(60):
            obs, _, _, _, infos = env.step(p.act(obs))
            comp.append(_compression(infos, obs, p.agents, idx))
        result[squeeze] = np.mean(comp[30:])
        if squeeze:  # every agent sends its request (eq. 20 needs all of them)
            sent = [ag.send(obs[ag.name], 0.0) for ag in p.cooperative_agents]
            assert all(np.isclose(np.linalg.norm(d.wrench_request[:3]), abs(squeeze))
                       for d in sent)
    assert result[0.02] > result[0.0] + 2.0
    assert result[-0.02] < result[0.0] - 2.0



def test_joint_hold_counters_the_servo_sag():
    """With a zero reference the velocity-servoed arms let the object sink; the optional joint
    hold (hold_gain > 0) closes that loop. The diagnostics keep the kinematic layer's command."""
    prof = [(3.0, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))]
    env = coop_env.parallel_env("teleop", profile=prof, max_cycles=300)
    idx = env.unwrapped.obs_index["object_pos"]
    sink = {}
    for gain in (0.0, 2.0):
        p = ScriptedPolicy(env, "tpik", hold_gain=gain)
        obs, _ = env.reset(seed=0)
        p.reset(obs)
        z = []
        for _ in range(300):
            act = p.act(obs)
            obs, *_ = env.step(act)
            z.append(obs["youbot_a"][idx][2])
        sink[gain] = z[100] - z[-1]  # drop over the last 2 s
        ag = p.cooperative_agents[0]
        if gain:
            assert not np.allclose(act["youbot_a"], ag.record.command)
    assert sink[0.0] > 0.004
    assert sink[2.0] < 0.7 * sink[0.0]
    with pytest.raises(ValueError, match="hold_gain"):
        ScriptedPolicy(env, "tpik", hold_gain=-1.0)


def test_arm_agreement_makes_the_commanded_tool_twists_agree_while_bases_lag():
    """Start-up of the obstacle scenario: the reference steps to 0.25 m/s while both bases
    rest. Each arm is solved against its base's measured velocity (Algorithm 1); without the
    agreement each arm's best effort differs (a 5-joint arm cannot move its tool sideways
    without yawing it), with it every agent tracks the same twist, exactly feasible for every
    arm, and the commanded twists differ only by TPIK 2's regularization."""
    env = coop_env.parallel_env("obstacle", max_cycles=40, reference_accel=None)
    off = run(env, ScriptedPolicy(env, "tpik", arm_agreement=False), 40)
    base_vel = env.unwrapped.obs_index["base_vel"]
    p = ScriptedPolicy(env, "tpik")  # arm agreement is the default
    assert p.config.arm_agreement
    obs, _ = env.reset(seed=0)
    p.reset(obs, seed=0)
    on = []
    for _ in range(40):
        act = p.act(obs)
        d = p.diagnostics
        xa = [ag.record.xdot_arm for ag in p.cooperative_agents]
        np.testing.assert_array_equal(xa[0], xa[1])  # the same twist in every agent
        residual = 0.0
        for ag, t, o in zip(p.cooperative_agents, p.tpiks, obs.values(), strict=True):
            J = ag.record.tool_jacobian
            N, c = coop.arm_motion_constraint(J, o[base_vel])
            np.testing.assert_allclose(N @ xa[0], c, atol=1e-9)  # feasible for this arm
            y = np.concatenate([t.coordination.ydot2[:5], t.state.base_velocity])
            residual += np.linalg.norm(J @ y - xa[0])  # TPIK 2's shortfall
        assert d.tool_velocity_mismatch <= residual + 1e-12
        on.append(d.tool_velocity_mismatch)
        obs, *_ = env.step(act)
    mm_off = max(s[1].tool_velocity_mismatch for s in off)
    assert mm_off > 0.15  # the start-up transient of the paper's Algorithm 2
    assert max(on) < 0.25 * mm_off


def test_without_the_arm_agreement_no_arm_constraint_travels():
    env = coop_env.parallel_env("obstacle", max_cycles=10)
    obs, _ = env.reset(seed=0)
    for flag in (False, True):
        p = ScriptedPolicy(env, "tpik", arm_agreement=flag)
        p.reset(obs, seed=0)
        sent = [ag.send(obs[ag.name], 0.0) for ag in p.cooperative_agents]
        assert all((d.arm_constraint is not None) == flag for d in sent)


def test_a_serializing_channel_changes_nothing():
    """Datagrams through their byte layout (what a socket carries) give the same trajectory."""
    env = coop_env.parallel_env("obstacle", max_cycles=60)
    a = run(env, ScriptedPolicy(env, "tpik"), 60)
    b = run(env, ScriptedPolicy(env, "tpik", serialize=True), 60)
    for (ya, _, _), (yb, _, _) in zip(a, b, strict=True):
        for k in ya:
            np.testing.assert_array_equal(ya[k], yb[k])


def test_shared_damping_makes_every_arm_produce_the_same_twist():
    """Each arm's own regularized solve damps its weak direction (and lets lower levels use
    it): the arms then command different tool twists and the object is squeezed. With the
    damping shared through the arm agreement, the commanded twists agree (docs/cooperation.md,
    'Shared damping'); three robots on the tray, where it matters most."""
    from controllers.cooperation import ControllerConfig

    env = coop_env.parallel_env("obstacle", n_agents=3)
    worst = {}
    # the profile's setting: without the manipulability task's release limit (under shared
    # damping that activation reaches 1, and holding it there for seconds undoes part of the
    # agreement: docs/cooperation.md, 'Shared damping')
    no_release = {"manipulability": {"release_rate": None}}
    for shared, release in ((False, True), (True, False), (True, True)):
        cfg = ControllerConfig(shared_damping=shared,
                               task_params={} if release else no_release)
        policy = ScriptedPolicy(env, config=cfg)
        steps = run(env, policy, 300)
        worst[shared, release] = np.median([d.tool_velocity_mismatch for _, d, _ in steps[50:]])
        forces = [max(i[a]["internal_force"] for a in i) for _, _, i in steps]
        assert all(np.isfinite(forces))
    # measured: 0.0115 m/s against 2.6e-4 (what is left is where a base lags more than its arm
    # can make up, and the least-squares residual of the constraints); with the release limit
    # 1.4e-3
    assert worst[True, False] < 0.1 * worst[False, True], worst
    assert worst[True, False] < worst[True, True] < 0.2 * worst[False, True], worst


@pytest.mark.parametrize("lead", [0.0, 0.5])
def test_base_lead_is_the_base_velocity_the_arm_compensates(lead):
    """``base_lead``: the arm constraint (and TPIK 2) use ``v + lead (v1_prev - v)``, the base
    catching up with the set-point the agent sent in the previous cycle; 0 is Algorithm 1's
    measured velocity."""
    from controllers.cooperation import ControllerConfig

    env = coop_env.parallel_env("obstacle")
    policy = ScriptedPolicy(env, config=ControllerConfig(base_lead=lead))
    obs, _ = env.reset(seed=0)
    policy.reset(obs, seed=0)
    prev = {a: np.zeros(8) for a in env.possible_agents}
    checked = 0
    for k in range(60):
        act = policy.act(obs)
        for ag in policy.cooperative_agents:
            rec = ag.record
            dg = ag.history[ag.name][max(ag.history[ag.name])]
            v = rec.view.base_vel
            N, c = dg.arm_constraint
            want = N @ (rec.tool_jacobian[:, 5:] @ (v + lead * (prev[ag.name][5:] - v)))
            if k > 10 and np.linalg.norm(prev[ag.name][5:] - v) > 1e-4:  # a base that lags
                np.testing.assert_allclose(c, want, atol=1e-12)
                checked += 1
        prev = {a: np.array(u) for a, u in act.items()}
        obs, *_ = env.step(act)
    assert checked > 50
    with pytest.raises(ValueError, match="base_lead"):
        ControllerConfig(base_lead=1.5)


def test_teams_beyond_the_measured_sizes_get_a_warning_and_still_run():
    """Four robots are the largest team the stress grid measures; five run, with a warning that
    says so (their grasp is squeezed hard: 57 N on the default obstacle scene)."""
    import warnings

    from controllers.cooperation.policies import MEASURED_TEAM_SIZES

    assert max(MEASURED_TEAM_SIZES) == 4
    env = coop_env.parallel_env("teleop", n_agents=4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ScriptedPolicy(env)
    env = coop_env.parallel_env("teleop", n_agents=5)
    with pytest.warns(UserWarning, match="5 agents.*measured for 2-4 robots"):
        policy = ScriptedPolicy(env)
    obs, _ = env.reset(seed=0)
    policy.reset(obs, seed=0)
    obs, *_ = env.step(policy.act(obs))
    assert set(obs) == set(env.possible_agents)


def test_safety_weight_boosts_the_weight_of_the_agent_at_the_obstacle(obstacle_env):
    """ControllerConfig.safety_weight = k: each agent sends k times its own obstacle activation
    as the log-correction of its weight, so every agent fuses with mu_i exp(k a_i); with k = 0
    (the default) the weights stay eq. 19's mu0 + e_i while the obstacle task is active."""
    from controllers.cooperation import ControllerConfig

    for k in (3.0, 0.0):
        policy = ScriptedPolicy(obstacle_env, "tpik", config=ControllerConfig(safety_weight=k))
        seen = []

        def check(cycle, policy, k=k, seen=seen):
            recs = [ag.record for ag in policy.cooperative_agents]
            if cycle == 0 or recs[0] is None or recs[0].step is None:
                return
            a = np.array([float(t.activations()[1]) for t in policy.tpiks])  # last cycle's
            step = recs[0].step
            np.testing.assert_allclose(step.mu / (policy.config.mu0 + step.error_norm),
                                       np.exp(k * a), rtol=1e-9)
            np.testing.assert_array_equal(step.mu, recs[1].step.mu)  # the same in both agents
            seen.append(a.max())

        run(obstacle_env, policy, 700, on_cycle=check)
        assert max(seen) > 0.5  # youbot_b's obstacle task was active: a boost to check
    for bad in (-1.0, float("nan"), float("inf"), True, "3"):
        with pytest.raises(ValueError, match="safety_weight"):
            ControllerConfig(safety_weight=bad)
