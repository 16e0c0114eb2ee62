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
    grid: np.ndarray  # (5, 10, 12, 3) N per taxel
    force: np.ndarray  # (5, 3) resultant per fingertip

    @property
    def normal(self) -> np.ndarray:
        return self.force[:, 2]


_U = (np.arange(GRID[0]) + 0.5) / GRID[0] * TIP[0] - TIP[0] / 2  # taxel centres across the pad, m
_V = (np.arange(GRID[1]) + 0.5) / GRID[1] * TIP[2]  # along the finger from the joint, m


def kernel(u: float, v: float) -> np.ndarray:
    """Weights over the grid for a contact at pad coordinates (u, v); they sum to 1."""
    su, sv = KERNEL_SIGMA_TAXELS * TIP[0] / GRID[0], KERNEL_SIGMA_TAXELS * TIP[2] / GRID[1]
    u, v = float(np.clip(u, _U[0], _U[-1])), float(np.clip(v, _V[0], _V[-1]))
    weights = np.exp(-0.5 * ((_U[:, None] - u) / su) ** 2 - 0.5 * ((_V[None, :] - v) / sv) ** 2)
    return weights / weights.sum()


def contact_force(contact) -> np.ndarray:
    """World force on body A of a pybullet contact point."""
    normal = np.asarray(contact[7]) * contact[9]
    return normal + np.asarray(contact[11]) * contact[10] + np.asarray(contact[13]) * contact[12]


def read_tactile(client: int, body: int, tips: tuple[Fingertip, ...]) -> TactileReading:
    import pybullet as p

    grid = np.zeros((len(tips), *GRID, 3), dtype=np.float64)
    for slot, tip in enumerate(tips):
        contacts = p.getContactPoints(bodyA=body, linkIndexA=tip.link, physicsClientId=client)
        if not contacts:
            continue
        position, orientation = p.getLinkState(body, tip.link, computeForwardKinematics=True,
                                               physicsClientId=client)[4:6]
        rotation = np.asarray(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        to_tactile = (rotation @ tip.axes).T
        for contact in contacts:
            if contact[1] != body or contact[3] != tip.link:
                continue  # pybullet reports each pair once per query body; keep the ones on this fingertip
            local = rotation.T @ (np.asarray(contact[5]) - np.asarray(position))
            force = to_tactile @ contact_force(contact)
            grid[slot] += kernel(pad_side(tip.finger) * local[0], local[2])[:, :, None] * force
    return TactileReading(grid=grid.astype(np.float32), force=grid.sum(axis=(1, 2)).astype(np.float32))
