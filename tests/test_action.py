"""Levels, actions over a unified hierarchy, action transitions (paper sections 2.4, 2.7)."""

from __future__ import annotations

import copy
import pickle
from functools import partial

import numpy as np
import pytest

from controllers.tpik import Action, Level, TaskHierarchy, solve_tpik
from controllers.tpik.activations import dec_bell_scalar, inc_bell_scalar
from controllers.youbot import YouBotKinematics, YouBotState
from controllers.youbot.actions import (
    AC_LEVELS,
    AM_LEVELS,
    MANIPULABILITY_LAM,
    MANIPULABILITY_THETA,
    make_action_ac,
    make_action_am,
    make_youbot_hierarchy,
)
from controllers.youbot.tasks import JointLimitsTask, PreferredPoseTask, ToolPositionTask

reference = partial(solve_tpik, backend="reference")

Q0 = np.array([0.2, 0.8, -1.3, 1.1, 0.1])
ETA0 = np.array([0.3, -0.2, 0.4])
OBST = np.array([[1.0, 0.6, 0.2]])


def _state(q=Q0, eta=ETA0, time=0.0):
    st = YouBotState(YouBotKinematics(), max_obstacles=1)
    return st.update(q, eta, base_velocity=np.zeros(3), obstacles=OBST, time=time)


def _set_targets(h, st):
    if "tool_position" in h.tasks:
        h.tasks["tool_position"].set_target(st.tool_position + np.array([0.4, 0.3, -0.1]))
    if "tool_velocity" in h.tasks:
        h.tasks["tool_velocity"].set_reference([0.1, -0.05, 0.02, 0.0, 0.1, 0.0])
    if "constrained_tool_velocity" in h.tasks:
        h.tasks["constrained_tool_velocity"].set_reference([0.1, -0.05, 0.02, 0.0, 0.1, 0.0])


def test_am_factory_has_the_paper_levels_and_stacks_the_tasks():
    h = make_action_am(max_obstacles=1)
    assert [lv.name for lv in h.levels] == list(AM_LEVELS)
    st = _state()
    _set_targets(h, st)
    h.update(st)
    s = h.stack("Am")
    assert s.level_sizes == (5, 3, 1, 3, 3, 5)  # obstacle: the base, arm and outer-pass rows
    expected = [h.tasks[n].update(st) for n in AM_LEVELS]  # fresh rows of every task
    np.testing.assert_array_equal(s.activation, np.concatenate([r.activation for r in expected]))
    np.testing.assert_array_equal(s.jacobian, np.vstack([r.jacobian for r in expected]))
    np.testing.assert_array_equal(s.reference_rate,
                                  np.concatenate([r.reference_rate for r in expected]))
    levels = s.levels(include_inactive=True)
    assert len(levels) == 6
    assert levels[2][3:] == (MANIPULABILITY_LAM, MANIPULABILITY_THETA)
    assert all(len(lv) == 3 for k, lv in enumerate(levels) if k != 2)
    np.testing.assert_array_equal(s.jacobian[s.level_rows("tool_position")],
                                  st.tool_jacobian[:3])


def test_compiled_solver_matches_reference_on_the_hierarchy():
    for h, action in ((make_action_am(1), "Am"), (make_youbot_hierarchy(1), None)):
        st = _state()
        _set_targets(h, st)
        h.update(st)
        s = h.stack(action)
        y_ref = reference(s.levels())
        y_fast = h.make_solver(action).solve(*s.arrays)
        np.testing.assert_allclose(y_fast, y_ref, atol=1e-10)


def test_an_action_stack_reproduces_a_dedicated_hierarchy():
    unified = make_youbot_hierarchy(1)
    st = _state()
    for name, dedicated in (("Am", make_action_am(1)), ("Ac", make_action_ac(1))):
        _set_targets(unified, st)
        _set_targets(dedicated, st)
        unified.update(st)
        dedicated.update(st)
        np.testing.assert_allclose(reference(unified.stack(name).levels()),
                                   reference(dedicated.stack(name).levels()), atol=1e-12)
    assert unified.actions["Ac"].levels == AC_LEVELS


def test_stacks_reserve_top_rows_and_survive_copies():
    h = make_action_ac(1)
    st = _state()
    _set_targets(h, st)
    h.update(st)
    plain, topped = h.stack("Ac"), h.stack("Ac", top=3)
    assert topped.full_activation.shape[0] == plain.activation.shape[0] + 3
    np.testing.assert_array_equal(topped.jacobian, plain.jacobian)
    for clone in (copy.deepcopy(h), pickle.loads(pickle.dumps(h))):
        clone.update(st)
        c = clone.stack("Ac", top=3)
        np.testing.assert_array_equal(c.jacobian, plain.jacobian)
        # a copy's views belong to the copy: updating it leaves the original alone
        clone.tasks["constrained_tool_velocity"].set_reference(np.full(6, 9.0))
        clone.update(st)
        assert clone.stack("Ac").reference_rate[0] == 9.0
        assert h.stack("Ac").reference_rate[0] != 9.0
        np.testing.assert_array_equal(clone.rows("constrained_tool_velocity").reference_rate,
                                      9.0)


