"""A folder whose data rows disagree with its episode table or tasks is refused, naming file, episode, column."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flywheel.errors import InvalidDatasetError
from flywheel.store.add import add_dataset
from flywheel.store.store import Store

DATA = Path("data") / "chunk-000" / "file-000.parquet"


def _with_column(source: Path, folder: Path, column: str, change) -> Path:
    """A copy of `source` whose data file's `column` is `change(values)` (written as the project writes tables)."""
    from flywheel.dataset_files import write_table
    from flywheel.tables import column_values, read_arrow_backed

    shutil.copytree(source, folder)
    table = read_arrow_backed(folder / DATA)
    values = column_values(table[column]).copy()
    table[column] = change(values)
    write_table(table, folder / DATA)
    return folder


def test_a_stale_task_index_is_refused_naming_the_episode_and_both_task_lists(store, two_task_source, tmp_path):
    def every_frame_of_episode_1_says_its_first_task(task_index):
        task_index[10:] = task_index[10]  # its episode row lists "reach" and "grasp"
        return task_index

    folder = _with_column(two_task_source, tmp_path / "stale", "task_index", every_frame_of_episode_1_says_its_first_task)
    with pytest.raises(InvalidDatasetError, match=r"file-000.parquet: episode 1: its rows' task_index names "
                                                  r"\['reach'\], meta/episodes lists \['grasp', 'reach'\]"):
        add_dataset(store, "D_stale", folder)
    assert store.catalog.versions() == [] and list(store.layout.staging.iterdir()) == []


def test_an_index_column_that_was_not_renumbered_is_refused(store, sample_source, tmp_path):
    folder = _with_column(sample_source, tmp_path / "stale", "index", lambda index: index % 10)  # each from 0
    with pytest.raises(InvalidDatasetError, match=r"episode 1: column index is 0 at its frame 0, not 10 "
                                                  r"\(meta/episodes: dataset_from_index 10\); its data files and "
                                                  r"meta/ disagree"):
        add_dataset(store, "D_stale", folder)


def test_the_consistent_folders_of_the_tests_are_added(store, sample_source, two_task_source):
    for name, source in (("D_a", sample_source), ("D_tasks", two_task_source)):
        assert add_dataset(store, name, source).created


POSITIONAL = ("episode_index", "index", "frame_index", "task_index")


@given(column=st.sampled_from(POSITIONAL), row=st.integers(0, 19), shift=st.integers(-30, 30).filter(bool))
@settings(max_examples=25)
def test_any_positional_cell_changed_is_refused(sample_source, column, row, shift):
    """In a one-task dataset of two 10-frame episodes, no single changed cell of LeRobot's positional columns
    leaves the rows consistent with the episode table: each such change is refused."""
    def changed(values):
        moved = values[row] + shift
        values[row] = moved if moved >= 0 else values[row] + abs(shift)  # another value, never negative
        return values

    with tempfile.TemporaryDirectory() as scratch:
        folder = _with_column(sample_source, Path(scratch) / "changed", column, changed)
        with Store.open(Path(scratch) / "store") as store:
            with pytest.raises(InvalidDatasetError, match=r"file-000.parquet: (episode \d+|holds)"):
                add_dataset(store, "D_changed", folder)
            assert store.catalog.versions() == []


def test_verify_stats_finds_a_stored_version_whose_rows_disagree(store, sample_source, tmp_path, monkeypatch, cli):
    """Versions added before rows were checked (here: added with the check switched off) are found by
    `datasets verify --stats`, which reads every row."""
    from flywheel.row_checks import EpisodeRows
    from flywheel.store.verify import verify

    folder = _with_column(sample_source, tmp_path / "stale", "index", lambda index: index % 10)
    with monkeypatch.context() as patched:
        patched.setattr(EpisodeRows, "check", lambda self, relative, rows: None)
        add_dataset(store, "D_old", folder)
    assert verify(store).ok  # its bytes are as registered
    (problem,) = verify(store, stats=True).problems
    assert (problem.version, problem.kind, problem.path) == ("D_old@v1", "rows", "data/chunk-000/file-000.parquet")
    assert problem.detail.startswith("episode 1: column index is 0 at its frame 0, not 10")
