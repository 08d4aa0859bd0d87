"""``coop-env stress``: the cells run with the given controller parameters, and the campaign's
pairing (each cell's peak force over the same seed's baseline cell) holds."""

from __future__ import annotations

import json

import pytest

from baselines.experiments import stress as stress_mod
from baselines.experiments.episode import config_file
from controllers.cooperation import DEFAULT_CONFIG, load_config


def _record_configs(monkeypatch):
    seen = []

    def fake_evaluate(scenario, policy, episodes, seed, **kw):
        seen.append(kw["policy_kwargs"]["config"])
        eps = [{"seed": seed + k, "success": True, "collision": False, "grasp_broken": False,
                "cooperation_stopped": False,
                # a force that tells the cells apart: seed, robots and loss
                "internal_force_max_N": (1.0 + k) * kw.get("n_agents", 2)
                * (1.0 + kw.get("channel_loss", 0.0)),
                "xdot_coop_jump_max": 0.0, "fusion_age_mean_cycles": 0.0}
               for k in range(episodes)]
        return {"episodes": eps, "summary": {}}

    import baselines.experiments.evaluate as ev

    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    return seen


@pytest.mark.parametrize("profile", [None, "smooth"])
def test_every_cell_gets_the_config_with_its_own_fusion_rule(monkeypatch, profile):
    seen = _record_configs(monkeypatch)
    config = None if profile is None else load_config(config_file(profile))
    cells = stress_mod.stress(["channel", "agents"], 2, quick=True, progress=False,
                              config=config)
    assert len(seen) == len(cells) and seen
    base = DEFAULT_CONFIG if config is None else config
    for cell, cfg in zip(cells, seen, strict=True):
        assert cfg.fusion == cell["fusion"]
        assert cfg.replace(fusion=base.fusion) == base  # nothing else of the config changed
    assert {c["fusion"] for c in cells if c["group"] == "channel"} == {"consistent", "latest"}
    # each cell is paired with its grid's baseline cell, seed by seed
    for c in cells:
        want = c.get("n_agents", 2) / 2 * (1.0 + c.get("channel_loss", 0.0))
        assert c["internal_force_ratio"] == pytest.approx({"mean": want, "max": want})


def test_the_cli_runs_a_profile_and_says_so_in_the_json(tmp_path, capsys):
    out = tmp_path / "stress.json"
    code = stress_mod.main(["--groups", "agents", "--quick", "--episodes", "1",
                            "--max-cycles", "40", "--config", "smooth", "--json", str(out),
                            "--no-progress"])
    assert code == 0
    cells = json.loads(out.read_text())
    assert [(c["y"][1], c["n_agents"]) for c in cells] == [
        ("teleop", 2), ("teleop", 3), ("obstacle", 2), ("obstacle", 3)]
    assert all(c["config"] == "smooth" and len(c["episodes"]) == 1 for c in cells)
    assert "agents" in capsys.readouterr().out


def test_the_wifi_group_pairs_each_team_size_with_its_own_ideal_channel(monkeypatch):
    """The WiFi target holds per team: three robots over the link are compared with three
    robots on the ideal channel, never with two."""
    _record_configs(monkeypatch)
    cells = stress_mod.stress(["wifi"], 2, progress=False, fusions=("consistent",))
    grids = {c["grid"]: c.get("n_agents") for c in cells}
    assert grids == {"wifi (consistent fusion)": 2, "wifi (consistent fusion, 3 robots)": 3}
    for c in cells:
        # the fake force grows with robots and loss: the ratio is the loss's alone
        want = 1.0 + c.get("channel_loss", 0.0)
        assert c["internal_force_ratio"] == pytest.approx({"mean": want, "max": want})
    quick = stress_mod.build_cells(["wifi"], ("consistent",), quick=True)
    assert {c["n_agents"] for c in quick} == {2}


def test_markdown_keeps_the_page_s_text_above_the_marker(tmp_path):
    """Playing the campaign again into a results page (``--markdown``) replaces its tables and
    keeps the prose written above the marker; a file without the marker becomes the tables."""
    page = tmp_path / "stress.md"
    page.write_text("# Title\n\nProse with a table.\n\n| a |\n|---|\n\n"
                    f"{stress_mod.TABLES_MARKER}\n\nold tables\n")
    text = stress_mod.keep_preamble(page, "new tables")
    assert text.startswith("# Title\n\nProse with a table.\n\n| a |")
    assert text.endswith(f"{stress_mod.TABLES_MARKER}\n\nnew tables\n")
    assert "old tables" not in text
    page.write_text("no marker here\n")
    assert stress_mod.keep_preamble(page, "new tables") == "new tables\n"
    assert stress_mod.keep_preamble(tmp_path / "absent.md", "t") == "t\n"


def test_ft_sensor_reaches_every_cell_s_environment(monkeypatch):
    """``--ft-sensor``: every cell's environments carry the wrist sensors (so the regulation of
    controllers.cooperation.force acts, as the profile shared_damping_ft needs); without it,
    none does."""
    import baselines.experiments.evaluate as ev

    seen = []

    def fake_evaluate(scenario, policy, episodes, seed, **kw):
        seen.append(kw["env_kwargs"])
        eps = [{"seed": seed + k, "success": True, "collision": False, "grasp_broken": False,
                "cooperation_stopped": False, "internal_force_max_N": 1.0,
                "xdot_coop_jump_max": 0.0, "fusion_age_mean_cycles": 0.0}
               for k in range(episodes)]
        return {"episodes": eps, "summary": {}}

    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    cells = stress_mod.stress(["agents", "faults"], 1, quick=True, progress=False,
                              ft_sensor=True)
    assert len(seen) == len(cells) and all(kw == {"ft_sensor": True} for kw in seen)
    seen.clear()
    stress_mod.stress(["agents"], 1, quick=True, progress=False)
    assert seen and all(kw == {} for kw in seen)
    with pytest.raises(ValueError, match="ft_sensor"):
        stress_mod.stress(["agents"], 1, quick=True, progress=False, ft_sensor="yes")


def test_the_cli_s_sensors_change_what_the_cells_play(tmp_path):
    """End to end: with ``--ft-sensor`` the regulation acts in every cell, so the internal
    forces differ from the same cells without the sensors (same seeds, same profile)."""
    peaks = {}
    for flag in ([], ["--ft-sensor"]):
        out = tmp_path / f"stress{len(flag)}.json"
        code = stress_mod.main(["--groups", "agents", "--quick", "--episodes", "1",
                                "--max-cycles", "150", "--config", "shared_damping_ft",
                                "--json", str(out), "--no-progress", *flag])
        assert code == 0
        cells = json.loads(out.read_text())
        assert all(c["ft_sensor"] is bool(flag) for c in cells)
        peaks[bool(flag)] = [c["episodes"][0]["internal_force_max_N"] for c in cells]
    assert len(peaks[True]) == len(peaks[False]) == 4
    assert all(a != b for a, b in zip(peaks[True], peaks[False], strict=True))
