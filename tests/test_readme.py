"""The README's Python snippets run as printed, and say what they claim."""

from pathlib import Path

import numpy as np

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def _block(starts_with: str) -> str:
    a = README.index("```python\n" + starts_with)
    b = README.index("```", a + 10)
    return README[a + len("```python\n"):b]


def test_control_library_snippet_tracks_the_tool_velocity():
    ns: dict = {}
    exec(_block("import numpy as np\nfrom controllers import YouBotKinematics"), ns)
    # the snippet's own comment: J @ ydot == [0.1, 0, 0, 0, 0, 0], the base doing most of it
    np.testing.assert_allclose(ns["J"] @ ns["ydot"], [0.1, 0, 0, 0, 0, 0], atol=1e-9)
    # the base's vx carries more than half of the tool's 0.1 m/s
    assert 0.05 < ns["ydot"][5] <= 0.1 + 1e-9


def test_environment_snippet_builds_every_form():
    ns: dict = {}
    exec(_block("import coop_env, pettingzoo, gymnasium"), ns)
    assert ns["env"].possible_agents == ["youbot_a", "youbot_b"]
    for name in ("env", "aec", "central", "reach"):
        ns[name].close()
