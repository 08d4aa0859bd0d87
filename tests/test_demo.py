"""``coop-env demo`` (short version), ``coop-env bench policy`` and ``bench learn`` smoke runs."""

import json

import numpy as np
import pytest
from conftest import needs_gl

EPISODE_KEYS = {"success", "collision", "grasp_broken", "cooperation_stopped", "time_to_goal_s",
                "min_clearance_m", "min_manipulability", "internal_force_max_N",
                "internal_force_rms_N", "tool_velocity_mismatch_max", "leader_share"}


@pytest.mark.parametrize("n_agents", [2, 3])
def test_short_demo_writes_summary_trace_and_figures(n_agents, tmp_path, capsys):
    from baselines.experiments.demo import main

    out = tmp_path / "demo"
    assert main(["--out", str(out), "--max-cycles", "40", "--no-video", "--seed", "3",
                 "--n-agents", str(n_agents), "--no-progress"]) == 0
    agents = {f"youbot_{c}" for c in "abc"[:n_agents]}
    doc = json.loads((out / "summary.json").read_text())
    assert doc["scenario"] == "obstacle" and doc["policy"] == "tpik" and doc["seed"] == 3
    ep = doc["episodes"][0]
    assert EPISODE_KEYS <= set(ep)
    assert set(ep["min_clearance_m"]) == agents
    assert doc["summary"]["success_rate"] == 0.0
    assert set(doc["paper_checks"]["max_act_obstacle"]) == agents
    assert ep["success"] is False and ep["time_to_goal_s"] is None  # 0.4 s cannot reach it
    assert ep["collision"] is False
    with np.load(out / "trace.npz") as tr:
        assert tr["t"].shape == (40,)
        assert tr["xdot_noncoop"].shape == (40, n_agents, 6)
        assert np.all(np.isfinite(tr["xdot_coop"]))
    letters = "abcdef" if n_agents == 2 else ["a", "b", "c1", "c2", "c3", "e", "f"]
    for name in ["fig8_obstacle.png", *(f"fig8_obstacle_{c}.png" for c in letters),
                 "fig8_obstacle_top_view.png"]:
        assert (out / name).read_bytes()[:4] == b"\x89PNG", name
    assert not (out / "obstacle.mp4").exists()
    text = capsys.readouterr().out
    assert "goal reached: NO" in text and "summary.json" in text and "youbot_b" in text


@needs_gl
def test_short_demo_with_video(tmp_path):
    import imageio.v2 as imageio

    from baselines.experiments.demo import main
    from baselines.experiments.video import VIDEO_HEIGHT, VIDEO_WIDTH

    out = tmp_path / "demo"
    assert main(["--out", str(out), "--max-cycles", "12", "--fps", "25", "--no-progress"]) == 0
    frames = imageio.mimread(out / "obstacle.mp4", memtest=False)
    # one frame every 4 cycles from the initial state on, plus the final state
    assert 3 <= len(frames) <= 5
    assert frames[0].shape == (VIDEO_HEIGHT, VIDEO_WIDTH, 3)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["files"]["video"].endswith("obstacle.mp4")


def test_demo_rejects_bad_arguments(tmp_path):
    from baselines.experiments.demo import main

    assert main(["--out", str(tmp_path), "--n-agents", "1"]) == 2
    assert main(["--out", str(tmp_path), "--max-cycles", "1"]) == 2


def test_bench_policy_prints_figures(capsys):
    from baselines.bench import main

    for extra in ([], ["--no-arm-agreement"]):
        assert main(["policy", "--cycles", "20", "--warmup", "10", "--repeats", "3", "--no-pin",
                     *extra]) == 0
        text = capsys.readouterr().out
        assert "raw physics" in text and "real-time factor" in text and "policy.act" in text
        # the ratio to the same run's raw physics is printed and is a sane number (the median
        # of three repeats: one repeat of 20 cycles can catch a pause of the shared machine)
        line = next(ln for ln in text.splitlines() if ln.startswith("full cycle"))
        ratio = float(line.split("=", 1)[1].split("x raw physics")[0])
        assert 1.0 < ratio < 100.0


def test_bench_learn_prints_the_learning_env_next_to_the_plain_cycle(capsys):
    from baselines.bench import main

    assert main(["learn", "--steps", "4", "--warmup", "2", "--repeats", "3", "--no-pin"]) == 0
    text = capsys.readouterr().out
    assert "agent-steps/s" in text and "plain cycle" in text and "raw physics" in text
    line = next(ln for ln in text.splitlines() if ln.startswith("ratio learning env"))
    ratio = float(line.split(":", 1)[1].split("(")[0])
    assert 0.2 < ratio < 20.0  # the same cycles: near 1 (a few steps are noisy)


def test_paper_checks_measure_who_the_cooperative_velocity_follows():
    from baselines.experiments.demo import paper_checks
    from baselines.experiments.plots import _synthetic_trace

    tr = _synthetic_trace(T=200, N=2)  # b deviates in vy; xdot_coop is the eq. 19 fusion
    checks = paper_checks(tr, {"path_deviation_max_m": 0.1})
    assert checks["most_active"] == "youbot_a"  # the synthetic act_obstacle peaks on a
    assert checks["struggling_cycles"] > 50
    assert checks["follows_struggler_share"] == 1.0  # mu_b > mu_a pulls xtilde toward b
    # a fusion that follows the agent with the small error fails the check
    tr["xdot_coop"] = tr["xdot_noncoop"][:, 0, :].copy()
    assert paper_checks(tr, {})["follows_struggler_share"] == 0.0
