#!/usr/bin/env bash
# docs/results/ft_sensor.md, "The integral term": peak internal force without the wrist
# sensors, with the regulation's proportional law alone (ft_integral_0.json, the previous
# default) and with its integral term (the default), two, three and four robots, on the
# ideal channel and over the WiFi-like link; the paper's teleop profile and five randomized
# obstacle scenes (seeds 600-604, not used to pick the gain); and the named profile
# shared_damping_ft (shared damping, halved regulation gains, 0.4 rad joint bands).
# Usage: bash scripts/results_ft_integral.sh [OUT]   (about 25 minutes on 2 cores)
set -euo pipefail
out=${1:-out/results/ft_integral}
mkdir -p "$out"
links=("ideal|" "wifi|--channel-delay 0.05 --channel-jitter 0.01 --channel-loss 0.3")
sensors=("off|" "p|--ft-sensor --config docs/results/configs/ft_integral_0.json"
         "pi|--ft-sensor" "profile|--ft-sensor --config shared_damping_ft")
scenes=("teleop|--scenario teleop" "obstacle|--scenario obstacle --randomize --episodes 5 --seed 600")
for n in 2 3 4; do
  for link in "${links[@]}"; do
    for sensor in "${sensors[@]}"; do
      for scene in "${scenes[@]}"; do
        # shellcheck disable=SC2086
        coop-env evaluate --n-agents "$n" ${scene#*|} ${link#*|} ${sensor#*|} --no-progress \
            --json "$out/n${n}_${link%%|*}_${sensor%%|*}_${scene%%|*}.json" > /dev/null
      done
    done
  done
  echo "robots $n done" >&2
done
python scripts/results_tables.py ft_integral "$out"