def test_transition_factors_follow_section_2_7():
    h = make_youbot_hierarchy(1, initial="Am", transition_time=2.0)
    np.testing.assert_array_equal(
        h.transition_factors(5.0), [n in AM_LEVELS for n in h.level_index])
    h.set_action("Ac", time=10.0)
    for t in (9.0, 10.0, 10.5, 11.0, 11.7, 12.0, 20.0):
        f = h.transition_factors(t)
        e = max(t - 10.0, 0.0)
        for n, k in h.level_index.items():
            if n in AM_LEVELS and n in AC_LEVELS:
                assert f[k] == 1.0
            elif n in AC_LEVELS:
                assert f[k] == pytest.approx(inc_bell_scalar(e, 0.0, 2.0))
            elif n in AM_LEVELS:
                assert f[k] == pytest.approx(dec_bell_scalar(e, 0.0, 2.0))
            else:
                assert f[k] == 0.0
    # after the transition only the new action's levels are left in the unified stack
    st = _state(time=12.5)
    _set_targets(h, st)
    h.update(st)
    assert [n for n, f in zip(h.level_index, h.transition_factor, strict=True) if f > 0] == \
        list(AC_LEVELS)


def test_transition_is_continuous_in_the_output():
    h = make_youbot_hierarchy(1, initial="Am", transition_time=1.0)
    st = _state()
    _set_targets(h, st)
    h.update(st, time=0.99)
    y_before = reference(h.stack().levels())
    h.set_action("Ac", time=1.0)
    ys = []
    for t in np.linspace(1.0, 2.2, 121):
        h.update(st, time=t)
        ys.append(reference(h.stack().levels()))
    ys = np.array(ys)
    # at t0 the output is still the old action's; then it moves without jumps to the new one
    np.testing.assert_allclose(ys[0], y_before, atol=1e-9)
    assert np.max(np.abs(np.diff(ys, axis=0))) < 0.2 * np.max(np.abs(ys[-1] - ys[0]))
    h2 = make_action_ac(1)
    _set_targets(h2, st)
    h2.update(st)
    np.testing.assert_allclose(ys[-1], reference(h2.stack("Ac").levels()), atol=1e-12)


def test_shared_task_at_two_priorities_is_updated_once_and_stacked_twice():
    # the unified list U: A < D1 < B, C, D2 of section 2.7, with D = tool position
    jl, pp, tp = JointLimitsTask(), PreferredPoseTask(), ToolPositionTask()
    calls = []
    orig = tp.update

    def counting_update(state, out=None):
        calls.append(1)
        return orig(state, out)

    tp.update = counting_update
    h = TaskHierarchy(
        [Level("A", jl), Level("D1", tp), Level("BC", pp), Level("D2", tp)],
        [Action("A1", ["A", "BC", "D2"]), Action("A2", ["A", "D1", "BC"])])
    st = _state()
    tp.set_target(st.tool_position + 0.1)
    h.update(st)
    assert len(calls) == 1
    s = h.stack()
    np.testing.assert_array_equal(s.jacobian[s.level_rows("D1")], st.tool_jacobian[:3])
    np.testing.assert_array_equal(s.jacobian[s.level_rows("D2")], st.tool_jacobian[:3])
    np.testing.assert_array_equal(s.activation[s.level_rows("D1")], 0.0)  # not in A1
    np.testing.assert_array_equal(s.activation[s.level_rows("D2")], 1.0)
    # the same tasks in a second hierarchy: each hierarchy has its own rows
    h2 = TaskHierarchy([Level("A", jl), Level("D1", tp), Level("BC", pp), Level("D2", tp)],
                       [Action("A1", ["A", "BC", "D2"])])
    h2.update(st)
    np.testing.assert_array_equal(h2.stack().activation, s.activation)
    np.testing.assert_array_equal(h2.stack().jacobian, s.jacobian)


