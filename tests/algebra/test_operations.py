"""Every dataset operation: content, lineage, statistics from scratch, pixel-identical video, errors."""

import json
import os
from dataclasses import replace

import numpy as np
import pytest
import torch

from flywheel.algebra.diff import diff_versions
from flywheel.algebra.episodes import list_episodes, set_metadata
from flywheel.algebra.filter import filter_version
from flywheel.algebra.merge import merge_versions
from flywheel.algebra.resample import resample_version
from flywheel.algebra.split import Part, split_version
from flywheel.algebra.trim import range_cuts, trim_version
from flywheel.errors import ConflictError, InvalidDatasetError, NotFoundError, UsageError
from flywheel.store.verify import verify

VIDEO_KEY = "observation.images.wrist"
COMPARED = ("observation.state", "action", "observation.effort", "observation.tactile.force", "intervention",
            VIDEO_KEY, "task")


def load(store, ref):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/x", root=store.path(store.resolve(ref)), video_backend="pyav")


def episode(dataset, index, frames=None):
    row = dataset.meta.episodes[index]
    start, length = row["dataset_from_index"], row["length"]
    picked = range(length) if frames is None else range(*frames)
    return [dataset[start + i] for i in picked]


def assert_same_frames(got, expected):
    assert len(got) == len(expected)
    for a, b in zip(got, expected):
        for key in COMPARED:
            if isinstance(b[key], torch.Tensor):
                assert torch.equal(a[key], b[key]), key
            else:
                assert a[key] == b[key], key


def assert_video_stats_from_scratch(store, ref, index):
    """A changed episode's video statistics equal LeRobot's sampling of its decoded frames (squared in float64,
    where LeRobot 0.4.4 squares uint8 and loses the std: see flywheel.algebra.stats.sampled_video_stats)."""
    from lerobot.datasets.compute_stats import auto_downsample_height_width, get_feature_stats, sample_indices

    from flywheel.tables import read_parquet

    frames = np.stack([(f[VIDEO_KEY].numpy() * 255).round().astype(np.uint8) for f in episode(load(store, ref), index)])
    sampled = np.stack([auto_downsample_height_width(frames[i]) for i in sample_indices(len(frames))])
    expected = get_feature_stats(sampled.astype(np.float64), axis=(0, 2, 3), keepdims=True)
    row = read_parquet(store.path(store.resolve(ref)) / "meta/episodes/chunk-000/file-000.parquet").iloc[index]
    for stat in ("mean", "std", "min", "max"):
        np.testing.assert_allclose(np.asarray(row[f"stats/{VIDEO_KEY}/{stat}"], dtype=float).reshape(-1),
                                   (expected[stat] / 255.0).reshape(-1), rtol=1e-4, atol=1e-4)


def test_merge_unions_renumbers_and_shares_video_bytes(assert_stats, algebra_store):
    store = algebra_store
    merged = merge_versions(store, ["D_a", "D_b"], into="D_ab", message="union")
    version = merged.commit.version
    assert (version.summary.episodes, version.summary.frames) == (5, 44)
    assert [p.key for p in version.parents] == [store.resolve("D_a").key, store.resolve("D_b").key]
    assert version.lineage.operation == "merge" and version.lineage.params["sources"] == ["D_a@v1", "D_b@v1"]
    out, a, b = load(store, "D_ab"), load(store, "D_a"), load(store, "D_b")
    for index, (src, src_index) in enumerate([(a, 0), (a, 1), (b, 0), (b, 1), (b, 2)]):
        assert_same_frames(episode(out, index), episode(src, src_index))
    assert [int(out[i]["index"]) for i in range(len(out))] == list(range(44))
    for name in ("D_a", "D_b"):
        source_video = store.path(store.resolve(name)) / f"videos/{VIDEO_KEY}/chunk-000/file-000.mp4"
        inodes = {os.stat(p).st_ino for p in (store.path(version) / "videos" / VIDEO_KEY).rglob("*.mp4")}
        assert os.stat(source_video).st_ino in inodes  # linked, not copied
    assert_stats(store, "D_ab")
    assert verify(store).ok


def test_merge_links_the_data_file_that_comes_out_as_stored(algebra_store):
    """The first input's rows keep their episode and frame indices, so its data file is linked; the second's are
    renumbered into a new file. Every parquet file of the result reads with plain pandas, as LeRobot's tools do."""
    import pandas as pd

    store = algebra_store

    def data_file(ref):
        return store.path(store.resolve(ref)) / "data/chunk-000/file-000.parquet"

    for first, second in (("D_a", "D_b"), ("D_b", "D_a")):
        merged = merge_versions(store, [first, second], into=f"M_{first}")
        files = sorted((store.path(merged.commit.version) / "data").rglob("*.parquet"))
        assert len(files) == 2
        assert os.stat(files[0]).st_ino == os.stat(data_file(first)).st_ino
        assert os.stat(files[1]).st_ino != os.stat(data_file(second)).st_ino
        assert pd.read_parquet(files[1])["episode_index"].min() == \
            store.resolve(first).summary.episodes
        for path in store.path(merged.commit.version).rglob("*.parquet"):
            pd.read_parquet(path)
    assert verify(store).ok


