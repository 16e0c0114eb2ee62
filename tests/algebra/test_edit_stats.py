"""A metadata edit's statistics: its frames' own, whichever version it edits, without reading frames a summary
already stands for; the new version keeps the summaries for the next append or merge."""

from __future__ import annotations

import json
import os
import shutil

from flywheel.algebra.edit_stats import KeptStatistics, stats_origin
from flywheel.algebra.episodes import set_metadata
from flywheel.algebra.merge import merge_versions
from flywheel.algebra.summary_cache import load_summaries, summary_path
from flywheel.store.add import add_dataset

NUMERIC = ["observation.state", "observation.effort", "observation.tactile.force", "action", "intervention",
           "timestamp", "frame_index", "episode_index", "index", "task_index"]


def _stats(store, version) -> dict:
    return json.loads((store.path(version) / "meta" / "stats.json").read_text())


def _stats_inode(store, version) -> int:
    return os.stat(store.path(version) / "meta" / "stats.json").st_ino


def test_an_edit_of_an_added_folder_writes_its_frames_statistics_from_the_add_s_summary(
        store, sample_source, data_reads, stored_data_reads, assert_stats):
    added = add_dataset(store, "D", sample_source).version
    data_reads.clear()
    edited = set_metadata(store, "D", episodes=[0], values={"success": True}).version
    assert stored_data_reads(store, added, data_reads) == []
    assert_stats(store, "D@v2")  # LeRobot's own stats.json, linked before, averaged its episodes' quantiles
    before, after = _stats(store, added), _stats(store, edited)
    assert after["observation.state"]["q01"] != before["observation.state"]["q01"]
    assert after["observation.images.wrist"] == before["observation.images.wrist"]  # pooled per episode, as LeRobot
    assert stats_origin(store, edited) == edited
    assert load_summaries(store, edited, NUMERIC) is not None  # checked on every statistic now


def test_an_edit_of_an_added_folder_without_its_summary_reads_the_values(store, sample_source, data_reads,
                                                                       stored_data_reads, assert_stats):
    added = add_dataset(store, "D", sample_source).version
    shutil.rmtree(summary_path(store, added).parent)
    data_reads.clear()
    edited = set_metadata(store, "D", episodes=[1], values={"success": False}).version
    assert stored_data_reads(store, added, data_reads)
    assert_stats(store, "D@v2")
    assert load_summaries(store, edited, NUMERIC) is not None


def test_an_older_edit_that_linked_lerobot_s_statistics_is_traced_to_the_add(store, sample_source, monkeypatch,
                                                                              assert_stats):
    """Versions edited before edits wrote statistics share the added folder's stats.json; editing one again
    traces it to the add and writes the frames' own."""
    from flywheel.algebra import episodes

    added = add_dataset(store, "D", sample_source).version
    with monkeypatch.context() as older:  # what set_metadata did before: every file but the metadata linked
        older.setattr(episodes, "kept_statistics", lambda store, source: KeptStatistics(None))
        first = set_metadata(store, "D", episodes=[0], values={"review": "a"}).version
    assert _stats_inode(store, first) == _stats_inode(store, added)
    assert stats_origin(store, first) == added
    set_metadata(store, "D", episodes=[1], values={"review": "b"})
    assert_stats(store, "D@v3")


def test_an_edit_of_a_version_our_writing_made_links_its_statistics_and_keeps_its_summary(
        algebra_store, data_reads, stored_data_reads, assert_stats):
    store = algebra_store
    merged = merge_versions(store, ["D_a", "D_b"], into="M").commit.version
    data_reads.clear()
    edited = set_metadata(store, "M", episodes=[2], values={"success": True}).version
    assert stored_data_reads(store, merged, data_reads) == []
    assert _stats_inode(store, edited) == _stats_inode(store, merged)
    assert stats_origin(store, edited) == merged
    assert load_summaries(store, edited, NUMERIC) is not None
    again = set_metadata(store, "M", episodes=[0], values={"success": False}).version
    assert _stats_inode(store, again) == _stats_inode(store, merged)
    assert_stats(store, "M@v3")
