"""Pool the episodes of several ``coop-env compare`` runs on the same seeds into one paired table.

    python scripts/pool_episodes.py OUT_DIR BASELINE NAME=DIR:SPEC[+DIR:SPEC...] | DIR ...

Each ``NAME=DIR:SPEC`` takes the episodes that policy ``SPEC`` played in the run written to
``DIR`` (its ``episodes.json``); ``+`` joins runs that covered consecutive seed ranges (e.g. the
two halves of a run split over two cores). A bare ``DIR`` takes every policy of that run under
its own spec: ``pool_episodes.py OUT tuned RUN`` is RUN's table against another baseline, with
no episode played again. Every pooled policy must have played the same seeds
under the same per-seed conditions (checked), so the comparison stays paired. Writes
``OUT_DIR/episodes.json`` and one ``OUT_DIR/table_vs_<name>.md`` per baseline choice, and prints
the table against ``BASELINE``.

Why it is valid: an episode is a deterministic function of the code, the policy's parameters
and the seed (a re-run reproduces it bit for bit), so a policy whose code and parameters did not
change need not be played again. The tables of ``docs/results/compare_hard.md`` and
``docs/results/obstacle_safety.md`` were pooled this way; their single ``coop-env compare``
commands give the same numbers.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

from baselines.experiments.compare import comparison, per_metric


def _episodes(item: str) -> list[tuple[str, list[dict]]]:
    name, sep, sources = item.partition("=")
    if not sep and Path(item).is_dir():
        path = Path(item) / "episodes.json"
        if not path.is_file():
            raise ValueError(f"{path} does not exist (a coop-env compare run's folder)")
        return list(json.loads(path.read_text()).items())
    if not sep and ":" not in item and "+" not in item:
        raise ValueError(f"{item!r}: no such folder of a coop-env compare run (a folder with "
                         f"episodes.json, or NAME=DIR:SPEC[+DIR:SPEC...])")
    if not sep or not name or not sources:
        raise ValueError(f"expected NAME=DIR:SPEC[+DIR:SPEC...], got {item!r}")
    episodes: list[dict] = []
    for source in sources.split("+"):
        folder, sep, spec = source.partition(":")
        if not sep:
            raise ValueError(f"{name}: expected DIR:SPEC, got {source!r}")
        path = Path(folder) / "episodes.json"
        if not path.is_file():
            raise ValueError(f"{name}: {path} does not exist (a coop-env compare run's folder)")
        runs = json.loads(path.read_text())
        if spec not in runs:
            raise ValueError(f"{name}: {spec!r} is not among {sorted(runs)} in {folder}")
        episodes += runs[spec]
    return [(name, episodes)]


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    out, baseline = Path(argv[0]), argv[1]
    try:
        pooled = dict(pair for item in argv[2:] for pair in _episodes(item))
        if baseline not in pooled:
            raise ValueError(f"baseline {baseline!r} is not among {sorted(pooled)}")
        ref = pooled[baseline]
        for name, eps in pooled.items():
            if [e["seed"] for e in eps] != [e["seed"] for e in ref]:
                raise ValueError(f"{name}: not the baseline's seeds")
            for e, r in zip(eps, ref, strict=True):
                if e.get("conditions") != r.get("conditions"):
                    raise ValueError(f"{name}: other conditions than the baseline at seed "
                                     f"{e['seed']}")
    except (OSError, ValueError) as exc:
        print(f"pool_episodes: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    (out / "episodes.json").write_text(json.dumps(pooled, indent=1) + "\n")
    results = {name: per_metric(eps) for name, eps in pooled.items()}
    for name in pooled:
        table, _ = comparison(results, name)
        slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", name)
        (out / f"table_vs_{slug}.md").write_text(table + "\n")
    table, _ = comparison(results, baseline)
    print(f"{len(ref)} scenes, seeds {ref[0]['seed']}..{ref[-1]['seed']}; differences to "
          f"{baseline}\n")
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