def test_merge_writes_the_renumbered_inputs_rows_into_shared_files(assert_stats, algebra_store):
    """Rows that are rewritten anyway fill files as LeRobot fills them (a merge of a month of small versions
    was one data file per input); the first input's file is still linked."""
    import pandas as pd

    store = algebra_store
    merged = merge_versions(store, ["D_a", "D_b", "D_a"], into="M_three", keep_duplicates=True)
    root = store.path(merged.commit.version)
    files = sorted((root / "data").rglob("*.parquet"))
    assert [f.name for f in files] == ["file-000.parquet", "file-001.parquet"]
    first = store.path(store.resolve("D_a")) / "data/chunk-000/file-000.parquet"
    assert os.stat(files[0]).st_ino == os.stat(first).st_ino
    joined = pd.read_parquet(files[1])
    assert joined["episode_index"].tolist() == [2] * 8 + [3] * 8 + [4] * 8 + [5] * 10 + [6] * 10
    assert joined["index"].tolist() == list(range(20, 20 + 44))
    episodes = store.catalog.episodes(merged.commit.version.key)
    sources = [*store.catalog.episodes(store.resolve("D_a").key), *store.catalog.episodes(store.resolve("D_b").key)]
    order = [0, 1, 2, 3, 4, 0, 1]
    assert [e.content_hash for e in episodes] == [sources[i].content_hash for i in order]
    assert verify(store, ["M_three"]).ok
    assert_stats(store, "M_three")


def test_merge_keeps_identical_episodes_once_unless_asked(algebra_store):
    merged = merge_versions(algebra_store, ["D_a", "D_b", "D_a"], into="D_dup")
    assert merged.commit.version.summary.episodes == 5
    assert [(v, e) for v, e, _ in merged.skipped] == [("D_a@v1", 0), ("D_a@v1", 1)]
    kept = merge_versions(algebra_store, ["D_a", "D_a"], into="D_twice", keep_duplicates=True)
    assert kept.commit.version.summary.episodes == 4 and not kept.skipped


def test_merge_refuses_incompatible_inputs_naming_the_difference(algebra_store, tmp_path):
    from flywheel.samples import SampleSpec, create_sample_dataset, quiet_native_stderr
    from flywheel.store.add import add_dataset

    with quiet_native_stderr():
        other_fps = create_sample_dataset(tmp_path / "fps15", SampleSpec(episodes=1, frames_per_episode=5, fps=15))
        bigger = create_sample_dataset(tmp_path / "big", SampleSpec(episodes=1, frames_per_episode=5, image_size=48))
    add_dataset(algebra_store, "D_15", other_fps)
    add_dataset(algebra_store, "D_48", bigger)
    with pytest.raises(ConflictError, match="fps 30 vs 15"):
        merge_versions(algebra_store, ["D_a", "D_15"], into="D_bad")
    with pytest.raises(ConflictError, match=r"feature 'observation.images.wrist' has shape \(32, 32, 3\) vs \(48, 48, 3\); "
                                            r"leave it out first \(`flywheel select D_48@v1 --drop "
                                            r"observation.images.wrist --into NAME`\)$"):
        merge_versions(algebra_store, ["D_a", "D_48"], into="D_bad")
    assert "D_bad" not in algebra_store.catalog.names()


@pytest.mark.parametrize("key", ["bad key", "2nd_review", "in", "reviewer:"])
def test_a_metadata_field_where_cannot_name_is_refused(algebra_store, key):
    with pytest.raises(UsageError, match=f"^'{key}': a metadata field is named with letters"):
        set_metadata(algebra_store, "D_b", episodes=[0], values={key: 1})
    assert len(algebra_store.catalog.versions("D_b")) == 1


def test_metadata_is_set_on_the_episodes_an_expression_keeps(algebra_store):
    set_metadata(algebra_store, "D_b", episodes=[0, 2], values={"operator": "bob"})
    result = set_metadata(algebra_store, "D_b", where="operator == 'bob'", values={"reviewed": True})
    assert [e.metadata.get("reviewed") for e in list_episodes(algebra_store, str(result.version.key))] == [True, None, True]
    assert result.version.lineage.params["where"] == "operator == 'bob'"
    assert result.version.lineage.params["episodes"] == [0, 2]
    for wrong, message in ((dict(where="operator == 'carol'"), "matches no episode of D_b@v2; nothing was created"),
                           (dict(where="true", episodes=[1]), "--episode N .* or --where EXPR, not both"),
                           ({}, "--episode N .* or --where EXPR")):
        with pytest.raises(UsageError, match=message):
            set_metadata(algebra_store, "D_b@v2", values={"reviewed": False}, **wrong)
    assert len(algebra_store.catalog.versions("D_b")) == 3


