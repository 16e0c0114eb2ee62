"""When the corrector takes over from the policy in a corrective session: the failure watch.

A person watching a policy steps in when it runs out of time, freezes, stops getting anywhere near the
object, or drops it; the watch applies those four rules to what the rig measures at every recorded frame,
so scripted correctors take over where a person would. A human operator may also take over earlier by
engaging the clutch (`flywheel.rig.corrective`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.modes import DEFAULT_TAKEOVER_S


class Failure(NamedTuple):
    """Why the corrector takes over: the rule that fired (for queries) and the reason (for people)."""

    rule: str  # budget, stall, no-progress, drop, or operator (a person engaged the clutch)
    reason: str


DROP_LIFT_M = 0.03  # the object rose at least this far...
DROP_FLOOR_M = 0.01  # ...and is back within this of its start height, untouched: dropped


@dataclass
class FailureWatch:
    """Decides, frame by frame, whether the policy has failed; `reset()` before each episode.

    The stall and no-progress rules skip the policy's first `grace_s` (it may still be starting) and any
    moment the object is lifted (carrying it slowly, or holding it over the box, is progress).
    """

    budget_s: float = DEFAULT_TAKEOVER_S  # the policy's time to solve the task alone
    stall_s: float = 2.5  # stalled: the tool moved less than `stall_m` over this long
    stall_m: float = 0.01
    progress_s: float = 5.0  # no progress: the tool came no more than `progress_m` closer to the object
    progress_m: float = 0.02
    grace_s: float = 1.0
    _tool: deque = field(default_factory=deque, repr=False)
    _closest: deque = field(default_factory=deque, repr=False)  # (t, closest approach so far)
    _highest: float = 0.0

    def __post_init__(self) -> None:
        check_budget(self.budget_s)

    def reset(self) -> None:
        self._tool.clear()
        self._closest.clear()
        self._highest = 0.0

    def failure(self, t: float, *, tool: np.ndarray, target: np.ndarray, lift_m: float,
                touching: bool) -> Failure | None:
        """Why the policy failed by time `t` (seconds since it started), or None while it has not.

        `tool` is the tool centre's position, `target` the object's, `lift_m` the object's height above
        where it started and `touching` whether the hand touches it.
        """
        tool = np.asarray(tool, dtype=np.float64)
        self._highest = max(self._highest, lift_m)
        if self._highest >= DROP_LIFT_M and lift_m < DROP_FLOOR_M and not touching:
            return Failure("drop", f"the policy dropped the object at {t:.1f} s")
        if t >= self.budget_s:
            return Failure("budget", f"the policy did not finish in {self.budget_s:g} s")
        distance = float(np.linalg.norm(tool - np.asarray(target, dtype=np.float64)))
        closest = min(distance, self._closest[-1][1]) if self._closest else distance
        _keep(self._tool, (t, tool), since=t - self.stall_s)
        _keep(self._closest, (t, closest), since=t - self.progress_s)
        if lift_m >= DROP_LIFT_M:
            return None
        if t >= self.grace_s + self.stall_s and _spread(self._tool) < self.stall_m:
            return Failure("stall", f"the policy stalled: the tool moved less than {self.stall_m * 100:g} cm in "
                                    f"{self.stall_s:g} s")
        if t >= self.grace_s + self.progress_s and self._closest[0][1] - closest < self.progress_m:
            return Failure("no-progress", f"the policy made no progress: the tool came less than "
                                          f"{self.progress_m * 100:g} cm closer to the object in {self.progress_s:g} s")
        return None


def _keep(window: deque, entry: tuple[float, object], *, since: float) -> None:
    """Append `entry` and drop the entries older than `since` (the window's first is then about `since`)."""
    window.append(entry)
    while window[0][0] < since - 1e-6:
        window.popleft()


def _spread(window: deque) -> float:
    """How far the window's positions lie from its newest one, at most."""
    newest = window[-1][1]
    return max(float(np.linalg.norm(position - newest)) for _, position in window)


def check_budget(seconds: float) -> None:
    """A usable `--takeover-after`: finite and positive (simulated seconds)."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise UsageError(f"--takeover-after {seconds:g}: give the policy a positive time in simulated seconds, "
                         "e.g. 20")
