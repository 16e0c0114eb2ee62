"""Flywheel from Python: the store and policies a workspace holds, as the `flywheel` command finds them, and its
versions as LeRobot datasets, for training scripts and notebooks.

    import flywheel
    dataset = flywheel.lerobot_dataset("D_uni@v2")               # lerobot.datasets.lerobot_dataset.LeRobotDataset
    failed = flywheel.episodes("D_*", where="success == false")  # episodes across the store, with their versions
    root = flywheel.dataset_path("D_uni~1")                       # the version before the newest, to hand on

Every function finds the workspace as the command does (`workspace`, else $FLYWHEEL_WORKSPACE, else the nearest
flywheel.toml upwards from the current folder, with its settings and FLYWHEEL_* variables); `store` names a
store folder directly and needs no workspace. References are the command's: `NAME`, `NAME@v3`, `NAME@<tag>`,
`NAME@<id prefix>`, each with an optional `~N`. Errors are Flywheel's (`flywheel.errors.FlywheelError`).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flywheel.config import Config, config_here

if TYPE_CHECKING:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from flywheel.algebra.episodes import FoundEpisode
    from flywheel.policies.registry import PolicyRegistry
    from flywheel.store.store import Store

Folder = str | os.PathLike


def workspace_config(*, workspace: Folder | None = None, store: Folder | None = None) -> Config:
    """The settings the command would use here; with `store`, that store folder over the workspace's."""
    overrides = {} if store is None else {"store.path": (str(Path(store).absolute()), "store=")}
    return config_here(None if workspace is None else str(workspace), env=os.environ, cwd=Path.cwd(),
                       overrides=overrides, store_given=store is not None)


def open_store(*, workspace: Folder | None = None, store: Folder | None = None) -> Store:
    """The dataset store, opened (close it, or use it in a `with` block)."""
    from flywheel.store.store import Store

    config = workspace_config(workspace=workspace, store=store)
    return Store.of_workspace(config)


def open_policies(*, workspace: Folder | None = None) -> PolicyRegistry:
    """The workspace's trained policies."""
    from flywheel.policies.registry import PolicyRegistry

    return PolicyRegistry(workspace_config(workspace=workspace).policies_root)


def dataset_path(reference: str, *, workspace: Folder | None = None, store: Folder | None = None) -> Path:
    """The folder of the version `reference` names: a LeRobot v3.0 dataset root (read-only; `datasets export`
    makes a writable copy)."""
    with open_store(workspace=workspace, store=store) as opened:
        return opened.path(opened.resolve(reference))


def lerobot_dataset(reference: str, *, workspace: Folder | None = None, store: Folder | None = None,
                    **options: Any) -> LeRobotDataset:
    """The version as a `LeRobotDataset` (repo id `local/NAME`); `options` go to it as they are
    (`episodes=[...]`, `delta_timestamps={...}`, `video_backend=...`). Without `video_backend`, torchcodec
    where its library loads, else PyAV (`usable_video_backend`)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    with open_store(workspace=workspace, store=store) as opened:
        version = opened.resolve(reference)
        root = opened.path(version)
    return LeRobotDataset(f"local/{version.name}", root=root,
                          **{"video_backend": usable_video_backend(), **options})


@functools.cache
def usable_video_backend() -> str:
    """"torchcodec" where its native library loads, else "pyav". LeRobot 0.4.4 picks torchcodec whenever the
    package is installed, and a torchcodec without the FFmpeg libraries it was built for (no system FFmpeg, as
    on this project's CI machine) then fails at the first frame read with a hundred-line traceback."""
    try:
        import torchcodec.decoders  # noqa: F401  (loading it loads the native library)
    except (ImportError, OSError, RuntimeError):
        return "pyav"
    return "torchcodec"


def episodes(references: str | Sequence[str], *, where: str | None = None, workspace: Folder | None = None,
             store: Folder | None = None) -> list[FoundEpisode]:
    """The episodes of the versions named (name patterns such as `D_day*` included) that `where` keeps, each with
    its version's label; `found.record.index` is what `lerobot_dataset(found.version, episodes=[...])` takes."""
    from flywheel.algebra.episodes import find_episodes

    named = [references] if isinstance(references, str) else list(references)
    with open_store(workspace=workspace, store=store) as opened:
        return find_episodes(opened, named, where=where).episodes


def policy_path(reference: str, *, workspace: Folder | None = None) -> Path:
    """The folder of a trained policy version (LeRobot's config.json and model.safetensors, and its card)."""
    return open_policies(workspace=workspace).resolve(reference).path
