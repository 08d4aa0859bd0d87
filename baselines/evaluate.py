"""``coop-env evaluate``: run a policy over seeded episodes of a scenario and report metrics.

::

    coop-env evaluate --scenario obstacle --policy tpik --episodes 5 --seed 0 \\
        --json out/obstacle_tpik.json --trace out/trace.npz --plots out/plots --video out/ep.mp4

Policies: ``tpik`` (the paper: eq. 19 weighting), ``equal``, ``leader-<agent>``, ``noncoop``,
``centralized`` (see :class:`controllers.policy.ScriptedPolicy`) and ``residual:PATH``
(:func:`baselines.residual.make_residual_policy`). ``--scenario reach`` is the single-robot
scenario of :mod:`baselines.evaluate_reach` (its own options). Episode k uses seed ``S + k``.

Per episode (``--json``): ``success`` (obstacle: goal reached; teleop: the profile ran to the
end without collision, broken grasp or cooperation stop), ``collision``, ``grasp_broken``
(a grasp overloaded), ``cooperation_stopped`` (an agent stopped on a channel time-out),
``end_reason``, ``time_to_goal_s`` (null if not reached), ``duration_s``,
``min_clearance_m`` and ``min_manipulability`` (dicts by agent), ``internal_force_max_N`` and
``internal_force_rms_N`` (norm of the grasp forces, over agents and cycles),
``squeeze_force_max_N`` and ``squeeze_force_rms_N`` (the internal part proper: norm of
``f_i - mean_j f_j``, each grasp force less an equal share of the net force on the object,
i.e. without the ~3 N per grasp that carrying the bar takes),
``tool_velocity_mismatch_max`` and ``_mean`` (largest norm of the difference between two
agents' commanded tool twists ``J_t,i ydot_i``, m/s and rad/s, the kinematic constraint of
eq. 7), ``leader_share`` (dict by agent: fraction of cycles in which it has the largest mu),
``max_act_manipulability``, ``max_act_obstacle`` (dicts by agent), ``path_deviation_max_m``
(largest lateral distance of the object from the straight start-goal line, obstacle scenario)
and ``cycles``. The summary holds means and rates.

``--trace``: an ``.npz`` of the first episode, one row per control cycle: ``t`` (T),
``xdot_ref`` (T,6), ``xdot_noncoop`` (T,N,6), ``xdot_coop`` (T,6), ``mu``, ``error_norm``,
``act_manipulability``, ``act_obstacle``, ``act_joint_limits``, ``internal_force``,
``clearance``, ``manipulability``, ``cooperating`` (each T,N), ``tool_twist_cmd`` (T,N,6),
``object_pos`` (T,3), ``base_pose`` (T,N,3), ``grasp_wrench`` (T,N,6),
``tool_velocity_mismatch`` (T), ``xdot_arm`` (T,6: the twist the arms tracked, the arm
agreement's, else ``xdot_coop``), plus ``obstacles`` (K,3), ``goal`` (3), ``agents`` (N).
Twists ``[vx vy vz wx wy wz]``, world frame; agent order ``possible_agents``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["POLICY_CHOICES", "SCENARIOS", "build_parser", "evaluate", "main", "make_env",
           "make_policy", "run_episode", "summarize"]

SCENARIOS = ("teleop", "obstacle", "reach")
POLICY_CHOICES = ("tpik", "equal", "leader-youbot_a", "leader-youbot_b", "noncoop",
                  "centralized", "residual:PATH")

#: Trace rows recorded per cycle: name -> function of (diagnostics, infos list, obs) values.
_TRACE_KEYS = ("t", "xdot_ref", "xdot_noncoop", "xdot_coop", "mu", "error_norm",
               "act_manipulability", "act_obstacle", "act_joint_limits", "internal_force",
               "clearance", "object_pos", "manipulability", "cooperating", "tool_twist_cmd",
               "base_pose", "grasp_wrench", "tool_velocity_mismatch", "xdot_arm")


def make_policy(spec: str, env, **kw):
    """The policy named by ``spec`` for ``env``: a :class:`controllers.policy.ScriptedPolicy`
    (``tpik``, ``equal``, ``leader-<agent>``, ``noncoop``, ``centralized``) or, for
    ``residual:PATH``, :func:`baselines.residual.make_residual_policy` ``(PATH, env, **kw)``."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"policy spec must be a non-empty string, got {spec!r}")
    if spec.startswith("residual:"):
        path = spec[len("residual:"):]
        if not path:
            raise ValueError("policy 'residual:PATH' needs a PATH")
        try:
            from baselines.residual import make_residual_policy
        except ImportError as exc:
            raise ImportError("policy 'residual:PATH' needs baselines.residual."
                              "make_residual_policy (the residual-learning module)") from exc
        return make_residual_policy(path, env, **kw)
    from controllers.policy import ScriptedPolicy

    return ScriptedPolicy(env, spec, **kw)


