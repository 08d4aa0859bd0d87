"""``ControllerConfig(base_prediction=True)``: each agent's online model of its base's response,
the prediction of the arm constraints' offsets over the fused cycle's age, and what it must
keep: the ideal channel's run unchanged, and one arm twist for every agent of a fused cycle."""

from __future__ import annotations

import numpy as np
import pytest

import coop_env
from controllers import ScriptedPolicy
from controllers.cooperation import ControllerConfig
from controllers.cooperation.base_response import (
    PRIOR_RESPONSE,
    BaseResponseEstimator,
    predict_offset,
)


def first_order_base(L: float, commands: np.ndarray, noise: float, seed: int) -> np.ndarray:
    """Velocities of a base that answers ``v_{k+1} = v_k + L (u_k + w_k - v_k)`` (``w``: the
    command noise, as the environment's ``base_noise``), starting at rest."""
    g = np.random.default_rng(seed)
    v = np.zeros((len(commands) + 1, 3))
    for k, u in enumerate(commands):
        v[k + 1] = v[k] + L * (u + g.normal(0.0, noise, 3) - v[k])
    return v


@pytest.mark.parametrize("L", [0.04, 0.18, 0.5])
def test_the_estimate_finds_a_first_order_bases_response(L):
    g = np.random.default_rng(1)
    # set-points that change every 20 cycles, as a controller's do around an obstacle
    u = np.repeat(g.uniform(-0.5, 0.5, (20, 3)), 20, axis=0)
    v = first_order_base(L, u, 0.01, seed=2)
    est = BaseResponseEstimator()
    for k in range(len(u)):
        est.update(v[k + 1], u[k])  # v_{k+1} answers u_k, sent in the cycle before
    assert est.response == pytest.approx(L, rel=0.1)


def test_the_estimate_stays_at_its_prior_without_excitation_and_falls_to_zero_on_a_stall():
    est = BaseResponseEstimator()
    for _ in range(300):  # at rest, commanded to rest: nothing to learn from
        est.update(np.zeros(3), np.zeros(3))
    assert est.response == PRIOR_RESPONSE
    for _ in range(300):  # commanded, but the base does not move (a stalled base)
        est.update(np.zeros(3), np.array([0.3, 0.0, 0.2]))
    assert 0.0 <= est.response < 0.01
    est.reset()
    assert est.response == PRIOR_RESPONSE


@pytest.mark.parametrize("kwargs,match", [({"prior": 1.5}, "prior"),
                                          ({"prior_weight": 0.0}, "prior_weight"),
                                          ({"forgetting": float("nan")}, "forgetting")])
def test_bad_estimator_settings_are_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BaseResponseEstimator(**kwargs)


def test_the_prediction_is_the_first_order_model_run_forward():
    """The closed form against the model iterated cycle by cycle (the offsets are linear in the
    base velocity: c = B v)."""
    g = np.random.default_rng(4)
    B = g.normal(size=(2, 3))
    v, u = g.normal(size=3), g.normal(size=3)
    L = 0.23
    c = B @ v
    assert predict_offset(c, B @ u, L, 0) is c  # age 0: the sent offset, to the bit
    x = v.copy()
    for age in range(1, 12):
        x = x + L * (u - x)
        np.testing.assert_allclose(predict_offset(c, B @ u, L, age), B @ x, rtol=1e-12,
                                   atol=1e-15)


def run(env, policy, cycles, seed=0):
    obs, _ = env.reset(seed=seed)
    policy.reset(obs, seed=seed)
    out = []
    for _ in range(cycles):
        act = policy.act(obs)
        out.append((act, [ag.record for ag in policy.cooperative_agents]))
        obs, _, term, trunc, _ = env.step(act)
        if any(term.values()) or any(trunc.values()):
            break
    return out


def test_on_an_ideal_channel_the_run_is_the_same_to_the_bit():
    env = coop_env.parallel_env("obstacle", n_agents=3, max_cycles=150)
    runs = [run(env, ScriptedPolicy(env, config=ControllerConfig(base_prediction=on)), 150)
            for on in (False, True)]
    assert len(runs[0]) == len(runs[1]) == 150
    for (a, _), (b, _) in zip(*runs, strict=True):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])


