"""`select`: a version with only some features; every episode, the kept frames and videos as they were."""

import json

import numpy as np
import pytest

from flywheel.algebra.merge import merge_versions
from flywheel.algebra.select import select_features
from flywheel.errors import ConflictError, UsageError
from flywheel.store.verify import verify

CAMERA = "observation.images.wrist"


def _load(store, ref):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/select", root=store.path(store.resolve(ref)), video_backend="pyav")


def test_dropping_the_camera_keeps_every_episode_and_the_numbers(algebra_store, assert_stats):
    store = algebra_store
    version = select_features(store, "D_a", drop=[CAMERA], into="D_a_blind").version
    assert CAMERA not in version.summary.features and version.summary.episodes == 2
    assert version.lineage.operation == "select" and version.lineage.params["drop"] == [CAMERA]
    root = store.path(version)
    assert not (root / "videos").exists()
    source, blind = _load(store, "D_a"), _load(store, "D_a_blind")
    assert len(blind) == len(source) and CAMERA not in blind[0]
    for index in (0, len(source) - 1):
        for key in ("observation.state", "action", "observation.tactile.force"):
            np.testing.assert_array_equal(blind[index][key].numpy(), source[index][key].numpy())
    assert_stats(store, "D_a_blind")
    assert verify(store).ok
    episodes = store.catalog.episodes(version.key)
    assert [e.metadata for e in episodes] == [e.metadata for e in store.catalog.episodes(store.resolve("D_a").key)]
    assert len({e.content_hash for e in episodes} | {e.content_hash for e in store.catalog.episodes(
        store.resolve("D_a").key)}) == 4  # other content: hashed anew


def test_keeping_features_shares_the_kept_video_and_makes_datasets_mergeable(algebra_store, assert_stats):
    store = algebra_store
    kept = select_features(store, "D_a", keep=["observation.state", "action", CAMERA], into="D_a_small").version
    assert set(kept.summary.features) - {"timestamp", "frame_index", "episode_index", "index", "task_index"} == {
        "observation.state", "action", CAMERA}
    files = {e.path: e.sha256 for e in store.catalog.files(kept.key)}
    source = {e.path: e.sha256 for e in store.catalog.files(store.resolve("D_a").key)}
    videos = [path for path in files if path.startswith("videos/")]
    assert videos and all(files[path] == source[path] for path in videos)  # linked, not re-encoded
    assert_stats(store, "D_a_small")
    stats = json.loads((store.path(kept) / "meta" / "stats.json").read_text())
    assert "observation.effort" not in stats and "observation.state" in stats
    with pytest.raises(ConflictError, match="cannot combine D_b@v1 and D_a_small@v1: feature '.*' is missing from D_a_sm"):
        merge_versions(store, ["D_b", "D_a_small"], into="D_mixed")
    select_features(store, "D_b", keep=["observation.state", "action", CAMERA], into="D_b_small")
    merged = merge_versions(store, ["D_a_small", "D_b_small"], into="D_small").commit.version
    assert merged.summary.episodes == 5
    assert_stats(store, "D_small")


def test_bad_choices_are_refused_naming_the_feature(algebra_store, cli):
    store = algebra_store
    with pytest.raises(UsageError, match=r"^D_a@v1 has no feature 'observation.nope'; its features are observation"):
        select_features(store, "D_a", drop=["observation.nope"], into="D_x")
    with pytest.raises(UsageError, match=r"'episode_index' is one of LeRobot's positional columns"):
        select_features(store, "D_a", keep=["episode_index"], into="D_x")
    with pytest.raises(UsageError, match=r"not both"):
        select_features(store, "D_a", keep=["action"], drop=[CAMERA], into="D_x")
    every = [f for f in store.resolve("D_a").summary.features
             if f not in ("timestamp", "frame_index", "episode_index", "index", "task_index")]
    with pytest.raises(UsageError, match=r"leaves D_a@v1 with no feature; nothing was created"):
        select_features(store, "D_a", drop=every, into="D_x")
    assert "D_x" not in store.catalog.names()
    code, out, err = cli("--store", str(store.root), "select", "D_a", "--drop", CAMERA, "--into", "D_cli")
    assert code == 0 and out.startswith("created D_cli@v1"), err
    code, _, err = cli("--store", str(store.root), "select", "D_a", "--drop", "nope", "--into", "D_cli2")
    assert code == 2 and err.count("\n") == 1 and "'nope'" in err


def test_an_imported_versions_source_stamps_keep_the_kept_features_columns(store, tmp_path):
    from flywheel.importers.mapping import load_mapping
    from flywheel.importers.run import import_recordings
    from flywheel.sample_recordings import sample_mapping, write_mcap
    from flywheel.tables import read_parquet

    (tmp_path / "map.toml").write_text(sample_mapping())
    import_recordings(store, [str(write_mcap(tmp_path / "scene.mcap"))], load_mapping(tmp_path / "map.toml"),
                      into="D_real")
    version = select_features(store, "D_real", keep=["observation.state"], into="D_state").version
    stamps = read_parquet(store.path(version) / "meta" / "source_stamps" / "chunk-000" / "file-000.parquet")
    assert list(stamps.columns) == ["index", "observation.state#0@/arm/joint_states",
                                    "observation.state#1@/hand/joint_states"]
    assert verify(store).ok


