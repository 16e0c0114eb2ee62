"""`flywheel import`: recordings -> aligned frames -> a new dataset version (appended to NAME if it exists)."""

from __future__ import annotations

import hashlib
from concurrent.futures import ThreadPoolExecutor
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flywheel.errors import InvalidDatasetError, UsageError
from flywheel.algebra.append import WrittenPart, commit_episodes
from flywheel.importers.align import Aligner, Track
from flywheel.importers.clocks import HeaderClocks
from flywheel.importers.episodes import MappedEpisodeWriter as EpisodeWriter
from flywheel.importers.extract import (depth_image, extract, extractor, is_depth, is_image_type, message_kind, resized,
                                       stamp_ns)
from flywheel.importers.known import KnownRecordings, recording_hash, recording_size
from flywheel.importers.mapping import ImportMapping
from flywheel.importers.message_definitions import MessageDefinitions
from flywheel.importers.readers import Recording, expand_paths, open_recording
from flywheel.importers.video_packets import VIDEO_PACKET_TYPES, PacketDecoder
from flywheel.store.records import Lineage, Version
from flywheel.store.refs import validate_name
from flywheel.store.staging import CommitResult, staging
from flywheel.store.store import Store


@dataclass
class ImportReport:
    commit: CommitResult | None = None  # the last version registered
    commits: list[CommitResult] = field(default_factory=list)  # every one (several with `commit_every`)
    episodes: int = 0
    imported: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (file, why)
    bad: list[tuple[str, str]] = field(default_factory=list)  # (file, error)
    recovered: list[tuple[str, str]] = field(default_factory=list)  # (file, where it was cut) under `recover`


@dataclass(frozen=True)
class Splitting:
    on_topic: str | None = None
    gap_s: float | None = None


def import_recordings(
    store: Store, patterns: Sequence[str], mapping: ImportMapping, *, into: str, splitting: Splitting = Splitting(),
    skip_bad: bool = False, recover: bool = False, definitions: MessageDefinitions | None = None, message: str = "",
    user: str = "", commit_every: int | None = None, workers: int = 1,
) -> ImportReport:
    """Import every recording `patterns` name into the next version of `into`; `definitions` (from .msg files)
    decode the custom types of bags that embed none. With `commit_every`, a version is registered after each
    that many files: an interrupted import keeps those, and the same import run again skips their files.
    With `workers`, that many processes import files at once; episodes keep the files' order."""
    validate_name(into)
    if splitting.on_topic and splitting.gap_s is not None:
        raise UsageError("give --split-on or --split-gap, not both")
    if splitting.gap_s is not None and not splitting.gap_s > 0:
        raise UsageError(f"--split-gap {splitting.gap_s:g}: give the silence, in seconds (more than 0), that "
                         "starts a new episode")
    if workers < 1:
        raise UsageError(f"--workers {workers}: give how many processes import at once (at least 1)")
    if commit_every is not None and commit_every < 1:
        raise UsageError(f"--commit-every {commit_every}: give how many files each version takes (at least 1)")
    paths = expand_paths(list(patterns))
    step = commit_every or max(len(paths), 1)
    report = ImportReport()
    settings = dict(mapping=mapping, into=into, splitting=splitting, skip_bad=skip_bad, message=message, user=user,
                    workers=workers,
                    opening=lambda path: open_recording(path, recover=recover, definitions=definitions),
                    params={"mapping": mapping.text, "message_definitions": dict(definitions or {}),
                            **({"commit_every": commit_every} if commit_every else {})})
    for start in range(0, len(paths), step):
        _import_batch(store, paths[start:start + step], report, **settings)
    if report.episodes == 0 and not (report.skipped and not report.bad):
        raise UsageError("no episode could be imported; nothing was created"
                         + (f" ({len(report.bad)} bad file(s))" if report.bad else ""))
    return report


def _import_batch(store: Store, paths: list[Path], report: ImportReport, *, mapping: ImportMapping, into: str,
                  splitting: Splitting, skip_bad: bool, message: str, user: str, opening, params,
                  workers: int = 1) -> None:
    """Import `paths` into one new version of `into` (none when no episode came of them), adding to `report`;
    with `workers`, several processes import their share of the files at once (`importers.parallel`)."""
    latest = store.catalog.latest(into)
    known_records = store.catalog.episodes(latest.key) if latest else []
    job = ImportJob(mapping=mapping, into=into, latest=latest, known_records=known_records, splitting=splitting,
                    skip_bad=skip_bad, opening=opening)
    with staging(store) as area:
        if workers > 1 and len(paths) > 1:
            from flywheel.importers.parallel import import_in_parallel

            parts, batch = import_in_parallel(job, paths, area.path, workers=workers)
        else:
            written, batch = import_files(job, paths, area.path)
            parts = [written] if written is not None else []
        if parts:
            batch.commit = _register(store, area, parts, latest, into=into, message=message, user=user,
                                     params={"files": batch.imported, "skipped": len(batch.skipped),
                                             "bad": [b[0] for b in batch.bad], "recovered": dict(batch.recovered),
                                             **params})
    report.episodes += batch.episodes
    report.commit = batch.commit or report.commit
    report.commits += [batch.commit] if batch.commit else []
    for name in ("imported", "skipped", "bad", "recovered"):
        getattr(report, name).extend(getattr(batch, name))


