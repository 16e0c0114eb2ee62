"""Trained policies, versioned like datasets: `policies/NAME/v<seq>/` with safetensors weights and a card.

A version appears complete or not at all: it is written in `policies/.staging/` and renamed into place
under an exclusive lock, which also orders the sequence numbers of concurrent trainings. Its files are
synced to disk before the rename and the rename after it, so a power loss does not leave a listed version
with empty weights.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import shutil
import uuid
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flywheel.atomic_files import sync_folder, sync_tree
from flywheel.errors import ConflictError, IntegrityError, NotFoundError
from flywheel.policies.tags import TAGS_FILE, read_tags
from flywheel.store.manifest import FileEntry, hash_file, walk_files
from flywheel.store.refs import Reference, count_back, parse_reference, sequence_number

CARD = "card.json"
WEIGHTS = "model.safetensors"
FILES = "files"  # in a card: [path, sha256, size] of every other file of the version, as registered
RETIRED = ".retired"  # per policy name: "<seq> <fingerprint>" per removed version; the number is its own for good
_VERSION = re.compile(r"v([0-9]+)")


@dataclass(frozen=True)
class PolicyVersion:
    name: str
    seq: int
    path: Path
    card: dict[str, Any]
    tags: tuple[str, ...] = ()  # movable names (`policies tag`), not part of the version

    @property
    def label(self) -> str:
        return f"{self.name}@v{self.seq}"

    @property
    def bytes(self) -> int:
        return folder_bytes(self.path)


def folder_bytes(folder: Path) -> int:
    """The size of every file under `folder`."""
    return sum(path.stat().st_size for path in Path(folder).rglob("*") if path.is_file())


def manifest(folder: Path) -> list[FileEntry]:
    """Every file of a policy version with its sha256 and size, sorted by path."""
    return [FileEntry(relative, *hash_file(folder / relative)) for relative in walk_files(folder)]


def fingerprint(files: Sequence[FileEntry]) -> str:
    """One sha256 over a version's manifest: equal exactly when two versions hold the same files."""
    return hashlib.sha256(json.dumps([list(entry) for entry in files]).encode()).hexdigest()


@contextmanager
def loading(path: Path):
    """Turn a policy version's missing or damaged files, met while loading its weights, into one line."""
    from safetensors import SafetensorError

    try:
        yield
    except (OSError, SafetensorError) as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise IntegrityError(f"{path}: policy files missing or damaged ({reason}); bring the version back with "
                             "`flywheel policies pull`, or retrain it") from None


def registered_files(version: PolicyVersion) -> list[FileEntry]:
    """What `version` held when it was registered, in `manifest` order: its card's record and the card itself
    (its files as they are now where the card records none)."""
    recorded = version.card.get(FILES)
    if not isinstance(recorded, list):
        return manifest(version.path)
    entries = [FileEntry(*item) for item in recorded] + [FileEntry(CARD, *hash_file(version.path / CARD))]
    return sorted(entries, key=_walk_order)


def _walk_order(entry: FileEntry) -> list[tuple[int, str]]:
    """`walk_files`' order: a folder's files by name, then its folders by name, each in turn."""
    *folders, name = entry.path.split("/")
    return [(1, folder) for folder in folders] + [(0, name)]


def file_problems(files: Sequence[FileEntry], card: dict[str, Any]) -> list[tuple[str, str]] | None:
    """(kind, path) of each of a version's `files` (its manifest) that is not as `card` records it, and of
    each recorded file missing; None when the card records no files (registered before cards did)."""
    recorded = card.get(FILES)
    if not isinstance(recorded, list):
        return None
    expected = {path: (sha256, size) for path, sha256, size in recorded}
    present = {entry.path: (entry.sha256, entry.size) for entry in files if entry.path != CARD}
    found = [("missing", path) for path in expected if path not in present]
    found += [("changed", path) for path in expected if path in present and present[path] != expected[path]]
    found += [("extra", path) for path in present if path not in expected]
    return sorted(found, key=lambda problem: problem[1])


