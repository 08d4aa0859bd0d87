"""What every ``coop-env`` subcommand shares: one-line errors, help with defaults, output
paths, the optional extras a command needs.

A user mistake (a bad flag, an out-of-range number, an unknown policy, a missing file, a
missing optional extra, no usable OpenGL) ends a command with one line on stderr,
``coop-env COMMAND: error: ...``, and exit status 2; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["EXTRAS", "ArgumentParser", "UserError", "check_ranges", "error_line", "output_path",
           "positive"]

#: import name of an optional dependency -> the extra of ``pyproject.toml`` that installs it
EXTRAS = {"torch": "rl", "stable_baselines3": "rl", "tensorboard": "rl", "optuna": "tune",
          "supersuit": "integration", "torchrl": "integration", "tensordict": "integration",
          "moviepy": "video", "ray": "ray"}


class UserError(Exception):
    """A mistake in what the user asked for; its message is the one line to print."""


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the module docstrings' layout and adds ``(default: X)`` to an option's help once,
    when it has a default worth saying and its help does not say it already."""

    def _get_help_string(self, action):
        text = action.help or ""
        d = action.default
        if "%(default)" in text or "default" in text or d is None or d is False \
                or d is argparse.SUPPRESS or d == [] or not text:
            return text
        if action.option_strings and action.nargs != 0:
            return f"{text} (default: %(default)s)"
        return text


class ArgumentParser(argparse.ArgumentParser):
    """``argparse`` with one-line errors and the formatter above."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def error_line(prog: str, exc: BaseException) -> str | None:
    """The one line a user mistake raised as ``exc`` deserves, or None for a bug."""
    if isinstance(exc, UserError):
        return f"{prog}: error: {exc}"
    if isinstance(exc, ModuleNotFoundError):
        top = (exc.name or "").split(".")[0]
        if top in EXTRAS:
            return (f"{prog}: error: this needs {top}, from the [{EXTRAS[top]}] extra: "
                    f"pip install -e \".[{EXTRAS[top]}]\"")
        return None
    text = str(exc)
    gl = ("OpenGL", "EGL", "OSMesa", "osmesa", "GLFW", "glfw", "gladLoadGL", "MUJOCO_GL")
    if type(exc).__module__.startswith("OpenGL") or (
            isinstance(exc, ImportError | RuntimeError | AttributeError | OSError)
            and any(g in text for g in gl)):
        import os

        # the failed GL context's destructor would print more tracebacks at exit
        sys.unraisablehook = lambda unraisable: None
        first = text.splitlines()[0][:160] if text else type(exc).__name__
        return (f"{prog}: error: rendering with MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r} "
                f"failed ({first}); headless machines need MUJOCO_GL=egl (or osmesa with the "
                f"OSMesa library installed)")
    if type(exc).__name__ == "NoDisplayError":
        return f"{prog}: error: {text}"
    if isinstance(exc, ValueError | FileNotFoundError | NotADirectoryError | PermissionError):
        return f"{prog}: error: {text}"
    return None


def output_path(path: str | Path, prog: str, *, directory: bool = False) -> Path:
    """``path`` for writing: a missing parent folder (or the folder itself, ``directory``) is
    created, and the command says so on stderr."""
    p = Path(path)
    folder = p if directory else p.parent
    if not folder.exists():
        folder.mkdir(parents=True, exist_ok=True)
        print(f"{prog}: created directory {folder}", file=sys.stderr)
    elif not folder.is_dir():
        raise UserError(f"{folder} exists and is not a directory")
    return p


def positive(flag: str, value, *, allow_zero: bool = False) -> None:
    """UserError naming ``flag`` unless ``value`` is > 0 (>= 0 with ``allow_zero``)."""
    ok = value >= 0 if allow_zero else value > 0
    if not ok:
        raise UserError(f"{flag} must be {'>= 0' if allow_zero else '> 0'}, got {value}")


def check_ranges(args, ranges: dict[str, tuple[float | None, float | None, bool]]) -> None:
    """UserError naming the flag of the first parsed value outside its range. ``ranges``:
    attribute -> (low, high, low is exclusive); None bounds are open; None values (flag not
    given) are skipped. The flag is the attribute with dashes (``max_cycles``:
    ``--max-cycles``)."""
    for attr, (low, high, open_low) in ranges.items():
        value = getattr(args, attr, None)
        if value is None:
            continue
        flag = "--" + attr.replace("_", "-")
        for v in value if isinstance(value, list | tuple) else (value,):
            bad = (low is not None and (v <= low if open_low else v < low)) or \
                (high is not None and v > high)
            if bad or v != v:  # NaN too
                lo = "" if low is None else (f"> {low:g}" if open_low else f">= {low:g}")
                hi = "" if high is None else f"<= {high:g}"
                raise UserError(f"{flag} must be {' and '.join(x for x in (lo, hi) if x)}, "
                                f"got {v:g}")


def one_line_errors(prog: str):
    """Decorator of a subcommand's ``main``: a user mistake it raises (:func:`error_line`)
    becomes one line on stderr and exit status 2, called from ``coop-env`` or directly."""
    import functools

    def wrap(main):
        @functools.wraps(main)
        def run(*args, **kwargs):
            try:
                return main(*args, **kwargs)
            except Exception as exc:
                line = error_line(prog, exc)
                if line is None:
                    raise
                print(line, file=sys.stderr)
                return 2
        return run
    return wrap
