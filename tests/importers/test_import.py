"""Importing recordings written by the real writers: values round-trip, images match, errors are named."""

import numpy as np
import pytest

from flywheel.errors import InvalidDatasetError, UsageError
from flywheel.importers.info import recording_info
from flywheel.importers.mapping import load_mapping
from flywheel.importers.run import Splitting, import_recordings
from flywheel.store.verify import verify

FORMATS = ["ros1", "ros2-sqlite3", "ros2-mcap", "mcap"]


def source_stamps(store, ref, file: str = "chunk-000/file-000.parquet"):
    from flywheel.tables import read_parquet

    return read_parquet(store.path(store.resolve(ref)) / "meta" / "source_stamps" / file)


def load(store, ref):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/imported", root=store.path(store.resolve(ref)), video_backend="pyav")


@pytest.mark.parametrize("kind", FORMATS)
def test_import_round_trips_values_and_images(kind, store, tmp_path, recordings, mapping_file, truth, assert_stats):
    bag = recordings[kind](tmp_path / f"scene{truth.suffix[kind]}")
    report = import_recordings(store, [str(bag)], load_mapping(mapping_file()), into="D_real")
    version = report.commit.version
    assert report.episodes == 1 and version.summary.fps == 30
    dataset = load(store, "D_real")
    assert len(dataset) == 31  # 0 .. 1 s at 30 fps, the grid starting at the first common sample
    assert dataset.meta.features["observation.state"]["names"] == [
        "shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3", "thumb", "index", "middle"]
    for index in (0, 7, 30):
        frame = dataset[index]
        tick_ns = truth.start_ns + round(index * 1e9 / 30)
        held_ns = truth.start_ns + (tick_ns - truth.start_ns) // 10_000_000 * 10_000_000  # latest 100 Hz sample
        state = frame["observation.state"].numpy()
        np.testing.assert_array_equal(state[:6], truth.arm(held_ns).astype(np.float32))
        seconds = (held_ns - truth.start_ns) / 1e9
        np.testing.assert_array_equal(state[6:], np.array([1.0, 2.0, 3.0], dtype=np.float32) + np.float32(seconds))
        np.testing.assert_array_equal(frame["observation.tactile.force"].numpy(), truth.tactile(held_ns).reshape(5, 3))
        image = (frame["observation.images.wrist"].numpy().transpose(1, 2, 0) * 255).round()
        expected = truth.camera(truth.start_ns + index * 33_333_333).astype(float)
        assert np.abs(image - expected).mean() < 6  # lossy AV1, but the same picture
    stamps = source_stamps(store, "D_real")
    assert list(stamps.columns) == ["index", "observation.state#0@/arm/joint_states",
                                    "observation.state#1@/hand/joint_states", "observation.tactile.force#0@/hand/tactile",
                                    "observation.effort#0@/wrist/wrench", "observation.images.wrist#0@/wrist/image"]
    assert stamps["index"].tolist() == list(range(31))
    for index in (0, 7, 30):  # the original stamp of the very sample each value came from
        tick_ns = truth.start_ns + round(index * 1e9 / 30)
        held_ns = truth.start_ns + (tick_ns - truth.start_ns) // 10_000_000 * 10_000_000
        assert stamps["observation.state#0@/arm/joint_states"][index] == held_ns
        assert stamps["observation.images.wrist#0@/wrist/image"][index] == truth.start_ns + index * 33_333_333
    episode = store.catalog.episodes(version.key)[0]
    assert episode.metadata["source"] == "import" and episode.metadata["source_file"] == str(bag)
    assert len(episode.metadata["source_hash"]) == 64 and episode.metadata["mapping_hash"]
    assert verify(store).ok
    assert_stats(store, "D_real")


def test_compressed_images_and_reimport_skip(store, tmp_path, recordings, mapping_file, truth):
    bag = recordings["ros2-sqlite3"](tmp_path / "compressed", compressed=True)
    mapping = load_mapping(mapping_file("/wrist/image/compressed"))
    first = import_recordings(store, [str(bag)], mapping, into="D_real")
    frame = load(store, "D_real")[3]
    image = (frame["observation.images.wrist"].numpy().transpose(1, 2, 0) * 255).round()
    assert np.abs(image - truth.camera(truth.start_ns + 3 * 33_333_333)).mean() < 6
    again = import_recordings(store, [str(bag)], mapping, into="D_real")
    assert again.commit is None and again.skipped and "already imported into D_real@v1" in again.skipped[0][1]
    other = recordings["mcap"](tmp_path / "more.mcap", compressed=True)
    appended = import_recordings(store, [str(other)], mapping, into="D_real").commit.version
    assert appended.seq == 2 and appended.summary.episodes == 2
    assert [p.key for p in appended.parents] == [first.commit.version.key]