def test_cameras_stored_as_images_and_episodes_over_several_files(store, image_sources, multi_file_sources,
                                                                    assert_stats):
    from flywheel.store.add import add_dataset

    add_dataset(store, "D_img", image_sources[0])
    add_dataset(store, "D_big", multi_file_sources[0])
    for name in ("D_img", "D_big"):
        kept = select_features(store, name, drop=["observation.effort"], into=f"{name}_less").version
        assert "observation.effort" not in kept.summary.features and CAMERA in kept.summary.features
        assert kept.summary.episodes == store.resolve(name).summary.episodes
        assert_stats(store, f"{name}_less")
        source, less = _load(store, name), _load(store, f"{name}_less")
        for index in (0, len(source) // 2, len(source) - 1):
            np.testing.assert_array_equal(less[index][CAMERA].numpy(), source[index][CAMERA].numpy())
    assert verify(store).ok


def test_selecting_from_a_version_our_writing_summarised_rewrites_its_data_files(algebra_store, assert_stats):
    """A version carried whole links its data files unread; one seen with fewer features is not carried."""
    from flywheel.algebra.filter import filter_version
    from flywheel.algebra.summary_cache import load_summaries, summary_path

    store = algebra_store
    filtered = filter_version(store, "D_b", where="true", into="D_b_all").version
    assert summary_path(store, filtered).is_file()
    kept = select_features(store, "D_b_all", keep=["observation.state", CAMERA], into="D_b_state").version
    blind = _load(store, "D_b_state")
    assert set(blind[0]) >= {"observation.state", CAMERA} and "action" not in blind[0]
    assert len(blind) == filtered.summary.frames
    assert_stats(store, "D_b_state")
    assert load_summaries(store, kept, ["observation.state", "index"]) is not None


def test_merging_on_shared_features_is_selecting_them_then_merging(algebra_store, assert_stats):
    """`merge --shared-features` leaves out what some inputs lack, as `select` then `merge` would: same bytes."""
    store = algebra_store
    small = ["observation.state", "action", CAMERA]
    select_features(store, "D_a", keep=small, into="D_a_small")
    with pytest.raises(ConflictError, match=r"is missing from D_a_small@v1; --shared-features merges only the "
                                            r"features every input has$"):
        merge_versions(store, ["D_b", "D_a_small"], into="D_mixed")
    merged = merge_versions(store, ["D_b", "D_a_small"], into="D_mixed", shared_features=True)
    version = merged.commit.version
    left_out = sorted(set(store.resolve("D_b").summary.features) - set(version.summary.features))
    assert left_out and CAMERA not in left_out and "observation.effort" in left_out
    assert merged.dropped == {"D_b@v1": [f for f in store.resolve("D_b").summary.features if f in left_out]}
    assert version.lineage.params["dropped_features"] == merged.dropped and version.summary.episodes == 5
    assert [p.key for p in version.parents] == [store.resolve("D_b").key, store.resolve("D_a_small").key]
    assert_stats(store, "D_mixed")
    # the same dataset, byte for byte, as the two steps it stands for
    select_features(store, "D_b", keep=small, into="D_b_small")
    by_hand = merge_versions(store, ["D_b_small", "D_a_small"], into="D_by_hand").commit.version
    assert by_hand.id == version.id
    mixed, source = _load(store, "D_mixed"), _load(store, "D_b")
    for index in (0, len(source) - 1):
        for key in small:
            np.testing.assert_array_equal(mixed[index][key].numpy(), source[index][key].numpy())
    assert verify(store).ok


def test_shared_feature_merges_drop_duplicates_by_the_inputs_own_content(algebra_store):
    store = algebra_store
    select_features(store, "D_a", drop=[CAMERA], into="D_a_blind")
    again = merge_versions(store, ["D_a", "D_a_blind", "D_a"], into="D_again", shared_features=True)
    # D_a twice: identical episodes kept once; D_a_blind's equal D_a's only without the camera: both kept
    assert again.commit.version.summary.episodes == 4 and len(again.skipped) == 2
    assert again.dropped == {"D_a@v1": [CAMERA]}
    same = merge_versions(store, ["D_a", "D_b"], into="D_same", shared_features=True)
    assert same.dropped == {} and "dropped_features" in same.commit.version.lineage.params
    assert same.commit.version.summary.features == store.resolve("D_a").summary.features


def test_shared_features_do_not_hide_other_differences(algebra_store, cli):
    from flywheel.algebra.resample import resample_version

    store = algebra_store
    resample_version(store, "D_b", fps=15, into="D_b_15")
    select_features(store, "D_b_15", drop=[CAMERA], into="D_b_15_blind")
    resampling = r"fps 30 vs 15; resample D_a@v1 to 15 fps first \(`flywheel resample D_a@v1 --fps 15 --into NAME`\)$"
    with pytest.raises(ConflictError, match=resampling):  # not --shared-features: leaving features out would not help
        merge_versions(store, ["D_a", "D_b_15_blind"], into="D_x")
    with pytest.raises(ConflictError, match=resampling):
        merge_versions(store, ["D_a", "D_b_15_blind"], into="D_x", shared_features=True)
    select_features(store, "D_a", keep=["observation.state"], into="D_a_state")
    select_features(store, "D_b", keep=["action"], into="D_b_action")
    with pytest.raises(UsageError, match=r"^D_a_state@v1, D_b_action@v1 share no feature beyond LeRobot's positional"):
        merge_versions(store, ["D_a_state", "D_b_action"], into="D_x", shared_features=True)
    assert "D_x" not in store.catalog.names()
    select_features(store, "D_b", drop=[CAMERA], into="D_b_blind")
    code, out, err = cli("--store", str(store.root), "merge", "D_a", "D_b_blind", "--into", "D_cli")
    assert code != 0 and err.count("\n") == 1 and "--shared-features" in err
    code, out, err = cli("--store", str(store.root), "merge", "D_a", "D_b_blind", "--into", "D_cli",
                         "--shared-features")
    assert code == 0 and out.startswith("created D_cli@v1") and f"left out of D_a@v1: {CAMERA}" in out, err
