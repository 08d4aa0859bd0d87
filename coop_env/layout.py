"""The observation layouts of the environments, written once.

An :class:`ObservationLayout` is an ordered list of named fields (size, unit, meaning). The
environments publish theirs (``env.unwrapped.obs_layout``, and ``env.unwrapped.obs_index``:
name -> slice), their compiled observation kernels write at its offsets, the controllers parse
observations with the published slices, and the tables in the documentation are
:meth:`ObservationLayout.markdown` (a test compares them).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Field", "ObservationLayout", "reach_layout", "transport_layout"]


@dataclass(frozen=True)
class Field:
    """One named entry of an observation: ``size`` consecutive values."""

    name: str
    size: int
    meaning: str
    unit: str


class ObservationLayout:
    """An ordered list of :class:`Field` s: where each named entry of an observation is."""

    def __init__(self, fields: Sequence[Field]):
        names = [f.name for f in fields]
        if len(set(names)) != len(names):
            raise ValueError(f"field names must be distinct, got {names}")
        self.fields = tuple(fields)
        slices: dict[str, slice] = {}
        start = 0
        for f in self.fields:
            if int(f.size) != f.size or f.size < 0:
                raise ValueError(f"field {f.name!r}: size must be an integer >= 0")
            slices[f.name] = slice(start, start + f.size)
            start += f.size
        self.slices = slices
        self.size = start

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def __iter__(self) -> Iterator[Field]:
        return iter(self.fields)

    def offsets(self, names: Sequence[str]) -> np.ndarray:
        """Start offsets of ``names`` (int64), for the compiled kernels."""
        return np.array([self.slices[n].start for n in names], dtype=np.int64)

    def markdown(self) -> str:
        """The layout as a markdown table (index, name, meaning, unit)."""
        rows = ["| index | name | meaning | unit |", "|---|---|---|---|"]
        for f in self.fields:
            s = self.slices[f.name]
            rows.append(f"| {s.start}:{s.stop} | {f.name} | {f.meaning} | {f.unit} |")
        return "\n".join(rows)


def _obstacles(max_obstacles: int) -> Field:
    return Field("obstacles", 4 * int(max_obstacles),
                 f"{int(max_obstacles)} x (dx, dy, radius, valid), nearest first; unused rows 0",
                 "m")


#: The optional wrist force/torque sensor's entry (``ft_sensor``), after the obstacles.
WRIST_WRENCH = Field("wrist_wrench", 6,
                     "wrist force/torque sensor (ft_sensor option): what the gripper applies to "
                     "the object [f; tau about the tool point], tool frame", "N, N m")


def transport_layout(max_obstacles: int, wrist_wrench: bool = False) -> ObservationLayout:
    """One agent's observation in the cooperative transport environment (``wrist_wrench``:
    with the wrist force/torque sensor's entry at the end)."""
    return ObservationLayout([
        Field("q", 5, "arm joint positions", "rad"),
        Field("qdot", 5, "arm joint velocities", "rad/s"),
        Field("base_pose", 3, "base pose [x, y, psi], world", "m, rad"),
        Field("base_vel", 3, "measured base velocity [vx, vy, wz], base frame", "m/s, rad/s"),
        Field("object_pos", 3, "object frame origin, world", "m"),
        Field("object_quat", 4, "object orientation, world (w, x, y, z)", "-"),
        Field("grasp_pos", 3, "object frame origin in this agent's tool frame", "m"),
        Field("grasp_quat", 4, "object orientation relative to the tool frame (w, x, y, z)",
              "-"),
        Field("xdot_ref", 6, "desired object twist [v, w], world, of the object origin",
              "m/s, rad/s"),
        Field("goal", 3, "object goal [x, y, yaw] (teleop: the object's start pose)",
              "m, rad"),
        _obstacles(max_obstacles),
    ] + ([WRIST_WRENCH] if wrist_wrench else []))


def reach_layout(max_obstacles: int) -> ObservationLayout:
    """The observation of the single-robot reach environment."""
    return ObservationLayout([
        Field("q", 5, "arm joint positions", "rad"),
        Field("qdot", 5, "arm joint velocities", "rad/s"),
        Field("base_pose", 3, "base pose [x, y, psi], world", "m, rad"),
        Field("base_vel", 3, "measured base velocity [vx, vy, wz], base frame", "m/s, rad/s"),
        Field("target_pos", 3, "target position of the tool site, world", "m"),
        Field("target_quat", 4, "target orientation of the tool frame, world (w, x, y, z)",
              "-"),
        _obstacles(max_obstacles),
    ])
