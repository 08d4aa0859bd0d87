"""``coop-env tune``: the objective, the search space's mapping, a tiny study end to end
(output loadable, defaults first, resumable) and its bad input."""

import json
import math

import numpy as np
import pytest

from baselines.tune import (
    CLEARANCE_MARGIN,
    CLEARANCE_WEIGHT,
    FAIL_WEIGHT,
    FORCE_SCALE,
    TIME_SCALE,
    main,
    objective_value,
)
from baselines.tune.space import FULL, SMALL, config_from_params, default_params
from controllers.cooperation.config import DEFAULT_CONFIG, ControllerConfig, load_config

optuna = pytest.importorskip("optuna")


def _ep(success, t, f, cycles=4500, clearance=0.2):
    return {"success": success, "time_to_goal_s": t, "internal_force_max_N": f,
            "cycles": cycles, "min_clearance_m": {"youbot_a": 0.5, "youbot_b": clearance}}


def test_objective_is_the_documented_scalarization():
    eps = [_ep(True, 20.0, 3.0), _ep(False, None, 7.0, cycles=4500)]
    j, parts = objective_value(eps, 0.01)
    t = (20.0 + 45.0) / 2  # a failed scene counts its whole length
    want = FAIL_WEIGHT * 0.5 + t / TIME_SCALE + 5.0 / FORCE_SCALE
    assert math.isclose(j, want) and parts["success_rate"] == 0.5
    # one failure in ten costs as much as 20 s more on every scene
    ten = [_ep(True, 20.0, 3.0)] * 10
    j0 = objective_value(ten, 0.01)[0]
    j_fail = objective_value(ten[:9] + [_ep(False, 20.0, 3.0, cycles=2000)], 0.01)[0]
    j_slow = objective_value([_ep(True, 40.0, 3.0)] * 10, 0.01)[0]
    assert math.isclose(j_fail - j0, FAIL_WEIGHT / 10)
    assert math.isclose(j_slow - j0, 1.0)
    # the clearance margin: nothing at or above it, linear below it, a touch costs the weight
    # (the smallest clearance over the robots counts)
    assert objective_value([_ep(True, 20.0, 3.0, clearance=CLEARANCE_MARGIN)] * 10,
                           0.01)[0] == j0
    j_half = objective_value(ten[:9] + [_ep(True, 20.0, 3.0, clearance=CLEARANCE_MARGIN / 2)],
                             0.01)
    assert math.isclose(j_half[0] - j0, CLEARANCE_WEIGHT * 0.5 / 10)
    assert math.isclose(j_half[1]["min_clearance_m"], CLEARANCE_MARGIN / 2)
    j_touch = objective_value([_ep(True, 20.0, 3.0, clearance=0.0)] * 10, 0.01)[0]
    assert math.isclose(j_touch - j0, CLEARANCE_WEIGHT)


def test_space_maps_into_the_config_and_defaults_round_trip():
    params = default_params(FULL)
    assert params["mu0"] == DEFAULT_CONFIG.mu0
    got = config_from_params(params, FULL).to_dict()
    want = DEFAULT_CONFIG.to_dict()
    written = ("task_params", "level_regularization")
    assert {k: v for k, v in got.items() if k not in written} == \
        {k: v for k, v in want.items() if k not in written}
    # the levels' values as the hierarchy has them, defaults included
    from controllers.youbot.actions import level_regularization

    assert got["level_regularization"] == {
        "joint_limits": {"eta_weight": level_regularization()["joint_limits"][2]}}
    # the defaults' task parameters are a cooperating agent's, written out: the tasks' own
    # defaults and the cooperative hierarchy's (the manipulability task's release limit)
    from controllers.youbot.actions import make_cooperative_hierarchy

    tasks = make_cooperative_hierarchy(1).tasks
    assert got["task_params"]["manipulability"]["release_rate"] == 0.2
    for task, kw in got["task_params"].items():
        for key, value in kw.items():
            np.testing.assert_array_equal(getattr(tasks[task], key), value, err_msg=task + key)
    # the wrist pitch's band is a parameter of its own; the other joints share one
    assert params["joint_limits_delta"] == 0.25
    assert params["joint_limits_wrist_delta"] == 0.4
    wrist = config_from_params({**params, "joint_limits_wrist_delta": 0.5}, FULL)
    assert wrist.task_params["joint_limits"]["delta"] == [0.25, 0.25, 0.25, 0.5, 0.25]
    only_wrist = [p for p in FULL if p.name == "joint_limits_wrist_delta"]
    smooth = ControllerConfig(task_params={"joint_limits": {"delta": 0.5}})
    assert config_from_params({"joint_limits_wrist_delta": 0.3}, only_wrist, smooth) \
        .task_params["joint_limits"]["delta"] == [0.5, 0.5, 0.5, 0.3, 0.5]
    # a base config whose bands differ between the joints of one parameter cannot be written
    # as one value
    uneven = ControllerConfig(task_params={"joint_limits": {"delta": [0.2, 0.25, 0.25, 0.4,
                                                                       0.25]}})
    with pytest.raises(ValueError, match="joint_limits_delta"):
        default_params(FULL, uneven)
    cfg = config_from_params({**params, "mu0": 0.3, "obstacle_d_min": 0.2}, FULL)
    assert cfg.mu0 == 0.3
    assert cfg.task_params["obstacle_avoidance"]["d_min"] == 0.2


def test_tiny_study_writes_a_loadable_config_and_resumes(tmp_path, capsys):
    db = tmp_path / "study.db"
    out = tmp_path / "best.json"
    argv = ["--space", "small", "--trials", "2", "--scenes", "1", "--n-agents", "2",
            "--max-cycles", "120", "--storage", f"sqlite:///{db}", "--out", str(out),
            "--no-progress"]
    assert main(argv) == 0
    cfg = load_config(json.loads(out.read_text()))
    assert cfg.mu0 > 0
    md = out.with_suffix(".md").read_text()
    assert "defaults (trial 0)" in md and "coop-env tune" in md
    study = optuna.load_study(study_name="kcl", storage=f"sqlite:///{db}")
    assert len(study.trials) == 2
    # the first trial of a new study is the paper's defaults
    assert study.trials[0].params == pytest.approx(default_params(SMALL))
    # running the command again adds trials to the same study
    assert main(argv[:2] + ["--trials", "1"] + argv[4:]) == 0
    study = optuna.load_study(study_name="kcl", storage=f"sqlite:///{db}")
    assert len(study.trials) == 3
    # ... but not with another objective: other scenes or another episode length scored the
    # added trials on other terms than the first ones (it ran, and ranked them together)
    capsys.readouterr()
    other = [a if a != "120" else "60" for a in argv]
    assert main(other[:2] + ["--trials", "1"] + other[4:]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "was run with --max-cycles 120" in err[0], err
    study = optuna.load_study(study_name="kcl", storage=f"sqlite:///{db}")
    assert len(study.trials) == 3


@pytest.mark.parametrize("argv, flag", [(["--trials", "0"], "--trials"),
                                        (["--scenes", "0"], "--scenes"),
                                        (["--n-agents", "1"], "--n-agents")])
def test_bad_input_is_one_line_and_exit_2(argv, flag, tmp_path, capsys):
    assert main(argv + ["--storage", f"sqlite:///{tmp_path}/s.db"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0]


def test_the_shipped_tuned_profile_loads():
    from baselines.experiments.episode import PROFILES, config_file

    cfg = load_config(config_file("tuned"))
    assert PROFILES["tuned"].exists()
    assert cfg.to_dict() != DEFAULT_CONFIG.to_dict()