def test_unset_removes_a_free_form_field_and_refuses_what_it_cannot_remove(algebra_store):
    before = {e.index: e.metadata for e in list_episodes(algebra_store, "D_b")}
    set_metadata(algebra_store, "D_b", where="true", values={"reviwer": "alice", "note": "x"})
    result = set_metadata(algebra_store, "D_b", episodes=[0, 1], values={}, unset=["reviwer"])
    after = {e.index: e.metadata for e in list_episodes(algebra_store, str(result.version.key))}
    assert after[0] == after[1] == {**before[0], "note": "x"} and after[2]["reviwer"] == "alice"
    assert result.version.lineage.params["unset"] == ["reviwer"]
    again = set_metadata(algebra_store, "D_b", episodes=[2], values={}, unset=["reviwer", "note"])
    assert {e.index: e.metadata for e in list_episodes(algebra_store, str(again.version.key))}[2] == before[2]
    assert "reviwer" not in {f for e in list_episodes(algebra_store, str(again.version.key)) for f in e.metadata}
    versions = len(algebra_store.catalog.versions("D_b"))
    for unset, values, message in ((["reviwer"], {}, r"^reviwer: no chosen episode has it; their free-form fields: "
                                                     r"note$"),
                                   (["success"], {}, r"success: a standard field .* success=unknown` clears it"),
                                   (["operator"], {}, r"operator=null` clears it"),
                                   (["length"], {}, "computed from the data"),
                                   (["note"], {"note": "y"}, "'note' is both set and unset"),
                                   ([], {}, "at least one key=value")):
        with pytest.raises(UsageError, match=message):
            set_metadata(algebra_store, "D_b@v3", episodes=[0], values=values, unset=unset)
    assert len(algebra_store.catalog.versions("D_b")) == versions


def test_filter_drops_episodes_by_remuxing_video_pixel_identically(assert_stats, algebra_store):
    store = algebra_store
    set_metadata(store, "D_b", episodes=[0, 2], values={"success": True, "operator": "alice"})
    result = filter_version(store, "D_b", where="success == true and operator == 'alice'", into="D_ok")
    assert result.version.summary.episodes == 2
    out, b = load(store, "D_ok"), load(store, "D_b")
    assert_same_frames(episode(out, 0), episode(b, 0))
    assert_same_frames(episode(out, 1), episode(b, 2))
    assert [e.metadata["operator"] for e in list_episodes(store, "D_ok")] == ["alice", "alice"]
    assert_stats(store, "D_ok")


def test_filter_true_is_the_identity_on_content(algebra_store):
    same = filter_version(algebra_store, "D_a", where="true", into="D_same").version
    original = algebra_store.catalog.episodes(algebra_store.resolve("D_a").key)
    assert [e.content_hash for e in algebra_store.catalog.episodes(same.key)] == [e.content_hash for e in original]
    assert_same_frames(episode(load(algebra_store, "D_same"), 1), episode(load(algebra_store, "D_a"), 1))


@pytest.mark.parametrize("where, error", [("length >", "expected"), ("colour == 'red'", "unknown field 'colour'"),
                                          ("length > 1000", "matches no episode")])
def test_bad_or_empty_filters_create_nothing(algebra_store, where, error):
    with pytest.raises(UsageError, match=error):
        filter_version(algebra_store, "D_a", where=where, into="D_none")
    assert "D_none" not in algebra_store.catalog.names()
    assert list(algebra_store.layout.staging.iterdir()) == []


def test_split_is_deterministic_and_merge_recovers_the_episodes(assert_stats, algebra_store):
    store = algebra_store
    merge_versions(store, ["D_a", "D_b"], into="D_all")
    first = split_version(store, "D_all", parts=[Part("D_train", 0.6), Part("D_val", 0.4)], seed=7)
    assert [r.version.summary.episodes for r in first] == [3, 2]
    again = split_version(store, "D_all", parts=[Part("D_train", 0.6), Part("D_val", 0.4)], seed=7)
    assert [r.created for r in again] == [False, False]  # same seed, same content: same versions
    hashes = lambda ref: sorted(e.content_hash for e in store.catalog.episodes(store.resolve(ref).key))
    assert sorted(hashes("D_train") + hashes("D_val")) == hashes("D_all")
    rejoined = merge_versions(store, ["D_train", "D_val"], into="D_rejoined").commit.version
    assert hashes(str(rejoined.key)) == hashes("D_all")
    assert_stats(store, "D_val")


def test_split_stratifies_and_refuses_bad_fractions(algebra_store):
    store = algebra_store
    merge_versions(store, ["D_a", "D_b"], into="D_all")
    set_metadata(store, "D_all", episodes=[0, 1], values={"object": "mug"})
    set_metadata(store, "D_all", episodes=[2, 3, 4], values={"object": "duck"})
    parts = split_version(store, "D_all", parts=[Part("D_s1", 0.5), Part("D_s2", 0.5)], seed=1, stratify="object")
    objects = [sorted(e.metadata["object"] for e in store.catalog.episodes(r.version.key)) for r in parts]
    assert all("mug" in found and "duck" in found for found in objects)
    with pytest.raises(UsageError, match="more than 1"):
        split_version(store, "D_all", parts=[Part("D_x", 0.7), Part("D_y", 0.7)])
    with pytest.raises(UsageError, match="--stratify: unknown field 'colour'; known fields: .*object"):
        split_version(store, "D_all", parts=[Part("D_x", 0.5)], stratify="colour")
    with pytest.raises(UsageError, match=r"unknown field 'objects' \(did you mean 'object'\?\)"):
        split_version(store, "D_all", parts=[Part("D_x", 0.5)], stratify="objects")


