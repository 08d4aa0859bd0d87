"""``coop-env launch``: the agents as separate processes over real UDP (issue 13).

- :mod:`~baselines.launch.launcher`: the command (``main``), which starts and watches the
  processes, drives the fault drill and writes the JSON and trace.
- :mod:`~baselines.launch.simulator`: the simulator process (the MuJoCo environment and
  :class:`~baselines.launch.simulator.RemoteTeam`, the agent processes as one policy).
- :mod:`~baselines.launch.agent`: one agent process (the control code behind its sockets).
- :mod:`~baselines.launch.proxy`: the impairment proxy (loss, delay, jitter on real sockets).
- :mod:`~baselines.launch.protocol`: the simulator link's frames.
- :mod:`~baselines.launch.config`: the launch configuration, keys, fault specs.

The agents' exchange itself is :class:`controllers.cooperation.UdpEndpoint`
(:mod:`controllers.cooperation.wire`), the module a real robot would use.
"""

from __future__ import annotations

__all__ = ["main"]


def main(argv=None) -> int:
    """``coop-env launch`` (:func:`baselines.launch.launcher.main`)."""
    from baselines.launch.launcher import main as _main

    return _main(argv)
