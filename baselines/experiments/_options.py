"""Options the experiment commands share (``coop-env evaluate``, ``coop-env policies``,
``coop-env compare``): one definition of a flag that means the same in each, and of reading it.

Each command keeps its own help words where they differ, so its ``--help`` stays as it was.
"""

from __future__ import annotations

import argparse

from baselines._cli import UserError
from baselines.experiments.episode import load_named_config

__all__ = ["CONFIG_HELP", "add_config_option", "add_episode_options", "load_controller_config"]

CONFIG_HELP = ("controller parameters: a JSON file (controllers.cooperation.load_config) or a "
               "profile name (tuned, smooth, shared_damping, shared_damping_ft: "
               "baselines.experiments.episode.PROFILES)")


def add_episode_options(p: argparse.ArgumentParser, *, episodes_help: str, seed_help: str,
                        randomize_help: str) -> None:
    """``--episodes`` (default 1), ``--seed`` (default 0), ``--randomize`` and ``--n-agents``
    (default 2), in this order: which episodes a command plays, with how many robots."""
    p.add_argument("--episodes", type=int, default=1, help=episodes_help)
    p.add_argument("--seed", type=int, default=0, help=seed_help)
    p.add_argument("--randomize", action="store_true", help=randomize_help)
    p.add_argument("--n-agents", type=int, default=2, help="robots (>= 2)")


def add_config_option(p: argparse.ArgumentParser, help: str = CONFIG_HELP) -> None:
    """``--config FILE`` (default: none, the controller's own parameters); read it with
    :func:`load_controller_config`."""
    p.add_argument("--config", default=None, metavar="FILE", help=help)


def load_controller_config(name: str):
    """The ``ControllerConfig`` of a ``--config`` value (a profile name of
    :data:`baselines.experiments.episode.PROFILES` or a JSON file). A file it cannot use
    raises UserError, which the command's ``one_line_errors`` turns into its one-line error and
    exit status 2 (what each command printed itself before)."""
    try:
        return load_named_config(name)
    except ValueError as exc:
        raise UserError(str(exc)) from None