def test_trim_cuts_frames_pixel_identically_and_recomputes_stats(assert_stats, algebra_store):
    store = algebra_store
    result = trim_version(store, "D_b", cuts={1: (3, 7)}, into="D_trim")
    assert result.version.summary.frames == 8 + 4 + 8
    out, b = load(store, "D_trim"), load(store, "D_b")
    assert_same_frames(episode(out, 1), episode(b, 1, frames=(3, 7)))
    assert_same_frames(episode(out, 0), episode(b, 0))
    assert_same_frames(episode(out, 2), episode(b, 2))
    assert [int(f["frame_index"]) for f in episode(out, 1)] == [0, 1, 2, 3]
    assert_stats(store, "D_trim")
    assert_video_stats_from_scratch(store, "D_trim", 1)
    trimmed_hash = store.catalog.episodes(result.version.key)[1].content_hash
    assert trimmed_hash != store.catalog.episodes(store.resolve("D_b").key)[1].content_hash


@pytest.mark.parametrize("cut, error", [((5, 5), "leaves no frames"), ((0, 99), "past its end")])
def test_bad_frame_ranges_are_refused(algebra_store, cut, error):
    with pytest.raises(UsageError, match=error):
        trim_version(algebra_store, "D_b", cuts={0: cut}, into="D_t")


def test_resample_decimates_and_keeps_frames_at_the_same_times(assert_stats, algebra_store):
    store = algebra_store
    result = resample_version(store, "D_a", fps=15, into="D_15hz")
    assert result.version.summary.fps == 15 and result.version.summary.frames == 10
    out, a = load(store, "D_15hz"), load(store, "D_a")
    assert_same_frames(episode(out, 0), episode(a, 0)[::2])
    assert_stats(store, "D_15hz")
    for index in (0, 1):  # the video is shared, its statistics are those of the frames kept
        assert_video_stats_from_scratch(store, "D_15hz", index)
    with pytest.raises(UsageError, match="does not divide"):
        resample_version(store, "D_a", fps=7, into="D_7")
    with pytest.raises(UsageError, match="invents frames"):
        resample_version(store, "D_a", fps=60, into="D_60")


def test_an_episode_shorter_than_the_step_keeps_its_first_frame(assert_stats, algebra_store):
    store = algebra_store
    trim_version(store, "D_a", cuts={0: (3, 4), 1: (0, 5)}, into="D_short")  # 1 and 5 frames
    result = resample_version(store, "D_short", fps=10, into="D_10hz")  # every third frame
    assert [r.length for r in store.catalog.episodes(result.version.key)] == [1, 2]
    out, short = load(store, "D_10hz"), load(store, "D_short")
    assert_same_frames(episode(out, 0), episode(short, 0))
    assert_same_frames(episode(out, 1), episode(short, 1)[::3])
    assert_stats(store, "D_10hz")


def test_single_frame_episodes_merge_with_longer_ones(assert_stats, algebra_store, single_frame_source):
    from flywheel.store.add import add_dataset

    store = algebra_store
    add_dataset(store, "D_single", single_frame_source)
    for order in (["D_single", "D_a"], ["D_a", "D_single"]):  # carried first, and renumbered
        name = "D_" + "_".join(order)
        merge_versions(store, order, into=name)
        assert [r.length for r in store.catalog.episodes(store.resolve(name).key)] == sorted([1, 1, 10, 10],
                                                                                            reverse=order[0] == "D_a")
        assert_stats(store, name)


@pytest.mark.parametrize("cuts", [
    {0: (4, 23), 1: (27, 28), 2: (8, 12)},  # one-frame span; spans ending between keyframes
    {0: (15, 28), 1: (14, 30), 2: (20, 27)},
    {0: (28, 30), 1: (0, 1), 2: (13, 14)},
])
def test_video_with_b_frames_is_cut_pixel_identically(assert_stats, store, bframe_source, cuts):
    """Frames coded out of order: a span needs the packets its B-frames refer to, shown after it or not."""
    from flywheel.store.add import add_dataset

    add_dataset(store, "D_b", bframe_source)
    trim_version(store, "D_b", cuts=cuts, into="D_cut")
    filter_version(store, "D_b", where="episode_index != 1", into="D_kept")
    cut, kept, source = load(store, "D_cut"), load(store, "D_kept"), load(store, "D_b")
    for index, (start, end) in cuts.items():
        assert_same_frames(episode(cut, index), episode(source, index)[start:end])
    assert_same_frames(episode(kept, 1), episode(source, 2))
    assert_stats(store, "D_cut")


