"""When the corrector takes over from the policy in a corrective session: the failure watch.

A person watching a policy steps in when it runs out of time, stops making progress, or drops the object;
the watch applies those three rules to what the rig measures at every recorded frame, so scripted
correctors take over where a person would. A human operator may also take over earlier by engaging the
clutch (`flywheel.rig.corrective`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.modes import DEFAULT_TAKEOVER_S

DROP_LIFT_M = 0.03  # the object rose at least this far...
DROP_FLOOR_M = 0.01  # ...and is back within this of its start height, untouched: dropped


@dataclass
class FailureWatch:
    """Decides, frame by frame, whether the policy has failed; `reset()` before each episode."""

    budget_s: float = DEFAULT_TAKEOVER_S  # the policy's time to solve the task alone
    stall_s: float = 2.5  # no progress: the tool moved less than `stall_m` over this long...
    stall_m: float = 0.01
    grace_s: float = 1.0  # ...not counted in the policy's first second, when it may still be starting
    _tool: deque = field(default_factory=deque, repr=False)
    _highest: float = 0.0

    def __post_init__(self) -> None:
        check_budget(self.budget_s)

    def reset(self) -> None:
        self._tool.clear()
        self._highest = 0.0

    def failure(self, t: float, *, tool: np.ndarray, lift_m: float, touching: bool) -> str | None:
        """Why the policy failed by time `t` (seconds since it started), or None while it has not.

        `tool` is the tool centre's position, `lift_m` the object's height above where it started and
        `touching` whether the hand touches it.
        """
        self._highest = max(self._highest, lift_m)
        if self._highest >= DROP_LIFT_M and lift_m < DROP_FLOOR_M and not touching:
            return f"the policy dropped the object at {t:.1f} s"
        if t >= self.budget_s:
            return f"the policy did not finish in {self.budget_s:g} s"
        self._tool.append((t, np.asarray(tool, dtype=np.float64)))
        while self._tool[0][0] < t - self.stall_s - 1e-6:
            self._tool.popleft()
        if t >= self.grace_s + self.stall_s and lift_m < DROP_LIFT_M:
            moved = max(float(np.linalg.norm(position - self._tool[-1][1])) for _, position in self._tool)
            if moved < self.stall_m:
                return f"the policy stalled: the tool moved less than {self.stall_m * 100:g} cm in {self.stall_s:g} s"
        return None


def check_budget(seconds: float) -> None:
    """A usable `--takeover-after`: finite and positive (simulated seconds)."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise UsageError(f"--takeover-after {seconds:g}: give the policy a positive time in simulated seconds, "
                         "e.g. 20")
