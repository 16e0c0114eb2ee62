"""Cameras: two static scene cameras and the wrist camera; the fastest headless renderer that works."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.scenes import TABLE_Z, WORKSPACE_CENTRE

CAMERAS = ("left", "right", "wrist")
RENDERERS = ("auto", "egl", "tiny")
# The static cameras look down on the workspace from the operator's side at about 45 degrees (44 cm above
# the table), framing the whole 40 x 40 cm workspace and the box; from their earlier place, 30 cm above the
# table at about 30 degrees, a 3 cm object covered fewer pixels (tests/rig/test_sensing.py renders a grid).
_LOOK_AT = (WORKSPACE_CENTRE[0] + 0.02, WORKSPACE_CENTRE[1] + 0.05, TABLE_Z)
STATIC_EYES = {"left": (-0.60, 0.30, 0.32), "right": (-0.60, -0.22, 0.32)}
# The wrist camera sits behind the palm and to the side of the fingers, looking along them: at the hand's own
# origin, from home, it saw an object at 9 of that grid's 25 points, here at 18.
WRIST_BACK_M, WRIST_SIDE_M = 0.06, 0.05

MAX_RESOLUTION = 4096


@dataclass(frozen=True)
class CameraSetup:
    resolution: int = 128
    names: tuple[str, ...] = CAMERAS
    occluded: frozenset[str] = frozenset()
    renderer: str = "auto"
    fov: float = 60.0

    def __post_init__(self) -> None:
        unknown = (set(self.names) | set(self.occluded)) - set(CAMERAS)
        if unknown:
            raise UsageError(f"unknown camera(s) {', '.join(sorted(unknown))}; the rig has {', '.join(CAMERAS)}")
        if self.renderer not in RENDERERS:
            raise UsageError(f"unknown renderer {self.renderer!r}; choose one of {', '.join(RENDERERS)}")
        if self.resolution < 32:
            raise UsageError(f"--resolution {self.resolution}: at least 32 px (the video encoder needs it)")
        if self.resolution % 2:  # 4:2:0 video shares each colour sample between two pixels of a row and a column
            raise UsageError(f"--resolution {self.resolution}: give an even number of px (the video encoders "
                             f"need one), e.g. {self.resolution + 1}")
        if self.resolution > MAX_RESOLUTION:  # 100 000 px aborted the renderer; 4096 px took 6 s a frame here
            raise UsageError(f"--resolution {self.resolution}: at most {MAX_RESOLUTION} px")


def load_egl(client: int) -> bool:
    """Load pybullet's eglRenderer plugin into `client`; it must come before any body is created, since the
    plugin only draws the bodies it saw created (loaded later, every image is blank)."""
    import pkgutil

    import pybullet as p

    from flywheel.samples import quiet_native_stderr

    loader = pkgutil.get_loader("eglRenderer")
    if loader is None:
        return False
    with quiet_native_stderr((1, 2)):  # the plugin reports on stdout
        loaded = p.loadPlugin(loader.get_filename(), "_eglRendererPlugin", physicsClientId=client) >= 0
    if loaded:
        EGL_PROCESSES.add(os.getpid())
    return loaded


EGL_PROCESSES: set[int] = set()  # processes that have loaded the plugin: its driver threads do not survive a fork


def egl_used_here() -> bool:
    return os.getpid() in EGL_PROCESSES


class Renderer:
    """Renders the rig's cameras in one pybullet client with the named renderer, egl or tiny."""

    def __init__(self, client: int, setup: CameraSetup, name: str) -> None:
        import pybullet as p

        self.client, self.setup, self.name = client, setup, name
        self.projection = p.computeProjectionMatrixFOV(setup.fov, 1.0, 0.01, 3.0)
        self.views = {name: p.computeViewMatrix(eye, _LOOK_AT, (0, 0, 1)) for name, eye in STATIC_EYES.items()}
        self._flag = p.ER_BULLET_HARDWARE_OPENGL if name == "egl" else p.ER_TINY_RENDERER
        self._silence_next = name == "egl"  # EGL describes its context on stdout at the first image

    def images_per_second(self, *, body: int, wrist_link: int, count: int = 6) -> float:
        self.render(body=body, wrist_link=wrist_link)
        start = time.perf_counter()
        for _ in range(count):
            self.render(body=body, wrist_link=wrist_link)
        return count * len(self.setup.names) / (time.perf_counter() - start)

    def _image(self, view) -> np.ndarray:
        import pybullet as p

        size = self.setup.resolution
        _, _, rgba, _, _ = p.getCameraImage(size, size, view, self.projection, renderer=self._flag,
                                            flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=self.client)
        return np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[:, :, :3]

    def _render_static(self, name: str) -> np.ndarray:
        return self._image(self.views[name])

    def wrist_view(self, body: int, link: int):
        import pybullet as p

        position, orientation = p.getLinkState(body, link, computeForwardKinematics=True,
                                               physicsClientId=self.client)[4:6]
        rotation = np.asarray(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        forward, up = rotation[:, 2], rotation[:, 1]  # along the fingers, towards the thumb
        position = np.asarray(position) - forward * WRIST_BACK_M + rotation[:, 0] * WRIST_SIDE_M
        return p.computeViewMatrix(position, np.add(position, forward * 0.2), up)

    def render(self, *, body: int, wrist_link: int | None) -> dict[str, np.ndarray]:
        if self._silence_next:
            from flywheel.samples import quiet_native_stderr

            self._silence_next = False
            with quiet_native_stderr((1, 2)):
                return self.render(body=body, wrist_link=wrist_link)
        images = {}
        for name in self.setup.names:
            if name in self.setup.occluded:
                images[name] = np.zeros((self.setup.resolution, self.setup.resolution, 3), dtype=np.uint8)
            elif name == "wrist":
                images[name] = self._image(self.wrist_view(body, wrist_link))
            else:
                images[name] = self._render_static(name)
        return images
