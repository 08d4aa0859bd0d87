"""What every ``coop-env`` subcommand shares: one-line errors, help with defaults, output
paths, the optional extras a command needs.

A user mistake (a bad flag, an out-of-range number, an unknown policy, a missing file, a
missing optional extra, no usable OpenGL, an output path that cannot be written) ends a
command with one line on stderr, ``coop-env COMMAND: error: ...``, and exit status 2; a
traceback means a bug. Output paths are checked (:func:`check_outputs`) before any episode
runs.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

__all__ = ["EXTRAS", "ArgumentParser", "UserError", "check_outputs", "check_ranges",
           "error_line", "json_object", "output_path", "output_problem", "positive"]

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


def json_object(text: str) -> dict:
    """``type=`` of an option that takes a JSON object (``--env-kwargs``): anything else is a
    usage error naming the option, not a traceback where the value is first used."""
    import json

    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not valid JSON: {exc}") from exc
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {text!r}")
    return value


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
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError):  # a file where a folder must go
            raise UserError(f"{folder}: a file stands in its path, cannot create the "
                            "directory") from None
        print(f"{prog}: created directory {folder}", file=sys.stderr)
    elif not folder.is_dir():
        raise UserError(f"{folder} exists and is not a directory")
    return p


def output_problem(path: str | Path, *, directory: bool = False) -> str | None:
    """Why ``path`` cannot be written (a file, or with ``directory`` a folder, whose missing
    folders :func:`output_path` would create), or None; creates nothing."""
    p = Path(path)
    if directory:
        if p.exists() and not p.is_dir():
            return f"{p} exists and is not a directory"
    elif p.is_dir():
        return f"{p} is a directory, not a file"
    folder = p if directory else p.parent
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"{p}: {existing} is a file, not a directory"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"{p}: cannot write in {existing} (permission denied)"
    return None


def check_outputs(files: dict[str, str | Path | None] | None = None,
                  dirs: dict[str, str | Path | None] | None = None, *,
                  error: type[Exception] = UserError) -> None:
    """``error`` (UserError, or the command's own usage error) naming the flag of the first
    output path that cannot be written: ``files`` and ``dirs`` map a flag to its value (None:
    not given). Called before any episode runs, so that a mistyped path does not cost the run
    it was to hold."""
    for paths, directory in ((files or {}, False), (dirs or {}, True)):
        for flag, path in paths.items():
            if path is None:
                continue
            why = output_problem(path, directory=directory)
            if why is not None:
                raise error(f"{flag}: {why}")


def positive(flag: str, value, *, allow_zero: bool = False) -> None:
    """UserError naming ``flag`` unless ``value`` is > 0 (>= 0 with ``allow_zero``)."""
    ok = value >= 0 if allow_zero else value > 0
    if not ok:
        raise UserError(f"{flag} must be {'>= 0' if allow_zero else '> 0'}, got {value}")


def check_ranges(args, ranges: dict[str, tuple[float | None, float | None, bool]], *,
                 error: type[Exception] = UserError) -> None:
    """``error`` (UserError, or the command's own usage error, as in :func:`check_outputs`)
    naming the flag of the first parsed value outside its range. ``ranges``: attribute ->
    (low, high, low is exclusive); None bounds are open; None values (flag not given) are
    skipped. The flag is the attribute with dashes (``max_cycles``: ``--max-cycles``)."""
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
                raise error(f"{flag} must be {' and '.join(x for x in (lo, hi) if x)}, "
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


def progress(iterable=None, *, total: int | None = None, desc: str = "", unit: str = "it",
             leave: bool = True):
    """A progress display for long work: tqdm on a terminal; in a log (stderr not a terminal)
    one plain line per completed unit (at most one every few seconds), so that bars never run
    into the results printed after them. The rate and the ETA count from the first completed
    unit: the first one often pays the kernels' compilation."""
    if sys.stderr.isatty():
        from tqdm import tqdm

        return tqdm(iterable, total=total, desc=desc, unit=unit, leave=leave, mininterval=0.5,
                    delay=0.5)
    return _LogProgress(iterable, total, desc, unit)


class _LogProgress:
    def __init__(self, iterable, total, desc, unit) -> None:
        self.iterable, self.desc, self.unit = iterable, desc, unit
        self.total = total if total is not None else (len(iterable) if hasattr(
            iterable, "__len__") else None)
        self.n = 0
        self._t0 = self._last = None

    def __iter__(self):
        for item in self.iterable:
            yield item
            self.update(1)

    def update(self, k: int = 1) -> None:
        import time

        now = time.perf_counter()
        if self._t0 is None:
            self._t0 = self._last = now
            self._n0 = self.n + k
        self.n += k
        if now - self._last >= 5.0 or (self.total is not None and self.n >= self.total):
            self._last = now
            done = f"{self.n}/{self.total}" if self.total else str(self.n)
            rate = (self.n - self._n0) / (now - self._t0) if now > self._t0 else 0.0
            eta = ""
            if self.total and rate > 0 and self.n < self.total:
                eta = f", about {(self.total - self.n) / rate:.0f} s left"
            print(f"{self.desc}: {done} {self.unit}{eta}", file=sys.stderr, flush=True)

    def close(self) -> None:
        pass


def announce_compile(prog: str) -> None:
    """Say so when the compiled kernels are not cached yet (the first run compiles them)."""
    import importlib.util

    spec = importlib.util.find_spec("controllers.tpik._kernels.recursion")
    if spec is None or spec.origin is None:
        return
    cache = Path(spec.origin).parent / "__pycache__"
    extra = os.environ.get("NUMBA_CACHE_DIR")
    found = any(cache.glob("recursion.tpik_kernel-*.nbi")) or (
        extra is not None and any(Path(extra).rglob("recursion.tpik_kernel-*.nbi")))
    if not found:
        print(f"{prog}: compiling the numba kernels (first run only, about a minute)",
              file=sys.stderr, flush=True)
