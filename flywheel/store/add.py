"""`datasets add`: register an existing LeRobot v3.0 folder (or a v2.1 one, converted) as a dataset's next version."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from flywheel.algebra.summary_cache import FolderSummaries
from flywheel.disk_space import disk_full, is_out_of_space
from flywheel.errors import InvalidDatasetError
from flywheel.lerobot_format import inspect_dataset, read_info
from flywheel.lerobot_v21 import (CONVERTED_FOLDERS, LEGACY_VERSION, check_legacy, codebase_version, convert_legacy,
                                  explain_invalid)
from flywheel.progress import progress_bar
from flywheel.store.manifest import walk_files
from flywheel.store.records import Lineage
from flywheel.store.refs import validate_name, validate_tag
from flywheel.store.staging import CommitResult, commit, rewrite_metadata, staging
from flywheel.store.store import Store
from flywheel.store.tag import tag_version


# the state of the tools a dataset was fetched with, not the dataset: a git clone's history (a second copy of
# every LFS file) and the `.cache/huggingface` download records a hub download leaves (which change each time)
TOOL_FOLDERS = (".git", ".cache")


def dataset_folder(source: Path) -> Path:
    """`source` made absolute; or, where there is no such folder and it reads as a LeRobot repo id (`owner/name`),
    the folder LeRobot keeps that dataset in, `$HF_LEROBOT_HOME/owner/name` (where `lerobot-record` writes
    and LeRobot's hub downloads land), if it exists there."""
    if source.exists() or source.is_absolute() or len(source.parts) != 2 or str(source).startswith("."):
        return source.absolute()
    from lerobot.utils import constants

    cached = Path(constants.HF_LEROBOT_HOME) / source
    if not cached.is_dir():
        raise InvalidDatasetError(f"{source.absolute()}: not a folder, and LeRobot's cache holds no dataset {source} "
                                  f"({cached}); give the root folder of a LeRobot dataset")
    return cached


def add_dataset(
    store: Store,
    name: str,
    source: Path,
    *,
    message: str = "",
    tags: Sequence[str] = (),
    user: str = "",
) -> CommitResult:
    """Copy `source` into the store (each distinct file body once), validate the copy, commit it. Files linked
    to their bodies (the hub's cache) are copied from them; the tools' folders `TOOL_FOLDERS` are left out. A
    LeRobot v2.1 folder is converted to v3.0 by LeRobot's converter on the way in (the folder is only read)."""
    validate_name(name)
    for tag in tags:
        validate_tag(tag)
    source = dataset_folder(Path(source))
    # fail fast, before copying gigabytes of video
    legacy = check_legacy(source) if source.is_dir() and codebase_version(source) == LEGACY_VERSION else None
    if legacy is None:
        read_info(source)
    skip = TOOL_FOLDERS + (CONVERTED_FOLDERS if legacy else ())
    try:
        relatives = list(walk_files(source, follow_links=True, skip=skip))
        total = sum((source / r).stat().st_size for r in relatives)
    except OSError as error:
        raise InvalidDatasetError(f"{source}: {error}") from None
    params = {"source": str(source)} | ({"converted_from": LEGACY_VERSION} if legacy else {})
    with staging(store) as area:
        if legacy:
            convert_legacy(legacy, area.path, scratch=area.path.with_name(area.path.name + ".convert"),
                           store_root=store.root, progress=store.progress)
        _ingest(store, area, source, relatives=relatives, total=total, description=f"adding {name}")
        # validate the bytes we keep, not the source, which may change under us
        with FolderSummaries(read_info(area.path, shown_as=source)["features"], store.layout.staging) as summaries:
            try:
                scan = inspect_dataset(area.path, shown_as=source, rows_read=summaries)
            except InvalidDatasetError as error:
                if legacy is None:
                    raise
                raise explain_invalid(legacy, error) from None
            rewrite_metadata(area, scan.episodes)
            result = commit(
                store,
                area,
                name,
                summary=scan.summary,
                episodes=scan.episodes,
                lineage=Lineage(operation="add", params=params, message=message, user=user),
            )
            if result.created:
                summaries.save(store, result.version)
    for tag in tags:
        tag_version(store, str(result.version.key), tag)
    if tags:
        result = CommitResult(store.resolve(str(result.version.key)), result.created)
    return result


def _ingest(store: Store, area, source: Path, *, relatives: Sequence[str], total: int, description: str) -> None:
    """Stage each of `source`'s files `relatives`, with a progress bar over their `total` bytes."""
    with progress_bar(total=total, description=description, enabled=store.progress) as advance:
        for relative in relatives:
            try:
                area.ingest(source / relative, relative, advance=advance)
            except OSError as error:
                if is_out_of_space(error):  # the store's disk, not the source
                    raise disk_full(store.root, doing=f"adding {source}") from None
                raise InvalidDatasetError(f"{source / relative}: unreadable ({error.strerror or error})") from None
