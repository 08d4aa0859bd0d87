"""Small helpers shared by the launch processes (private)."""

from __future__ import annotations

import json
import os
import socket
import sys
from collections.abc import Sequence

import numpy as np

#: thread pools kept at one thread in every child: two cores, several processes
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
               "NUMBA_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")


def percentiles(values: Sequence[float], scale: float = 1.0) -> dict:
    """``n``, ``p50``, ``p90``, ``p99``, ``max`` (times ``scale``), None when empty."""
    v = np.asarray(values, dtype=np.float64) * scale
    if v.size == 0:
        return {"n": 0, "p50": None, "p90": None, "p99": None, "max": None}
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return {"n": int(v.size), "p50": float(p50), "p90": float(p90), "p99": float(p99),
            "max": float(v.max())}


def free_ports(n: int, kind: int = socket.SOCK_DGRAM) -> list[int]:
    """``n`` distinct free loopback ports (all held open until all are picked; another process
    could still take one before it is bound again, which the binding process then reports)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, kind)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def child_env() -> dict:
    """The environment of a child process: unbuffered output, one thread per pool."""
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    for var in THREAD_VARS:
        env[var] = "1"
    return env


def emit(event: str, **fields) -> None:
    """One event line on stdout (the launcher reads them)."""
    sys.stdout.write(json.dumps({"event": event, **fields}) + "\n")
    sys.stdout.flush()


def log(who: str, message: str) -> None:
    """One human-readable line on stderr (the launcher keeps it in the run folder)."""
    sys.stderr.write(f"{who}: {message}\n")
    sys.stderr.flush()


def exit_now(code: int) -> None:
    """End a child process at once: its sockets and files are closed by then, and skipping
    the interpreter's teardown (numba, MuJoCo) saves a noticeable fraction of a second on a
    busy machine, which is how long the launcher would wait for it."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(int(code))