def test_video_with_open_gops_is_refused_rather_than_cut_wrongly(store, hevc_source):
    from flywheel.store.add import add_dataset

    add_dataset(store, "D_hevc", hevc_source)
    with pytest.raises(InvalidDatasetError, match=r"file-000.mp4: its keyframes open their GOPs .* re-encode its "
                                                  r"videos with closed GOPs"):
        trim_version(store, "D_hevc", cuts={0: (4, 23), 1: (27, 28)}, into="D_cut")
    assert store.catalog.latest("D_cut") is None
    whole = filter_version(store, "D_hevc", where="true", into="D_all").version  # files kept whole are linked
    assert whole.summary.episodes == 2


def test_trim_and_resample_move_frame_ranges_onto_the_frames_they_keep(algebra_store):
    store = algebra_store
    set_metadata(store, "D_a", episodes=[0, 1], values={"failure_frames": [2, 6], "recovery_frames": [[6, 8], [9, 10]]})
    trim_version(store, "D_a", cuts={0: (4, None), 1: (0, 2)}, into="D_cut")
    resample_version(store, "D_a", fps=15, into="D_half")
    cut, half = (store.catalog.episodes(store.resolve(name).key) for name in ("D_cut", "D_half"))
    assert (cut[0].metadata["failure_frames"], cut[0].metadata["recovery_frames"]) == ([0, 2], [[2, 4], [5, 6]])
    assert (cut[1].metadata["failure_frames"], cut[1].metadata["recovery_frames"]) == (None, None)
    assert (half[0].metadata["failure_frames"], half[0].metadata["recovery_frames"]) == ([1, 3], [[3, 4]])


def test_a_cut_episode_lists_only_the_tasks_of_the_frames_it_keeps(store, two_task_source, cli):
    from flywheel.store.add import add_dataset

    add_dataset(store, "D_two", two_task_source)
    assert [set(r.tasks) for r in store.catalog.episodes(store.resolve("D_two").key)] == [{"reach", "grasp"}] * 2
    trim_version(store, "D_two", cuts={0: (6, 10), 1: (0, 5)}, into="D_cut")
    trim_version(store, "D_two", cuts={0: (3, 8)}, into="D_both")
    resample_version(store, "D_two", fps=15, into="D_half")
    tasks = {name: [r.tasks for r in store.catalog.episodes(store.resolve(name).key)]
             for name in ("D_cut", "D_both", "D_half")}
    assert tasks["D_cut"] == [("grasp",), ("reach",)]
    assert tasks["D_half"] == [("reach", "grasp")] * 2  # in the order the kept frames first show them
    assert tasks["D_both"][0] == ("reach", "grasp") and set(tasks["D_both"][1]) == {"reach", "grasp"}
    frames = load(store, "D_cut")
    assert [frames[i]["task"] for i in (0, 3, 4, 8)] == ["grasp", "grasp", "reach", "reach"]  # as the rows say
    kept = filter_version(store, "D_cut", where="task == 'reach'", into="D_reach").version
    assert kept.summary.episodes == 1
    with pytest.raises(UsageError, match=r"D_two@v1 episode 0 has 2 tasks; --interpolate re-times episodes of one"):
        resample_version(store, "D_two", fps=20, interpolate=True, into="D_20")
    single = resample_version(store, "D_cut", fps=20, interpolate=True, into="D_20").version  # as that error advises
    assert [r.tasks for r in store.catalog.episodes(single.key)] == [("grasp",), ("reach",)]
    code, out, _ = cli("--store", str(store.root), "episodes", "D_both")
    assert code == 0 and out.splitlines()[1].endswith("reach | grasp")  # every task of an episode is listed
    code, out, _ = cli("--store", str(store.root), "episodes", "show", "D_cut", "--episode", "0")
    assert code == 0 and out.splitlines()[0].endswith("task 'grasp'")


def test_trim_to_a_frame_range_keeps_each_episodes_own_span(assert_stats, algebra_store):
    store = algebra_store
    set_metadata(store, "D_a", episodes=[0], values={"failure_frames": [0, 4], "recovery_frames": [4, 9]})
    set_metadata(store, "D_a", episodes=[1], values={"recovery_frames": [[1, 3], [5, 8]]})
    cuts = range_cuts(store, "D_a", "recovery_frames")
    assert cuts == {0: (4, 9), 1: (1, 8)}  # a list of ranges keeps the span from the first to the last
    trim_version(store, "D_a", cuts=cuts, into="D_rec")
    records = store.catalog.episodes(store.resolve("D_rec").key)
    assert [r.length for r in records] == [5, 7]
    assert (records[0].metadata["failure_frames"], records[0].metadata["recovery_frames"]) == (None, [0, 5])
    assert records[1].metadata["recovery_frames"] == [[0, 2], [4, 7]]
    assert_stats(store, "D_rec")
    assert range_cuts(store, "D_a", "failure_frames") == {0: (0, 4)}  # episode 1 has none: kept whole
    with pytest.raises(UsageError, match="no episode of D_rec has failure_frames"):
        range_cuts(store, "D_rec", "failure_frames")


