"""``coop-env policies``: the README's six-policy table is produced by a command."""


from baselines.experiments import policy_table


def _summary(**over):
    s = {"success_rate": 1.0, "collision_rate": 0.0, "time_to_goal_s": 19.1,
         "worst_clearance_m": 0.1836, "worst_manipulability": 0.004455,
         "grasp_force_max_N": 4.22, "internal_force_max_N": 2.99, "internal_force_rms_N": 1.398,
         "tool_velocity_mismatch_max": 0.2243, "tool_velocity_mismatch_mean": 0.00577}
    s.update(over)
    return s


def test_markdown_table_rows_and_missing_time():
    table = policy_table.markdown_table({
        ("obstacle", "tpik"): _summary(),
        ("teleop", "noncoop"): _summary(time_to_goal_s=None, worst_clearance_m=100.0),
    })
    lines = table.splitlines()
    assert len(lines) == 4
    assert lines[0].count("|") == len(policy_table.COLUMNS) + 3
    row = "| obstacle | tpik | 1.00 | 0.00 | 19.1 | 0.184 | 0.0045 | 4.2 | 3.0 / 1.40 |"
    assert row in lines[2]
    # no goal in teleop and no obstacle: a dash, never 'None' or 'nan'
    assert "| teleop | noncoop | 1.00 | 0.00 | - | - |" in lines[3]


def test_cli_runs_one_short_scenario(tmp_path, capsys):
    rc = policy_table.main(["--scenario", "obstacle", "--policies", "tpik,noncoop",
                            "--episodes", "1", "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "| obstacle | tpik |" in out and "| obstacle | noncoop |" in out
    assert (tmp_path / "table.md").read_text().strip() == out.strip()


def test_rejects_zero_episodes(capsys):
    assert policy_table.main(["--episodes", "0"]) == 2
    assert "--episodes must be >= 1" in capsys.readouterr().err
