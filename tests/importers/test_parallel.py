"""`flywheel import --workers N`: the same episodes, in the files' order, from several processes at once."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.errors import FlywheelError, InvalidDatasetError, UsageError
from flywheel.importers.mapping import load_mapping
from flywheel.importers.parallel import share_files
from flywheel.importers.run import import_recordings
from flywheel.store.verify import verify


def _takes(recordings, folder: Path, count: int) -> list[Path]:
    """`count` MCAP recordings of the scene, each with another gap in its arm topic (so other frames)."""
    return [recordings["mcap"](folder / f"take{i}.mcap", skip_arm_between=(0.1 * i, 0.1 * i + 0.02))
            for i in range(count)]


def _episodes(store, version) -> list[tuple]:
    return [(e.content_hash, e.length, e.metadata["source_file"], e.metadata["source_hash"],
             e.metadata["episode_in_file"]) for e in store.catalog.episodes(version.key)]


def test_workers_import_the_episodes_one_process_does_in_the_files_order(store, tmp_path, recordings, mapping_file,
                                                                          truth, assert_stats):
    files = [recordings[kind](tmp_path / f"scene{truth.suffix[kind]}") for kind in ("ros1", "mcap", "ros2-sqlite3")]
    files += _takes(recordings, tmp_path, 3)
    mapping = load_mapping(mapping_file())
    alone = import_recordings(store, [str(f) for f in files], mapping, into="D_one")
    together = import_recordings(store, [str(f) for f in files], mapping, into="D_three", workers=3)
    assert together.imported == alone.imported == [str(f) for f in files]
    assert _episodes(store, together.commit.version) == _episodes(store, alone.commit.version)
    assert together.commit.version.summary.frames == alone.commit.version.summary.frames
    assert together.commit.version.lineage.params == alone.commit.version.lineage.params
    assert_stats(store, "D_three")
    assert verify(store).ok
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    loaded = LeRobotDataset("test/parallel", root=store.path(together.commit.version), video_backend="pyav")
    assert len(loaded) == alone.commit.version.summary.frames and loaded[len(loaded) - 1]["observation.state"].shape == (9,)


def test_a_copy_in_another_share_of_the_files_is_still_skipped_and_an_append_skips_what_it_holds(
        store, tmp_path, recordings, mapping_file):
    first, second, third = _takes(recordings, tmp_path, 3)
    copy = shutil.copy(first, tmp_path / "copy-of-take0.mcap")
    mapping = load_mapping(mapping_file())
    report = import_recordings(store, [str(first), str(second), str(copy)], mapping, into="D_real", workers=3)
    assert report.imported == [str(first), str(second)]
    assert [path for path, _ in report.skipped] == [str(copy)] and str(first) in report.skipped[0][1]
    appended = import_recordings(store, [str(p) for p in (first, third, second)], mapping, into="D_real", workers=2)
    assert appended.imported == [str(third)] and [path for path, _ in appended.skipped] == [str(first), str(second)]
    version = appended.commit.version
    assert version.seq == 2 and [e.metadata["source_file"] for e in store.catalog.episodes(version.key)] == [
        str(first), str(second), str(third)]


def test_a_bad_file_stops_every_worker_and_registers_nothing_unless_skipped(store, tmp_path, recordings,
                                                                           mapping_file):
    good = _takes(recordings, tmp_path, 3)
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(good[0].read_bytes()[: good[0].stat().st_size // 2])
    mapping = load_mapping(mapping_file())
    paths = [str(good[0]), str(truncated), str(good[1]), str(good[2])]
    with pytest.raises(InvalidDatasetError, match="truncated.mcap"):
        import_recordings(store, paths, mapping, into="D_mixed", workers=2)
    assert store.catalog.versions() == [] and list(store.layout.staging.iterdir()) == []
    report = import_recordings(store, paths, mapping, into="D_mixed", workers=2, skip_bad=True)
    assert [b[0] for b in report.bad] == [str(truncated)] and report.imported == [str(p) for p in good]
    with pytest.raises(UsageError, match="--workers 0"):
        import_recordings(store, paths, mapping, into="D_mixed", workers=0)


def test_a_worker_that_dies_is_named_and_nothing_is_registered(store, tmp_path, recordings, mapping_file, monkeypatch):
    from flywheel.importers import run

    files = _takes(recordings, tmp_path, 2)
    real = run.import_files

    def dies_on_take1(job, paths, root, **kwargs):
        if any(p.name == "take1.mcap" for p in paths):
            os._exit(3)  # as a native crash or the OOM killer would end it
        return real(job, paths, root, **kwargs)

    monkeypatch.setattr(run, "import_files", dies_on_take1)
    with pytest.raises(FlywheelError, match=r"import worker \d died \(exit code 3\)"):
        import_recordings(store, [str(f) for f in files], load_mapping(mapping_file()), into="D_real", workers=2)
    assert store.catalog.versions() == [] and list(store.layout.staging.iterdir()) == []


def test_the_import_command_takes_workers(cli, workspace, tmp_path, recordings, mapping_file):
    files = _takes(recordings, tmp_path, 2)
    code, out, _ = cli("import", *map(str, files), "--mapping", str(mapping_file()), "--into", "D_real",
                       "--workers", "2", "--json")
    assert code == 0
    code, _, err = cli("import", *map(str, files), "--mapping", str(mapping_file()), "--into", "D_real",
                       "--workers", "0")
    assert code == 2 and "--workers 0" in err


@given(sizes=st.lists(st.integers(min_value=0, max_value=60), min_size=1, max_size=12),
       workers=st.integers(min_value=1, max_value=5))
def test_shares_are_runs_of_consecutive_files_of_about_equal_bytes(sizes, workers):
    with tempfile.TemporaryDirectory() as folder:
        paths = []
        for i, size in enumerate(sizes):
            paths.append(Path(folder) / f"{i:02d}.mcap")
            paths[-1].write_bytes(b"x" * size)
        shares = share_files(paths, workers)
        assert 1 <= len(shares) <= workers and all(shares)
        assert [p for share in shares for p in share] == paths  # every file once, in order
        target = sum(sizes) / workers
        loads = [sum(p.stat().st_size for p in share) for share in shares]
        # a file goes where its middle byte falls, so no share but the last holds much more than its fair part
        assert all(load - share[-1].stat().st_size - share[0].stat().st_size / 2 < target or len(share) == 1
                   for load, share in zip(loads[:-1], shares[:-1]))
        if len(set(sizes)) == 1 and sizes[0] and len(sizes) % workers == 0:  # equal files: equal shares
            assert len(shares) == workers and {len(share) for share in shares} == {len(sizes) // workers}