def _read_card(path: Path) -> dict[str, Any]:
    try:
        card = json.loads(path.read_text(encoding="utf-8"))
        problem = None if isinstance(card, dict) else "not a JSON object"
    except (OSError, UnicodeDecodeError, ValueError) as error:
        problem = str(error)
    if problem is not None:  # one damaged card must not hide every policy behind a traceback
        raise IntegrityError(f"{path}: unreadable policy card ({problem}); bring the version back with "
                             "`flywheel policies pull`, or remove its folder")
    return card


class PolicyRegistry:
    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def versions(self, name: str | None = None) -> list[PolicyVersion]:
        found = []
        names = [name] if name else sorted(p.name for p in self.root.iterdir() if p.is_dir() and not p.name.startswith(".")) \
            if self.root.exists() else []
        for policy in names:
            folder = self.root / policy
            tagged: dict[int, list[str]] = {}
            for tag, seq in sorted(self._readable_tags(policy).items()) if folder.is_dir() else ():
                tagged.setdefault(seq, []).append(tag)
            for version in sorted(folder.iterdir() if folder.is_dir() else [], key=lambda p: p.name):
                match = _VERSION.fullmatch(version.name)
                if match and (version / CARD).is_file():
                    seq = int(match.group(1))
                    found.append(PolicyVersion(policy, seq, version, _read_card(version / CARD),
                                               tuple(tagged.get(seq, ()))))
        return sorted(found, key=lambda v: (v.name, v.seq))

    def names(self) -> list[str]:
        """The names that hold at least one version, in name order."""
        return sorted({version.name for version in self.versions()})

    def expand(self, references: Sequence[str]) -> list[str]:
        """`references` with name patterns (`pi_*`, `pi_*@deployed`) replaced by each matching name's."""
        from flywheel.store.patterns import expand_among, is_pattern

        if not any(is_pattern(reference) for reference in references):
            return list(references)
        return expand_among(self.names(), references, what="policy")

    def _readable_tags(self, name: str) -> dict[str, int]:
        """`name`'s tags, or none where their file is damaged: versions are still listed and reached by number
        (a tagged reference, `policies tag` and `untag` name the damage)."""
        try:
            return read_tags(self.root, name)
        except IntegrityError:
            return {}

    def resolve(self, text: str) -> PolicyVersion:
        ref = parse_reference(text, what="policy name")
        versions = self.versions(ref.name)
        if not versions:
            if self.retired(ref.name):
                raise NotFoundError(f"no version of {ref.name} is left in {self.root} (every one was removed)")
            raise NotFoundError(f"no policy named {ref.name!r} in {self.root}; `flywheel policies list` shows them")
        selected = versions[-1] if ref.selector is None else self._by_selector(ref, versions)
        seq = count_back(ref, selected.seq, [version.seq for version in versions], listing="flywheel policies list")
        return next(version for version in versions if version.seq == seq)

    def _by_selector(self, ref: Reference, versions: list[PolicyVersion]) -> PolicyVersion:
        seq = sequence_number(ref.selector)
        tags = read_tags(self.root, ref.name) if seq is None else {}
        if seq is None and ref.selector not in tags:
            held = f"its tags: {', '.join(sorted(tags))}" if tags else "it has no tags"
            raise NotFoundError(f"{ref.name} has no version or tag {ref.selector!r} ({held}; latest is "
                                f"v{versions[-1].seq}); `flywheel policies list` shows them")
        wanted = tags.get(ref.selector, seq)
        for version in versions:
            if version.seq == wanted:
                return version
        if seq is None:  # a tag left naming a version that is not here (its folder removed by hand, say)
            raise NotFoundError(f"{ref.name}@{ref.selector} names v{wanted}, which {self.root} does not hold; "
                                f"point the tag elsewhere: flywheel policies tag {ref.name}@vN {ref.selector}")
        gone = " (it was removed)" if seq in self.retired(ref.name) else ""
        raise NotFoundError(f"{ref.name} has no version {ref.selector}{gone} (latest is v{versions[-1].seq})")

    @contextmanager
    def locked(self):
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / ".lock", "a+") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            yield

    def register(self, name: str, staged: Path, card: dict[str, Any], *, seq: int | None = None,
                 replace: bool = False) -> PolicyVersion:
        """Move a staged folder (weights written) into place as the next version of `name` (or as
        `name@v<seq>`, which must be free unless `replace`: a damaged copy of the same version), with its card
        recording every file's sha256 and size."""
        parse_reference(name, what="policy name")
        files = [list(entry) for entry in manifest(staged) if entry.path != CARD]
        with self.locked():
            if seq is None:
                seq = max([0, *self.numbers(name), *self.retired(name)]) + 1
            elif (self.root / name / f"v{seq}").exists() and not replace:
                raise ConflictError(f"{name}@v{seq} already exists in {self.root}")
            target = self.root / name / f"v{seq}"
            target.parent.mkdir(parents=True, exist_ok=True)
            card = {**card, "name": name, "version": f"v{seq}", FILES: files}
            (staged / CARD).write_text(json.dumps(card, indent=2, sort_keys=True), encoding="utf-8")
            sync_tree(staged)  # weights and card on disk before the version's name is
            damaged = None
            if target.exists():  # `replace`: the damaged folder steps aside, then goes
                damaged = staged.with_name(f"{staged.name}-replaced")
                os.rename(target, damaged)
            os.rename(staged, target)
            sync_folder(target.parent)
            sync_folder(self.root)
            if damaged is not None:
                self.discard(damaged)
        return PolicyVersion(name, seq, target, card)

    def numbers(self, name: str) -> list[int]:
        """The numbers of `name`'s version folders, read from their names alone (a damaged card or a folder
        that lost it still holds its number)."""
        folder = self.root / name
        found = [_VERSION.fullmatch(entry.name) for entry in folder.iterdir() if entry.is_dir()] if folder.is_dir() else []
        return sorted(int(match.group(1)) for match in found if match)

    def problems(self, version: PolicyVersion) -> list[tuple[str, str]] | None:
        """(kind, path) of each file of `version` that is not as its card records (changed, missing, extra);
        None when the card records no files (registered before cards did)."""
        return file_problems(manifest(version.path), version.card)

    def tag_problems(self, name: str) -> list[tuple[str, str]]:
        """(kind, what) for `name`'s tags file when it cannot be read, and for each tag naming a version that
        is not here (a folder removed by hand); empty when every tag reaches its version."""
        try:
            tags = read_tags(self.root, name)
        except IntegrityError as error:
            return [("damaged", str(error))]
        held = {version.seq for version in self.versions(name)}
        return [("dangling", f"{self.root / name / TAGS_FILE}: {name}@{tag} names v{seq}, which is not here; "
                             f"point it elsewhere with `flywheel policies tag` or `untag` it")
                for tag, seq in sorted(tags.items()) if seq not in held]

    def retired(self, name: str) -> dict[int, str]:
        """The numbers of `name`'s removed versions, each with the fingerprint of the files it held ("" where
        its removal predates recording them)."""
        try:
            lines = (self.root / name / RETIRED).read_text(encoding="utf-8").splitlines()
        except OSError:
            return {}
        found = {}
        for line in lines:
            seq, _, files = line.strip().partition(" ")
            if seq.isdigit():
                found[int(seq)] = files.strip()
        return found

    def retire(self, name: str, seq: int, files: str) -> None:
        """Record `seq` as used for good by the files fingerprinted `files`, durably, before its version's
        folder goes (call under `locked()`)."""
        with open(self.root / name / RETIRED, "a", encoding="utf-8") as retired:
            retired.write(f"{seq} {files}\n")
            retired.flush()
            os.fsync(retired.fileno())

    def staging(self) -> Path:
        folder = self.root / ".staging" / uuid.uuid4().hex
        folder.mkdir(parents=True)
        return folder

    def discard(self, staged: Path) -> None:
        shutil.rmtree(staged, ignore_errors=True)
