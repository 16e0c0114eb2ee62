"""`write_columns` and `write_table`'s array path: numeric columns stored exactly as pandas stores a frame of their cells."""

import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from flywheel.dataset_files import write_cells, write_columns, write_table
from flywheel.tables import dense, read_arrow_backed, read_parquet

dtypes = st.sampled_from([np.float32, np.float64, np.int64, np.int32, np.uint8, np.bool_])


@st.composite
def tables(draw):
    rows = draw(st.integers(1, 6))
    count = draw(st.integers(1, 4))
    columns = {}
    for index in range(count):
        cell = draw(hnp.array_shapes(min_dims=0, max_dims=4, min_side=1, max_side=3))
        columns[f"c{index}"] = draw(hnp.arrays(draw(dtypes), (rows, *cell)))
    return columns


def as_cells(columns: dict[str, np.ndarray]) -> pd.DataFrame:
    """The frame a recording built before: scalar columns as arrays, every other frame's value as a cell."""
    return pd.DataFrame({name: values if values.ndim == 1 else list(values) for name, values in columns.items()})


@settings(max_examples=40, deadline=None)
@given(tables())
def test_columns_are_stored_with_the_types_and_values_of_their_cells(columns):
    with tempfile.TemporaryDirectory() as scratch:
        fast, cells = Path(scratch) / "fast.parquet", Path(scratch) / "cells.parquet"
        write_columns(columns, fast)
        write_cells(as_cells(columns), cells)
        assert_same_stored(fast, cells, columns)


@settings(max_examples=40, deadline=None)
@given(tables())
def test_arrow_backed_rows_beside_plain_numbers_are_stored_as_their_cells_would_be(columns):
    """What a merge or a session's registration writes: rows read back Arrow-backed, some columns replaced by
    plain numpy ones (renumbered indices); written from arrays, with the types and values pandas would store."""
    with tempfile.TemporaryDirectory() as scratch:
        first, passed, cells = (Path(scratch) / f"{name}.parquet" for name in ("first", "passed", "cells"))
        write_columns(columns, first)
        frame = read_arrow_backed(first, None)
        for name, values in columns.items():
            if values.ndim == 1 and not (values.dtype.kind == "f" and np.isnan(values).any()):
                frame[name] = values  # a plain numpy column, as renumbering leaves it
        write_table(frame, passed)
        write_cells(as_cells(columns), cells)
        assert_same_stored(passed, cells, columns)


def assert_same_stored(path: Path, reference: Path, columns: dict[str, np.ndarray]) -> None:
    stored_types = [{name: str(dtype) for name, dtype in read_arrow_backed(p, None).dtypes.items()}
                    for p in (path, reference)]
    assert stored_types[0] == stored_types[1]
    got, expected = (read_parquet(p, dense_rows=False) for p in (path, reference))
    for name, values in columns.items():
        mine, theirs = (canonical_nan(dense(frame[name].to_numpy())) for frame in (got, expected))
        assert mine.dtype == theirs.dtype and mine.shape == theirs.shape == values.shape
        assert mine.tobytes() == theirs.tobytes()


def canonical_nan(values: np.ndarray) -> np.ndarray:
    """NaNs as one bit pattern: pandas stores a scalar column's NaN as a null, read back as the plain NaN, while
    `write_columns` keeps the value's own bits (a NaN with its sign)."""
    if values.dtype.kind != "f":
        return values
    return np.where(np.isnan(values), np.array(np.nan, dtype=values.dtype), values)


@settings(max_examples=200, deadline=None)
@given(sizes=st.lists(st.integers(0, 50), max_size=30), limit=st.integers(1, 120), data=st.data())
def test_files_are_filled_in_order_up_to_the_limit(sizes, limit, data):
    from flywheel.dataset_files import fill_files

    joins = data.draw(st.lists(st.booleans(), min_size=len(sizes), max_size=len(sizes)))
    files = fill_files(sizes, limit, joins=joins)
    assert [position for members in files for position in members] == list(range(len(sizes)))
    for members in files:
        assert len(members) == 1 or sum(sizes[p] for p in members) <= limit
        assert all(joins[p] for p in members[1:])  # a position that may not join starts a file
    for before, after in zip(files, files[1:]):  # a new file only where the next would not fit or may not join
        assert not joins[after[0]] or sum(sizes[p] for p in before) + sizes[after[0]] > limit
