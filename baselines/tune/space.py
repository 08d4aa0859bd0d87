"""The declared search space of ``coop-env tune``: every tunable parameter of the control
layer, its range and where it goes in a :class:`controllers.ControllerConfig`.

The paper's conclusions name "possible automatic tuning procedures for the KCL gains" as future
work. What is tuned here is the kinematic control layer the robots run: eq. 19's weight floor,
the task gains and activation bands, the regularization thresholds of the three solves, the
arm agreement (and its base prediction) and the fusion rule. Not tuned: the scenario's
goal-reaching position loop (the operator's stand-in in the obstacle scenario: a faster loop
would buy time to goal by changing the task, not the controller) and eta
(``docs/results/eta_per_tpik.md``).

Each :class:`Param` names a path into ``ControllerConfig.to_dict()``: ``"mu0"``,
``"task_params.obstacle_avoidance.d_min"``, ``"tpik2.theta"``. :data:`SPACES` holds the full
space and a small one (``mu0`` and the obstacle band, for quick studies and the tests).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.cooperation.config import DEFAULT_CONFIG, ControllerConfig
from controllers.youbot.params import N_ARM

__all__ = ["FULL", "SMALL", "SPACES", "Param", "config_from_params", "default_params"]


@dataclass(frozen=True)
class Param:
    """One tunable parameter: ``name`` (Optuna's), ``path`` into the config dict, ``kind``
    (``"float"``, ``"bool"``, ``"choice"``), a range (``low``, ``high``, ``log``) or
    ``choices``. ``joints``: for a per-joint vector (the joint-limit bands), the entries this
    parameter sets; the others keep the base config's values."""

    name: str
    path: str
    kind: str = "float"
    low: float = 0.0
    high: float = 1.0
    log: bool = False
    choices: tuple = ()
    joints: tuple[int, ...] | None = None

    def suggest(self, trial) -> Any:
        if self.kind == "float":
            return trial.suggest_float(self.name, self.low, self.high, log=self.log)
        if self.kind == "bool":
            return trial.suggest_categorical(self.name, [True, False])
        return trial.suggest_categorical(self.name, list(self.choices))


FULL: tuple[Param, ...] = (
    Param("mu0", "mu0", low=1e-3, high=1.0, log=True),
    Param("obstacle_d_min", "task_params.obstacle_avoidance.d_min", low=0.05, high=0.25),
    Param("obstacle_delta", "task_params.obstacle_avoidance.delta", low=0.15, high=0.5),
    Param("obstacle_gain", "task_params.obstacle_avoidance.gain", low=0.3, high=3.0, log=True),
    Param("obstacle_stop_time", "task_params.obstacle_avoidance.stop_time", low=0.0, high=1.2),
    Param("manipulability_mu_min", "task_params.manipulability.mu_min", low=0.002, high=0.005),
    Param("manipulability_delta", "task_params.manipulability.delta", low=0.002, high=0.008),
    Param("manipulability_gain", "task_params.manipulability.gain", low=0.3, high=3.0,
          log=True),
    Param("manipulability_release_rate", "task_params.manipulability.release_rate", low=0.05,
          high=2.0, log=True),
    # the wrist pitch's band is its own parameter: its default differs (0.4 rad against 0.25,
    # controllers.youbot.tasks.joint_limits.DEFAULT_DELTA)
    Param("joint_limits_delta", "task_params.joint_limits.delta", low=0.15, high=0.4,
          joints=(0, 1, 2, 4)),
    Param("joint_limits_wrist_delta", "task_params.joint_limits.delta", low=0.2, high=0.6,
          joints=(3,)),
    Param("joint_limits_gain", "task_params.joint_limits.gain", low=0.3, high=3.0, log=True),
    Param("joint_limits_eta_weight", "level_regularization.joint_limits.eta_weight", low=0.05,
          high=1.0, log=True),
    Param("preferred_pose_gain", "task_params.preferred_pose.gain", low=0.1, high=2.0,
          log=True),
    Param("am_theta", "am.theta", low=1e-3, high=3e-2, log=True),
    Param("tpik1_theta", "tpik1.theta", low=1e-3, high=3e-2, log=True),
    Param("tpik2_theta", "tpik2.theta", low=1e-4, high=1e-2, log=True),
    Param("arm_agreement", "arm_agreement", kind="bool"),
    Param("base_prediction", "base_prediction", kind="bool"),
    Param("fusion", "fusion", kind="choice", choices=("consistent", "latest")),
)
SMALL: tuple[Param, ...] = (FULL[0], FULL[1], FULL[2])
SPACES: dict[str, tuple[Param, ...]] = {"full": FULL, "small": SMALL}


def _tasks(base: ControllerConfig) -> Mapping[str, Any]:
    """A cooperating agent's tasks under ``base``: its parameters with the tasks' own defaults
    (:data:`controllers.youbot.actions.COOPERATIVE_TASK_DEFAULTS` included)."""
    from controllers.youbot.actions import make_cooperative_hierarchy

    return make_cooperative_hierarchy(1, base.task_params).tasks


def _task_value(tasks: Mapping[str, Any], path: str) -> Any:
    """The value of ``task_params.<task>.<attr>`` (``path``) in ``tasks`` (:func:`_tasks`),
    a vector as a list: the base config's, else the task's own default. The one reader of
    :func:`default_params` and :func:`config_from_params`, so that the defaults' trial and a
    written config start from the same value."""
    _, task, attr = path.split(".")
    v = getattr(tasks[task], attr)
    return v.tolist() if hasattr(v, "tolist") else v


def default_params(space: Sequence[Param], base: ControllerConfig = DEFAULT_CONFIG) -> dict:
    """The values ``base`` gives the parameters of ``space`` (the defaults' trial), as a
    cooperating agent's tasks have them
    (:data:`controllers.youbot.actions.COOPERATIVE_TASK_DEFAULTS` and the tasks' own defaults
    included)."""
    from controllers.youbot.actions import level_regularization

    d = base.to_dict()
    tasks = _tasks(base)
    regularization = level_regularization(base.level_regularization)
    out = {}
    for p in space:
        keys = p.path.split(".")
        if keys[0] == "task_params":
            v = _task_value(tasks, p.path)
        elif keys[0] == "level_regularization":  # the level's values, defaults included
            v = regularization[keys[1]][("lam", "theta", "eta_weight").index(keys[2])]
        else:
            v = d
            for key in keys:
                v = v[key]
        if isinstance(v, list):  # one value per joint
            if p.joints is not None:
                v = [v[j] for j in p.joints]
            if len(set(v)) != 1:
                raise ValueError(f"{p.name}: {p.path} differs between joints under the base "
                                 f"config ({v}); one value cannot stand for it")
            v = v[0]
        out[p.name] = v
    return out


def config_from_params(params: Mapping[str, Any], space: Sequence[Param],
                       base: ControllerConfig = DEFAULT_CONFIG) -> ControllerConfig:
    """``base`` with the parameters of ``space`` set to ``params`` (by name)."""
    d = base.to_dict()
    tasks = None
    for p in space:
        if p.name not in params:
            continue
        keys = p.path.split(".")
        node = d
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        value = params[p.name]
        if p.joints is not None:  # set those entries of the vector the base config gives
            current = node.get(keys[-1])
            if current is None:  # the task's own default (a cooperating agent's)
                tasks = _tasks(base) if tasks is None else tasks
                current = _task_value(tasks, p.path)
            vector = np.broadcast_to(np.asarray(current, dtype=float), (N_ARM,)).tolist()
            for j in p.joints:
                vector[j] = value
            value = vector
        node[keys[-1]] = value
    return ControllerConfig.from_dict(d, where="tuned parameters")
