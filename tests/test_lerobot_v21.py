"""LeRobot v2.1 folders: checked, converted to v3.0 by LeRobot's converter as `datasets add` takes them."""

import hashlib
import json
import os
import shutil

import numpy as np
import pytest

from flywheel.algebra.restat import restat_version
from flywheel.algebra.stats_check import quantiles_missing
from flywheel.errors import InvalidDatasetError
from flywheel.sample_legacy import legacy_frames, write_lines, write_v21_dataset
from flywheel.store.add import add_dataset
from flywheel.store.manifest import walk_files
from flywheel.tables import read_parquet

CAMERAS = ("observation.images.scene", "observation.images.wrist")
NUMERIC = ("observation.state", "observation.effort", "observation.tactile.force", "action", "intervention")
EPISODE_FILE = "data/chunk-000/episode_{:06d}.parquet"
VIDEO_FILE = "videos/chunk-000/{}/episode_{:06d}.mp4"


def _digests(root):
    return {relative: hashlib.sha256((root / relative).read_bytes()).hexdigest() for relative in walk_files(root)}


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/old", root=root, video_backend="pyav")


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.fixture
def v21_copy(v21_source, tmp_path):
    """A private, writable copy of `v21_source` that a test may damage."""
    return shutil.copytree(v21_source, tmp_path / "v21_copy")


