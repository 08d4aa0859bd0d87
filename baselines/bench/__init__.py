"""``coop-env bench {env,tpik,policy,learn}``: speed benchmarks that print figures.

Each benchmark lives in its own module (``bench_env``, ``bench_tpik``, ``bench_policy``,
``bench_learn``) with a ``main(argv) -> int``; this module only dispatches.
"""

from __future__ import annotations

import importlib
import os
import sys

#: thread pools that must be single-threaded before numpy/numba load them (one-core figures)
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
               "NUMBA_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")


def single_thread() -> None:
    """Set every thread-pool size to 1; call before numpy is imported."""
    for var in THREAD_VARS:
        os.environ[var] = "1"


def pin_one_core() -> str:
    """Pin this process to one CPU where the OS allows it; returns what was done, for printing."""
    if not hasattr(os, "sched_setaffinity"):
        return "not pinned (no sched_setaffinity)"
    core = max(os.sched_getaffinity(0))
    try:
        os.sched_setaffinity(0, {core})
    except OSError as exc:  # containers may forbid it
        return f"not pinned ({exc})"
    return f"pinned to core {core}"

BENCHMARKS = {
    "env": ("baselines.bench.env", "control cycles/s of the parallel env vs raw mj_step"),
    "tpik": ("baselines.bench.tpik", "median time of one TPIK solve and one coordinated cycle"),
    "policy": ("baselines.bench.policy", "cooperative policy + env: cycles/s and real-time factor"),
    "learn": ("baselines.bench.learn", "learning env (mu correction): agent-steps/s vs the plain "
              "cycle"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] not in BENCHMARKS and argv[0] not in ("-h", "--help"):
        print(f"coop-env bench: error: unknown benchmark {argv[0]!r}; choose one of "
              f"{', '.join(BENCHMARKS)} (see coop-env bench --help)", file=sys.stderr)
        return 2
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: coop-env bench {" + ",".join(BENCHMARKS) + "} [options]")
        for name, (_, doc) in BENCHMARKS.items():
            print(f"  {name:<8} {doc}")
        return 0 if argv else 2
    module = importlib.import_module(BENCHMARKS[argv[0]][0])
    return int(module.main(argv[1:]) or 0)
