"""One episode of a policy in the transport environment: the runner every experiment uses.

- :func:`make_env`: the ``coop_env`` ParallelEnv of a scenario with the experiments' defaults.
- :func:`make_policy`: a policy from its spec (``tpik``, ``equal``, ``leader-<agent>``,
  ``noncoop``, ``centralized``, ``residual:PATH``).
- :func:`run_episode`: play one seeded episode, returning its metrics
  (:mod:`baselines.experiments.metrics`) and optionally its trace
  (:mod:`baselines.experiments.trace`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from baselines.experiments.metrics import EpisodeMetrics
from baselines.experiments.trace import TraceRecorder
from coop_env.transport_env import END_REASONS

__all__ = ["POLICY_CHOICES", "PROFILES", "config_file", "load_named_config", "make_env",
           "make_policy", "run_episode", "teleop_cycles"]

POLICY_CHOICES = ("tpik", "equal", "leader-youbot_a", "leader-youbot_b", "noncoop",
                  "centralized", "residual:PATH", "mu-learned:PATH")


#: named parameter profiles of ``--config`` and of the ``tuned`` policy spec
PROFILES = {"tuned": Path(__file__).resolve().parents[1] / "pretrained" / "kcl_tuned.json",
            "smooth": Path(__file__).resolve().parents[1] / "profiles" / "smooth.json",
            "shared_damping": Path(__file__).resolve().parents[1] / "profiles"
            / "shared_damping.json",
            "shared_damping_ft": Path(__file__).resolve().parents[1] / "profiles"
            / "shared_damping_ft.json"}


def config_file(name: str) -> str:
    """A ``--config`` value: a profile name of :data:`PROFILES` or a file path."""
    path = PROFILES.get(name)
    if path is not None:
        if not path.is_file():
            raise ValueError(f"config profile {name!r}: {path} is not shipped in this tree")
        return str(path)
    return name


def load_named_config(source):
    """The ``ControllerConfig`` of a ``--config`` value: a profile name of :data:`PROFILES` or
    a JSON file path; anything else :func:`controllers.cooperation.load_config` takes (a
    mapping, a config, None for the defaults) passes through. Bad input raises ValueError
    naming it. A profile name keeps a saved config valid from any working directory."""
    from controllers.cooperation import load_config

    if isinstance(source, str | Path):
        source = config_file(str(source))
        if not Path(source).exists():  # a mistyped profile name is the likelier mistake
            raise ValueError(f"config: no such file {source!r} (a JSON file, or a profile "
                             f"name: {', '.join(PROFILES)})")
    return load_config(source)


def make_policy(spec: str, env, **kw):
    """The policy named by ``spec`` for ``env``: a :class:`controllers.ScriptedPolicy`
    (``tpik``, ``equal``, ``leader-<agent>``, ``noncoop``, ``centralized``) or, for
    ``residual:PATH``, :func:`baselines.rl.residual.make_residual_policy` ``(PATH, env, **kw)``;
    for ``mu-learned:PATH`` (every agent's own learned correction, shared parameters),
    :func:`baselines.rl.mu_correction.make_mu_correction_policy` (both need the ``[rl]``
    extra; ``PATH`` = ``zero``: the learning envs' path with zero corrections)."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"policy spec must be a non-empty string, got {spec!r}")
    if spec.startswith("residual:"):
        path = spec[len("residual:"):]
        if not path:
            raise ValueError("policy 'residual:PATH' needs a PATH")
        from baselines.rl.residual import make_residual_policy

        return make_residual_policy(path, env, **kw)
    if spec.startswith("mu-learned:"):
        path = spec[len("mu-learned:"):]
        if not path:
            raise ValueError("policy 'mu-learned:PATH' needs a PATH")
        from baselines.rl.mu_correction import make_mu_correction_policy

        return make_mu_correction_policy(path, env, **kw)
    from controllers import ScriptedPolicy

    return ScriptedPolicy(env, spec, **kw)


def teleop_cycles(control_hz: float = 100.0) -> int:
    """Control cycles of the default teleoperation profile (its whole duration)."""
    from coop_env.scenarios import DEFAULT_TELEOP_PROFILE

    return int(round(sum(d for d, _ in DEFAULT_TELEOP_PROFILE) * control_hz))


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
    for key, value in (("obstacle_near", obstacle_near),
                       ("base_time_constant", base_time_constant), ("base_noise", base_noise),
                       ("render_mode", render_mode)):
        if value is not None:
            kw[key] = value
    if max_cycles is None and scenario == "teleop" and "profile" not in kw:
        max_cycles = teleop_cycles()
    if max_cycles is not None:
        kw["max_cycles"] = int(max_cycles)
    return CoopTransportEnv(scenario, **kw)


def stop_causes(policy) -> dict[str, dict]:
    """Why and when each agent of ``policy`` that stopped cooperating stopped (its first
    cause: ``"fault: <what its monitor saw>"``, ``"timeout: <peers>"`` or ``"peer stopped:
    <peers>"``), by agent; empty when nobody stopped (and for the non-cooperative policies)."""
    out = {}
    for ag in getattr(policy, "cooperative_agents", ()):
        if ag.stop_cause is not None:
            out[ag.name] = {"cause": ag.stop_cause, "time_s": round(ag.stop_time, 6)}
    return out


def run_episode(env, policy, *, seed: int, record_trace: bool = False, video=None,
                progress: bool = False, faults=()) -> tuple[dict, dict | None]:
    """Run one episode of ``policy`` on ``env`` from ``env.reset(seed=seed)``.

    ``video``: an object with ``capture()`` (called after the reset and after every cycle),
    e.g. :class:`baselines.experiments.video.VideoRecorder`. ``faults``:
    :class:`baselines.experiments.faults.Fault` to inject; the metrics then carry
    ``"fault_reaction"`` (:meth:`~baselines.experiments.faults.FaultInjector.report`).
    Returns ``(metrics, trace)`` (``trace`` is None unless ``record_trace``)."""
    u = env.unwrapped
    agents = list(u.possible_agents)
    ix = u.obs_index
    obs, _ = env.reset(seed=seed)
    policy.reset(obs, seed=seed)
    if video is not None:
        video.capture()
    goal = np.array(obs[agents[0]][ix["goal"]])
    metrics = EpisodeMetrics(agents, u.scenario, obs[agents[0]][ix["object_pos"]], goal,
                             1.0 / float(u.control_hz))
    trace = TraceRecorder(agents, ix) if record_trace else None
    injector = None
    if faults:
        from baselines.experiments.faults import FaultInjector

        injector = FaultInjector(faults, agents, policy)
    dt = 1.0 / float(u.control_hz)
    cycle = 0
    end_reason = "max_cycles"
    bar = None
    try:
        while env.agents:
            o_prev = obs
            t = cycle * dt
            if injector is None:
                actions = policy.act(obs)
                executed = actions
            else:
                actions = policy.act(injector.observations(obs, t))
                executed = injector.actions(actions, t)
            d = policy.diagnostics
            obs, _, term, trunc, infos = env.step(executed)
            cycle += 1
            if injector is not None:
                injector.observe(t, actions, infos)
            if video is not None:
                video.capture()
            if progress:
                if bar is None:  # after the first cycle, which may pay the kernels' compile
                    from baselines._cli import progress as progress_bar

                    bar = progress_bar(total=u.max_cycles, desc=f"episode seed {seed}",
                                       unit="cycles", leave=False)
                bar.update(1)
            metrics.add(d, infos, o_prev[agents[0]][ix["object_pos"]])
            if trace is not None:
                trace.add(d, infos, o_prev)
            if any(term.values()) or any(trunc.values()):
                end_reason = END_REASONS[infos[agents[0]]["end_reason"]]
    finally:
        if bar is not None:
            bar.close()
    result = metrics.finish(end_reason, bool(getattr(policy, "stopped", False)), seed)
    result["stops"] = stop_causes(policy)
    if injector is not None:
        result["fault_reaction"] = injector.report()
    arrays = None if trace is None else trace.arrays(u.obstacles, goal)
    return result, arrays
