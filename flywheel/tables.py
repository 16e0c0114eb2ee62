"""Reading LeRobot's parquet files into pandas the same way whether or not HF `datasets` is loaded.

Multi-dimensional features (e.g. a (5, 3) tactile feature) come back either as HF `datasets`'
pandas extension dtype (once `datasets` is imported; pandas cannot filter it) or as nested object
arrays; both become object columns holding one dense numpy array per row.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from flywheel.errors import IntegrityError


def read_parquet(path: Path, columns: list[str] | None = None, *, dense_rows: bool = True,
                 filters: list[tuple] | None = None):
    """A parquet file as pandas; with `dense_rows`, nested object cells become dense arrays (costly per row)."""
    import pandas as pd

    with collector_paused(), _named_failures(path):  # nested list columns arrive as many small object arrays
        return _densified(pd.read_parquet(path, columns=columns, use_threads=False, filters=filters), dense_rows)


def read_arrow_backed(path: Path, columns: list[str] | None = None, *, filters: list[tuple] | None = None):
    """A parquet file as pandas with Arrow-backed columns: list columns stay Arrow arrays, no Python object per cell.

    What operations that pass rows through use: taking rows costs no conversion, and `column_values` reads
    numbers out at Arrow speed. `dataset_files.write_table` writes such frames back as plain columns (list
    types become variable-length lists, as they always were written). `filters` (pandas' row filters) read
    only the row groups that can hold matching rows, and keep those rows in file order.
    """
    import pandas as pd

    with _named_failures(path):
        return pd.read_parquet(path, columns=columns, dtype_backend="pyarrow", filters=filters)


class UnreadableTable(IntegrityError):
    """A parquet file that is missing or damaged; `reason` is the reader's own word for it."""

    def __init__(self, path: Path, reason: str, *, missing: bool) -> None:
        self.path, self.reason, self.missing = path, reason, missing
        super().__init__(f"{path}: {'missing' if missing else f'unreadable parquet ({reason})'}; if it is a stored "
                         "version's file, `flywheel datasets verify` lists what changed")


@contextmanager
def _named_failures(path: Path) -> Iterator[None]:
    """A missing or damaged file as one line naming it, not a pyarrow traceback."""
    import pyarrow

    try:
        yield
    except (OSError, pyarrow.ArrowException) as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise UnreadableTable(Path(path), reason, missing=isinstance(error, FileNotFoundError)) from None


def column_values(series):
    """A column's numbers as one dense array, rows first: Arrow list columns are flattened level by level."""
    import numpy as np
    import pandas as pd

    if not isinstance(series.dtype, pd.ArrowDtype):
        return dense(series.to_numpy())
    level, shape = series, [len(series)]
    while True:
        try:
            accessor = level.list
        except AttributeError:
            break
        lengths = accessor.len().to_numpy()
        if not len(lengths) or (lengths != lengths[0]).any():
            return dense(np.asarray(series.array))  # ragged or empty: cell by cell, as `dense` judges
        shape.append(int(lengths[0]))
        level = accessor.flatten()
    try:
        flat = level.to_numpy(dtype=level.dtype.numpy_dtype)
    except (TypeError, ValueError, NotImplementedError):  # an extension type (e.g. HF datasets' Array2D)
        return dense(np.asarray(series.array))
    if flat.dtype == object:
        return dense(np.asarray(series.array))
    return np.ascontiguousarray(flat.reshape(shape))


def _densified(frame, dense_rows: bool):
    import numpy as np
    import pandas as pd
    from pandas.api.types import is_extension_array_dtype

    for name in frame.columns:
        column = frame[name]
        if is_extension_array_dtype(column.dtype) and type(column.dtype).__module__.startswith("datasets"):
            frame[name] = pd.Series(list(np.asarray(column.array)), index=frame.index, dtype=object)
        elif dense_rows and column.dtype == object and len(column) and _nested(column.iloc[0]):
            frame[name] = pd.Series(list(dense(column.to_numpy())), index=frame.index, dtype=object)
    return frame


def _nested(value) -> bool:
    import numpy as np

    return isinstance(value, np.ndarray) and value.dtype == object


def dense(values):
    """A numeric array from a column of (possibly nested) arrays, as pandas reads list columns."""
    import numpy as np

    if not (isinstance(values, np.ndarray) and values.dtype == object):
        return np.ascontiguousarray(values)
    flat = _flattened(values)
    return flat if flat is not None else np.stack([dense(value) for value in values])


def _flattened(values):
    """`values` stacked one nesting level at a time (a concatenate per level, not a stack per cell); None
    where the nesting is ragged or ends in scalars, for the caller's cell-by-cell stacking to judge.

    A rig episode's taxel grids (289 frames of 5x10x12x3) read back as 173 k nested arrays: 0.15 s to stack
    cell by cell, 0.08 s to concatenate level by level, and a whole column at once instead of row by row.
    """
    import numpy as np

    shape, level = [len(values)], values
    try:
        while level.dtype == object:
            if not len(level):
                return None
            lengths = np.fromiter(map(len, level), dtype=np.int64, count=len(level))
            if (lengths != lengths[0]).any():
                return None
            shape.append(int(lengths[0]))
            level = np.concatenate(level)
    except (TypeError, ValueError):  # 0-d cells, unequal inner shapes
        return None
    return np.ascontiguousarray(level.reshape(shape + list(level.shape[1:])))


@contextmanager
def collector_paused() -> Iterator[None]:
    """No cyclic garbage collection while nested columns are converted (nested lists written, object arrays read).

    A rig episode's taxel grids become about 200 k lists. Each collection would rescan all of them, and
    every object the process has loaded (torch, LeRobot), so `tolist` ran at 1 ms per frame instead of 55 µs.
    The lists hold only floats, so they form no cycles, and plain reference counting frees them.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