def test_diff_reports_episodes_schema_and_stats(algebra_store):
    store = algebra_store
    merge_versions(store, ["D_a", "D_b"], into="D_ab")
    report = diff_versions(store, "D_a", "D_ab")
    assert (report.common, report.added, report.removed) == (2, [2, 3, 4], [])
    assert report.schema == []
    assert report.stats["observation.state"]["count"] == [20, 44]
    assert report.stats["observation.images.wrist"]["sampled"] and "sampled" not in report.stats["observation.state"]
    left, right = (json.loads((store.path(store.resolve(r)) / "meta" / "stats.json").read_text())["observation.state"]
                   for r in ("D_a", "D_ab"))
    moved = report.stats["observation.state"]["mean"]  # the element that moved most, named as info.json names it
    names = json.loads((store.path(store.resolve("D_a")) / "meta" / "info.json").read_text())[
        "features"]["observation.state"]["names"]
    at = int(np.argmax(np.abs(np.subtract(right["mean"], left["mean"]))))
    assert (moved["element"], moved["left"], moved["right"]) == (names[at], left["mean"][at], right["mean"][at])
    assert moved["in_left_std"] == pytest.approx((right["mean"][at] - left["mean"][at]) / left["std"][at])
    back = diff_versions(store, "D_ab", "D_b")
    assert back.removed == [0, 1] and back.added == []
    same = diff_versions(store, "D_a", "D_a").stats["observation.state"]
    assert all(same[stat]["max_abs_delta"] == 0.0 for stat in ("mean", "std", "min", "max"))


def test_diff_tells_a_removed_field_from_one_set_to_null(algebra_store, cli):
    from flywheel.algebra.diff import EpisodeChange

    store = algebra_store
    set_metadata(store, "D_b", episodes=[1], values={"reviewer": "ana"})
    set_metadata(store, "D_b", episodes=[1], values={"reviewer": None})
    set_metadata(store, "D_b", episodes=[1], values={}, unset=["reviewer"])
    assert diff_versions(store, "D_b@v2", "D_b@v3").changed == [EpisodeChange(1, 1, {"reviewer": ["ana", None]})]
    assert diff_versions(store, "D_b@v3", "D_b@v4").changed == [
        EpisodeChange(1, 1, {"reviewer": [None, None]}, {"reviewer": "right"})]
    assert diff_versions(store, "D_b@v1", "D_b@v4").changed == []  # removed again: as it was
    code, out, _ = cli("--store", str(store.root), "diff", "D_b@v3", "D_b@v4")
    assert code == 0 and "    episode 1: reviewer null -> (absent)" in out
    code, out, _ = cli("--store", str(store.root), "diff", "D_b@v3", "D_b@v4", "--json")
    assert json.loads(out)["changed"][0]["absent"] == {"reviewer": "right"}


def test_diff_names_the_metadata_each_common_episode_changed(algebra_store, cli):
    from flywheel.algebra.diff import EpisodeChange

    store = algebra_store
    set_metadata(store, "D_b", episodes=[0, 2], values={"success": True, "reviewer": "ana"})
    set_metadata(store, "D_b", episodes=[2], values={"success": False})
    report = diff_versions(store, "D_b@v1", "D_b")
    assert (report.common, report.added, report.removed) == (3, [], [])
    left_lacks_reviewer = {"reviewer": "left"}  # a standard field (success) always exists: null is its unknown
    assert report.changed == [EpisodeChange(0, 0, {"reviewer": [None, "ana"], "success": [None, True]}, left_lacks_reviewer),
                              EpisodeChange(2, 2, {"reviewer": [None, "ana"], "success": [None, False]}, left_lacks_reviewer)]
    assert diff_versions(store, "D_b@v2", "D_b").changed == [EpisodeChange(2, 2, {"success": [True, False]})]
    alone = diff_versions(store, "D_b")  # one reference: what that version changed from the one before it
    assert (alone.left, alone.right, alone.changed) == ("D_b@v2", "D_b@v3", [EpisodeChange(2, 2, {"success": [True, False]})])
    with pytest.raises(NotFoundError, match=r"^D_b@v1 is the first version of D_b: nothing before it to compare with"):
        diff_versions(store, "D_b~2")
    # a merge moves episodes and keeps their metadata: nothing changed, the pairs follow the content
    merged = merge_versions(store, ["D_a", "D_b"], into="D_ab")
    assert merged.commit.version.summary.episodes == 5 and diff_versions(store, "D_b", "D_ab").changed == []
    assert diff_versions(store, "D_b@v1", "D_ab").changed[1] == EpisodeChange(
        2, 4, {"reviewer": [None, "ana"], "success": [None, False]}, {"reviewer": "left"})
    code, out, _ = cli("--store", str(store.root), "diff", "D_b@v1", "D_ab")
    assert code == 0 and "metadata changed in 2 episodes: reviewer (2), success (2)" in out
    assert '    episode 4 (episode 2 before): reviewer (absent) -> "ana"; success null -> false' in out
    code, out, _ = cli("--store", str(store.root), "diff", "D_b")
    assert code == 0 and out.startswith("D_b@v2 -> D_b@v3: 3 episodes in common, 0 added, 0 removed\n")


