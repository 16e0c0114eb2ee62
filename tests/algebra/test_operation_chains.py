"""Chains of dataset operations, drawn by hypothesis: every version a chain makes holds exactly the frames,
tasks and metadata a plain model of the operations predicts (read back through LeRobot, video decoded),
its statistics equal those from scratch, and refused operations leave no version behind."""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st
from hypothesis.stateful import Bundle, RuleBasedStateMachine, initialize, invariant, rule, run_state_machine_as_test

from flywheel.algebra.append import WrittenPart, commit_episodes
from flywheel.algebra.episodes import set_metadata
from flywheel.algebra.filter import filter_version
from flywheel.algebra.merge import merge_versions
from flywheel.algebra.resample import resample_version
from flywheel.algebra.select import select_features
from flywheel.algebra.stats_audit import audit_stats
from flywheel.algebra.split import Part, split_version
from flywheel.algebra.trim import range_cuts, trim_version
from flywheel.errors import FlywheelError
from flywheel.lerobot_format import inspect_dataset
from flywheel.store.add import add_dataset
from flywheel.store.records import Lineage
from flywheel.store.staging import staging
from flywheel.store.store import Store
from flywheel.store.verify import verify

BOOKKEEPING = {"timestamp", "frame_index", "episode_index", "index", "task_index"}
DROPPABLE = ("observation.effort", "observation.tactile.force", "observation.images.wrist")
RANGE_FIELDS = ("failure_frames", "recovery_frames")
MOST_EPISODES = 12  # keeps each version quick to read back


@dataclass(frozen=True, eq=False)
class Episode:
    """What an episode must hold: each feature's frames (video as LeRobot decodes it), tasks and metadata."""

    frames: dict[str, np.ndarray]
    tasks: tuple[str, ...]
    metadata: dict
    content_hash: str | None  # the catalog's, where the operation must carry the episode's bytes unchanged

    @property
    def length(self) -> int:
        return len(self.tasks)

    def sliced(self, frames: slice) -> Episode:
        kept = list(range(self.length))[frames]
        metadata = {key: moved_ranges(value, kept) if key in RANGE_FIELDS else value
                    for key, value in self.metadata.items()}
        return Episode({k: v[frames] for k, v in self.frames.items()}, self.tasks[frames], metadata, None)


def as_ranges(value) -> list[list[int]] | None:
    """A frame-range field's value as a list of [start, end] (one range may be stored as a bare pair)."""
    if value is None:
        return None
    return [list(value)] if len(value) == 2 and all(isinstance(v, int) for v in value) else [list(r) for r in value]


def moved_ranges(value, kept: list[int]) -> list[list[int]] | None:
    """The ranges over the frames kept (their old indices, in order): each covers the kept frames that fell in
    it; a range left with none is dropped, and a field left with none is null."""
    moved = []
    for start, end in as_ranges(value) or []:
        inside = [position for position, frame in enumerate(kept) if start <= frame < end]
        if inside:
            moved.append([inside[0], inside[-1] + 1])
    return moved or None


@dataclass
class Expected:
    fps: float
    episodes: list[Episode] = field(default_factory=list)

    @property
    def features(self) -> frozenset[str]:
        return frozenset(self.episodes[0].frames)


