"""The paired comparison of a finished ``coop-env compare`` run against another baseline.

    python scripts/compare_against.py OUT_DIR BASELINE_SPEC

reads ``OUT_DIR/episodes.json`` (the same held-out scenes for every policy) and prints the
markdown table of ``baselines.experiments.compare.comparison`` with ``BASELINE_SPEC`` (one of
the run's policy specs, e.g. ``tuned``) as the baseline: no episode is played again.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from baselines.experiments.compare import comparison, per_metric


def main(argv: list[str]) -> int:
    out, baseline = Path(argv[0]), argv[1]
    episodes = json.loads((out / "episodes.json").read_text())
    if baseline not in episodes:
        print(f"compare_against: {baseline!r} is not among {sorted(episodes)}", file=sys.stderr)
        return 2
    results = {spec: per_metric(eps) for spec, eps in episodes.items()}
    table, _ = comparison(results, baseline)
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