def test_split_gap_makes_episodes_and_gaps_inside_fail(store, tmp_path, recordings, mapping_file):
    bag = recordings["mcap"](tmp_path / "gappy.mcap", skip_arm_between=(0.4, 0.6))
    mapping = load_mapping(mapping_file())
    with pytest.raises(InvalidDatasetError, match=r"gappy.mcap: topic /arm/joint_states has no sample within 0.05 s "
                                                  r"of t=0.467 s \(feature observation.state\)"):
        import_recordings(store, [str(bag)], mapping, into="D_gap")
    assert store.catalog.versions() == [] and list(store.layout.staging.iterdir()) == []
    silent = recordings["mcap"](tmp_path / "silent.mcap", silence_between=(0.4, 0.6))
    report = import_recordings(store, [str(silent)], mapping, into="D_gap", splitting=Splitting(gap_s=0.1))
    assert report.episodes == 2
    lengths = [e.length for e in store.catalog.episodes(report.commit.version.key)]
    assert lengths == [12, 12]  # 0 .. 0.367 s, then from the first camera frame after the silence (0.633 s) to 1 s


def test_skip_bad_lands_good_files_and_lists_bad_ones(store, tmp_path, recordings, mapping_file):
    good = recordings["mcap"](tmp_path / "good.mcap")
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    mapping = load_mapping(mapping_file())
    with pytest.raises(InvalidDatasetError, match="truncated.mcap"):
        import_recordings(store, [str(good), str(truncated)], mapping, into="D_mixed")
    assert store.catalog.versions() == []
    report = import_recordings(store, [str(good), str(truncated)], mapping, into="D_mixed", skip_bad=True)
    assert report.episodes == 1 and [b[0] for b in report.bad] == [str(truncated)]


def test_mapping_problems_name_the_topic_or_key(store, tmp_path, recordings, mapping_file):
    bag = recordings["ros1"](tmp_path / "scene.bag")
    missing_topic = mapping_file("/no/such/camera")
    with pytest.raises(InvalidDatasetError, match="topic '/no/such/camera'.*not in the recording"):
        import_recordings(store, [str(bag)], load_mapping(missing_topic), into="D_x")
    bad_field = mapping_file(text='fps = 30\ntask = "t"\n[features."action"]\nsources = [{ topic = "/wrist/wrench", '
                                  'field = "wrench.oops" }]\n')
    with pytest.raises(InvalidDatasetError, match="no field 'wrench.oops'"):
        import_recordings(store, [str(bag)], load_mapping(bad_field), into="D_x")
    for text, fragment in [("fps = 0\n", "'fps' must be"), ('fps = 30\n[features."a"]\nsync = "hold"\n', "'sources'"),
                           ('fps = 30\n[features."a"]\nsources = [{ topic = "/t" }]\nsync = "cubic"\n', "sync 'cubic'")]:
        with pytest.raises(UsageError, match=fragment):
            load_mapping(mapping_file(text=text))
    untasked = mapping_file(text='fps = 30\n[features."a"]\nsources = [{ topic = "/t", field = "data" }]\n')
    with pytest.raises(UsageError, match=r"'task' must be the instruction every imported frame carries"):
        load_mapping(untasked)
    assert load_mapping(untasked, task="wipe the table").task == "wipe the table"
    with pytest.raises(UsageError, match=r"^--task '  ': give the instruction"):
        load_mapping(mapping_file(), task="  ")
    with pytest.raises(UsageError, match=r"^--fps 0: the dataset's frame rate must be a positive number$"):
        load_mapping(mapping_file(), fps=0)
    for gap in (0.0, -1.0):
        with pytest.raises(UsageError, match=f"^--split-gap {gap:g}: give the silence"):
            import_recordings(store, [str(bag)], load_mapping(mapping_file()), into="D_x",
                              splitting=Splitting(gap_s=gap))


