"""The arm agreement: Algorithm 1 across agents (one step beyond the paper's Algorithm 2).

Algorithm 1 solves each arm (TPIK 2) against its base's *measured* velocity ``v``: the tool then
moves at ``J_b v + J_a qdot`` (``J_a``, ``J_b``: the arm and base columns of the 6x8 tool
Jacobian, prolonged to the object frame). A 5-joint arm spans only a 5-D subspace of twists, so
while the bases lag their set-points (start-up, steps of the reference, fast changes of the
cooperative velocity) each arm's best effort at the cooperative velocity differs from the
others', and the agents command different tool twists (eq. 7 broken).

With the agreement every agent also sends the linear equation its arm's tool twists satisfy
this cycle (:func:`arm_motion_constraint`), and every agent drives its arm with the twist
nearest the cooperative velocity that every arm can produce (:func:`agree_on_arm_motion`); its
base still tracks the cooperative velocity (TPIK 1), as in the paper. Once the bases track,
the two twists coincide (the Appendix property) and the policy is the paper's.
``docs/cooperation.md`` states the design and ``docs/results/`` the measurements.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controllers.cooperation import _core
from controllers.cooperation._core import (
    ARM_AGREEMENT_RTOL,
    RANK_RTOL,
    SHARED_DAMPING_TOOL_LEVEL,
)
from controllers.cooperation.equations import as_array
from controllers.tpik.task import check_number

__all__ = ["ARM_AGREEMENT_RTOL", "SHARED_DAMPING_TOOL_LEVEL", "agree_on_arm_motion", "arm_damping",
           "arm_joint_stops", "arm_motion_constraint"]


def arm_motion_constraint(tool_jacobian, base_velocity, *, rtol: float = RANK_RTOL,
                          fast: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The tool twists this agent's arm can produce this cycle, as linear equations.

    The agent can realise a twist ``x`` only if ``N (x - J_b v) = 0``, where the rows of ``N``
    span the orthogonal complement of ``range(J_a)`` (one row for a non-singular YouBot arm;
    more at arm singularities).

    Returns:
        ``(N, c)``: ``N`` (k, 6) with orthonormal rows, ``c = N J_b v`` (k,), ``k >= 1``. The
        rows are determined up to sign (and, for k > 1, rotation within the complement).

    ``fast`` (default): a compiled normal from the arm's Gram matrix when the arm is clearly of
    rank 5, else (and with ``fast=False``) the SVD.
    """
    J = as_array("tool_jacobian", tool_jacobian, (6, 8))
    v = as_array("base_velocity", base_velocity, (3,))
    rtol = float(rtol)
    if not (np.isfinite(rtol) and 0.0 < rtol < 1.0):
        raise ValueError(f"rtol: must lie in (0, 1), got {rtol}")
    return _core.arm_constraint(J, v, rtol, fast)


