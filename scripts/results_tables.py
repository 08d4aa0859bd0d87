"""Markdown tables of docs/results/ from the JSON files of ``coop-env evaluate``.

    python scripts/results_tables.py faults DIR      # DIR/<fault spec>.json
    python scripts/results_tables.py accel DIR       # DIR/<scenario>.<robots>.<on|off|ft>.json
    python scripts/results_tables.py continuity DIR  # DIR/<config>.<obstacle|teleop|rand>.json
    python scripts/results_tables.py stop_ramp DIR   # DIR/<off|on>/<case>.json
    python scripts/results_tables.py ft_integral DIR # DIR/n<N>_<link>_<regulation>_<scene>.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _num(x: float | None, fmt: str = ".2f") -> str:
    return "-" if x is None else format(x, fmt)


def faults(d: Path) -> None:
    print("| fault | grasp broken | collision | first stop after [s] | team stop after [s] | "
          "object at rest after [s] | peak internal force after onset [N] | detected by |")
    print("|---|---|---|---|---|---|---|---|")
    for f in sorted(d.glob("*.json")):
        e = json.loads(f.read_text())["episodes"][0]
        r = e["fault_reaction"]
        who = []
        for agent, v in r.get("detected", {}).items():
            if "fault" in v:
                who.append(f"{agent}: own {v['fault']} at {v['time_s']:.2f} s")
            elif v.get("timed_out"):
                who.append(f"{agent}: peer timed out")
            elif v.get("peer_stopped"):
                who.append(f"{agent}: peer stopped")
        print(f"| `{r['faults'][0]}` | {e['grasp_broken']} | {e['collision']} | "
              f"{_num(r.get('first_stop_after_s'))} | {_num(r.get('team_stop_after_s'))} | "
              f"{_num(r.get('object_rest_after_s'))} | "
              f"{r.get('internal_force_max_after_N', 0.0):.1f} | "
              f"{'; '.join(who) or 'ridden through'} |")


def accel(d: Path) -> None:
    labels = {"off": "raw steps (`--no-reference-accel`)", "on": "accel-limited (default)",
              "ft": "accel-limited + `--ft-sensor`"}
    print("| scenario | robots | reference | success | internal force max [N] | "
          "internal force rms [N] | grasp force max [N] | xdot_coop_jump_max [m/s] |")
    print("|---|---|---|---|---|---|---|---|")
    for sc in ("teleop", "obstacle"):
        for n in (2, 3, 4):
            for m in ("off", "on", "ft"):
                f = d / f"{sc}.{n}.{m}.json"
                if not f.exists():
                    continue
                e = json.loads(f.read_text())["episodes"][0]
                print(f"| {sc} | {n} | {labels[m]} | {e['success']} | "
                      f"{e['internal_force_max_N']:.2f} | {e['internal_force_rms_N']:.2f} | "
                      f"{e['grasp_force_max_N']:.1f} | {e['xdot_coop_jump_max']:.4f} |")


def continuity(d: Path) -> None:
    print("| configuration | obstacle: jump max [m/s] | at t [s] | teleop: jump max [m/s] | "
          "randomized: worst jump [m/s] | randomized: success | "
          "min manipulability (obstacle / randomized worst) | obstacle: T [s], peak F [N] | "
          "randomized: mean T [s], mean peak F [N] |")
    print("|---|---|---|---|---|---|---|---|---|")
    # "<config>.<part>.json"; a config name may hold dots (wrist_band_0.25)
    names = sorted({f.name.rsplit(".", 2)[0] for f in d.glob("*.*.json")})
    for cfg in names:
        row = {}
        for part in ("obstacle", "teleop", "rand"):
            f = d / f"{cfg}.{part}.json"
            row[part] = json.loads(f.read_text()) if f.exists() else None
        ob, te, ra = row["obstacle"], row["teleop"], row["rand"]
        e = ob["episodes"][0] if ob else None
        s = ra["summary"] if ra else None
        print(f"| `{cfg}` | {_num(e and e['xdot_coop_jump_max'], '.4f')} | "
              f"{_num(e and e['xdot_coop_jump_time_s'])} | "
              f"{_num(te and te['episodes'][0]['xdot_coop_jump_max'], '.4f')} | "
              f"{_num(s and s['worst_xdot_coop_jump'], '.4f')} | "
              f"{_num(s and s['success_rate'])} | "
              f"{_num(e and min(e['min_manipulability'].values()), '.4f')} / "
              f"{_num(s and s['worst_manipulability'], '.4f')} | "
              f"{_num(e and e['time_to_goal_s'])}, {_num(e and e['internal_force_max_N'])} | "
              f"{_num(s and s['time_to_goal_s'])}, {_num(s and s['internal_force_max_N'])} |")


def continuity_scenes(d: Path) -> None:
    """docs/results/continuity.md, the scenes table: per configuration and scene set, how many
    scenes jump by more than 0.01 m/s per cycle, and what the configuration costs."""
    print("| scenes | configuration | scenes above 0.01 | worst jump [m/s] | median | success | "
          "mean T [s] | mean peak F [N] | mean F [N] | min manipulability |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    sets = (("rand50", "50 obstacle (seeds 100-149)"), ("rand500", "30 obstacle (500-529)"),
            ("teleop20", "20 teleop (100-119)"))
    names = sorted({f.name.rsplit(".", 2)[0] for f in d.glob("*.*.json")},
                   key=lambda n: (n != "default", n))
    for part, label in sets:
        first = True
        for cfg in names:
            f = d / f"{cfg}.{part}.json"
            if not f.exists():
                continue
            r = json.loads(f.read_text())
            jumps = [e["xdot_coop_jump_max"] for e in r["episodes"]]
            s = r["summary"]
            above = sum(j > 0.01 for j in jumps)
            print(f"| {label if first else ''} | `{cfg}` | {above} of {len(jumps)} | "
                  f"{max(jumps):.4f} | {sorted(jumps)[len(jumps) // 2]:.4f} | "
                  f"{_num(s['success_rate'])} | {_num(s.get('time_to_goal_s'))} | "
                  f"{_num(s['internal_force_max_N'])} | "
                  f"{_num(s['internal_force_mean_N'], '.3f')} | "
                  f"{_num(s['worst_manipulability'], '.4f')} |")
            first = False


def stop_ramp(d: Path) -> None:
    """One row per case: the paper's immediate stop (DIR/off) -> the graceful stop (DIR/on)."""
    print("| robots, fault (seed) | peak internal force after onset [N] | stop decided after "
          "[s] | commands zero after [s] | object at rest after [s] | grasp broken, "
          "collision | JSON identical |")
    print("|---|---|---|---|---|---|---|")

    def pair(f, fmt=".2f"):
        return " -> ".join(_num(x, fmt) for x in f)

    for f in sorted((d / "off").glob("*.json")):
        off, on = (json.loads((d / c / f.name).read_text()) for c in ("off", "on"))
        eps = [x["episodes"][0] for x in (off, on)]
        rs = [e["fault_reaction"] for e in eps]
        decided = []
        for e, r in zip(eps, rs, strict=True):
            t = [v["time_s"] - r["onset_s"] for v in e["stops"].values()]
            decided.append(max(t) if t else None)
        flags = " -> ".join(f"{e['grasp_broken']}, {e['collision']}" for e in eps)
        print(f"| {f.stem} | {pair([r['internal_force_max_after_N'] for r in rs], '.1f')} | "
              f"{pair(decided)} | {pair([r['team_stop_after_s'] for r in rs])} | "
              f"{pair([r['object_rest_after_s'] for r in rs])} | "
              f"{flags} | "
              f"{off == on} |")