@pytest.mark.parametrize("kind", FORMATS)
def test_bag_info_counts_rates_and_gaps(kind, tmp_path, recordings, truth):
    bag = recordings[kind](tmp_path / f"info{truth.suffix[kind]}", skip_arm_between=(0.4, 0.6))
    info = recording_info(bag).to_json()
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/hand/tactile"]["count"] == 101 and abs(topics["/hand/tactile"]["rate_hz"] - 100) < 0.01
    assert topics["/wrist/image"]["type"].endswith("Image") and topics["/wrist/image"]["count"] == 31
    gap = topics["/arm/joint_states"]["largest_gaps"][0]
    assert abs(gap["seconds"] - 0.21) < 1e-6 and abs(gap["at"] - 0.39) < 1e-6
    assert abs(info["duration"] - 1.0) < 1e-6


def test_original_sample_times_follow_the_frames_through_dataset_operations(store, tmp_path, recordings, mapping_file):
    from flywheel.algebra.merge import merge_versions
    from flywheel.algebra.resample import resample_version
    from flywheel.algebra.trim import trim_version

    mapping = load_mapping(mapping_file())
    import_recordings(store, [str(recordings["mcap"](tmp_path / "a.mcap"))], mapping, into="D_a")
    import_recordings(store, [str(recordings["ros1"](tmp_path / "b.bag", skip_arm_between=(0.5, 0.52)))], mapping,
                      into="D_b")
    original = source_stamps(store, "D_a").drop(columns="index")
    trim_version(store, "D_a", cuts={0: (5, 20)}, into="D_trim")
    trimmed = source_stamps(store, "D_trim")
    assert trimmed["index"].tolist() == list(range(15))
    assert trimmed.drop(columns="index").equals(original.iloc[5:20].reset_index(drop=True))
    resample_version(store, "D_a", fps=10, into="D_10")
    assert source_stamps(store, "D_10").drop(columns="index").equals(original.iloc[::3].reset_index(drop=True))
    merged = merge_versions(store, ["D_b", "D_a"], into="D_ab").commit.version
    assert merged.summary.episodes == 2
    data_files = sorted((store.path(merged) / "data").rglob("*.parquet"))
    carried = [source_stamps(store, "D_ab", f.relative_to(store.path(merged) / "data").as_posix()) for f in data_files]
    joined = __import__("pandas").concat(carried, ignore_index=True)
    assert joined["index"].tolist() == list(range(merged.summary.frames))
    assert joined.drop(columns="index").iloc[-31:].reset_index(drop=True).equals(original)
    assert load(store, "D_ab")[0] is not None  # LeRobot loads the dataset beside its sidecar


def test_interp_lies_between_the_two_samples_whose_stamps_are_kept(store, tmp_path, recordings, mapping_file, truth):
    text = '''
fps = 30
task = "t"
[features."observation.state"]
sources = [{ topic = "/arm/joint_states", field = "position" }]
sync = "interp"
max_age = 0.05
'''
    bag = recordings["mcap"](tmp_path / "scene.mcap")
    import_recordings(store, [str(bag)], load_mapping(mapping_file(text=text)), into="D_i")
    dataset, stamps = load(store, "D_i"), source_stamps(store, "D_i")
    column = "observation.state#0@/arm/joint_states"
    for index in (1, 7, 29):  # ticks between two 100 Hz samples
        tick_ns = truth.start_ns + round(index * 1e9 / 30)
        before = truth.start_ns + (tick_ns - truth.start_ns) // 10_000_000 * 10_000_000
        assert (stamps[f"{column}:before"][index], stamps[f"{column}:after"][index]) == (before, before + 10_000_000)
        # the arm moves linearly in time, so the interpolated state is the state at the tick itself
        np.testing.assert_allclose(dataset[index]["observation.state"].numpy(), truth.arm(tick_ns), atol=1e-5)


