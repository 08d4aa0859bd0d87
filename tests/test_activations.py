"""Activation functions (paper eq. 2 and eq. 4, docs/tpik.md section 2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import (
    action_transition,
    dec_bell,
    inc_bell,
    keep_above,
    keep_below,
    keep_inside,
)


def test_dec_bell_values_and_shape():
    assert dec_bell(-1.0, 0.0, 2.0) == 1.0
    assert dec_bell(0.0, 0.0, 2.0) == 1.0
    assert dec_bell(1.0, 0.0, 2.0) == pytest.approx(0.5, abs=1e-15)
    assert dec_bell(2.0, 0.0, 2.0) == pytest.approx(0.0, abs=1e-15)
    assert dec_bell(5.0, 0.0, 2.0) == pytest.approx(0.0, abs=1e-15)
    # raised cosine in between, against the closed form
    x = 0.3
    assert dec_bell(x, 0.0, 2.0) == pytest.approx(0.5 * (1 + math.cos(math.pi * x / 2.0)))
    assert isinstance(dec_bell(0.5, 0.0, 1.0), float)
    out = dec_bell(np.linspace(-1, 3, 7).reshape(7, 1), 0.0, 2.0)
    assert out.shape == (7, 1)


def test_bells_are_complementary_monotone_and_c1():
    x = np.linspace(-0.5, 1.5, 4001)
    d = dec_bell(x, 0.0, 1.0)
    i = inc_bell(x, 0.0, 1.0)
    np.testing.assert_allclose(d + i, 1.0, atol=1e-15)
    assert np.all(np.diff(d) <= 1e-15) and np.all(np.diff(i) >= -1e-15)
    # continuous first derivative: the slope goes to zero at both band edges (no kink)
    h = 1e-6
    for edge in (0.0, 1.0):
        left = (dec_bell(edge, 0.0, 1.0) - dec_bell(edge - h, 0.0, 1.0)) / h
        right = (dec_bell(edge + h, 0.0, 1.0) - dec_bell(edge, 0.0, 1.0)) / h
        assert abs(left) < 1e-5 and abs(right) < 1e-5
    # max slope is pi/2 per band width, at the middle
    slope = np.abs(np.diff(d) / np.diff(x)).max()
    assert slope == pytest.approx(math.pi / 2, rel=1e-4)


def test_keep_above_and_below_bands():
    # keep above x_min = 1 with a band of 0.2: active at/below 1, inactive at/above 1.2
    assert keep_above(0.9, 1.0, 0.2) == 1.0
    assert keep_above(1.0, 1.0, 0.2) == 1.0
    assert keep_above(1.1, 1.0, 0.2) == pytest.approx(0.5)
    assert keep_above(1.2, 1.0, 0.2) == pytest.approx(0.0, abs=1e-15)
    # keep below x_max = 2 with a band of 0.5
    assert keep_below(1.0, 2.0, 0.5) == 0.0
    assert keep_below(1.75, 2.0, 0.5) == pytest.approx(0.5)
    assert keep_below(2.0, 2.0, 0.5) == pytest.approx(1.0)
    assert keep_below(2.4, 2.0, 0.5) == 1.0


def test_keep_inside_is_sum_of_both_bands_per_joint():
    q = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    lo = np.full(5, -1.5)
    hi = np.full(5, 1.5)
    a = keep_inside(q, lo, hi, 0.3)
    np.testing.assert_allclose(a, keep_above(q, -1.5, 0.3) + keep_below(q, 1.5, 0.3))
    assert a[0] == 1.0 and a[-1] == 1.0 and a[2] == 0.0
    assert np.all((a >= 0) & (a <= 1))
    with pytest.raises(ValueError, match="overlap"):
        keep_inside(0.0, -0.2, 0.2, 0.3)


def test_action_transition_factor():
    T = 1.0
    assert action_transition(True, True, 0.3, T) == 1.0
    assert action_transition(False, False, 0.3, T) == 0.0
    assert action_transition(False, True, 0.0, T) == 0.0
    assert action_transition(False, True, 0.5, T) == pytest.approx(0.5)
    assert action_transition(False, True, 2.0, T) == 1.0
    assert action_transition(True, False, 0.0, T) == 1.0
    assert action_transition(True, False, 0.25, T) == pytest.approx(dec_bell(0.25, 0, 1))
    assert action_transition(True, False, 1.0, T) == pytest.approx(0.0, abs=1e-15)
    # elapsed before t0 counts as not started
    assert action_transition(False, True, -1.0, T) == 0.0
    t = np.linspace(0, 2, 5)
    np.testing.assert_allclose(
        action_transition(False, True, t, T) + action_transition(True, False, t, T), 1.0
    )


@pytest.mark.parametrize(
    "call",
    [
        lambda: dec_bell(0.0, 1.0, 1.0),
        lambda: inc_bell(0.0, 2.0, 1.0),
        lambda: dec_bell(float("nan"), 0.0, 1.0),
        lambda: inc_bell(0.0, 0.0, float("inf")),
        lambda: keep_above(0.0, 0.0, 0.0),
        lambda: keep_below(0.0, 0.0, -1.0),
        lambda: keep_inside(0.0, -1.0, 1.0, 0.0),
        lambda: action_transition(True, False, 0.1, 0.0),
        lambda: action_transition(True, False, float("nan"), 1.0),
    ],
)
def test_bad_inputs_raise(call):
    with pytest.raises(ValueError):
        call()
