"""The impairment proxy: the simulated channel's conditions on real sockets.

::

    python -m baselines.launch.proxy --launch-config RUN/launch.json --loss 0.1 --delay 0.02 \\
        --jitter 0.005 --seed 0          (started by coop-env launch --net-loss/-delay/-jitter)

It binds one UDP port per directed link ``sender -> receiver`` (the launch config's
``routes``: where the sender sends to reach the receiver) and forwards what arrives there to
the receiver's own address, with the model of :class:`controllers.cooperation.Channel`: each
packet is lost with probability ``loss`` and otherwise delivered ``delay + u`` seconds later,
``u ~ Uniform[0, jitter)``, two draws per packet and link (loss, then jitter) from that link's
own generator (seeded from ``seed`` and the link), so jitter can reorder. Latencies are real
time here, not rounded to control cycles. It reads nothing in the packets (it needs no key):
a network, not a participant. The probes of :meth:`UdpEndpoint.ping` cross it like datagrams,
so a round trip pays the delay twice.

It runs until its stdin closes, then prints its counters as one JSON line and exits.
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import select
import socket
import time
from collections.abc import Sequence

import numpy as np

from baselines.launch._util import exit_now
from baselines.launch.config import LaunchConfig

__all__ = ["main"]


class _Link:
    def __init__(self, sender: str, receiver: str, bind: tuple[str, int],
                 dest: tuple[str, int], seed: int, index: int) -> None:
        self.name = f"{sender}->{receiver}"
        self.dest = dest
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.rng = np.random.default_rng([seed, index])
        self.received = self.lost = self.forwarded = 0

    def fileno(self) -> int:
        return self.sock.fileno()


def run(launch: LaunchConfig, loss: float, delay: float, jitter: float, seed: int) -> dict:
    links = []
    index = 0
    try:
        for s in launch.agents:
            for r in launch.agents:
                if s != r:
                    bind = launch.route(s, r)
                    if bind == launch.agents[r]:
                        raise ValueError(f"route {s}->{r} is the receiver itself: no proxy "
                                         "port in the launch config")
                    links.append(_Link(s, r, bind, launch.agents[r], seed, index))
                    index += 1
        print(json.dumps({"event": "ready"}), flush=True)
        heap: list = []
        order = 0
        while True:
            timeout = None if not heap else max(heap[0][0] - time.monotonic(), 0.0)
            r, _, _ = select.select([0, *links], [], [], timeout)
            if 0 in r and not os.read(0, 4096):
                break
            now = time.monotonic()
            for lk in r:
                if lk == 0:
                    continue
                while True:
                    try:
                        packet = lk.sock.recv(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    lk.received += 1
                    u_loss, u_jitter = lk.rng.random(2)
                    if u_loss < loss:
                        lk.lost += 1
                        continue
                    order += 1
                    heapq.heappush(heap, (now + delay + jitter * u_jitter, order, packet, lk))
            now = time.monotonic()
            while heap and heap[0][0] <= now:
                _, _, packet, lk = heapq.heappop(heap)
                try:
                    lk.sock.sendto(packet, lk.dest)
                    lk.forwarded += 1
                except OSError:
                    lk.lost += 1
        return {lk.name: {"received": lk.received, "lost": lk.lost, "forwarded": lk.forwarded,
                          "in_flight_at_end": sum(1 for h in heap if h[3] is lk)}
                for lk in links}
    finally:
        for lk in links:
            lk.sock.close()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m baselines.launch.proxy")
    p.add_argument("--launch-config", required=True)
    p.add_argument("--loss", type=float, default=0.0)
    p.add_argument("--delay", type=float, default=0.0)
    p.add_argument("--jitter", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        launch = LaunchConfig.read(args.launch_config)
        stats = run(launch, args.loss, args.delay, args.jitter, args.seed)
    except (OSError, ValueError) as exc:
        print(json.dumps({"event": "error", "message": f"proxy: {exc}"}), flush=True)
        return 2
    print(json.dumps({"event": "stats", "links": stats}), flush=True)
    return 0


if __name__ == "__main__":
    exit_now(main())