@pytest.mark.parametrize("stored_order", ["reversed", "reversed-chunks"])
def test_mcap_stored_out_of_time_order_imports_as_if_in_order(stored_order, store, tmp_path, mapping_file):
    """MCAP allows messages (and chunks) stored out of time order; the import aligns them by log time."""
    from flywheel import sample_recordings as samples
    from flywheel.tables import read_parquet

    in_order = samples.write_mcap(tmp_path / "in-order.mcap")
    shuffled = samples.write_mcap(tmp_path / f"{stored_order}.mcap", stored_order=stored_order)
    mapping = load_mapping(mapping_file())
    import_recordings(store, [str(in_order)], mapping, into="D_in_order")
    report = import_recordings(store, [str(shuffled)], mapping, into="D_shuffled")
    assert report.episodes == 1
    for part in ("data", "meta/source_stamps"):
        expected, got = (read_parquet(store.path(store.resolve(ref)) / part / "chunk-000" / "file-000.parquet")
                         for ref in ("D_in_order", "D_shuffled"))
        assert expected.drop(columns=[c for c in expected if c.startswith("observation.images")]).equals(
            got.drop(columns=[c for c in got if c.startswith("observation.images")])), part
    assert len(load(store, "D_shuffled")) == 31


def test_a_copy_is_skipped_and_a_same_sized_edit_is_not(store, tmp_path, recordings, mapping_file, truth, monkeypatch):
    """Duplicates are found by content hash; the size only decides whether the hash is needed before decoding."""
    import hashlib
    import shutil

    original = recordings["ros1"](tmp_path / "scene.bag")
    copy = shutil.copy(original, tmp_path / "scene-copy.bag")
    last_frame = truth.camera(truth.start_ns + 30 * 33_333_333).tobytes()
    content = bytearray(original.read_bytes())
    at = content.index(last_frame)  # ROS 1 bags store messages uncompressed
    content[at] ^= 0xFF
    edited = tmp_path / "scene-edited.bag"
    edited.write_bytes(bytes(content))
    mapping = load_mapping(mapping_file())
    report = import_recordings(store, [str(original), str(copy), str(edited)], mapping, into="D_real")
    assert report.imported == [str(original), str(edited)]
    assert [s[0] for s in report.skipped] == [str(copy)] and str(original) in report.skipped[0][1]
    episodes = store.catalog.episodes(report.commit.version.key)
    assert [(e.metadata["source_hash"], e.metadata["source_size"]) for e in episodes] == [
        (hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_size) for path in (original, edited)]
    def never_opened(path):
        raise AssertionError(f"{path} was opened; a repeat is skipped before decoding")

    monkeypatch.setattr("flywheel.importers.run.open_recording", never_opened)
    again = import_recordings(store, [str(edited), str(original)], mapping, into="D_real")
    assert again.commit is None and len(again.skipped) == 2


def test_files_still_being_hashed_when_decoding_ends_are_waited_for(store, tmp_path, recordings, mapping_file, truth,
                                                                    monkeypatch):
    """Hashing runs behind decoding on a loaded machine; the import waits for it (it used to cancel the hashes not
    yet started when decoding ended, and failed with CancelledError)."""
    import hashlib
    import threading

    from flywheel.importers import run

    decoded = threading.Event()
    hash_file, import_all = run.recording_hash, run._import_all

    def late_hash(path):
        decoded.wait(timeout=30)
        return hash_file(path)

    def decoding(*args, **kwargs):
        try:
            return import_all(*args, **kwargs)
        finally:
            decoded.set()

    monkeypatch.setattr(run, "recording_hash", late_hash)
    monkeypatch.setattr(run, "_import_all", decoding)
    files = [recordings[kind](tmp_path / f"scene{truth.suffix[kind]}") for kind in ("ros1", "mcap")]  # two sizes
    report = import_recordings(store, [str(f) for f in files], load_mapping(mapping_file()), into="D_real")
    assert report.imported == [str(f) for f in files]
    assert [e.metadata["source_hash"] for e in store.catalog.episodes(report.commit.version.key)] == [
        hashlib.sha256(f.read_bytes()).hexdigest() for f in files]


