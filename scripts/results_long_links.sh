#!/usr/bin/env bash
# docs/results/stress.md, "Long and jittery links": peak internal force against the link's
# delay, jitter and loss, two and four robots, two randomized obstacle scenes (seeds 777-778).
# Usage: bash scripts/results_long_links.sh [OUT]   (about 15 minutes on 2 cores)
set -euo pipefail
out=${1:-out/results/long_links}
mkdir -p "$out"
cells=("0 0 0" "0.05 0 0" "0.1 0 0" "0.12 0 0" "0.15 0 0" "0.2 0 0"
       "0.05 0.01 0.3" "0.1 0.05 0" "0.1 0.05 0.5")
for n in 2 4; do
  for cell in "${cells[@]}"; do
    read -r d j l <<< "$cell"
    coop-env evaluate --scenario obstacle --randomize --n-agents "$n" --episodes 2 --seed 777 \
        --channel-delay "$d" --channel-jitter "$j" --channel-loss "$l" --channel-timeout 0.5 \
        --no-progress --json "$out/n${n}_d${d}_j${j}_l${l}.json" > /dev/null
  done
done
python - "$out" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
print("| robots | delay [ms] | jitter [ms] | loss [%] | fused cycle's age [cycles] | peak internal force [N], seed 777 / 778 | success |")
print("|---|---|---|---|---|---|---|")
for n in (2, 4):
    for f in sorted(out.glob(f"n{n}_*.json"), key=lambda p: [float(x[1:]) for x in p.stem.split("_")[1:]]):
        d, j, l = (float(x[1:]) for x in f.stem.split("_")[1:])
        eps = json.loads(f.read_text())["episodes"]
        age = sum(e["fusion_age_mean_cycles"] for e in eps) / len(eps)
        peaks = " / ".join(f"{e['internal_force_max_N']:.1f}" for e in eps)
        ok = sum(e["success"] for e in eps)
        print(f"| {n} | {d * 1000:g} | {j * 1000:g} | {l * 100:g} | {age:.1f} | {peaks} | {ok}/{len(eps)} |")
PY
