"""The YouBot model against the numbers of docs/youbot.md (candle-pose check values)."""

import mujoco
import numpy as np
import pytest

from coop_env import robot as rb

P = "youbot/"


@pytest.fixture(scope="module")
def model():
    return rb.single_robot_model(P)


def _forward(model, qarm, base=(0.0, 0.0, 0.0)):
    data = mujoco.MjData(model)
    for name, v in zip(rb.BASE_JOINTS, base, strict=True):
        data.qpos[model.jnt_qposadr[model.joint(P + name).id]] = v
    for name, v in zip(rb.ARM_JOINTS, qarm, strict=True):
        data.qpos[model.jnt_qposadr[model.joint(P + name).id]] = v
    mujoco.mj_kinematics(model, data)
    return data


def test_candle_pose_check_values(model):
    d = _forward(model, np.zeros(5))
    h = rb.BASE_HEIGHT  # base frame height: docs/youbot.md values are in the base frame
    anchor = {j: d.xanchor[model.joint(P + j).id] for j in rb.ARM_JOINTS}
    assert anchor["joint1"][0] == pytest.approx(0.167, abs=1e-9)
    np.testing.assert_allclose(anchor["joint2"], [0.200, 0, 0.161 + h], atol=1e-9)
    np.testing.assert_allclose(anchor["joint3"], [0.200, 0, 0.316 + h], atol=1e-9)
    np.testing.assert_allclose(anchor["joint4"], [0.200, 0, 0.451 + h], atol=1e-9)
    tool = d.site_xpos[model.site(P + "tool").id]
    # 0.2175 m from joint 4 (0.130 + 0.0875), link 5 offset -0.002 in x
    np.testing.assert_allclose(tool, [0.198, 0, 0.451 + 0.2175 + h], atol=1e-9)
    # the 0.655 m arm height is 0.147 + 0.155 + 0.135 + 0.218: joint 2 to the tool point is
    # the last three terms (0.218 rounded from 0.2175)
    assert tool[2] - anchor["joint2"][2] == pytest.approx(0.155 + 0.135 + 0.218, abs=1e-3)


def test_joint_axes_and_limits(model):
    d = _forward(model, np.zeros(5))
    axes = {j: d.xaxis[model.joint(P + j).id] for j in rb.ARM_JOINTS}
    np.testing.assert_allclose(axes["joint1"], [0, 0, 1], atol=1e-12)
    for j in ("joint2", "joint3", "joint4"):
        np.testing.assert_allclose(axes[j], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(axes["joint5"], [0, 0, 1], atol=1e-12)
    for k, j in enumerate(rb.ARM_JOINTS):
        np.testing.assert_allclose(model.jnt_range[model.joint(P + j).id],
                                   rb.ARM_JOINT_LIMITS[k])
        act = model.actuator(P + j)
        np.testing.assert_allclose(act.ctrlrange, [-np.pi / 2, np.pi / 2])
        np.testing.assert_allclose(act.forcerange, [-rb.ARM_EFFORT[k], rb.ARM_EFFORT[k]])


def test_base_joints_are_world_pose(model):
    """qpos[base_x, base_y, base_yaw] is the base pose in the world, at 0.084 m height."""
    base = (1.3, -0.7, 0.9)
    d = _forward(model, np.zeros(5), base)
    bid = model.body(P + "base").id
    np.testing.assert_allclose(d.xpos[bid], [1.3, -0.7, rb.BASE_HEIGHT], atol=1e-12)
    yaw = np.arctan2(d.xmat[bid][3], d.xmat[bid][0])
    assert yaw == pytest.approx(0.9)
    # the arm mount turns with the base: joint 1 at 0.167 m ahead along the heading
    a1 = d.xanchor[model.joint(P + "joint1").id]
    np.testing.assert_allclose(a1[:2], [1.3 + 0.167 * np.cos(0.9), -0.7 + 0.167 * np.sin(0.9)],
                               atol=1e-12)


def test_tool_pose_bent_arm_matches_planar_geometry(model):
    """Independent planar forward kinematics of joints 2-4 (pitch chain) vs MuJoCo."""
    q = np.array([0.0, 0.4, 0.7, -0.5, 0.3])
    d = _forward(model, q)
    th = np.cumsum(q[1:4])
    x = 0.200 + 0.155 * np.sin(th[0]) + 0.135 * np.sin(th[1]) + 0.2175 * np.sin(th[2]) \
        - 0.002 * np.cos(th[2])
    z = 0.161 + rb.BASE_HEIGHT + 0.155 * np.cos(th[0]) + 0.135 * np.cos(th[1]) \
        + 0.2175 * np.cos(th[2]) + 0.002 * np.sin(th[2])
    np.testing.assert_allclose(d.site_xpos[model.site(P + "tool").id], [x, 0, z], atol=1e-9)


def test_masses_and_names(model):
    for name in ("base", "arm_base", "link1", "link5", "finger_l", "finger_r", "wheel_fl"):
        assert model.body(P + name).id > 0
    assert model.body(P + "link2").mass[0] == pytest.approx(1.155)
    total = sum(model.body_mass[1:])
    assert total == pytest.approx(rb.youbot_mass())
    assert all(model.body_gravcomp[model.body(P + n).id] == 1 for n in ("link1", "link4"))


def test_base_servo_time_constant():
    """A velocity step on base_x is tracked as a first-order lag with time constant tau."""
    tau = 0.2
    m = rb.single_robot_model(P, rb.RobotParams(base_time_constant=tau))
    d = mujoco.MjData(m)
    d.ctrl[m.actuator(P + "base_x").id] = 0.5
    dof = m.jnt_dofadr[m.joint(P + "base_x").id]
    steps = int(round(tau / m.opt.timestep))
    for _ in range(steps):
        mujoco.mj_step(m, d)
    assert d.qvel[dof] == pytest.approx(0.5 * (1 - np.exp(-1)), rel=0.05)


def test_bad_params():
    with pytest.raises(ValueError, match="base_time_constant"):
        rb.RobotParams(base_time_constant=0.0)


def test_driver_soft_limits_are_the_ros_description_limits_inside_the_mechanical_ones():
    """The driver's soft limits, computed from its configuration (encoder ticks, gear ratios,
    directions), are the joint limits that the ROS youbot_description publishes in the
    driver's convention (zero at the calibration stop), moved to the candle convention; each
    lies inside its mechanical limit by 0.01-0.21 rad."""
    import youbot_description as yd

    ros_lower = np.array([0.0100692, 0.0100692, -5.0265482, 0.0221239, 0.1106194])
    ros_upper = np.array([5.8401396, 2.6179939, -0.015708, 3.4292033, 5.6415927])
    candle = np.radians([169.0, 65.0, -146.0, 102.5, 167.5])
    np.testing.assert_allclose(yd.CANDLE_IN_DRIVER, candle, atol=1e-4)
    np.testing.assert_allclose(yd.driver_joint_lower(), ros_lower - candle, atol=2e-4)
    np.testing.assert_allclose(yd.driver_joint_upper(), ros_upper - candle, atol=2e-4)
    inside_lo = np.array(yd.driver_joint_lower()) - np.array(yd.joint_lower())
    inside_hi = np.array(yd.joint_upper()) - np.array(yd.driver_joint_upper())
    assert np.all(inside_lo > 0.005) and np.all(inside_lo < 0.21)
    assert np.all(inside_hi > 0.005) and np.all(inside_hi < 0.21)