def read_back(store: Store, ref: str) -> list[Episode]:
    """Every episode of `ref` as LeRobot loads it, with the catalog's metadata and content hash."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    version = store.resolve(ref)
    dataset = LeRobotDataset("test/chain", root=store.path(version), video_backend="pyav")
    records = store.catalog.episodes(version.key)
    keys = [k for k in dataset.meta.features if k not in BOOKKEEPING]
    episodes = []
    for row, record in zip(dataset.meta.episodes, records, strict=True):
        items = [dataset[i] for i in range(row["dataset_from_index"], row["dataset_to_index"])]
        assert [int(item["frame_index"]) for item in items] == list(range(len(items))), f"{ref} frame_index"
        assert {int(item["episode_index"]) for item in items} == {record.index}, f"{ref} episode_index"
        np.testing.assert_allclose([float(item["timestamp"]) for item in items],
                                   np.arange(len(items)) / dataset.meta.fps, atol=1e-4, err_msg=f"{ref} timestamps")
        frames = {key: np.stack([np.asarray(item[key]) for item in items]) for key in keys}
        tasks = tuple(item["task"] for item in items)
        episodes.append(Episode(frames, tasks, dict(record.metadata), record.content_hash))
    return episodes


def assert_holds(store: Store, ref: str, expected: Expected) -> list[Episode]:
    """Check `ref` against the model; the episodes read back (with their new content hashes)."""
    version = store.resolve(ref)
    assert version.summary.fps == expected.fps
    got = read_back(store, ref)
    assert len(got) == len(expected.episodes), f"{ref}: {len(got)} episodes, expected {len(expected.episodes)}"
    for index, (have, want) in enumerate(zip(got, expected.episodes)):
        where = f"{ref} episode {index}"
        assert set(have.frames) == set(want.frames), where
        assert have.tasks == want.tasks, where
        for key, values in want.frames.items():
            assert np.array_equal(have.frames[key], values), f"{where} {key}"
        assert _comparable(have.metadata) == _comparable(want.metadata), where
        if want.content_hash is not None:
            assert have.content_hash == want.content_hash, f"{where}: an episode carried unchanged has a new hash"
    return got


def _key(episode: Episode) -> str:
    return f"{episode.content_hash} {sorted(_comparable(episode.metadata).items())}"


def interleaving(whole: list, parts: list[list]) -> list[int] | None:
    """For each item of `whole`, the part it went to, if the parts split `whole` keeping its order (items
    may repeat: a merge that keeps duplicates); None if they do not."""

    def walk(position: int, taken: tuple[int, ...]) -> list[int] | None:
        if position == len(whole):
            return [] if all(n == len(part) for n, part in zip(taken, parts)) else None
        for index, part in enumerate(parts):
            if taken[index] < len(part) and part[taken[index]] == whole[position]:
                rest = walk(position + 1, taken[:index] + (taken[index] + 1,) + taken[index + 1:])
                if rest is not None:
                    return [index, *rest]
        return None

    return walk(0, (0,) * len(parts))


def _comparable(metadata: dict) -> dict:
    return {key: as_ranges(value) if key in RANGE_FIELDS else value for key, value in metadata.items()}


class OperationChains(RuleBasedStateMachine):
    """The store under test and the model of every version it holds."""

    def __init__(self, sources: dict[str, Path], scratch: Path, assert_stats) -> None:
        super().__init__()
        self.sources = sources
        self.scratch = scratch
        self.assert_stats = assert_stats
        shutil.rmtree(scratch, ignore_errors=True)
        scratch.mkdir(parents=True)
        self.store = Store.open(scratch / "store")
        self.expected: dict[str, Expected] = {}
        self.made = 0

    versions = Bundle("versions")

    def teardown(self) -> None:
        self.store.close()
        shutil.rmtree(self.scratch, ignore_errors=True)

    def _name(self) -> str:
        self.made += 1
        return f"V{self.made}"

    def _made(self, ref: str, expected: Expected) -> str:
        got = assert_holds(self.store, ref, expected)
        self.assert_stats(self.store, ref, video_key="observation.images.wrist")
        # `datasets verify --stats` agrees: stats.json is the frames' (episodes carried from the sources keep
        # the per-episode statistics LeRobot wrote)
        assert audit_stats(self.store, self.store.resolve(ref)).deviations == []
        # changed episodes are known by their new content from here on (merge skips, split matches by it)
        previous = list(self.expected)[-1]  # each version diffed with the one made (or added) before it
        self.expected[ref] = replace(expected, episodes=[
            e if e.content_hash is not None else replace(e, content_hash=have.content_hash)
            for e, have in zip(expected.episodes, got)])
        self._diffed(previous, ref)
        return ref

    def _diffed(self, left: str, right: str) -> None:
        """`flywheel diff`: episodes in common, added and removed by content; schema; frames counted."""
        from collections import Counter

        from flywheel.algebra.diff import diff_versions

        a, b = self.expected[left], self.expected[right]
        report = diff_versions(self.store, left, right)
        common = Counter(e.content_hash for e in a.episodes) & Counter(e.content_hash for e in b.episodes)
        assert report.common == sum(common.values())
        assert len(report.added) == len(b.episodes) - report.common
        assert len(report.removed) == len(a.episodes) - report.common
        # the n-th copy of an episode on the left pairs with the n-th on the right; their metadata decides the rest
        waiting = {}
        for index, episode in enumerate(a.episodes):
            waiting.setdefault(episode.content_hash, []).append(index)
        changed = []
        for index, episode in enumerate(b.episodes):
            if waiting.get(episode.content_hash):
                before, after = _comparable(a.episodes[waiting[episode.content_hash].pop(0)].metadata), \
                    _comparable(episode.metadata)
                names = sorted(k for k in set(before) | set(after) if before.get(k, None) != after.get(k, None)
                               or type(before.get(k)) is not type(after.get(k)))
                if names:
                    changed.append((index, names))
        assert [(change.right, sorted(change.fields)) for change in report.changed] == changed, f"{left} -> {right}"
        removed = {f"feature {name} removed" for name in a.features - b.features}
        added = {change for change in report.schema if change.startswith("feature ") and " added " in change}
        assert {c for c in report.schema if c.endswith(" removed")} == removed
        assert {c.split()[1] for c in added} == set(b.features - a.features)
        assert any(c.startswith("fps ") for c in report.schema) == (a.fps != b.fps)
        frames = (sum(e.length for e in a.episodes), sum(e.length for e in b.episodes))
        for feature in ("observation.state", "index"):
            if feature in a.features | BOOKKEEPING and feature in b.features | BOOKKEEPING:
                assert report.stats[feature]["count"] == list(frames), f"{left} -> {right} {feature}"

    def _refused(self, operation, *, into: str) -> None:
        """The operation fails with the project's error and leaves no version named `into`."""
        before = len(self.store.catalog.versions())
        with pytest.raises(FlywheelError):
            operation()
        assert len(self.store.catalog.versions()) == before
        assert not [v for v in self.store.catalog.versions() if v.key.name == into]

    @initialize(target=versions)
    def add_sources(self):
        from hypothesis.stateful import multiple

        refs = []
        for name, path in self.sources.items():
            version = add_dataset(self.store, name, path).version
            ref = f"{name}@v{version.key.seq}"
            self.expected[ref] = Expected(version.summary.fps, read_back(self.store, ref))
            refs.append(ref)
        return multiple(*refs)

    @rule(target=versions, first=versions, second=versions, keep_duplicates=st.booleans(),
          shortest=st.none() | st.integers(0, 12), shared=st.booleans())
    def merge(self, first, second, keep_duplicates, shortest, shared):
        """A union; with `shared` (--shared-features), of the features both have, the others left out."""
        a, b = self.expected[first], self.expected[second]
        into = self._name()
        where = None if shortest is None else f"length >= {shortest}"

        def run():
            return merge_versions(self.store, [first, second], into=into, keep_duplicates=keep_duplicates, where=where,
                                  shared_features=shared)

        if a.fps != b.fps or (a.features != b.features and not shared):
            self._refused(run, into=into)
            return first
        if len(a.episodes) + len(b.episodes) > MOST_EPISODES:
            return first
        features = a.features & b.features
        candidates = [(side, e) for side in (a, b) for e in side.episodes if shortest is None or e.length >= shortest]
        kept, seen = [], set()
        for side, episode in candidates:  # duplicates by the inputs' own content
            if keep_duplicates or episode.content_hash not in seen:
                # an input seen with fewer features has its episodes rewritten: new content hashes
                kept.append(episode if side.features == features else Episode(
                    {k: v for k, v in episode.frames.items() if k in features}, episode.tasks, episode.metadata, None))
            seen.add(episode.content_hash)
        if not kept:
            self._refused(run, into=into)
            return first
        result = run()
        assert len(result.skipped) == len(candidates) - len(kept)
        if shared:
            assert {ref: set(left_out) for ref, left_out in result.dropped.items()} == {
                ref: side.features - features for ref, side in ((first, a), (second, b)) if side.features != features}
        return self._made(f"{into}@v1", Expected(a.fps, kept))

    @rule(target=versions, source=versions, shortest=st.integers(0, 12))
    def filter(self, source, shortest):
        model = self.expected[source]
        into = self._name()
        run = lambda: filter_version(self.store, source, where=f"length >= {shortest}", into=into)  # noqa: E731
        kept = [e for e in model.episodes if e.length >= shortest]
        if not kept:
            self._refused(run, into=into)
            return source
        run()
        return self._made(f"{into}@v1", replace(model, episodes=kept))

    @rule(target=versions, source=versions, data=st.data())
    def trim(self, source, data):
        model = self.expected[source]
        index = data.draw(st.integers(0, len(model.episodes) - 1), label="episode")
        length = model.episodes[index].length
        start = data.draw(st.integers(0, length), label="start")
        end = data.draw(st.integers(0, length + 1), label="end")
        into = self._name()
        run = lambda: trim_version(self.store, source, cuts={index: (start, end)}, into=into)  # noqa: E731
        if end <= start or end > length:
            self._refused(run, into=into)
            return source
        run()
        episodes = list(model.episodes)
        episodes[index] = episodes[index].sliced(slice(start, end))
        return self._made(f"{into}@v1", replace(model, episodes=episodes))

    @rule(target=versions, source=versions, step=st.sampled_from([2, 3]))
    def resample(self, source, step):
        model = self.expected[source]
        into = self._name()
        fps = model.fps / step
        run = lambda: resample_version(self.store, source, fps=fps, into=into)  # noqa: E731
        if fps != int(fps):
            self._refused(run, into=into)
            return source
        run()
        episodes = [e.sliced(slice(None, None, step)) for e in model.episodes]
        return self._made(f"{into}@v1", Expected(fps, episodes))

    @rule(target=versions, source=versions, feature=st.sampled_from(DROPPABLE))
    def select(self, source, feature):
        model = self.expected[source]
        into = self._name()
        run = lambda: select_features(self.store, source, drop=[feature], into=into)  # noqa: E731
        if feature not in model.features:
            self._refused(run, into=into)
            return source
        run()
        episodes = [Episode({k: v for k, v in e.frames.items() if k != feature}, e.tasks, e.metadata, None)
                    for e in model.episodes]
        return self._made(f"{into}@v1", replace(model, episodes=episodes))

    @rule(target=versions, source=versions, data=st.data())
    def select_keep(self, source, data):
        """`select --keep`: only the features named (one not there is refused)."""
        model = self.expected[source]
        keep = data.draw(st.lists(st.sampled_from(sorted(model.features | {"observation.nope"})), min_size=1,
                                  max_size=3, unique=True), label="keep")
        into = self._name()
        run = lambda: select_features(self.store, source, keep=keep, into=into)  # noqa: E731
        if not set(keep) <= model.features:
            self._refused(run, into=into)
            return source
        run()
        episodes = [Episode({k: v for k, v in e.frames.items() if k in keep}, e.tasks, e.metadata, None)
                    for e in model.episodes]
        return self._made(f"{into}@v1", replace(model, episodes=episodes))

    @rule(target=versions, source=versions, data=st.data(), value=st.sampled_from(["ok", "slipped", "dropped"]))
    def relabel(self, source, data, value):
        model = self.expected[source]
        index = data.draw(st.integers(0, len(model.episodes) - 1), label="episode")
        into = self._name()
        set_metadata(self.store, source, episodes=[index], values={"review": value}, into=into)
        episodes = list(model.episodes)
        episodes[index] = replace(episodes[index], metadata={**episodes[index].metadata, "review": value})
        return self._made(f"{into}@v1", replace(model, episodes=episodes))

    @rule(target=versions, source=versions, data=st.data(), field_name=st.sampled_from(RANGE_FIELDS),
          bare=st.booleans())
    def mark_ranges(self, source, data, field_name, bare):
        """Mark a failure context or a recovery, as a corrective session or a review does."""
        model = self.expected[source]
        index = data.draw(st.integers(0, len(model.episodes) - 1), label="episode")
        length = model.episodes[index].length
        if length < 2:
            return source
        bounds = sorted(data.draw(st.lists(st.integers(0, length), min_size=2, max_size=4, unique=True),
                                  label="bounds"))
        ranges = [bounds[i:i + 2] for i in range(0, len(bounds) - 1, 2)]
        value = ranges[0] if bare and len(ranges) == 1 else ranges
        into = self._name()
        set_metadata(self.store, source, episodes=[index], values={field_name: value}, into=into)
        episodes = list(model.episodes)
        episodes[index] = replace(episodes[index], metadata={**episodes[index].metadata, field_name: value})
        return self._made(f"{into}@v1", replace(model, episodes=episodes))

    @rule(target=versions, source=versions, field_name=st.sampled_from(RANGE_FIELDS))
    def trim_to_ranges(self, source, field_name):
        """`trim --to FIELD`: each episode holding the field cut to its span, the others whole."""
        model = self.expected[source]
        into = self._name()
        cuts = {i: (as_ranges(e.metadata[field_name])[0][0], as_ranges(e.metadata[field_name])[-1][1])
                for i, e in enumerate(model.episodes) if e.metadata.get(field_name) is not None}
        if not cuts:
            self._refused(lambda: range_cuts(self.store, source, field_name), into=into)
            return source
        assert range_cuts(self.store, source, field_name) == cuts
        trim_version(self.store, source, cuts=cuts, into=into)
        episodes = [e.sliced(slice(*cuts[i])) if i in cuts else e for i, e in enumerate(model.episodes)]
        return self._made(f"{into}@v1", replace(model, episodes=episodes))

    @rule(target=versions, source=versions, seed=st.integers(0, 3))
    def split(self, source, seed):
        model = self.expected[source]
        first, second = self._name(), self._name()
        if len(model.episodes) < 2:
            return source
        split_version(self.store, source, parts=[Part(first, 0.5), Part(second, 0.5)], seed=seed)
        # which episodes go where is the split's choice; together the parts hold each episode once, in order
        held = [read_back(self.store, f"{name}@v1") for name in (first, second)]
        chosen = interleaving([_key(e) for e in model.episodes], [[_key(e) for e in part] for part in held])
        assert chosen is not None, f"the parts of {source} are not its episodes, each once and in order"
        for part, name in enumerate((first, second)):
            self._made(f"{name}@v1", replace(model, episodes=[e for e, p in zip(model.episodes, chosen) if p == part]))
        return f"{first}@v1"

    @rule(target=versions, onto=versions, source=st.sampled_from(["A", "B"]), operator=st.sampled_from(["ann", "bo"]))
    def append(self, onto, source, operator):
        """What a collection session or an import into an existing name does: new episodes after the latest's."""
        model = self.expected[onto]
        origin = self.expected[f"{source}@v1"]
        name = onto.split("@")[0]
        latest = self.store.resolve(name)
        if f"{name}@v{latest.key.seq}" != onto or len(model.episodes) + len(origin.episodes) > MOST_EPISODES:
            return onto
        part_root = shutil.copytree(self.sources[source], self.scratch / f"part{self.made}")
        self.made += 1
        part = WrittenPart(part_root, [{"operator": operator} for _ in inspect_dataset(part_root).episodes], "a part")

        def run():
            with staging(self.store) as area:
                return commit_episodes(self.store, area, [part], latest=latest, into=name,
                                       lineage=Lineage(operation="collect"))

        if model.fps != origin.fps or model.features != origin.features:
            before = len(self.store.catalog.versions())
            with pytest.raises(FlywheelError):
                run()
            assert len(self.store.catalog.versions()) == before
            return onto
        result = run()
        # a part's metadata is its own (a session's or an import's), not a plain folder's defaults
        appended = [replace(e, metadata={"operator": operator}) for e in origin.episodes]
        return self._made(f"{name}@v{result.version.key.seq}", replace(model, episodes=model.episodes + appended))

    @invariant()
    def sources_stay_as_they_were(self):
        # a cheap check after every step; the full one (verify) runs on the last state
        for ref in list(self.expected)[:2]:
            assert self.store.resolve(ref).summary.episodes == len(self.expected[ref].episodes)