def test_a_v21_folder_becomes_a_v30_version_of_the_same_frames_and_is_only_read(store, v21_source):
    before = _digests(v21_source)
    version = add_dataset(store, "D_old", v21_source).version
    assert _digests(v21_source) == before
    assert version.summary.codebase_version == "v3.0"
    assert (version.summary.episodes, version.summary.frames) == (3, 36)
    assert version.lineage.params == {"source": str(v21_source), "converted_from": "v2.1"}
    root = store.path(version)
    assert (root / "README.md").read_text() == "recorded with LeRobot 0.3\n"
    assert not (root / "meta/episodes.jsonl").exists() and not (root / EPISODE_FILE.format(0)).exists()
    assert list(store.layout.staging.iterdir()) == []  # the converter's temporary files went with the staging
    dataset = _load(root)
    assert sorted(dataset.meta.video_keys) == list(CAMERAS)
    for episode in range(3):
        rows = read_parquet(v21_source / EPISODE_FILE.format(episode))
        start = dataset.meta.episodes[episode]["dataset_from_index"]
        items = [dataset[start + offset] for offset in range(len(rows))]
        for key in NUMERIC:
            got = np.stack([item[key].numpy() for item in items]).reshape(len(rows), -1)
            expected = np.stack([np.asarray(cell, dtype=got.dtype).reshape(-1) for cell in rows[key]])
            np.testing.assert_array_equal(got, expected, err_msg=f"episode {episode} {key}")
        assert [int(item["episode_index"]) for item in items] == [episode] * len(rows)
        for camera in CAMERAS:
            got = np.stack([(item[camera].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for item in items])
            np.testing.assert_array_equal(got, legacy_frames(v21_source, camera, episode),
                                          err_msg=f"episode {episode} {camera}")  # stream-copied, never re-encoded


def test_the_converted_statistics_lack_quantiles_until_restat_writes_the_frames_own(store, v21_source, assert_stats):
    version = add_dataset(store, "D_old", v21_source).version
    stored = json.loads((store.path(version) / "meta/stats.json").read_text())
    table = _load(store.path(version)).hf_dataset.with_format("numpy")
    for key in ("observation.state", "action"):  # LeRobot's aggregation of v2.1's per-episode moments is exact
        values = np.asarray(table[key], dtype=np.float64)
        np.testing.assert_allclose(stored[key]["mean"], values.mean(axis=0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(stored[key]["std"], values.std(axis=0), rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(stored[key]["max"], values.max(axis=0))
    assert quantiles_missing(store, version) == list(NUMERIC)
    restated = restat_version(store, "D_old", into="D_old").version
    assert quantiles_missing(store, restated) == []
    assert_stats(store, str(restated.key))


def test_add_says_it_converted_and_that_quantiles_are_missing(workspace, v21_source, cli):
    code, out, err = cli("datasets", "add", "D_old", str(v21_source))
    assert code == 0, err
    first, note = out.splitlines()[:2]
    assert "added D_old@v1" in first and "converted from LeRobot v2.1" in first and str(v21_source) in first
    assert "no quantiles for observation.state" in note and "flywheel restat D_old@v1 --into D_old" in note
    code, out, _ = cli("datasets", "add", "D_old", str(v21_source), "--json")
    assert code == 0 and json.loads(out)["new_version"] is False  # the same conversion is the same version


def test_add_of_a_repo_id_says_it_took_the_folder_from_lerobots_cache(workspace, v21_source, cli, monkeypatch):
    from lerobot.utils import constants

    home = workspace.parent / "lerobot_home"
    shutil.copytree(v21_source, home / "me" / "old")
    monkeypatch.setattr(constants, "HF_LEROBOT_HOME", home)
    code, out, err = cli("datasets", "add", "D_old", "me/old")
    assert code == 0, err
    assert "converted from LeRobot v2.1" in out and f"from LeRobot's cache: {home / 'me' / 'old'}" in out


def _drop_line(root, relative, index):
    rows = _lines(root / relative)
    write_lines(root / relative, rows[:index] + rows[index + 1:])


def _edit_info(root, **changes):
    info = json.loads((root / "meta/info.json").read_text())
    info.update(changes)
    for key in [key for key, value in changes.items() if value is None]:
        info.pop(key)
    (root / "meta/info.json").write_text(json.dumps(info))


def _rewrite_rows(root, episode, change):
    from flywheel.dataset_files import write_table
    from flywheel.tables import read_arrow_backed

    path = root / EPISODE_FILE.format(episode)
    rows = change(read_arrow_backed(path))
    path.unlink()
    write_table(rows.reset_index(drop=True), path)


def _set_length(root, episode, length):
    rows = _lines(root / "meta/episodes.jsonl")
    rows[episode]["length"] = length
    write_lines(root / "meta/episodes.jsonl", rows)


def _flatten_data(root):
    for path in sorted(root.glob("data/*/*.parquet")):
        path.rename(root / "data" / path.name)
    _edit_info(root, data_path="data/episode_{episode_index:06d}.parquet")


DAMAGE = {
    "a length not the rows'": (lambda r: _set_length(r, 0, 13),
                               f"{EPISODE_FILE.format(0)}: 12 rows, but meta/episodes.jsonl gives episode 0 length 13"),
    "rows cut short": (lambda r: _rewrite_rows(r, 1, lambda rows: rows.iloc[:6]), f"{EPISODE_FILE.format(1)}: 6 rows"),
    "rows of another episode": (lambda r: _rewrite_rows(r, 1, lambda rows: rows.assign(episode_index=2)),
                                "its rows are not episode 1's frames 12 to 23"),
    "no episode statistics": (lambda r: (r / "meta/episodes_stats.jsonl").unlink(),
                              "meta/episodes_stats.jsonl: missing"),
    "an episode's data missing": (lambda r: (r / EPISODE_FILE.format(1)).unlink(),
                                  f"{EPISODE_FILE.format(1)}: missing"),
    "an episode's video missing": (lambda r: (r / VIDEO_FILE.format(CAMERAS[0], 2)).unlink(),
                                   f"{VIDEO_FILE.format(CAMERAS[0], 2)}: missing"),
    "a stray video": (lambda r: shutil.copy(r / VIDEO_FILE.format(CAMERAS[1], 0), r / VIDEO_FILE.format(CAMERAS[1], 7)),
                      "a file no episode names"),
    "an episode line missing": (lambda r: _drop_line(r, "meta/episodes.jsonl", 1),
                                "meta/episodes.jsonl: lists episodes 0, 2, expected 0 to 2 in order"),
    "statistics out of order": (lambda r: write_lines(r / "meta/episodes_stats.jsonl",
                                                       _lines(r / "meta/episodes_stats.jsonl")[::-1]),
                                "meta/episodes_stats.jsonl: lists episodes 2, 1, 0"),
    "a line not JSON": (lambda r: (r / "meta/tasks.jsonl").write_text('{"task_index": 0,\n'),
                        "meta/tasks.jsonl, line 1: not JSON"),
    "a task not listed": (lambda r: (r / "meta/tasks.jsonl").write_text('{"task_index": 0, "task": "other"}\n'),
                          "which meta/tasks.jsonl does not list"),
    "an info field missing": (lambda r: _edit_info(r, total_videos=None), "field 'total_videos' is missing"),
    "files the converter would not see": (lambda r: _flatten_data(r), "LeRobot's converter looks for data/*/*.parquet"),
    "a bad path template": (lambda r: _edit_info(r, data_path="data/{chunk}/{episode_index}.parquet"),
                            "data_path 'data/{chunk}/{episode_index}.parquet' is not a v2.1 path template"),
    "a cut-short video": (lambda r: (r / VIDEO_FILE.format(CAMERAS[0], 1)).write_bytes(b"\0" * 64),
                          "LeRobot's v2.1 to v3.0 conversion failed"),
    "an older codebase": (lambda r: _edit_info(r, codebase_version="v2.0"), "codebase_version 'v2.0' is not supported"),
}


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_a_damaged_v21_folder_is_refused_naming_what_and_nothing_is_kept(store, v21_copy, case):
    damage, expected = DAMAGE[case]
    damage(v21_copy)
    before = _digests(v21_copy)
    with pytest.raises(InvalidDatasetError) as caught:
        add_dataset(store, "D_old", v21_copy)
    message = str(caught.value)
    assert expected in message and str(v21_copy) in message and "\n" not in message
    assert store.catalog.versions() == []
    assert list(store.layout.staging.iterdir()) == []
    assert _digests(v21_copy) == before


def test_the_converter_leaves_no_files_in_the_temporary_folder_or_the_hf_cache(store, v21_source, tmp_path,
                                                                               monkeypatch):
    import datasets.config

    private = tmp_path / "tmp"
    private.mkdir()
    monkeypatch.setattr("tempfile.tempdir", str(private))
    monkeypatch.setattr(datasets.config, "HF_DATASETS_CACHE", tmp_path / "hf-cache")
    add_dataset(store, "D_old", v21_source)
    assert os.listdir(private) == [] and not (tmp_path / "hf-cache").exists()
    assert datasets.config.HF_DATASETS_CACHE == tmp_path / "hf-cache"  # put back


def test_a_v21_revision_in_the_hub_cache_converts_to_the_same_version_as_its_copy(store, v21_source, tmp_path):
    """The hub's cache links each file of a snapshot to an extensionless blob; the converter reads through them."""
    snapshot, blobs = tmp_path / "snapshots" / "v2.1", tmp_path / "blobs"
    blobs.mkdir()
    for relative in walk_files(v21_source):
        blob = blobs / hashlib.sha256(relative.encode()).hexdigest()
        blob.write_bytes((v21_source / relative).read_bytes())
        (snapshot / relative).parent.mkdir(parents=True, exist_ok=True)
        (snapshot / relative).symlink_to(blob)
    (snapshot / ".cache/huggingface/download/x.metadata").parent.mkdir(parents=True)
    (snapshot / ".cache/huggingface/download/x.metadata").write_text("a download's record")
    linked = add_dataset(store, "D_hub", snapshot).version
    assert linked.id == add_dataset(store, "D_copy", v21_source).version.id


def test_a_full_disk_during_the_conversion_names_the_store_and_stores_nothing(store, v21_source, monkeypatch):
    import errno

    import lerobot.datasets.v30.convert_dataset_v21_to_v30 as v30

    from flywheel.errors import DiskFullError

    def full(*_args, **_kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # what a write into the staging area raises

    monkeypatch.setattr(v30, "convert_videos", full)
    with pytest.raises(DiskFullError, match=f"{store.root}.*while converting {v21_source} from LeRobot v2.1"):
        add_dataset(store, "D_old", v21_source)
    assert store.catalog.versions() == [] and list(store.layout.staging.iterdir()) == []


def test_a_v21_folder_keeping_its_camera_as_images_in_the_data_files_converts(store, image_sources, tmp_path):
    legacy = write_v21_dataset(image_sources[0], tmp_path / "v21")
    assert not (legacy / "videos").exists()
    version = add_dataset(store, "D_images", legacy).version
    converted, original = _load(store.path(version)), _load(image_sources[0])
    assert len(converted) == len(original) == 20
    for index in range(len(original)):
        for key in ("observation.images.wrist", "observation.state", "episode_index", "index"):
            np.testing.assert_array_equal(converted[index][key].numpy(), original[index][key].numpy())


def test_episodes_in_several_chunk_folders_keep_their_order(store, other_source, tmp_path):
    """Two episodes per chunk folder: the converter's sorted file order must stay the episodes' order."""
    legacy = write_v21_dataset(other_source, tmp_path / "v21", chunks_size=2)
    assert sorted(p.parent.name for p in legacy.glob("data/*/*.parquet")) == ["chunk-000", "chunk-000", "chunk-001"]
    version = add_dataset(store, "D_chunks", legacy).version
    converted, original = _load(store.path(version)), _load(other_source)
    assert len(converted) == len(original) == 24
    for index in range(len(original)):
        for key in ("observation.state", "action", "episode_index", "frame_index", "index"):
            np.testing.assert_array_equal(converted[index][key].numpy(), original[index][key].numpy())
    for episode in range(3):
        start = converted.meta.episodes[episode]["dataset_from_index"]
        frames = legacy_frames(legacy, "observation.images.wrist", episode)
        got = np.stack([(converted[start + i]["observation.images.wrist"].permute(1, 2, 0).numpy() * 255).round()
                        .astype(np.uint8) for i in range(len(frames))])
        np.testing.assert_array_equal(got, frames)


def test_h264_episodes_with_b_frames_decode_to_their_own_frames_after_the_conversion(store, long_source, tmp_path):
    """x264 reorders frames (B-frames, a keyframe every 12): concatenated episodes must still start on time."""
    import av

    legacy = write_v21_dataset(long_source, tmp_path / "v21", vcodec="h264", gop=12)
    with av.open(str(next(legacy.glob("videos/*/*/*.mp4")))) as container:
        assert container.streams.video[0].codec_context.has_b_frames
    converted = _load(store.path(add_dataset(store, "D_h264", legacy).version))
    for episode in range(10):
        start = converted.meta.episodes[episode]["dataset_from_index"]
        frames = legacy_frames(legacy, "observation.images.wrist", episode)
        got = np.stack([(converted[start + i]["observation.images.wrist"].permute(1, 2, 0).numpy() * 255).round()
                        .astype(np.uint8) for i in range(len(frames))])
        np.testing.assert_array_equal(got, frames, err_msg=f"episode {episode}")


def test_the_same_folder_converted_in_two_processes_is_one_version(tmp_path, v21_source, flywheel_process):
    """LeRobot's aggregation orders stats.json by string hashing, which differs between processes."""
    store = tmp_path / "store"
    ids = []
    for seed in ("1", "2"):
        done = flywheel_process("--store", str(store), "datasets", "add", "D_old", str(v21_source), "--json",
                                env={"PYTHONHASHSEED": seed})
        assert done.returncode == 0, done.stderr
        assert done.stderr == ""  # no converter's progress bars, HF datasets' or libav's lines off a terminal
        ids.append(json.loads(done.stdout)["id"])
    assert ids[0] == ids[1]
    assert json.loads(done.stdout)["new_version"] is False
