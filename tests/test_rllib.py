"""``coop-env train --engine rllib``: PPO with Ray RLlib, a shared policy, 2 env runners.

The RLlib tests need the ``[ray]`` extra; ``.ci/run`` runs them in a virtual environment of
their own (RLlib pins gymnasium) with ``COOP_ENV_REQUIRE_RLLIB=1``, which turns a missing Ray
into an error. Elsewhere they skip. The argument checks and the engine switch run everywhere.

:data:`README_SNIPPETS` are README.md's RLlib commands; the tests run them as they stand (the
cluster one with ``HEAD_IP`` = 127.0.0.1, a free port, and without the line for other machines).
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from baselines.rl import rllib, train

README_SNIPPETS = {
    "rllib-local": """
coop-env train --engine rllib --env coop_env/CoopTransport-Obstacle-v0 \\
    --env-kwargs '{"max_cycles": 50}' --num-env-runners 2 --iterations 1 \\
    --train-batch-size 200 --minibatch-size 100 --num-epochs 1 --checkpoint-every 1 \\
    --out runs/rllib
# later: two iterations in all, going on from the checkpoint (counters continue)
coop-env train --engine rllib --env coop_env/CoopTransport-Obstacle-v0 \\
    --env-kwargs '{"max_cycles": 50}' --num-env-runners 2 --iterations 2 \\
    --train-batch-size 200 --minibatch-size 100 --num-epochs 1 \\
    --resume runs/rllib/checkpoints/iter_000001 --out runs/rllib-resumed
tensorboard --logdir runs
""",
    "rllib-cluster": """
# on the head machine
ray start --head --port=6379 --num-cpus=2
# on every other machine (the project installed the same way)
ray start --address=HEAD_IP:6379
# on the head machine (or any machine of the cluster)
coop-env train --engine rllib --address HEAD_IP:6379 --num-env-runners 2 \\
    --env-kwargs '{"max_cycles": 50}' --iterations 1 --train-batch-size 200 \\
    --minibatch-size 100 --num-epochs 1 --out runs/rllib-cluster
