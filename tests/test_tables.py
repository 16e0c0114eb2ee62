"""`dense` and `column_values`: parquet list columns, read as nested object arrays or Arrow-backed, back to one numeric array."""

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from flywheel.tables import dense


def nested(array: np.ndarray) -> np.ndarray:
    """`array` as pandas reads a parquet list column: object arrays down to 1-D numeric leaves."""
    if array.ndim == 1:
        return array.copy()
    out = np.empty(len(array), dtype=object)
    for index, part in enumerate(array):
        out[index] = nested(part)
    return out


def stacked_cell_by_cell(values):
    if isinstance(values, np.ndarray) and values.dtype == object:
        return np.stack([stacked_cell_by_cell(value) for value in values])
    return np.asarray(values)


shapes = hnp.array_shapes(min_dims=1, max_dims=5, min_side=1, max_side=4)


@given(hnp.arrays(st.sampled_from([np.float32, np.float64, np.int64]), shapes))
def test_dense_of_nested_arrays_is_the_original(array):
    got = dense(nested(array))
    assert got.dtype == array.dtype and got.shape == array.shape
    np.testing.assert_array_equal(got, array)  # NaN equals NaN here


@given(hnp.arrays(np.float32, hnp.array_shapes(min_dims=2, max_dims=4, min_side=1, max_side=4)))
def test_dense_of_a_column_of_dense_cells_stacks_them(array):
    column = np.empty(len(array), dtype=object)
    for index, part in enumerate(array):
        column[index] = part
    np.testing.assert_array_equal(dense(column), array)


def test_ragged_nesting_is_not_flattened_into_wrong_shapes():
    # both rows hold 6 values, the second split 2 + 4: the sizes fit (2, 2, 3), the rows do not
    row_a = np.empty(2, dtype=object)
    row_a[0], row_a[1] = np.arange(3.0), np.arange(3.0)
    row_b = np.empty(2, dtype=object)
    row_b[0], row_b[1] = np.arange(2.0), np.arange(4.0)
    column = np.empty(2, dtype=object)
    column[0], column[1] = row_a, row_b
    with pytest.raises(ValueError):
        stacked_cell_by_cell(column)
    with pytest.raises(ValueError):
        dense(column)


@given(hnp.arrays(st.sampled_from([np.float32, np.float64, np.int32, np.uint8, np.int64, np.bool_]),
                  hnp.array_shapes(min_dims=2, max_dims=4, min_side=1, max_side=3)), st.integers(1, 3))
def test_n_d_cells_are_stored_exactly_as_their_nested_python_lists_would_be(cell, rows):
    """`write_table`'s fast conversion stores what `tolist()` cells would: same leaf types, same values, so the
    rows' content hashes (which hash `dense` of each column) do not change."""
    import tempfile
    from pathlib import Path

    import pandas as pd

    from flywheel.dataset_files import write_table
    from flywheel.tables import read_parquet

    # pandas turns a NaN inside Python lists into a null, which is no number at all: NaN cells have their own test
    assume(not (cell.dtype.kind == "f" and np.isnan(cell).any()))
    cells = [cell + row if cell.dtype != np.bool_ else cell for row in range(rows)]
    with tempfile.TemporaryDirectory() as scratch:
        fast, plain = Path(scratch) / "fast.parquet", Path(scratch) / "plain.parquet"
        write_table(pd.DataFrame({"grid": pd.Series(cells, dtype=object)}), fast)
        pd.DataFrame({"grid": [c.tolist() for c in cells]}).to_parquet(plain, index=False)
        got, expected = (dense(read_parquet(p, dense_rows=False)["grid"].to_numpy()) for p in (fast, plain))
    assert got.dtype == expected.dtype and got.shape == expected.shape
    assert got.tobytes() == expected.tobytes()


@given(hnp.arrays(st.sampled_from([np.float32, np.float64, np.int64]),
                  hnp.array_shapes(min_dims=1, max_dims=4, min_side=1, max_side=4)))