def make_env(scenario: str, *, n_agents: int = 2, randomize: bool = False,
             obstacle_near: str | None = None, base_time_constant: float | None = None,
             base_noise: float | None = None, max_cycles: int | None = None,
             render_mode: str | None = None, **env_kwargs):
    """The ``coop_env`` ParallelEnv of ``scenario`` (``teleop``/``obstacle``); ``None``
    arguments keep the environment's defaults. ``teleop`` episodes last the profile's duration
    unless ``max_cycles`` says otherwise."""
    if scenario not in ("teleop", "obstacle"):
        raise ValueError(f"scenario must be 'teleop' or 'obstacle' here, got {scenario!r}")
    from coop_env.transport_env import CoopTransportEnv

    kw = dict(env_kwargs)
    kw.update(n_agents=n_agents, randomize=randomize)
    if obstacle_near is not None:
        kw["obstacle_near"] = obstacle_near
    if base_time_constant is not None:
        kw["base_time_constant"] = base_time_constant
    if base_noise is not None:
        kw["base_noise"] = base_noise
    if render_mode is not None:
        kw["render_mode"] = render_mode
    if max_cycles is None and scenario == "teleop" and "profile" not in kw:
        from coop_env.scenarios import DEFAULT_TELEOP_PROFILE

        max_cycles = int(round(sum(d for d, _ in DEFAULT_TELEOP_PROFILE) * 100.0))
    if max_cycles is not None:
        kw["max_cycles"] = int(max_cycles)
    return CoopTransportEnv(scenario, **kw)


def _cooperation_stopped(policy) -> bool:
    agents = getattr(policy, "cooperative_agents", None)
    if agents is None:
        inner = getattr(policy, "policy", None)
        agents = getattr(inner, "cooperative_agents", None)
    return bool(agents is not None and any(a.stopped for a in agents))


