"""URDFs generated from primitive shapes: the UR3e-like arm from its DH table and the two hands.

`python -m flywheel.rig.urdf [FOLDER]` writes them (default sim/urdf/); a test checks the committed files
are what this module generates, so the files under sim/ never drift from the code.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flywheel.rig.embodiment import EMBODIMENTS, FINGERS, UR3E, Embodiment, HandJoint

PALM = (0.085, 0.03, 0.10)  # x across the fingers, y thickness, z along the fingers
PROXIMAL = 0.045
TIP = (0.016, 0.014, 0.03)  # fingertip box; its pad is the face towards the opposing digit
FINGER_X = {"index": -0.0285, "middle": -0.0095, "ring": 0.0095, "little": 0.0285}
THUMB_BASE = (0.0, 0.015, 0.06)
THUMB_REACH = 0.055  # the thumb's plane is at y = THUMB_BASE[1] + THUMB_REACH
TCP = (0.0, 0.035, 0.15)  # the grasp point, in the hand frame (= the arm's flange frame)
WRIST_CAMERA = (0.0, -0.03, 0.03)  # on the back of the palm, looking along +z


def pad_side(finger: str) -> float:
    """+1 when the fingertip's pad faces +y of its link frame (fingers), -1 for the thumb."""
    return -1.0 if finger == "thumb" else 1.0


