"""Type checks the environments' argument validation shares (private, a leaf: numpy only).

:mod:`coop_env.robot` cannot import :mod:`coop_env.scene` (the scene imports the robot), so the
checks both need live here, below either. ``bool`` is an ``int`` subclass, so
``isinstance(x, int)`` alone let ``True`` through as a count of one or a gain of 1.0, unsaid;
and numpy's ``isfinite`` raised a TypeError naming no argument for a string or None (a JSON
``"100"`` in ``--env-kwargs``). The callers keep their own messages, which name the argument.
"""

from __future__ import annotations

import numpy as np


def is_int(value) -> bool:
    """An int (Python's or numpy's), bool excluded: ``max_cycles=True`` was a one-cycle
    episode, ``n_agents=True`` one robot."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def is_number(value) -> bool:
    """A real number (Python's or numpy's int or float), bool excluded."""
    return isinstance(value, int | float | np.integer | np.floating) and \
        not isinstance(value, bool | np.bool_)


def is_finite_number(value) -> bool:
    """A finite real number, bool excluded: ``is_number`` first, so ``np.isfinite`` never sees
    a string or None."""
    return is_number(value) and bool(np.isfinite(value))
