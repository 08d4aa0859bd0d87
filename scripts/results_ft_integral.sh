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
python - "$out" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
names = {"off": "no sensor", "p": "sensor, proportional", "pi": "sensor, + integral (default)",
         "profile": "sensor, profile `shared_damping_ft`"}
def load(n, link, sensor, scene):
    return json.loads((out / f"n{n}_{link}_{sensor}_{scene}.json").read_text())["episodes"]
print("| robots | link | regulation | teleop: peak [N] | obstacle: peak [N], seeds 600-604 "
      "| obstacle: mean peak [N] | mean internal force [N] | success | vs two robots, same "
      "regulation (teleop; obstacle mean / worst) |")
print("|---|---|---|---|---|---|---|---|---|")
for link in ("ideal", "wifi"):
    for n in (2, 3, 4):
        for sensor in ("off", "p", "pi", "profile"):
            tel, obs = load(n, link, sensor, "teleop"), load(n, link, sensor, "obstacle")
            tel2, obs2 = load(2, link, sensor, "teleop"), load(2, link, sensor, "obstacle")
            peaks = [e["internal_force_max_N"] for e in obs]
            ratios = [a["internal_force_max_N"] / b["internal_force_max_N"]
                      for a, b in zip(obs, obs2)]
            rt = tel[0]["internal_force_max_N"] / tel2[0]["internal_force_max_N"]
            mean_f = sum(e["internal_force_mean_N"] for e in obs) / len(obs)
            ok = sum(e["success"] for e in obs) + sum(e["success"] for e in tel)
            print(f"| {n} | {link} | {names[sensor]} | {tel[0]['internal_force_max_N']:.1f} | "
                  + " / ".join(f"{p:.1f}" for p in peaks)
                  + f" | {sum(peaks) / len(peaks):.1f} | {mean_f:.2f} | {ok}/{len(obs) + 1} | "
                  f"{rt:.2f}x; {sum(ratios) / len(ratios):.2f}x / {max(ratios):.2f}x |")
PY
