"""YouBot kinematic model (controllers.youbot) against MuJoCo's kinematics of the coop_env model,
the numpy reference, finite differences, and the check values of docs/youbot.md."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.youbot.kinematics import (
    YouBotKinematics,
    YouBotState,
    manipulability_reference,
    obstacles_from_observation,
    quat_to_rotation,
    tool_pose_jacobian_reference,
)
from controllers.youbot.params import JOINT_LOWER, JOINT_UPPER

mujoco = pytest.importorskip("mujoco")


def _rotz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _random_rotation(rng):
    qv = rng.normal(size=4)
    qv /= np.linalg.norm(qv)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, qv)
    return R.reshape(3, 3)


def _configs(rng, count):
    for _ in range(count):
        q = rng.uniform(JOINT_LOWER, JOINT_UPPER)
        eta = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-np.pi, np.pi)])
        yield q, eta


@pytest.fixture(scope="module")
def mj():
    robot = pytest.importorskip("coop_env.robot")
    model = robot.single_robot_model(prefix="youbot/")
    data = mujoco.MjData(model)
    return model, data


def _mj_tool(model, data, q, eta, offset_p=None):
    """MuJoCo tool pose and 6x8 Jacobian w.r.t. [qdot; v_base_frame]."""
    def jid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "youbot/" + name)

    data.qpos[:] = model.qpos0
    for name, val in zip(["base_x", "base_y", "base_yaw"], eta, strict=True):
        data.qpos[model.jnt_qposadr[jid(name)]] = val
    for i in range(5):
        data.qpos[model.jnt_qposadr[jid(f"joint{i + 1}")]] = q[i]
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "youbot/tool")
    p = data.site_xpos[sid].copy()
    R = data.site_xmat[sid].reshape(3, 3).copy()
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    if offset_p is None:
        mujoco.mj_jacSite(model, data, jacp, jacr, sid)
    else:
        p = p + R @ offset_p
        bid = model.site_bodyid[sid]
        mujoco.mj_jac(model, data, jacp, jacr, p, bid)
    J6 = np.vstack([jacp, jacr])
    cols = [model.jnt_dofadr[jid(f"joint{i + 1}")] for i in range(5)]
    Jarm = J6[:, cols]
    # world-frame joint velocities [xdot, ydot, psidot] = [R(psi) [vx, vy]; wz]
    Jw = J6[:, [model.jnt_dofadr[jid(n)] for n in ("base_x", "base_y", "base_yaw")]]
    T = np.zeros((3, 3))
    T[:2, :2] = _rotz(eta[2])[:2, :2]
    T[2, 2] = 1.0
    return p, R, np.hstack([Jarm, Jw @ T])


def test_candle_pose_matches_youbot_md():
    kin = YouBotKinematics()
    p, R = kin.tool_pose(np.zeros(5), np.zeros(3))
    # x: 0.143 + 0.024 + 0.033 - 0.002; z: base height + 0.161 to joint 2, then the links
    np.testing.assert_allclose(p, [0.198, 0.0, 0.084 + 0.161 + 0.155 + 0.135 + 0.130 + 0.0875])
    np.testing.assert_allclose(R, np.eye(3), atol=1e-15)


def test_pose_and_jacobian_match_mujoco(mj):
    model, data = mj
    kin = YouBotKinematics()
    rng = np.random.default_rng(0)
    for q, eta in _configs(rng, 100):
        p, R, J = kin.tool_pose_jacobian(q, eta)
        pm, Rm, Jm = _mj_tool(model, data, q, eta)
        np.testing.assert_allclose(p, pm, atol=1e-9)
        np.testing.assert_allclose(R, Rm, atol=1e-9)
        np.testing.assert_allclose(J, Jm, atol=1e-9)
        np.testing.assert_allclose(kin.arm_jacobian(q, eta), Jm[:, :5], atol=1e-9)


def test_offset_tool_frame_matches_mujoco_point_jacobian(mj):
    model, data = mj
    rng = np.random.default_rng(1)
    for q, eta in _configs(rng, 30):
        off_p = rng.uniform(-0.3, 0.3, size=3)
        off_R = _random_rotation(rng)
        kin = YouBotKinematics(off_p, off_R)
        p, R, J = kin.tool_pose_jacobian(q, eta)
        pm, Rm, Jm = _mj_tool(model, data, q, eta, offset_p=off_p)
        np.testing.assert_allclose(p, pm, atol=1e-9)
        np.testing.assert_allclose(R, Rm @ off_R, atol=1e-9)
        np.testing.assert_allclose(J, Jm, atol=1e-9)
        # a per-call offset overrides the constructor's
        p0, R0 = YouBotKinematics().tool_pose(q, eta, off_p, off_R)
        np.testing.assert_allclose(p0, p, atol=1e-12)
        np.testing.assert_allclose(R0, R, atol=1e-12)


def test_kernel_matches_numpy_reference_and_finite_differences():
    kin = YouBotKinematics([0.05, -0.02, 0.1], _rotz(0.3))
    rng = np.random.default_rng(2)
    h = 1e-6
    for q, eta in _configs(rng, 30):
        p, R, J = kin.tool_pose_jacobian(q, eta)
        pr, Rr, Jr = tool_pose_jacobian_reference(q, eta, kin.tool_offset_position,
                                                  kin.tool_offset_rotation)
        np.testing.assert_allclose(J, Jr, atol=1e-12)
        # integrate ydot with the base velocity in the base frame: the twist must match J ydot
        ydot = rng.normal(size=8)

        def config_at(t, q=q, eta=eta, ydot=ydot):
            # exact motion of the base over a short time with constant body velocity is not
            # needed: to first order eta_dot = [R(psi) v_xy; wz]
            etadot = np.r_[_rotz(eta[2])[:2, :2] @ ydot[5:7], ydot[7]]
            return q + t * ydot[:5], eta + t * etadot

        qa, ea = config_at(h)
        qb, eb = config_at(-h)
        pa, Ra = kin.tool_pose(qa, ea)
        pb, Rb = kin.tool_pose(qb, eb)
        v_fd = (pa - pb) / (2 * h)
        W = (Ra - Rb) / (2 * h) @ R.T  # skew(w)
        w_fd = np.array([W[2, 1], W[0, 2], W[1, 0]])
        np.testing.assert_allclose(J @ ydot, np.r_[v_fd, w_fd], atol=1e-7)


def test_manipulability_gradient_against_finite_differences():
    kin = YouBotKinematics()
    rng = np.random.default_rng(3)
    h = 1e-6
    checked = 0
    for q, _ in _configs(rng, 60):
        mu, grad = kin.manipulability(q)
        sv = np.linalg.svd(kin.arm_jacobian(q), compute_uv=False)
        np.testing.assert_allclose(mu, np.prod(sv), rtol=1e-6, atol=1e-12)
        if sv[-1] < 1e-3:  # mu is not differentiable where singular values cross zero
            continue
        fd = np.array([
            (kin.manipulability(q + h * e)[0] - kin.manipulability(q - h * e)[0]) / (2 * h)
            for e in np.eye(5)
        ])
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-8)
        # the trace formula with finite-difference dJ/dq agrees (independent of the kernel)
        mu_r, grad_r = manipulability_reference(q)
        np.testing.assert_allclose(grad, grad_r, rtol=1e-5, atol=1e-9)
        checked += 1
    assert checked > 40


def test_manipulability_independent_of_base_and_finite_at_candle():
    kin = YouBotKinematics()
    mu, grad = kin.manipulability(np.zeros(5))
    assert 0.0 <= mu < 1e-6  # the candle pose is singular (joints 2-4 aligned)
    assert np.all(np.isfinite(grad))
    q = np.array([0.4, 0.6, -1.1, 0.9, 0.3])
    ja = kin.arm_jacobian(q, np.array([1.0, -2.0, 2.5]))
    jb = kin.arm_jacobian(q)
    np.testing.assert_allclose(np.linalg.svd(ja, compute_uv=False),
                               np.linalg.svd(jb, compute_uv=False), atol=1e-12)


def test_state_cache_matches_methods():
    off_R = _rotz(-0.7)
    kin = YouBotKinematics([0.1, 0.0, 0.2], off_R)
    state = YouBotState(kin, max_obstacles=2)
    q = np.array([0.3, 0.5, -1.0, 0.7, -0.2])
    eta = np.array([0.5, 0.2, 1.0])
    state.update(q, eta, base_velocity=[0.1, 0.0, 0.2], obstacles=[[1.0, 1.0, 0.2]])
    p, R, J = kin.tool_pose_jacobian(q, eta)
    np.testing.assert_allclose(state.tool_position, p)
    np.testing.assert_allclose(state.tool_rotation, R)
    np.testing.assert_allclose(state.tool_jacobian, J)
    mu, grad = kin.manipulability(q)  # of the tool site, whatever the offset
    assert state.mu == pytest.approx(mu)
    np.testing.assert_allclose(state.mu_gradient, grad, atol=1e-12)
    assert state.obstacles[1, 2] < 0  # unused slot


def test_bad_input_raises():
    kin = YouBotKinematics()
    with pytest.raises(ValueError, match="q must have shape"):
        kin.tool_pose(np.zeros(4), np.zeros(3))
    with pytest.raises(ValueError, match="eta must be finite"):
        kin.tool_pose(np.zeros(5), [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="rotation"):
        YouBotKinematics(tool_offset_rotation=2 * np.eye(3))
    state = YouBotState(kin, max_obstacles=1)
    with pytest.raises(ValueError, match="max_obstacles"):
        state.update(np.zeros(5), np.zeros(3), obstacles=np.zeros((2, 3)))


def test_obstacles_from_observation_rows():
    rows = np.array([[0.5, -1.0, 0.2, 1.0], [0.0, 0.0, 0.0, 0.0]])
    world = obstacles_from_observation(rows.ravel(), [1.0, 2.0, 0.3])
    np.testing.assert_allclose(world, [[1.5, 1.0, 0.2], [1.0, 2.0, -1.0]])
    with pytest.raises(ValueError, match="obstacle rows"):
        obstacles_from_observation(np.zeros((2, 3)), np.zeros(3))


def test_quat_to_rotation_is_mujocos_and_refuses_zero():
    rng = np.random.default_rng(5)
    for _ in range(20):
        qv = rng.normal(size=4)
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, qv / np.linalg.norm(qv))
        np.testing.assert_allclose(quat_to_rotation(3.0 * qv), R.reshape(3, 3), atol=1e-14)
    with pytest.raises(ValueError, match="quaternion"):
        quat_to_rotation(np.zeros(4))
    with pytest.raises(ValueError, match="quaternion"):
        quat_to_rotation([1.0, np.nan, 0.0, 0.0])


def test_the_controllers_and_the_simulator_read_the_same_robot_numbers():
    """youbot_description is written once; the controllers' parameters and the MuJoCo model
    both come from it (a changed number changes both)."""
    import youbot_description as yd
    from controllers.youbot import params
    from coop_env import robot as rb

    np.testing.assert_array_equal(params.LINK_OFFSETS, [link.position for link in yd.ARM_LINKS])
    np.testing.assert_array_equal(params.JOINT_LOWER, rb.ARM_JOINT_LIMITS[:, 0])
    np.testing.assert_array_equal(params.JOINT_UPPER, rb.ARM_JOINT_LIMITS[:, 1])
    np.testing.assert_array_equal(params.TOOL_SITE_OFFSET, rb.TOOL_POS)
    assert params.BASE_HEIGHT == rb.BASE_HEIGHT
    np.testing.assert_array_equal(params.VELOCITY_LIMITS, rb.ACTION_HIGH)
