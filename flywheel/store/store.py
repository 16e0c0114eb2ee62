"""The versioned dataset store: open it, resolve references, read versions."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from flywheel.config import Config, user_cache_dir
from flywheel.errors import NotFoundError, UsageError
from flywheel.store.catalog import Catalog, read_only_store
from flywheel.store.layout import StoreLayout
from flywheel.store.records import Version, VersionKey
from flywheel.store.refs import Reference, count_back, looks_like_id_prefix, parse_reference, sequence_number


@dataclass
class Store:
    """A store rooted at a folder: its layout plus an open catalog connection."""

    layout: StoreLayout
    catalog: Catalog
    progress: bool = field(default=False)
    frame_cache_limit: int | None = None  # bytes of decoded training frames kept in `cache` (None: no bound)

    @classmethod
    def open(cls, root: Path, *, progress: bool = False, frame_cache_limit: int | None = None) -> Store:
        """Open the store at `root`, creating its folders and catalog on first use; an existing store this
        process cannot write to (a read-only mount) is opened for reading."""
        layout = StoreLayout(Path(root).resolve())
        if layout.root.exists() and not layout.root.is_dir():
            raise UsageError(f"{layout.root}: the dataset store path is a file, not a folder")
        if layout.read_only():
            return cls(layout=layout, catalog=Catalog(layout.catalog, read_only=True), progress=progress,
                       frame_cache_limit=frame_cache_limit)
        layout.create()
        return cls(layout=layout, catalog=Catalog(layout.catalog), progress=progress,
                   frame_cache_limit=frame_cache_limit)

    @classmethod
    def of_workspace(cls, config: Config, *, progress: bool = False) -> Store:
        """The store a workspace's settings name, opened with the settings it applies itself (cache.frames_limit)."""
        return cls.open(config.store_root, progress=progress, frame_cache_limit=config.frame_cache_limit)

    @property
    def read_only(self) -> bool:
        return self.catalog.read_only

    def refuse_if_read_only(self) -> None:
        if self.read_only:
            raise read_only_store(self.root)

    @property
    def cache(self) -> Path:
        """Where derived data (decoded frames) is kept: in the store, or per user for a read-only store."""
        return user_cache_dir() if self.read_only else self.layout.cache  # entries are keyed by content id

    def close(self) -> None:
        self.catalog.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    @property
    def root(self) -> Path:
        return self.layout.root

    def path(self, version: Version | VersionKey) -> Path:
        """The folder to hand to LeRobot for a version."""
        key = version.key if isinstance(version, Version) else version
        return self.layout.version_path(key)

    def resolve(self, text: str | Reference) -> Version:
        """The version a reference names: `NAME`, `NAME@v3`, `NAME@<tag>` or `NAME@<id prefix>`, then `~N`
        counts back through NAME's versions as `datasets log` lists them (removed ones are not counted)."""
        ref = parse_reference(text) if isinstance(text, str) else text
        selected = self._resolve_selector(ref.base)
        if not ref.back:
            return selected
        seq = count_back(ref, selected.seq, [version.seq for version in self.catalog.versions(ref.name)],
                         listing=f"flywheel datasets log {ref.name}")
        return self.catalog.by_seq(ref.name, seq)

    def _resolve_selector(self, ref: Reference) -> Version:
        latest = self.catalog.latest(ref.name)
        if latest is None:
            raise NotFoundError(f"no dataset named {ref.name!r} in {self.root}; `flywheel datasets list` shows the names")
        if ref.selector is None:
            return latest
        seq = sequence_number(ref.selector)
        if seq is not None:
            found = self.catalog.by_seq(ref.name, seq)
            if found is None:
                gone = " (it was removed)" if seq in self.catalog.retired(ref.name) else ""
                raise NotFoundError(f"{ref.name} has no version v{seq}{gone} (latest is v{latest.seq}); "
                                    f"see `flywheel datasets log {ref.name}`")
            return found
        tagged = self.catalog.by_tag(ref.name, ref.selector)
        if tagged is not None:
            return tagged
        if looks_like_id_prefix(ref.selector):
            matches = self.catalog.by_id_prefix(ref.name, ref.selector)
            if len(matches) == 1:
                return matches[0]
            if len(matches) > 1:
                labels = ", ".join(f"v{m.seq}" for m in matches)
                raise UsageError(f"{ref}: id prefix {ref.selector!r} matches {labels}; give more characters")
        raise NotFoundError(
            f"{ref}: no version, tag or id prefix {ref.selector!r} in {ref.name}; see `flywheel datasets log {ref.name}`"
        )

    def versions(self, name: str | None = None) -> list[Version]:
        if name is not None:
            parse_reference(name)  # validates the name
            if self.catalog.latest(name) is None:
                raise NotFoundError(f"no dataset named {name!r} in {self.root}; `flywheel datasets list` shows the names")
        return self.catalog.versions(name)
