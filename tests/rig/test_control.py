"""Scenes, the clutch's relative motion mapping, the scripted operator's motion and the hand copilots."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.errors import UsageError
from flywheel.rig.copilots import ForceAdaptiveCopilot, HandView, SynergyCopilot, make_copilot
from flywheel.rig.embodiment import XHAND
from flywheel.rig.objects import load_object_set
from flywheel.rig.scenes import SCENES, WORKSPACE_CENTRE, WORKSPACE_HALF, make_scene
from flywheel.rig.teleop import Clutch, interpolate_pose, minimum_jerk, rotation_z

OBJECTS = load_object_set("seen")


@given(kind=st.sampled_from(sorted(SCENES)), seed=st.integers(0, 10**6))
def test_a_scene_is_fully_determined_by_its_seed(kind, seed):
    assert make_scene(kind, OBJECTS, seed) == make_scene(kind, OBJECTS, seed)


@given(seed=st.integers(0, 10**6))
def test_random_scenes_stay_in_the_workspace(seed):
    target = make_scene("random", OBJECTS, seed).target
    assert abs(target.x - WORKSPACE_CENTRE[0]) <= WORKSPACE_HALF and abs(target.y - WORKSPACE_CENTRE[1]) <= WORKSPACE_HALF


def test_grid_scenes_cover_nine_cells_upright_and_inverted():
    scenes = [make_scene("grid", OBJECTS, seed) for seed in range(18)]
    assert {(s.cell, s.target.inverted) for s in scenes} == {(c, i) for c in range(9) for i in (False, True)}


def test_corner_scenes_leave_the_random_distribution():
    for seed in range(20):
        target = make_scene("corner", OBJECTS, seed).target
        edge = max(abs(target.x - WORKSPACE_CENTRE[0]) / 0.9, abs(target.y - WORKSPACE_CENTRE[1]))
        assert edge >= WORKSPACE_HALF - 0.031 and target.tilt > 0


def test_clutter_scenes_hold_separated_objects():
    scene = make_scene("clutter", OBJECTS, 5)
    points = [(p.x, p.y) for p in scene.placements]
    assert len(points) >= 5
    assert min(math.dist(a, b) for i, a in enumerate(points) for b in points[i + 1:]) > 0.06


def test_unknown_scene_lists_the_known_ones():
    with pytest.raises(UsageError, match="random, grid, clutter, corner"):
        make_scene("kitchen", OBJECTS, 0)


def _pose(values) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = rotation_z(values[3])
    pose[:3, 3] = values[:3]
    return pose


poses = st.tuples(*(st.floats(-1, 1) for _ in range(3)), st.floats(-math.pi, math.pi)).map(_pose)


@given(robot0=poses, vr0=poses, vr1=poses, vr2=poses)
def test_clutch_maps_relative_motion_and_holds_while_released(robot0, vr0, vr1, vr2):
    clutch = Clutch(robot0)
    assert np.allclose(clutch.update(vr0, True), robot0)  # engaging never jumps
    moved = clutch.update(vr1, True)
    assert np.allclose(moved, robot0 @ np.linalg.inv(vr0) @ vr1)
    assert np.allclose(clutch.update(vr2, False), moved)  # released: the robot holds
    assert np.allclose(clutch.update(vr2, True), moved)  # re-clutched somewhere else: still no jump


def test_minimum_jerk_starts_and_ends_at_rest():
    assert minimum_jerk(0) == 0 and minimum_jerk(1) == 1 and minimum_jerk(0.5) == pytest.approx(0.5)
    eps = 1e-4
    assert (minimum_jerk(eps) - minimum_jerk(0)) / eps < 1e-3  # zero velocity at the ends
    a, b = _pose((0, 0, 0, 0.0)), _pose((1, 2, 3, 1.0))
    assert np.allclose(interpolate_pose(a, b, 1.0), b) and np.allclose(interpolate_pose(a, b, 0.5)[:3, 3], (0.5, 1, 1.5))


def _view(q, force_z, grip):
    force = np.zeros((5, 3))
    force[:, 2] = force_z
    return HandView(0.0, q, q, np.zeros(12), force, grip)


def test_force_adaptive_rule_closes_fast_in_free_space_and_slowly_on_contact():
    copilot = ForceAdaptiveCopilot(gain=0.5)
    copilot.reset(XHAND)
    q = XHAND.open_pose() + 0.2 * (XHAND.closed_pose() - XHAND.open_pose())
    free = copilot.act(_view(q, 0.0, 1.0)) - q
    pressed = copilot.act(_view(q, 4.0, 1.0)) - q
    assert np.allclose(pressed, free * math.exp(-0.5 * 4.0))  # q_c = q_m + q(0) exp(-k f_z)
    assert np.all(free >= 0) and free.max() > 0
    assert np.allclose(copilot.act(_view(q, 0.0, 0.0)), XHAND.open_pose())  # released: open


def test_synergy_follows_the_operators_grip_and_copilots_register():
    synergy = SynergyCopilot()
    synergy.reset(XHAND)
    half, full = synergy.act(_view(XHAND.open_pose(), 0, 0.5)), synergy.act(_view(XHAND.open_pose(), 0, 1.0))
    assert np.all(full >= half) and np.all(half >= XHAND.open_pose())
    assert make_copilot("force:1.5").gain == 1.5
    with pytest.raises(UsageError, match="unknown copilot"):
        make_copilot("telepathy")
