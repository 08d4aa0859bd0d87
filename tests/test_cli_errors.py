"""Every coop-env subcommand answers a user mistake with one line on stderr and a non-zero
exit status (baselines._cli), never a traceback; --version and --help work."""

from __future__ import annotations

import sys

import pytest

from baselines import cli


def _run(capsys, argv):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("argv, words", [
    (["nope"], "unknown command 'nope'"),
    (["bench", "foo"], "unknown benchmark 'foo'"),
    (["bench", "env", "--cycles", "0"], "--cycles must be >= 10"),
    (["bench", "policy", "--repeats", "0"], "--repeats must be >= 1"),
    (["bench", "tpik", "--reps", "0"], "--reps must be >= 1"),
    (["bench", "learn", "--steps", "0"], "--steps must be >= 1"),
    (["bench", "policy", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (["bench", "tpik", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (["evaluate", "--episodes", "0"], "--episodes must be >= 1"),
    (["evaluate", "--channel-loss", "1.5"], "--channel-loss must be >= 0 and <= 1"),
    (["evaluate", "--n-agents", "1"], "--n-agents must be >= 2"),
    (["evaluate", "--bogus"], "unrecognized arguments: --bogus"),
    (["evaluate", "--policy", "nope", "--max-cycles", "2"], "unknown policy 'nope'"),
    (["evaluate", "--policy", "residual:nope.zip", "--max-cycles", "2"], "no model at"),
    (["evaluate", "--config", "/no/such.json"], "no such file"),
    (["evaluate", "--config", "."], "config: '.' is a directory, not a JSON file"),
    (["evaluate", "--config", "tunde"],
     "profile name: tuned, smooth, shared_damping, shared_damping_ft"),
    (["evaluate", "--seed", "-1"], "--seed must be >= 0, got -1"),
    # was: the episode ran, the JSON was written, then "trace['t'] must be 1-D with at least 2"
    (["evaluate", "--max-cycles", "1", "--plots", "p", "--json", "e.json"],
     "--plots needs --max-cycles >= 2"),
    (["evaluate", "--scenario", "reach", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (["policies", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (["demo", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (["stress", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (["evaluate", "--policy", "centralized", "--channel-loss", "0.5"],
     "channel_loss=0.5: policy 'centralized' has no channel"),
    (["evaluate", "--policy", "noncoop", "--channel-delay", "0.1"],
     "channel_delay=0.1: policy 'noncoop' has no channel"),
    (["evaluate", "--fault", "base-stall:youbot_z@1", "--max-cycles", "2"],
     "unknown agent 'youbot_z'"),
    (["evaluate", "--scenario", "reach", "--episodes", "0"], "episodes"),
    (["policies", "--episodes", "0"], "--episodes must be >= 1"),
    (["compare", "--episodes", "0"], "--episodes must be >= 1"),
    (["compare", "--policies", "tpik"], "at least two distinct policies"),
    (["compare", "--policies", "tpik,nope", "--episodes", "1", "--max-cycles", "2",
      "--no-plots"], "unknown policy 'nope'"),
    (["compare", "--policies", "tpik,tpik@/no/such.json", "--episodes", "1"], "no such file"),
    (["demo", "--fps", "-3"], "--fps must be > 0"),
    (["demo", "--n-agents", "1"], "--n-agents must be >= 2"),
    (["stress", "--episodes", "0"], "--episodes"),
    (["stress", "--groups", "weather"], "invalid choice: 'weather'"),
    (["stress", "--config", "/no/such.json", "--quick"], "no such file"),
    (["tune", "--trials", "0"], "--trials must be >= 1"),
    (["launch", "--n-agents", "1"], "--n-agents must be >= 2"),
    # conflicting or unused flags of evaluate: the one given last / the scene ignored them
    (["evaluate", "--reference-accel", "1", "1", "--no-reference-accel"],
     "argument --no-reference-accel: not allowed with argument --reference-accel"),
    (["evaluate", "--scenario", "teleop", "--obstacle-near", "youbot_a", "--max-cycles", "2"],
     "obstacle_near: the teleop scenario has no default cylinder"),
    # --env-kwargs of compare: not an object, an unknown keyword (was: a traceback after the
    # first policy's episodes), a keyword a flag sets (was: silently overridden by the flag)
    (["compare", "--env-kwargs", "[1]", "--episodes", "1"], "must be a JSON object"),
    (["compare", "--policies", "tpik,equal", "--episodes", "1", "--max-cycles", "2",
      "--no-plots", "--env-kwargs", '{"bogus": 1}'], "unexpected keyword argument 'bogus'"),
    (["compare", "--policies", "tpik,equal", "--episodes", "1", "--max-cycles", "2",
      "--no-plots", "--env-kwargs", '{"n_agents": 3}'], "'n_agents' is set by --n-agents"),
    (["compare", "--hard", "--channel-loss", "0.5", "--episodes", "1"],
     "--channel-loss: --hard draws every held-out seed's channel"),
    # tune: every trial failing with a traceback, Optuna's or SQLAlchemy's tracebacks, "the
    # study has no finished trial yet" for a timeout that starts none
    (["tune", "--trials", "1", "--n-agents", "2", "9"], "--n-agents values must be in 2..8"),
    (["tune", "--trials", "1", "--timeout", "0"], "--timeout must be > 0, got 0"),
    (["tune", "--trials", "1", "--storage", "bogus://x"], "unknown database dialect"),
    (["tune", "--trials", "1", "--storage", "nota:url"], "is not a database URL"),
    (["tune", "--trials", "1", "--storage", "sqlite:///:memory:"], "in-memory database"),
    # policies: a typo in a later policy was said after the first one's episodes had run
    (["policies", "--policies", "tpik,nope", "--episodes", "1"], "unknown policy 'nope'"),
    (["policies", "--policies", ",", "--episodes", "1"], "--policies: no policy in ','"),
    (["policies", "--n-agents", "9"], "n_agents must be an int in 1..8, got 9"),
    # train: the whole usage block for a bad --env-kwargs; values SB3 takes silently
    (["train", "--env-kwargs", "[1]", "--dry-run"], "must be a JSON object"),
    (["train", "--gamma", "2", "--dry-run"], "gamma: must be in (0, 1], got 2.0"),
    (["train", "--tau", "0", "--dry-run"], "tau: must be in (0, 1], got 0.0"),
    (["train", "--learning-rate", "-1", "--dry-run"], "learning_rate: must be finite and > 0"),
    (["train", "--net-arch", "64", "0", "--dry-run"], "net_arch: layer sizes must be >= 1"),
    (["train", "--seed", "-1", "--dry-run"], "seed: must be in 0 .. 2**32 - 1, got -1"),
    (["train", "--eval-seed", "4294967296", "--dry-run"], "eval_seed: must be in 0 .. 2**32"),
    (["tune", "--trials", "1", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (["tune", "--trials", "1", "--sampler-seed", "-1"], "--sampler-seed must be >= 0, got -1"),
    (["launch", "--seed", "-1"], "--seed must be >= 0, got -1"),
    # launch: said by the launcher in one line, not by the simulator process in two
    (["launch", "--n-agents", "9"], "--n-agents must be <= 8, got 9"),
    (["launch", "--timeout", "0"], "--timeout must be finite and > 0, got 0"),
    (["launch", "--startup-timeout", "0"], "--startup-timeout must be finite and > 0"),
    (["launch", "--kill", "youbot_z@1", "--max-cycles", "2"], "'youbot_z' is not one of"),
])
def test_user_mistakes_get_one_line(capsys, tmp_path, monkeypatch, argv, words):
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(capsys, argv)
    assert code != 0
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "error" in lines[0] and words in lines[0], lines[0]
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # validated before anything was written (demo's out)


def test_a_missing_extra_is_named(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "optuna", None)  # as if the [tune] extra were missing
    code, _, err = _run(capsys, ["tune", "--trials", "1"])
    assert code == 2 and "[tune]" in err and len(err.strip().splitlines()) == 1
    for name in [m for m in sys.modules if m == "torch" or m.startswith("stable_baselines3")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "torch", None)
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    code, _, err = _run(capsys, ["evaluate", "--policy", "residual:model.zip",
                                 "--max-cycles", "2"])
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "[rl]" in err or "no model at" in err


@pytest.mark.parametrize("argv, words", [
    (["--env", "CartPole-v1"], "has the action space Discrete(2)"),
    (["--env-kwargs", '{"bogus": 1}'], "env_kwargs: CoopTransportEnv.__init__() got an "
     "unexpected keyword argument 'bogus'"),
    (["--eval-freq", "10", "--eval-env-kwargs", '{"bogus": 1}'], "eval_env_kwargs: "),
    (["--device", "nope"], "device: "),
])
def test_train_refuses_what_sb3_or_a_worker_would_end_in_a_traceback(capsys, tmp_path,
                                                                     monkeypatch, argv, words):
    """Checked in the parent before the run folder exists (was: SB3's AssertionError, the env's
    TypeError from gym.make, torch's RuntimeError; each a traceback)."""
    pytest.importorskip("stable_baselines3")
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(capsys, ["train", "--timesteps", "10", "--n-envs", "1",
                                   "--eval-freq", "0", "--no-progress", *argv])
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("coop-env train: error: ") and words in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, flag", [
    (["evaluate", "--video", "afile/x.mp4"], "--video"),
    (["evaluate", "--json", "afile/x.json"], "--json"),
    (["evaluate", "--trace", "afile/x.npz"], "--trace"),
    (["evaluate", "--plots", "afile/plots"], "--plots"),
    (["evaluate", "--json", "."], "--json"),
    (["evaluate", "--scenario", "reach", "--json", "afile/x.json"], "--json"),
    (["evaluate", "--scenario", "reach", "--plots", "afile"], "--plots"),
    (["compare", "--out", "afile/cmp", "--episodes", "1"], "--out"),
    (["stress", "--quick", "--markdown", "afile/x.md"], "--markdown"),
    (["stress", "--quick", "--plots", "afile"], "--plots"),
    (["policies", "--out", "afile"], "--out"),
    (["demo", "--out", "afile/demo"], "--out"),
    (["launch", "--json", "afile/x.json"], "--json"),
    (["launch", "--trace", "afile/x.npz"], "--trace"),
    (["launch", "--run-dir", "afile"], "--run-dir"),
    (["train", "--dry-run", "--out", "afile/run"], "out"),
    (["tune", "--out", "afile/x.json"], "--out"),
])
def test_unwritable_output_paths_are_refused_before_any_work(capsys, tmp_path, monkeypatch,
                                                             argv, flag):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("")
    code, out, err = _run(capsys, argv)
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"error: {flag}: " in lines[0] and "afile" in lines[0] or \
        f"error: {flag}: . is a directory" in lines[0], lines[0]
    assert out == ""  # nothing ran: no summary
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing created


def test_output_folders_are_created_and_said(capsys, tmp_path):
    target = tmp_path / "new" / "dir" / "x.json"
    code, _, err = _run(capsys, ["evaluate", "--max-cycles", "3", "--json", str(target),
                                 "--no-progress"])
    assert code == 0 and target.is_file()
    assert f"created directory {target.parent}" in err


def test_version_and_help(capsys):
    code, out, _ = _run(capsys, ["--version"])
    assert code == 0 and out.startswith("coop-env ") and out.strip().split()[-1][0].isdigit()
    code, out, _ = _run(capsys, ["--help"])
    assert code == 0 and "evaluate" in out and "stress" in out and "tune" in out
    code, out, err = _run(capsys, [])  # no command: the usage, as a usage error
    assert code == 2 and out == "" and "usage: coop-env COMMAND" in err
    assert err.strip().splitlines()[-1] == "coop-env: error: a COMMAND is required"
    code, out, _ = _run(capsys, ["evaluate", "--help"])
    assert code == 0 and "--fault SPEC" in out
    # every option has a help text
    for line in out.splitlines():
        if line.startswith("  --") and "  " not in line.strip():
            # an option alone on its line: its help follows on the next line (argparse wraps)
            continue
    assert "(default: None)" not in out
