"""`policies push` / `pull`: copy trained policy versions between two policies folders, unchanged.

A policy keeps its name and version number, so `pi_uni@v2` and its card (recipe, steps, the dataset
version ids it was trained on) mean the same weights on the training machine and at the rig. A version
the other folder already holds with the same files is skipped; one whose number there holds other
files (or held them before it was removed) is refused unless `renumber`, except a damaged copy of the same
version (the same card, or an unreadable card and the files it records), which is restored. A version whose
files are no longer those its card records is not copied. Files are hashed before and
while they are copied, and a version appears there complete or not at all (staged, then renamed into
place under the folder's lock).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from flywheel.disk_space import writing_into
from flywheel.errors import ConflictError, IntegrityError, NotFoundError, UsageError
from flywheel.policies.registry import CARD, FILES, PolicyRegistry, PolicyVersion, file_problems, fingerprint, manifest
from flywheel.policies.tags import read_tags, tag_policy
from flywheel.store.manifest import FileEntry, hash_stream


@dataclass
class PolicyTransferReport:
    """What a transfer did: versions copied, versions already there, and bytes moved."""

    copied: list[str] = field(default_factory=list)
    present: list[str] = field(default_factory=list)
    restored: list[str] = field(default_factory=list)  # held there with files damaged or lost: copied over them
    renumbered: dict[str, str] = field(default_factory=dict)  # here -> there, under `renumber`
    bytes_copied: int = 0
    tagged: list[tuple[str, str]] = field(default_factory=list)  # (version there, tag) set there, under `tags`


def open_policies(root: Path, *, create: bool, dry_run: bool = False) -> PolicyRegistry:
    """The policies folder at `root`; a missing one is made only when `create` (pushing, not pulling), and
    not for a dry run, which sees it empty."""
    root = Path(root).expanduser().absolute()
    if root.exists() and not root.is_dir():
        raise UsageError(f"{root}: a file, not a policies folder")
    if not root.exists():
        if not create:
            raise NotFoundError(f"{root}: no policies folder there; check the path")
        if dry_run:
            return PolicyRegistry(root)
        root.mkdir(parents=True)
    registry = PolicyRegistry(root)
    if any(root.iterdir()) and not (root / ".lock").exists() and not registry.versions():
        raise UsageError(f"{root}: a folder that holds no policies and is not empty; give a policies folder")
    return registry


def transfer_policies(source: PolicyRegistry, target: PolicyRegistry, references: Sequence[str], *,
                      renumber: bool = False, dry_run: bool = False, tags: bool = False) -> PolicyTransferReport:
    """Copy the policy versions `references` name in `source` into `target`; all are checked before any is
    copied. With `tags` their tags are set there too; a tag there naming another version is refused before
    anything is copied. With `dry_run` the report says what would be copied and tagged, and nothing is
    written."""
    if Path(source.root).absolute() == Path(target.root).absolute():
        raise UsageError(f"{source.root} is both ends of the transfer; push to or pull from another policies folder")
    if not references:
        raise UsageError("name at least one policy version to transfer (NAME or NAME@v2)")
    report = PolicyTransferReport()
    asked = list({version.label: version for version in map(source.resolve, source.expand(references))}.values())
    plan: list[tuple[PolicyVersion, list[FileEntry], int | None]] = []
    for version in asked:
        files = manifest(version.path)
        if (damage := file_problems(files, version.card)):
            kind, path = damage[0]
            raise IntegrityError(f"{version.path / path}: {kind} since {version.label} was registered; copy it "
                                 "from a folder that holds it intact")
        there = Path(target.root) / version.name / f"v{version.seq}"
        held = manifest(there) if there.is_dir() else None
        removed = target.retired(version.name).get(version.seq)
        if held is None and removed in (None, fingerprint(files)):
            plan.append((version, files, version.seq))  # a free number, or the removed version coming back
        elif held == files:
            report.present.append(version.label)
        elif held is not None and _damaged_copy(there, held, version):
            plan.append((version, files, version.seq))  # the same version, damaged there: restored
            report.restored.append(version.label)
        elif renumber:
            plan.append((version, files, None))
        else:
            state = ("holds other files" if held is not None else "was removed there and held other files" if removed
                     else "was removed there (its files were not recorded)")
            raise ConflictError(f"{version.label} in {target.root} {state}: the two folders' histories of "
                                f"{version.name} diverge; pass --renumber to give it the next free number there")
    wanted = _tags_to_set(target, asked, moved={version.label for version, _, seq in plan if seq is None}) \
        if tags else []
    taken = {version.name: max([0, *target.numbers(version.name), *target.retired(version.name)])
             for version, _, _ in plan} if dry_run else {}  # only a dry run predicts numbers
    for version, files, seq in plan:
        if dry_run:  # the number the registry would give: its own, else one past the highest used there
            number = seq if seq is not None else taken[version.name] + 1
            taken[version.name] = max(taken[version.name], number)
            label = f"{version.name}@v{number}"
        else:
            with writing_into(Path(target.root), doing=f"copying {version.label} into it"):
                label = _copy(version, files, target, seq=seq, replace=version.label in report.restored).label
        report.copied.append(version.label)
        report.bytes_copied += sum(entry.size for entry in files)
        if label != version.label:
            report.renumbered[version.label] = label
    for version, tag in wanted:
        label = report.renumbered.get(version.label, version.label)
        if not dry_run:
            tag_policy(target, label, tag)
        report.tagged.append((label, tag))
    return report


def _tags_to_set(target: PolicyRegistry, versions: Sequence[PolicyVersion], *,
                 moved: set[str]) -> list[tuple[PolicyVersion, str]]:
    """The versions' tags that `target` lacks; a tag there on another version (or on the number a `moved`,
    renumbered, version leaves to other weights) is a ConflictError."""
    wanted = []
    for version in versions:
        held = read_tags(target.root, version.name) if version.tags else {}
        for tag in version.tags:
            there = held.get(tag)
            if there is None:
                wanted.append((version, tag))
            elif there != version.seq or version.label in moved:
                raise ConflictError(f"tag {version.name}@{tag} in {target.root} names {version.name}@v{there}, "
                                    f"not the weights of {version.label} here; move it there first (`flywheel "
                                    "policies tag`), or transfer without --tags")
    return wanted


def _damaged_copy(there: Path, held: Sequence[FileEntry], version: PolicyVersion) -> bool:
    """Whether the folder `there`, holding `held`, is `version` with files damaged or lost: its card is
    `version`'s (which records the files), or (its card unreadable or gone) its other files are those
    `version`'s card records."""
    recorded = version.card.get(FILES)
    if not isinstance(recorded, list):
        return False  # registered before cards recorded files: there is no telling damage from divergence
    try:
        card = json.loads((there / CARD).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        card = None
    if isinstance(card, dict):
        return card == version.card
    return file_problems(held, version.card) == []


def _copy(version: PolicyVersion, files: Sequence[FileEntry], target: PolicyRegistry, *, seq: int | None,
          replace: bool = False) -> PolicyVersion:
    staged = target.staging()
    try:
        for entry in files:
            destination = staged / entry.path
            destination.parent.mkdir(parents=True, exist_ok=True)
            with open(version.path / entry.path, "rb") as reader, open(destination, "xb") as writer:
                sha256, _ = hash_stream(reader, sink=writer)
            if sha256 != entry.sha256:
                raise IntegrityError(f"{version.path / entry.path}: changed while it was copied; copy it again")
        return target.register(version.name, staged, version.card, seq=seq, replace=replace)
    finally:
        target.discard(staged)  # gone once registered (renamed away); what is left of a failed copy
