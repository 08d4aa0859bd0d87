"""MP4 video of an episode, through the environment's ``rgb_array`` renderer.

Rendering on the CPU (Mesa, ``MUJOCO_GL=egl``) is the cost: on the shared 2-core development
box a 480 x 360 frame takes 0.07-0.2 s with MuJoCo's shadows and about 0.07 s without (the
shadow pass dominates under load; the frame size matters little below 640 x 480). The
defaults, :data:`DEFAULT_FPS` = 10 frames per simulated second at 480 x 360 with shadows and
reflections off (``fast=True``), keep the video of a 40 s episode at about half a minute.
The frames are streamed to ``ffmpeg`` (imageio-ffmpeg, H.264) as they come, so memory stays
flat however long the episode.

Usage::

    env = coop_env.parallel_env("obstacle", render_mode="rgb_array",
                                width=VIDEO_WIDTH, height=VIDEO_HEIGHT)
    obs, _ = env.reset(seed=0)
    with VideoRecorder(env, "out/demo/obstacle.mp4") as video:
        video.capture()                    # the initial state
        while env.agents:
            obs, *_ = env.step(policy.act(obs))
            video.capture()                # every control cycle; keeps 1 in control_hz / fps
    env.close()                            # after the recorder (it renders a last frame)
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["DEFAULT_FPS", "VIDEO_HEIGHT", "VIDEO_WIDTH", "VideoRecorder"]

#: Frames per simulated second of the default video (the video plays in real time).
DEFAULT_FPS = 10
#: Default frame size for video envs (even numbers: H.264's 4:2:0 chroma needs them).
VIDEO_WIDTH, VIDEO_HEIGHT = 480, 360


class VideoRecorder:
    """Record every ``control_hz / fps``-th control cycle of ``env`` into an MP4 at ``path``.

    Args:
        env: the ParallelEnv (or a wrapper; ``env.unwrapped`` is used), created with
            ``render_mode="rgb_array"``; its ``width`` and ``height`` constructor arguments set
            the frame size.
        path: the ``.mp4`` to write (parent folders are created).
        fps: frames per simulated second; must divide into the control rate in whole cycles
            (``control_hz / fps`` is rounded to the nearest integer >= 1, and the video's frame
            rate is set so that it plays in real time).
        width, height: the frame size expected; ``None`` takes the env's. A value that differs
            from the env's raises (the env's renderer has a fixed size: create the env with
            ``width=``, ``height=``).
        fast: turn off shadows and reflections in the env's ``rgb_array`` renderer (about 3x
            faster on the CPU; the robots, object and obstacles look the same otherwise).

    Raises:
        ValueError: env not in ``rgb_array`` mode, odd or mismatched frame size, ``fps`` <= 0,
            or ``path`` not ending in ``.mp4``.
    """

    def __init__(self, env, path, *, fps: float = DEFAULT_FPS, width: int | None = None,
                 height: int | None = None, fast: bool = True) -> None:
        base = getattr(env, "unwrapped", env)
        if getattr(base, "render_mode", None) != "rgb_array":
            raise ValueError("VideoRecorder needs an env created with render_mode='rgb_array', "
                             f"got render_mode={getattr(base, 'render_mode', None)!r}")
        if not np.isfinite(fps) or fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        env_w, env_h = int(base.width), int(base.height)
        for name, want, have in (("width", width, env_w), ("height", height, env_h)):
            if want is not None and int(want) != have:
                raise ValueError(f"{name}={want} differs from the env's {name}={have}: create "
                                 f"the env with {name}={want}")
        if env_w % 2 or env_h % 2:
            raise ValueError(f"frame size must be even for H.264, got {env_w} x {env_h}")
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise ValueError(f"path must end in .mp4, got {str(path)!r}")
        self.env = env
        self.width, self.height = env_w, env_h
        control_hz = float(base.control_hz)
        #: control cycles between two recorded frames
        self.every = max(1, int(round(control_hz / float(fps))))
        #: the video's frame rate: real-time playback of one frame per ``every`` cycles
        self.fps = control_hz / self.every
        self.frames = 0
        self._calls = 0
        self._last_recorded = False
        self._writer = None
        self._fast = bool(fast)
        self._configured = False

    def _configure_renderer(self) -> None:
        """Shadows/reflections off in the env's renderer (created by its first render())."""
        import mujoco

        renderer = getattr(getattr(self.env, "unwrapped", self.env), "_renderer", None)
        scene = getattr(renderer, "scene", None)
        if scene is not None:
            scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._configured = True

    def _open(self):
        import imageio.v2 as imageio

        self.path.parent.mkdir(parents=True, exist_ok=True)
        # macro_block_size=2: keep the exact (even) size instead of rescaling to 16-multiples
        return imageio.get_writer(self.path, format="FFMPEG", mode="I", fps=self.fps,
                                  codec="libx264", quality=7, macro_block_size=2,
                                  ffmpeg_log_level="error")

    def _record(self) -> None:
        frame = self.env.render()
        if self._fast and not self._configured:
            self._configure_renderer()
            frame = self.env.render()
        if frame is None or np.shape(frame) != (self.height, self.width, 3):
            raise ValueError(f"env.render() returned shape {np.shape(frame)}, expected "
                             f"({self.height}, {self.width}, 3)")
        if self._writer is None:
            self._writer = self._open()
        self._writer.append_data(np.ascontiguousarray(frame, dtype=np.uint8))
        self.frames += 1

    def capture(self) -> bool:
        """Call once per control cycle (and once after reset); records 1 call in ``every``.

        Returns whether a frame was recorded.
        """
        if self._writer is False:
            raise ValueError(f"VideoRecorder for {self.path} is closed")
        record = self._calls % self.every == 0
        self._calls += 1
        if record:
            self._record()
        self._last_recorded = record
        return record

    def close(self, *, final_frame: bool = True) -> Path | None:
        """Finish the MP4 (idempotent); returns its path, or ``None`` if no frame was recorded.

        ``final_frame``: record the env's current state if the last :meth:`capture` skipped it,
        so that the video ends on the episode's last state (call before ``env.close()``).
        """
        if self._writer is False:
            return self.path if self.frames else None
        if final_frame and self._calls and not self._last_recorded:
            self._record()
        if self._writer is not None:
            self._writer.close()
        self._writer = False
        return self.path if self.frames else None

    def __enter__(self) -> VideoRecorder:
        return self

    def __exit__(self, *exc) -> None:
        # on an exception the env may be unusable: do not render a final frame then
        self.close(final_frame=exc[0] is None)


def headless_gl() -> None:
    """Select EGL for MuJoCo's offscreen rendering unless the user chose a GL backend."""
    os.environ.setdefault("MUJOCO_GL", "egl")