def test_arrow_backed_columns_give_the_values_written_and_write_back_plainly(array):
    """`column_values` of an Arrow-backed read equals `dense` of the object read, dtype included; the Arrow-backed
    frame written back is a file plain pandas reads (pandas cannot parse nested Arrow dtypes from its metadata)."""
    import tempfile
    from pathlib import Path

    import pandas as pd

    from flywheel.dataset_files import write_table
    from flywheel.tables import column_values, read_arrow_backed, read_parquet

    column = array if array.ndim == 1 else pd.Series(list(array), dtype=object)
    with tempfile.TemporaryDirectory() as scratch:
        first, again = Path(scratch) / "first.parquet", Path(scratch) / "again.parquet"
        write_table(pd.DataFrame({"x": column}), first)
        expected = dense(read_parquet(first, dense_rows=False)["x"].to_numpy())
        arrow_backed = read_arrow_backed(first)
        got = column_values(arrow_backed["x"])
        write_table(arrow_backed, again)
        plain = pd.read_parquet(again)
    assert got.dtype == expected.dtype and got.shape == expected.shape == array.shape
    assert got.tobytes() == expected.tobytes()
    back = dense(plain["x"].to_numpy())
    assert back.dtype == expected.dtype and back.tobytes() == expected.tobytes()


@pytest.mark.parametrize("damage", ["truncated", "missing"])
def test_a_damaged_stored_table_is_named_by_every_operation(algebra_store, damage):
    """A version's data file damaged after it was stored (bit rot, a hand edit through the hardlink):
    operations name the file and `datasets verify` in one line (they were pyarrow tracebacks)."""
    import os

    from flywheel.algebra.filter import filter_version
    from flywheel.algebra.merge import merge_versions
    from flywheel.errors import IntegrityError

    data = algebra_store.path(algebra_store.resolve("D_b")) / "data" / "chunk-000" / "file-000.parquet"
    os.chmod(data, 0o644)
    data.write_bytes(b"garbage") if damage == "truncated" else data.unlink()
    expected = r"file-000.parquet: (unreadable parquet \(.*\)|missing); if it is a stored version's file, .*verify"
    for operation in (lambda: merge_versions(algebra_store, ["D_a", "D_b"], into="D_ab"),
                      lambda: filter_version(algebra_store, "D_b", where="length > 1", into="D_f")):
        with pytest.raises(IntegrityError, match=expected):
            operation()
    assert algebra_store.catalog.latest("D_ab") is None and algebra_store.catalog.latest("D_f") is None


def test_a_damaged_stored_video_is_named_where_it_is_decoded(algebra_store):
    """Half of a stored version's video file gone: resample (which decodes for statistics) names the stored
    file and `datasets verify` in one line (it was av's InvalidDataError traceback)."""
    import os

    from flywheel.algebra.resample import resample_version
    from flywheel.errors import InvalidDatasetError

    version = algebra_store.resolve("D_b")
    video = next((algebra_store.path(version) / "videos").rglob("*.mp4"))
    os.chmod(video, 0o644)
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    with pytest.raises(InvalidDatasetError, match=rf"{algebra_store.path(version)}/videos/.*\.mp4: .*decode.*verify"):
        resample_version(algebra_store, "D_b", fps=15, into="D_r")
    assert algebra_store.catalog.latest("D_r") is None


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_n_d_cells_keep_nan_where_the_plain_lists_would_lose_it(tmp_path, dtype):
    """A NaN in an n-d cell (a sensor's "no reading") is stored as NaN, not as a null (in float64, as every n-d
    cell is: `dataset_files.nested_cell`)."""
    import pandas as pd

    from flywheel.dataset_files import write_table
    from flywheel.tables import read_parquet

    cells = [np.array([[np.nan, 1.0], [2.0, -np.inf]], dtype=dtype) + row for row in range(2)]
    write_table(pd.DataFrame({"grid": pd.Series(cells, dtype=object)}), tmp_path / "nan.parquet")
    got = dense(read_parquet(tmp_path / "nan.parquet", dense_rows=False)["grid"].to_numpy())
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, np.stack(cells).astype(np.float64))  # NaN where NaN was, every value kept