def test_over_a_delayed_link_every_agent_of_a_fused_cycle_agrees_on_the_predicted_twist():
    """Consistency: agents that fuse the same cycle at the same cycle count predict the same
    constraints from the same datagrams, hence agree bitwise on the arm twist; and the twist is
    the agreement over the offsets predicted from that cycle's datagrams (recomputed here from
    the datagrams with the model iterated forward)."""
    from controllers.cooperation import _core

    env = coop_env.parallel_env("obstacle", n_agents=3, max_cycles=300,
                                base_time_constant=0.15)
    policy = ScriptedPolicy(env, config=ControllerConfig(base_prediction=True),
                            channel_delay=0.03, channel_jitter=0.01, channel_loss=0.2, seed=5)
    steps = run(env, policy, 300)
    agents = policy.cooperative_agents
    shared = moved = 0
    for _, recs in steps[20:]:
        cycles = {r.fusion_cycle for r in recs}
        if len(cycles) == 1 and None not in cycles:
            for r in recs[1:]:
                np.testing.assert_array_equal(r.xdot_arm, recs[0].xdot_arm)
            shared += 1
    # the last cycle's twist of one agent, from its fused datagrams
    ag, rec = agents[0], agents[0].record
    own_cycle = max(ag.history[ag.name])
    team = [ag.history[a][rec.fusion_cycle] for a in ag.team]
    arms = []
    for dg in team:
        N, c = dg.arm_constraint
        cu, L = dg.base_response
        x = c.copy()
        for _ in range(own_cycle - dg.cycle):
            x = x + L * (cu - x)
        arms.append((N, x))
        moved += not np.allclose(x, c)
    np.testing.assert_allclose(rec.xdot_arm, _core.agree(rec.step.xtilde, arms), atol=1e-12)
    assert rec.fusion_age > 0 and moved
    assert shared > 30, shared  # measured: 63 of 280 cycles (the others fuse different ones)
    # every agent estimated a response of a sluggish base (tau = 0.15 s: 0.065 per cycle)
    for a in agents:
        assert 0.02 < a.base_model.response < 0.15, a.base_model.response


def test_base_prediction_is_the_default_and_travels_only_with_an_arm_constraint():
    assert ControllerConfig().base_prediction
    cfg = ControllerConfig.from_dict({"base_prediction": False})
    assert not cfg.base_prediction and ControllerConfig.from_dict(cfg.to_dict()) == cfg
    env = coop_env.parallel_env("obstacle", max_cycles=5)
    for agreement in (True, False):
        policy = ScriptedPolicy(env, config=ControllerConfig(arm_agreement=agreement))
        obs, _ = env.reset(seed=0)
        policy.reset(obs, seed=0)
        policy.act(obs)
        for ag in policy.cooperative_agents:
            dg = ag.history[ag.name][max(ag.history[ag.name])]
            assert (dg.base_response is not None) == agreement


def test_the_fusion_step_limit_is_checked_and_read_from_files():
    assert ControllerConfig().fusion_step_limit == (0.0, 0.0)
    cfg = ControllerConfig.from_dict({"fusion_step_limit": [0.01, 0.025]})
    assert cfg.fusion_step_limit == (0.01, 0.025)
    assert ControllerConfig.from_dict(cfg.to_dict()) == cfg
    for bad in ([0.01], [-0.01, 0.0], [float("nan"), 0.0], "fast"):
        with pytest.raises(ValueError, match="fusion_step_limit"):
            ControllerConfig(fusion_step_limit=bad)


def _reference_steps(limit, **channel):
    """Per agent and cycle: (fused cycle's age, linear and angular change of the reference
    its TPIK tracked since its previous cooperating cycle)."""
    env = coop_env.parallel_env("obstacle", n_agents=3, max_cycles=400)
    policy = ScriptedPolicy(env, config=ControllerConfig(fusion_step_limit=limit), seed=5,
                            **channel)
    out, prev = [], {}
    for _, recs in run(env, policy, 400):
        for i, r in enumerate(recs):  # team order
            if not r.cooperating:
                prev.pop(i, None)
                continue
            ref = r.step.references[i]
            if i in prev:
                d = ref - prev[i]
                out.append((r.fusion_age, float(np.linalg.norm(d[:3])),
                            float(np.linalg.norm(d[3:]))))
            prev[i] = ref.copy()
    return out


def test_the_fusion_step_limit_bounds_the_reference_under_delay_and_nothing_else():
    """While the fused cycle is old, each agent's tracked reference moves at most the limit
    per cycle (the consistent fusion's held-then-jumping cycles are what it smooths); on an
    ideal channel the limit never acts, and the run is the unlimited one to the bit."""
    wifi = dict(channel_delay=0.05, channel_jitter=0.01, channel_loss=0.3)
    free = _reference_steps((0.0, 0.0), **wifi)
    limited = _reference_steps((0.01, 0.025), **wifi)
    assert max(lin for age, lin, _ in free if age > 0) > 0.02  # the jumps exist
    for age, lin, ang in limited:
        if age > 0:
            assert lin <= 0.01 + 1e-12 and ang <= 0.025 + 1e-12
    env = coop_env.parallel_env("obstacle", n_agents=3, max_cycles=150)
    a, b = (run(env, ScriptedPolicy(env, config=ControllerConfig(fusion_step_limit=lim)), 150)
            for lim in ((0.0, 0.0), (0.01, 0.025)))
    for (x, _), (y, _) in zip(a, b, strict=True):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
