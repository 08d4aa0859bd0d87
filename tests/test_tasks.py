"""Control tasks: Jacobians are the true derivatives of the task variables, activations and
bands are right, reference rates point into the valid region, bad input is refused; a task
fills every entry of the rows it is given."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.tpik import TaskRows, saturate
from controllers.tpik.activations import dec_bell_scalar, inc_bell_scalar
from controllers.youbot import YouBotKinematics, YouBotState
from controllers.youbot.params import JOINT_LOWER, JOINT_UPPER
from controllers.youbot.tasks import (
    JointLimitsTask,
    ManipulabilityTask,
    ObstacleAvoidanceTask,
    PreferredPoseTask,
    ToolAttitudeTask,
    ToolPositionTask,
    ToolVelocityTask,
    VehicleConstrainedVelocityTask,
    orientation_error,
)

H = 1e-6


def _rotz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot(rvec):
    th = np.linalg.norm(rvec)
    if th < 1e-15:
        return np.eye(3)
    k = rvec / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _state(q, eta, obstacles=None, v=None, kin=None):
    kin = kin or YouBotKinematics()
    st = YouBotState(kin, max_obstacles=0 if obstacles is None else len(obstacles))
    return st.update(q, eta, base_velocity=v, obstacles=obstacles)


def _moved(q, eta, ydot, t):
    """Configuration after moving with ydot for time t (first order: base velocities are in
    the base frame, so eta_dot = [R(psi) v_xy; wz])."""
    etadot = np.r_[_rotz(eta[2])[:2, :2] @ ydot[5:7], ydot[7]]
    return q + t * ydot[:5], eta + t * etadot


def _random_config(rng):
    q = rng.uniform(JOINT_LOWER, JOINT_UPPER)
    eta = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-np.pi, np.pi)])
    return q, eta


def _fd_check(task, rng, obstacles=None, count=20, atol=1e-7):
    for _ in range(count):
        q, eta = _random_config(rng)
        ydot = rng.normal(size=8)
        rows = task.update(_state(q, eta, obstacles))
        J = rows.jacobian.copy()
        rows = task.update(_state(*_moved(q, eta, ydot, H), obstacles))
        xa = task.x.copy()
        rows = task.update(_state(*_moved(q, eta, ydot, -H), obstacles))
        xb = task.x.copy()
        np.testing.assert_allclose(J @ ydot, (xa - xb) / (2 * H), atol=atol)


def test_scalar_bells_match_activation_module():
    from controllers.tpik import activations as act

    for x in np.linspace(-0.5, 1.5, 41):
        assert dec_bell_scalar(x, 0.1, 0.7) == pytest.approx(act.dec_bell(x, 0.1, 0.7), abs=1e-15)
        assert inc_bell_scalar(x, 0.1, 0.7) == pytest.approx(act.inc_bell(x, 0.1, 0.7), abs=1e-15)


def test_saturate_preserves_direction():
    v = np.array([3.0, -4.0, 1.0])
    saturate(v, 2.0)
    np.testing.assert_allclose(v, np.array([3.0, -4.0, 1.0]) * 0.5)
    w = np.array([0.1, 0.2])
    saturate(w, 2.0)
    np.testing.assert_allclose(w, [0.1, 0.2])


def test_jacobians_are_derivatives_of_task_variables():
    rng = np.random.default_rng(0)
    _fd_check(JointLimitsTask(), rng)
    _fd_check(PreferredPoseTask(joints=(1, 2, 4)), rng)
    _fd_check(ToolPositionTask(), rng)
    obstacles = np.array([[1.5, 0.5, 0.3], [-1.0, 2.0, 0.2], [0.0, 0.0, -1.0]])
    _fd_check(ObstacleAvoidanceTask(max_obstacles=3), rng, obstacles)
    # mu: where it is differentiable (away from exact singularities)
    task = ManipulabilityTask()
    checked = 0
    for _ in range(40):
        q, eta = _random_config(rng)
        if _state(q, eta).mu < 2e-3:
            continue
        ydot = rng.normal(size=8)
        rows = task.update(_state(q, eta))
        J = rows.jacobian.copy()
        assert np.all(J[0, 5:] == 0.0)
        rows = task.update(_state(*_moved(q, eta, ydot, H)))
        xa = task.x[0]
        rows = task.update(_state(*_moved(q, eta, ydot, -H)))
        np.testing.assert_allclose(J @ ydot, [(xa - task.x[0]) / (2 * H)], atol=1e-8)
        checked += 1
    assert checked > 20


def test_tool_attitude_jacobian_is_the_tool_angular_velocity():
    rng = np.random.default_rng(1)
    kin = YouBotKinematics([0.0, 0.1, 0.2], _rotz(0.4))
    task = ToolAttitudeTask()
    for _ in range(20):
        q, eta = _random_config(rng)
        ydot = rng.normal(size=8)
        st = _state(q, eta, kin=kin)
        rows = task.update(st)
        R = st.tool_rotation.copy()
        Ra = _state(*_moved(q, eta, ydot, H), kin=kin).tool_rotation
        Rb = _state(*_moved(q, eta, ydot, -H), kin=kin).tool_rotation
        W = (Ra - Rb) / (2 * H) @ R.T
        np.testing.assert_allclose(rows.jacobian @ ydot, [W[2, 1], W[0, 2], W[1, 0]], atol=1e-7)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.3, 1.5, 2.5, np.pi - 1e-7, np.pi])
def test_orientation_error_is_the_rotation_vector(angle):
    rng = np.random.default_rng(2)
    for _ in range(10):
        R1 = _rot(rng.normal(size=3))
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R2 = _rot(angle * axis) @ R1
        rho = orientation_error(R1, R2)
        assert np.linalg.norm(rho) == pytest.approx(angle, abs=1e-7)
        np.testing.assert_allclose(_rot(rho) @ R1, R2, atol=1e-7)
        if 1e-6 < angle < np.pi - 1e-6:
            np.testing.assert_allclose(rho, angle * axis, atol=1e-8)


def test_attitude_reference_rate_reduces_the_error():
    R_target = _rot(np.array([0.3, -2.0, 1.0]))
    task = ToolAttitudeTask(target=R_target, gain=2.0, max_rate=0.5)

    class S:
        tool_rotation = np.eye(3)
        tool_jacobian = np.zeros((6, 8))

    s = S()
    errors = []
    for _ in range(1500):
        rows = task.update(s)
        errors.append(np.linalg.norm(task.error))
        assert np.max(np.abs(rows.reference_rate)) <= 0.5 + 1e-12
        s.tool_rotation = _rot(0.01 * rows.reference_rate) @ s.tool_rotation
    assert np.all(np.diff(errors) < 0) and errors[-1] < 1e-3


def test_joint_limit_bands_and_reference_direction():
    task = JointLimitsTask(delta=0.2, gain=1.0, max_rate=10.0)
    lo, hi = JOINT_LOWER, JOINT_UPPER
    mid = 0.5 * (lo + hi)
    cases = [
        (mid, np.zeros(5), 0),
        (lo, np.ones(5), +1),
        (hi, np.ones(5), -1),
        (lo + 0.1, np.full(5, 0.5), +1),
        (hi - 0.1, np.full(5, 0.5), -1),
        (lo + 0.2, np.zeros(5), 0),
        (lo - 0.05, np.ones(5), +1),
    ]
    for q, a, sign in cases:
        rows = task.update(_state(q, np.zeros(3)))
        np.testing.assert_allclose(rows.activation, a, atol=1e-12)
        assert np.all(np.sign(np.round(rows.reference_rate, 12)) == sign)
        assert np.all((rows.activation >= 0) & (rows.activation <= 1))
    # the reference brings q to the inner edge of the band
    rows = task.update(_state(lo + 0.05, np.zeros(3)))
    np.testing.assert_allclose(rows.reference_rate, np.full(5, 0.15))
    with pytest.raises(ValueError, match="overlap"):
        JointLimitsTask(delta=3.0)
    # NaN passed the band check and switched the joint's limit task off (activation 0)
    nan5 = [0.25, 0.25, np.nan, 0.4, 0.25]
    for kw, key in ((dict(delta=np.nan), "delta"), (dict(delta=nan5), "delta"),
                    (dict(lower=nan5), "lower"), (dict(upper=np.full(5, np.nan)), "upper")):
        with pytest.raises(ValueError, match=f"{key} must not be NaN"):
            JointLimitsTask(**kw)


def _obstacle_around(rng, d_low, d_high):
    """A base at the origin with a random yaw, and the centre of a cylinder (radius 0.2 m) whose
    surface is d in [d_low, d_high] beyond a 0.3 m footprint, in a random direction."""
    eta = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    direction = rng.normal(size=2)
    direction /= np.linalg.norm(direction)
    d = rng.uniform(d_low, d_high)
    return eta, direction, d, (0.2 + 0.3 + d) * direction


def test_obstacle_activation_and_reference_push_the_base_away():
    task = ObstacleAvoidanceTask(max_obstacles=2, robot_radius=0.3, d_min=0.1, delta=0.2,
                                 gain=1.0, max_rate=0.3)
    rng = np.random.default_rng(3)
    for _ in range(20):
        eta, direction, d, centre = _obstacle_around(rng, 0.0, 0.5)
        obs = np.array([[centre[0], centre[1], 0.2], [0.0, 0.0, -1.0]])
        rows = task.update(_state(np.zeros(5), eta, obstacles=obs))
        assert task.x[0] == pytest.approx(d)
        assert rows.activation[1] == 0.0 and rows.reference_rate[1] == 0.0
        expected_a = 1.0 if d <= 0.1 else (0.0 if d >= 0.3 else None)
        if expected_a is not None:
            assert rows.activation[0] == pytest.approx(expected_a)
        assert 0.0 <= rows.activation[0] <= 1.0
        if d < 0.3:
            assert rows.reference_rate[0] > 0
            # base velocity along J^T xbar moves the base away from the obstacle
            v = rows.jacobian[0] * rows.reference_rate[0]
            world = _rotz(eta[2])[:2, :2] @ v[5:7]
            assert world @ direction < 0
        else:
            assert rows.reference_rate[0] == 0.0
    with pytest.raises(ValueError, match="obstacle slots"):
        rows = task.update(_state(np.zeros(5), np.zeros(3), obstacles=np.zeros((1, 3))))


def test_manipulability_band_and_reference_increase_mu():
    task = ManipulabilityTask(mu_min=0.005, delta=0.005, gain=1.0, max_rate=1.0)
    q = np.array([0.0, 0.3, -0.4, 0.3, 0.0])  # close to the singular candle pose
    st = _state(q, np.zeros(3))
    rows = task.update(st)
    assert st.mu < 0.005 and rows.activation[0] == 1.0 and rows.reference_rate[0] > 0
    # a step along J^T xbar raises mu
    qdot = rows.jacobian[0, :5] * rows.reference_rate[0]
    mu_after = _state(q + 1e-2 * qdot / np.linalg.norm(qdot), np.zeros(3)).mu
    assert mu_after > st.mu
    rows = task.update(_state(np.array([0.0, 0.8, -1.4, 1.2, 0.0]), np.zeros(3)))
    assert task.x[0] > 0.01 and rows.activation[0] == 0.0 and rows.reference_rate[0] == 0.0


def test_tool_position_and_preferred_pose_references_converge():
    kin = YouBotKinematics()
    q, eta = np.array([0.2, 0.7, -1.1, 0.9, 0.1]), np.array([0.3, -0.2, 0.5])
    st = _state(q, eta, kin=kin)
    target = st.tool_position + np.array([0.3, -0.4, 0.1])
    task = ToolPositionTask(target=target, gain=1.0, max_rate=0.2)
    rows = task.update(st)
    assert np.max(np.abs(rows.reference_rate)) == pytest.approx(0.2)
    d = target - st.tool_position
    np.testing.assert_allclose(rows.reference_rate / np.linalg.norm(rows.reference_rate),
                               d / np.linalg.norm(d))
    np.testing.assert_allclose(rows.jacobian, st.tool_jacobian[:3])
    np.testing.assert_allclose(rows.activation, 1.0)
    pref = PreferredPoseTask(joints=(1, 3), gain=1.0, max_rate=1.0)
    rows = pref.update(st)
    np.testing.assert_allclose(rows.reference_rate, pref.preferred[[1, 3]] - q[[1, 3]])
    with pytest.raises(ValueError, match="target"):
        task.set_target([1.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="joints"):
        PreferredPoseTask(joints=(1, 1))
    # 1.5 was truncated to joint 1 without a word, inf raised OverflowError, True was joint 1
    for bad in ((0, 1.5), (float("inf"),), (True, 2), ("1",), [[0, 1]], 3):
        with pytest.raises(ValueError, match="joints"):
            PreferredPoseTask(joints=bad)
    assert PreferredPoseTask(joints=(np.int64(4), 2.0)).joints.tolist() == [4, 2]


def test_non_reactive_tasks():
    kin = YouBotKinematics()
    st = _state(np.zeros(5), np.array([0.0, 0.0, 0.3]), v=[0.1, -0.2, 0.3], kin=kin)
    vcv = VehicleConstrainedVelocityTask()
    a, J, xbar = vcv.update(st)
    np.testing.assert_allclose(J, np.hstack([np.zeros((3, 5)), np.eye(3)]))
    np.testing.assert_allclose(xbar, [0.1, -0.2, 0.3])
    np.testing.assert_allclose(a, 1.0)
    tv = ToolVelocityTask(max_linear=0.1, max_angular=1.0)
    tv.set_reference([0.2, 0.0, -0.1, 0.5, 0.0, 0.0])
    a, J, xbar = tv.update(st)
    np.testing.assert_allclose(xbar, [0.1, 0.0, -0.05, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(J, st.tool_jacobian)
    with pytest.raises(ValueError, match="twist"):
        tv.set_reference(np.zeros(5))


def test_every_task_overwrites_reused_rows():
    """A hierarchy hands a task the same rows every cycle (and the rows of a stack may hold
    anything): the task must write every entry, never rely on what was there."""
    rng = np.random.default_rng(4)
    obstacles = np.array([[1.5, 0.5, 0.3], [0.0, 0.0, -1.0]])
    tasks = [JointLimitsTask(), ObstacleAvoidanceTask(max_obstacles=2), ManipulabilityTask(),
             ToolPositionTask(target=[0.5, 0.1, 0.4]), ToolAttitudeTask(),
             ToolVelocityTask(), PreferredPoseTask(joints=(0, 2, 3)),
             VehicleConstrainedVelocityTask()]
    for task in tasks:
        q, eta = _random_config(rng)
        st = _state(q, eta, obstacles=obstacles, v=[0.1, 0.0, -0.2])
        fresh = task.update(st)
        junk = TaskRows(np.full(task.dim, 7.0), np.full((task.dim, 8), -3.0),
                        np.full(task.dim, 9.0))
        again = task.update(st, junk)
        assert again is junk
        for got, want in zip(again, fresh, strict=True):
            np.testing.assert_array_equal(got, want, err_msg=task.name)


def _arm_pose(rng, kin):
    """A random arm pose and base yaw with no obstacle yet: (q, eta, state, mount, site), the
    arm's mount and gripper site in the world's horizontal plane."""
    from controllers.youbot.params import ARM_BASE_OFFSET

    q = rng.uniform(-0.6, 0.6, 5) + np.array([0.0, 0.3, 0.6, 0.6, 0.0])
    eta = np.array([0.2, -0.1, rng.uniform(-np.pi, np.pi)])
    st = YouBotState(kin, max_obstacles=1)
    st.update(q, eta, obstacles=np.zeros((1, 3)) + [0, 0, -1])
    c, s = np.cos(eta[2]), np.sin(eta[2])
    mount = eta[:2] + np.array([[c, -s], [s, c]]) @ ARM_BASE_OFFSET[:2]
    return q, eta, st, mount, st.site_position[:2].copy()


def _fd_row_rate(task, st, q, eta, obs, ydot, row, h=1e-6):
    """The finite-difference rate of ``task.x[row]`` under ``ydot`` ([qdot; v in the base
    frame; wz]), from the state at (q, eta)."""
    st.update(q, eta, obstacles=obs)
    task.update(st)
    x0 = task.x[row]
    c, s = np.cos(eta[2]), np.sin(eta[2])
    eta2 = eta + h * np.r_[np.array([[c, -s], [s, c]]) @ ydot[5:7], ydot[7]]
    st.update(q + h * ydot[:5], eta2, obstacles=obs)
    task.update(st)
    return (task.x[row] - x0) / h


def test_obstacle_arm_row_is_the_reach_segment_and_its_jacobian_is_exact():
    """The arm row's distance is the horizontal distance from the cylinder's axis to the segment
    from the arm's mount to the gripper (minus radii), and its Jacobian predicts how that
    distance changes under any [qdot; v] (finite differences of the kinematics)."""
    task = ObstacleAvoidanceTask(max_obstacles=1, d_min=0.1, delta=0.25, arm_radius=0.06)
    kin = YouBotKinematics()
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(30):
        q, eta, st, mount, site = _arm_pose(rng, kin)
        t = rng.uniform(0.2, 0.8)
        normal = np.array([-(site - mount)[1], (site - mount)[0]])
        normal /= np.linalg.norm(normal)
        centre = mount + t * (site - mount) + 0.35 * normal  # beside the reach segment
        obs = np.array([[centre[0], centre[1], 0.15]])
        st.update(q, eta, obstacles=obs)
        rows = task.update(st)
        assert task.x[1] == pytest.approx(0.35 - 0.15 - 0.06, abs=1e-9)
        J = rows.jacobian[1].copy()
        ydot = rng.normal(size=8) * 0.1
        assert _fd_row_rate(task, st, q, eta, obs, ydot, 1) == pytest.approx(J @ ydot, abs=1e-5)
        checked += 1
    assert checked == 30
    # the arm rows can be left out: the base's K rows only
    assert ObstacleAvoidanceTask(max_obstacles=3, arm=False, outer_pass=False).dim == 3
    assert ObstacleAvoidanceTask(max_obstacles=3, outer_pass=False).dim == 6
    assert ObstacleAvoidanceTask(max_obstacles=3).dim == 9  # + the outer-pass rows


def test_obstacle_outer_pass_row_is_the_axis_seen_along_the_arm_and_its_jacobian_is_exact():
    """``outer_pass``: row 2K+k is the gripper's coordinate along the arm's direction ``u``,
    ``(p - c) . u``; its Jacobian predicts how it changes under any [qdot; v] (finite
    differences); it is active only where the cylinder is near (the distance rows), with its
    axis seen from the base centre, ``y = (p_b - c) . u``, on the object's side of
    ``outer_y_min`` and not beyond the gripper, and it pushes y up."""
    task = ObstacleAvoidanceTask(max_obstacles=1, d_min=0.1, delta=0.25, outer_pass=True,
                                 outer_y_min=0.05, outer_band=0.1)
    assert task.dim == 3 and ObstacleAvoidanceTask(max_obstacles=2, outer_pass=True,
                                                   arm=False).dim == 4
    kin = YouBotKinematics()
    rng = np.random.default_rng(8)
    active = 0
    for _ in range(30):
        q, eta, st, mount, site = _arm_pose(rng, kin)
        u = (site - mount) / np.linalg.norm(site - mount)
        normal = np.array([-u[1], u[0]])
        along = rng.uniform(-0.3, 0.3)  # where the axis lies along u, from the base centre
        centre = eta[:2] + along * u + rng.choice([-1, 1]) * rng.uniform(0.4, 0.8) * normal
        obs = np.array([[centre[0], centre[1], 0.15]])
        st.update(q, eta, obstacles=obs)
        rows = task.update(st)
        x = task.x[2]
        assert x == pytest.approx((site - centre) @ u, abs=1e-9)
        reach = (site - eta[:2]) @ u
        y = x - reach
        assert y == pytest.approx(-along, abs=1e-9)
        near = max(rows.activation[0], rows.activation[1])
        if y <= -0.05 and y >= -(reach + 0.15):
            assert rows.activation[2] == pytest.approx(near)
            assert rows.reference_rate[2] > 0  # push the axis to the far side of the base
            active += near > 0
        if y >= 0.05:
            assert rows.activation[2] == 0.0
        J = rows.jacobian[2].copy()
        ydot = rng.normal(size=8) * 0.1
        assert _fd_row_rate(task, st, q, eta, obs, ydot, 2) == pytest.approx(J @ ydot, abs=1e-5)
    assert active >= 5
    # beyond the gripper (the object between) the row is off
    st.update(q, eta, obstacles=np.array([[*(site + 0.5 * u + 0.3 * normal), 0.15]]))
    assert task.update(st).activation[2] == 0.0
    # without the arm rows the vehicle row alone gates it
    base_only = ObstacleAvoidanceTask(max_obstacles=1, arm=False, d_min=0.1, delta=0.25)
    st.update(q, eta, obstacles=np.array([[*(eta[:2] + 0.2 * u + 0.6 * normal), 0.15]]))
    rows = base_only.update(st)
    assert 0.0 < rows.activation[1] <= rows.activation[0]
    with pytest.raises(ValueError, match="outer_band"):
        ObstacleAvoidanceTask(outer_pass=True, outer_band=0.0)
    # d_min was unchecked (-inf: the task off without a word), the switches went through
    # bool() ("no" switched the arm rows on), an infinite radius made every row active
    for kw, key in ((dict(d_min=-np.inf), "d_min"), (dict(d_min=np.nan), "d_min"),
                    (dict(d_min="0.1"), "d_min"), (dict(arm="no"), "arm"),
                    (dict(outer_pass=np.nan), "outer_pass"),
                    (dict(robot_radius=np.inf), "robot_radius"),
                    (dict(arm_radius=np.nan), "arm_radius")):
        with pytest.raises(ValueError, match=key):
            ObstacleAvoidanceTask(**kw)


def test_obstacle_stop_time_moves_the_band_out_by_the_approach_distance():
    """With ``stop_time`` the vehicle row's band starts ``stop_time`` times the base's measured
    speed toward the obstacle further out; moving away, or stop_time = 0, leaves the paper's
    band; the distance and the Jacobian are unchanged."""
    kw = dict(max_obstacles=1, robot_radius=0.3, d_min=0.1, delta=0.2, arm=False)
    plain = ObstacleAvoidanceTask(**kw, stop_time=0.0)
    braking = ObstacleAvoidanceTask(**kw, stop_time=0.5)
    rng = np.random.default_rng(11)
    for _ in range(20):
        eta, direction, d, centre = _obstacle_around(rng, 0.05, 0.6)
        obs = np.array([[centre[0], centre[1], 0.2]])
        speed = rng.uniform(0.05, 0.4)
        v_world = speed * direction  # straight at the obstacle
        v_base = _rotz(eta[2])[:2, :2].T @ v_world
        for sign in (1.0, -1.0):
            v = np.r_[sign * v_base, 0.0]
            r = plain.update(_state(np.zeros(5), eta, obstacles=obs, v=v))
            r0 = type("Rows", (), {k: np.array(getattr(r, k)) for k in
                                   ("activation", "jacobian", "reference_rate")})
            r1 = braking.update(_state(np.zeros(5), eta, obstacles=obs, v=v))
            assert braking.x[0] == pytest.approx(d)
            np.testing.assert_array_equal(r1.jacobian, r0.jacobian)
            if sign < 0:  # moving away: the paper's band
                assert r1.activation[0] == r0.activation[0]
                assert r1.reference_rate[0] == r0.reference_rate[0]
                continue
            # the braking task at d is the plain task at d - 0.5 * speed
            shifted = ObstacleAvoidanceTask(**{**kw, "d_min": 0.1 + 0.5 * speed}, stop_time=0.0)
            rs = shifted.update(_state(np.zeros(5), eta, obstacles=obs, v=v))
            assert r1.activation[0] == pytest.approx(rs.activation[0], abs=1e-12)
            assert r1.reference_rate[0] == pytest.approx(rs.reference_rate[0], abs=1e-12)
            assert r1.activation[0] >= r0.activation[0]


def test_obstacle_stop_time_must_be_finite_and_non_negative():
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="stop_time"):
            ObstacleAvoidanceTask(max_obstacles=1, stop_time=bad)


def test_joint_limits_task_takes_the_driver_parameter_set():
    """``limits="driver"`` puts the bands inside the driver's soft limits (what the env stops
    the arm at with ``arm_limits="driver"``); explicit bounds override the set; a cooperating
    agent's blocked-joint test reads the same ranges."""
    from controllers.cooperation import ControllerConfig
    from controllers.youbot.cooperative import CooperativeYouBotTPIK
    from controllers.youbot.params import DRIVER_JOINT_LOWER, DRIVER_JOINT_UPPER

    task = JointLimitsTask(limits="driver")
    np.testing.assert_array_equal(task.lower, DRIVER_JOINT_LOWER)
    np.testing.assert_array_equal(task.upper, DRIVER_JOINT_UPPER)
    np.testing.assert_array_equal(JointLimitsTask().upper, JOINT_UPPER)
    assert JointLimitsTask(limits="driver", lower=JOINT_LOWER).lower[1] == JOINT_LOWER[1]
    # a joint between the driver's limit and the mechanical one: fully active with the driver
    # set, still in the band's ramp with the mechanical one
    q = 0.5 * (JOINT_LOWER + JOINT_UPPER)
    q[1] = 0.5 * (DRIVER_JOINT_UPPER[1] + JOINT_UPPER[1])
    a_driver = task.update(_state(q, np.zeros(3))).activation[1]
    a_mech = JointLimitsTask().update(_state(q, np.zeros(3))).activation[1]
    assert a_driver == 1.0 and a_mech < 1.0
    with pytest.raises(ValueError, match="limits"):
        JointLimitsTask(limits="soft")
    cfg = ControllerConfig(task_params={"joint_limits": {"limits": "driver"}})
    tpik = CooperativeYouBotTPIK(1, task_params=cfg.task_params)
    assert tpik.joints_at_limit(q)[1] and not CooperativeYouBotTPIK(1).joints_at_limit(q)[1]