def test_two_drivers_on_one_joint_states_topic_each_feed_their_named_joints(store, tmp_path, mapping_file, truth):
    from flywheel.sample_recordings import write_mcap

    bag = write_mcap(tmp_path / "shared.mcap", joint_topic="/joint_states")  # arm and hand messages interleaved
    text = mapping_file().read_text().replace("/arm/joint_states", "/joint_states").replace("/hand/joint_states",
                                                                                            "/joint_states")
    import_recordings(store, [str(bag)], load_mapping(mapping_file(text=text)), into="D_shared")
    dataset = load(store, "D_shared")
    stamps = source_stamps(store, "D_shared")
    for index in (0, 7, len(dataset) - 1):
        state = dataset[index]["observation.state"].numpy()
        arm_ns = int(stamps["observation.state#0@/joint_states"][index])
        hand_ns = int(stamps["observation.state#1@/joint_states"][index])
        assert arm_ns % 10_000_000 == 0 and hand_ns % 10_000_000 == 5_000_000  # each from its own driver's messages
        np.testing.assert_array_equal(state[:6], truth.arm(arm_ns).astype(np.float32))
        np.testing.assert_array_equal(state[6:], np.array([1.0, 2.0, 3.0], dtype=np.float32)
                                      + np.float32((hand_ns - truth.start_ns) / 1e9))

    unnamed = text.replace(', names = ["thumb", "index", "middle"]', "")
    with pytest.raises(InvalidDatasetError, match=r"shared.mcap: topic /joint_states at 0.005 s: joint 'shoulder_pan' "
                                                  r"not in the message .*name each source's joints with names = "):
        import_recordings(store, [str(bag)], load_mapping(mapping_file(text=unnamed)), into="D_unnamed")


def _with_header_stamps(monkeypatch, stamp_of):
    """Have the sample writers stamp each header with `stamp_of(t, frame_id)` instead of its log time `t`."""
    from flywheel import sample_recordings

    monkeypatch.undo()  # each case stamps from the real writer, not from the previous case's
    real = sample_recordings.header
    monkeypatch.setattr(sample_recordings, "header", lambda ts, t, frame="base": real(ts, stamp_of(t, frame), frame))


def test_header_clocks_that_disagree_are_named_with_the_topic_and_the_fix(store, tmp_path, mapping_file, monkeypatch):
    from flywheel.sample_recordings import write_mcap

    compressed = load_mapping(mapping_file("/wrist/image/compressed"))
    day = 86_400 * 10**9
    cases = [  # (header stamp of each message, the error)
        (lambda t, frame: t + 3 * 10**9 if frame == "cam" else t,
         r"topic /wrist/image/compressed: header stamps are \+3.000 s off those of the other topics .*a machine whose "
         r'clock is not synchronised\?\): synchronise the clocks, or set stamp = "log" for feature observation.images.wrist'),
        (lambda t, frame: t - 2 * 10**9 if frame == "cam" else 0,
         r'topic /arm/joint_states: header stamps are 0 \(its driver does not fill them\): set stamp = "log" for '
         r"feature observation.state"),
        (lambda t, frame: t - day,  # played back a day later: the headers agree, the recorder's clock does not
         r"the header stamps of /arm/joint_states, /hand/joint_states, /wrist/image/compressed, /wrist/wrench are "
         r"-86400.000 s off the recording's times, by which topic /hand/tactile \(no header stamp used\) is aligned"),
    ]
    for number, (stamp_of, message) in enumerate(cases):
        _with_header_stamps(monkeypatch, stamp_of)
        bag = write_mcap(tmp_path / f"clock{number}.mcap", compressed=True)
        with pytest.raises(InvalidDatasetError, match=message):
            import_recordings(store, [str(bag)], compressed, into="D_clock")
    assert store.catalog.versions() == []

    # the tolerance is the mapping's: a camera whose stamped frames arrive 0.3 s late passes the default 1 s
    _with_header_stamps(monkeypatch, lambda t, frame: t - 3 * 10**8 if frame == "cam" else t)
    late = write_mcap(tmp_path / "late.mcap", compressed=True)
    strict = mapping_file(text="clock_tolerance = 0.2\n" + mapping_file("/wrist/image/compressed").read_text())
    with pytest.raises(InvalidDatasetError, match=r"-0.300 s off .*raise clock_tolerance above 0.2 s"):
        import_recordings(store, [str(late)], load_mapping(strict), into="D_clock")
    assert import_recordings(store, [str(late)], compressed, into="D_late").commit is not None

    # every topic stamped by the same (shifted) clock aligns as before: only disagreement is refused
    _with_header_stamps(monkeypatch, lambda t, frame: t - day)
    bag = write_mcap(tmp_path / "replayed.mcap", compressed=True)
    text = mapping_file("/wrist/image/compressed").read_text().replace(
        '[features."observation.tactile.force"]\nsources = [{ topic = "/hand/tactile", field = "data" }]\nshape = [5, 3]\n',
        "")
    replayed = import_recordings(store, [str(bag)], load_mapping(mapping_file(text=text)), into="D_replayed")
    assert replayed.commit.version.summary.frames == 31


