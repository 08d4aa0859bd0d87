"""MP4 recording through the env's rgb_array renderer (baselines.experiments.video), headless."""

import numpy as np
import pytest
from conftest import needs_gl

import coop_env
from baselines.experiments.video import VideoRecorder


@needs_gl
def test_tiny_clip_decodes_with_expected_frames_and_size(tmp_path):
    import imageio.v2 as imageio

    env = coop_env.parallel_env("obstacle", render_mode="rgb_array", width=160, height=120)
    obs, _ = env.reset(seed=0)
    path = tmp_path / "sub" / "clip.mp4"
    rec = VideoRecorder(env, path, fps=25)  # 100 Hz control: one frame every 4 cycles
    assert rec.every == 4 and rec.fps == 25
    recorded = [rec.capture()]
    zero = {a: np.zeros(8) for a in env.agents}
    for _ in range(9):  # calls 0..9: frames at calls 0, 4, 8
        env.step(zero)
        recorded.append(rec.capture())
    assert sum(recorded) == 3
    # the last call (9) was skipped: close() records the final state -> 4 frames
    assert rec.close() == path
    assert rec.close() == path  # idempotent
    env.close()
    frames = list(imageio.mimread(path, memtest=False))
    assert len(frames) == 4
    assert all(f.shape == (120, 160, 3) for f in frames)
    assert max(float(f.std()) for f in frames) > 5.0  # a rendered scene, not a flat image
    reader = imageio.get_reader(path)
    assert reader.get_meta_data()["fps"] == pytest.approx(25.0)
    reader.close()


@needs_gl
def test_capture_after_close_and_size_mismatch_raise(tmp_path):
    env = coop_env.parallel_env("teleop", render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="width=480"):
        VideoRecorder(env, tmp_path / "a.mp4", width=480)
    rec = VideoRecorder(env, tmp_path / "a.mp4")
    rec.capture()
    rec.close()
    with pytest.raises(ValueError, match="closed"):
        rec.capture()
    env.close()


def test_bad_arguments_raise(tmp_path):
    env = coop_env.parallel_env("teleop")  # no render mode
    with pytest.raises(ValueError, match="rgb_array"):
        VideoRecorder(env, tmp_path / "a.mp4")
    env = coop_env.parallel_env("teleop", render_mode="rgb_array", width=161, height=120)
    with pytest.raises(ValueError, match="even"):
        VideoRecorder(env, tmp_path / "a.mp4")
    env = coop_env.parallel_env("teleop", render_mode="rgb_array", width=160, height=120)
    with pytest.raises(ValueError, match="fps"):
        VideoRecorder(env, tmp_path / "a.mp4", fps=0)
    with pytest.raises(ValueError, match=".mp4"):
        VideoRecorder(env, tmp_path / "a.avi")
