"""The paper's result figures from one of our episodes (Fig. 6 teleop, Fig. 8 obstacle).

:func:`plot_trace` takes the per-cycle trace that ``baselines.experiments.episode.run_episode``
records (``--trace`` in ``coop-env evaluate``) and draws panels (a)-(f) of the paper's Fig. 6 /
Fig. 8:

(a) the desired object velocity ``xdot_ref``; (b) the activation of the task that gets an agent
in difficulty (manipulability for teleop, obstacle avoidance for obstacle), per agent; (c), (d)
the non-cooperative tool-frame velocities ``xdot_t,i`` of agents a and b (eq. 16; one panel per
agent for N > 2); (e) the feasible cooperative velocity ``xtilde`` (eq. 18); (f) the error norms
``||xbar_t - xdot_t,i||`` that set the weights of eq. 19.

Plus a top view of the object's path (with the bases and obstacles when the trace has them) and
the internal force on each grasp. Matplotlib's Agg backend: no display needed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from baselines._cli import ArgumentParser

__all__ = ["REQUIRED_KEYS", "TWIST_LABELS", "check_trace", "plot_trace"]

#: Keys every trace must hold, with their shape in terms of T (cycles) and N (agents).
REQUIRED_KEYS: dict[str, tuple] = {
    "t": ("T",),
    "xdot_ref": ("T", 6),
    "xdot_noncoop": ("T", "N", 6),
    "xdot_coop": ("T", 6),
    "mu": ("T", "N"),
    "error_norm": ("T", "N"),
    "act_manipulability": ("T", "N"),
    "act_obstacle": ("T", "N"),
    "act_joint_limits": ("T", "N"),
    "internal_force": ("T", "N"),
    "clearance": ("T", "N"),
    "object_pos": ("T", 3),
}

#: Optional keys: ``base_pose`` (T, N, 3: x, y, psi), ``obstacles`` (K, 3: x, y, radius),
#: ``goal`` (3: the object's goal x, y, yaw) and ``agents`` (N names).
OPTIONAL_SHAPES: dict[str, tuple] = {"base_pose": ("T", "N", 3), "obstacles": ("K", 3),
                                     "goal": (3,)}

TWIST_LABELS = (r"$v_x$", r"$v_y$", r"$v_z$", r"$\omega_x$", r"$\omega_y$", r"$\omega_z$")
#: One colour per twist component, the same in every panel (matplotlib's tab10 cycle).
TWIST_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")

_SCENARIOS = {
    "teleop": ("fig6_teleop", "Figure 6: teleoperation experiment", "act_manipulability",
               "manipulability task activation function"),
    "obstacle": ("fig8_obstacle", "Figure 8: obstacle avoidance experiment", "act_obstacle",
                 "obstacle avoidance task activation function"),
}


def check_trace(trace: Mapping[str, np.ndarray]) -> tuple[int, int, dict[str, np.ndarray]]:
    """Validate a trace's keys, shapes and finiteness; return ``(T, N, arrays)``.

    Raises:
        ValueError: naming the first missing key, the key whose shape does not match
            (``t`` fixes T, ``mu`` fixes N) or the key holding NaN/inf.
    """
    if not isinstance(trace, Mapping):
        raise ValueError(f"trace must be a mapping of arrays, got {type(trace).__name__}")
    for key in REQUIRED_KEYS:
        if key not in trace:
            raise ValueError(f"trace is missing key {key!r}")
    arrays: dict[str, np.ndarray] = {}
    for key in (*REQUIRED_KEYS, *(k for k in OPTIONAL_SHAPES if k in trace)):
        try:
            arrays[key] = np.asarray(trace[key], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"trace[{key!r}] is not numeric: {exc}") from None
    t = arrays["t"]
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"trace['t'] must be 1-D with at least 2 cycles, got shape {t.shape}")
    mu = arrays["mu"]
    if mu.ndim != 2:
        raise ValueError(f"trace['mu'] must be (T, N), got shape {mu.shape}")
    T, N = t.size, mu.shape[1]
    if N < 2:
        raise ValueError(f"trace['mu'] must have N >= 2 agents, got {N}")
    sizes = {"T": T, "N": N}
    for key, spec in {**REQUIRED_KEYS, **OPTIONAL_SHAPES}.items():
        if key not in arrays:
            continue
        a = arrays[key]
        want = tuple(sizes.get(d, d) if isinstance(d, str) else d for d in spec)
        ok = a.ndim == len(want) and all(
            w == "K" or s == w for s, w in zip(a.shape, want, strict=False))
        if not ok:
            raise ValueError(f"trace[{key!r}] has shape {a.shape}, expected "
                             f"({', '.join(str(w) for w in want)}) with T={T}, N={N}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"trace[{key!r}] holds NaN or inf")
    if np.any(np.diff(t) <= 0):
        raise ValueError("trace['t'] must be strictly increasing")
    if "agents" in trace and len(trace["agents"]) != N:
        raise ValueError(f"trace['agents'] names {len(trace['agents'])} agents, expected {N}")
    return T, N, arrays


def _agent_names(trace: Mapping, N: int) -> list[str]:
    if "agents" in trace:
        return [str(a) for a in np.asarray(trace["agents"]).tolist()]
    return [f"youbot_{chr(ord('a') + i)}" for i in range(N)]


def _short(agent: str) -> str:
    """``youbot_b`` -> ``b`` (the paper's agent letters)."""
    return agent.rsplit("_", 1)[-1]


def _twist_panel(ax, t: np.ndarray, twist: np.ndarray, title: str, legend: bool) -> None:
    for k in range(6):
        ax.plot(t, twist[:, k], color=TWIST_COLORS[k], label=TWIST_LABELS[k], lw=1.2)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("[m/s], [rad/s]")
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(ncol=3, fontsize=7, loc="best")


def _agent_panel(ax, t, values, agents, title, ylabel) -> None:
    for i, a in enumerate(agents):
        ax.plot(t, values[:, i], label=f"agent {_short(a)}", lw=1.4)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    # outside the axes: inside, it tends to cover the obstacle the plot is about
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def _panels(arrays, agents, scenario) -> list[tuple[str, str, Callable]]:
    """(file stem, caption, draw(ax)) for panels (a)-(f); (c)/(d) repeat per agent for N > 2."""
    _, _, act_key, act_caption = _SCENARIOS[scenario]
    t = arrays["t"]
    panels = [("a", "(a) the desired object velocity",
               lambda ax: _twist_panel(ax, t, arrays["xdot_ref"],
                                       "(a) the desired object velocity", True)),
              ("b", f"(b) {act_caption}",
               lambda ax: _agent_panel(ax, t, arrays[act_key], agents,
                                       f"(b) {act_caption}", "activation [-]"))]
    letters = "cd" if len(agents) == 2 else [f"c{i + 1}" for i in range(len(agents))]
    for i, (a, letter) in enumerate(zip(agents, letters, strict=True)):
        cap = f"({letter}) non-cooperative tool-frame velocities for agent {_short(a)}"
        panels.append((letter, cap, lambda ax, i=i, cap=cap: _twist_panel(
            ax, t, arrays["xdot_noncoop"][:, i, :], cap, False)))
    cap_e = "(e) cooperative tool-frame velocities"
    panels.append(("e", cap_e, lambda ax: _twist_panel(ax, t, arrays["xdot_coop"], cap_e, False)))
    cap_f = "(f) norms of object velocity tracking errors"
    panels.append(("f", cap_f, lambda ax: _agent_panel(
        ax, t, arrays["error_norm"], agents, cap_f, r"$\|\bar{x}_t - \dot{x}_{t,i}\|$")))
    return panels


def _shared_twist_limits(fig_axes, arrays) -> None:
    """Same y range on every twist panel so that (c), (d), (e) compare at a glance."""
    stack = np.concatenate([arrays["xdot_ref"], arrays["xdot_coop"],
                            arrays["xdot_noncoop"].reshape(-1, 6)])
    lo, hi = float(stack.min()), float(stack.max())
    pad = 0.05 * max(hi - lo, 1e-3)
    for ax in fig_axes:
        ax.set_ylim(lo - pad, hi + pad)


def _top_view(ax, arrays, agents) -> None:
    p = arrays["object_pos"]
    ax.plot(p[:, 0], p[:, 1], "k-", lw=2, label="object")
    ax.plot(p[0, 0], p[0, 1], "ko", ms=5)
    ax.plot(p[-1, 0], p[-1, 1], "ks", ms=5)
    if "goal" in arrays:
        # the obstacle-free path of the object: the straight line from start to goal
        g = arrays["goal"]
        ax.plot([p[0, 0], g[0]], [p[0, 1], g[1]], "k:", lw=1, label="straight to goal")
        ax.plot(g[0], g[1], "k*", ms=12, label="goal")
    if "base_pose" in arrays:
        for i, a in enumerate(agents):
            b = arrays["base_pose"][:, i, :]
            ax.plot(b[:, 0], b[:, 1], lw=1.2, label=f"base {_short(a)}")
    if "obstacles" in arrays:
        from matplotlib.patches import Circle

        for k, (x, y, r) in enumerate(arrays["obstacles"]):
            ax.add_patch(Circle((x, y), r, facecolor="tab:gray", edgecolor="black", alpha=0.8,
                                zorder=3, label="obstacle" if k == 0 else None))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("top view: object path" + (", bases" if "base_pose" in arrays else ""),
                 fontsize=9)
    ax.grid(alpha=0.3)
    # outside the axes: inside, it tends to cover the obstacle the plot is about
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def plot_trace(trace: Mapping[str, np.ndarray], out_dir, scenario: str,
               *, dpi: int = 110) -> list[Path]:
    """Draw the paper's Fig. 6 (``teleop``) or Fig. 8 (``obstacle``) from one trace, as PNGs.

    Writes into ``out_dir`` (created): the combined figure ``fig6_teleop.png`` /
    ``fig8_obstacle.png`` (3 x 2 for two agents, one more row per extra agent pair), each panel
    alone (``fig8_obstacle_a.png`` ... ``_f.png``; ``_c1``, ``_c2``, ... for N > 2),
    ``<stem>_internal_force.png`` and, for the obstacle scenario, ``<stem>_top_view.png``.

    Args:
        trace: arrays by name (module ``REQUIRED_KEYS``; optional ``agents``, ``base_pose``,
            ``obstacles``), e.g. ``dict(np.load("trace.npz"))``.
        out_dir: output folder.
        scenario: ``"teleop"`` or ``"obstacle"`` (selects panel (b)'s activation).

    Returns:
        The written paths, combined figure first.

    Raises:
        ValueError: unknown scenario, or a bad trace (see :func:`check_trace`).
    """
    if scenario not in _SCENARIOS:
        raise ValueError(f"scenario must be one of {sorted(_SCENARIOS)}, got {scenario!r}")
    T, N, arrays = check_trace(trace)
    agents = _agent_names(trace, N)

    import matplotlib

    matplotlib.use("Agg")  # headless; a no-op when already Agg
    import matplotlib.pyplot as plt

    stem, suptitle, _, _ = _SCENARIOS[scenario]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    panels = _panels(arrays, agents, scenario)
    twist_letters = {"a", "e"} | {p[0] for p in panels if p[0].startswith(("c", "d"))}
    paths: list[Path] = []

    rows = (len(panels) + 1) // 2
    fig, axes = plt.subplots(rows, 2, figsize=(12, 3.2 * rows), squeeze=False)
    flat = axes.ravel()
    for ax, (_, _, draw) in zip(flat, panels, strict=False):
        draw(ax)
    for ax in flat[len(panels):]:
        ax.set_visible(False)
    _shared_twist_limits([ax for ax, p in zip(flat, panels, strict=False)
                          if p[0] in twist_letters], arrays)
    fig.suptitle(f"{suptitle} (our run, {N} agents)", fontsize=11)
    fig.tight_layout()
    path = out / f"{stem}.png"
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    paths.append(path)

    for letter, _, draw in panels:
        fig, ax = plt.subplots(figsize=(6, 3.4))
        draw(ax)
        if letter in twist_letters:
            _shared_twist_limits([ax], arrays)
            if ax.get_legend() is None:  # alone, every twist panel says which line is which
                ax.legend(ncol=3, fontsize=7, loc="best")
        fig.tight_layout()
        path = out / f"{stem}_{letter}.png"
        fig.savefig(path, dpi=dpi)
        plt.close(fig)
        paths.append(path)

    fig, ax = plt.subplots(figsize=(6, 3.4))
    _agent_panel(ax, arrays["t"], arrays["internal_force"], agents,
                 "internal force on each grasp", r"$\|f_i - \bar{f}\|$ [N]")
    fig.tight_layout()
    path = out / f"{stem}_internal_force.png"
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    paths.append(path)

    if scenario == "obstacle":
        fig, ax = plt.subplots(figsize=(8, 4.5))
        _top_view(ax, arrays, agents)
        fig.tight_layout()
        path = out / f"{stem}_top_view.png"
        fig.savefig(path, dpi=dpi, bbox_inches="tight")  # keep the outside legend
        plt.close(fig)
        paths.append(path)
    return paths


def plot_trace_file(npz_path, out_dir, scenario: str) -> list[Path]:
    """:func:`plot_trace` on a saved ``.npz`` trace (``coop-env evaluate --trace``)."""
    with np.load(npz_path, allow_pickle=False) as data:
        trace = {k: data[k] for k in data.files}
    return plot_trace(trace, out_dir, scenario)


def _synthetic_trace(T: int = 200, N: int = 2, dt: float = 0.01, seed: int = 0) -> dict:
    """A smooth, seeded trace with the exact format, for tests and for trying the plots."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    s = np.sin(2 * np.pi * t / max(t[-1], dt))[:, None]
    xdot_ref = np.zeros((T, 6))
    xdot_ref[:, 0] = 0.2 * np.clip(t / 0.5, 0, 1)
    noncoop = xdot_ref[:, None, :] + 0.02 * rng.standard_normal((T, N, 6)).cumsum(axis=0) / T
    noncoop[:, -1, 1] += 0.1 * s[:, 0]
    err = np.linalg.norm(noncoop - xdot_ref[:, None, :], axis=2)
    mu = 0.1 + err
    coop = (mu[:, :, None] * noncoop).sum(axis=1) / mu.sum(axis=1, keepdims=True)
    act = np.clip(np.c_[np.zeros(T), np.abs(s[:, 0])][:, :N], 0, 1) if N == 2 else \
        np.clip(np.abs(s) * np.linspace(0, 1, N)[None, :], 0, 1)
    obj = np.c_[np.cumsum(coop[:, 0]) * dt, np.cumsum(coop[:, 1]) * dt, np.full(T, 0.4)]
    ang = 2 * np.pi * np.arange(N) / N + np.pi / 2
    base = np.stack([np.c_[obj[:, 0] + 0.7 * np.cos(a), obj[:, 1] + 0.7 * np.sin(a),
                           np.full(T, a + np.pi)] for a in ang], axis=1)
    return {
        "t": t, "xdot_ref": xdot_ref, "xdot_noncoop": noncoop, "xdot_coop": coop, "mu": mu,
        "error_norm": err, "act_manipulability": act, "act_obstacle": act[:, ::-1].copy(),
        "act_joint_limits": 0.5 * act, "internal_force": 2.0 + 5 * err,
        "clearance": np.full((T, N), 0.5) - 0.3 * act, "object_pos": obj,
        "agents": np.array([f"youbot_{chr(ord('a') + i)}" for i in range(N)]),
        "base_pose": base, "obstacles": np.array([[0.2, -0.8, 0.15]]),
        "goal": np.array([obj[-1, 0] + 0.5, 0.0, 0.0]),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m baselines.experiments.plots TRACE.npz OUT_DIR {teleop,obstacle}``."""

    parser = ArgumentParser(description="plot a saved trace (paper Fig. 6 / Fig. 8)")
    parser.add_argument("trace")
    parser.add_argument("out_dir")
    parser.add_argument("scenario", choices=sorted(_SCENARIOS))
    args = parser.parse_args(argv)
    for p in plot_trace_file(args.trace, args.out_dir, args.scenario):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
