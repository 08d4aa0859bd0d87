#!/usr/bin/env bash
# docs/results/continuity.md: the largest per-cycle change of the cooperative velocity beyond the
# reference's own (xdot_coop_jump_max) for the default and for the manipulability-level
# variants of docs/results/configs/ (the manipulability level's regularization, the activation
# bands). Usage: bash scripts/results_continuity.sh [OUT]
# (about 15 minutes on 2 cores; CONFIGS="default manip_theta_3e-4 manip_theta_1e-3" runs the
# theta variants). The mechanism behind the rows: python scripts/continuity_decompose.py
set -euo pipefail
out=${1:-out/results/continuity}
mkdir -p "$out" "$out/scenes"
for cfg in ${CONFIGS:-default wrist_band_0.25 jl_eta_weight_1 no_release_limit manip_lam_1e-6 manip_delta_6e-3 manip_delta_9e-3 wide_bands smooth wide_bands_12_75 wrist_band}; do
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
# the scenes table: 50 randomized obstacle scenes (seeds 100-149), 30 more (500-529) and 20
# randomized teleop scenes (100-119) per configuration (SCENES=0 skips it; about 10 minutes)
if [ "${SCENES:-1}" != 0 ]; then
  for cfg in ${SCENE_CONFIGS:-default wrist_band_0.25 jl_eta_weight_1}; do
    opt=""; [ $cfg != default ] && opt="--config $cfg"
    [ -f docs/results/configs/$cfg.json ] && opt="--config docs/results/configs/$cfg.json"
    coop-env evaluate --scenario obstacle --randomize --episodes 50 --seed 100 $opt \
        --json $out/scenes/$cfg.rand50.json --no-progress > /dev/null
    coop-env evaluate --scenario obstacle --randomize --episodes 30 --seed 500 $opt \
        --json $out/scenes/$cfg.rand500.json --no-progress > /dev/null
    coop-env evaluate --scenario teleop --randomize --episodes 20 --seed 100 $opt \
        --json $out/scenes/$cfg.teleop20.json --no-progress > /dev/null
  done
  python scripts/results_tables.py continuity_scenes "$out/scenes"
fi
