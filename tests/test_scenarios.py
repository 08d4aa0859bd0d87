"""Reference generators and scenario layouts."""

import numpy as np
import pytest

import coop_env
from coop_env import robot as rb
from coop_env import scenarios as sc
from coop_env.transport_env import END_REASONS


def test_teleop_profile_is_piecewise_constant():
    prof = sc.TeleopProfile([(1.0, [0.1, 0, 0, 0, 0, 0]), (0.5, [0, 0, 0, 0, 0, 0.2])])
    eye = np.eye(3)
    np.testing.assert_array_equal(prof(0.0, np.zeros(3), eye), [0.1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(prof(0.99, np.zeros(3), eye), [0.1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(prof(1.0, np.zeros(3), eye), [0, 0, 0, 0, 0, 0.2])
    np.testing.assert_array_equal(prof(1.5, np.zeros(3), eye), np.zeros(6))
    assert prof.duration == pytest.approx(1.5)


@pytest.mark.parametrize("bad", [[], [(0.0, np.zeros(6))], [(1.0, np.zeros(5))],
                                 [(1.0, [np.nan] * 6)], [3.0]])
def test_teleop_profile_rejects_bad_segments(bad):
    with pytest.raises(ValueError, match="profile"):
        sc.TeleopProfile(bad)


def test_default_profile_raises_and_tilts_so_b_end_goes_up():
    """Some phase commands +vz together with a rotation about world x that lifts the -y end
    (youbot_b's grasp) relative to the +y end (youbot_a's)."""
    twists = sc.TeleopProfile().twists
    lever_b = np.array([0.0, -sc_grasp(), 0.0])
    lifts_b = [t for t in twists if t[2] > 0 and np.cross(t[3:], lever_b)[2] > 0]
    assert lifts_b


def sc_grasp():
    from coop_env.scene import GRASP_RADIUS

    return GRASP_RADIUS


def test_teleop_env_broadcasts_profile_and_goal_is_start_pose():
    prof = [(0.05, [0.1, 0, 0, 0, 0, 0]), (1.0, [0, 0.05, 0, 0, 0, 0])]
    env = coop_env.parallel_env("teleop", profile=prof, max_cycles=20, reference_accel=None)
    obs, _ = env.reset(seed=0)
    idx = env.unwrapped.obs_index
    for o in obs.values():
        np.testing.assert_array_equal(o[idx["xdot_ref"]], [0.1, 0, 0, 0, 0, 0])
        np.testing.assert_allclose(o[idx["goal"]], [0.0, 0.0, 0.0], atol=1e-12)
    refs = []
    for _ in range(6):
        obs, *_ = env.step({a: np.zeros(8) for a in env.agents})
        refs.append(obs["youbot_b"][idx["xdot_ref"]][:2].copy())
    # cycles 1..4 still in segment 0 (t < 0.05 s), then segment 1
    np.testing.assert_allclose(refs[3], [0.1, 0])
    np.testing.assert_allclose(refs[4], [0.0, 0.05])


def test_position_loop_saturates_and_points_to_goal():
    loop = sc.GoalPositionLoop(gain=0.5, v_max=0.15, w_max=0.2)
    loop.reset((np.array([0.0, 0.0, 0.4]), np.eye(3)), np.array([4.0, 3.0, 1.0]))
    tw = loop(0.0, np.array([0.0, 0.0, 0.4]), np.eye(3))
    np.testing.assert_allclose(tw[:2], 0.15 * np.array([0.8, 0.6]))  # saturated, toward goal
    assert tw[5] == pytest.approx(0.2)
    np.testing.assert_allclose(tw[2:5], 0.0, atol=1e-12)
    # near the goal: proportional, not saturated
    tw = loop(0.0, np.array([3.9, 3.0, 0.4]), np.eye(3))
    np.testing.assert_allclose(tw[:2], [0.05, 0.0])
    # z and tilt are held at their start values
    tilt = np.array([[1, 0, 0], [0, np.cos(0.1), -np.sin(0.1)], [0, np.sin(0.1), np.cos(0.1)]])
    tw = loop(0.0, np.array([0.0, 0.0, 0.5]), tilt)
    assert tw[2] == pytest.approx(-0.05)
    assert tw[3] == pytest.approx(-0.05, rel=1e-6)  # 0.5 * (-0.1 rad about x)


def test_default_obstacle_blocks_youbot_b_straight_path():
    env = coop_env.parallel_env("obstacle")
    obs, infos = env.reset(seed=0)
    idx = env.unwrapped.obs_index
    base_b = obs["youbot_b"][idx["base_pose"]]
    ob = obs["youbot_b"][idx["obstacles"]][:4]
    centre = base_b[:2] + ob[:2]
    goal = obs["youbot_b"][idx["goal"]]
    # the straight translation of b's base to the goal passes 0.15 m (DEFAULT_OBSTACLE_OUTWARD)
    # from the obstacle centre: closer than the base box's half-length plus the radius, so
    # driving straight makes b's base hit it
    d = goal[:2]
    t = np.dot(centre - base_b[:2], d) / np.dot(d, d)
    assert 0 < t < 1
    miss = np.linalg.norm(base_b[:2] + t * d - centre)
    assert np.isclose(miss, sc.DEFAULT_OBSTACLE_OUTWARD)
    assert miss < rb.BASE_BOX_HALF[0] + ob[2]
    # ... but not youbot_a's
    base_a = obs["youbot_a"][idx["base_pose"]]
    ta = np.dot(centre - base_a[:2], d) / np.dot(d, d)
    assert np.linalg.norm(base_a[:2] + ta * d - centre) > 1.0


def test_obstacle_near_and_overrides():
    env = coop_env.parallel_env("obstacle", obstacle_near="youbot_a")
    obs, _ = env.reset(seed=0)
    assert obs["youbot_a"][39:41] @ obs["youbot_a"][39:41] < obs["youbot_b"][39:41] @ \
        obs["youbot_b"][39:41]
    env = coop_env.parallel_env("obstacle", obstacles=[(1, 2, 0.1), (3, -2, 0.2)],
                                goal=(2.0, 1.0, 0.5))
    obs, _ = env.reset(seed=0)
    o = obs["youbot_a"]
    np.testing.assert_allclose(o[36:39], [2.0, 1.0, 0.5])
    rows = o[39:55].reshape(4, 4)
    assert rows[:2, 3].tolist() == [1.0, 1.0] and np.all(rows[2:] == 0)
    centres = rows[:2, :2] + o[10:12]
    np.testing.assert_allclose(sorted(map(tuple, np.round(centres, 9))), [(1, 2), (3, -2)])
    assert np.linalg.norm(rows[0, :2]) - rows[0, 2] <= np.linalg.norm(rows[1, :2]) - rows[1, 2]


@pytest.mark.parametrize("n_agents, goal", [(2, (0.0, 0.0, 3.1)), (3, (1.5, 0.0, 0.0)),
                                             (4, (0.0, 0.3, 0.0)), (8, (0.5, 0.0, 0.0))])
def test_a_goal_too_near_for_the_default_cylinder_is_a_clear_error(n_agents, goal):
    """The default cylinder goes on the near robot's path; with the goal next to the start
    the search for a clear place ran out at the path's end and left it inside a robot
    (clearance < 0 at the reset, a collision at the first cycle). Both forms say so."""
    for randomize in (False, True):
        env = coop_env.parallel_env("obstacle", n_agents=n_agents, goal=goal,
                                    randomize=randomize)
        with pytest.raises(ValueError, match=r"goal .*too near the start.*obstacles=\[\]"):
            env.reset(seed=1)
    # the goal's own scene without the cylinder, and goals further out, still build
    env = coop_env.parallel_env("obstacle", n_agents=n_agents, goal=goal, obstacles=[])
    env.reset(seed=1)
    env = coop_env.parallel_env("obstacle", n_agents=n_agents, goal=(2.0, 0.0, 0.0))
    _, infos = env.reset(seed=1)
    assert min(i["clearance"] for i in infos.values()) > 0.1


def test_randomize_draws_from_seed():
    env = coop_env.parallel_env("obstacle", randomize=True)
    o1, _ = env.reset(seed=3)
    o2, _ = env.reset(seed=3)
    o3, _ = env.reset(seed=4)
    np.testing.assert_array_equal(o1["youbot_a"], o2["youbot_a"])
    assert not np.allclose(o1["youbot_a"][36:39], o3["youbot_a"][36:39])  # goal
    assert not np.allclose(o1["youbot_a"][0:5], o3["youbot_a"][0:5])  # arm pose
    g = o3["youbot_a"][36:39]
    assert 3.5 <= g[0] <= 4.5 and -0.5 <= g[1] <= 0.5 and -0.3 <= g[2] <= 0.3
    # randomized arm poses still start with the welds satisfied
    d, h = env.unwrapped.data, env.unwrapped.scene
    assert np.max(np.abs(d.site_xpos[h.tool_site] - d.site_xpos[h.grasp_site])) < 1e-9


def test_obstacle_scenario_reaches_goal_under_ideal_tracking():
    """Bases copying the position loop's planar velocity carry the object to an unobstructed
    goal: the loop converges and the goal termination fires."""
    env = coop_env.parallel_env("obstacle", goal=(0.6, 0.3, 0.0), obstacles=[],
                                max_cycles=2000)
    obs, _ = env.reset(seed=0)
    for _ in range(2000):
        acts = {}
        for a in env.agents:
            v = obs[a][30:32]
            psi = obs[a][12]
            acts[a] = np.r_[np.zeros(5), np.cos(psi) * v[0] + np.sin(psi) * v[1],
                            -np.sin(psi) * v[0] + np.cos(psi) * v[1], 0.0]
        obs, _, term, trunc, infos = env.step(acts)
        if not env.agents:
            break
    assert all(term.values()) and END_REASONS[infos["youbot_a"]["end_reason"]] == "goal"


def test_position_loop_kernel_matches_numpy_formula():
    rng = np.random.default_rng(0)
    loop = sc.GoalPositionLoop(gain=0.7, v_max=0.1, w_max=0.15)
    tilt = np.array([[1, 0, 0], [0, np.cos(0.2), -np.sin(0.2)], [0, np.sin(0.2), np.cos(0.2)]])
    loop.reset((np.array([0.0, 0.0, 0.4]), tilt), np.array([2.0, -1.0, 0.4]))
    for _ in range(50):
        pos = rng.uniform(-2, 2, 3)
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        mat = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(loop(0.0, pos, mat), loop.reference_numpy(pos, mat),
                                   atol=1e-9)


def test_reference_acceleration_limit_ramps_the_steps():
    dt = 0.01
    free = coop_env.parallel_env("obstacle", reference_accel=None)
    ramped = coop_env.parallel_env("obstacle", reference_accel=(0.5, 1.0))
    idx = free.unwrapped.obs_index["xdot_ref"]
    zero = {a: np.zeros(8) for a in free.possible_agents}
    o_free, _ = free.reset(seed=0)
    o_ramp, _ = ramped.reset(seed=0)
    # the position loop asks for its full 0.25 m/s at once; the limited one starts at 0.5 * dt
    assert o_free["youbot_a"][idx][0] == pytest.approx(0.25)
    assert o_ramp["youbot_a"][idx][0] == pytest.approx(0.5 * dt)
    prev = o_ramp["youbot_a"][idx]
    bound = np.array([0.5] * 3 + [1.0] * 3) * dt + 1e-12
    for _ in range(80):
        o_ramp, *_ = ramped.step(zero)
        ref = o_ramp["youbot_a"][idx]
        assert np.all(np.abs(ref - prev) <= bound)
        prev = ref
    # after the ramp (0.5 s) it has reached the loop's saturated speed
    assert prev[0] == pytest.approx(0.25, abs=1e-9)
    # a reset starts at rest again
    o_ramp, _ = ramped.reset(seed=1)
    assert abs(o_ramp["youbot_a"][idx][0]) <= 0.5 * dt + 1e-12
    with pytest.raises(ValueError, match="reference_accel"):
        coop_env.parallel_env("obstacle", reference_accel=(0.5, -1.0))
    with pytest.raises(ValueError, match="reference_accel"):
        coop_env.parallel_env("teleop", reference_accel=0.5)
