"""Which of the tuned profile's parameters makes the paper's teleop run squeeze: each group put
back to the default in turn (baselines/pretrained/kcl_tuned.md, "Outside the study's
distribution").

    python scripts/tuned_teleop_ablation.py
"""

import copy
import json

from baselines.experiments.episode import config_file
from baselines.experiments.evaluate import evaluate
from controllers.cooperation import DEFAULT_CONFIG, load_config


def run(d: dict, name: str) -> None:
    r = evaluate("teleop", "tpik", 1, 0, progress=False, policy_kwargs={"config": load_config(d)})
    e = r["episodes"][0]
    print(f"| {name} | {e['internal_force_max_N']:.2f} | {e['internal_force_rms_N']:.2f} |")


def main() -> None:
    tuned = json.load(open(config_file("tuned")))
    default = DEFAULT_CONFIG.to_dict()
    print("| teleop, 2 robots | peak internal force [N] | rms [N] |")
    print("|---|---|---|")
    run(tuned, "tuned")
    run(default, "default")
    for k in ["mu0", "am", "tpik1", "tpik2", "force_regulation", "fault_detection"]:
        d = copy.deepcopy(tuned)
        d[k] = default[k]
        run(d, f"tuned, default {k}")
    for task in tuned["task_params"]:
        d = copy.deepcopy(tuned)
        d["task_params"] = {t: v for t, v in tuned["task_params"].items() if t != task}
        run(d, f"tuned, default {task}")


if __name__ == "__main__":
    main()