def test_episodes_of_several_versions_and_name_patterns_are_listed_together(algebra_store, cli):
    from flywheel.algebra.episodes import EpisodeGroup, FoundEpisode, find_episodes, group_episodes

    store = algebra_store
    set_metadata(store, "D_b", episodes=[1], values={"object": "mug", "reviewer": "ana"})
    listing = find_episodes(store, ["D_*"], where="reviewer == 'ana' or episode_index == 0", fields=["reviewer"])
    assert listing.versions == ["D_a@v1", "D_b@v2"] and listing.episodes == [FoundEpisode("D_a@v1", replace(list_episodes(store, "D_a")[0], metadata={"reviewer": None})),
                     FoundEpisode("D_b@v2", replace(list_episodes(store, "D_b")[0], metadata={"reviewer": None})),
                     FoundEpisode("D_b@v2", replace(list_episodes(store, "D_b")[1], metadata={"reviewer": "ana"}))]
    # a version named twice is listed once; another version of the same name is another version
    mugs = find_episodes(store, ["D_b", "D_b@v2", "D_b~1"], where="object")
    assert mugs.versions == ["D_b@v2", "D_b@v1"] and [(f.version, f.record.index) for f in mugs.episodes] == [("D_b@v2", 1)]
    assert [f.version for f in find_episodes(store, ["D_b", "D_b~1"]).episodes] == ["D_b@v2"] * 3 + ["D_b@v1"] * 3
    assert group_episodes(store, ["D_*"], by="object") == [EpisodeGroup(None, 4, 36, 0, 0, 4),
                                                          EpisodeGroup("mug", 1, 8, 0, 0, 1)]
    with pytest.raises(UsageError, match=r"'E_\*' matches no dataset name; the store has D_a, D_b"):
        find_episodes(store, ["E_*"])
    code, out, _ = cli("--store", str(store.root), "episodes", "D_*", "--fields", "object")
    assert code == 0 and out.splitlines()[0].split() == ["VERSION", "EPISODE", "OBJECT"]
    assert out.splitlines()[4].split() == ["D_b@v2", "1", "mug"] and len(out.splitlines()) == 6
    code, out, _ = cli("--store", str(store.root), "episodes", "D_a", "D_b", "--where", "object == 'cup'")
    assert code == 0 and out.strip() == "no episode of D_a@v1, D_b@v2 matches --where \"object == 'cup'\""
    code, out, _ = cli("--store", str(store.root), "episodes", "D_a", "--json")
    assert [row["version"] for row in json.loads(out)] == ["D_a@v1", "D_a@v1"]


def test_episodes_are_sorted_by_a_field_and_cut_to_a_count(algebra_store, cli):
    from flywheel.algebra.episodes import find_episodes

    store = algebra_store
    set_metadata(store, "D_b", episodes=[0], values={"score": 0.5, "note": "b"})
    set_metadata(store, "D_b", episodes=[1], values={"score": 2, "note": "a"})
    set_metadata(store, "D_b", episodes=[2], values={"score": "n/a"})

    def order(**options):
        return [(f.version, f.record.index) for f in find_episodes(store, ["D_a", "D_b"], **options).episodes]

    # lengths 10, 10 (D_a) and 8, 8, 8 (D_b): ties keep the listing's order, both ways
    assert order(sort="length") == [("D_b@v4", 0), ("D_b@v4", 1), ("D_b@v4", 2), ("D_a@v1", 0), ("D_a@v1", 1)]
    assert order(sort="length", descending=True, limit=3) == [("D_a@v1", 0), ("D_a@v1", 1), ("D_b@v4", 0)]
    # numbers before text; episodes without the field last, also when descending
    assert order(sort="score") == [("D_b@v4", 0), ("D_b@v4", 1), ("D_b@v4", 2), ("D_a@v1", 0), ("D_a@v1", 1)]
    assert order(sort="score", descending=True) == [("D_b@v4", 2), ("D_b@v4", 1), ("D_b@v4", 0), ("D_a@v1", 0),
                                                    ("D_a@v1", 1)]
    assert order(sort="note", limit=1) == [("D_b@v4", 1)]
    with pytest.raises(UsageError, match=r"--sort 'scor': unknown field 'scor' \(did you mean 'score'\?\)"):
        order(sort="scor")
    with pytest.raises(UsageError, match=r"--limit 0: give a count of 1 or more"):
        order(limit=0)
    code, out, _ = cli("--store", str(store.root), "episodes", "D_b", "--sort", "score", "--reverse", "--limit", "2",
                       "--fields", "score")
    assert code == 0 and [line.split() for line in out.splitlines()] == [["EPISODE", "SCORE"], ["2", "n/a"], ["1", "2"]]
    code, _, err = cli("--store", str(store.root), "episodes", "D_b", "--by", "note", "--limit", "1")
    assert code == 2 and "with --by the values come most frequent first" in err


