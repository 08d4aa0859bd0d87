"""``python -m baselines.rl.curves``: the scalars it plots are the ones the run logged."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("tensorboard")
from torch.utils.tensorboard import SummaryWriter  # noqa: E402

from baselines.rl.curves import main, plot_runs, read_scalars  # noqa: E402


def _run(folder, rewards):
    # two event files, as a resumed run leaves them: the reader merges them by step
    half = len(rewards) // 2
    for i, part in enumerate((rewards[:half], rewards[half:])):
        w = SummaryWriter(str(folder / "tb" / f"SAC_{i + 1}"))
        for step, r in part:
            w.add_scalar("rollout/ep_rew_mean", r, step)
        w.close()
    return folder


def test_the_scalars_read_back_are_those_written(tmp_path):
    rewards = [(1000 * k, float(k) ** 0.5) for k in range(1, 9)]
    run = _run(tmp_path / "run", rewards)
    steps, values = read_scalars(run)["rollout/ep_rew_mean"]
    assert steps.tolist() == [s for s, _ in rewards]
    np.testing.assert_allclose(values, [r for _, r in rewards], rtol=1e-6)
    out = plot_runs([run, run], tmp_path / "c.png", labels=["a", "b"])
    assert out.stat().st_size > 1000


def test_labels_must_match_the_runs(tmp_path):
    with pytest.raises(ValueError, match="one label per run"):
        plot_runs([tmp_path / "a", tmp_path / "b"], tmp_path / "c.png", labels=["x"])
    with pytest.raises(ValueError, match="no TensorBoard folder"):
        main([str(tmp_path / "missing"), "--out", str(tmp_path / "c.png")])
