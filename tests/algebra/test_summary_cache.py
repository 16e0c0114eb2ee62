"""An append (or a merge, or an identity filter) carries the version it starts with unread: its data files are
linked and its frames enter the global statistics through the summaries its writing left in the cache."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from flywheel.algebra.append import WrittenPart, commit_episodes
from flywheel.algebra.summary_cache import load_summaries, save_summaries, summary_path
from flywheel.lerobot_format import inspect_dataset
from flywheel.store.records import Lineage
from flywheel.store.staging import staging

NUMERIC = ["observation.state", "observation.effort", "observation.tactile.force", "action", "intervention",
           "timestamp", "frame_index", "episode_index", "index", "task_index"]
POSITIONAL = ["timestamp", "frame_index", "episode_index", "index", "task_index"]


def _append(store, source, tmp_path, name: str):
    root = shutil.copytree(source, tmp_path / name)
    part = WrittenPart(root, [{"operator": name} for _ in inspect_dataset(root).episodes], name)
    with staging(store) as area:
        return commit_episodes(store, area, [part], latest=store.catalog.latest("D"), into="D",
                               lineage=Lineage(operation="collect")).version


def test_an_append_within_the_version_s_range_reads_none_of_its_data(store, sample_source, other_source, tmp_path,
                                                                     data_reads, stored_data_reads, assert_stats):
    first = _append(store, sample_source, tmp_path, "a")
    second = _append(store, other_source, tmp_path, "b")  # other values: the features out of range are read
    assert summary_path(store, first).is_file() and summary_path(store, second).is_file()
    data_reads.clear()
    third = _append(store, sample_source, tmp_path, "a2")  # a's frames again: within a ∪ b's range
    assert stored_data_reads(store, second, data_reads) == []
    assert third.summary.episodes == 7
    assert_stats(store, "D@v2")
    assert_stats(store, "D@v3")
    # linked as stored, so its frames are the version's (and LeRobot loads the whole)
    assert (store.path(third) / "data/chunk-000/file-000.parquet").samefile(store.path(second) / "data/chunk-000/file-000.parquet")
    assert load_summaries(store, third, NUMERIC) is not None


@pytest.mark.parametrize("longer_later", [False, True])
def test_an_append_outside_the_range_reads_the_version_s_values_of_those_features_only(
        store, sample_source, other_source, tmp_path, data_reads, stored_data_reads, assert_stats, longer_later):
    # a: 2 episodes of 10 frames, b: 3 of 8; appended after b, a's frame indices and times leave b's range
    earlier, later = (other_source, sample_source) if longer_later else (sample_source, other_source)
    first = _append(store, earlier, tmp_path, "first")
    data_reads.clear()
    _append(store, later, tmp_path, "later")
    read = [columns for _, columns in stored_data_reads(store, first, data_reads)]
    # the features out of range read together, once, and never the positions: the episode table gives them
    assert len(read) == 1 and read[0] and not set(read[0]) & set(POSITIONAL)
    assert_stats(store, "D@v2")


def test_a_summary_that_disagrees_with_stats_json_is_not_used(store, sample_source, tmp_path, data_reads,
                                                              stored_data_reads, assert_stats):
    first = _append(store, sample_source, tmp_path, "a")
    summaries = load_summaries(store, first, NUMERIC)
    state = summaries["observation.state"]
    summaries["observation.state"] = type(state)(**{**state.__dict__, "low": state.low - 1})
    save_summaries(store, first, summaries)
    assert load_summaries(store, first, NUMERIC) is None
    summary_path(store, first).write_bytes(b"not an npz")
    assert load_summaries(store, first, NUMERIC) is None
    data_reads.clear()
    _append(store, sample_source, tmp_path, "a2")
    assert stored_data_reads(store, first, data_reads)  # read as before
    assert_stats(store, "D@v2")


def test_a_merge_and_an_identity_filter_carry_their_first_input(algebra_store, data_reads, stored_data_reads,
                                                                assert_stats):
    from flywheel.algebra.filter import filter_version
    from flywheel.algebra.merge import merge_versions

    store = algebra_store
    data_reads.clear()
    merged = merge_versions(store, ["D_a", "D_b"], into="D_ab").commit.version
    # D_a is carried through its add's summary: only the columns D_b's values take out of its range are read
    assert all(columns is not None for _, columns in stored_data_reads(store, store.resolve("D_a"), data_reads))
    assert_stats(store, "D_ab")
    data_reads.clear()
    kept = filter_version(store, "D_ab", where="true", into="D_kept").version
    assert stored_data_reads(store, merged, data_reads) == []
    assert_stats(store, str(kept.key))
    data_reads.clear()
    # D_b's frames lie within D_ab's (D_kept links D_a's file, which a merge with D_a would read as D_a's)
    again = merge_versions(store, ["D_kept", "D_b"], into="D_again", keep_duplicates=True).commit.version
    assert stored_data_reads(store, kept, data_reads) == []
    assert_stats(store, str(again.key))
    assert again.summary.episodes == 8


def test_an_import_leaves_summaries_and_the_next_import_reads_none_of_the_version(store, tmp_path, data_reads,
                                                                                  stored_data_reads,
                                                                                  assert_stats):
    from flywheel import sample_recordings
    from flywheel.importers.mapping import load_mapping
    from flywheel.importers.run import import_recordings

    # the same scene stored in three orders: three files (three hashes), the same values
    recordings = [str(sample_recordings.write_mcap(tmp_path / f"{order}.mcap", stored_order=order))
                  for order in ("time", "reversed", "reversed-chunks")]
    mapping_path = tmp_path / "mapping.toml"
    mapping_path.write_text(sample_recordings.sample_mapping())
    mapping = load_mapping(mapping_path)
    first = import_recordings(store, recordings[:2], mapping, into="D_imp").commit.version
    numeric = [key for key, f in first.summary.features.items() if f.dtype not in ("video", "image", "string")]
    assert load_summaries(store, first, numeric) is not None
    data_reads.clear()
    appended = import_recordings(store, recordings[2:], mapping, into="D_imp").commit.version
    assert appended.summary.episodes == 3
    assert stored_data_reads(store, first, data_reads) == []
    assert_stats(store, "D_imp")


def test_gc_removes_the_summaries_of_a_removed_version(store, sample_source, other_source, tmp_path):
    from flywheel.store.remove import collect_garbage, remove_version

    first = _append(store, sample_source, tmp_path, "a")
    second = _append(store, other_source, tmp_path, "b")
    remove_version(store, "D@v2")
    assert collect_garbage(store).cache_entries == 1
    assert not summary_path(store, second).parent.exists() and summary_path(store, first).is_file()


def test_a_missing_data_file_of_the_version_is_named_as_before(store, sample_source, tmp_path):
    from flywheel.errors import FlywheelError

    version = _append(store, sample_source, tmp_path, "a")
    data = store.path(version) / "data" / "chunk-000" / "file-000.parquet"
    data.parent.chmod(0o755)
    data.unlink()
    with pytest.raises(FlywheelError, match="file-000.parquet: missing; .*flywheel datasets verify"):
        _append(store, sample_source, tmp_path, "a2")
    assert store.catalog.latest("D").key == version.key


def test_a_data_file_linked_as_the_operation_read_it_is_not_read_again_at_registration(algebra_store, data_reads,
                                                                                       stored_data_reads):
    """Without D_a's summary the merge reads its file, finds its rows as stored and links it; registration
    trusts that count rather than reading the file a second time."""
    from flywheel.algebra.merge import merge_versions

    store = algebra_store
    first = store.resolve("D_a")
    summary_path(store, first).unlink()
    data_reads.clear()
    merged = merge_versions(store, ["D_a", "D_b"], into="M").commit.version
    assert len(stored_data_reads(store, first, data_reads)) == 1
    assert merged.summary.episodes == 5


def test_an_added_folder_is_summarised_and_the_first_append_reads_none_of_it(store, sample_source, tmp_path,
                                                                             data_reads, stored_data_reads,
                                                                             assert_stats):
    import json

    from flywheel.store.add import add_dataset

    added = add_dataset(store, "D", sample_source).version
    stored = json.loads((store.path(added) / "meta" / "stats.json").read_text())
    summaries = load_summaries(store, added, NUMERIC)
    found = summaries["observation.state"].statistics()
    # LeRobot's stats.json averages its episodes' quantiles, so only min, max and count are checked
    assert not all(np.allclose(found[q], stored["observation.state"][q]) for q in ("q01", "q50", "q99"))
    data_reads.clear()
    _append(store, sample_source, tmp_path, "again")
    assert stored_data_reads(store, added, data_reads) == []
    assert_stats(store, "D@v2")


def test_an_added_folder_s_summary_that_disagrees_on_min_max_or_count_is_not_used(store, sample_source):
    from flywheel.store.add import add_dataset

    added = add_dataset(store, "D", sample_source).version
    summaries = load_summaries(store, added, NUMERIC)
    state = summaries["observation.state"]
    for change in ({"high": state.high + 1e-3}, {"frames": state.frames + 1, "rows": state.rows + 1}):
        save_summaries(store, added, {**summaries, "observation.state": type(state)(**{**state.__dict__, **change})})
        assert load_summaries(store, added, NUMERIC) is None


def test_a_folder_whose_rows_cannot_be_summarised_is_added_without_a_summary(store, sample_source, monkeypatch):
    from flywheel.algebra import summary_cache
    from flywheel.store.add import add_dataset

    def ragged(self, key, values):
        raise ValueError(f"{key}: ragged cells")

    monkeypatch.setattr(summary_cache.FrameValues, "add", ragged)
    added = add_dataset(store, "D", sample_source).version
    assert added.summary.episodes == 2 and not summary_path(store, added).exists()


def test_an_added_file_hashed_a_range_of_episodes_at_a_time_gives_the_same_summary(store, sample_source, tmp_path,
                                                                                   monkeypatch):
    from flywheel import lerobot_format
    from flywheel.store.add import add_dataset
    from flywheel.store.store import Store

    whole = load_summaries(store, add_dataset(store, "D", sample_source).version, NUMERIC)
    monkeypatch.setattr(lerobot_format, "HASH_READ_BYTES", 1)  # an episode per read
    with Store.open(tmp_path / "other") as other:
        other.progress = False
        ranged = load_summaries(other, add_dataset(other, "D", sample_source).version, NUMERIC)
    assert ranged is not None and ranged.keys() == whole.keys()
    for key, summary in whole.items():
        for stat, value in summary.statistics().items():
            np.testing.assert_array_equal(ranged[key].statistics()[stat], value, err_msg=f"{key} {stat}")


def test_summaries_keep_their_histograms_as_the_non_empty_bins_and_read_the_whole_form_too(store, sample_source):
    from flywheel.store.add import add_dataset

    added = add_dataset(store, "D", sample_source).version
    summaries = load_summaries(store, added, NUMERIC)
    path = summary_path(store, added)
    with np.load(path) as arrays:
        stored = dict(arrays)
    assert int(stored["format"]) == 2 and not any(key.endswith(".histograms") for key in stored)
    dense_bytes = sum(summary.histograms.nbytes for summary in summaries.values())
    assert path.stat().st_size < dense_bytes / 4  # 20 frames fill few of 5 000 bins a channel
    # a format-1 file (histograms whole), as stores written before 2026-12-24 hold
    names = list(stored["names"])
    whole = {key: value for key, value in stored.items() if ".histograms." not in key}
    whole.update({f"{position}.histograms": summaries[name].histograms for position, name in enumerate(names)})
    whole["format"] = np.array(1)
    with open(path, "wb") as handle:
        np.savez(handle, **whole)
    again = load_summaries(store, added, NUMERIC)
    assert again is not None
    for name, summary in summaries.items():
        np.testing.assert_array_equal(again[name].histograms, summary.histograms)
        assert again[name].histograms.dtype == summary.histograms.dtype


def test_a_histogram_table_with_most_bins_filled_is_kept_whole():
    from flywheel.algebra.summary_cache import _dense, _sparse

    rng = np.random.default_rng(0)
    filled = rng.integers(1, 9, size=(3, 5000)).astype(np.float64)
    filled[0, :100] = 0
    assert list(_sparse(filled, prefix="0.histograms")) == ["0.histograms"]
    sparse = np.zeros((3, 5000))
    sparse[1, [4, 4000]] = (2.0, 7.0)
    kept = _sparse(sparse, prefix="0.histograms")
    assert sorted(kept) == ["0.histograms.at", "0.histograms.counts", "0.histograms.shape"]
    for table, stored in ((filled, _sparse(filled, prefix="0.histograms")), (sparse, kept)):
        np.testing.assert_array_equal(_dense(stored, "0.histograms"), table)


def test_a_pushed_version_takes_an_append_there_without_being_read(store, sample_source, tmp_path, data_reads,
                                                                   stored_data_reads, assert_stats):
    """A transfer carries the summaries: the rig machine that pulled a month of data appends to it unread."""
    from flywheel.store.add import add_dataset
    from flywheel.store.transfer import open_remote, transfer

    added = add_dataset(store, "D", sample_source).version
    with open_remote(tmp_path / "remote", create=True) as remote:
        transfer(store, remote, ["D"])
        there = remote.resolve("D")
        assert summary_path(remote, there).read_bytes() == summary_path(store, added).read_bytes()
        assert load_summaries(remote, there, NUMERIC) is not None
        data_reads.clear()
        _append(remote, sample_source, tmp_path, "at the rig")
        assert stored_data_reads(remote, there, data_reads) == []
        assert_stats(remote, "D@v2")
