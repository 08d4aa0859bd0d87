"""Is there a display for ``render_mode="human"``? Asked without ever risking the interpreter.

MuJoCo's passive viewer (``mujoco.viewer.launch_passive``) initializes GLFW; without a usable
display that fails inside native code, which prints ``ERROR: could not initialize GLFW`` and
ends the whole Python process: no exception can be caught, so PettingZoo's ``render_test`` and
Gymnasium's ``check_env`` would kill the interpreter that runs them. The environments therefore
ask :func:`human_render_problem` first and raise :class:`NoDisplayError` (a ``RuntimeError``)
with the reason instead.

The answer is found in two steps: on Linux (and the BSDs) without ``DISPLAY`` and without
``WAYLAND_DISPLAY`` there is no display, and nothing else is tried; otherwise GLFW is
initialized once in a child process (where a failure ends only the child), and the answer is
kept for the life of this process.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys

__all__ = ["NoDisplayError", "display_missing", "human_render_available",
           "fit_offscreen", "frame_size", "human_render_problem", "offscreen_renderer",
           "render_fps", "render_modes_here", "require_human_render"]

_PROBE = ("import sys, warnings; warnings.simplefilter('ignore'); import glfw; "
          "glfw.set_error_callback(lambda code, text: print(text.decode(errors='replace'), "
          "file=sys.stderr)); ok = glfw.init(); glfw.terminate(); sys.exit(0 if ok else 3)")
_PROBE_TIMEOUT_S = 20.0


class NoDisplayError(RuntimeError):
    """``render_mode="human"`` was asked for on a machine without a usable display, or
    off-screen rendering could not create an OpenGL context (``MUJOCO_GL`` unset or wrong)."""


def _needs_display_variable() -> bool:
    # X11 / Wayland platforms; macOS and Windows always have a window system for GLFW
    return sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd"))


@functools.lru_cache(maxsize=1)
def _probe_glfw() -> str | None:
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                             timeout=_PROBE_TIMEOUT_S, check=False)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"could not test GLFW in a child process ({exc})"
    if res.returncode == 0:
        return None
    tail = (res.stderr or res.stdout).strip().splitlines()
    detail = f": {tail[-1]}" if tail else ""
    return f"GLFW could not be initialized (exit code {res.returncode}{detail})"


def display_missing() -> bool:
    """The cheap test, no child process: an X11/Wayland platform with neither variable set."""
    return _needs_display_variable() and not (os.environ.get("DISPLAY")
                                              or os.environ.get("WAYLAND_DISPLAY"))


def human_render_problem() -> str | None:
    """Why ``render_mode="human"`` cannot open a window here, or None when it can."""
    if display_missing():
        return "neither DISPLAY nor WAYLAND_DISPLAY is set"
    return _probe_glfw()


def render_modes_here(modes: list[str]) -> list[str]:
    """``modes`` without ``"human"`` when :func:`display_missing` (an instance's metadata: what
    checkers that loop over the declared modes can render on this machine)."""
    return [m for m in modes if not (m == "human" and display_missing())]


def render_fps(control_hz: float, cycles_per_step: int = 1) -> float | int:
    """An instance's ``metadata["render_fps"]``: one frame per ``step`` of ``cycles_per_step``
    control cycles at ``control_hz``, so that a video of its frames (Gymnasium's
    ``RecordVideo``) plays in simulated time (an int when whole)."""
    fps = float(control_hz) / int(cycles_per_step)
    return int(fps) if fps.is_integer() else fps


def frame_size(width, height) -> tuple[int, int]:
    """``(width, height)`` of the rendered frames as ints >= 1 (whole numbers accepted);
    ValueError otherwise, at construction rather than at the first render."""
    out = []
    for name, v in (("width", width), ("height", height)):
        try:
            n = int(v)
            ok = n == v and n >= 1 and not isinstance(v, bool)
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            raise ValueError(f"{name} must be a positive int (pixels), got {v!r}")
        out.append(n)
    return out[0], out[1]


def fit_offscreen(model, width: int, height: int) -> None:
    """Grow ``model``'s offscreen framebuffer (``vis.global_.offwidth``/``offheight``) to hold
    a ``width`` x ``height`` frame: ``mujoco.Renderer`` refuses a frame larger than the model's
    buffer and asks for an XML change these generated models do not offer. Visual only."""
    g = model.vis.global_
    g.offwidth = max(int(g.offwidth), int(width))
    g.offheight = max(int(g.offheight), int(height))


def offscreen_renderer(model, height: int, width: int):
    """``mujoco.Renderer(model, height, width)``; where no OpenGL platform could be loaded
    (a headless machine with ``MUJOCO_GL`` unset, or set to one it lacks), a
    :class:`NoDisplayError` that says what to set, in place of MuJoCo's ``FatalError`` about
    ``mjr_makeContext``."""
    import mujoco

    try:
        renderer = mujoco.Renderer(model, height, width)
    except mujoco.FatalError as exc:
        if "GL" not in str(exc):  # not the missing context: MuJoCo's own message
            raise
        raise NoDisplayError(
            f"off-screen rendering could not create an OpenGL context (MUJOCO_GL="
            f"{os.environ.get('MUJOCO_GL', '<unset>')}): on a machine without a display, start "
            f"Python with MUJOCO_GL=egl (or MUJOCO_GL=osmesa) in its environment; MuJoCo reads "
            f"it when it is first imported ({exc})") from exc
    return renderer


def human_render_available() -> bool:
    """True when ``render_mode="human"`` can open MuJoCo's viewer on this machine."""
    return human_render_problem() is None


def require_human_render() -> None:
    """Raise :class:`NoDisplayError` (one line, with the reason) when there is no display."""
    problem = human_render_problem()
    if problem is not None:
        raise NoDisplayError(
            f"render_mode='human' needs a display, and this machine has none usable ({problem}); "
            f"use render_mode='rgb_array' (with MUJOCO_GL=egl off-screen) or run under a "
            f"display (e.g. xvfb-run)")
