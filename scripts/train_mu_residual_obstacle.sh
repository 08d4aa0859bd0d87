#!/usr/bin/env bash
# Train the residual mu-correction on the randomized obstacle scenario, five seeds one after the
# other (about 6-8 minutes each on a 2-core machine), as done for baselines/pretrained/.
# Usage: bash scripts/train_mu_residual_obstacle.sh [TIMESTEPS] [OUT]
set -euo pipefail
steps=${1:-50000}
out=${2:-runs/mu_residual_obstacle}
mkdir -p "$out"
for s in 0 1 2 3 4; do
  coop-env train --algo sac --env coop_env/MuResidual-Obstacle-v0 --timesteps "$steps" --seed "$s" \
    --n-envs 2 --out "$out/sac_s$s" --beta 1.0 \
    --eval-env-kwargs '{"seed_split": "eval"}' --eval-freq 10000 --eval-episodes 4 \
    --checkpoint-freq 10000 --net-arch 64 64 --batch-size 128 --buffer-size 100000 \
    --learning-rate 3e-4 --gamma 0.98 --tau 0.005 --ent-coef auto --initial-std 0.1 \
    --learning-starts 1000 --prefill-steps 500 --burn-in 2000 --train-freq 1 --gradient-steps 1
done
