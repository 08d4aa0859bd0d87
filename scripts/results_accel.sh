#!/usr/bin/env bash
# docs/results/reference_accel.md: the paper scenarios with 2, 3 and 4 robots, with the raw
# reference steps, the default acceleration-limited reference, and that plus the wrist F/T
# regulation. Usage: bash scripts/results_accel.sh [OUT]   (about 10 minutes on 2 cores)
set -euo pipefail
out=${1:-out/results/accel}
mkdir -p "$out"
for n in 2 3 4; do for sc in teleop obstacle; do
  coop-env evaluate --scenario $sc --n-agents $n --json $out/$sc.$n.on.json --no-progress > /dev/null
  coop-env evaluate --scenario $sc --n-agents $n --no-reference-accel --json $out/$sc.$n.off.json --no-progress > /dev/null
  coop-env evaluate --scenario $sc --n-agents $n --ft-sensor --json $out/$sc.$n.ft.json --no-progress > /dev/null
done; done
python scripts/results_tables.py accel "$out"
