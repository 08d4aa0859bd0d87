#!/usr/bin/env bash
# The runs behind docs/results/launch.md: coop-env launch in real time (2 and 3 agents, with and
# without the impairment proxy), the kill drill (real time and lockstep), the rejoin and the
# simulator crash. Writes out/launch/NAME.json and NAME.txt; prints the load average around
# each run (the figures depend on what else the machine is doing).
# Usage: bash scripts/launch_figures.sh
set -uo pipefail
mkdir -p out/launch
key=out/launch/team.key
head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \n' > "$key"
run() {
  local name=$1; shift
  echo "== $name: load $(cut -d' ' -f1-3 /proc/loadavg)"
  coop-env launch --no-progress --json "out/launch/$name.json" "$@" > "out/launch/$name.txt" 2>&1
  echo "exit $?"
  grep -v '^  "\|^{\|^}\|^    "\|^  }' "out/launch/$name.txt"
  echo "   load after $(cut -d' ' -f1-3 /proc/loadavg)"
}
for i in 1 2 3; do run "rt2_$i" --realtime --key-file "$key" --max-cycles 1000; done
run rt3 --realtime --key-file "$key" --n-agents 3 --max-cycles 1000
run rt2_net --realtime --key-file "$key" --max-cycles 1000 --net-delay 0.005 --net-jitter 0.002 \
  --net-loss 0.05
run kill_rt2 --realtime --key-file "$key" --max-cycles 400 --kill youbot_b@2.0
run kill_rt3 --realtime --key-file "$key" --n-agents 3 --max-cycles 400 --kill youbot_c@2.0
run kill_lock --key-file "$key" --max-cycles 300 --kill youbot_b@1.0 --trace out/launch/kill_lock.npz
run rejoin_lock --key-file "$key" --max-cycles 300 --kill youbot_b@1.0 --restart youbot_b@1.1
run crash_lock --key-file "$key" --max-cycles 300 --kill simulator@1.0
run crash_rt --realtime --key-file "$key" --max-cycles 300 --kill simulator@1.0
# the figures, as tabulated
python - <<'PY'
import json
for n in ["rt2_1", "rt2_2", "rt2_3", "rt3", "rt2_net", "kill_rt2", "kill_rt3"]:
    la = json.load(open(f"out/launch/{n}.json"))["launch"]
    r = la["realtime"]
    rtt = [(round(x["rtt_ms"]["p50"], 2), round(x["rtt_ms"]["p99"], 2))
           for x in la["links"].values() if "rtt_ms" in x]
    print(n, f"{r['agent_cycles_on_time']}/{r['agent_cycles']}", round(r["fraction_on_time"], 3),
          "all on time", r["cycles_all_on_time"], "response", r["response_ms_all"],
          "lateness", r["tick_lateness_ms"], "overruns", r["overruns"], "rtt p50/p99", rtt)
    for f in la["faults"]:
        if "peers" in f:
            print("   kill", f["target"], "detected after", f.get("detected_after_wall_s"),
                  {p: (v["reaction_s"], v.get("reaction_wall_s")) for p, v in f["peers"].items()})
PY
