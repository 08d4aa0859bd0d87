"""The parameters of the cooperative controller, as one value.

:class:`ControllerConfig` gathers what a cooperating agent needs beyond its robot: the weight
floor ``mu0`` of eq. 19, the channel time-out, the arm agreement, the eq. 20 request, the
regularization of its three solves (Am, TPIK 1 and TPIK 2 of Algorithm 1), the task
parameters. ``ScriptedPolicy(env, ..., config=...)`` takes one; keyword arguments of
``ScriptedPolicy`` override single fields. Why each default is what it is:
``docs/cooperation.md`` (with the measurements in ``docs/results/``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controllers.cooperation.force import ForceRegulation
from controllers.cooperation.monitor import FaultDetection
from controllers.tpik import SolverSettings, check_bool, check_number

__all__ = ["DEFAULT_CONFIG", "FUSIONS", "ControllerConfig", "load_config"]

#: The fusion rules of :attr:`ControllerConfig.fusion`.
FUSIONS = ("consistent", "latest")


def _frozen_params(params: Mapping[str, Mapping[str, Any]] | None) -> dict:
    return {str(k): dict(v) for k, v in (params or {}).items()}


@dataclass(frozen=True)
class ControllerConfig:
    """Parameters of one cooperating agent (all agents of a team use the same).

    Attributes:
        mu0: eq. 19's weight floor ``mu0 > 0`` [m/s]: small against the tracking errors that
            matter (a few cm/s when a safety task takes over), so the agent in trouble
            dominates the fusion.
        timeout: silence [s] after which an agent stops cooperating (section 4): 20 cycles.
        safety_weight: ``k`` >= 0: each agent adds ``k`` times its own obstacle-avoidance
            activation to the log-correction of its weight that its datagram carries, so the
            fusion weighs an agent whose obstacle task is active ``exp(k a)`` times more (eq.
            19's ``mu_i exp(c_i)``). 0, the default, is the paper's weighting. With three
            robots the agent at the obstacle otherwise keeps only part of the fused velocity,
            and the others carry its base on toward the obstacle
            (``docs/results/obstacle_safety.md``, "The safety weight").
        stop_ramp: the graceful stop [s]: an agent that stops on a time-out or on a peer's
            stop keeps tracking, through its coordinated TPIK (Ac: the safety tasks stay
            active), the cooperative velocity (and arm agreement twist) it tracked last,
            scaled down linearly from 1 at its stop to 0 after ``stop_ramp`` seconds, then
            commands zero for good; agents that fused the same last cycle decay the same
            velocity. A stop on a robot's fault (the agent's own fault monitor, or a peer's
            datagram saying ``fault_stop``) stays immediate. 0, the default, is the paper's
            stop: zero velocities at once (``docs/cooperation.md``).
        arm_agreement: Algorithm 1 across agents (:mod:`~controllers.cooperation.arm_agreement`;
            False: Algorithm 2 exactly as the paper states it).
        shared_damping: the arm agreement damps the arms' weak directions for the whole team
            (:func:`~controllers.cooperation.arm_agreement.agree_on_arm_motion`'s
            ``damping``): every agent sends the cost its arm's regularized solve (``tpik2``'s
            lam and theta) puts on tool twists, the agreed twist is the one that trades the
            cooperative velocity against every arm's cost, and TPIK 2 tracks it without damping
            of its own (:data:`~controllers.cooperation.arm_agreement.SHARED_DAMPING_TOOL_LEVEL`),
            so that every arm produces the same twist. Needs ``arm_agreement``. Off by default
            (``docs/cooperation.md``).
        joint_stop_cost, joint_stop_time: the plain arm agreement's one-sided joint-stop cost
            (``cost`` >= 0, 0.03 by default, 0: off; ``time`` [s] >= 0, 0.1). Every agent
            sends one row per arm joint in its last stretch before its stop (joint-limit
            activation above 0.5), and the agreed twist pays ``cost beta^2 / (1.01 - a)`` times
            the square of the rate at which it drives that joint toward its stop beyond ``gap /
            time`` (the rate that still stops within ``time``; ``gap``: the joint's distance to
            that stop) (:func:`~controllers.cooperation.arm_agreement.agree_on_arm_motion`'s
            ``joint_stops``): a velocity damper for the team. TPIK 2's joint-limit level sits
            below the constrained tool velocity, so without it a team can push an arm into its
            stop while its base lags. Two-robot runs are the same to the bit in every suite
            measured; three robots on the hard scenes peak 11 % lower
            (``docs/results/joint_stops.md``). Used with ``arm_agreement``, not with
            ``shared_damping`` (which carries a joint-stop cost of its own).
        base_lead: Algorithm 1's arm (TPIK 2) and the arm constraint compensate the base
            velocity ``v + base_lead (v1 - v)`` instead of the measured ``v`` (``v1``: the
            base set-point the agent sent last cycle, which the base is catching up with while
            the arm moves), in [0, 1]; 0 is the paper's Algorithm 1 (``docs/cooperation.md``).
        base_prediction: over a delayed link, the arm agreement predicts every arm
            constraint's offset over the fused cycle's age from the base set-point its sender
            commanded and its base's response, which each agent estimates online
            (:mod:`~controllers.cooperation.base_response`). The same to the bit on an ideal
            channel (age 0), and nothing to predict without ``arm_agreement``. On by default;
            False is the agreement over the fused cycle's measured base velocities
            (``docs/cooperation.md``).
        fusion_step_limit: ``(linear [m/s], angular [rad/s])``, the most the cooperative
            velocity an agent tracks may change in one cycle while the fused cycle is older than
            the current one (a delayed or lossy link: the consistent fusion holds a cycle, then
            jumps several at once); ``(0, 0)``, the default, is no limit. Agents then agree
            bitwise on the cycles in which the limit does not act (``docs/cooperation.md``).
        fusion: ``"consistent"``: fuse the newest control cycle held from every agent, so
            agents with the same data agree bitwise under delay and loss; ``"latest"``: the
            agent's own current datagram with each peer's latest, the paper's rule as stated
            (:mod:`~controllers.cooperation.agent`). Equal on an ideal channel.
        squeeze: eq. 20 request speed [m/s]: > 0 squeezes the object (from each grasp toward
            the object centre), < 0 stretches it, 0 no request.
        hold_gain: gain [1/s] of the optional arm joint-position hold below the kinematic
            layer (0: off).
        force_regulation: eq. 20 driven by the wrist force/torque sensors, when the
            environment has them (:mod:`~controllers.cooperation.force`).
        fault_detection: each agent's watch over its own actuators and sensors
            (:mod:`~controllers.cooperation.monitor`).
        am, tpik1, tpik2: the regularization of the Am solve (line 2) and of TPIK 1 (the base)
            and TPIK 2 (the arm against the measured base) of Algorithm 1 (line 12).
        task_params: per-task constructor overrides, e.g. ``{"obstacle_avoidance":
            {"d_min": 0.15}}`` (:func:`controllers.youbot.youbot_tasks`).
        level_regularization: per-level ``lam``/``theta`` overrides of every solve, e.g.
            ``{"manipulability": {"theta": 3e-4, "lam": 9e-8}}``
            (:func:`controllers.youbot.level_regularization`; ``docs/tpik.md`` section 4.1).
        vehicle_period: Algorithm 1's multi-rate option.
    """

    mu0: float = 0.01
    timeout: float = 0.2
    stop_ramp: float = 0.0
    safety_weight: float = 0.0
    arm_agreement: bool = True
    shared_damping: bool = False
    joint_stop_cost: float = 0.03
    joint_stop_time: float = 0.1
    base_lead: float = 0.0
    base_prediction: bool = True
    fusion_step_limit: tuple[float, float] = (0.0, 0.0)
    fusion: str = "consistent"
    squeeze: float = 0.0
    hold_gain: float = 0.0
    force_regulation: ForceRegulation = ForceRegulation()
    fault_detection: FaultDetection = FaultDetection()
    am: SolverSettings = SolverSettings(theta=1e-2, eta=10.0)
    tpik1: SolverSettings = SolverSettings(theta=1e-2, eta=10.0)
    tpik2: SolverSettings = SolverSettings(theta=1e-3, eta=10.0)
    task_params: dict = field(default_factory=dict)
    level_regularization: dict = field(default_factory=dict)
    vehicle_period: int = 1

    def __post_init__(self) -> None:
        put = object.__setattr__
        mu0 = check_number("mu0", self.mu0)
        if not (math.isfinite(mu0) and mu0 > 0.0):
            raise ValueError(f"mu0: must be finite and > 0, got {self.mu0!r}")
        put(self, "mu0", mu0)
        timeout = check_number("timeout", self.timeout)
        if not timeout > 0.0:  # inf allowed (never time out); NaN rejected
            raise ValueError(f"timeout: must be > 0, got {self.timeout!r}")
        put(self, "timeout", timeout)
        # 0: off (the paper's; joint_stop_time 0: no allowed rate)
        for key in ("stop_ramp", "safety_weight", "joint_stop_cost", "joint_stop_time"):
            v = check_number(key, getattr(self, key))
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{key}: must be finite and >= 0, got {getattr(self, key)!r}")
            put(self, key, v)
        for key in ("squeeze", "hold_gain"):
            v = check_number(key, getattr(self, key))
            if not math.isfinite(v) or (key == "hold_gain" and v < 0.0):
                raise ValueError(f"{key}: must be finite{' and >= 0' if key == 'hold_gain' else ''}"
                                 f", got {getattr(self, key)!r}")
            put(self, key, v)
        put(self, "arm_agreement", check_bool("arm_agreement", self.arm_agreement))
        put(self, "shared_damping", check_bool("shared_damping", self.shared_damping))
        lead = check_number("base_lead", self.base_lead)
        if not (math.isfinite(lead) and 0.0 <= lead <= 1.0):
            raise ValueError(f"base_lead: must lie in [0, 1], got {self.base_lead!r}")
        put(self, "base_lead", lead)
        put(self, "base_prediction", check_bool("base_prediction", self.base_prediction))
        try:
            lin, ang = (float(x) for x in self.fusion_step_limit)
        except (TypeError, ValueError):
            raise ValueError("fusion_step_limit: expected two numbers (linear m/s, angular "
                             f"rad/s per cycle), got {self.fusion_step_limit!r}") from None
        if not all(math.isfinite(x) and x >= 0.0 for x in (lin, ang)):
            raise ValueError(f"fusion_step_limit: both must be finite and >= 0, got "
                             f"{self.fusion_step_limit!r}")
        put(self, "fusion_step_limit", (lin, ang))
        if self.shared_damping and not self.arm_agreement:
            raise ValueError("shared_damping: needs arm_agreement (the damping is shared "
                             "through the arm agreement)")
        if self.fusion not in FUSIONS:
            raise ValueError(f"fusion: expected one of {FUSIONS}, got {self.fusion!r}")
        for key, kind in (("force_regulation", ForceRegulation),
                          ("fault_detection", FaultDetection)):
            if not isinstance(getattr(self, key), kind):
                raise ValueError(f"{key}: expected a {kind.__name__}, got "
                                 f"{type(getattr(self, key)).__name__}")
        for key in ("am", "tpik1", "tpik2"):
            if not isinstance(getattr(self, key), SolverSettings):
                raise ValueError(f"{key}: expected a SolverSettings, got "
                                 f"{type(getattr(self, key)).__name__}")
        put(self, "task_params", _frozen_params(self.task_params))
        from controllers.youbot.actions import level_regularization

        level_regularization(self.level_regularization)  # ValueError naming what is wrong
        put(self, "level_regularization", _frozen_params(self.level_regularization))
        period = check_number("vehicle_period", self.vehicle_period)
        if not math.isfinite(period) or int(period) != period or period < 1:
            raise ValueError(f"vehicle_period: a positive integer, got {self.vehicle_period!r}")

    def replace(self, **changes) -> ControllerConfig:
        """A copy with some fields changed (unknown names raise ValueError)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"ControllerConfig has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    def with_joint_limits(self, limits: str) -> ControllerConfig:
        """This config with the joint-limit task on the parameter set ``limits``
        (:data:`controllers.youbot.params.JOINT_LIMIT_SETS`), unless ``task_params`` already
        names one: what the robot's driver enforces, e.g. ``CoopTransportEnv(arm_limits=
        "driver")``, which :class:`~controllers.cooperation.ScriptedPolicy` reads."""
        params = {k: dict(v) for k, v in self.task_params.items()}
        if "limits" in params.get("joint_limits", {}) or limits == "mechanical":
            return self  # named already, or the task's own default (no entry needed)
        params.setdefault("joint_limits", {})["limits"] = limits
        return self.replace(task_params=params)

    # ------------------------------------------------------------------------- files
    def to_dict(self) -> dict:
        """Plain JSON-able values (the file format of :func:`load_config`)."""
        out = dataclasses.asdict(self)
        out["task_params"] = {k: dict(v) for k, v in self.task_params.items()}
        out["level_regularization"] = {k: dict(v) for k, v in self.level_regularization.items()}
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "config") -> ControllerConfig:
        """A config from plain values, on top of the defaults; ValueError names the key that is
        unknown or wrong (``where`` prefixes it, e.g. the file name)."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}: expected a mapping of settings, got "
                             f"{type(data).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        kw: dict[str, Any] = {}
        for key, value in data.items():
            if key not in names:
                raise ValueError(f"{where}: unknown key {key!r}; known: {sorted(names)}")
            if key in ("am", "tpik1", "tpik2", "force_regulation", "fault_detection"):
                kw[key] = _settings(value, f"{where}: {key}", getattr(DEFAULT_CONFIG, key))
            elif key == "task_params":
                kw[key] = _task_params(value, f"{where}: task_params")
            else:
                kw[key] = value
        try:
            return cls(**kw)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from None


DEFAULT_CONFIG = ControllerConfig()
"""The defaults (``docs/cooperation.md``)."""


def _settings(value, where: str, default):
    """A settings dataclass (SolverSettings, ForceRegulation) from a mapping of its fields,
    on top of ``default``."""
    kind = type(default)
    if isinstance(value, kind):
        return value
    names = {f.name for f in dataclasses.fields(kind)}
    if not isinstance(value, Mapping):
        raise ValueError(f"{where}: expected a mapping of {', '.join(sorted(names))}")
    unknown = set(value) - names
    if unknown:
        raise ValueError(f"{where}: unknown key {sorted(unknown)[0]!r}; known: {sorted(names)}")
    try:
        return dataclasses.replace(default, **value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def _task_params(value, where: str) -> dict:
    """Check task parameter overrides by building the tasks once (unknown task or argument
    names, bad values raise ValueError naming them)."""
    if not isinstance(value, Mapping):
        raise ValueError(f"{where}: expected a mapping task name -> parameters")
    from controllers.youbot.actions import youbot_tasks

    for task, params in value.items():
        if not isinstance(params, Mapping):
            raise ValueError(f"{where}: {task!r} must map parameter names to values")
        try:
            youbot_tasks(1, {task: params})
        except TypeError as exc:  # an unknown keyword argument
            raise ValueError(f"{where}: {task!r}: {exc}") from None
        except ValueError as exc:
            raise ValueError(f"{where}: {task!r}: {exc}") from None
    return _frozen_params(value)


def load_config(source: str | Path | Mapping[str, Any] | ControllerConfig | None
                ) -> ControllerConfig:
    """A :class:`ControllerConfig` from a JSON file (path), a mapping, a config, or None (the
    defaults). The file holds any subset of the fields, e.g.
    ``{"mu0": 0.3, "tpik2": {"theta": 1e-3}, "task_params": {"obstacle_avoidance":
    {"d_min": 0.15}}}``; unknown keys and bad values raise ValueError naming them."""
    if source is None:
        return DEFAULT_CONFIG
    if isinstance(source, ControllerConfig):
        return source
    if isinstance(source, Mapping):
        return ControllerConfig.from_dict(source)
    path = Path(source)
    if path.is_dir():
        raise ValueError(f"config: {str(path)!r} is a directory, not a JSON file")
    if not path.is_file():
        raise ValueError(f"config: no such file {str(path)!r}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        # a binary or non-UTF-8 file raised UnicodeDecodeError, whose text names no file
        raise ValueError(f"config {path}: not valid JSON ({exc})") from None
    return ControllerConfig.from_dict(data, where=f"config {path}")
