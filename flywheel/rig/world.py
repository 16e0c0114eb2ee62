"""The physics world: table, pedestal, robot (arm + hand, or a free-floating hand), target box, objects."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.cameras import CameraSetup, Renderer, load_egl
from flywheel.rig.embodiment import ARM_HOME, ARM_JOINTS, UR3E, Embodiment
from flywheel.rig.objects import sim_folder
from flywheel.rig.scenes import BOX_CENTRE, BOX_SIZE, TABLE_Z, Placement, Scene
from flywheel.rig.tactile import Fingertip, TactileReading, read_tactile
from flywheel.rig.urdf import TCP

PHYSICS_HZ = 450  # the least common multiple of the 90 Hz teleop, 50 Hz copilot and 30 Hz recording rates
FINGERTIP_FRICTION = 1.5
HAND_START = np.array([[0.0, 1.0, 0.0, -0.20], [1.0, 0.0, 0.0, -0.13], [0.0, 0.0, -1.0, 0.10], [0, 0, 0, 1.0]])


@dataclass(frozen=True)
class RigConfig:
    embodiment: Embodiment
    floating_hand: bool = False  # handheld mode: the hand alone, moved by the operator
    cameras: CameraSetup = field(default_factory=CameraSetup)
    gui: bool = False
    sim: Path | None = None

    def urdf(self) -> Path:
        folder = (self.sim or sim_folder()) / "urdf"
        return folder / (f"{self.embodiment.name}.urdf" if self.floating_hand else f"ur3e_{self.embodiment.name}.urdf")

    def ik_urdf(self) -> Path:
        return (self.sim or sim_folder()) / "urdf" / "ur3e.urdf"


def command_precision(values) -> np.ndarray:
    """`values` rounded to float32 (what the dataset records), as float64.

    numpy's vectorised sums and BLAS products can differ in the last bit with the memory alignment of
    their operands, and contact dynamics amplify such a bit into a different grasp; rounding every command
    before it reaches the physics absorbs those differences, so an episode depends on its seed alone.
    """
    return np.asarray(values, dtype=np.float32).astype(np.float64)


def pose_matrix(position, orientation) -> np.ndarray:
    import pybullet as p

    matrix = np.eye(4)
    matrix[:3, :3] = np.asarray(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    matrix[:3, 3] = position
    return matrix


def matrix_quaternion(matrix: np.ndarray) -> tuple[float, float, float, float]:
    """xyzw quaternion of a rotation matrix (Shepperd's method)."""
    m = matrix[:3, :3]
    trace = np.trace(m)
    if trace > 0:
        s = math.sqrt(trace + 1.0) * 2
        q = (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i], q[j], q[k] = 0.25 * s, (m[j, i] + m[i, j]) / s, (m[k, i] + m[i, k]) / s
    return tuple(float(v) for v in q)


class World:
    def __init__(self, config: RigConfig) -> None:
        self.config = config
        self.client = -1
        self.renderer: Renderer | None = None
        self.scene: Scene | None = None
        self.objects: list[int] = []

    def close(self) -> None:
        import pybullet as p

        from flywheel.samples import quiet_native_stderr

        if self.client >= 0 and p.isConnected(self.client):
            with quiet_native_stderr((1, 2)):
                p.disconnect(self.client)
        self.client = -1

    # -- building ---------------------------------------------------------------------------------------------
    def reset(self, scene: Scene) -> None:
        """A fresh world for `scene` (everything reloaded, so an episode depends on its scene alone)."""
        import pybullet as p

        from flywheel.samples import quiet_native_stderr

        if self.client < 0:
            name = choose_renderer(self.config, scene)
            with quiet_native_stderr((1, 2)):
                self.client = p.connect(p.GUI if self.config.gui else p.DIRECT)
            if name == "egl" and not load_egl(self.client):
                if self.config.cameras.renderer != "auto":
                    raise UsageError("--renderer egl: pybullet's eglRenderer plugin does not load here; use tiny")
                forget_renderer(self.config)  # remembered from when it loaded: tiny now, timed afresh next time
                name = "tiny"
            self.renderer = Renderer(self.client, self.config.cameras, name)
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=c)
        # broadphase pairs in creation order, so an episode does not depend on what ran before it
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)
        self._static_box((0.9, 1.2, 0.04), (-0.25, 0.0, TABLE_Z - 0.02), (0.55, 0.45, 0.35, 1))
        pedestal = self._static_box((0.12, 0.12, -TABLE_Z), (0.0, 0.0, TABLE_Z / 2), (0.25, 0.25, 0.28, 1))
        self._box_tray()
        self._load_robot()
        for link in (-1, 0, 1):  # the mounting: the base and shoulder sit on the pedestal
            p.setCollisionFilterPair(self.robot, pedestal, link, -1, 0, physicsClientId=c)
        self.scene, self.objects = scene, [self._place(placement) for placement in scene.placements]
        for _ in range(PHYSICS_HZ // 2):  # let the objects settle
            p.stepSimulation(physicsClientId=c)
        self.start_poses = [self.object_pose(i) for i in range(len(self.objects))]
        self.home_tool = self.tcp_pose()  # where the tool starts, upright: correctors aim their grasps from it

    def _static_box(self, size, position, rgba) -> int:
        import pybullet as p

        half = [s / 2 for s in size]
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=self.client)
        return p.createMultiBody(0, shape, visual, position, physicsClientId=self.client)

    def _box_tray(self) -> None:
        """The target box: a floor and four walls."""
        (x, y), (w, d, h), t = BOX_CENTRE, BOX_SIZE, 0.006
        colour = (0.2, 0.35, 0.7, 1)
        self._static_box((w, d, t), (x, y, TABLE_Z + t / 2), colour)
        for dx, dy, size in ((w / 2, 0, (t, d, h)), (-w / 2, 0, (t, d, h)), (0, d / 2, (w, t, h)), (0, -d / 2, (w, t, h))):
            self._static_box(size, (x + dx, y + dy, TABLE_Z + h / 2), colour)

    def _load_robot(self) -> None:
        import pybullet as p

        c, config = self.client, self.config
        start = HAND_START if config.floating_hand else np.eye(4)
        self.robot = p.loadURDF(str(config.urdf()), start[:3, 3].tolist(), matrix_quaternion(start),
                                useFixedBase=not config.floating_hand, physicsClientId=c)
        by_name = {p.getJointInfo(self.robot, i, physicsClientId=c)[1].decode(): i
                   for i in range(p.getNumJoints(self.robot, physicsClientId=c))}
        links = {p.getJointInfo(self.robot, i, physicsClientId=c)[12].decode(): i for i in by_name.values()}
        hand = config.embodiment
        self.arm_indices = [] if config.floating_hand else [by_name[name] for name in ARM_JOINTS]
        self.hand_indices = [by_name[name] for name in hand.hand_joints]
        self.actuated_indices = [by_name[j.name] for j in hand.actuated]
        self.mimics = [(by_name[j.name], by_name[j.mimic[0]], j.mimic[1]) for j in hand.hand if j.mimic]
        self.hand_base = links.get("hand_base", -1)
        self.wrist_link = links["wrist_camera"]
        self.tips = tuple(Fingertip(finger=tip.removesuffix("_tip"), link=links[tip]) for tip in hand.fingertips)
        self.flange = links.get("flange")
        for tip in self.tips:
            p.changeDynamics(self.robot, tip.link, lateralFriction=FINGERTIP_FRICTION, physicsClientId=c)
        for index, q in zip(self.arm_indices, ARM_HOME):
            p.resetJointState(self.robot, index, q, physicsClientId=c)
        for index in self.hand_indices:
            p.resetJointState(self.robot, index, 0.0, physicsClientId=c)
        self.hand_efforts = [j.effort for j in hand.actuated]
        self.arm_efforts = [row.effort * 4 for row in UR3E]  # stiff position servo, as a real UR's is
        self.set_arm_target(ARM_HOME if self.arm_indices else np.zeros(0))
        self.set_hand_target(hand.open_pose())
        self.float_constraint = None
        # pybullet places a body's base by its centre of mass; this is the base link's frame within it
        inertial = p.getDynamicsInfo(self.robot, -1, physicsClientId=c)[3:5]
        self.base_from_com = np.linalg.inv(pose_matrix(*inertial))
        if config.floating_hand:
            self.float_constraint = p.createConstraint(self.robot, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                                       start[:3, 3].tolist(), physicsClientId=c)
            self.set_hand_pose(start)

    def _place(self, placement: Placement) -> int:
        import pybullet as p

        c, spec = self.client, placement.object
        roll = (math.pi if placement.inverted else 0.0) + placement.tilt
        orientation = p.getQuaternionFromEuler((roll, 0.0, placement.yaw))
        z = TABLE_Z + spec.height / 2 + 0.004 + (0.02 if placement.tilt else 0.0)
        body = p.loadURDF(spec.path(), (placement.x, placement.y, z), orientation, globalScaling=spec.scale,
                          physicsClientId=c)
        p.changeDynamics(body, -1, mass=spec.mass, lateralFriction=spec.friction, spinningFriction=0.002,
                         rollingFriction=0.0005, physicsClientId=c)
        return body

    # -- control ----------------------------------------------------------------------------------------------
    def set_arm_target(self, q: np.ndarray) -> None:
        import pybullet as p

        q = command_precision(q)
        if self.arm_indices:
            p.setJointMotorControlArray(self.robot, self.arm_indices, p.POSITION_CONTROL, targetPositions=list(q),
                                        forces=self.arm_efforts, physicsClientId=self.client)
        self.arm_target = np.asarray(q, dtype=np.float64)

    def set_hand_target(self, actuated: np.ndarray) -> None:
        import pybullet as p

        lower, upper = self.config.embodiment.limits()
        self.hand_target = np.clip(command_precision(actuated), lower, upper)
        p.setJointMotorControlArray(self.robot, self.actuated_indices, p.POSITION_CONTROL,
                                    targetPositions=list(self.hand_target), forces=self.hand_efforts,
                                    physicsClientId=self.client)

    def set_hand_pose(self, pose: np.ndarray) -> None:
        """Free-floating hand only: move its base so that its tool centre point reaches `pose`."""
        import pybullet as p

        base = command_precision(pose @ np.linalg.inv(_tcp_offset()) @ np.linalg.inv(self.base_from_com))
        p.changeConstraint(self.float_constraint, base[:3, 3].tolist(), matrix_quaternion(base), maxForce=300,
                           physicsClientId=self.client)

    def step(self) -> None:
        import pybullet as p

        if self.mimics:  # passive coupling: each coupled joint follows its driver's measured angle
            states = p.getJointStates(self.robot, [m[1] for m in self.mimics], physicsClientId=self.client)
            p.setJointMotorControlArray(self.robot, [m[0] for m in self.mimics], p.POSITION_CONTROL,
                                        targetPositions=[s[0] * m[2] for s, m in zip(states, self.mimics)],
                                        forces=[0.8] * len(self.mimics), physicsClientId=self.client)
        p.stepSimulation(physicsClientId=self.client)

    # -- observing --------------------------------------------------------------------------------------------
    def arm_q(self) -> np.ndarray:
        import pybullet as p

        return np.array([s[0] for s in p.getJointStates(self.robot, self.arm_indices, physicsClientId=self.client)])

    def hand_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions, applied motor torques) of every hand joint."""
        import pybullet as p

        states = p.getJointStates(self.robot, self.hand_indices, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[3] for s in states])

    def actuated_q(self) -> np.ndarray:
        import pybullet as p

        return np.array([s[0] for s in p.getJointStates(self.robot, self.actuated_indices,
                                                        physicsClientId=self.client)])

    def tactile(self, *, grid: bool = True) -> TactileReading:
        return read_tactile(self.client, self.robot, self.tips, grid=grid)

    def tcp_pose(self) -> np.ndarray:
        import pybullet as p

        if self.config.floating_hand:
            position, orientation = p.getBasePositionAndOrientation(self.robot, physicsClientId=self.client)
            return pose_matrix(position, orientation) @ self.base_from_com @ _tcp_offset()
        position, orientation = p.getLinkState(self.robot, self.flange, computeForwardKinematics=True,
                                               physicsClientId=self.client)[4:6]
        return pose_matrix(position, orientation) @ _tcp_offset()

    def object_pose(self, index: int = 0) -> tuple[np.ndarray, np.ndarray]:
        import pybullet as p

        position, orientation = p.getBasePositionAndOrientation(self.objects[index], physicsClientId=self.client)
        return np.asarray(position), np.asarray(orientation)

    def fingers_touching(self, index: int = 0) -> set[str]:
        import pybullet as p

        links = {contact[3] for contact in p.getContactPoints(bodyA=self.robot, bodyB=self.objects[index],
                                                              physicsClientId=self.client)}
        return {tip.finger for tip in self.tips if tip.link in links}

    def hand_touches(self, index: int = 0) -> bool:
        import pybullet as p

        return bool(p.getContactPoints(bodyA=self.robot, bodyB=self.objects[index], physicsClientId=self.client))

    def render(self) -> dict[str, np.ndarray]:
        return self.renderer.render(body=self.robot, wrist_link=self.wrist_link)


_CHOSEN: dict[str, str] = {}


def choose_renderer(config: RigConfig, scene: Scene) -> str:
    """The configured renderer; for auto, whichever of egl and tiny renders this rig's cameras faster (each
    timed in a throwaway client on `scene`; egl only where its plugin loads), remembered per process and,
    through `flywheel.rig.renderer_cache`, per machine."""
    import dataclasses

    from flywheel.rig import renderer_cache

    if config.cameras.renderer != "auto":
        return config.cameras.renderer
    key = _choice_key(config)
    if key not in _CHOSEN:
        remembered = renderer_cache.recall(renderer_cache.choice_key(key))
        if remembered is not None:
            _CHOSEN[key] = remembered
            return remembered
        rates = {}
        for name in ("egl", "tiny"):
            probe = World(dataclasses.replace(config, gui=False,
                                              cameras=dataclasses.replace(config.cameras, renderer=name)))
            try:
                probe.reset(scene)
                rates[name] = probe.renderer.images_per_second(body=probe.robot, wrist_link=probe.wrist_link)
            except UsageError:
                continue  # no EGL here
            finally:
                probe.close()
        _CHOSEN[key] = max(rates, key=rates.get)
        renderer_cache.remember(renderer_cache.choice_key(key), _CHOSEN[key])
    return _CHOSEN[key]


def forget_renderer(config: RigConfig) -> None:
    """Drop auto's remembered choice for `config` (it named a renderer that no longer loads)."""
    from flywheel.rig import renderer_cache

    key = _choice_key(config)
    _CHOSEN.pop(key, None)
    renderer_cache.remember(renderer_cache.choice_key(key), None)


def _choice_key(config: RigConfig) -> str:
    """What the renderers' speeds depend on, spelled the same in every process (no set reprs)."""
    cameras = config.cameras
    return (f"{config.embodiment.name}|floating={config.floating_hand}|{cameras.resolution}px|fov={cameras.fov}|"
            f"cameras={','.join(cameras.names)}|occluded={','.join(sorted(cameras.occluded))}")


def _tcp_offset() -> np.ndarray:
    offset = np.eye(4)
    offset[:3, 3] = TCP
    return offset
