"""``coop-env compare``: paired statistics on constructed cases with known answers, tuned-mu0
grid search and caching, the command's outputs (with stand-in episodes), and the real path."""

from __future__ import annotations

import json

import numpy as np
import pytest

from baselines.experiments import compare as cmp
from baselines.rl import residual as res


def _env():
    from coop_env.transport_env import CoopTransportEnv

    return CoopTransportEnv("obstacle", randomize=True)


class FakePolicy:
    def __init__(self, spec: str, mu0: float = 0.1) -> None:
        self.spec, self.mu0 = spec, mu0


def fake_factory(spec, env, **kw):
    return FakePolicy(spec, **{k: v for k, v in kw.items() if k == "mu0"})


def fake_runner(env, policy, seed):
    """Known per-episode metrics: the force grows with |log(mu0 / 0.5)| (best mu0: 0.5);
    ``better`` has exactly 1 N less internal force than ``tpik`` (mu0 = 0.1) on every
    scenario; time to goal is
    undefined (NaN) on failed episodes (every 5th seed fails for every policy)."""
    base = 5.0 + (seed % 7)
    ok = seed % 5 != 0
    force = base + abs(np.log(policy.mu0 / 0.5))
    if policy.spec == "better":
        force -= 1.0
    return {"success": ok, "mean_internal_force": force,
            "time_to_goal": 20.0 + 0.1 * (seed % 3) if ok else float("nan"),
            "tracking_error": 0.01 * (seed % 4), "label": "not a number"}


def _results(deltas):
    g = np.random.default_rng(1)
    y = g.uniform(3, 8, deltas.size)
    return {"tpik": {"mean_internal_force": y}, "res": {"mean_internal_force": y + deltas}}


def test_constant_improvement_has_a_degenerate_interval_and_certain_improvement():
    table, summary = cmp.comparison(_results(np.full(40, -1.0)), "tpik", n_resamples=2000)
    d = summary["metrics"]["mean_internal_force"]["difference"]["res"]
    assert d["mean"] == pytest.approx(-1.0)
    assert d["ci"] == pytest.approx([-1.0, -1.0])
    assert d["p_improvement"] == 1.0 and d["excludes_zero"]
    assert "| better |" in table


def test_symmetric_differences_give_no_difference_and_even_odds():
    deltas = np.tile([1.0, -1.0], 25)
    table, summary = cmp.comparison(_results(deltas), "tpik", n_resamples=4000)
    d = summary["metrics"]["mean_internal_force"]["difference"]["res"]
    assert d["mean"] == pytest.approx(0.0, abs=1e-12)
    assert d["ci"][0] < 0 < d["ci"][1] and not d["excludes_zero"]
    assert d["p_improvement"] == pytest.approx(0.5)
    # the CI of a mean of +-1 with n = 50: half-width ~ 1.96 / sqrt(50)
    assert d["ci"][1] == pytest.approx(1.96 / np.sqrt(50), rel=0.15)
    assert "no difference" in table


def test_worse_policy_is_called_worse():
    _, summary = cmp.comparison(_results(np.linspace(0.5, 1.5, 30)), "tpik", n_resamples=2000)
    d = summary["metrics"]["mean_internal_force"]["difference"]["res"]
    assert d["mean"] == pytest.approx(1.0) and d["ci"][0] > 0 and d["p_improvement"] == 0.0


def test_tuned_mu0_grid_search_picks_the_known_best_and_caches(tmp_path):
    cache = tmp_path / "tuned_mu0.json"
    seeds = res.train_seeds(6)
    out = cmp.tune_mu0(_env, [0.05, 0.2, 0.5, 2.0], seeds, runner=fake_runner,
                       factory=fake_factory, cache=cache, settings={"a": 1})
    assert out["mu0"] == 0.5 and cache.exists()

    def boom(*a, **k):
        raise AssertionError("the cached result must be reused")

    again = cmp.tune_mu0(_env, [0.05, 0.2, 0.5, 2.0], seeds, runner=boom,
                         factory=fake_factory, cache=cache, settings={"a": 1})
    assert again["mu0"] == 0.5
    with pytest.raises(ValueError, match="training"):
        cmp.tune_mu0(_env, [0.1], [1, 3], runner=fake_runner, factory=fake_factory)
    with pytest.raises(ValueError, match="grid"):
        cmp.tune_mu0(_env, [0.0], seeds, runner=fake_runner, factory=fake_factory)


