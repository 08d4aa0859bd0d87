"""Activation functions of the task-priority layer (paper eq. 2 and eq. 4; ``docs/tpik.md``,
section 2).

Every activation is built from one raised-cosine step, continuous with a continuous first
derivative, so that tasks enter and leave the hierarchy without velocity jumps:

- :func:`dec_bell` goes from 1 (x <= x0) to 0 (x >= x1);
- :func:`inc_bell` is ``1 - dec_bell``.

Inequality objectives (eq. 2) use them over a band of width ``delta`` just inside the limit;
the reference target of such a task is the inner edge of the band (``x_min + delta`` or
``x_max - delta``). The final activation of a task is ``a = a_i(x) * a_p(p)`` (eq. 4), where
``a_p`` is the action-transition factor of section 2.7 (:func:`action_transition`).

All functions accept scalars or arrays and return ``float`` for scalar input, otherwise a float64
array of the broadcast shape; they check their inputs. :func:`dec_bell_scalar` and
:func:`inc_bell_scalar` are the unchecked scalar forms for the per-cycle code (the same formula;
a test compares them).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "dec_bell",
    "inc_bell",
    "keep_above",
    "keep_below",
    "keep_inside",
    "action_transition",
    "dec_bell_scalar",
    "inc_bell_scalar",
]


def _finite(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def _out(arr: np.ndarray):
    return float(arr) if arr.ndim == 0 else arr


def dec_bell(x, x0: float, x1: float):
    """Decreasing raised-cosine bell (eq. 2): 1 for x <= x0, 0 for x >= x1,
    ``0.5 * (1 + cos(pi * (x - x0) / (x1 - x0)))`` in between. Requires ``x1 > x0``."""
    xa = _finite(x, "x")
    x0 = float(_finite(x0, "x0"))
    x1 = float(_finite(x1, "x1"))
    if not x1 > x0:
        raise ValueError(f"dec_bell needs x1 > x0, got x0={x0}, x1={x1}")
    # clip the phase to [0, 1] so the cosine formula covers both flat parts too
    phase = np.clip((xa - x0) / (x1 - x0), 0.0, 1.0)
    return _out(0.5 * (1.0 + np.cos(math.pi * phase)))


def inc_bell(x, x0: float, x1: float):
    """Increasing raised-cosine bell (eq. 2): 0 for x <= x0, 1 for x >= x1
    (``1 - dec_bell(x; x0, x1)``). Requires ``x1 > x0``."""
    xa = _finite(x, "x")
    x0 = float(_finite(x0, "x0"))
    x1 = float(_finite(x1, "x1"))
    if not x1 > x0:
        raise ValueError(f"inc_bell needs x1 > x0, got x0={x0}, x1={x1}")
    phase = np.clip((xa - x0) / (x1 - x0), 0.0, 1.0)
    return _out(0.5 * (1.0 - np.cos(math.pi * phase)))


def _positive(delta, name: str = "delta") -> float:
    d = float(_finite(delta, name))
    if not d > 0.0:
        raise ValueError(f"{name} must be > 0, got {delta!r}")
    return d


def keep_above(x, x_min: float, delta: float):
    """Activation of "keep x above x_min" (eq. 2): ``dec_bell(x; x_min, x_min + delta)``.

    Fully active at or below the limit, inactive once ``x >= x_min + delta``; the task's
    reference target is ``x_min + delta``."""
    d = _positive(delta)
    return dec_bell(x, x_min, float(x_min) + d)


def keep_below(x, x_max: float, delta: float):
    """Activation of "keep x below x_max" (eq. 2): ``inc_bell(x; x_max - delta, x_max)``.

    Fully active at or above the limit, inactive once ``x <= x_max - delta``; the task's
    reference target is ``x_max - delta``."""
    d = _positive(delta)
    return inc_bell(x, float(x_max) - d, x_max)


def keep_inside(x, x_min, x_max, delta):
    """Activation of a two-sided limit ``x_min <= x <= x_max`` (eq. 2): the sum of
    :func:`keep_above` and :func:`keep_below`. The two bands must not overlap
    (``x_min + delta <= x_max - delta``, elementwise), so the sum never exceeds 1.
    ``x_min``, ``x_max`` and ``delta`` may be arrays broadcast against ``x`` (e.g. one band per
    joint)."""
    xa = _finite(x, "x")
    lo = _finite(x_min, "x_min")
    hi = _finite(x_max, "x_max")
    d = _finite(delta, "delta")
    if np.any(d <= 0.0):
        raise ValueError(f"delta must be > 0, got {delta!r}")
    if np.any(lo + d > hi - d):
        raise ValueError(
            f"two-sided bands overlap: need x_min + delta <= x_max - delta, got "
            f"x_min={x_min!r}, x_max={x_max!r}, delta={delta!r}"
        )
    below = np.clip((xa - lo) / d, 0.0, 1.0)  # phase of the lower band
    above = np.clip((xa - (hi - d)) / d, 0.0, 1.0)  # phase of the upper band
    a = 0.5 * (1.0 + np.cos(math.pi * below)) + 0.5 * (1.0 - np.cos(math.pi * above))
    return _out(a)


def action_transition(in_previous: bool, in_current: bool, elapsed, duration: float):
    """Action-transition factor ``a_p`` of a level (paper section 2.7, ``docs/tpik.md`` section 6).

    When the action changes at ``t0``, with ``elapsed = t - t0``:

    - a level in both the previous and the current action keeps ``a_p = 1``;
    - an appearing level (only in the current one) gets ``inc_bell(elapsed; 0, duration)``;
    - a disappearing level (only in the previous one) gets ``dec_bell(elapsed; 0, duration)``;
    - a level in neither gets 0.

    ``elapsed`` below 0 counts as 0 (the transition has not started)."""
    t = _finite(elapsed, "elapsed")
    T = _positive(duration, "duration")
    if in_previous and in_current:
        return _out(np.ones_like(t))
    if in_current:
        return inc_bell(t, 0.0, T)
    if in_previous:
        return dec_bell(t, 0.0, T)
    return _out(np.zeros_like(t))


def dec_bell_scalar(x: float, x0: float, x1: float) -> float:
    """Unchecked scalar :func:`dec_bell` (eq. 2) for the per-cycle code; needs ``x1 > x0``."""
    if x <= x0:
        return 1.0
    if x >= x1:
        return 0.0
    return 0.5 * (1.0 + math.cos(math.pi * (x - x0) / (x1 - x0)))


def inc_bell_scalar(x: float, x0: float, x1: float) -> float:
    """Unchecked scalar :func:`inc_bell` = ``1 - dec_bell`` (eq. 2)."""
    return 1.0 - dec_bell_scalar(x, x0, x1)