@dataclass(frozen=True)
class ImportJob:
    """What every file of one import is read with, and what it is checked against (the version it adds to)."""

    mapping: ImportMapping
    into: str
    latest: Version | None
    known_records: list  # the latest version's episode records: the recordings it holds
    splitting: Splitting
    skip_bad: bool
    opening: Callable[[Path], Recording]


def import_files(job: ImportJob, paths: list[Path], root: Path, *, should_stop: Callable[[], bool] = lambda: False,
                 one_of_several: bool = False) -> tuple[WrittenPart | None, ImportReport]:
    """Import `paths` in order into one dataset folder at `root`: the part written (None without an episode) and
    what became of each file. Raises on a bad file unless `job.skip_bad`. A part `one_of_several` gets no
    global numeric statistics: the version made of the parts computes its own from their rows."""
    mapping = job.mapping
    batch = ImportReport()
    # hashing runs ahead in a thread (hashlib releases the GIL), overlapping the decoding
    with ThreadPoolExecutor(max_workers=1) as hasher:
        digests = {path: hasher.submit(recording_hash, path) for path in paths}
        known = KnownRecordings.of(job.known_records, digests)
        writer = EpisodeWriter(root, mapping.fps, mapping=mapping, global_statistics=not one_of_several)
        try:
            _import_all(paths, writer, batch, known, latest=job.latest, into=job.into, mapping=mapping,
                        mapping_hash=hashlib.sha256(mapping.text.encode()).hexdigest(), splitting=job.splitting,
                        skip_bad=job.skip_bad, opening=job.opening, should_stop=should_stop)
        except BaseException:
            for pending in digests.values():
                pending.cancel()  # an error stops the hashing of files not reached
            raise
        batch.episodes = writer.finalize()
        if not batch.episodes:
            return None, batch
        known.hash_the_rest()
    return WrittenPart(root=root, metadata=writer.metadata, label="the imported recordings",
                       summaries=writer.summaries or None), batch


def _register(store, area, parts: list[WrittenPart], latest, *, into, message, user, params) -> CommitResult:
    """One version of `into` from the parts, their episodes in the order of the files they came from."""
    lineage = Lineage(operation="import", params=params, message=message, user=user)
    if len(parts) == 1:
        return commit_episodes(store, area, parts, latest=latest, into=into, lineage=lineage)
    files = {path: position for position, path in enumerate(params["files"])}  # a repeat imported twice is not
    picked = [(p, i) for p, part in enumerate(parts) for i, meta in enumerate(part.metadata)
              if meta["source_file"] in files]
    order = sorted(picked, key=lambda pair: (files[parts[pair[0]].metadata[pair[1]]["source_file"]],
                                            parts[pair[0]].metadata[pair[1]]["episode_in_file"]))
    return commit_episodes(store, area, parts, latest=latest, into=into, lineage=lineage, order=order)


def _import_all(paths, writer: EpisodeWriter, report: ImportReport, known: KnownRecordings, *, latest, into: str,
                mapping: ImportMapping, mapping_hash: str, splitting: Splitting, skip_bad: bool,
                opening: Callable[[Path], Recording], should_stop: Callable[[], bool]) -> None:
    """Import each file in turn; bad ones raise (or are listed), ones imported before are skipped undecoded."""
    for path in paths:
        if should_stop():
            break
        kept = len(writer.episodes)
        try:
            size = recording_size(path)
            digest, earlier = known.duplicate_of(path, size)
            if earlier is not None:
                report.skipped.append((str(path), f"already imported into {latest.key if latest else into} "
                                                  f"(from {earlier})"))
                continue
            cut = _import_file(opening(path), mapping, mapping_hash, writer, splitting)
        except InvalidDatasetError as error:
            writer.discard()
            writer.drop_since(kept)
            if not skip_bad:
                raise
            report.bad.append((str(path), str(error)))
            continue
        known.add(path, size, digest, writer.episodes[kept:])
        writer.write_held()  # a file's episodes are final now: memory holds at most a data file's worth
        report.imported.append(str(path))
        if cut is not None:
            report.recovered.append((str(path), cut.describe()))