def test_bad_hierarchies_are_refused():
    jl, pp = JointLimitsTask(), PreferredPoseTask()
    levels = [Level("a", jl), Level("b", pp)]
    with pytest.raises(ValueError, match="unknown level"):
        TaskHierarchy(levels, [Action("x", ["a", "c"])])
    with pytest.raises(ValueError, match="unified order"):
        TaskHierarchy(levels, [Action("x", ["b", "a"])])
    with pytest.raises(ValueError, match="distinct"):
        TaskHierarchy([Level("a", jl), Level("a", pp)], [Action("x", ["a"])])
    with pytest.raises(ValueError, match="both lam and theta"):
        Level("m", jl, lam=1e-6)
    with pytest.raises(ValueError, match="Task"):
        Level("m", [])
    h = TaskHierarchy(levels, [Action("x", ["a", "b"])])
    with pytest.raises(ValueError, match="unknown action"):
        h.set_action("y", time=0.0)
    with pytest.raises(ValueError, match="unknown action"):
        h.stack("y")
    with pytest.raises(ValueError, match="unknown task names"):
        make_youbot_hierarchy(task_params={"nope": {}})


class _Scalar:
    """A stand-in state: the manipulability task reads ``mu`` and its gradient only."""

    def __init__(self, mu):
        self.mu, self.mu_gradient, self.time = float(mu), np.ones(5), 0.0


def _manip_hierarchy(release_rate):
    from controllers.youbot.tasks import ManipulabilityTask

    task = ManipulabilityTask(mu_min=0.003, delta=0.003, release_rate=release_rate)
    return TaskHierarchy([Level("manipulability", task)], [Action("A", ["manipulability"])]), task


def test_release_limit_bounds_the_fall_of_an_activation_and_never_its_rise():
    # docs/tpik.md section 2: a_k = max(a(x_k), a_{k-1} - r dt), against the bell computed
    # independently (dec_bell of the task's band)
    h, task = _manip_hierarchy(0.2)
    dt = 0.01
    mus = [0.0035, 0.0038, 0.0042, 0.0052, 0.0070, 0.0065, 0.0036, 0.0031, 0.0060, 0.0100]
    held = None
    for mu in mus:
        h.update(_Scalar(mu), dt=dt)
        natural = dec_bell_scalar(mu, 0.003, 0.006)
        want = natural if held is None else max(natural, held - 0.2 * dt)
        a = h.rows("manipulability").activation[0]
        assert a == pytest.approx(want, abs=1e-15)
        assert a >= natural  # the limit only ever keeps the task more active
        held = a
    # the fall was limited (from the band's middle to beyond it takes many cycles) ...
    assert h.rows("manipulability").activation[0] > 0
    # ... the rise was not: entering the band again follows eq. 2 in the same cycle
    h.update(_Scalar(0.0031), dt=dt)
    assert h.rows("manipulability").activation[0] == pytest.approx(
        dec_bell_scalar(0.0031, 0.003, 0.006))
    # no dt (the paper's plain update) and a reset both give eq. 2's activation
    h.update(_Scalar(0.01))
    assert h.rows("manipulability").activation[0] == 0.0
    h.update(_Scalar(0.0031), dt=dt)
    h.reset_release()
    h.update(_Scalar(0.01), dt=dt)
    assert h.rows("manipulability").activation[0] == 0.0
    assert h.has_release_limit and task.release_rate == 0.2


def test_release_limit_is_off_by_default_and_refuses_bad_rates():
    from controllers.youbot.tasks import ManipulabilityTask

    h, _ = _manip_hierarchy(float("inf"))
    assert not h.has_release_limit
    h.update(_Scalar(0.0031), dt=0.01)
    h.update(_Scalar(0.01), dt=0.01)
    assert h.rows("manipulability").activation[0] == 0.0
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="release_rate"):
            ManipulabilityTask(release_rate=bad)
        with pytest.raises(ValueError, match="release_rate"):
            JointLimitsTask(release_rate=bad)
    h, _ = _manip_hierarchy(0.2)
    h.update(_Scalar(0.0031), dt=0.01)
    with pytest.raises(ValueError, match="dt"):
        h.update(_Scalar(0.01), dt=float("nan"))
    h.update(_Scalar(0.01), dt=0.01)  # still usable
    assert 0 < h.rows("manipulability").activation[0] < 1


def test_release_limit_survives_copies_and_limits_every_joint_row():
    h = TaskHierarchy([Level("joint_limits", JointLimitsTask(release_rate=1.0))],
                      [Action("A", ["joint_limits"])])
    st = _state(q=np.array([2.9, 0.8, -1.3, 1.1, 0.1]))  # joint 1 deep in its upper band
    h.update(st, dt=0.01)
    a0 = h.rows("joint_limits").activation.copy()
    assert a0[0] > 0.5
    st_out = _state(q=Q0)  # every joint out of its bands: eq. 2 says 0
    twin = pickle.loads(pickle.dumps(h))
    for hh in (h, twin, copy.deepcopy(h)):
        hh.update(st_out, dt=0.01)
        np.testing.assert_allclose(hh.rows("joint_limits").activation,
                                   np.maximum(a0 - 0.01, 0.0), atol=1e-15)
