#!/usr/bin/env bash
# Train the residual mu-correction on the randomized obstacle scenario, five seeds one after the
# other (about 6-8 minutes each on a 2-core machine), as done for baselines/pretrained/ (the
# committed model is seed 3). Every option is the preset `mu-residual` of coop-env train
# (baselines/rl/train.py: PRESETS), only the seed, the step count and the output differ.
# Usage: bash scripts/train_mu_residual_obstacle.sh [TIMESTEPS] [OUT]
set -euo pipefail
steps=${1:-50000}
out=${2:-runs/mu_residual_obstacle}
mkdir -p "$out"
for s in 0 1 2 3 4; do
  coop-env train --preset mu-residual --timesteps "$steps" --seed "$s" --out "$out/sac_s$s"
done