def test_compare_command_writes_table_summary_and_plots(tmp_path):
    out = tmp_path / "cmp"
    rc = cmp.main(["--episodes", "20", "--policies", "tpik,tuned-mu0,better", "--out", str(out),
                   "--tune-episodes", "4", "--tune-grid", "0.1", "0.5", "--n-resamples",
                   "1000"], runner=fake_runner, factory=fake_factory)
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == res.heldout_seeds(20) and summary["tuned_mu0"] == 0.5
    force = summary["metrics"]["mean_internal_force"]["difference"]
    assert force["better"]["mean"] == pytest.approx(-1.0)
    assert force["better"]["ci"] == pytest.approx([-1.0, -1.0])
    # tuned-mu0 (0.5) saves |log(0.1 / 0.5)| on every scenario; time_to_goal: finite pairs only
    assert force["tuned-mu0"]["mean"] == pytest.approx(-np.log(5.0))
    assert force["tuned-mu0"]["p_improvement"] == 1.0
    ttg = summary["metrics"]["time_to_goal"]["difference"]["better"]
    assert ttg["n"] == sum(1 for s in res.heldout_seeds(20) if s % 5 != 0)
    table = (out / "table.md").read_text()
    assert "mean_internal_force" in table and "label" not in table
    for m in ("success", "mean_internal_force", "time_to_goal"):
        assert (out / f"paired_{m}.png").stat().st_size > 1000
        assert (out / f"box_{m}.png").exists()
    episodes = json.loads((out / "episodes.json").read_text())
    assert [e["seed"] for e in episodes["better"]] == summary["seeds"]
    assert episodes["tpik"][0]["conditions"] == res.episode_conditions(summary["seeds"][0])


@pytest.mark.parametrize("argv, msg", [
    (["--policies", "tpik"], "at least two"),
    (["--policies", "tpik,better", "--baseline", "equal"], "baseline"),
    (["--policies", "tpik,better", "--episodes", "0"], "--episodes must be >= 1"),
    (["--policies", "tpik,better", "--names", "rule"], "names"),
    (["--policies", "tpik,better", "--names", "a,a"], "names"),
])
def test_compare_rejects_bad_arguments(tmp_path, argv, msg, capsys):
    assert cmp.main([*argv, "--out", str(tmp_path)], runner=fake_runner,
                    factory=fake_factory) == 2
    assert msg in capsys.readouterr().err


def test_compare_names_label_the_table_and_plots(tmp_path):
    out = tmp_path / "cmp"
    assert cmp.main(["--episodes", "10", "--policies", "tpik,better", "--names",
                     "rule,learned", "--out", str(out), "--n-resamples", "500", "--no-plots"],
                    runner=fake_runner, factory=fake_factory) == 0
    table = (out / "table.md").read_text()
    assert "| learned | 10 |" in table and "| better | 10 |" not in table
    assert "policy - rule" in table
    summary = json.loads((out / "summary.json").read_text())
    assert summary["names"] == ["rule", "learned"]
    assert summary["metrics"]["mean_internal_force"]["difference"]["learned"]["mean"] == \
        pytest.approx(-1.0)


def test_real_path_residual_zero_equals_tpik_and_tuned_mu0_runs(tmp_path):
    """The real evaluation (baselines.experiments.evaluate.run_episode) behind the command: short
    episodes; residual:zero must give exactly tpik's metrics (a zero paired difference)."""
    out = tmp_path / "real"
    rc = cmp.main(["--episodes", "2", "--max-cycles", "120", "--policies",
                   "tpik,residual:zero,tuned-mu0", "--tune-episodes", "1", "--tune-grid", "0.01",
                   "0.1", "--n-resamples", "200", "--no-plots", "--out", str(out)])
    assert rc == 0
    episodes = json.loads((out / "episodes.json").read_text())
    assert episodes["residual:zero"] == episodes["tpik"]
    assert all(e["mean_internal_force"] > 0 for e in episodes["tpik"])
    summary = json.loads((out / "summary.json").read_text())
    force = summary["metrics"]["mean_internal_force"]["difference"]["residual:zero"]
    assert force["mean"] == 0.0 and force["ci"] == [0.0, 0.0]
    tuned = json.loads((out / "tuned_mu0.json").read_text())
    assert tuned["mu0"] in (0.01, 0.1) and tuned["settings"]["seeds"] == [0]
    from controllers.cooperation import DEFAULT_CONFIG

    DEFAULT_MU0 = DEFAULT_CONFIG.mu0

    if tuned["mu0"] == DEFAULT_MU0:  # the tuned rule at the default mu0 is the rule itself
        assert episodes["tuned-mu0"] == episodes["tpik"]


