"""The operator interface: what an operator sees of the rig, and what it sends each teleop tick."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

from flywheel.rig.scenes import Scene


class OperatorInput(NamedTuple):
    pose: np.ndarray  # 4x4 controller pose in the operator's own (VR) frame
    clutch: bool  # engaged: the robot follows the controller's relative motion
    grip: float  # 0 open .. 1 closed: the hand command in full teleop, the grasp trigger for a copilot
    done: bool = False  # the operator ends the episode
    buttons: dict = {}


class RigView(Protocol):
    """What an operator perceives: time, the robot's tool pose (and the upright pose it starts episodes in),
    the scene and whether the hand holds.

    The rig's own view (`flywheel.rig.episode.WorldView`) reads the world when an attribute is first asked
    for, so an operator pays only for what it looks at; `RigSnapshot` holds given values.
    """

    t: float
    tcp: np.ndarray
    objects: list[tuple[np.ndarray, np.ndarray]]  # (position, xyzw quaternion) of each object
    holding: bool
    box: tuple[float, float]
    scene: Scene
    extras: dict
    home: np.ndarray | None  # the tool pose each episode starts from; None: the current one


@dataclass
class RigSnapshot:
    """A RigView of given values."""

    t: float
    tcp: np.ndarray
    objects: list[tuple[np.ndarray, np.ndarray]]
    holding: bool
    box: tuple[float, float]
    scene: Scene
    extras: dict = field(default_factory=dict)
    home: np.ndarray | None = None


class Operator(Protocol):
    name: str
    human: bool  # a person (or its scripted stand-in) rather than an autonomous script
    # a person who watches a policy and takes over by engaging the clutch (corrective sessions); False: the
    # operator is started when the failure watch hands over
    intervenes: bool

    def start(self, view: RigView, *, seed: int, task: str) -> None: ...

    def command(self, view: RigView) -> OperatorInput: ...

    def close(self) -> None: ...
