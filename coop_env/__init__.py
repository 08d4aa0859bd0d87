"""Cooperative mobile manipulation: N KUKA YouBots carrying one object (MuJoCo + PettingZoo).

``import coop_env`` registers (string entry points: nothing heavy is imported here):

- PettingZoo: ``coop_env/CoopTransport-Teleop-v0``, ``coop_env/CoopTransport-Obstacle-v0``
  (``pettingzoo.make("parallel", id, ...)`` or ``pettingzoo.make("aec", id, ...)``),
  ``coop_env/MuCorrection-Teleop-v0``, ``coop_env/MuCorrection-Obstacle-v0`` (each agent
  learning its own mu correction, :mod:`baselines.rl.mu_correction`);
- Gymnasium: ``coop_env/CoopTransportCentral-Teleop-v0``,
  ``coop_env/CoopTransportCentral-Obstacle-v0`` (centralized single-agent view),
  ``coop_env/MuResidual-Teleop-v0``, ``coop_env/MuResidual-Obstacle-v0`` (residual learning
  of the mu weights, :mod:`baselines.rl.residual`).

Every env takes ``obs_dtype`` (``"float32"`` or ``"float64"``), copies by pickle, cloudpickle
and deepcopy (the copy continues bitwise like the original), and raises :class:`NoDisplayError`
for ``render_mode="human"`` without a display instead of ending the process
(``docs/architecture.md``, "Copies, dtypes, rendering").
"""

from __future__ import annotations

import gymnasium
import pettingzoo

from coop_env._display import NoDisplayError, human_render_available

__all__ = ["NoDisplayError", "env", "human_render_available", "parallel_env", "raw_env"]


def parallel_env(scenario: str = "obstacle", **kwargs):
    """The PettingZoo ``ParallelEnv`` (:class:`coop_env.env.CoopTransportEnv`)."""
    from coop_env.transport_env import CoopTransportEnv

    return CoopTransportEnv(scenario, **kwargs)


def raw_env(scenario: str = "obstacle", **kwargs):
    """AEC form without PettingZoo's order-enforcing wrapper (for wrapper authors)."""
    from coop_env.aec import to_aec

    return to_aec(parallel_env(scenario, **kwargs), order_enforcing=False)


def env(scenario: str = "obstacle", **kwargs):
    """AEC form, as ``pettingzoo.utils.parallel_to_aec`` makes it (order enforcing), each
    agent's action checked at its own step (:mod:`coop_env.aec`)."""
    from coop_env.aec import to_aec

    return to_aec(parallel_env(scenario, **kwargs))


def _register_pettingzoo(pid: str, parallel_entry: str, aec_entry: str, kwargs: dict) -> None:
    """Both PettingZoo registries; skipped where the id is there already (a reload of this
    module, as for the Gymnasium ids), instead of PettingZoo's "Overriding" warning."""
    from pettingzoo.env_registry.registration import aec_registry, parallel_registry

    for kind, entry, registry in (("parallel", parallel_entry, parallel_registry),
                                  ("aec", aec_entry, aec_registry)):
        if pid not in registry:
            pettingzoo.register(kind, pid, entry_point=entry, kwargs=dict(kwargs))


for _name in ("Teleop", "Obstacle"):
    # the scenario as a spec kwarg (like every other id here): make(..., scenario=...) overrides it
    _pid = f"coop_env/CoopTransport-{_name}-v0"
    _register_pettingzoo(_pid, "coop_env:parallel_env", "coop_env:env",
                         {"scenario": _name.lower()})
    _gid = f"coop_env/CoopTransportCentral-{_name}-v0"
    if _gid not in gymnasium.registry:
        gymnasium.register(_gid, entry_point="coop_env.central:CentralTransportEnv",
                           kwargs={"scenario": _name.lower()})
    _rid = f"coop_env/MuResidual-{_name}-v0"  # residual mu learning (baselines.rl.residual)
    if _rid not in gymnasium.registry:
        gymnasium.register(_rid, entry_point="baselines.rl.residual:MuResidualEnv",
                           kwargs={"scenario": _name.lower()})
    _mid = f"coop_env/MuCorrection-{_name}-v0"  # decentralized mu (baselines.rl.mu_correction)
    _register_pettingzoo(_mid, "baselines.rl.mu_correction:parallel_env",
                         "baselines.rl.mu_correction:aec_env", {"scenario": _name.lower()})
del _name, _pid, _gid, _rid, _mid
if "coop_env/YouBotReach-v0" not in gymnasium.registry:
    gymnasium.register("coop_env/YouBotReach-v0", entry_point="coop_env.reach:YouBotReachEnv")
