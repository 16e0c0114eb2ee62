"""Fingertip tactile synthesis from pybullet contact points.

Each fingertip carries a 10 x 12 taxel array over its pad (axis 0 across the finger, axis 1 along it).
Every contact's force on the fingertip (normal plus both lateral-friction components) is expressed in the
fingertip's tactile frame (x across the pad, y along the finger towards its tip, z into the finger, so a
press reads f_z > 0) and spread over the taxels with a Gaussian kernel that is normalised over the grid,
so each grid sums exactly to the net contact force; the resultant per fingertip is that sum (5 x 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flywheel.rig.urdf import TIP, pad_side

GRID = (10, 12)
KERNEL_SIGMA_TAXELS = 1.2


@dataclass(frozen=True)
class Fingertip:
    finger: str
    link: int

    @property
    def axes(self) -> np.ndarray:
        """Columns: the tactile frame's x, y, z in the link frame."""
        side = pad_side(self.finger)
        return np.array([[side, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -side, 0.0]]).T


@dataclass
class TactileReading:
    grid: np.ndarray | None  # (5, 10, 12, 3) N per taxel; None when only the resultants were read
    force: np.ndarray  # (5, 3) resultant per fingertip

    @property
    def normal(self) -> np.ndarray:
        return self.force[:, 2]


_U = (np.arange(GRID[0]) + 0.5) / GRID[0] * TIP[0] - TIP[0] / 2  # taxel centres across the pad, m
_V = (np.arange(GRID[1]) + 0.5) / GRID[1] * TIP[2]  # along the finger from the joint, m


_SIGMA = (KERNEL_SIGMA_TAXELS * TIP[0] / GRID[0], KERNEL_SIGMA_TAXELS * TIP[2] / GRID[1])


def kernel(u: float, v: float) -> np.ndarray:
    """Weights over the grid for a contact at pad coordinates (u, v); they sum to 1."""
    return kernels(np.array([u]), np.array([v]))[0]


def kernels(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(k, 10, 12) weights for k contacts at pad coordinates (u, v), each summing to 1 (clamped to the pad).

    The Gaussian is separable, so each contact's weights are the outer product of two 1-D profiles.
    """
    across = np.exp(-0.5 * ((_U[None, :] - np.clip(u, _U[0], _U[-1])[:, None]) / _SIGMA[0]) ** 2)
    along = np.exp(-0.5 * ((_V[None, :] - np.clip(v, _V[0], _V[-1])[:, None]) / _SIGMA[1]) ** 2)
    across /= across.sum(axis=1, keepdims=True)
    along /= along.sum(axis=1, keepdims=True)
    return across[:, :, None] * along[:, None, :]


def read_tactile(client: int, body: int, tips: tuple[Fingertip, ...], *, grid: bool = True) -> TactileReading:
    """The fingertips' contact forces in their tactile frames: the resultants, and with `grid` the taxel grids
    too (a copilot at 50 Hz needs only the resultants; spreading the grids was most of the reading's cost).

    The resultant is the sum of the fingertip's contact forces, which is also what its grid sums to, since
    each contact's kernel weights sum to one.
    """
    import pybullet as p

    grids = np.zeros((len(tips), *GRID, 3), dtype=np.float32) if grid else None
    slot_of = {tip.link: slot for slot, tip in enumerate(tips)}
    # one query for all five; pybullet reports each pair once per query body: keep those on the hand's side.
    # Per contact: the fingertip's slot, position on A (5), normal (7) and its force (9), both friction forces
    # (10, 12) and their directions (11, 13)
    rows = np.array([(slot_of[c[3]], *c[5], *c[7], c[9], c[10], *c[11], c[12], *c[13])
                     for c in p.getContactPoints(bodyA=body, physicsClientId=client)
                     if c[1] == body and c[3] in slot_of]).reshape(-1, 16)
    if not len(rows):
        return TactileReading(grid=grids, force=np.zeros((len(tips), 3), dtype=np.float32))
    slots = rows[:, 0].astype(np.int64)
    touched = sorted(set(slots.tolist()))
    states = p.getLinkStates(body, [tips[slot].link for slot in touched], computeForwardKinematics=True,
                             physicsClientId=client)
    origin, rotation = np.zeros((len(tips), 3)), np.zeros((len(tips), 3, 3))
    for slot, state in zip(touched, states):
        origin[slot] = state[4]
        rotation[slot] = np.asarray(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
    to_tactile = rotation @ np.stack([tip.axes for tip in tips])  # the tactile axes in the world, per fingertip
    world_force = rows[:, 4:7] * rows[:, 7:8] + rows[:, 9:12] * rows[:, 8:9] + rows[:, 13:16] * rows[:, 12:13]
    force = np.einsum("kj,kji->ki", world_force, to_tactile[slots])
    resultant = np.zeros((len(tips), 3))
    np.add.at(resultant, slots, force)
    if grid:
        local = np.einsum("kj,kji->ki", rows[:, 1:4] - origin[slots], rotation[slots])  # rotation.T @ offset
        sides = np.array([pad_side(tip.finger) for tip in tips])[slots]
        weights = kernels(sides * local[:, 0], local[:, 2])
        for slot in touched:
            mine = slots == slot
            grids[slot] = np.einsum("kuv,kc->uvc", weights[mine], force[mine])
    return TactileReading(grid=grids, force=resultant.astype(np.float32))
