"""Paper Fig. 6 / Fig. 8 panels from a trace (baselines.experiments.plots)."""

import numpy as np
import pytest

from baselines.experiments.plots import REQUIRED_KEYS, _synthetic_trace, check_trace, plot_trace

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _read_png(path):
    import matplotlib.image as mpimg

    assert path.read_bytes()[:8] == PNG_MAGIC
    return mpimg.imread(path)


def _nontrivial(img) -> bool:
    """A drawn figure: many distinct colours and a fair share of non-white pixels."""
    rgb = img[..., :3]
    non_white = (rgb < 0.95).any(axis=2).mean()
    colours = len(np.unique((rgb * 255).astype(np.uint8).reshape(-1, 3), axis=0))
    return non_white > 0.02 and colours > 20


@pytest.fixture(scope="module")
def obstacle_figs(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig8")
    return out, plot_trace(_synthetic_trace(T=150, N=2), out, "obstacle")


def test_obstacle_figure_files_two_agents(obstacle_figs):
    tmp_path, paths = obstacle_figs
    names = [p.name for p in paths]
    assert names[0] == "fig8_obstacle.png"
    for letter in "abcdef":
        assert f"fig8_obstacle_{letter}.png" in names
    assert "fig8_obstacle_top_view.png" in names
    assert "fig8_obstacle_internal_force.png" in names
    for p in paths:
        assert p.exists()
        assert _nontrivial(_read_png(p)), p.name
    combined = _read_png(paths[0])
    single = _read_png(tmp_path / "fig8_obstacle_a.png")
    # the 3 x 2 figure is taller than wide-ish and larger than one panel
    assert combined.shape[0] > 2 * single.shape[0]


def test_panels_differ_with_the_data(obstacle_figs):
    """Panel (d) of agent b (which deviates in vy) is not panel (c) of agent a."""
    tmp_path, paths = obstacle_figs
    c = _read_png(tmp_path / "fig8_obstacle_c.png")
    d = _read_png(tmp_path / "fig8_obstacle_d.png")
    assert c.shape == d.shape and not np.array_equal(c, d)
    assert len(paths) == 9


def test_teleop_three_agents_one_panel_per_agent(tmp_path):
    paths = plot_trace(_synthetic_trace(T=120, N=3), tmp_path, "teleop")
    names = {p.name for p in paths}
    assert {"fig6_teleop.png", "fig6_teleop_c1.png", "fig6_teleop_c2.png",
            "fig6_teleop_c3.png", "fig6_teleop_e.png", "fig6_teleop_f.png"} <= names
    assert "fig6_teleop_d.png" not in names
    assert "fig6_teleop_top_view.png" not in names  # top view only for the obstacle scenario
    for p in paths:
        assert _nontrivial(_read_png(p)), p.name


def test_saved_npz_round_trip(tmp_path):
    from baselines.experiments.plots import plot_trace_file

    trace = _synthetic_trace(T=60, N=2)
    np.savez(tmp_path / "trace.npz", **trace)
    paths = plot_trace_file(tmp_path / "trace.npz", tmp_path / "figs", "obstacle")
    assert paths[0].name == "fig8_obstacle.png" and paths[0].exists()


@pytest.mark.parametrize("key", sorted(REQUIRED_KEYS))
def test_missing_key_is_named(key, tmp_path):
    trace = _synthetic_trace(T=30)
    del trace[key]
    with pytest.raises(ValueError, match=repr(key).replace("[", r"\[")):
        plot_trace(trace, tmp_path, "obstacle")
    assert not list(tmp_path.iterdir())  # nothing written for a bad trace


@pytest.mark.parametrize("key", ["xdot_ref", "xdot_noncoop", "error_norm", "object_pos",
                                 "act_obstacle", "base_pose"])
def test_mismatched_length_is_named(key):
    trace = _synthetic_trace(T=30)
    trace[key] = trace[key][:-1]
    with pytest.raises(ValueError, match=f"trace\\['{key}'\\] has shape"):
        check_trace(trace)


def test_wrong_agent_count_and_nan_are_named():
    trace = _synthetic_trace(T=30, N=2)
    trace["internal_force"] = np.zeros((30, 3))
    with pytest.raises(ValueError, match="internal_force"):
        check_trace(trace)
    trace = _synthetic_trace(T=30, N=2)
    trace["xdot_coop"][5, 2] = np.nan
    with pytest.raises(ValueError, match="xdot_coop.*NaN"):
        check_trace(trace)
    trace = _synthetic_trace(T=30, N=2)
    trace["t"] = trace["t"][::-1].copy()
    with pytest.raises(ValueError, match="increasing"):
        check_trace(trace)


def test_unknown_scenario(tmp_path):
    with pytest.raises(ValueError, match="scenario"):
        plot_trace(_synthetic_trace(T=30), tmp_path, "race")
