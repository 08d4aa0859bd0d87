#!/usr/bin/env bash
# docs/results/ft_sensor.md, "Over a delayed link": peak internal force without the wrist
# sensors, with the regulation's fixed gain, and with its gain scaled by the fused cycle's age
# (the default then), two and four robots, two randomized obstacle scenes (seeds 777-778); the
# proportional law alone, as measured before the integral term (ft_integral_0.json; the
# integral term's own table: scripts/results_ft_integral.sh).
# Usage: bash scripts/results_ft_delay.sh [OUT]   (about 15 minutes on 2 cores)
set -euo pipefail
out=${1:-out/results/ft_delay}
mkdir -p "$out"
links=("ideal|" "wifi|--channel-delay 0.05 --channel-jitter 0.01 --channel-loss 0.3"
       "100ms|--channel-delay 0.1 --channel-timeout 0.5")
sensors=("off|" "fixed|--ft-sensor --config docs/results/configs/ft_fixed_gain.json"
         "scaled|--ft-sensor --config docs/results/configs/ft_integral_0.json")
for n in 2 4; do
  for link in "${links[@]}"; do
    for sensor in "${sensors[@]}"; do
      # shellcheck disable=SC2086
      coop-env evaluate --scenario obstacle --randomize --n-agents "$n" --episodes 2 \
          --seed 777 ${link#*|} ${sensor#*|} --no-progress \
          --json "$out/n${n}_${link%%|*}_${sensor%%|*}.json" > /dev/null
    done
  done
done
python - "$out" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
names = {"off": "no sensor", "fixed": "sensor, fixed gain", "scaled": "sensor, age-scaled gain"}
print("| robots | link | regulation | fused age [cycles] | peak internal force [N], seed 777 / 778 | rms [N] | success |")
print("|---|---|---|---|---|---|---|")
for n in (2, 4):
    for link in ("ideal", "wifi", "100ms"):
        for sensor in ("off", "fixed", "scaled"):
            eps = json.loads((out / f"n{n}_{link}_{sensor}.json").read_text())["episodes"]
            age = sum(e["fusion_age_mean_cycles"] for e in eps) / len(eps)
            peaks = " / ".join(f"{e['internal_force_max_N']:.1f}" for e in eps)
            rms = " / ".join(f"{e['internal_force_rms_N']:.2f}" for e in eps)
            ok = sum(e["success"] for e in eps)
            print(f"| {n} | {link} | {names[sensor]} | {age:.1f} | {peaks} | {rms} | {ok}/{len(eps)} |")
PY