def arm_damping(tool_jacobian, base_velocity, *, lam: float = 1e-4, theta: float = 1e-3,
                joint_activation=None, fast: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The cost this agent's arm puts on a tool twist ``x`` when solved alone (TPIK 2's
    regularization ``lam``, ``theta``; the defaults are the cooperative policy's): ``||S x -
    d||^2``.

    The regularized solve of the arm for a twist ``r`` returns the arm twist ``a`` minimizing
    ``||a - r||^2 + sum_j (p_j / s_j^2) (u_j^T a)^2`` (``s_j``, ``u_j``: the arm's singular
    values and left singular vectors, ``p_j`` the bell of ``s_j^2``): ``S`` has one row
    ``sqrt(p_j) / s_j u_j^T`` per direction inside the band (0 to 5 rows), ``d = S J_b v``.

    ``joint_activation`` (5,) in [0, 1], optional: the joint-limit task's activations. A joint
    in the last stretch before its stop adds a cost on its rate (the joint-stop cost,
    ``controllers.cooperation._core.JOINT_STOP_COST``); the rows are then the five of
    ``W^(1/2) J_a^+``.

    ``fast`` (default): a compiled kernel (its rows may differ from the SVD's in order and
    sign; the cost is the same); ``fast=False``: numpy's SVD.
    """
    J = as_array("tool_jacobian", tool_jacobian, (6, 8))
    v = as_array("base_velocity", base_velocity, (3,))
    lam, theta = float(lam), float(theta)
    if not (np.isfinite(lam) and lam >= 0.0 and np.isfinite(theta) and theta > 0.0):
        raise ValueError(f"lam, theta: need lam >= 0 and theta > 0 (finite), got {lam}, {theta}")
    a = None
    if joint_activation is not None:
        a = as_array("joint_activation", joint_activation, (5,))
        if not ((a >= 0.0).all() and (a <= 1.0).all()):
            raise ValueError(f"joint_activation: must lie in [0, 1], got {a}")
    return _core.arm_damping(J, v, lam, theta, a, fast)


def arm_joint_stops(tool_jacobian, base_velocity, joint_activation, toward, *,
                    cost: float, allowed_rate=None) -> tuple[np.ndarray, np.ndarray]:
    """This agent's one-sided joint-stop rows for the plain arm agreement
    (``ControllerConfig.joint_stop_cost``): ``(S (m, 6), d (m,))``, one row per joint in its
    last stretch before its stop (activation above 0.5; ``m`` = 0 to 5), scaled so that ``S_j x -
    d_j`` is ``sqrt(w_j)`` times the rate at which twist ``x`` drives joint ``j`` toward its
    stop beyond ``allowed_rate_j`` (``w_j = cost beta^2 / (1.01 - a_j)``, ``beta`` rising from
    0 to 1 over the stretch).

    ``joint_activation`` (5,) in [0, 1]: the joint-limit task's activations; ``toward`` (5,),
    each +1 (the upper stop is the nearer) or -1 (the lower); ``allowed_rate`` (5,) >= 0
    [rad/s], optional (0): the rate toward the stop that costs nothing (the agent's is the
    joint's distance to its stop over ``ControllerConfig.joint_stop_time``).
    """
    J = as_array("tool_jacobian", tool_jacobian, (6, 8))
    v = as_array("base_velocity", base_velocity, (3,))
    a = as_array("joint_activation", joint_activation, (5,))
    if not ((a >= 0.0).all() and (a <= 1.0).all()):
        raise ValueError(f"joint_activation: must lie in [0, 1], got {a}")
    sign = as_array("toward", toward, (5,))
    if not np.all(np.abs(sign) == 1.0):
        raise ValueError(f"toward: each must be +1 or -1, got {sign}")
    cost = check_number("cost", cost)
    if not (np.isfinite(cost) and cost > 0.0):
        raise ValueError(f"cost: must be finite and > 0, got {cost}")
    r = None
    if allowed_rate is not None:
        r = as_array("allowed_rate", allowed_rate, (5,))
        if not (r >= 0.0).all():
            raise ValueError(f"allowed_rate: must be >= 0, got {r}")
    return _core.joint_stop_rows(J, v, a, sign, cost, r)


def agree_on_arm_motion(xtilde, constraints: Sequence, *, rtol: float = ARM_AGREEMENT_RTOL,
                        fast: bool = True, damping: Sequence | None = None,
                        joint_stops: Sequence | None = None) -> np.ndarray:
    """The twist closest to ``xtilde`` that every agent's arm can produce this cycle.

    ``constraints`` holds each agent's ``(N_i, c_i)`` of :func:`arm_motion_constraint`. The
    result is ``xtilde + N^# (c - N xtilde)`` over the stacked rows (the least-squares,
    minimum-change correction; rank tolerance ``rtol`` relative to the largest singular value
    of the stack). When every base does what its TPIK 1 asked, ``xtilde`` already satisfies
    every constraint and is returned unchanged up to rounding.

    ``fast`` (default): a compiled Cholesky solve of the normal equations when it certifies
    that the pseudo-inverse truncates nothing; the SVD otherwise (and with ``fast=False``).

    ``damping`` (shared damping): each agent's ``(S_i, d_i)`` of :func:`arm_damping`, in the
    order of ``constraints``. The result is then the twist ``z`` minimizing ``||z - xtilde||^2
    + sum_i ||S_i z - d_i||^2`` subject to the constraints: the arms' damping applied once, to
    the team's twist, instead of by each arm to its own.

    ``joint_stops`` (the joint-stop cost, without ``damping``): each agent's ``(S_i, d_i)`` of
    :func:`arm_joint_stops`. The plain agreement first; if it drives a joint toward its stop,
    that joint's row becomes a cost of the damped agreement above (one-sided: a joint moving
    away from its stop costs nothing). Without such a joint the plain agreement, bit for bit.
    """
    x = as_array("xtilde", xtilde, (6,))
    if not isinstance(constraints, Sequence) or len(constraints) < 1:
        raise ValueError("constraints: expected a non-empty sequence of (N_i, c_i)")
    checked = _row_pairs("constraints", constraints, ("N_i", "c_i"), allow_empty=False)
    rtol = float(rtol)
    if not (np.isfinite(rtol) and 0.0 < rtol < 1.0):
        raise ValueError(f"rtol: must lie in (0, 1), got {rtol}")
    if damping is not None and joint_stops is not None:
        raise ValueError("damping, joint_stops: give one (the shared damping carries a "
                         "joint-stop cost of its own)")
    if damping is None and joint_stops is None:
        return _core.agree(x, checked, rtol, fast)
    name, given = ("damping", damping) if damping is not None else ("joint_stops", joint_stops)
    if not isinstance(given, Sequence) or len(given) != len(checked):
        raise ValueError(f"{name}: expected one (S_i, d_i) per constraint ({len(checked)})")
    rows = _row_pairs(name, given, ("S_i", "d_i"), allow_empty=True)
    if damping is not None:
        return _core.agree_damped(x, checked, rows, rtol, fast)
    return _core.agree_joint_stops(x, checked, rows, rtol, fast)


def _row_pairs(name: str, items: Sequence, names: tuple[str, str], *, allow_empty: bool
               ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each ``(A_i (k, 6), b_i (k,))`` of ``items``, checked; ``allow_empty``: k may be 0 (an
    arm without a weak direction sends no damping row)."""
    out = []
    for i, item in enumerate(items):
        try:
            A, b = item
        except (TypeError, ValueError):
            raise ValueError(f"{name}[{i}]: expected a pair ({names[0]}, {names[1]})") from None
        if allow_empty and np.shape(A) == (0, 6) and np.shape(b) == (0,):
            out.append((np.zeros((0, 6)), np.zeros(0)))
            continue
        A = as_array(f"{name}[{i}][0]", A, (None, 6))
        out.append((A, as_array(f"{name}[{i}][1]", b, (A.shape[0],))))
    return out
