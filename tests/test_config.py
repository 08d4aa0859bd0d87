"""ControllerConfig: the file format, the errors that name what is wrong, and the per-level
regularization reaching the solvers."""

from __future__ import annotations

import json

import pytest

from controllers import ControllerConfig
from controllers.cooperation.config import DEFAULT_CONFIG, load_config
from controllers.tpik import SolverSettings
from controllers.youbot import CooperativeYouBotTPIK, level_regularization
from controllers.youbot.actions import MANIPULABILITY_LAM, MANIPULABILITY_THETA


def test_round_trip_through_a_file(tmp_path):
    cfg = ControllerConfig(mu0=0.3, tpik2=SolverSettings(theta=1e-3, eta=0.0),
                           task_params={"obstacle_avoidance": {"d_min": 0.15}},
                           level_regularization={"manipulability": {"theta": 3e-4,
                                                                    "lam": 9e-8}})
    path = tmp_path / "c.json"
    path.write_text(json.dumps(cfg.to_dict()))
    assert load_config(path) == cfg
    assert load_config(None) is DEFAULT_CONFIG
    assert load_config({"mu0": 0.3}).mu0 == 0.3


@pytest.mark.parametrize("data, match", [
    ({"mu": 0.3}, "unknown key 'mu'"),
    ({"mu0": -1}, "mu0"),
    ({"tpik2": {"thetaa": 1}}, "tpik2: unknown key 'thetaa'"),
    ({"task_params": {"obstacle": {}}}, "obstacle"),
    ({"level_regularization": {"manip": {"lam": 1e-8}}}, "unknown level 'manip'"),
    ({"level_regularization": {"joint_limits": {"lam": 1e-4}}}, "both 'lam' and 'theta'"),
    ({"level_regularization": {"manipulability": {"theta": 0.0}}}, "theta > 0"),
    ({"task_params": {"manipulability": {"release_rate": -0.2}}},
     "manipulability.*release_rate"),
    ({"task_params": {"manipulability": {"release_rate": "fast"}}},
     "manipulability.*release_rate"),
    ({"timeout": "abc"}, "config: timeout: must be a number, got 'abc'"),
    ({"mu0": None}, "config: mu0: must be a number, got None"),
    ({"squeeze": [1]}, "config: squeeze: must be a number"),
    ({"vehicle_period": "x"}, "config: vehicle_period: must be a number"),
    ({"vehicle_period": 1.5}, "vehicle_period: a positive integer"),
    # a JSON true or "0.2" where a number goes, a "no" or 1 where a switch goes: float() and
    # bool() took them (bool("no") is True: "shared_damping": "no" switched it on)
    ({"mu0": True}, "config: mu0: must be a number, got True"),
    ({"timeout": "0.2"}, "config: timeout: must be a number, got '0.2'"),
    ({"vehicle_period": True}, "config: vehicle_period: must be a number, got True"),
    ({"shared_damping": "no"}, "config: shared_damping: must be true or false, got 'no'"),
    ({"arm_agreement": 1}, "config: arm_agreement: must be true or false, got 1"),
    ({"base_prediction": "false"}, "base_prediction: must be true or false"),
    ({"am": {"damping_level": "no"}}, "am: damping_level: must be true or false"),
    ({"fault_detection": {"enabled": 0}}, "fault_detection.enabled: must be true or false"),
    # int(inf) raised OverflowError (a traceback from coop-env evaluate --config)
    ({"fault_detection": {"freeze_cycles": float("inf")}}, "fault_detection.freeze_cycles"),
    ({"fault_detection": {"freeze_cycles": float("nan")}}, "fault_detection.freeze_cycles"),
    ({"fault_detection": {"freeze_cycles": "x"}}, "fault_detection.freeze_cycles: must be a"),
    ({"fault_detection": {"detect_time": True}}, "fault_detection.detect_time: must be a"),
    # the nested settings and task parameters took a JSON true as 1.0 (float(True)), as the
    # top-level fields no longer do: "gain": true was 500 times the default force gain
    ({"force_regulation": {"gain": True}}, "force_regulation.gain: must be a number"),
    ({"tpik2": {"lam": True}}, "tpik2: lam: must be a number, got True"),
    ({"am": {"theta": "1e-3"}}, "am: theta: must be a number"),
    ({"task_params": {"manipulability": {"mu_min": True}}}, "mu_min: must be a number"),
    ({"task_params": {"obstacle_avoidance": {"stop_time": True}}}, "stop_time: must be a"),
    ({"task_params": {"obstacle_avoidance": {"outer_y_min": "0"}}}, "outer_y_min: must be"),
    ({"task_params": {"joint_limits": {"delta": True}}}, "delta: must be a number"),
    ({"task_params": {"joint_limits": {"delta": ["0.4"] * 5}}}, "delta: must be a number"),
])
def test_errors_name_the_key(data, match):
    with pytest.raises(ValueError, match=match):
        load_config(data)


