"""``coop-env stress``: the cooperative policy where real robots live, on seeded randomized
scenes: delayed and lossy links, three and four robots, sluggish noisy bases, faults.

::

    coop-env stress --episodes 10 --seed 300 --json out/stress/stress.json --plots out/stress

Groups (``--groups``, all by default), each a grid of cells of ``--episodes`` episodes with the
same seeds in every cell (paired comparisons):

- ``channel``: channel delay {0, 10, 20, 50, 100} ms x loss {0, 10, 30, 50} %, jitter a fifth
  of the delay, on randomized obstacle scenes; once per fusion rule of ``--fusion``
  (``consistent``, the default controller, and ``latest``, the paper's rule as it was), so the
  comparison is reproducible;
- ``wifi``: the issue's WiFi-like link (50 ms delay, 10 ms jitter, 30 % loss) against the ideal
  channel on teleop and randomized obstacle scenes, per fusion rule, with two robots and with
  three (``--quick``: two);
- ``agents``: 2, 3 and 4 robots on teleop and (randomized) obstacle scenes;
- ``bases``: base servo time constant {0.05, 0.1, 0.25} s x command noise {0, 0.01, 0.03} on
  randomized obstacle scenes;
- ``faults``: each kind of ``coop-env evaluate --fault`` at t = 5 s (and short link and sensor
  faults that should be ridden through) on randomized obstacle scenes.

Per cell: success, collision, stop and broken-grasp rates, the peak internal force (mean of the
per-episode maxima, and its ratio to the same seed's ideal-channel / two-robot / good-base
episode where the group has one), the continuity metric and, for faults, the reaction times.
``--plots`` draws heat maps of success and peak internal force per grid; ``--json`` keeps every
episode. ``--quick`` runs a reduced grid (the tests use it). ``--config`` (a profile name such as
``tuned`` or ``smooth``, or a JSON file) runs every cell with those controller parameters; the
channel grids still set the fusion rule per cell, and every other grid runs the consistent
fusion, so the grids stay comparable between configs.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from baselines._cli import (
    ArgumentParser,
    check_outputs,
    check_ranges,
    one_line_errors,
    output_path,
)
from baselines.experiments._options import add_config_option, load_controller_config

__all__ = ["GROUPS", "build_cells", "main", "run_cell", "stress"]

GROUPS = ("channel", "wifi", "agents", "bases", "faults")
FUSIONS = ("consistent", "latest")
DELAYS_MS = (0, 10, 20, 50, 100)
LOSSES = (0.0, 0.1, 0.3, 0.5)
WIFI = {"channel_delay": 0.05, "channel_jitter": 0.01, "channel_loss": 0.3}
WIFI_AGENTS = (2, 3)
BASES = {"base_time_constant": (0.05, 0.1, 0.25), "base_noise": (0.0, 0.01, 0.03)}
FAULTS = ("base-stall:youbot_b@5", "arm-stall:youbot_a:2@5", "link-down:youbot_b@5",
          "link-down:youbot_b@5+0.1", "sensor-freeze:youbot_a@5+1",
          "sensor-freeze:youbot_a@5+0.03")


def build_cells(groups: Sequence[str], fusions: Sequence[str], quick: bool = False) -> list:
    """Every cell of the campaign: dicts with ``group``, ``label``, ``scenario``, ``kind``
    (the grid it belongs to), the evaluate arguments and the fusion rule."""
    cells = []
    delays = (0, 20, 100) if quick else DELAYS_MS
    losses = (0.0, 0.3) if quick else LOSSES
    for g in groups:
        if g == "channel":
            for f in fusions:
                for d in delays:
                    for loss in losses:
                        cells.append(dict(group=g, grid=f"channel ({f} fusion)", fusion=f,
                                          scenario="obstacle", randomize=True,
                                          x=("delay [ms]", d), y=("loss [%]", int(100 * loss)),
                                          channel_delay=d / 1000.0,
                                          channel_jitter=d / 5000.0, channel_loss=loss,
                                          baseline=(d == 0 and loss == 0.0)))
        elif g == "wifi":
            # the WiFi target holds per team size: each team over the link against the same
            # team on the ideal channel (a grid per size, paired within it)
            for n in ((2,) if quick else WIFI_AGENTS):
                robots = "" if n == 2 else f", {n} robots"
                for f in fusions:
                    for sc in ("teleop", "obstacle"):
                        for wifi in (False, True):
                            cells.append(dict(group=g, grid=f"wifi ({f} fusion{robots})",
                                              fusion=f, scenario=sc, n_agents=n,
                                              randomize=sc == "obstacle", x=("scenario", sc),
                                              y=("channel", "wifi" if wifi else "ideal"),
                                              baseline=not wifi, **(WIFI if wifi else {})))
        elif g == "agents":
            for sc in ("teleop", "obstacle"):
                for n in ((2, 3) if quick else (2, 3, 4)):
                    cells.append(dict(group=g, grid="agents", fusion="consistent",
                                      scenario=sc, randomize=sc == "obstacle", n_agents=n,
                                      x=("robots", n), y=("scenario", sc), baseline=n == 2))
        elif g == "bases":
            taus = (0.05, 0.25) if quick else BASES["base_time_constant"]
            noises = (0.0, 0.03) if quick else BASES["base_noise"]
            for tau in taus:
                for noise in noises:
                    cells.append(dict(group=g, grid="bases", fusion="consistent",
                                      scenario="obstacle", randomize=True,
                                      x=("time constant [s]", tau), y=("noise", noise),
                                      base_time_constant=tau, base_noise=noise,
                                      baseline=(tau == 0.05 and noise == 0.0)))
        elif g == "faults":
            for spec in ((FAULTS[0], FAULTS[3]) if quick else FAULTS):
                cells.append(dict(group=g, grid="faults", fusion="consistent",
                                  scenario="obstacle", randomize=True, faults=[spec],
                                  x=("fault", spec), y=("", ""), baseline=False))
        else:
            raise ValueError(f"unknown group {g!r}; choose from {', '.join(GROUPS)}")
    return cells


_EVAL_KEYS = ("n_agents", "channel_delay", "channel_jitter", "channel_loss",
              "base_time_constant", "base_noise", "faults")


def run_cell(cell: dict, episodes: int, seed: int, max_cycles: int | None = None,
             config=None, env_kwargs: dict | None = None) -> dict:
    """One cell: ``evaluate`` with the cell's arguments and ``config`` (a ``ControllerConfig``;
    None: the defaults) with the cell's fusion rule, on environments built with the further
    ``env_kwargs`` (e.g. ``{"ft_sensor": True}``); returns the cell with ``episodes``
    (per-episode metrics) and ``summary``."""
    from baselines.experiments.evaluate import evaluate
    from controllers import ControllerConfig

    kw = {k: cell[k] for k in _EVAL_KEYS if k in cell}
    cfg = (ControllerConfig() if config is None else config).replace(fusion=cell["fusion"])
    res = evaluate(cell["scenario"], "tpik", episodes, seed, randomize=cell["randomize"],
                   max_cycles=max_cycles, progress=False, policy_kwargs={"config": cfg},
                   env_kwargs=dict(env_kwargs or {}), **kw)
    out = dict(cell)
    out["episodes"] = res["episodes"]
    out["summary"] = res["summary"]
    return out


def _pair_ratios(cells: list[dict]) -> None:
    """Peak internal force of each episode over the same seed's in the grid's baseline cell
    (same grid and y, or same scenario for ``agents``)."""
    for c in cells:
        base = None
        for b in cells:
            if not b["baseline"] or b["grid"] != c["grid"]:
                continue
            if c["group"] in ("agents", "wifi") and b["y" if c["group"] == "agents" else "x"] \
                    != c["y" if c["group"] == "agents" else "x"]:
                continue
            base = b
            break
        if base is None:
            c["internal_force_ratio"] = None
            continue
        ref = {e["seed"]: e["internal_force_max_N"] for e in base["episodes"]}
        r = [e["internal_force_max_N"] / ref[e["seed"]] for e in c["episodes"]
             if ref.get(e["seed"], 0.0) > 0.0]
        c["internal_force_ratio"] = {"mean": float(np.mean(r)), "max": float(np.max(r))} \
            if r else None


def _row(c: dict) -> dict:
    s = c["summary"]
    eps = c["episodes"]
    row = {"success": s["success_rate"], "collision": s["collision_rate"],
           "stopped": s["cooperation_stopped_rate"], "grasp_broken": s["grasp_broken_rate"],
           "internal_force_max_N": s["internal_force_max_N"],
           "internal_force_worst_N": float(max(e["internal_force_max_N"] for e in eps)),
           "ratio": c.get("internal_force_ratio"),
           "xdot_coop_jump_worst": s.get("worst_xdot_coop_jump"),
           "fusion_age_mean_cycles": s.get("fusion_age_mean_cycles")}
    reactions = [e["fault_reaction"] for e in eps if "fault_reaction" in e]
    if reactions:
        stops = [r["team_stop_after_s"] for r in reactions if r["team_stop_after_s"] is not None]
        row["team_stop_after_s"] = float(np.mean(stops)) if stops else None
        row["stopped_episodes"] = len(stops)
        row["internal_force_max_after_N"] = float(np.max(
            [r["internal_force_max_after_N"] for r in reactions]))
    return row


#: In a ``--markdown`` file, the text above this line is the page's own and is kept.
TABLES_MARKER = "<!-- coop-env stress: the tables below are written by the command -->"


def keep_preamble(path, tables: str) -> str:
    """What ``--markdown`` writes to ``path``: the tables, below the text that an existing file
    has above :data:`TABLES_MARKER` (so a results page keeps its prose when played again)."""
    path = Path(path)
    old = path.read_text() if path.exists() else ""
    if TABLES_MARKER in old:
        return old[:old.index(TABLES_MARKER)] + TABLES_MARKER + "\n\n" + tables + "\n"
    return tables + "\n"


def markdown(cells: list[dict]) -> str:
    """One table per grid."""
    out = []
    grids = list(dict.fromkeys(c["grid"] for c in cells))
    for g in grids:
        cs = [c for c in cells if c["grid"] == g]
        fault = cs[0]["group"] == "faults"
        head = ["fault"] if fault else [cs[0]["x"][0], cs[0]["y"][0]]
        head += ["success", "collision", "stopped", "broken grasp", "peak internal force [N]",
                 "vs baseline (mean / max)"]
        if fault:
            head += ["team stop after [s]", "peak after onset [N]"]
        else:
            head += ["jump max [m/s]", "fusion age [cycles]"]
        lines = [f"**{g}** ({len(cs[0]['episodes'])} episodes per cell)", "",
                 "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for c in cs:
            r = _row(c)
            ratio = "-" if not r["ratio"] else \
                f"{r['ratio']['mean']:.2f} / {r['ratio']['max']:.2f}"
            txt = [str(c["x"][1])] if fault else [str(c["x"][1]), str(c["y"][1])]
            txt += [f"{r['success']:.2f}", f"{r['collision']:.2f}", f"{r['stopped']:.2f}",
                    f"{r['grasp_broken']:.2f}",
                    f"{r['internal_force_max_N']:.1f} (worst {r['internal_force_worst_N']:.1f})",
                    ratio]
            if fault:
                ts = r.get("team_stop_after_s")
                txt += ["-" if ts is None else f"{ts:.2f} ({r['stopped_episodes']} eps)",
                        f"{r['internal_force_max_after_N']:.1f}"]
            else:
                j = r["xdot_coop_jump_worst"]
                txt += ["-" if j is None else f"{j:.3f}", f"{r['fusion_age_mean_cycles']:.1f}"]
            lines.append("| " + " | ".join(txt) + " |")
        out.append("\n".join(lines))
    return "\n\n".join(out)


def plot(cells: list[dict], out_dir: str | Path) -> list[Path]:
    """Heat maps of success and peak internal force per two-dimensional grid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    grids = [g for g in dict.fromkeys(c["grid"] for c in cells)
             if not g.startswith("faults")]
    # one force scale per family of grids ("channel (consistent fusion)" and "channel (latest
    # fusion)" side by side in the README must share their colours)
    family_max: dict[str, float] = {}
    for c in cells:
        fam = c["grid"].split(" (")[0]
        family_max[fam] = max(family_max.get(fam, 0.0), float(_row(c)["internal_force_max_N"]))
    for g in grids:
        cs = [c for c in cells if c["grid"] == g]
        xs = list(dict.fromkeys(c["x"][1] for c in cs))
        ys = list(dict.fromkeys(c["y"][1] for c in cs))
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        for ax, (key, title, cmap, vmax) in zip(axes, (
                ("success", "success rate", "RdYlGn", 1.0),
                ("internal_force_max_N", "peak internal force [N]", "magma_r", None)),
                strict=True):
            Z = np.full((len(ys), len(xs)), np.nan)
            for c in cs:
                Z[ys.index(c["y"][1]), xs.index(c["x"][1])] = _row(c)[key]
            top = vmax if vmax else family_max[g.split(" (")[0]]
            im = ax.imshow(Z, cmap=cmap, vmin=0.0, vmax=top, origin="lower", aspect="auto")
            for i in range(len(ys)):
                for j in range(len(xs)):
                    if np.isfinite(Z[i, j]):
                        # light text on the dark end of either colour map
                        dark = Z[i, j] / top > 0.6 if key != "success" else Z[i, j] < 0.25
                        ax.text(j, i, f"{Z[i, j]:.2f}" if key == "success" else f"{Z[i, j]:.1f}",
                                ha="center", va="center", fontsize=8,
                                color="white" if dark else "black")
            ax.set_xticks(range(len(xs)), [str(x) for x in xs])
            ax.set_yticks(range(len(ys)), [str(y) for y in ys])
            ax.set_xlabel(cs[0]["x"][0])
            ax.set_ylabel(cs[0]["y"][0])
            ax.set_title(title)
            fig.colorbar(im, ax=ax)
        fig.suptitle(f"{g}: {len(cs[0]['episodes'])} episodes per cell")
        fig.tight_layout()
        name = g.replace(",", "").replace(" ", "_").replace("(", "").replace(")", "")
        path = out_dir / f"stress_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def stress(groups: Sequence[str] = GROUPS, episodes: int = 5, seed: int = 300, *,
           fusions: Sequence[str] = FUSIONS, quick: bool = False, jobs: int = 1,
           max_cycles: int | None = None, progress: bool = True,
           config=None, ft_sensor: bool = False) -> list[dict]:
    """Run the campaign (module docstring) with the controller parameters ``config`` (a
    ``ControllerConfig``; None: the defaults), every cell with the wrist force/torque sensors
    when ``ft_sensor`` (the regulation of ``controllers.cooperation.force`` then acts); returns
    the cells with their episodes."""
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    for f in fusions:
        if f not in FUSIONS:
            raise ValueError(f"fusion {f!r}: choose from {', '.join(FUSIONS)}")
    from controllers.tpik import check_bool

    env_kwargs = {"ft_sensor": True} if check_bool("ft_sensor", ft_sensor) else None
    cells = build_cells(groups, fusions, quick)
    bar = None
    if progress:
        from baselines._cli import progress as progress_bar

        bar = progress_bar(total=len(cells), desc="stress", unit="cells")
    done = []
    try:
        if jobs > 1:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                futs = [pool.submit(run_cell, c, episodes, seed, max_cycles, config, env_kwargs)
                        for c in cells]
                for fut in futs:
                    done.append(fut.result())
                    if bar is not None:
                        bar.update(1)
        else:
            for c in cells:
                done.append(run_cell(c, episodes, seed, max_cycles, config, env_kwargs))
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    _pair_ratios(done)
    return done


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="coop-env stress", description=__doc__.split("\n\n")[0])
    p.add_argument("--groups", nargs="+", choices=GROUPS, default=list(GROUPS),
                   help="which grids to run (default: all)")
    p.add_argument("--episodes", type=int, default=5, help="episodes per cell (default: 5)")
    p.add_argument("--seed", type=int, default=300, help="first scene seed (default: 300)")
    p.add_argument("--fusion", nargs="+", choices=FUSIONS, default=list(FUSIONS),
                   help="fusion rules for the channel grids (default: both)")
    p.add_argument("--quick", action="store_true", help="a reduced grid")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default: 1)")
    p.add_argument("--max-cycles", type=int, default=None,
                   help="cap on every episode's length (default: the scenario's)")
    p.add_argument("--json", default=None, metavar="FILE", help="write every cell here")
    p.add_argument("--plots", default=None, metavar="DIR", help="heat maps into this folder")
    p.add_argument("--markdown", default=None, metavar="FILE", help="the tables, as markdown")
    add_config_option(p, "controller parameters of every cell: a profile name (tuned, smooth, "
                         "shared_damping, shared_damping_ft) or a JSON file "
                         "(controllers.cooperation.load_config); "
                         "the channel grids set the fusion rule per cell, the others run the "
                         "consistent one")
    p.add_argument("--ft-sensor", action="store_true",
                   help="wrist force/torque sensors in every cell (the env's ft_sensor): the "
                        "internal-force regulation acts, e.g. with --config shared_damping_ft")
    p.add_argument("--no-progress", action="store_true")
    return p


@one_line_errors("coop-env stress")
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    check_ranges(args, {"episodes": (1, None, False), "jobs": (1, None, False),
                        "seed": (0, None, False)})
    check_outputs({"--json": args.json, "--markdown": args.markdown}, {"--plots": args.plots})
    config = None if args.config is None else load_controller_config(args.config)
    cells = stress(args.groups, args.episodes, args.seed, fusions=args.fusion,
                   quick=args.quick, jobs=args.jobs, max_cycles=args.max_cycles,
                   progress=not args.no_progress, config=config, ft_sensor=args.ft_sensor)
    for c in cells:  # which parameters played the cells, in the JSON
        c["config"] = args.config
        c["ft_sensor"] = args.ft_sensor
    text = markdown(cells)
    print(text)
    if args.markdown:
        path = output_path(args.markdown, "coop-env stress")
        path.write_text(keep_preamble(path, text))
    if args.json:
        output_path(args.json, "coop-env stress").write_text(json.dumps(cells, indent=1,
                                                                        default=str))
    if args.plots:
        output_path(args.plots, "coop-env stress", directory=True)
        for path in plot(cells, args.plots):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
