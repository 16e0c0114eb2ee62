"""Tactile synthesis, cameras and the object sets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flywheel.errors import UsageError
from flywheel.rig.objects import load_object_set, sim_folder
from flywheel.rig.tactile import GRID, kernel


def _press(mass: float, offset_along: float):
    """A free XHand turned so the index fingertip's pad faces up, with a box of `mass` resting on the pad."""
    import pybullet as p

    from flywheel.rig.embodiment import XHAND
    from flywheel.rig.tactile import Fingertip, read_tactile

    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        p.setTimeStep(1 / 450, physicsClientId=client)
        hand = p.loadURDF(str(sim_folder() / "urdf" / "xhand.urdf"), (0, 0, 0.5),
                          p.getQuaternionFromEuler((math.pi / 2, 0, 0)), useFixedBase=True, physicsClientId=client)
        joints = {p.getJointInfo(hand, i, physicsClientId=client)[1].decode(): i
                  for i in range(p.getNumJoints(hand, physicsClientId=client))}
        links = {p.getJointInfo(hand, i, physicsClientId=client)[12].decode(): i for i in joints.values()}
        p.setJointMotorControlArray(hand, [joints[n] for n in XHAND.hand_joints], p.POSITION_CONTROL,
                                    targetPositions=[0.0] * 12, forces=[5.0] * 12, physicsClientId=client)
        position, orientation = p.getLinkState(hand, links["index_tip"], physicsClientId=client)[4:6]
        rotation = np.asarray(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        pad = np.asarray(position) + rotation @ np.array([0.0, 0.007, offset_along])
        half = (0.004, 0.004, 0.004)
        box = p.createMultiBody(mass, p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client),
                                -1, (pad + [0, 0, 0.0045]).tolist(), physicsClientId=client)
        for _ in range(900):
            p.stepSimulation(physicsClientId=client)
        tips = tuple(Fingertip(f, links[f"{f}_tip"]) for f in ("thumb", "index", "middle", "ring", "little"))
        reading = read_tactile(client, hand, tips)
        resultants = read_tactile(client, hand, tips, grid=False)  # what a copilot reads at 50 Hz
        assert resultants.grid is None and np.array_equal(resultants.force, reading.force)
        normal_sum = sum(c[9] for c in p.getContactPoints(bodyA=box, bodyB=hand, physicsClientId=client))
        return reading, normal_sum
    finally:
        p.disconnect(client)


@pytest.mark.parametrize("mass, along", [(0.1, 0.010), (0.3, 0.022)])
def test_a_known_press_reads_its_weight_along_the_pad_normal(mass, along):
    reading, normal_sum = _press(mass, along)
    weight = mass * 9.81
    index = reading.force[1]
    assert index[2] == pytest.approx(weight, rel=0.03)  # pressing into the pad reads f_z > 0
    assert abs(index[0]) < 0.05 * weight and abs(index[1]) < 0.05 * weight
    assert normal_sum == pytest.approx(weight, rel=0.03)
    assert np.allclose(reading.grid.sum(axis=(1, 2)), reading.force, atol=1e-4)  # the grid sums to the force
    assert np.abs(np.delete(reading.force, 1, axis=0)).max() == 0.0  # no other fingertip is touched
    assert reading.grid.shape == (5, *GRID, 3)
    peak = np.unravel_index(np.argmax(reading.grid[1, :, :, 2]), GRID)
    assert abs(peak[1] - along / 0.03 * GRID[1]) <= 2  # the press shows up where it happened along the pad


def test_kernel_sums_to_one_even_at_the_edge():
    for u, v in ((0.0, 0.015), (0.02, 0.0), (-0.01, 0.05)):
        assert kernel(u, v).sum() == pytest.approx(1.0)


def test_object_sets_are_large_enough_and_disjoint():
    seen, unseen = load_object_set("seen"), load_object_set("unseen")
    assert len(seen.objects) >= 20 and len(unseen.objects) >= 30
    assert not {o.id for o in seen.objects} & {o.id for o in unseen.objects}
    assert all(0.02 <= o.size <= 0.07 and o.mass > 0 and o.friction > 0 for o in seen.objects + unseen.objects)


def test_a_bad_object_set_names_the_file_and_field(tmp_path):
    bad = tmp_path / "mine.toml"
    bad.write_text('[[object]]\nid = "x"\nurdf = "duck_vhacd.urdf"\nscale = 1\n')
    with pytest.raises(UsageError, match=r"mine.toml: object 1 has no field 'size'"):
        load_object_set(str(bad))
    with pytest.raises(UsageError, match="does not exist"):
        load_object_set(str(tmp_path / "missing.toml"))


def test_cameras_render_and_occlude(rig_world):
    from flywheel.rig.cameras import CameraSetup, Renderer
    from flywheel.rig.scenes import make_scene

    rig_world.reset(make_scene("random", load_object_set("seen"), 0))
    images = rig_world.render()
    assert set(images) == {"left", "right", "wrist"}
    assert all(image.shape == (32, 32, 3) and image.dtype == np.uint8 and image.std() > 0 for image in images.values())
    occluded = Renderer(rig_world.client, CameraSetup(resolution=32, occluded=frozenset({"right"})), "tiny")
    frames = occluded.render(body=rig_world.robot, wrist_link=rig_world.wrist_link)
    assert frames["right"].max() == 0 and frames["left"].std() > 0
    with pytest.raises(UsageError, match="unknown camera"):
        CameraSetup(names=("top",))



def test_the_cameras_see_an_object_anywhere_in_the_workspace(rig_world):
    """From home, both static cameras see the object at every point of a 5 x 5 grid over the workspace (the
    arm hides none of it) and the wrist camera sees it over most of the workspace (at the hand's own origin it
    saw 9 of the 25 points): a policy can find the object from its images."""
    import pybullet as p

    from flywheel.rig.cameras import CameraSetup, Renderer
    from flywheel.rig.scenes import WORKSPACE_CENTRE, WORKSPACE_HALF, make_scene

    rig_world.reset(make_scene("random", load_object_set("seen"), 0))
    renderer = Renderer(rig_world.client, CameraSetup(resolution=64), "tiny")
    body = rig_world.objects[0]
    _, orientation = p.getBasePositionAndOrientation(body, physicsClientId=rig_world.client)

    def images_with_object_at(position):
        p.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=rig_world.client)
        return renderer.render(body=rig_world.robot, wrist_link=rig_world.wrist_link)

    absent = images_with_object_at((5.0, 5.0, -5.0))
    grid = np.linspace(-0.9, 0.9, 5) * WORKSPACE_HALF  # object centres a little inside the workspace's edges
    footprints = {name: [] for name in absent}  # pixels the object changes, per camera and grid point
    for dx in grid:
        for dy in grid:
            present = images_with_object_at((WORKSPACE_CENTRE[0] + dx, WORKSPACE_CENTRE[1] + dy, -0.09))
            for name, image in present.items():
                footprints[name].append(int((image != absent[name]).any(axis=-1).sum()))
    assert min(footprints["left"]) > 0 and min(footprints["right"]) > 0
    assert sum(pixels >= 3 for pixels in footprints["wrist"]) >= 17