def test_default_obstacle_band_passes_where_the_fixed_band_collides(tmp_path):
    """Held-out hard scene 91 with three robots (sluggish noisy bases, tau 0.15 s, a lossy
    delayed link): with the paper's fixed obstacle band (``stop_time`` 0) a base reaches the
    cylinder (the one collision in these 50 scenes, by 0.5 mm; three before the base
    prediction, docs/results/obstacle_safety.md); the default band, which grows with the base's
    approach speed, keeps clear and reaches the goal. Since the wrist pitch's 0.4 rad
    joint-limit band it keeps only 3.1 mm here (4.1 cm with the previous 0.25 rad band: the
    scene is a near miss either way, docs/results/continuity.md), so the margins below are
    tight but on both sides of the measured clearances, not on the contact itself."""
    from pathlib import Path

    fixed = f"tpik@{Path(__file__).parents[1] / 'docs/results/configs/stop_time_0.json'}"
    assert cmp.main(["--hard", "--n-agents", "3", "--episodes", "1", "--seed", "45",
                     "--policies", f"tpik,{fixed}", "--out", str(tmp_path), "--no-plots"]) == 0
    eps = json.loads((tmp_path / "episodes.json").read_text())
    default, paper = eps["tpik"][0], eps[fixed][0]
    assert default["seed"] == paper["seed"] == 91
    assert paper["collision"] and paper["min_clearance"] < 0.001  # measured -0.0005 m
    assert default["success"] and not default["collision"] and default["min_clearance"] > 0.002


def test_outer_pass_rows_take_the_team_past_a_cylinder_in_the_arm_s_span(tmp_path):
    """Held-out sloppy-base scene 3 (two robots): the cylinder's axis lies between youbot_b's
    base centre and its gripper. Without the outer-pass rows (the previous release) the
    vehicle row pushes the base outward, the arm row pushes it back, and the team stops in
    front of the cylinder until the time limit; with them (the default) the team shifts
    toward the object's side and reaches the goal in the usual time, without contact
    (docs/results/obstacle_safety.md)."""
    from pathlib import Path

    off = f"tpik@{Path(__file__).parents[1] / 'docs/results/configs/outer_pass_off.json'}"
    assert cmp.main(["--scenario", "obstacle", "--randomize", "--imperfect", "--episodes", "1",
                     "--seed", "1", "--max-cycles", "2600", "--policies", f"tpik,{off}",
                     "--out", str(tmp_path), "--no-plots"]) == 0
    eps = json.loads((tmp_path / "episodes.json").read_text())
    default, before = eps["tpik"][0], eps[off][0]
    assert default["seed"] == before["seed"] == 3
    assert before["end_reason"] == "max_cycles" and not before["collision"]
    assert default["success"] and default["time_to_goal"] < 22.0
    assert not default["collision"] and default["min_clearance"] > 0.1


