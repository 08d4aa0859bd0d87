"""``coop-env demo``: the paper's obstacle experiment (section 4, Fig. 7-8) in a few minutes.

Two YouBots carry a bar to a goal 4 m away; a cylinder stands on ``youbot_b``'s straight path.
The scripted cooperative policy (``ScriptedPolicy(env, "tpik")``: each agent's own TPIK, the
exchange of ``(xdot_t,i, H_i)`` over an ideal channel, the weights of eq. 19, the fusion of
eq. 17, the projection of eq. 18 and the coordinated TPIK, Algorithm 2) steers the ensemble
around the obstacle: b's obstacle activation rises, its tracking error exceeds a's, the
cooperative velocity follows b's, nobody collides and the goal is reached.

The episode runs through :func:`baselines.experiments.episode.run_episode`, so the numbers are
those of
``coop-env evaluate --scenario obstacle --policy tpik``. Written into ``--out`` (default
``out/demo``): ``summary.json`` (``{"episodes": [...], "summary": {...}}`` as
``evaluate --json`` writes, plus the run's settings, wall times and file names),
``trace.npz`` (per-cycle trace), ``fig8_obstacle.png`` and its panels (a)-(f), a top view and
the internal force (:mod:`baselines.experiments.plots`), and ``obstacle.mp4``
(:mod:`baselines.experiments.video`, unless ``--no-video``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from baselines._cli import (
    ArgumentParser,
    check_outputs,
    check_ranges,
    one_line_errors,
    output_path,
)
from baselines.experiments.video import (
    DEFAULT_FPS,
    VIDEO_HEIGHT,
    VIDEO_WIDTH,
    VideoRecorder,
    headless_gl,
)

SCENARIO = "obstacle"
POLICY = "tpik"


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _fmt(d: dict, unit: str, digits: int = 3) -> str:
    return ", ".join(f"{a} {v:.{digits}f}{unit}" for a, v in d.items())


def paper_checks(trace: dict, metrics: dict) -> dict:
    """The paper's Fig. 8 observations, measured on our trace (section 4.2).

    ``most_active``: the agent whose obstacle activation peaks highest (the paper: b);
    ``follows_struggler_share``: among the cycles in which one agent's tracking error
    ``||xbar_t - xdot_t,i||`` exceeds every other's by more than 1 mm/s, the fraction in which
    the cooperative velocity ``xtilde`` is closer to that agent's non-cooperative velocity than
    to any other agent's (eq. 19 weights the agent in difficulty more; the paper: close to 1);
    ``path_deviation_max_m``: how far the object left the straight start-goal line.
    """
    agents = [str(a) for a in np.asarray(trace["agents"]).tolist()]
    act = np.asarray(trace["act_obstacle"])
    err = np.asarray(trace["error_norm"])
    dist = np.linalg.norm(np.asarray(trace["xdot_noncoop"])
                          - np.asarray(trace["xdot_coop"])[:, None, :], axis=2)
    top2 = np.sort(err, axis=1)[:, -2:]
    struggling = top2[:, 1] - top2[:, 0] > 1e-3
    follows = np.argmin(dist, axis=1) == np.argmax(err, axis=1)
    share = float(follows[struggling].mean()) if struggling.any() else None
    return {
        "most_active": agents[int(np.argmax(act.max(axis=0)))],
        "max_act_obstacle": {a: float(v) for a, v in zip(agents, act.max(axis=0), strict=True)},
        "struggling_cycles": int(struggling.sum()),
        "follows_struggler_share": share,
        "path_deviation_max_m": metrics.get("path_deviation_max_m"),
    }


def _summary_lines(m: dict, checks: dict, files: dict[str, Path],
                   wall: dict[str, float]) -> list[str]:
    ok = "yes" if m["success"] else "NO"
    ttg = m["time_to_goal_s"]
    lines = [
        f"result (paper section 4.2, Fig. 8; policy '{POLICY}': eq. 17-19, Algorithm 2):",
        f"  goal reached: {ok}"
        + (f" in {ttg:.1f} s simulated" if ttg is not None else "")
        + f"; collision: {'YES' if m['collision'] else 'no'}; grasp broken: "
        f"{'YES' if m['grasp_broken'] else 'no'}; cooperation stopped: "
        f"{'YES' if m['cooperation_stopped'] else 'no'}"
        + "".join(f"\n    {a} stopped at {v['time_s']:.2f} s ({v['cause']})"
                  for a, v in m.get("stops", {}).items()),
        f"  min clearance to the obstacle: {_fmt(m['min_clearance_m'], ' m')}",
        f"  internal force on the grasps: max {m['internal_force_max_N']:.1f} N, "
        f"rms {m['internal_force_rms_N']:.2f} N (grasp force max "
        f"{m['grasp_force_max_N']:.1f} N, the load included)",
        f"  commanded tool velocities agree up to {m['tool_velocity_mismatch_max']:.2e} "
        "(largest ||J_t,i ydot_i - J_t,j ydot_j||)",
        f"  leader share (cycles with the largest mu): {_fmt(m['leader_share'], '', 2)}",
        f"  paper's Fig. 8: obstacle activation peaks {_fmt(checks['max_act_obstacle'], '', 2)}",
        "  while one agent's tracking error is the largest, the cooperative velocity is closest"
        " to that agent's in "
        + (f"{100 * checks['follows_struggler_share']:.0f} %"
           if checks["follows_struggler_share"] is not None else "n/a")
        + f" of {checks['struggling_cycles']} cycles",
        "  object's largest deviation from the straight line to the goal: "
        + (f"{checks['path_deviation_max_m']:.2f} m"
           if checks["path_deviation_max_m"] is not None else "n/a"),
        f"  wall time: episode {wall['episode']:.1f} s, plots {wall['plots']:.1f} s"
        + (" (video included in the episode)" if "video" in files else ""),
        "  files:",
    ]
    lines += [f"    {name:<8} {path}" for name, path in files.items()]
    return lines


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="coop-env demo", description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    parser.add_argument("--n-agents", type=int, default=2, help="number of YouBots (>= 2)")
    parser.add_argument("--no-video", action="store_true", help="skip the MP4 (faster)")
    parser.add_argument("--fps", type=float, default=DEFAULT_FPS,
                        help=f"video frames per simulated second (default {DEFAULT_FPS})")
    parser.add_argument("--max-cycles", type=int, default=None,
                        help="cut the episode after this many control cycles (quick check)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


@one_line_errors("coop-env demo")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    check_ranges(args, {"seed": (0, None, False), "n_agents": (2, None, False),
                        "max_cycles": (2, None, False),
                        "fps": (0.0, None, True)})
    check_outputs(dirs={"--out": args.out})
    headless_gl()

    from baselines.experiments.episode import make_env, run_episode
    from baselines.experiments.metrics import summarize
    from baselines.experiments.plots import plot_trace
    from controllers import ScriptedPolicy

    out = output_path(args.out, "coop-env demo", directory=True)
    env_kw = {}
    if not args.no_video:
        env_kw.update(render_mode="rgb_array", width=VIDEO_WIDTH, height=VIDEO_HEIGHT)
    env = make_env(SCENARIO, n_agents=args.n_agents, max_cycles=args.max_cycles, **env_kw)
    policy = ScriptedPolicy(env, POLICY, seed=args.seed)
    files: dict[str, Path] = {}
    video = None
    if not args.no_video:
        video = VideoRecorder(env, out / f"{SCENARIO}.mp4", fps=args.fps)
    print(f"coop-env demo: obstacle scenario, {args.n_agents} agents, policy '{POLICY}', seed "
          f"{args.seed}" + ("" if args.no_video else f", video {VIDEO_WIDTH}x{VIDEO_HEIGHT} at "
                            f"{video.fps:g} fps") + f" -> {out}/", flush=True)
    t0 = time.perf_counter()
    try:
        metrics, trace = run_episode(env, policy, seed=args.seed, record_trace=True,
                                     video=video, progress=not args.no_progress)
    finally:
        if video is not None:
            video_path = video.close()
            if video_path is not None:
                files["video"] = video_path
        env.close()
    t_episode = time.perf_counter() - t0

    trace = {k: np.asarray(v) for k, v in trace.items()}
    files["trace"] = out / "trace.npz"
    np.savez_compressed(files["trace"], **trace)
    t1 = time.perf_counter()
    figs = plot_trace(trace, out, SCENARIO)
    t_plots = time.perf_counter() - t1
    files["figure"] = figs[0]
    files["panels"] = out / f"{figs[0].stem}_*.png"
    files["top view"] = next(p for p in figs if p.stem.endswith("top_view"))

    files["summary"] = out / "summary.json"
    checks = paper_checks(trace, metrics)
    doc = {"scenario": SCENARIO, "policy": POLICY, "seed": args.seed,
           "n_agents": args.n_agents, "episodes": [metrics], "summary": summarize([metrics]),
           "paper_checks": checks,
           "wall_time_s": {"episode": t_episode, "plots": t_plots},
           "files": {k: str(v) for k, v in files.items()}}
    files["summary"].write_text(json.dumps(doc, indent=2, default=_json_default) + "\n")
    print("\n".join(_summary_lines(metrics, checks, files,
                                   {"episode": t_episode, "plots": t_plots})))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
