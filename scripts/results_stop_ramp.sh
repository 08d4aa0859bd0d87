#!/usr/bin/env bash
# docs/results/faults.md, "The graceful stop": every case with the paper's immediate stop
# (the defaults) and with docs/results/configs/stop_ramp_0.5.json.
# Usage: bash scripts/results_stop_ramp.sh [OUT]   (about 5 minutes on 2 cores)
set -euo pipefail
out=${1:-out/results/stop_ramp}
wifi="--channel-delay 0.05 --channel-jitter 0.01 --channel-loss 0.3"
cases=(
  "2-link-down:youbot_b@5|--fault link-down:youbot_b@5"
  "2-base-stall:youbot_b@5|--fault base-stall:youbot_b@5"
  "2-arm-stall:youbot_a:1@5|--fault arm-stall:youbot_a:1@5"
  "2-arm-stall:youbot_b:2@5|--fault arm-stall:youbot_b:2@5"
  "2-sensor-freeze:youbot_a@5+1|--fault sensor-freeze:youbot_a@5+1"
)
for s in 31 32 33; do
  cases+=(
    "2-wifi-link-down:youbot_b@4-s$s|--randomize --n-agents 2 --seed $s --fault link-down:youbot_b@4 $wifi"
    "3-wifi-link-down:youbot_b@4-s$s|--randomize --n-agents 3 --seed $s --fault link-down:youbot_b@4 $wifi"
    "4-wifi-link-down:youbot_b@4-s$s|--randomize --n-agents 4 --seed $s --fault link-down:youbot_b@4 $wifi"
    "3-wifi-base-stall:youbot_b@4-s$s|--randomize --n-agents 3 --seed $s --fault base-stall:youbot_b@4 $wifi"
    "4-base-stall:youbot_c@4-s$s|--randomize --n-agents 4 --seed $s --fault base-stall:youbot_c@4"
  )
done
cases+=(
  "4-link-down:youbot_b@4-s31|--randomize --n-agents 4 --seed 31 --fault link-down:youbot_b@4"
  "4-arm-stall:youbot_d:1@4-s31|--randomize --n-agents 4 --seed 31 --fault arm-stall:youbot_d:1@4"
  "3-ft-sensor-freeze:youbot_a@4+1-s31|--randomize --n-agents 3 --seed 31 --ft-sensor --fault sensor-freeze:youbot_a@4+1"
)
for cfg in off on; do
  mkdir -p "$out/$cfg"
  extra=()
  [ "$cfg" = on ] && extra=(--config docs/results/configs/stop_ramp_0.5.json)
  for c in "${cases[@]}"; do
    name=${c%%|*}
    # shellcheck disable=SC2086
    coop-env evaluate --scenario obstacle ${c#*|} "${extra[@]}" --json "$out/$cfg/$name.json" \
      --no-progress > /dev/null
  done
done
python scripts/results_tables.py stop_ramp "$out"