def run_episode(env, policy, *, seed: int, record_trace: bool = False, video=None,
                progress: bool = False) -> tuple[dict, dict | None]:
    """Run one episode of ``policy`` on ``env`` from ``env.reset(seed=seed)``.

    ``video``: an object with ``capture()`` (called after the reset and after every cycle),
    e.g. :class:`baselines.video.VideoRecorder`. Returns ``(metrics, trace)`` (module
    docstring; ``trace`` is None unless ``record_trace``)."""
    u = env.unwrapped
    agents = list(u.possible_agents)
    n = len(agents)
    obs, infos = env.reset(seed=seed)
    policy.reset(obs, seed=seed)
    if video is not None:
        video.capture()
    dt = 1.0 / float(u.control_hz)
    goal = np.asarray(obs[agents[0]][u.obs_index["goal"]], dtype=np.float64).copy()
    start = np.asarray(obs[agents[0]][u.obs_index["object_pos"]], dtype=np.float64).copy()
    rows: dict[str, list] = {k: [] for k in _TRACE_KEYS} if record_trace else {}
    min_clear = np.full(n, np.inf)
    min_manip = np.full(n, np.inf)
    max_am = np.zeros(n)
    max_ao = np.zeros(n)
    f_max = 0.0
    f_sq = 0.0
    fi_max = 0.0
    fi_sq = 0.0
    mismatch_max = 0.0
    mismatch_sum = 0.0
    leader_count = np.zeros(n)
    dev_max = 0.0
    cycles = 0
    collision = grasp_broken = reached = False
    end_reason = "max_cycles"
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=u.max_cycles, desc=f"episode seed {seed}", unit="cycle", leave=False,
                   mininterval=0.5)
    line = goal[:2] - start[:2]
    line_len = float(np.hypot(*line))
    try:
        while env.agents:
            o_prev = obs
            actions = policy.act(obs)
            d = policy.diagnostics
            obs, _, term, trunc, infos = env.step(actions)
            cycles += 1
            if video is not None:
                video.capture()
            if bar is not None:
                bar.update(1)
            F = np.stack([np.asarray(infos[a]["grasp_wrench"][:3], dtype=np.float64)
                          for a in agents])
            forces = np.sqrt(np.einsum("ij,ij->i", F, F))
            # internal part: what is left of each grasp force after an equal share of the net
            # force on the object (the load, gravity included); sums to zero over the grasps
            Fi = F - F.mean(axis=0)
            f_int = np.sqrt(np.einsum("ij,ij->i", Fi, Fi))
            fi_max = max(fi_max, float(f_int.max()))
            fi_sq += float(f_int @ f_int)
            clear = np.array([infos[a]["clearance"] for a in agents], dtype=np.float64)
            f_max = max(f_max, float(forces.max()))
            f_sq += float(forces @ forces)
            min_clear = np.minimum(min_clear, clear)
            min_manip = np.minimum(min_manip, d.manipulability)
            max_am = np.maximum(max_am, d.act_manipulability)
            max_ao = np.maximum(max_ao, d.act_obstacle)
            mm = float(d.tool_velocity_mismatch)
            mismatch_max = max(mismatch_max, mm)
            mismatch_sum += mm
            leader_count[int(np.argmax(d.mu))] += 1
            p_obj = np.asarray(o_prev[agents[0]][u.obs_index["object_pos"]])
            if line_len > 1e-9 and u.scenario == "obstacle":
                rel = p_obj[:2] - start[:2]
                dev_max = max(dev_max, abs(line[0] * rel[1] - line[1] * rel[0]) / line_len)
            collision |= any(infos[a]["collision"] for a in agents)
            if any(term.values()) or any(trunc.values()):
                end_reason = infos[agents[0]].get("end_reason", "max_cycles")
            if record_trace:
                rows["t"].append(d.time)
                rows["xdot_ref"].append(d.xdot_ref.copy())
                rows["xdot_noncoop"].append(d.xdot_noncoop.copy())
                rows["xdot_coop"].append(d.xdot_coop.copy())
                rows["mu"].append(d.mu.copy())
                rows["error_norm"].append(d.error_norm.copy())
                rows["act_manipulability"].append(d.act_manipulability.copy())
                rows["act_obstacle"].append(d.act_obstacle.copy())
                rows["act_joint_limits"].append(d.act_joint_limits.copy())
                rows["internal_force"].append(forces)
                rows["clearance"].append(clear)
                rows["object_pos"].append(p_obj.copy())
                rows["manipulability"].append(d.manipulability.copy())
                rows["cooperating"].append(d.cooperating.copy())
                rows["tool_twist_cmd"].append(d.tool_twist_cmd.copy())
                rows["base_pose"].append(np.stack(
                    [o_prev[a][u.obs_index["base_pose"]] for a in agents]))
                rows["grasp_wrench"].append(np.stack(
                    [np.asarray(infos[a]["grasp_wrench"], dtype=np.float64) for a in agents]))
                rows["tool_velocity_mismatch"].append(mm)
                xa = getattr(d, "xdot_arm", None)
                rows["xdot_arm"].append((d.xdot_coop if xa is None else xa).copy())
    finally:
        if bar is not None:
            bar.close()
    reached = end_reason == "goal"
    grasp_broken = end_reason == "overload"
    stopped = _cooperation_stopped(policy)
    if u.scenario == "obstacle":
        success = reached
    else:
        success = end_reason == "max_cycles" and not (collision or grasp_broken or stopped)
    cycles = max(cycles, 1)
    metrics = {
        "seed": int(seed),
        "success": bool(success),
        "collision": bool(collision),
        "grasp_broken": bool(grasp_broken),
        "cooperation_stopped": bool(stopped),
        "end_reason": end_reason,
        "time_to_goal_s": cycles * dt if reached else None,
        "duration_s": cycles * dt,
        "cycles": int(cycles),
        "min_clearance_m": {a: float(v) for a, v in zip(agents, min_clear, strict=True)},
        "min_manipulability": {a: float(v) for a, v in zip(agents, min_manip, strict=True)},
        "max_act_manipulability": {a: float(v) for a, v in zip(agents, max_am, strict=True)},
        "max_act_obstacle": {a: float(v) for a, v in zip(agents, max_ao, strict=True)},
        "internal_force_max_N": f_max,
        "internal_force_rms_N": math.sqrt(f_sq / (cycles * n)),
        "squeeze_force_max_N": fi_max,
        "squeeze_force_rms_N": math.sqrt(fi_sq / (cycles * n)),
        "tool_velocity_mismatch_max": mismatch_max,
        "tool_velocity_mismatch_mean": mismatch_sum / cycles,
        "leader_share": {a: float(c / cycles) for a, c in zip(agents, leader_count,
                                                               strict=True)},
        "path_deviation_max_m": dev_max,
    }
    trace = None
    if record_trace:
        trace = {k: np.asarray(v, dtype=bool if k == "cooperating" else np.float64)
                 for k, v in rows.items()}
        trace["obstacles"] = np.asarray(getattr(u, "_obst", np.zeros((0, 3))),
                                        dtype=np.float64).reshape(-1, 3).copy()
        trace["goal"] = goal
        trace["agents"] = np.array(agents)
    return metrics, trace


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def summarize(episodes: Sequence[dict]) -> dict:
    """Means and rates over episode metrics (``run_episode``): rates of the booleans, means
    of the numbers (``time_to_goal_s`` over the episodes that reached it), per-agent means
    of the dict metrics, and the worst case of clearance and manipulability."""
    if not episodes:
        raise ValueError("summarize: no episodes")
    out: dict = {"episodes": len(episodes)}
    for key in ("success", "collision", "grasp_broken", "cooperation_stopped"):
        out[f"{key}_rate"] = float(np.mean([bool(e[key]) for e in episodes]))
    out["time_to_goal_s"] = _mean(e["time_to_goal_s"] for e in episodes)
    for key in ("duration_s", "internal_force_max_N", "internal_force_rms_N",
                "squeeze_force_max_N", "squeeze_force_rms_N",
                "tool_velocity_mismatch_max", "tool_velocity_mismatch_mean",
                "path_deviation_max_m"):
        out[key] = _mean(e[key] for e in episodes)
    for key in ("min_clearance_m", "min_manipulability", "leader_share",
                "max_act_manipulability", "max_act_obstacle"):
        agents = list(episodes[0][key])
        out[key] = {a: _mean(e[key][a] for e in episodes) for a in agents}
    out["worst_clearance_m"] = float(min(min(e["min_clearance_m"].values()) for e in episodes))
    out["worst_manipulability"] = float(min(min(e["min_manipulability"].values())
                                            for e in episodes))
    return out


