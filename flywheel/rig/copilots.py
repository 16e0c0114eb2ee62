"""Hand copilots: given the hand's proprioception and touch, the actuated joints' next targets.

Pluggable through COPILOTS: `force` (the force-adaptive rule) and `synergy` (the operator's grip
retargeted onto a grasp synergy: full teleop). Learned copilots register the same way: `lstm` (blind)
and `vla` (the hand VLA, which also sees the recorded frame: wrist camera, hand state, touch).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple, Protocol

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.embodiment import Embodiment


class HandView(NamedTuple):
    t: float
    q: np.ndarray  # actuated joints, measured
    q_all: np.ndarray  # every hand joint
    torque: np.ndarray  # every hand joint
    tactile_force: np.ndarray  # (5, 3), fingertip frames
    grip: float  # the operator's grip command / grasp trigger
    frame: dict | None = None  # the latest recorded frame (cameras included), for copilots that see; None before it
    task: str = ""  # the session's instruction


class Copilot(Protocol):
    name: str
    rate_hz: float
    autonomous: bool  # True when the copilot, not the operator, decides the hand's motion

    def reset(self, embodiment: Embodiment) -> None: ...

    def act(self, view: HandView) -> np.ndarray: ...


@dataclass
class ForceAdaptiveCopilot:
    """q_c(i) = q_m(i) + q(0)(i) · exp(−k · f_z(i)) at 50 Hz while the grasp is triggered; open otherwise.

    q(0) is the closing step per control tick along the grasp synergy (closing the whole way in
    `close_time_s` when nothing touches) and f_z the normal force on the joint's fingertip: the hand closes
    fast in free space and tightens gradually on contact.
    """

    gain: float = 0.8  # k, 1/N
    close_time_s: float = 0.5
    rate_hz: float = 50.0
    name: str = "force"
    autonomous: bool = True

    def reset(self, embodiment: Embodiment) -> None:
        self.open, self.closed = embodiment.open_pose(), embodiment.closed_pose()
        self.lower, self.upper = embodiment.limits()
        self.finger = embodiment.finger_of_actuated()
        self.step = (self.closed - self.open) / (self.close_time_s * self.rate_hz)
        self.max_closure = self.open + 1.6 * (self.closed - self.open)

    def act(self, view: HandView) -> np.ndarray:
        if view.grip < 0.5:
            return self.open.copy()
        normal = np.clip(view.tactile_force[self.finger, 2], 0.0, None)
        target = view.q + self.step * np.exp(-self.gain * normal)
        return np.clip(np.minimum(target, self.max_closure), self.lower, self.upper)


@dataclass
class SynergyCopilot:
    """Full teleop: the operator's grip in [0, 1] retargeted onto the open-to-grasp synergy.

    The hand follows at most the speed of a full close in `close_time_s`, as a glove or trigger does,
    rather than jumping to the commanded posture (which slams the fingers into the object).
    """

    rate_hz: float = 50.0
    close_time_s: float = 0.5
    name: str = "synergy"
    autonomous: bool = False

    def reset(self, embodiment: Embodiment) -> None:
        self.open, self.closed = embodiment.open_pose(), embodiment.closed_pose()
        self.squeeze = self.open + 1.5 * (self.closed - self.open)  # commanded past contact: a firm grip
        self.lower, self.upper = embodiment.limits()
        self.step = np.abs(self.squeeze - self.open) / (self.close_time_s * self.rate_hz)
        self.target = self.open.copy()

    def act(self, view: HandView) -> np.ndarray:
        wanted = self.open + float(view.grip) * (self.squeeze - self.open)
        self.target = self.target + np.clip(wanted - self.target, -self.step, self.step)
        return np.clip(self.target, self.lower, self.upper)


COPILOTS: dict[str, Callable[[str | None], Copilot]] = {
    "force": lambda argument: ForceAdaptiveCopilot(**({"gain": _gain(argument)} if argument else {})),
    "synergy": lambda argument: SynergyCopilot(),
}


def _gain(text: str) -> float:
    """force:GAIN's k, in 1/N: a finite number, zero or more (0 closes at the free-space rate whatever it touches)."""
    try:
        gain = float(text)
    except ValueError:
        gain = float("nan")
    if not np.isfinite(gain) or gain < 0:
        raise ValueError(f"the gain {text!r} is not a number of 1/N, 0 or more (the default is "
                         f"{ForceAdaptiveCopilot.gain}, e.g. force:0.8)")
    return gain


def register_copilot(name: str, factory: Callable[[str | None], Copilot]) -> None:
    COPILOTS[name] = factory


def make_copilot(spec: str) -> Copilot:
    """'force', 'force:GAIN', 'synergy', or a registered learned copilot 'NAME:ARGUMENT'."""
    name, _, argument = spec.partition(":")
    if name not in COPILOTS:
        raise UsageError(f"unknown copilot {spec!r}; choose one of {', '.join(COPILOTS)}")
    try:
        return COPILOTS[name](argument or None)
    except ValueError as error:
        raise UsageError(f"copilot {spec!r}: {error}") from None
