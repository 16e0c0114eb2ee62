"""`datasets export`: a plain, self-contained, writable copy of one version."""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

from flywheel.disk_space import writing_into
from flywheel.errors import ConflictError, IntegrityError, UsageError
from flywheel.progress import progress_bar
from flywheel.store.manifest import hash_stream
from flywheel.store.store import Store


def export_version(store: Store, reference: str, destination: Path) -> Path:
    """Copy a version's files to `destination` (new or empty); appears there complete or not at all."""
    version = store.resolve(reference)
    destination = Path(destination).absolute()
    if destination.resolve().is_relative_to(store.root.resolve()):  # a folder there is the store's to number
        raise UsageError(f"{destination}: inside the store {store.root}; export to a folder outside it")
    if destination.exists() and (not destination.is_dir() or any(destination.iterdir())):
        raise ConflictError(f"{destination}: exists and is not an empty folder; choose a new path")
    source = store.path(version)
    partial = destination.with_name(f".{destination.name}.partial-{uuid.uuid4().hex[:8]}")
    entries = store.catalog.files(version.key)
    try:
        partial.mkdir(parents=True)
    except OSError as error:
        raise UsageError(f"{destination}: cannot create it there ({error.strerror}); choose a writable folder") from None
    try:
        with progress_bar(total=version.bytes, description=f"exporting {version.key}", enabled=store.progress) as advance, \
                writing_into(destination.parent, doing=f"exporting {version.key}"):
            for entry in entries:
                target = partial / entry.path
                target.parent.mkdir(parents=True, exist_ok=True)
                with open(source / entry.path, "rb") as reader, open(target, "wb") as writer:
                    sha256, _ = hash_stream(reader, sink=writer, progress=advance)
                if sha256 != entry.sha256:
                    raise IntegrityError(
                        f"{source / entry.path}: content changed since it was stored; run `flywheel datasets verify {version.key}`"
                    )
        if destination.exists():
            destination.rmdir()
        os.rename(partial, destination)
    finally:
        if partial.exists():
            shutil.rmtree(partial, ignore_errors=True)
    return destination