def _import_file(recording: Recording, mapping: ImportMapping, mapping_hash: str, writer: EpisodeWriter,
                 splitting: Splitting):
    """Stream one opened recording into `writer` (and close it); returns where a cut MCAP file was cut (None
    for a whole one)."""
    path = recording.path
    try:
        _check_topics(path, recording, mapping, splitting)
        before = len(writer.metadata)
        metadata = {"source": "import", "source_file": str(path), "source_hash": None, "source_origin_ns": None,
                    "mapping_hash": mapping_hash, "success": None}
        _stream(path, recording, mapping, writer, splitting, metadata=metadata)
        if len(writer.metadata) == before:
            raise InvalidDatasetError(f"{path}: no frame where every mapped feature has a sample; check the topics")
        return recording.cut
    finally:
        recording.close()


def _check_topics(path: Path, recording: Recording, mapping: ImportMapping, splitting: Splitting) -> None:
    topics = recording.topics()
    for spec in mapping.features:
        for source in spec.sources:
            if source.topic not in topics:
                raise InvalidDatasetError(f"{path}: topic {source.topic!r} (feature {spec.name}) is not in the "
                                          f"recording; it has {', '.join(sorted(topics))}")
        kinds = {is_image_type(topics[s.topic].msgtype) for s in spec.sources}
        if len(kinds) > 1 or (True in kinds and len(spec.sources) > 1):
            raise InvalidDatasetError(f"{path}: feature {spec.name} mixes image and numeric topics or several cameras")
    if splitting.on_topic and splitting.on_topic not in topics:
        raise InvalidDatasetError(f"{path}: --split-on topic {splitting.on_topic!r} is not in the recording")


def _stream(path: Path, recording: Recording, mapping: ImportMapping, writer: EpisodeWriter, splitting: Splitting,
            *, metadata: dict[str, Any]) -> None:
    topics = recording.topics()
    for spec in mapping.features:
        if is_image_type(topics[spec.sources[0].topic].msgtype):
            writer.image_features.add(spec.name)
    tracks = [(spec, source) for spec in mapping.features for source in spec.sources]
    wanted = set(mapping.topics) | ({splitting.on_topic} if splitting.on_topic else set())
    state = _EpisodeState(path, mapping, tracks, writer, metadata)
    origin = last_log = None
    for message in recording.messages(wanted):
        if origin is None:
            origin = message.log_ns
            state.metadata["source_origin_ns"] = origin  # frame k was at origin + source_start_s + k / fps
        if splitting.on_topic == message.topic or (
                splitting.gap_s and last_log is not None and (message.log_ns - last_log) / 1e9 > splitting.gap_s):
            state.close()
        last_log = message.log_ns
        if message.topic == splitting.on_topic and message.topic not in mapping.topics:
            continue  # a pure marker; a mapped marker topic also feeds its feature
        state.push(message, origin)
    state.close()


class _Where:
    """"FILE: topic T at S s", formatted only when an error message needs it (it is made per message)."""

    __slots__ = ("path", "topic", "seconds")

    def __init__(self, path: Path, topic: str, seconds: float) -> None:
        self.path, self.topic, self.seconds = path, topic, seconds

    def __str__(self) -> str:
        return f"{self.path}: topic {self.topic} at {self.seconds:.3f} s"

    def __format__(self, spec: str) -> str:  # f-strings call format(), not str()
        return format(str(self), spec)


def source_stamp_columns(tracks) -> list[tuple[str, ...]]:
    """Per (feature, source) pair, the names of its source-stamp columns: `FEATURE#I@TOPIC` for the stamp of
    the sample used, `...:before` and `...:after` for the two samples an interpolated value lies between."""
    columns = []
    position: dict[str, int] = {}
    for spec, source in tracks:
        i = position[spec.name] = position.get(spec.name, -1) + 1
        name = f"{spec.name}#{i}@{source.topic}"
        columns.append((f"{name}:before", f"{name}:after") if spec.sync == "interp" else (name,))
    return columns


_UNSET = object()