def evaluate(scenario: str, policy_spec: str, episodes: int = 1, seed: int = 0, *,
             randomize: bool = False, n_agents: int = 2, obstacle_near: str | None = None,
             mu0: float | None = None, channel_loss: float = 0.0, channel_delay: float = 0.0,
             channel_jitter: float = 0.0, channel_timeout: float | None = None,
             base_time_constant: float | None = None, base_noise: float | None = None,
             max_cycles: int | None = None, record_trace: bool = False,
             video_path: str | Path | None = None, progress: bool = True,
             env_kwargs: dict | None = None, policy_kwargs: dict | None = None) -> dict:
    """Evaluate ``policy_spec`` on ``episodes`` episodes of ``scenario`` (seeds ``seed + k``).

    Returns ``{"episodes": [metrics...], "summary": summarize(...)}``, plus ``"trace"`` (the
    first episode's) when ``record_trace``. ``video_path``: an MP4 of the first episode
    (:class:`baselines.video.VideoRecorder`)."""
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    env_kwargs = dict(env_kwargs or {})
    render_mode = None
    if video_path is not None:
        # the video's frame size (CPU rendering costs ~4x more at the env's default 640x480)
        from baselines.video import VIDEO_HEIGHT, VIDEO_WIDTH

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
    results = []
    trace = None
    it = range(int(episodes))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"{scenario} {policy_spec}", unit="episode")
    try:
        for k in it:
            video = None
            if k == 0 and video_path is not None:
                try:
                    from baselines.video import VideoRecorder
                except ImportError as exc:
                    raise ImportError("--video needs baselines.video.VideoRecorder") from exc
                video = VideoRecorder(env, video_path)
            try:
                metrics, tr = run_episode(env, policy, seed=int(seed) + k,
                                          record_trace=record_trace and k == 0, video=video,
                                          progress=progress)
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="coop-env evaluate", description=__doc__.split("\n")[0])
    p.add_argument("--scenario", choices=SCENARIOS, default="obstacle")
    p.add_argument("--policy", default="tpik",
                   help="tpik | equal | leader-<agent> | noncoop | centralized | residual:PATH")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--randomize", action="store_true")
    p.add_argument("--n-agents", type=int, default=2)
    p.add_argument("--obstacle-near", default=None)
    p.add_argument("--mu0", type=float, default=None)
    p.add_argument("--squeeze", type=float, default=0.0,
                   help="eq. 20 internal-wrench request speed [m/s] (> 0 squeeze, < 0 stretch)")
    p.add_argument("--channel-loss", type=float, default=0.0)
    p.add_argument("--channel-delay", type=float, default=0.0)
    p.add_argument("--channel-jitter", type=float, default=0.0)
    p.add_argument("--channel-timeout", type=float, default=None)
    p.add_argument("--base-time-constant", type=float, default=None)
    p.add_argument("--base-noise", type=float, default=None)
    p.add_argument("--max-cycles", type=int, default=None)
    p.add_argument("--reference-accel", type=float, nargs=2, default=None,
                   metavar=("A_LIN", "A_ANG"),
                   help="limit the reference's acceleration [m/s^2, rad/s^2] (default: off)")
    p.add_argument("--no-arm-agreement", action="store_true",
                   help="Algorithm 2 exactly as the paper states it: each arm tracks the "
                        "cooperative velocity alone (default: the arm agreement)")
    p.add_argument("--json", default=None, help="write episodes + summary here")
    p.add_argument("--trace", default=None, help="write the first episode's trace (.npz)")
    p.add_argument("--plots", default=None, help="draw Fig. 6 / Fig. 8 panels into this folder")
    p.add_argument("--video", default=None, help="MP4 of the first episode")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--scenario" in argv and argv.index("--scenario") + 1 < len(argv) and \
            argv[argv.index("--scenario") + 1] == "reach" or "--scenario=reach" in argv:
        from baselines.evaluate_reach import main as reach_main

        rest = [a for i, a in enumerate(argv)
                if a != "--scenario=reach" and not (a == "--scenario" or
                                                    (i > 0 and argv[i - 1] == "--scenario"))]
        return int(reach_main(rest) or 0)
    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        print("coop-env evaluate: --episodes must be >= 1", file=sys.stderr)
        return 2
    if args.n_agents < 2:
        print("coop-env evaluate: --n-agents must be >= 2", file=sys.stderr)
        return 2
    policy_kwargs = {"squeeze": args.squeeze} if args.squeeze else {}
    if args.no_arm_agreement:
        if args.policy.startswith("residual:"):
            print("coop-env evaluate: --no-arm-agreement applies to the scripted policies",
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
            policy_kwargs=policy_kwargs,
            env_kwargs=({"reference_accel": tuple(args.reference_accel)}
                        if args.reference_accel else None))
    except ValueError as exc:
        print(f"coop-env evaluate: {exc}", file=sys.stderr)
        return 2
    trace = result.pop("trace", None)
    print(json.dumps(result["summary"], indent=2))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
    if args.trace and trace is not None:
        Path(args.trace).parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.trace, **trace)
    if args.plots and trace is not None:
        try:
            from baselines.plots import plot_trace
        except ImportError as exc:
            raise ImportError("--plots needs baselines.plots.plot_trace") from exc
        for path in plot_trace(trace, args.plots, args.scenario):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
