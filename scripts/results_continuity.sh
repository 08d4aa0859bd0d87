#!/usr/bin/env bash
# docs/results/continuity.md: the largest per-cycle change of the cooperative velocity beyond the
# reference's own (xdot_coop_jump_max) for the default and for the manipulability-level
# variants of docs/results/configs/ (the manipulability level's regularization, the activation
# bands). Usage: bash scripts/results_continuity.sh [OUT]
# (about 15 minutes on 2 cores; CONFIGS="default manip_theta_3e-4 manip_theta_1e-3" runs the
# theta variants). The mechanism behind the rows: python scripts/continuity_decompose.py
set -euo pipefail
out=${1:-out/results/continuity}
mkdir -p "$out"
for cfg in ${CONFIGS:-default manip_lam_1e-6 manip_delta_6e-3 manip_delta_9e-3 wide_bands smooth wide_bands_12_75}; do
  # a file of docs/results/configs/, else a profile name (smooth: baselines/profiles/)
  opt=""; [ $cfg != default ] && opt="--config $cfg"
  [ -f docs/results/configs/$cfg.json ] && opt="--config docs/results/configs/$cfg.json"
  coop-env evaluate --scenario obstacle $opt --json $out/$cfg.obstacle.json --no-progress > /dev/null
  coop-env evaluate --scenario teleop $opt --json $out/$cfg.teleop.json --no-progress > /dev/null
  coop-env evaluate --scenario obstacle --randomize --episodes 10 --seed 100 $opt \
      --json $out/$cfg.rand.json --no-progress > /dev/null
done
coop-env evaluate --scenario teleop --no-reference-accel --json $out/noaccel.teleop.json --no-progress > /dev/null
coop-env evaluate --scenario obstacle --no-reference-accel --json $out/noaccel.obstacle.json --no-progress > /dev/null
python scripts/results_tables.py continuity "$out"
