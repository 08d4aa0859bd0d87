#!/usr/bin/env bash
# docs/results/faults.md: every fault kind injected at t = 5 s into the default obstacle run.
# Usage: bash scripts/results_faults.sh [OUT]   (about 2 minutes on 2 cores)
set -euo pipefail
out=${1:-out/results/faults}
mkdir -p "$out"
for f in base-stall:youbot_b@5 arm-stall:youbot_a:1@5 arm-stall:youbot_b:2@5 \
         link-down:youbot_b@5 link-down:youbot_b@5+0.1 \
         sensor-freeze:youbot_a@5+1 sensor-freeze:youbot_a@5+0.03; do
  coop-env evaluate --scenario obstacle --fault "$f" --json "$out/$f.json" --no-progress > /dev/null
done
python scripts/results_tables.py faults "$out"
