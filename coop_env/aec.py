"""The AEC form of this project's parallel envs: PettingZoo's ``parallel_to_aec`` with each
agent's action checked at that agent's own step.

PettingZoo's wrapper stores every action until the last agent of the cycle acts, and only then
steps the parallel env. A bad action (NaN, wrong shape) of an earlier agent was therefore refused
at the last agent's step, naming the earlier agent, and stayed stored: every later step raised
the same error, and only ``reset`` got the env going again. Here it is refused at its own
agent's step, nothing is stored, and that agent may act again.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

__all__ = ["CheckedParallelToAEC", "to_aec"]


class CheckedParallelToAEC(parallel_to_aec_wrapper):
    """``parallel_to_aec_wrapper`` calling the parallel env's ``check_action(agent, action)``
    (the ValueError its ``step`` would raise) before storing a live agent's action."""

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if not (self.terminations[agent] or self.truncations[agent]):
            self.env.check_action(agent, action)
        super().step(action)


def to_aec(parallel_env, *, order_enforcing: bool = True):
    """``parallel_env`` in AEC form (PettingZoo's order-enforcing wrapper outside, as
    ``pettingzoo.utils.parallel_to_aec`` has it, unless ``order_enforcing`` is False)."""
    aec = CheckedParallelToAEC(parallel_env)
    return OrderEnforcingWrapper(aec) if order_enforcing else aec