def test_missing_or_broken_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        load_config(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{mu0: 1}")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_config(bad)
    binary = tmp_path / "binary.json"  # UnicodeDecodeError's text named no file
    binary.write_bytes(b"\xff\xfe{}")
    with pytest.raises(ValueError, match="config .*binary.json: not valid JSON"):
        load_config(binary)
    with pytest.raises(ValueError, match="is a directory, not a JSON file"):
        load_config(tmp_path)


def test_level_regularization_reaches_every_solve():
    assert level_regularization()["manipulability"] == (MANIPULABILITY_LAM,
                                                         MANIPULABILITY_THETA, 1.0)
    assert MANIPULABILITY_LAM == pytest.approx(MANIPULABILITY_THETA**2)  # docs/tpik.md 4.1
    t = CooperativeYouBotTPIK(2, level_regularization={"manipulability": {"theta": 3e-4,
                                                                          "lam": 9e-8},
                                                       "joint_limits": {"lam": 0.0,
                                                                        "theta": 0.05}})
    for solver in (t.am_solver, t.coordination.tpik1, t.coordination.tpik2):
        assert 9e-8 in solver.level_lams and 3e-4 in solver.level_thetas
        assert 0.0 in solver.level_lams and 0.05 in solver.level_thetas
    am = t.hierarchy.stack("Am_velocity")
    names = list(am.level_names)
    assert am.level_lams[names.index("manipulability")] == 9e-8
    assert am.level_thetas[names.index("manipulability")] == 3e-4
    assert am.level_lams[names.index("tool_velocity")] is None  # the solver's own
    # an eta weight alone keeps the level's lam/theta and reaches every solve too
    t = CooperativeYouBotTPIK(2, level_regularization={"joint_limits": {"eta_weight": 0.5},
                                                       "manipulability": {"eta_weight": 0.7}})
    for solver in (t.am_solver, t.coordination.tpik1, t.coordination.tpik2):
        assert 0.5 in solver.level_eta_weights and 0.7 in solver.level_eta_weights
        assert MANIPULABILITY_LAM in solver.level_lams


@pytest.mark.parametrize("reg,match", [
    ({"joint_limits": {"eta_weight": -1}}, "joint_limits.*eta_weight"),
    ({"joint_limits": {"eta_weight": "x"}}, "joint_limits.*eta_weight: must be a number"),
    ({"joint_limits": {"eta": 0.1}}, "joint_limits.*'eta_weight'"),
    ({"joint_limits": {"lam": 1e-4}}, "joint_limits.*both 'lam' and 'theta'"),
    ({"tool": {"eta_weight": 0.1}}, "unknown level 'tool'"),
    # not a mapping at all: an AttributeError ('int' object has no attribute 'items') before
    (3, "level_regularization: expected a mapping"),
    ([{"lam": 1e-4}], "level_regularization: expected a mapping"),
])
def test_level_regularization_errors_name_the_level_and_key(reg, match):
    with pytest.raises(ValueError, match=match):
        level_regularization(reg)
    with pytest.raises(ValueError, match=match):  # the same from a config file's mapping
        ControllerConfig.from_dict({"level_regularization": reg})


def test_load_named_config_takes_a_profile_a_file_or_what_load_config_takes(tmp_path):
    """One resolver for every ``--config``: profile names (``smooth``), JSON paths, mappings,
    configs and None; a name that is neither a profile nor a file is an error naming it."""
    import json

    import pytest

    from baselines.experiments.episode import PROFILES, load_named_config
    from controllers.cooperation import DEFAULT_CONFIG, ControllerConfig

    smooth = json.loads(PROFILES["smooth"].read_text())
    assert load_named_config("smooth") == ControllerConfig.from_dict(smooth)
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"mu0": 0.3}))
    assert load_named_config(f).mu0 == 0.3 == load_named_config(str(f)).mu0
    assert load_named_config({"mu0": 0.3}).mu0 == 0.3
    assert load_named_config(None) is DEFAULT_CONFIG
    assert load_named_config(DEFAULT_CONFIG) is DEFAULT_CONFIG
    with pytest.raises(ValueError, match="nosuchprofile.*profile name: tuned, smooth, "
                                         "shared_damping"):
        load_named_config("nosuchprofile")


def test_the_tuned_ablation_config_is_the_tuned_profile_but_one_value():
    """docs/results/configs/tuned_tpik1_theta_1e-2.json (kcl_tuned.md's ablation) must follow
    the shipped profile: the same file but the first TPIK's theta."""
    import json
    from pathlib import Path

    from baselines.experiments.episode import PROFILES

    root = Path(__file__).resolve().parents[1]
    variant = json.loads((root / "docs/results/configs/tuned_tpik1_theta_1e-2.json").read_text())
    tuned = json.loads(PROFILES["tuned"].read_text())
    assert variant["tpik1"].pop("theta") == 0.01
    tuned["tpik1"].pop("theta")
    assert variant == tuned