@pytest.mark.parametrize("zstd", ["file", "message"])
def test_zstd_compressed_ros2_bags_import_as_plain_ones(zstd, store, tmp_path, mapping_file, truth):
    from flywheel.sample_recordings import write_rosbag2

    bag = write_rosbag2(tmp_path / f"compressed_{zstd}", zstd=zstd)  # `ros2 bag record --compression-mode FILE|MESSAGE`
    assert any(p.suffix == ".zstd" for p in bag.iterdir()) == (zstd == "file")
    assert {t.topic: t.count for t in recording_info(bag).topics}["/arm/joint_states"] == 101
    import_recordings(store, [str(bag)], load_mapping(mapping_file()), into=f"D_{zstd}")
    state = load(store, f"D_{zstd}")[7]["observation.state"].numpy()
    held_ns = truth.start_ns + round(7 * 1e9 / 30) // 10_000_000 * 10_000_000
    np.testing.assert_array_equal(state[:6], truth.arm(held_ns).astype(np.float32))


VIDEO_MAPPING = ('fps = 30\ntask = "t"\n[features."observation.state"]\nsources = [{ topic = "/arm/joint_states", '
                 'field = "position" }]\n[features."observation.images.wrist"]\nsources = [{ topic = "/wrist/video" }]\n')


def test_a_compressed_video_camera_topic_decodes_each_frame_at_its_own_stamp(store, tmp_path, mapping_file, truth):
    from flywheel.sample_recordings import write_video_mcap

    mapping = load_mapping(mapping_file(text=VIDEO_MAPPING))
    bag = write_video_mcap(tmp_path / "video.mcap")  # foxglove_msgs/CompressedVideo, H.264
    version = import_recordings(store, [str(bag)], mapping, into="D_video").commit.version
    dataset = load(store, "D_video")
    assert version.summary.frames == len(dataset) == 30
    stamps = source_stamps(store, "D_video")
    for index in (0, 11, 29):
        assert stamps["observation.images.wrist#0@/wrist/video"][index] == truth.start_ns + index * 33_333_333
        image = (dataset[index]["observation.images.wrist"].numpy().transpose(1, 2, 0) * 255).round()
        assert np.abs(image - truth.camera(truth.start_ns + index * 33_333_333)).mean() < 8  # H.264, then AV1

    # ffmpeg_image_transport's packets: the stream named by its encoder (libx264), stamped in the header
    packets = write_video_mcap(tmp_path / "ffmpeg.mcap", ffmpeg_packets=True)
    version = import_recordings(store, [str(packets)], mapping, into="D_ffmpeg").commit.version
    assert version.summary.frames == 30
    assert source_stamps(store, "D_ffmpeg")["observation.images.wrist#0@/wrist/video"][29] == truth.start_ns + 29 * 33_333_333

    # started mid-stream: the packets before the first keyframe (frame 10) are passed over
    late = write_video_mcap(tmp_path / "late.mcap", skip_packets=3, keyframe_every=10)
    version = import_recordings(store, [str(late)], mapping, into="D_late").commit.version
    first = source_stamps(store, "D_late")["observation.images.wrist#0@/wrist/video"][0]
    assert version.summary.frames == 20 and first == truth.start_ns + 10 * 33_333_333
    never = write_video_mcap(tmp_path / "never.mcap", skip_packets=3, keyframe_every=250)
    with pytest.raises(InvalidDatasetError, match=r"never.mcap: topic /wrist/video: none of its 27 h264 packets "
                                                  r"decodes \(the recording holds no keyframe"):
        import_recordings(store, [str(never)], mapping, into="D_never")


