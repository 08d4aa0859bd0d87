"""A stand-in team for the decentralized agent's tests (tests/test_policy.py, test_faults.py,
test_fusion.py): CooperativeAgents over an injected linear kinematic layer (:class:`LinearTPIK`),
a Channel between them, one constant observation, and ``cycle`` for one control cycle of the
team. A module of its own, not conftest.py: it imports the control layer, which every test run
would then load, and conftest's helpers import theirs only when called."""

from __future__ import annotations

import numpy as np

from controllers.cooperation import Channel, ControllerConfig, CooperativeAgent
from controllers.cooperation.monitor import FaultDetection
from coop_env.layout import transport_layout

DT = 0.01
LAYOUT = transport_layout(0)
IX = LAYOUT.slices


class LinearTPIK:
    """A stand-in kinematic layer: its Am solution tracks xdot_ref + bias exactly (J ydot =
    xdot_ref + bias) and its Ac solution tracks the given twist."""

    class _State:
        mu = 0.01

    def __init__(self, J, bias):
        self.J, self.bias, self.Jp = J, bias, np.linalg.pinv(J)
        self.state = self._State()
        self.tool_jacobian = J

    def reset(self):
        pass

    def observe(self, view):
        self.view = view

    def solve_am(self):
        return self.Jp @ (self.view.xdot_ref + self.bias)

    def solve_ac(self, xtilde, xtilde_arm=None):
        return self.Jp @ xtilde

    def activations(self):
        return 0.0, 0.0, 0.0

    def joint_limit_margin(self):
        return 1.0

    def joints_at_limit(self, q):
        return np.zeros(5, dtype=bool)


def make_team(names, Js, biases, **kw):
    """One CooperativeAgent per name over ``LinearTPIK(J, bias)``; ``mu0``, ``timeout`` and
    ``stop_ramp`` in ``kw`` set the config, the rest goes to each agent."""
    # the stand-in layer is fed one constant observation: the fault monitor would (rightly)
    # call that a frozen sensor, so it is off here (tests/test_faults.py tests it)
    config = ControllerConfig(mu0=kw.pop("mu0", 0.1), arm_agreement=False,
                              timeout=kw.pop("timeout", 0.2),
                              stop_ramp=kw.pop("stop_ramp", 0.0),
                              fault_detection=FaultDetection(enabled=False))
    return [CooperativeAgent(name, names, LinearTPIK(J, b), IX, config=config, **kw)
            for name, J, b in zip(names, Js, biases, strict=True)]


def cycle(agents, channel, obs, now):
    """One control cycle at time ``now``: every agent sends, then acts on what it received;
    the agents' joint velocity commands."""
    for a in agents:
        channel.send(a.send(obs, now), now)
    return [a.act(obs, channel.receive(a.name, now), now) for a in agents]


def setup(n=2, channel_kw=None, **kw):
    """``n`` agents (``make_team``, ``kw``) with seeded random Jacobians and biases, a Channel
    (``channel_kw``) and the constant observation: ``(agents, channel, Js, biases, obs)``."""
    g = np.random.default_rng(0)
    names = [f"youbot_{c}" for c in "abcd"[:n]]
    ch = Channel(names, **(channel_kw or {}))
    Js = [g.standard_normal((6, 8)) for _ in range(n)]
    biases = [0.05 * g.standard_normal(6) for _ in range(n)]
    obs = np.zeros(LAYOUT.size)
    obs[IX["object_quat"]] = obs[IX["grasp_quat"]] = [1.0, 0.0, 0.0, 0.0]
    obs[IX["xdot_ref"]] = [0.1, 0.0, 0.0, 0.0, 0.0, 0.05]
    return make_team(names, Js, biases, **kw), ch, Js, biases, obs
