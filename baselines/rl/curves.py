"""Learning curves of ``coop-env train`` runs, from their TensorBoard scalars.

::

    python -m baselines.rl.curves runs/mu_correction_obstacle/sac_s0 --out curve.png

Plots, against the environment steps, the training episodes' mean return
(``rollout/ep_rew_mean``, SB3's running mean over the last 100 episodes), the periodic
evaluation's mean return and success rate on the eval split (``eval/mean_reward``,
``eval/success_rate``), and the SAC entropy coefficient and critic loss when present. Several
run directories give one line each.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

PANELS = (("rollout/ep_rew_mean", "training return (mean of last 100 episodes)"),
          ("eval/mean_reward", "evaluation return (eval split)"),
          ("eval/success_rate", "evaluation success rate"),
          ("train/ent_coef", "SAC entropy coefficient"),
          ("train/critic_loss", "critic loss"))


def read_scalars(run: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``tag -> (steps, values)`` of every scalar in ``run/tb`` (all event files, by step)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    folder = Path(run) / "tb"
    if not folder.is_dir():
        raise ValueError(f"run: no TensorBoard folder {folder}")
    out: dict[str, dict[int, float]] = {}
    for f in sorted(folder.rglob("events.out.tfevents.*")):
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            d = out.setdefault(tag, {})
            for ev in acc.Scalars(tag):
                d[int(ev.step)] = float(ev.value)
    return {t: (np.array(sorted(d)), np.array([d[k] for k in sorted(d)])) for t, d in out.items()}


def plot_runs(runs: Sequence[str | Path], out: str | Path, labels: Sequence[str] | None = None,
              title: str | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(labels) if labels else [Path(r).name for r in runs]
    if len(labels) != len(runs):
        raise ValueError(f"labels: {len(labels)} given ({labels}) for {len(runs)} runs; one "
                         "label per run (--labels is comma-separated)")
    data = [read_scalars(r) for r in runs]
    panels = [(t, name) for t, name in PANELS if any(t in d for d in data)]
    if not panels:
        raise ValueError(f"runs: none of {[t for t, _ in PANELS]} was logged")
    fig, axes = plt.subplots(len(panels), 1, figsize=(6.4, 1.9 * len(panels)), sharex=True,
                             squeeze=False)
    for ax, (tag, name) in zip(axes[:, 0], panels, strict=True):
        for d, lab in zip(data, labels, strict=True):
            if tag in d:
                x, y = d[tag]
                ax.plot(x, y, marker="o" if tag.startswith("eval/") else None, ms=3, lw=1.2,
                        label=lab)
        ax.set_ylabel(name, fontsize=7)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    axes[-1, 0].set_xlabel("environment steps (agent-steps for PettingZoo envs)", fontsize=8)
    if len(runs) > 1:
        axes[0, 0].legend(fontsize=7)
    if title:
        axes[0, 0].set_title(title, fontsize=9)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m baselines.rl.curves", description=__doc__
                                .split("\n")[0])
    p.add_argument("runs", nargs="+", help="run directories of coop-env train")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--labels", default=None, help="comma-separated labels, one per run")
    p.add_argument("--title", default=None)
    args = p.parse_args(argv)
    labels = args.labels.split(",") if args.labels else None
    print(f"wrote {plot_runs(args.runs, args.out, labels, args.title)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