def test_a_long_import_writes_data_files_as_it_goes(store, tmp_path, recordings, mapping_file, monkeypatch,
                                                    assert_stats, truth):
    """Past LeRobot's data file size the finished files' rows go to disk (memory holds about one data file,
    not the month), and past its video file size a camera's episodes go to the next video file; the dataset
    reads as one, stamps beside each data file, and a bad file after that is still listed without a trace."""
    from flywheel import recording

    monkeypatch.setattr(recording, "DATA_FILE_BYTES", 1)  # every file's episodes make a data file
    monkeypatch.setattr(recording, "VIDEO_FILE_BYTES", 1)  # and every episode a video file
    bags = [str(recordings["mcap"](tmp_path / f"take{i}.mcap", skip_arm_between=(0.3 * i, 0.3 * i + 0.02)))
            for i in range(3)]
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(open(bags[0], "rb").read()[:-5000])
    report = import_recordings(store, [bags[0], bags[1], str(broken), bags[2]], load_mapping(mapping_file()),
                               into="D_long", skip_bad=True)
    assert report.episodes == 3 and [bad for bad, _ in report.bad] == [str(broken)]
    root = store.path(report.commit.version)
    assert sorted(p.name for p in (root / "data" / "chunk-000").iterdir()) == [
        "file-000.parquet", "file-001.parquet", "file-002.parquet"]
    dataset = load(store, "D_long")
    spans = [(int(e["dataset_from_index"]), int(e["dataset_to_index"])) for e in dataset.meta.episodes]
    assert spans[0][0] == 0 and spans[1][0] == spans[0][1] and spans[2][1] == len(dataset) > 90
    for number, (start, end) in enumerate(spans):
        assert int(dataset[start]["episode_index"]) == int(dataset[end - 1]["episode_index"]) == number
        stamps = source_stamps(store, "D_long", f"chunk-000/file-{number:03d}.parquet")
        assert stamps["index"].tolist() == list(range(start, end))
        assert dataset.meta.episodes[number]["videos/observation.images.wrist/file_index"] == number
        assert (root / f"videos/observation.images.wrist/chunk-000/file-{number:03d}.mp4").is_file()
        for frame_index in (0, end - start - 1):
            image = (dataset[start + frame_index]["observation.images.wrist"].numpy().transpose(1, 2, 0) * 255).round()
            first_camera_ns = int(stamps["observation.images.wrist#0@/wrist/image"][frame_index])
            assert np.abs(image - truth.camera(first_camera_ns).astype(float)).mean() < 6
    assert verify(store).ok
    assert_stats(store, "D_long")


def test_commit_every_keeps_the_versions_made_before_an_interruption_and_a_rerun_resumes(
        store, tmp_path, recordings, mapping_file):
    """`--commit-every N`: a version per N files; what failed (or was interrupted) later leaves them, and the
    same import run again decodes only the files they do not hold."""
    bags = [recordings["mcap"](tmp_path / f"take{i}.mcap", skip_arm_between=(0.3 * i, 0.3 * i + 0.02))
            for i in range(3)]
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bags[0].read_bytes()[:-5000])
    mapping = load_mapping(mapping_file())
    with pytest.raises(InvalidDatasetError, match="broken.mcap"):
        import_recordings(store, [str(bags[0]), str(bags[1]), str(broken), str(bags[2])], mapping, into="D_run",
                          commit_every=2)
    kept = store.resolve("D_run")
    assert kept.seq == 1 and kept.summary.episodes == 2  # the first two files' version survived
    again = import_recordings(store, [str(p) for p in bags], mapping, into="D_run", commit_every=2)
    assert [path for path, _ in again.skipped] == [str(bags[0]), str(bags[1])]  # hashed, not decoded
    assert again.imported == [str(bags[2])] and [c.version.seq for c in again.commits] == [2]
    assert store.resolve("D_run").summary.episodes == 3
    whole = import_recordings(store, [str(p) for p in bags], mapping, into="D_one_go").commit.version
    final = store.resolve("D_run")
    assert [e.content_hash for e in store.catalog.episodes(final.key)] == [
        e.content_hash for e in store.catalog.episodes(whole.key)]
    assert final.lineage.params["commit_every"] == 2
    with pytest.raises(UsageError, match="--commit-every 0"):
        import_recordings(store, [str(bags[0])], mapping, into="D_run", commit_every=0)
    assert verify(store).ok
