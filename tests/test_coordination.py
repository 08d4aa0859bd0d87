"""Vehicle-arm coordination (paper section 2.8, Algorithm 1)."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest

from controllers.tpik import (
    VehicleArmCoordination,
    coordinated_tpik,
    solve_tpik,
    vehicle_constrained_jacobian,
)
from controllers.youbot import CooperativeYouBotTPIK, YouBotKinematics, YouBotState
from controllers.youbot.actions import make_action_ac, make_action_am
from controllers.youbot.params import BASE_COLUMNS, JOINT_UPPER, VELOCITY_LIMITS
from controllers.youbot.tasks import orientation_error

Q0 = np.array([0.2, 0.8, -1.3, 1.1, 0.1])
ETA0 = np.array([0.3, -0.2, 0.4])
FAR_OBSTACLE = np.array([[3.0, 3.0, 0.2]])
coordinated = partial(coordinated_tpik, vehicle_columns=BASE_COLUMNS)


def _rotz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _setup(v=None):
    h = make_action_am(1)
    st = YouBotState(YouBotKinematics(), max_obstacles=1)
    st.update(Q0, ETA0, base_velocity=np.zeros(3) if v is None else v, obstacles=FAR_OBSTACLE)
    h.tasks["tool_position"].set_target(st.tool_position + np.array([0.4, 0.3, -0.1]))
    h.tasks["tool_attitude"].set_target(_rotz(0.5) @ st.tool_rotation)
    h.update(st)
    return h, st


def test_measured_velocity_equal_to_commanded_reproduces_plain_tpik():
    # binary activations (far from every band) and lam = 0: the Appendix property is exact
    h, st = _setup()
    levels = h.stack("Am").levels()
    assert set(np.unique(h.stack("Am").activation)) <= {0.0, 1.0}
    for kw in ({"lam": 0.0}, {"lam": 0.0, "eta": 1.0, "damping_level": False},
               {"lam": 1e-4, "theta": 1e-4}):
        y1 = solve_tpik(levels, **kw)
        y, ydot1, ydot2 = coordinated(levels, y1[5:], tpik1=kw, return_parts=True)
        np.testing.assert_allclose(ydot1, y1)
        np.testing.assert_allclose(ydot2[5:], y1[5:], atol=1e-9)  # VCV on top is satisfied
        np.testing.assert_allclose(y, y1, atol=1e-8)


def _coordination(h, **kw):
    return VehicleArmCoordination.for_action(h, "Am", vehicle_columns=BASE_COLUMNS, **kw)


def test_the_prepared_form_equals_the_readable_one_for_both_backends():
    h, st = _setup()
    v = np.array([0.05, -0.02, 0.1])
    ref = coordinated(h.stack("Am").levels(), v, tpik1={"backend": "reference"})
    for backend in ("reference", "compiled"):
        c = _coordination(h, tpik1={"backend": backend})
        np.testing.assert_allclose(c.solve(h.stack("Am", top=3), v), ref, atol=1e-10)


def test_tpik1_and_tpik2_run_with_their_own_regularization():
    h, st = _setup(v=np.array([0.05, -0.02, 0.1]))
    v = st.base_velocity
    levels = h.stack("Am").levels()
    kw1, kw2 = {"theta": 1e-2}, {"theta": 1e-4, "eta": 0.0}
    c = _coordination(h, tpik1=kw1, tpik2=kw2)
    y = c.solve(h.stack("Am", top=3), v).copy()
    _, y1, y2 = coordinated(levels, v, tpik1=kw1, tpik2=kw2, return_parts=True)
    np.testing.assert_allclose(c.ydot1, y1, atol=1e-10)
    np.testing.assert_allclose(c.ydot2, y2, atol=1e-10)
    np.testing.assert_allclose(y, np.r_[y2[:5], y1[5:]], atol=1e-10)
    _, _, y2_same = coordinated(levels, v, tpik1=kw1, return_parts=True)
    assert np.abs(y2_same - y2).max() > 1e-6  # the second solver's settings matter


@pytest.mark.parametrize("kw", [{"lam": 1e-4, "theta": 1e-4}, {}])
def test_arm_compensates_a_lagging_base(kw):
    h, st = _setup()
    levels = h.stack("Am").levels()
    y1 = solve_tpik(levels, **kw)
    J = st.tool_jacobian
    xdot_intended = J @ y1  # the tool twist TPIK 1 plans with the base doing v1
    errors_plain, errors_coord = [], []
    rng = np.random.default_rng(0)
    for _ in range(10):
        # the base does only part of what it is told, plus noise
        v_meas = 0.4 * y1[5:] + rng.normal(scale=0.03, size=3)
        y = coordinated(levels, v_meas, tpik1=kw)
        np.testing.assert_allclose(y[5:], y1[5:])  # the command to the base is v1
        errors_plain.append(np.linalg.norm(J @ np.r_[y1[:5], v_meas] - xdot_intended))
        errors_coord.append(np.linalg.norm(J @ np.r_[y[:5], v_meas] - xdot_intended))
    errors_plain, errors_coord = np.array(errors_plain), np.array(errors_coord)
    assert np.all(errors_coord < errors_plain)
    assert errors_coord.mean() < 0.5 * errors_plain.mean()


def _closed_loop(coordinated: bool, tau: float = 0.6, steps: int = 400, dt: float = 0.01):
    """Kinematic simulation: arm joints follow their command, the base a first-order lag.
    Returns the tool position error norm [m] at every step."""
    h, st = _setup()
    target = h.tasks["tool_position"].target.copy()
    coord = _coordination(h, tpik1={"lam": 1e-4, "theta": 1e-4})
    q, eta, v = Q0.copy(), ETA0.copy(), np.zeros(3)
    errors = []
    for _ in range(steps):
        st.update(q, eta, base_velocity=v)
        h.update(st)
        ydot = coord.solve(h.stack("Am", top=3), v).copy()
        if not coordinated:
            ydot[:5] = coord.ydot1[:5]
        errors.append(np.linalg.norm(target - st.tool_position))
        q = q + dt * ydot[:5]
        v = v + (dt / tau) * (ydot[5:] - v)
        eta = eta + dt * np.r_[_rotz(eta[2])[:2, :2] @ v[:2], v[2]]
    return np.array(errors), h, st


def test_coordination_lowers_the_tool_error_with_a_sloppy_base():
    e_plain, _, _ = _closed_loop(False)
    e_coord, h, st = _closed_loop(True)
    assert e_coord.mean() < 0.85 * e_plain.mean()  # measured: 0.156 vs 0.205 m
    assert e_coord[-1] < 0.02  # and it still converges
    rot_err = np.linalg.norm(orientation_error(st.tool_rotation, h.tasks["tool_attitude"].target))
    assert rot_err < 0.1


def test_multi_rate_keeps_the_vehicle_part_between_tpik1_runs():
    h, st = _setup()
    coord = _coordination(h, vehicle_period=3, tpik1={"backend": "reference"})
    tp = h.tasks["tool_position"]
    base_parts, arm_parts = [], []
    for k in range(7):
        tp.set_target(st.tool_position + np.array([0.4, 0.3 - 0.1 * k, -0.1]))
        h.update(st)
        y = coord.solve(h.stack("Am", top=3), np.zeros(3))
        base_parts.append(y[5:].copy())
        arm_parts.append(y[:5].copy())
        # TPIK 2 runs every call: its arm part follows the current target
        ref = coordinated(h.stack("Am").levels(), np.zeros(3), tpik1={"backend": "reference"})
        np.testing.assert_allclose(y[:5], ref[:5], atol=1e-12)
    b = np.array(base_parts)
    np.testing.assert_array_equal(b[1], b[0])
    np.testing.assert_array_equal(b[2], b[0])
    assert np.linalg.norm(b[3] - b[2]) > 1e-3
    np.testing.assert_array_equal(b[4], b[3])
    assert np.linalg.norm(b[6] - b[5]) > 1e-3
    coord.reset()
    np.testing.assert_array_equal(coord.ydot1, 0.0)


def test_vcv_jacobian_and_bad_input():
    np.testing.assert_array_equal(vehicle_constrained_jacobian(8, BASE_COLUMNS),
                                  np.hstack([np.zeros((3, 5)), np.eye(3)]))
    h, _ = _setup()
    with pytest.raises(ValueError, match="vehicle velocity"):
        coordinated(h.stack("Am").levels(), [0.0, np.nan, 0.0])
    c = _coordination(h)
    with pytest.raises(ValueError, match="vehicle velocity"):
        c.solve(h.stack("Am", top=3), np.zeros(2))
    with pytest.raises(ValueError, match="top rows"):
        c.solve(h.stack("Am"), np.zeros(3))
    with pytest.raises(ValueError, match="vehicle_period"):
        _coordination(h, vehicle_period=0)
    with pytest.raises(ValueError, match="tpik2"):
        VehicleArmCoordination(h.make_solver("Am"), h.make_solver("Am"),
                               vehicle_columns=BASE_COLUMNS)


def _view(rng, K=1):
    from controllers.cooperation import ObservationParser
    from controllers.youbot import quat_to_rotation
    from coop_env.layout import transport_layout

    layout = transport_layout(K)
    obs = np.zeros(layout.size)
    ix = layout.slices
    obs[ix["q"]] = Q0
    obs[ix["base_pose"]] = ETA0
    obs[ix["base_vel"]] = [0.05, -0.02, 0.1]
    obs[ix["object_quat"]] = [1.0, 0.0, 0.0, 0.0]
    obs[ix["grasp_pos"]] = [0.05, 0.0, 0.12]
    quat = rng.normal(size=4)
    obs[ix["grasp_quat"]] = quat / np.linalg.norm(quat)
    obs[ix["xdot_ref"]] = [0.1, -0.05, 0.02, 0.0, 0.05, 0.1]
    obs[ix["obstacles"]][:4] = [0.6, 0.3, 0.15, 1.0]
    view = ObservationParser(ix).parse(obs)
    return view, quat_to_rotation(view.grasp_quat)


def test_cooperative_youbot_tpik_solves_am_and_ac_from_the_observation():
    rng = np.random.default_rng(4)
    view, R_grasp = _view(rng)
    agent = CooperativeYouBotTPIK(1)
    agent.observe(view)
    ydot = agent.solve_am()
    kin = YouBotKinematics(view.grasp_pos, R_grasp)
    np.testing.assert_allclose(agent.tool_jacobian, kin.tool_jacobian(Q0, ETA0), atol=1e-12)
    # the same Am (velocity mode) built by hand
    h = make_action_am(1, velocity_mode=True)
    st = YouBotState(kin, max_obstacles=1)
    st.update(Q0, ETA0, base_velocity=view.base_vel,
              obstacles=[[ETA0[0] + 0.6, ETA0[1] + 0.3, 0.15]])
    h.tasks["tool_velocity"].set_reference(view.xdot_ref)
    h.update(st)
    np.testing.assert_allclose(ydot, solve_tpik(h.stack("Am").levels()), atol=1e-10)
    # Ac with the constrained twist on top, through Algorithm 1
    xtilde = np.array([0.08, -0.04, 0.0, 0.0, 0.0, 0.05])
    y = agent.solve_ac(xtilde)
    hc = make_action_ac(1)
    hc.tasks["constrained_tool_velocity"].set_reference(xtilde)
    hc.update(st)
    np.testing.assert_allclose(y, coordinated(hc.stack("Ac").levels(), view.base_vel),
                               atol=1e-10)
    # another twist for the arm (TPIK 2) than for the base (TPIK 1)
    x_arm = xtilde + np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.0])
    y_split = agent.solve_ac(xtilde, x_arm)
    hc.tasks["constrained_tool_velocity"].set_reference(x_arm)
    hc.update(st)
    y_arm = coordinated(hc.stack("Ac").levels(), view.base_vel)
    np.testing.assert_allclose(y_split[5:], y[5:], atol=1e-10)  # the base: TPIK 1, xtilde
    np.testing.assert_allclose(y_split[:5], y_arm[:5], atol=1e-10)  # the arm: TPIK 2, x_arm


def test_appendix_premise_with_partly_active_tasks_needs_eta_zero():
    """Algorithm 1's premise: TPIK 2, given the base velocity TPIK 1 commanded, returns TPIK 1's
    arm part. With a joint inside its limit band and the obstacle inside its band (fractional
    activations) the control-direction term breaks it (eta = 10 and 1, the authors' values);
    with eta = 0 it holds to rounding, regularization (lam, theta) and saturation included.
    This is why the reach policy uses eta = 0 (controllers/youbot/reach.py)."""
    q = Q0.copy()
    q[1] = JOINT_UPPER[1] - 0.12
    # the base's obstacle row only: a partly active arm row (arm and base columns) breaks the
    # premise even with eta = 0 (test below)
    h = make_action_am(1, task_params={"obstacle_avoidance": {"arm": False}})
    st = YouBotState(YouBotKinematics(), max_obstacles=1)
    st.update(q, ETA0, base_velocity=np.zeros(3),
              obstacles=np.array([[ETA0[0] + 0.85, ETA0[1] + 0.1, 0.2]]))
    h.tasks["tool_position"].set_target(st.tool_position + np.array([0.4, 0.3, -0.1]))
    h.tasks["tool_attitude"].set_target(_rotz(0.5) @ st.tool_rotation)
    h.update(st)
    a = h.stack("Am").activation
    frac = a[(a > 0) & (a < 1)]
    assert frac.size >= 2  # joint limit and obstacle partly active
    levels = h.stack("Am").levels()
    gap = {}
    for eta in (10.0, 1.0, 0.0):
        kw = {"lam": 1e-4, "theta": 1e-4, "eta": eta, "velocity_limits": VELOCITY_LIMITS}
        y1 = solve_tpik(levels, **kw)
        _, _, y2 = coordinated(levels, y1[5:], tpik1=kw, return_parts=True)
        gap[eta] = np.abs(y2[:5] - y1[:5]).max()
    assert gap[10.0] > 0.1 and gap[1.0] > 0.1
    assert gap[0.0] < 1e-12


def test_a_partly_active_mixed_row_breaks_the_premise_even_with_eta_zero():
    """The state above with the arm's obstacle row on (arm and base columns, the cooperative
    policy's default): a partly active row that mixes arm and base columns under a joint in
    its band, and the arm parts of TPIK 1 and TPIK 2 differ although eta = 0 (measured, not
    derived: the reach policy, which needs the premise, keeps the base rows only). Alone, the
    same row keeps the premise to rounding."""
    q = Q0.copy()
    q[1] = JOINT_UPPER[1] - 0.12
    h = make_action_am(1)
    st = YouBotState(YouBotKinematics(), max_obstacles=1)
    st.update(q, ETA0, base_velocity=np.zeros(3),
              obstacles=np.array([[ETA0[0] + 0.85, ETA0[1] + 0.1, 0.2]]))
    h.tasks["tool_position"].set_target(st.tool_position + np.array([0.4, 0.3, -0.1]))
    h.tasks["tool_attitude"].set_target(_rotz(0.5) @ st.tool_rotation)
    h.update(st)
    rows = h.rows("obstacle_avoidance")
    assert 0.0 < rows.activation[1] < 1.0  # the arm row, partly active
    levels = h.stack("Am").levels()
    kw = {"lam": 1e-4, "theta": 1e-4, "eta": 0.0, "velocity_limits": VELOCITY_LIMITS}
    y1 = solve_tpik(levels, **kw)
    _, _, y2 = coordinated(levels, y1[5:], tpik1=kw, return_parts=True)
    assert np.abs(y2[:5] - y1[:5]).max() > 1e-3
