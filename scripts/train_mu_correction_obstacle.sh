#!/usr/bin/env bash
# Train the decentralized mu correction (coop_env/MuCorrection-Obstacle-v0: every agent corrects
# its own weight of eq. 19 from what its own controller knows; one SAC model shared by both
# agents through SuperSuit) on the hard scene distribution, exactly as for
# baselines/pretrained/mu_correction_obstacle.zip: the preset `mu-correction` of coop-env train
# (baselines/rl/train.py: PRESETS) holds every option (seed 0, 125k agent-steps, SAC 64x64,
# batch 256, buffer 200k, gamma 0.98, beta 1, prefill 500, critic burn-in 2000, ...).
# About 45-60 minutes on one core of the 2-core development machine (one process, 35-80
# agent-steps/s depending on the load). The committed model ran 50k agent-steps, was stopped by a
# machine restart and resumed from its 50k checkpoint (--resume below) to 125k.
# Then: cp OUT/model.zip baselines/pretrained/mu_correction_obstacle.zip and
#       cp OUT/config.json baselines/pretrained/mu_correction_obstacle.json
# (or the checkpoint picked on the validation scenes, docs/results/mu_correction.md).
# Usage: bash scripts/train_mu_correction_obstacle.sh [OUT]
# An interrupted run continues with --resume OUT/checkpoints/model_<k>_steps.zip (same total
# --timesteps; the env's random state is not in the checkpoint, so a resumed run is not
# bit-for-bit the uninterrupted one).
set -euo pipefail
out=${1:-runs/mu_correction_obstacle/sac_s0}
mkdir -p "$out"
coop-env train --preset mu-correction --out "$out"
