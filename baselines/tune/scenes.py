"""The hard scene distribution of ``coop-env tune`` and of ``coop-env compare --hard``.

Every scene is drawn from its seed alone: a randomized obstacle layout (the environment's
``randomize=True``), a sluggish noisy base (servo time constant 0.05-0.25 s, command noise
0-0.03: :data:`baselines.rl.residual.DEFAULT_IMPERFECTIONS`) and a lossy delayed channel
(delay 0-50 ms, jitter 0-10 ms, loss 0-30 %), each draw from a generator of its own so the
layout is the environment's. Training scenes use even seeds, held-out scenes odd ones
(:func:`baselines.rl.residual.train_seeds` / ``heldout_seeds``), so tuning never sees a test
scene. The number of robots is a property of the study (``--n-agents``, 2 and 3 by default:
scene k of a study with both uses ``n_agents[k % len(n_agents)]``).
"""

from __future__ import annotations

import numpy as np

from baselines.rl import residual as res

__all__ = ["HARD_CHANNEL", "hard_conditions"]

#: Ranges of the per-scene channel draws (uniform).
HARD_CHANNEL: dict[str, tuple[float, float]] = {
    "channel_delay": (0.0, 0.05),
    "channel_jitter": (0.0, 0.01),
    "channel_loss": (0.0, 0.3),
}


def hard_conditions(seed: int) -> dict[str, float]:
    """The base and channel conditions of scene ``seed`` (deterministic)."""
    out = res.episode_conditions(int(seed), res.DEFAULT_IMPERFECTIONS)
    rng = np.random.default_rng([int(seed), 0xC4A7])
    for k in sorted(HARD_CHANNEL):
        out[k] = float(rng.uniform(*HARD_CHANNEL[k]))
    return out