def test_pooled_halves_give_the_whole_run_s_table(tmp_path):
    """scripts/pool_episodes.py: the two halves of a run (seeds split over two processes),
    pooled, give the whole run's paired table; a policy from other seeds is refused; a bare
    run folder re-bases the whole run."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "pool_episodes", Path(__file__).parents[1] / "scripts" / "pool_episodes.py")
    pool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pool)
    runs = {}
    for name, argv in (("whole", ["--episodes", "10", "--seed", "0"]),
                       ("a", ["--episodes", "5", "--seed", "0"]),
                       ("b", ["--episodes", "5", "--seed", "5"]),
                       ("other", ["--episodes", "10", "--seed", "3"])):
        runs[name] = tmp_path / name
        assert cmp.main([*argv, "--policies", "tpik,better", "--out", str(runs[name]),
                         "--no-plots"], runner=fake_runner, factory=fake_factory) == 0
    a, b = runs["a"], runs["b"]
    assert pool.main([str(tmp_path / "pooled"), "tpik", f"tpik={a}:tpik+{b}:tpik",
                      f"better={a}:better+{b}:better"]) == 0
    pooled = (tmp_path / "pooled" / "table_vs_tpik.md").read_text().strip()
    whole = (runs["whole"] / "table.md").read_text().strip()
    assert whole.endswith(pooled)
    assert pool.main([str(tmp_path / "bad"), "tpik", f"tpik={a}:tpik+{b}:tpik",
                      f"better={runs['other']}:better"]) == 2
    # a bare run folder: the whole run against another baseline, nothing played again
    assert pool.main([str(tmp_path / "rebased"), "better", str(runs["whole"])]) == 0
    rebased = (tmp_path / "rebased" / "table_vs_better.md").read_text()
    assert "| tpik | 10 |" in rebased and "| better | 10 |" not in rebased


def test_pool_episodes_names_a_missing_run_folder(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "pool_episodes", Path(__file__).parents[1] / "scripts" / "pool_episodes.py")
    pool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pool)
    missing = tmp_path / "nowhere"
    assert pool.main([str(tmp_path / "o"), "tpik", str(missing)]) == 2
    assert "no such folder of a coop-env compare run" in capsys.readouterr().err
    assert pool.main([str(tmp_path / "o"), "tpik", str(tmp_path)]) == 2  # no episodes.json
    assert f"{tmp_path / 'episodes.json'} does not exist" in capsys.readouterr().err
    assert pool.main([str(tmp_path / "o"), "tpik", f"a={missing}:tpik"]) == 2
    assert f"a: {missing / 'episodes.json'} does not exist" in capsys.readouterr().err


def test_joint_stop_survey_finds_the_arm_driven_into_its_stop():
    """scripts/joint_stop_survey.py (docs/results/joint_stops.md): three robots, seed 600,
    youbot_c's wrist pitch reaches its upper mechanical stop at 2.59 s while the coordinated
    TPIK, with the cooperative velocity above the joint limits, still commands it upward."""
    import importlib.util
    from pathlib import Path

    from controllers.cooperation import ControllerConfig

    spec = importlib.util.spec_from_file_location(
        "joint_stop_survey", Path(__file__).parents[1] / "scripts" / "joint_stop_survey.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    # without the joint-stop cost (the default since, which keeps the arms off their stops)
    r = mod.survey(600, 3, ControllerConfig(joint_stop_cost=0.0), 0.003, max_cycles=270)
    assert list(r["joint_stops"]) == ["youbot_c:4"]
    hit = r["joint_stops"]["youbot_c:4"]
    assert 2.5 < hit["t"] < 2.7 and hit["commanded_rate"] > 0.1  # upward, into the stop
    with pytest.raises(SystemExit):
        mod.main(["--n-agents", "5"])


def test_the_joint_stop_cost_keeps_the_arms_off_their_stops_and_lowers_the_peak():
    """docs/results/joint_stops.md, "The joint-stop cost": three robots, seed 600, the first
    9 s. Without the cost youbot_c's wrist pitch (2.59 s) and shoulder (8.59 s) are driven
    into their stops and the internal force peaks at 24.6 N (8.65 s); with it (the default)
    no joint is driven into its stop and the peak is lower."""
    import importlib.util
    from pathlib import Path

    from controllers.cooperation import ControllerConfig

    spec = importlib.util.spec_from_file_location(
        "joint_stop_survey", Path(__file__).parents[1] / "scripts" / "joint_stop_survey.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    base = mod.survey(600, 3, ControllerConfig(joint_stop_cost=0.0), 0.003, max_cycles=900)
    cost = mod.survey(600, 3, None, 0.003, max_cycles=900)
    assert {"youbot_c:2", "youbot_c:4"} <= set(base["joint_stops"])
    assert base["joint_stops"]["youbot_c:2"]["commanded_rate"] < -0.3  # down, into the stop
    assert all(abs(hit["commanded_rate"]) < 0.05 for hit in cost["joint_stops"].values())
    assert cost["peak_internal_force_N"] < 0.8 * base["peak_internal_force_N"]
