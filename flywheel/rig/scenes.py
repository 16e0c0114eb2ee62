"""Scene generators, each fully determined by (object set, seed): random, grid, clutter, corner."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.objects import ObjectSet, ObjectSpec

TABLE_Z = -0.12  # the arm stands on a 12 cm pedestal, which widens its top-down reach
WORKSPACE_CENTRE = (-0.26, 0.0)
WORKSPACE_HALF = 0.20  # a 40 x 40 cm workspace
BOX_CENTRE = (-0.20, 0.31)
BOX_SIZE = (0.14, 0.14, 0.06)


@dataclass(frozen=True)
class Placement:
    object: ObjectSpec
    x: float
    y: float
    yaw: float
    inverted: bool = False
    tilt: float = 0.0  # rad about the object's x axis (corner cases)


@dataclass(frozen=True)
class Scene:
    kind: str
    seed: int
    placements: tuple[Placement, ...]
    cell: int | None = None  # grid scenes: 0..8

    @property
    def target(self) -> Placement:
        """The object to pick (the first placement)."""
        return self.placements[0]


def _pick(objects: ObjectSet, rng: np.random.Generator) -> ObjectSpec:
    return objects.objects[int(rng.integers(len(objects.objects)))]


def random_scene(objects: ObjectSet, seed: int) -> Scene:
    rng = np.random.default_rng([seed, 1])
    cx, cy = WORKSPACE_CENTRE
    x, y = rng.uniform(-WORKSPACE_HALF, WORKSPACE_HALF, size=2)
    return Scene("random", seed, (Placement(_pick(objects, rng), cx + x, cy + y, rng.uniform(-math.pi, math.pi)),))


def grid_scene(objects: ObjectSet, seed: int) -> Scene:
    """Cell seed % 9 of a 3 x 3 grid over the workspace, upright for even seed // 9, inverted for odd."""
    rng = np.random.default_rng([seed, 2])
    cell, inverted = seed % 9, (seed // 9) % 2 == 1
    step = 2 * WORKSPACE_HALF / 3
    x = WORKSPACE_CENTRE[0] - WORKSPACE_HALF + step * (cell // 3 + 0.5)
    y = WORKSPACE_CENTRE[1] - WORKSPACE_HALF + step * (cell % 3 + 0.5)
    return Scene("grid", seed, (Placement(_pick(objects, rng), x, y, rng.uniform(-math.pi, math.pi), inverted),),
                 cell=cell)


def clutter_scene(objects: ObjectSet, seed: int, count: int = 6) -> Scene:
    """`count` objects at least 6 cm apart in the workspace (for clearing)."""
    rng = np.random.default_rng([seed, 3])
    placed: list[Placement] = []
    while len(placed) < count:
        x, y = np.add(WORKSPACE_CENTRE, rng.uniform(-WORKSPACE_HALF * 0.8, WORKSPACE_HALF * 0.8, size=2))
        if all(math.hypot(x - p.x, y - p.y) > 0.06 for p in placed):
            placed.append(Placement(_pick(objects, rng), float(x), float(y), rng.uniform(-math.pi, math.pi)))
    return Scene("clutter", seed, tuple(placed))


def corner_scene(objects: ObjectSet, seed: int) -> Scene:
    """Outside the random-scene distribution: on the workspace border or just beyond, tilted or inverted."""
    rng = np.random.default_rng([seed, 4])
    corner = rng.integers(4)
    sx, sy = (1 if corner & 1 else -1), (1 if corner & 2 else -1)
    margin = rng.uniform(0.0, 0.04, size=2)
    x = WORKSPACE_CENTRE[0] + sx * (WORKSPACE_HALF - 0.03 + margin[0]) * 0.9
    y = WORKSPACE_CENTRE[1] + sy * (WORKSPACE_HALF - 0.03 + margin[1])
    return Scene("corner", seed, (Placement(_pick(objects, rng), float(x), float(y), rng.uniform(-math.pi, math.pi),
                                            inverted=bool(rng.integers(2)), tilt=float(rng.uniform(0.3, 0.8))),))


SCENES: dict[str, Callable[[ObjectSet, int], Scene]] = {
    "random": random_scene, "grid": grid_scene, "clutter": clutter_scene, "corner": corner_scene,
}


def make_scene(kind: str, objects: ObjectSet, seed: int) -> Scene:
    try:
        generator = SCENES[kind]
    except KeyError:
        raise UsageError(f"unknown scene {kind!r}; choose one of {', '.join(SCENES)}") from None
    return generator(objects, seed)


def check_seed(seed: int) -> None:
    """Refuse a first scene seed the scene generators cannot take (numpy seeds are non-negative)."""
    if seed < 0:
        raise UsageError(f"--seed {seed}: scene seeds are non-negative integers (episode i uses SEED + i)")