SOURCE_PAIRS = {
    # two small datasets of one schema, each in one data and one video file
    "one file each": lambda request: tuple(request.getfixturevalue(name) for name in ("sample_source", "other_source")),
    # episodes spread over several data and video files in several chunks: runs that split files
    "several files": lambda request: request.getfixturevalue("multi_file_sources"),
    # the camera as images in the data files (use_videos=False)
    "images": lambda request: request.getfixturevalue("image_sources"),
    # the rig's own recording (three H.264 cameras, taxel grids), as a session leaves it, twice
    "rig session": lambda request: (_rig_folder(request),) * 2,
}
EXAMPLES = {"one file each": 6, "several files": 2, "images": 2, "rig session": 1}


def _rig_folder(request) -> Path:
    store, report = request.getfixturevalue("rig_session")
    return store.path(report.commit.version)


@pytest.mark.parametrize("layout", list(SOURCE_PAIRS))
def test_chains_of_operations_hold_what_the_model_predicts(layout, request, tmp_path, assert_stats):
    """The same chains on every run (derandomised); CHAINS_EXAMPLES, CHAINS_STEPS and CHAINS_NO_SHRINK draw new
    ones and more of them, to explore further than a test run does."""
    first, second = SOURCE_PAIRS[layout](request)

    class Chains(OperationChains):
        def __init__(self):
            super().__init__({"A": first, "B": second}, tmp_path / "chain", assert_stats)

        def teardown(self):
            report = verify(self.store)
            assert report.ok, report.problems
            super().teardown()

    phases = [Phase.explicit, Phase.generate] if os.environ.get("CHAINS_NO_SHRINK") else list(Phase)
    exploring = "CHAINS_EXAMPLES" in os.environ
    run_state_machine_as_test(Chains, settings=settings(
        max_examples=int(os.environ.get("CHAINS_EXAMPLES", EXAMPLES[layout])), phases=phases, derandomize=not exploring,
        stateful_step_count=int(os.environ.get("CHAINS_STEPS", 5)), deadline=None,
        suppress_health_check=[HealthCheck.too_slow]))
