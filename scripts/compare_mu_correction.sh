#!/usr/bin/env bash
# Pick the decentralized mu correction's model on validation scenes, then compare it with the
# rule on the held-out test scenes (docs/results/mu_correction.md). Both on the hard scene
# distribution (coop-env compare --hard: baselines/tune/scenes.py).
#   validation: 20 scenes k = 500000..500019 (seeds 2k+1 = 1000001..1000039)
#   test:       50 scenes k = 0..49 (seeds 1..99)
# Disjoint from each other, from training (even seeds) and from the training-time evaluation
# (odd seeds > 2,000,000). Criterion, fixed before looking: the tune objective
# J = 10 (1 - success rate) + mean T / 20 s + mean peak internal force / 5 N, with T the time
# to the goal (45 s, the episode limit, for a failed scene); lowest J wins.
# Usage: bash scripts/compare_mu_correction.sh validate RUN_DIR [RUN_DIR ...]
#        bash scripts/compare_mu_correction.sh test MODEL.zip
# (validate: every checkpoint, the final model and the periodic evaluation's best model of each
# run compete; the rule and the tuned profile are played for reference, not picked)
# N_AGENTS=3 plays three robots (default 2); OUT=DIR writes there (default
# out/mu_correction_validation or out/mu_correction_compare).
set -euo pipefail
n=${N_AGENTS:-2}
what=$1
case "$what" in
validate)
  shift
  specs=tpik; names=tpik
  if [ -f baselines/pretrained/kcl_tuned.json ]; then specs="$specs,tuned"; names="$names,tuned"; fi
  for R in "$@"; do
    # a candidate's name: its file, prefixed by its run's folder when several runs compete
    pre=""; [ $# -gt 1 ] && pre="$(basename "$(dirname "$R")")/"
    # every checkpoint (its step count depends on the vector slots: 49998 with three robots),
    # in step order, then the final and the best model
    ckpts=$(ls "$R"/checkpoints/model_[0-9]*_steps.zip 2>/dev/null | sort -V || true)
    for f in $ckpts "$R/model.zip" "$R/eval/best_model.zip"; do
      if [ -f "$f" ]; then
        specs="$specs,mu-learned:$f"; names="$names,$pre$(basename "$f" .zip)"
      fi
    done
  done
  out=${OUT:-out/mu_correction_validation}
  coop-env compare --hard --n-agents "$n" --episodes 20 --seed 500000 --no-plots \
      --policies "$specs" --names "$names" --out "$out"
  python - "$out" <<'PY'
import json, math, sys
from pathlib import Path
eps = json.loads((Path(sys.argv[1]) / "episodes.json").read_text())
summary = json.loads((Path(sys.argv[1]) / "summary.json").read_text())
rows = []
for spec, name in zip(summary["policies"], summary["names"]):
    e = eps[spec]
    succ = sum(x["success"] for x in e) / len(e)
    t = sum(x["time_to_goal"] if x["success"] and math.isfinite(x["time_to_goal"]) else 45.0
            for x in e) / len(e)
    f = sum(x["max_internal_force"] for x in e) / len(e)
    rows.append((10 * (1 - succ) + t / 20 + f / 5, name, spec, succ, t, f))
print("| candidate | J | success | mean T [s] | mean peak internal force [N] |")
print("|---|---|---|---|---|")
for j, name, spec, succ, t, f in rows:
    print(f"| {name} | {j:.3f} | {succ:.2f} | {t:.2f} | {f:.2f} |")
best = min((r for r in rows if r[2].startswith("mu-learned:")), key=lambda r: r[0])
print(f"picked: {best[1]} ({best[2]}), J = {best[0]:.3f}")
PY
  ;;
test)
  M=$2
  specs="tpik,mu-learned:$M"; names="tpik,mu-learned"
  if [ -f baselines/pretrained/kcl_tuned.json ]; then
    specs="tpik,tuned,mu-learned:$M"; names="tpik,tuned,mu-learned"
  fi
  coop-env compare --hard --n-agents "$n" --episodes 50 --seed 0 --policies "$specs" \
      --names "$names" --out "${OUT:-out/mu_correction_compare}"
  ;;
*)
  echo "usage: $0 validate RUN_DIR [RUN_DIR ...] | test MODEL.zip" >&2; exit 2 ;;
esac