def _fmt(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


@dataclass
class _Builder:
    lines: list[str]

    def link(self, name: str, *, mass: float, boxes=(), cylinders=(), rgba=(0.7, 0.7, 0.72, 1.0)) -> None:
        """boxes: (size, xyz); cylinders: (radius, length, xyz, rpy). Inertia of a box bounding them all."""
        extent = np.full(3, 0.02)
        for size, _ in boxes:
            extent = np.maximum(extent, size)
        for radius, length, _, _ in cylinders:
            extent = np.maximum(extent, [2 * radius, 2 * radius, length])
        ixx, iyy, izz = (mass / 12.0 * (extent[[1, 0, 0]] ** 2 + extent[[2, 2, 1]] ** 2))
        centre = np.mean([xyz for _, xyz in boxes] + [xyz for _, _, xyz, _ in cylinders], axis=0) \
            if (boxes or cylinders) else np.zeros(3)
        out = [f'  <link name="{name}">',
               f'    <inertial><origin xyz="{_fmt(centre)}" rpy="0 0 0"/><mass value="{mass:.6g}"/>'
               f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>']
        for size, xyz in boxes:
            geometry = f'<geometry><box size="{_fmt(size)}"/></geometry>'
            out += [f'    <visual><origin xyz="{_fmt(xyz)}" rpy="0 0 0"/>{geometry}'
                    f'<material name="{name}_m"><color rgba="{_fmt(rgba)}"/></material></visual>',
                    f'    <collision><origin xyz="{_fmt(xyz)}" rpy="0 0 0"/>{geometry}</collision>']
        for radius, length, xyz, rpy in cylinders:
            geometry = f'<geometry><cylinder radius="{radius:.6g}" length="{length:.6g}"/></geometry>'
            out += [f'    <visual><origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>{geometry}'
                    f'<material name="{name}_m"><color rgba="{_fmt(rgba)}"/></material></visual>',
                    f'    <collision><origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>{geometry}</collision>']
        self.lines += out + ["  </link>"]

    def joint(self, name: str, *, parent: str, child: str, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=None,
              limits: tuple[float, float] | None = None, effort: float = 0.0, velocity: float = 0.0,
              mimic: tuple[str, float] | None = None) -> None:
        kind = "fixed" if axis is None else "revolute"
        out = [f'  <joint name="{name}" type="{kind}">', f'    <parent link="{parent}"/><child link="{child}"/>',
               f'    <origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>']
        if axis is not None:
            out += [f'    <axis xyz="{_fmt(axis)}"/>',
                    f'    <limit lower="{limits[0]:.6g}" upper="{limits[1]:.6g}" effort="{effort:.6g}" '
                    f'velocity="{velocity:.6g}"/>', '    <dynamics damping="0.05" friction="0.0"/>']
        if mimic is not None:
            out.append(f'    <mimic joint="{mimic[0]}" multiplier="{mimic[1]:.6g}" offset="0"/>')
        self.lines += out + ["  </joint>"]


def _arm(b: _Builder, *, tcp: bool) -> str:
    """Links base_link, <joint>_link ...; returns the flange link's name."""
    b.link("base_link", mass=2.0, cylinders=[(0.045, 0.09, (0, 0, 0.045), (0, 0, 0))], rgba=(0.3, 0.3, 0.32, 1))
    parent, origin = "base_link", ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for row in UR3E:
        child = f"{row.joint}_link"
        radius = 0.04 if row.mass > 1.0 else 0.032
        cylinders = [(radius, 0.09 if row.mass > 1.0 else 0.07, (0, 0, 0), (0, 0, 0))]  # the joint housing
        if abs(row.a) > 1e-9:  # the segment to the next joint runs along x
            cylinders.append((radius * 0.8, abs(row.a), (row.a / 2, 0, 0), (0, np.pi / 2, 0)))
        if abs(row.d) > 1e-9:
            cylinders.append((radius * 0.8, abs(row.d), (0, 0, row.d / 2), (0, 0, 0)))
        b.link(child, mass=row.mass, cylinders=cylinders)
        b.joint(row.joint, parent=parent, child=child, xyz=origin[0], rpy=origin[1], axis=(0, 0, 1),
                limits=(-row.limit, row.limit), effort=row.effort, velocity=row.velocity)
        parent, origin = child, ((row.a, 0.0, row.d), (row.alpha, 0.0, 0.0))
    b.link("flange", mass=0.01)
    b.joint("flange_joint", parent=parent, child="flange", xyz=origin[0], rpy=origin[1])
    if tcp:
        b.link("tcp", mass=0.001)
        b.joint("tcp_joint", parent="flange", child="tcp", xyz=TCP)
    return "flange"


def _digit_joint(b: _Builder, joint: HandJoint, *, parent: str, child: str, xyz, axis) -> None:
    b.joint(joint.name, parent=parent, child=child, xyz=xyz, axis=axis, limits=(joint.lower, joint.upper),
            effort=joint.effort, velocity=6.0, mimic=joint.mimic)


def _hand(b: _Builder, hand: Embodiment, *, parent: str | None) -> None:
    joints = {j.name: j for j in hand.hand}
    b.link("hand_base", mass=0.35, boxes=[(PALM, (0, 0, PALM[2] / 2))], rgba=(0.15, 0.15, 0.18, 1))
    if parent is not None:
        b.joint("hand_mount", parent=parent, child="hand_base")
    b.link("wrist_camera", mass=0.001)
    b.joint("wrist_camera_joint", parent="hand_base", child="wrist_camera", xyz=WRIST_CAMERA)
    proximal = [(TIP[0], TIP[1], PROXIMAL), (0, 0, PROXIMAL / 2)]
    tip = [(TIP, (0, 0, TIP[2] / 2))]
    tip_colour = (0.85, 0.55, 0.2, 1)
    for finger in FINGERS[1:]:
        base, flex = "hand_base", (-1.0, 0.0, 0.0)  # positive flexion curls towards +y, the thumb
        xyz = (FINGER_X[finger], 0.0, PALM[2])
        if f"{finger}_abduction" in joints:
            b.link(f"{finger}_abduction_link", mass=0.005)
            _digit_joint(b, joints[f"{finger}_abduction"], parent=base, child=f"{finger}_abduction_link", xyz=xyz,
                         axis=(0, 1, 0))
            base, xyz = f"{finger}_abduction_link", (0, 0, 0)
        b.link(f"{finger}_proximal", mass=0.03, boxes=[proximal])
        _digit_joint(b, joints[f"{finger}_joint1"], parent=base, child=f"{finger}_proximal", xyz=xyz, axis=flex)
        b.link(f"{finger}_tip", mass=0.02, boxes=tip, rgba=tip_colour)
        _digit_joint(b, joints[f"{finger}_joint2"], parent=f"{finger}_proximal", child=f"{finger}_tip",
                     xyz=(0, 0, PROXIMAL), axis=flex)
    b.link("thumb_rota1_link", mass=0.02, boxes=[((0.016, THUMB_REACH, 0.016), (0, THUMB_REACH / 2, 0))])
    _digit_joint(b, joints["thumb_rota1"], parent="hand_base", child="thumb_rota1_link", xyz=THUMB_BASE,
                 axis=(0, 0, 1))
    b.link("thumb_proximal", mass=0.03, boxes=[proximal])
    _digit_joint(b, joints["thumb_rota2"], parent="thumb_rota1_link", child="thumb_proximal",
                 xyz=(0, THUMB_REACH, PALM[2] - THUMB_BASE[2]), axis=(1.0, 0.0, 0.0))
    b.link("thumb_tip", mass=0.02, boxes=tip, rgba=tip_colour)
    _digit_joint(b, joints["thumb_bend"], parent="thumb_proximal", child="thumb_tip", xyz=(0, 0, PROXIMAL),
                 axis=(1.0, 0.0, 0.0))


def robot_urdf(hand: Embodiment | None, *, arm: bool = True) -> str:
    """The arm with `hand` mounted, the arm alone (hand None, with a tcp frame for IK), or a free hand."""
    name = "_".join(part for part in ("ur3e" if arm else "", hand.name if hand else "") if part)
    b = _Builder(['<?xml version="1.0"?>', "<!-- generated by flywheel.rig.urdf; do not edit -->",
                  f'<robot name="{name}">'])
    flange = _arm(b, tcp=hand is None) if arm else None
    if hand is not None:
        _hand(b, hand, parent=flange)
    b.lines.append("</robot>")
    return "\n".join(b.lines) + "\n"


def generated_files() -> dict[str, str]:
    files = {"ur3e.urdf": robot_urdf(None)}
    for hand in EMBODIMENTS.values():
        files[f"ur3e_{hand.name}.urdf"] = robot_urdf(hand)
        files[f"{hand.name}.urdf"] = robot_urdf(hand, arm=False)
    return files


def write_urdfs(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in generated_files().items():
        (folder / name).write_text(text)
        written.append(folder / name)
    return written


if __name__ == "__main__":
    for path in write_urdfs(Path(sys.argv[1] if len(sys.argv) > 1 else "sim/urdf")):
        print(path)
