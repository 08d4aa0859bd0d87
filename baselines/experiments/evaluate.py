"""``coop-env evaluate``: run a policy over seeded episodes of a scenario and report metrics.

::

    coop-env evaluate --scenario obstacle --policy tpik --episodes 5 --seed 0 \\
        --json out/obstacle_tpik.json --trace out/trace.npz --plots out/plots --video out/ep.mp4

Policies: ``tpik`` (the paper: eq. 19 weighting), ``equal``, ``leader-<agent>``, ``noncoop``,
``centralized`` (:class:`controllers.ScriptedPolicy`) and ``residual:PATH``
(:func:`baselines.rl.residual.make_residual_policy`). ``--scenario reach`` is the single-robot
scenario of :mod:`baselines.experiments.evaluate_reach` (its own options). Episode k uses seed
``S + k``.

``--json``: ``{"episodes": [...], "summary": {...}}``, the per-episode metrics of
:mod:`baselines.experiments.metrics` and their means and rates. ``--trace``: an ``.npz`` of the
first episode (:mod:`baselines.experiments.trace`). ``--plots``: the paper's Fig. 6 / Fig. 8
panels (:mod:`baselines.experiments.plots`). ``--video``: an MP4 of the first episode.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from baselines._cli import (
    ArgumentParser,
    check_outputs,
    check_ranges,
    one_line_errors,
    output_path,
)
from baselines.experiments._options import (
    add_config_option,
    add_episode_options,
    load_controller_config,
)
from baselines.experiments.episode import (
    POLICY_CHOICES,
    make_env,
    make_policy,
    run_episode,
)
from baselines.experiments.metrics import summarize

__all__ = ["POLICY_CHOICES", "SCENARIOS", "build_parser", "evaluate", "main"]

SCENARIOS = ("teleop", "obstacle", "reach")


def evaluate(scenario: str, policy_spec: str, episodes: int = 1, seed: int = 0, *,
             randomize: bool = False, n_agents: int = 2, obstacle_near: str | None = None,
             mu0: float | None = None, channel_loss: float = 0.0, channel_delay: float = 0.0,
             channel_jitter: float = 0.0, channel_timeout: float | None = None,
             base_time_constant: float | None = None, base_noise: float | None = None,
             max_cycles: int | None = None, record_trace: bool = False,
             video_path: str | Path | None = None, progress: bool = True,
             env_kwargs: dict | None = None, policy_kwargs: dict | None = None,
             faults: Sequence[str] = ()) -> dict:
    """Evaluate ``policy_spec`` on ``episodes`` episodes of ``scenario`` (seeds ``seed + k``).

    Returns ``{"episodes": [metrics...], "summary": summarize(...)}``, plus ``"trace"`` (the
    first episode's) when ``record_trace``. ``video_path``: an MP4 of the first episode
    (:class:`baselines.experiments.video.VideoRecorder`). ``faults``: fault specs injected in
    every episode (:mod:`baselines.experiments.faults`)."""
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    given = [f"{k}={v}" for k, v in (("channel_loss", channel_loss),
                                     ("channel_delay", channel_delay),
                                     ("channel_jitter", channel_jitter),
                                     ("channel_timeout", channel_timeout))
             if v is not None and v != 0.0]
    if policy_spec in ("noncoop", "centralized") and given:
        # as the link-down fault: a channel these policies never use would go unnoticed
        raise ValueError(f"{', '.join(given)}: policy {policy_spec!r} has no channel (use a "
                         "cooperative policy: tpik, equal, leader-<agent>)")
    env_kwargs = dict(env_kwargs or {})
    render_mode = None
    if video_path is not None:
        # the video's frame size (CPU rendering costs ~4x more at the env's default 640x480)
        from baselines.experiments.video import VIDEO_HEIGHT, VIDEO_WIDTH

        render_mode = "rgb_array"
        env_kwargs.setdefault("width", VIDEO_WIDTH)
        env_kwargs.setdefault("height", VIDEO_HEIGHT)
    env = make_env(scenario, n_agents=n_agents, randomize=randomize,
                   obstacle_near=obstacle_near, base_time_constant=base_time_constant,
                   base_noise=base_noise, max_cycles=max_cycles, render_mode=render_mode,
                   **env_kwargs)
    kw = dict(policy_kwargs or {})
    if not policy_spec.startswith("residual:") or channel_loss or channel_delay or \
            channel_jitter:
        kw.update(channel_loss=channel_loss, channel_delay=channel_delay,
                  channel_jitter=channel_jitter)
    if mu0 is not None:
        kw["mu0"] = mu0
    if channel_timeout is not None:
        kw["channel_timeout"] = channel_timeout
    kw.setdefault("seed", int(seed))
    policy = make_policy(policy_spec, env, **kw)
    from baselines.experiments.faults import parse_fault

    parsed = [parse_fault(f, list(env.unwrapped.possible_agents)) for f in faults]
    results = []
    trace = None
    it = range(int(episodes))
    if progress:
        from baselines._cli import progress as progress_bar

        it = progress_bar(it, desc=f"{scenario} {policy_spec}", unit="episodes")
    try:
        for k in it:
            video = None
            if k == 0 and video_path is not None:
                try:
                    from baselines.experiments.video import VideoRecorder
                except ImportError as exc:
                    raise ImportError("--video needs baselines.experiments.video") from exc
                video = VideoRecorder(env, video_path)
            try:
                metrics, tr = run_episode(env, policy, seed=int(seed) + k,
                                          record_trace=record_trace and k == 0, video=video,
                                          progress=progress, faults=parsed)
            finally:
                if video is not None:
                    video.close()
            if tr is not None:
                trace = tr
            results.append(metrics)
    finally:
        env.close()
    out = {"episodes": results, "summary": summarize(results)}
    if record_trace:
        out["trace"] = trace
    return out


#: ranges of the numeric flags (baselines._cli.check_ranges)
RANGES = {"episodes": (1, None, False), "seed": (0, None, False), "n_agents": (2, None, False),
          "mu0": (0.0, None, True),
          "channel_loss": (0.0, 1.0, False), "channel_delay": (0.0, None, False),
          "channel_jitter": (0.0, None, False), "channel_timeout": (0.0, None, True),
          "base_time_constant": (0.0, None, True), "base_noise": (0.0, None, False),
          "max_cycles": (1, None, False), "reference_accel": (0.0, None, True),
          "ft_noise": (0.0, None, False), "ft_bias": (0.0, None, False)}


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="coop-env evaluate", description=__doc__.split("\n")[0])
    p.add_argument("--scenario", choices=SCENARIOS, default="obstacle",
                   help="teleop (Fig. 6), obstacle (Fig. 8) or reach (one robot; its own "
                        "options: coop-env evaluate --scenario reach --help)")
    p.add_argument("--policy", default="tpik",
                   help="tpik | equal | leader-<agent> | noncoop | centralized | residual:PATH | "
                        "mu-learned:PATH")
    add_episode_options(p, episodes_help="episodes; episode k uses seed S + k",
                        seed_help="seed S of the first episode",
                        randomize_help="draw the goal, the obstacle and the arm poses from the "
                                       "seed")
    p.add_argument("--obstacle-near", default=None, metavar="AGENT",
                   help="the robot whose path the cylinder blocks (default: the outermost on "
                        "the right of the way to the goal: youbot_b for 2-3 robots, youbot_c "
                        "for 4)")
    p.add_argument("--mu0", type=float, default=None,
                   help="eq. 19's weight floor mu0 > 0 (default: the config's, 0.01)")
    p.add_argument("--squeeze", type=float, default=0.0,
                   help="eq. 20 internal-wrench request speed [m/s] (> 0 squeeze, < 0 stretch)")
    p.add_argument("--channel-loss", type=float, default=0.0,
                   help="probability in [0, 1] that a datagram is lost, per link")
    p.add_argument("--channel-delay", type=float, default=0.0,
                   help="datagram latency [s]")
    p.add_argument("--channel-jitter", type=float, default=0.0,
                   help="extra latency drawn uniformly in [0, jitter] [s]")
    p.add_argument("--channel-timeout", type=float, default=None,
                   help="silence [s] after which the agents stop cooperating (default 0.2)")
    p.add_argument("--base-time-constant", type=float, default=None,
                   help="base velocity servo time constant [s] (default 0.05; sluggish: 0.25)")
    p.add_argument("--base-noise", type=float, default=None,
                   help="std of the noise added to every base command [m/s, rad/s] "
                        "(default 0)")
    p.add_argument("--max-cycles", type=int, default=None,
                   help="episode length limit [control cycles] (default: the scenario's)")
    # one or the other: with both, --no-reference-accel won without a word
    accel = p.add_mutually_exclusive_group()
    accel.add_argument("--reference-accel", type=float, nargs=2, default=None,
                       metavar=("A_LIN", "A_ANG"),
                       help="limit of the reference's acceleration [m/s^2, rad/s^2] (default: "
                            "the env's, 0.5 1.0)")
    accel.add_argument("--no-reference-accel", action="store_true",
                       help="the reference's raw steps (the first release's scenarios)")
    p.add_argument("--ft-sensor", action="store_true",
                   help="wrist force/torque sensors in the observation (the env's ft_sensor)")
    p.add_argument("--ft-noise", type=float, nargs=2, default=None, metavar=("SF", "ST"),
                   help="sensor noise std [N, N m] per cycle (implies --ft-sensor)")
    p.add_argument("--ft-bias", type=float, nargs=2, default=None, metavar=("BF", "BT"),
                   help="std [N, N m] of the sensor's per-episode offset (implies --ft-sensor)")
    p.add_argument("--driver-limits", action="store_true",
                   help="the arms' drivers stop each joint at the KUKA driver's soft limits "
                        "(the env's arm_limits='driver'); the scripted controller's joint-limit "
                        "task follows the env unless --config names a set")
    add_config_option(p)
    p.add_argument("--no-arm-agreement", action="store_true",
                   help="Algorithm 2 exactly as the paper states it: each arm tracks the "
                        "cooperative velocity alone (default: the arm agreement)")
    p.add_argument("--json", default=None, metavar="FILE",
                   help="write every episode's metrics and the summary here")
    p.add_argument("--trace", default=None, metavar="FILE",
                   help="write the first episode's trace (.npz)")
    p.add_argument("--plots", default=None, metavar="DIR",
                   help="draw Fig. 6 / Fig. 8 panels of the first episode into this folder")
    p.add_argument("--video", default=None, metavar="FILE", help="MP4 of the first episode")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, repeatable: base-stall:AGENT@T, "
                        "arm-stall:AGENT:JOINT@T, link-down:AGENT@T[+D], "
                        "sensor-freeze:AGENT@T[+D] (seconds); the JSON reports the reaction")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def _env_kwargs(args) -> dict:
    kw: dict = {}
    if args.reference_accel:
        kw["reference_accel"] = tuple(args.reference_accel)
    if args.no_reference_accel:
        kw["reference_accel"] = None
    if args.ft_noise or args.ft_bias:
        kw["ft_sensor"] = {k: tuple(v) for k, v in (("noise", args.ft_noise),
                                                   ("bias", args.ft_bias)) if v}
    elif args.ft_sensor:
        kw["ft_sensor"] = True
    if args.driver_limits:
        kw["arm_limits"] = "driver"
    return kw


@one_line_errors("coop-env evaluate")
def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--scenario" in argv and argv.index("--scenario") + 1 < len(argv) and \
            argv[argv.index("--scenario") + 1] == "reach" or "--scenario=reach" in argv:
        from baselines.experiments.evaluate_reach import main as reach_main

        rest = [a for i, a in enumerate(argv)
                if a != "--scenario=reach" and not (a == "--scenario" or
                                                    (i > 0 and argv[i - 1] == "--scenario"))]
        return int(reach_main(rest) or 0)
    parser = build_parser()
    args = parser.parse_args(argv)
    check_ranges(args, RANGES)
    if args.plots and args.max_cycles == 1:
        # the panels draw over time: a one-cycle trace failed only after the episode had run
        # and the JSON and trace had been written, as "trace['t'] must be 1-D with at least 2"
        parser.error("--plots needs --max-cycles >= 2 (the panels are curves over time), got 1")
    check_outputs({"--json": args.json, "--trace": args.trace, "--video": args.video},
                  {"--plots": args.plots})
    policy_kwargs = {"squeeze": args.squeeze} if args.squeeze else {}
    if args.config is not None:
        policy_kwargs["config"] = load_controller_config(args.config)
    if args.no_arm_agreement:
        if args.policy.startswith("residual:"):
            print("coop-env evaluate: error: --no-arm-agreement applies to the scripted policies",
                  file=sys.stderr)
            return 2
        policy_kwargs["arm_agreement"] = False
    if args.video:
        import os

        os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        result = evaluate(
            args.scenario, args.policy, args.episodes, args.seed, randomize=args.randomize,
            n_agents=args.n_agents, obstacle_near=args.obstacle_near, mu0=args.mu0,
            channel_loss=args.channel_loss, channel_delay=args.channel_delay,
            channel_jitter=args.channel_jitter, channel_timeout=args.channel_timeout,
            base_time_constant=args.base_time_constant, base_noise=args.base_noise,
            max_cycles=args.max_cycles, record_trace=bool(args.trace or args.plots),
            video_path=args.video, progress=not args.no_progress,
            policy_kwargs=policy_kwargs, faults=args.fault,
            env_kwargs=_env_kwargs(args))
    except ValueError as exc:
        print(f"coop-env evaluate: error: {exc}", file=sys.stderr)
        return 2
    trace = result.pop("trace", None)
    print(json.dumps(result["summary"], indent=2))
    if args.json:
        output_path(args.json, "coop-env evaluate").write_text(json.dumps(result, indent=2))
    if args.trace and trace is not None:
        # through a file object: given a name, numpy appends ".npz" where it is missing, and
        # --trace run/trace left no file of that name
        with output_path(args.trace, "coop-env evaluate").open("wb") as f:
            np.savez_compressed(f, **trace)
    if args.plots and trace is not None:
        try:
            from baselines.experiments.plots import plot_trace
        except ImportError as exc:
            raise ImportError("--plots needs baselines.experiments.plots.plot_trace") from exc
        output_path(args.plots, "coop-env evaluate", directory=True)
        for path in plot_trace(trace, args.plots, args.scenario):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