""",
}


def _need_rllib():
    try:
        import ray.rllib  # noqa: F401
    except ImportError:
        if os.environ.get("COOP_ENV_REQUIRE_RLLIB"):
            raise
        pytest.skip("ray[rllib] not installed (pip install -e '.[rl,ray]')")


def _commands(snippet: str) -> list[list[str]]:
    """The shell commands of a snippet (comments dropped, continuation lines joined)."""
    text = snippet.replace("\\\n", " ")
    return [shlex.split(line) for line in text.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


def _bin(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def _run(cmd: list[str], cwd: Path, timeout: float = 420) -> str:
    if cmd[0] in ("coop-env", "ray"):
        cmd = [_bin(cmd[0]), *cmd[1:]]
    env = dict(os.environ, MUJOCO_GL="egl", RAY_USAGE_STATS_ENABLED="0")
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                         env=env, check=False)
    assert res.returncode == 0, f"{shlex.join(cmd)}\n{res.stdout[-3000:]}\n{res.stderr[-5000:]}"
    return res.stdout


# ------------------------------------------------------------------------------------------------
# no Ray needed


def test_engine_switch_and_argument_checks(capsys):
    assert train._split_engine(["--engine", "rllib", "--iterations", "3"]) == (
        "rllib", ["--iterations", "3"])
    assert train._split_engine(["--engine=sb3", "--env", "x"]) == ("sb3", ["--env", "x"])
    assert train._split_engine(["--timesteps", "5"]) == ("sb3", ["--timesteps", "5"])
    for argv, match in (
        (["--iterations", "0"], "iterations: must be >= 1"),
        (["--num-env-runners", "-1"], "num_env_runners: must be >= 0"),
        (["--minibatch-size", "800", "--train-batch-size", "400"], "minibatch_size"),
        (["--address", "auto", "--num-cpus", "2"], "num_cpus"),
        (["--resume", "/nonexistent/ckpt"], "resume: no checkpoint"),
        (["--gamma", "1.5"], "gamma"),
    ):
        with pytest.raises(ValueError, match=match):
            rllib.validate(rllib.parse_args(argv))
    assert train.main(["--engine", "rllib", "--iterations", "0"]) == 2
    assert "iterations: must be >= 1" in capsys.readouterr().err


def test_env_checks_before_ray_starts():
    with pytest.raises(ValueError, match="not a registered PettingZoo parallel id"):
        rllib.make_parallel_env("coop_env/Nope-v0")
    with pytest.raises(ValueError, match="env_kwargs: .*bogus"):
        rllib.make_parallel_env("coop_env/CoopTransport-Obstacle-v0", {"bogus": 1})
    kw = rllib.env_kwargs_for("coop_env/CoopTransport-Teleop-v0", {"max_cycles": 5})
    assert kw == {"max_cycles": 5, "obs_dtype": "float32"}
    assert rllib.check_shared_policy_env("coop_env/CoopTransport-Teleop-v0", kw) == [
        "youbot_a", "youbot_b"]


# ------------------------------------------------------------------------------------------------
# with Ray


@pytest.mark.rllib
def test_rllib_ppo_two_env_runners_checkpoint_resume_tensorboard(tmp_path):
    _need_rllib()
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    first, resumed, tb = _commands(README_SNIPPETS["rllib-local"])
    t0 = time.perf_counter()
    out = _run(first, tmp_path)
    print(f"one RLlib PPO iteration, 2 env runners, from the command line: "
          f"{time.perf_counter() - t0:.1f} s")
    assert "iter 1/1: 200 env steps" in out and "with 2 env runner(s)" in out
    run = tmp_path / "runs" / "rllib"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["status"] == "done" and cfg["env_steps"] == 200
    assert cfg["env_kwargs"] == {"max_cycles": 50, "obs_dtype": "float32"}
    assert cfg["agents"] == ["youbot_a", "youbot_b"] and cfg["args"]["num_env_runners"] == 2
    assert cfg["env_steps_per_s_first"] > 0
    rows = [json.loads(x) for x in (run / "progress.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1] and rows[0]["episode_len_mean"] == 50
    assert (run / "checkpoints" / "iter_000001" / "rllib_checkpoint.json").is_file()
    assert (run / "checkpoint" / "rllib_checkpoint.json").is_file()
    events = EventAccumulator(str(run / "tb"))
    events.Reload()
    tags = events.Tags()["scalars"]
    assert "coop_env/env_steps_per_s" in tags
    assert any(t.startswith("env_runners/") for t in tags)

    out = _run(resumed, tmp_path)
    assert "iter 2/2: 400 env steps" in out and "iter 1/" not in out
    cfg = json.loads((tmp_path / "runs" / "rllib-resumed" / "config.json").read_text())
    assert cfg["start_iteration"] == 1 and cfg["env_steps"] == 400
    assert tb[0] == "tensorboard"  # the README's last line: where the logs are


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.rllib
def test_rllib_on_an_existing_ray_cluster(tmp_path):
    """A Ray head started with ``ray start`` (here with --block, so that this test ends exactly
    the processes it started), then the command pointed at it with ``--address``."""
    _need_rllib()
    port = str(_free_port())
    head, _other_machines, command = (
        [a.replace("6379", port).replace("HEAD_IP", "127.0.0.1") for a in cmd]
        for cmd in _commands(README_SNIPPETS["rllib-cluster"]))
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    log = tmp_path / "ray-head.log"
    with log.open("w") as fh:  # a file, not a pipe: nobody has to keep reading it
        proc = subprocess.Popen([_bin("ray"), *head[1:], "--block", "--include-dashboard=false"],
                                stdout=fh, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while "Ray runtime started" not in log.read_text():  # printed once it accepts drivers
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
            time.sleep(0.5)
        out = _run(command, tmp_path)
        assert "iter 1/1: 200 env steps" in out
        cfg = json.loads((tmp_path / "runs" / "rllib-cluster" / "config.json").read_text())
        assert cfg["args"]["address"] == f"127.0.0.1:{port}" and cfg["status"] == "done"
    finally:
        proc.send_signal(signal.SIGTERM)  # `ray start --block` stops what it started
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)  # this test's own process group only
            proc.wait(timeout=30)
        # `ray start` noted this head as the machine's current cluster, where a bare
        # ray.init() would go; the note outlives the head: remove it when it names ours
        note = Path(os.environ.get("RAY_TMPDIR", "/tmp/ray")) / "ray_current_cluster"
        if note.is_file() and note.read_text().strip().endswith(f":{port}"):
            note.unlink()
