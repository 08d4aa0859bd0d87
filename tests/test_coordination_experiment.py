"""The sloppy-base experiment (baselines.experiments.coordination_experiment): vehicle-arm
coordination (Algorithm 1) lowers the tool position error when the base does not track its
command."""

from __future__ import annotations

import numpy as np

from baselines.experiments import coordination_experiment as ce


def test_coordination_lowers_tool_error_with_a_lagging_base():
    res = ce.run_condition(3, 0, base_time_constant=0.5, base_noise=0.0, horizon=8.0,
                           progress=False)
    c = np.array([r["mean_position_error"] for r in res["coordinated"]])
    p = np.array([r["mean_position_error"] for r in res["plain"]])
    assert np.all(c < p)  # paired, each seeded target
    table = ce.compare(res)
    assert table["mean_position_error"]["difference"] < 0
    assert table["mean_position_error"]["ci_low"] <= table["mean_position_error"]["difference"]
    assert not any(r["collision"] for arm in res.values() for r in arm)


def test_coordination_lowers_final_error_with_a_noisy_base():
    res = ce.run_condition(2, 10, base_time_constant=0.05, base_noise=0.2, horizon=10.0,
                           progress=False)
    c = np.array([r["final_position_error"] for r in res["coordinated"]])
    p = np.array([r["final_position_error"] for r in res["plain"]])
    assert np.all(c < p)


def test_table_and_cli(capsys):
    assert ce.main(["--episodes", "1", "--horizon", "1", "--noise", "0", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "| lagging (tau = 0.5 s) | mean position error [m] |" in text
    assert ce.main(["--episodes", "1", "--lag", "0", "--noise", "0"]) == 2


def test_coordination_lowers_final_position_and_attitude_error_with_a_lagging_base():
    """The whole tool pose: with a base that lags (tau = 0.5 s) the coordinated output ends
    closer to the target in position and in attitude, target by target (the README's 20-target
    table gives the CIs)."""
    res = ce.run_condition(4, 0, base_time_constant=0.5, base_noise=0.0, horizon=15.0,
                           progress=False)
    for metric in ("final_position_error", "final_attitude_error"):
        c = np.array([r[metric] for r in res["coordinated"]])
        p = np.array([r[metric] for r in res["plain"]])
        assert np.all(c < p), metric
