"""The keyboard as an operator, in a terminal: keys move a virtual controller; space toggles the clutch.

w/s, a/d, r/f move it 5 mm along x, y, z; q/e turn it 3 degrees about z; g toggles the grip; Enter ends
the episode.
"""

from __future__ import annotations

import math
import select
import sys

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.operators.base import OperatorInput, RigView
from flywheel.rig.teleop import rotation_z

STEP_M, TURN_RAD = 0.005, math.radians(3)
MOVES = {"w": (STEP_M, 0, 0), "s": (-STEP_M, 0, 0), "a": (0, STEP_M, 0), "d": (0, -STEP_M, 0),
         "r": (0, 0, STEP_M), "f": (0, 0, -STEP_M)}


class KeyState:
    def __init__(self) -> None:
        self.pose, self.clutch, self.grip, self.done = np.eye(4), False, 0.0, False

    def press(self, key: str) -> None:
        if key in MOVES:
            self.pose[:3, 3] += MOVES[key]
        elif key in ("q", "e"):
            self.pose[:3, :3] = rotation_z(TURN_RAD if key == "q" else -TURN_RAD) @ self.pose[:3, :3]
        elif key == " ":
            self.clutch = not self.clutch
        elif key == "g":
            self.grip = 0.0 if self.grip else 1.0
        elif key in ("\r", "\n"):
            self.done = True

    def input(self) -> OperatorInput:
        return OperatorInput(pose=self.pose.copy(), clutch=self.clutch, grip=self.grip, done=self.done)


class KeyboardOperator:
    name = "keyboard"
    human = True
    intervenes = True

    def __init__(self) -> None:
        if not sys.stdin.isatty():
            raise UsageError("--operator keyboard needs a terminal; use scripted or stream:PORT otherwise")
        import termios
        import tty

        self._saved = termios.tcgetattr(sys.stdin)
        tty.setcbreak(sys.stdin.fileno())

    def start(self, view: RigView, *, seed: int, task: str) -> None:
        self.keys = KeyState()
        print("keyboard: w/s a/d r/f move, q/e turn, space clutch, g grip, Enter ends the episode", file=sys.stderr)

    def command(self, view: RigView) -> OperatorInput:
        while select.select([sys.stdin], [], [], 0)[0]:
            self.keys.press(sys.stdin.read(1))
        return self.keys.input()

    def close(self) -> None:
        import termios

        termios.tcsetattr(sys.stdin, termios.TCSADRAIN, self._saved)
