"""Validation on `add`: every way a folder can fail to be a complete LeRobot v3.0 dataset."""

import json
import shutil

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.errors import InvalidDatasetError
from flywheel.store.add import add_dataset

VIDEO = "videos/observation.images.wrist/chunk-000/file-000.mp4"
DATA = "data/chunk-000/file-000.parquet"


def _edit_info(root, **changes):
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    info.update(changes)
    path.write_text(json.dumps(info))


def _truncate(path, keep=0.5):
    body = path.read_bytes()
    path.write_bytes(body[: int(len(body) * keep)])


DAMAGE = {
    "no info.json": (lambda r: (r / "meta/info.json").unlink(), "meta/info.json: missing"),
    "info.json not JSON": (lambda r: (r / "meta/info.json").write_text("{oops"), "meta/info.json: unreadable JSON"),
    "old codebase": (lambda r: _edit_info(r, codebase_version="v2.0"), "codebase_version 'v2.0' is not supported"),
    "v2.1 in name only": (lambda r: _edit_info(r, codebase_version="v2.1"), "field 'total_chunks' is missing"),
    "no fps": (lambda r: _edit_info(r, fps=None) or _drop_info_field(r, "fps"), "field 'fps' is missing"),
    "not finalized": (lambda r: shutil.rmtree(r / "meta/episodes"), "not finalized"),
    "missing parquet": (lambda r: (r / DATA).unlink(), f"{DATA}: missing"),
    "unreadable parquet": (lambda r: _truncate(r / DATA), f"{DATA}: unreadable parquet"),
    "not parquet": (lambda r: (r / "meta/tasks.parquet").write_bytes(b"garbage"), "meta/tasks.parquet: unreadable parquet"),
    "stray parquet": (lambda r: shutil.copy(r / DATA, r / "data/chunk-000/file-001.parquet"), "not referenced by any episode"),
    "missing video": (lambda r: (r / VIDEO).unlink(), f"{VIDEO}: missing"),
    "truncated video": (lambda r: _truncate(r / VIDEO, 0.3), VIDEO),
    "frame count": (lambda r: _edit_info(r, total_frames=999), "total_frames is 999 but the episodes hold 20"),
    "episode count": (lambda r: _edit_info(r, total_episodes=5), "total_episodes is 5"),
    "task count": (lambda r: _edit_info(r, total_tasks=3), "total_tasks is 3"),
}


def _drop_info_field(root, field):
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    info.pop(field)
    path.write_text(json.dumps(info))


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_invalid_folders_are_refused_naming_the_file_and_nothing_is_registered(store, source_copy, case):
    damage, expected = DAMAGE[case]
    damage(source_copy)
    with pytest.raises(InvalidDatasetError) as caught:
        add_dataset(store, "D_uni", source_copy)
    message = str(caught.value)
    assert expected in message
    assert str(source_copy) in message and "\n" not in message
    assert str(store.layout.staging) not in message  # the user's folder, never the store's staged copy of it
    assert store.catalog.versions() == []
    assert not (store.root / "D_uni").exists() or not any((store.root / "D_uni").iterdir())
    assert list(store.layout.staging.iterdir()) == []


def test_a_missing_folder_is_refused(store, tmp_path):
    with pytest.raises(InvalidDatasetError, match="not a folder"):
        add_dataset(store, "D_uni", tmp_path / "nowhere")


def test_a_recording_given_as_a_dataset_points_to_import(store, tmp_path):
    from flywheel.sample_recordings import write_mcap, write_rosbag2

    for recording in (write_mcap(tmp_path / "run.mcap"), write_rosbag2(tmp_path / "run_ros2")):
        with pytest.raises(InvalidDatasetError, match="robot recordings become datasets with `flywheel import`"):
            add_dataset(store, "D_uni", recording)
    with pytest.raises(InvalidDatasetError) as plain:
        add_dataset(store, "D_uni", tmp_path / "nowhere")
    assert "flywheel import" not in str(plain.value)


@pytest.mark.parametrize("camera_dtype", ["video", "image"])
def test_a_big_data_file_is_hashed_a_range_of_episodes_at_a_time_to_the_same_content_hashes(
        tmp_path, monkeypatch, camera_dtype):
    from flywheel import lerobot_format
    from flywheel.lerobot_format import inspect_dataset
    from flywheel.samples import SampleSpec, create_sample_dataset

    root = create_sample_dataset(tmp_path / "d", SampleSpec(episodes=5, frames_per_episode=6, tactile_grid=True,
                                                            camera_dtype=camera_dtype))
    whole = [e.content_hash for e in inspect_dataset(root).episodes]
    reads = []
    original = lerobot_format._hash_episode_rows
    monkeypatch.setattr(lerobot_format, "_hash_episode_rows", lambda *a: (reads.append(a[3]), original(*a)))
    monkeypatch.setattr(lerobot_format, "HASH_READ_BYTES", 1)  # an episode per read
    assert [e.content_hash for e in inspect_dataset(root).episodes] == whole
    assert reads == [[("episode_index", ">=", i), ("episode_index", "<=", i)] for i in range(5)]
    assert len(set(whole)) == 5


def _span_lists():
    bounds = st.lists(st.integers(0, 40), min_size=0, max_size=12).map(sorted)
    ordered = bounds.map(lambda cuts: [(i, a / 30, b / 30) for i, (a, b) in enumerate(zip(cuts, cuts[1:]))])
    anything = st.lists(st.tuples(st.integers(0, 40), st.integers(0, 40)), max_size=8).map(
        lambda pairs: [(i, min(a, b) / 30, max(a, b) / 30) for i, (a, b) in enumerate(pairs)])
    return st.one_of(ordered, anything)


@given(spans=_span_lists(), ticks=st.lists(st.integers(-2, 45), min_size=1, max_size=20))
def test_the_episode_holding_a_packet_is_the_first_span_in_episode_order_that_holds_its_time(spans, ticks):
    """Bisection over spans that follow one another finds what a search of every span finds."""
    from flywheel.lerobot_format import _TIME_EPSILON, _SpanOwner

    owner = _SpanOwner(spans)
    for tick in ticks:
        time = tick / 30
        expected = next((index for index, first, last in spans
                         if first - _TIME_EPSILON <= time < last - _TIME_EPSILON), None)
        assert owner.at(time) == expected, (spans, time)