def ft_integral(d: Path) -> None:
    """``scripts/results_ft_integral.sh``: each regulation's peaks, against two robots with the
    same regulation on the same link."""
    names = {"off": "no sensor", "p": "sensor, proportional", "pi": "sensor, + integral (default)",
             "profile": "sensor, profile `shared_damping_ft`"}

    def load(n, link, sensor, scene):
        return json.loads((d / f"n{n}_{link}_{sensor}_{scene}.json").read_text())["episodes"]

    print("| robots | link | regulation | teleop: peak [N] | obstacle: peak [N], seeds 600-604 "
          "| obstacle: mean peak [N] | mean internal force [N] | success | vs two robots, same "
          "regulation (teleop; obstacle mean / worst) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for link in ("ideal", "wifi"):
        for n in (2, 3, 4):
            for sensor in names:
                tel, obs = load(n, link, sensor, "teleop"), load(n, link, sensor, "obstacle")
                tel2, obs2 = load(2, link, sensor, "teleop"), load(2, link, sensor, "obstacle")
                peaks = [e["internal_force_max_N"] for e in obs]
                ratios = [a["internal_force_max_N"] / b["internal_force_max_N"]
                          for a, b in zip(obs, obs2, strict=True)]
                rt = tel[0]["internal_force_max_N"] / tel2[0]["internal_force_max_N"]
                mean_f = sum(e["internal_force_mean_N"] for e in obs) / len(obs)
                ok = sum(e["success"] for e in obs) + sum(e["success"] for e in tel)
                print(f"| {n} | {link} | {names[sensor]} | {tel[0]['internal_force_max_N']:.1f} | "
                      + " / ".join(f"{p:.1f}" for p in peaks)
                      + f" | {sum(peaks) / len(peaks):.1f} | {mean_f:.2f} | {ok}/{len(obs) + 1} | "
                      f"{rt:.2f}x; {sum(ratios) / len(ratios):.2f}x / {max(ratios):.2f}x |")


if __name__ == "__main__":
    kind, folder = sys.argv[1], Path(sys.argv[2])
    {"faults": faults, "accel": accel, "continuity": continuity,
     "continuity_scenes": continuity_scenes, "stop_ramp": stop_ramp,
     "ft_integral": ft_integral}[kind](folder)