def test_episodes_are_listed_with_chosen_fields_and_counted_by_a_field(algebra_store):
    from flywheel.algebra.episodes import EpisodeGroup, group_episodes

    store = algebra_store
    set_metadata(store, "D_b", episodes=[0, 1], values={"object": "mug", "success": True})
    set_metadata(store, "D_b", episodes=[2], values={"object": "cup", "success": False, "reviewer": "ana"})
    assert group_episodes(store, ["D_b"], by="object") == [EpisodeGroup("mug", 2, 16, 2, 0, 0),
                                                         EpisodeGroup("cup", 1, 8, 0, 1, 0)]
    assert group_episodes(store, ["D_b@v1"], by="success") == [EpisodeGroup(None, 3, 24, 0, 0, 3)]
    assert group_episodes(store, ["D_b"], by="reviewer", where="object == 'mug'") == [EpisodeGroup(None, 2, 16, 2, 0, 0)]
    assert group_episodes(store, ["D_b"], by="length") == [EpisodeGroup(8, 3, 24, 2, 1, 0)]
    chosen = list_episodes(store, "D_b", fields=["object", "length"], where="success")
    assert [(e.index, e.length, e.metadata) for e in chosen] == [(0, 8, {"object": "mug"}), (1, 8, {"object": "mug"})]
    with pytest.raises(UsageError, match=r"--fields 'object,weight': unknown field 'weight'; known fields: .*reviewer"):
        list_episodes(store, "D_b", fields=["object", "weight"])
    with pytest.raises(UsageError, match=r"--by 'weight': unknown field"):
        group_episodes(store, ["D_b"], by="weight")


def test_episode_metadata_edits_make_a_new_version_sharing_every_other_file(algebra_store):
    store = algebra_store
    before = store.resolve("D_a")
    after = set_metadata(store, "D_a", episodes=[1], values={"success": False, "reviewer": "bob"}).version
    assert after.key.seq == 2 and [p.key for p in after.parents] == [before.key]
    records = store.catalog.episodes(after.key)
    assert records[1].metadata == {"source": "external", "success": False, "reviewer": "bob"}
    assert records[0].metadata == {"source": "external", "success": None}
    assert [e.index for e in list_episodes(store, "D_a", where="reviewer == 'bob'")] == [1]
    same = os.stat(store.path(before) / "data/chunk-000/file-000.parquet").st_ino
    assert os.stat(store.path(after) / "data/chunk-000/file-000.parquet").st_ino == same
    exported_meta = (store.path(after) / "meta" / "episode_metadata.jsonl").read_text()
    assert '"reviewer": "bob"' in exported_meta
    # metadata survives later operations
    kept = filter_version(store, "D_a", where="success == false", into="D_failed").version
    assert store.catalog.episodes(kept.key)[0].metadata["reviewer"] == "bob"


@pytest.mark.parametrize("values, error", [
    ({"success": "maybe"}, "use success=true, success=false or success=unknown"),
    ({"seed": "abc"}, "the scene seed is an integer"),
    ({"operator": 3}, "operator is text"),
    ({"failure_frames": [10, 5]}, r"0 <= START < END <= \d+"),
    ({"recovery_frames": [[0, 5], [4, 10_000]]}, "within the episode's"),
])
def test_standard_metadata_of_the_wrong_kind_is_refused(algebra_store, values, error):
    with pytest.raises(UsageError, match=error):
        set_metadata(algebra_store, "D_a", episodes=[0], values=values)
    assert algebra_store.resolve("D_a").key.seq == 1


def test_standard_metadata_takes_its_own_forms(algebra_store):
    values = {"success": "unknown", "seed": 7, "failure_frames": [0, 3], "recovery_frames": [[3, 5], [6, 8]]}
    version = set_metadata(algebra_store, "D_a", episodes=[0], values=values).version
    assert algebra_store.catalog.episodes(version.key)[0].metadata == {
        "source": "external", "success": None, "seed": 7, "failure_frames": [0, 3], "recovery_frames": [[3, 5], [6, 8]]}


def test_every_merge_input_is_a_parent_even_when_all_its_episodes_are_duplicates(algebra_store, sample_source):
    from flywheel.store.add import add_dataset

    add_dataset(algebra_store, "D_a_again", sample_source)
    merged = merge_versions(algebra_store, ["D_a", "D_a_again"], into="D_once").commit.version
    assert merged.summary.episodes == 2
    assert [p.key.name for p in merged.parents] == ["D_a", "D_a_again"]


def test_trim_and_filter_keep_the_rigs_h264_frames_pixel_identical(assert_stats, rig_session, store):
    """The rig records H.264 (a keyframe every 2 frames): cuts at an odd frame are still stream copies."""
    from flywheel.rig.session import stored_video_codecs
    from flywheel.store.add import add_dataset

    rig_store, report = rig_session
    add_dataset(store, "D_rig", rig_store.path(report.commit.version))
    trim_version(store, "D_rig", cuts={0: (3, 40)}, into="D_rig_cut")
    filter_version(store, "D_rig", where="seed == 1", into="D_rig_one")
    source = load(store, "D_rig")
    assert_same_frames(episode(load(store, "D_rig_cut"), 0), episode(source, 0, frames=(3, 40)))
    assert_same_frames(episode(load(store, "D_rig_one"), 0), episode(source, 1))
    for name in ("D_rig_cut", "D_rig_one"):
        assert stored_video_codecs(store, store.resolve(name)) == {"h264"}
        assert_stats(store, name)
