"""The ``coop-env`` command line.

Each subcommand lives in its own module with a ``main(argv) -> int`` that owns its argument
parser, so that ``coop-env bench env`` never imports torch and ``coop-env train`` is the only
command that needs the ``[rl]`` extra.
"""

from __future__ import annotations

import importlib
import sys

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("baselines.experiments.demo",
             "the paper's obstacle experiment: summary, Fig. 8, video"),
    "evaluate": ("baselines.experiments.evaluate",
                 "evaluate a policy over seeded episodes (JSON, plots)"),
    "policies": ("baselines.experiments.policy_table",
                 "the six scripted policies in one markdown table"),
    "bench": ("baselines.bench", "benchmarks: env | tpik | policy | learn"),
    "train": ("baselines.rl.train", "train: the residual mu-correction with stable-baselines3, "
              "or PPO with Ray RLlib (--engine rllib)"),
    "compare": ("baselines.experiments.compare",
                "paired comparison of policies on held-out seeds"),
    "tune": ("baselines.tune",
             "automatic tuning of the control layer's parameters with Optuna"),
    "stress": ("baselines.experiments.stress",
               "campaign over channel, robot count, base sloppiness and faults; heat maps"),
    "launch": ("baselines.launch",
               "one process per agent over real UDP, a simulator process, fault drills"),
}


#: subcommands that run the compiled kernels (the first run compiles them: said once)
COMPUTING = ("demo", "evaluate", "policies", "bench", "train", "compare", "tune", "stress",
             "launch")


def version() -> str:
    """The installed distribution's version (``pyproject.toml``)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("coop-mobile-manipulation")
    except PackageNotFoundError:  # running from a source tree that is not installed
        from controllers import __version__

        return __version__


def _usage() -> str:
    lines = ["usage: coop-env COMMAND [options]   (coop-env --version)", "", "commands:"]
    lines += [f"  {name:<10} {doc}" for name, (_, doc) in COMMANDS.items()]
    lines += ["", "coop-env COMMAND --help shows the options of one command."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch to a subcommand; a user mistake it raises becomes one line on stderr and exit
    status 2 (:mod:`baselines._cli`)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:  # argparse's convention: a missing command is a usage error
        print(_usage(), file=sys.stderr)
        print("coop-env: error: a COMMAND is required", file=sys.stderr)
        return 2
    if argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if argv[0] in ("-V", "--version"):
        print(f"coop-env {version()}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"coop-env: error: unknown command {name!r}; choose one of "
              f"{', '.join(COMMANDS)} (see coop-env --help)", file=sys.stderr)
        return 2
    from baselines._cli import announce_compile, error_line

    prog = f"coop-env {name}"
    if name in COMPUTING and not any(a in ("-h", "--help") for a in rest):
        announce_compile(prog)
    try:
        module = importlib.import_module(COMMANDS[name][0])
        return int(module.main(rest) or 0)
    except SystemExit as exc:  # argparse: --help, or a bad flag already reported
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a user mistake gets one line; anything else is a bug
        line = error_line(prog, exc)
        if line is None:
            raise
        print(line, file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
