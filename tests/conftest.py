"""Shared test set-up: headless OpenGL for the rendering tests.

``MUJOCO_GL=egl`` is set before anything imports mujoco. Tests that render are marked with
``needs_gl``: they skip on a developer machine without an OpenGL context, but under CI
(``CI`` set, as ``.ci/run`` runs) a missing context is an error, so headless rendering can never
silently go untested.
"""

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


def gl_available() -> bool:
    try:
        import mujoco

        r = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8)
        r.close()
        return True
    except Exception:  # no GL context on this machine
        return False


if not gl_available() and os.environ.get("CI"):
    raise RuntimeError("CI: no OpenGL context for the rendering tests (MUJOCO_GL="
                       f"{os.environ.get('MUJOCO_GL')!r}); install EGL (libegl1) or set MUJOCO_GL")

needs_gl = pytest.mark.skipif(not gl_available(), reason="no OpenGL context (set MUJOCO_GL)")


def import_or_skip(name: str, extra: str):
    """Import an optional client library: skip without it on a developer machine, but under CI
    (``CI`` set) a missing one is an error, so its integration test never silently goes
    unrun. Which step installs what: ``.ci/run``."""
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError as exc:
        if os.environ.get("CI"):
            raise RuntimeError(f"CI: {name} is not installed (pip install -e '.[{extra}]')") \
                from exc
        pytest.skip(f"{name} not installed (pip install -e '.[{extra}]')")