class _EpisodeState:
    """The aligner and bookkeeping of the episode being imported from one file."""

    def __init__(self, path, mapping, tracks, writer: EpisodeWriter, metadata) -> None:
        self.path, self.mapping, self.pairs, self.writer, self.metadata = path, mapping, tracks, writer, metadata
        self.number = 0
        self.by_topic: dict[str, list[int]] = {}
        for slot, (_, source) in enumerate(tracks):
            self.by_topic.setdefault(source.topic, []).append(slot)
        self.stamp_names = [name for names in source_stamp_columns(tracks) for name in names]
        self.layout = [(spec, [slot for slot, (other, _) in enumerate(tracks) if other.name == spec.name])
                       for spec in mapping.features]  # each feature's slots, in source order
        self.readers: dict[tuple[int, str], Any] = {}
        self.clocks = HeaderClocks(mapping.clock_tolerance)  # per file: a driver's clock is the same in every episode
        self.video_decoders: dict[int, PacketDecoder] = {}  # per camera slot fed video packets: one stream per file
        self._reset()

    def _reset(self) -> None:
        self.tracks = [Track(spec.name, source.topic, spec.sync, spec.max_age) for spec, source in self.pairs]
        self.aligner = Aligner(self.tracks, self.mapping.fps, where=str(self.path))
        self.first_tick = None

    def push(self, message, origin: int) -> None:
        payload, log_ns, msgtype = message.message, message.log_ns, message.msgtype
        header = stamp_ns(payload)
        where = _Where(self.path, message.topic, (log_ns - origin) / 1e9)
        for slot in self.by_topic.get(message.topic, ()):
            read = self.readers.get((slot, msgtype), _UNSET)
            if read is _UNSET:
                read = self._reader(slot, msgtype)
            spec = self.pairs[slot][0]
            by_header = header is not None and spec.stamp == "header"
            stamp = header if by_header else log_ns
            if message_kind(msgtype) in VIDEO_PACKET_TYPES:
                samples = self._video_frames(slot, payload, stamp, where)
            else:
                value = read(payload, where) if read is not None else self._image(slot, payload, msgtype, where)
                # None: another driver's joints on a shared topic, not this source's sample
                samples = [(stamp, value)] if value is not None else []
            if samples:
                self.clocks.observe(message.topic, spec.name, stamp=stamp, log_ns=log_ns, by_header=by_header)
            for at, value in samples:
                for tick, values in self.aligner.push(self.tracks[slot], (at - origin) / 1e9, value, stamp=at):
                    self._emit(tick, values)

    def _video_frames(self, slot: int, payload, stamp: int, where) -> list[tuple[int, Any]]:
        """The frames a video packet completes, each at its own packet's stamp (resized as mapped)."""
        decoder = self.video_decoders.get(slot)
        if decoder is None:
            decoder = self.video_decoders[slot] = PacketDecoder()
        size = self.pairs[slot][0].resize
        return [(at, resized(frame, size)) for at, frame in decoder.feed(payload, stamp, where=where)]

    def _image(self, slot: int, payload, msgtype: str, where):
        """An image message's value: RGB (resized as mapped), or a depth image kept exactly as numbers."""
        spec, source = self.pairs[slot]
        if is_depth(payload, msgtype):  # the encoding says so per message
            self.writer.image_features.discard(spec.name)
            return depth_image(payload, spec.resize, where=where)
        value = extract(payload, msgtype, source, where=where)
        return resized(value, spec.resize) if spec.name in self.writer.image_features else value

    def _reader(self, slot: int, msgtype: str):
        """How `slot` reads a message of `msgtype`: an extractor, or None for images (decided per message)."""
        spec, source = self.pairs[slot]
        read = None if is_image_type(msgtype) else extractor(msgtype, source, learned=self.writer.joint_names)
        self.readers[(slot, msgtype)] = read
        return read

    def _emit(self, tick: float, values: list) -> None:
        if self.first_tick is None:  # every track has a sample now: their header clocks must agree
            self.clocks.check(self.path)
            self.first_tick = tick
        stamps = dict(zip(self.stamp_names, [stamp for _, used in values for stamp in used]))
        assembled = {}
        for spec, slots in self.layout:
            parts = [values[slot][0] for slot in slots]
            if spec.name in self.writer.image_features or isinstance(parts[0], str):
                assembled[spec.name] = parts[0]
                continue
            vector = (parts[0] if len(parts) == 1 else np.concatenate(parts)).astype(np.float32, copy=False)
            if spec.shape is not None:
                if int(np.prod(spec.shape)) != vector.size:
                    raise InvalidDatasetError(f"{self.path}: feature {spec.name} has {vector.size} values, "
                                              f"shape {list(spec.shape)} needs {int(np.prod(spec.shape))}")
                vector = vector.reshape(spec.shape)
            assembled[spec.name] = vector
        try:
            self.writer.add(assembled, where=str(self.path), stamps=stamps)
        except ValueError as error:  # LeRobot's frame validation: shapes or dtypes changed mid-recording
            raise InvalidDatasetError(f"{self.path}: frame at t={tick:.3f} s does not fit the dataset "
                                      f"({str(error).strip().splitlines()[0]})") from None

    def close(self) -> None:
        for tick, values in self.aligner.finish():
            self._emit(tick, values)
        if self.first_tick is None:  # no frame at all: a video stream without a keyframe, or clocks that disagree
            for slot, decoder in self.video_decoders.items():
                decoder.check_decoded(self.pairs[slot][1].topic, self.path)
            self.clocks.check(self.path)
        if self.writer.end_episode({**self.metadata, "episode_in_file": self.number,
                                    "source_start_s": self.first_tick}):
            self.number += 1
        self._reset()
