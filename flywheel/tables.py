"""Reading LeRobot's parquet files into pandas the same way whether or not HF `datasets` is loaded.

Multi-dimensional features (e.g. a (5, 3) tactile feature) come back either as HF `datasets`'
pandas extension dtype (once `datasets` is imported; pandas cannot filter it) or as nested object
arrays; both become object columns holding one dense numpy array per row.
"""

from __future__ import annotations

from pathlib import Path


def read_parquet(path: Path, columns: list[str] | None = None, *, dense_rows: bool = True):
    """A parquet file as pandas; with `dense_rows`, nested object cells become dense arrays (costly per row)."""
    import numpy as np
    import pandas as pd
    from pandas.api.types import is_extension_array_dtype

    frame = pd.read_parquet(path, columns=columns, use_threads=False)
    for name in frame.columns:
        column = frame[name]
        if is_extension_array_dtype(column.dtype) and type(column.dtype).__module__.startswith("datasets"):
            frame[name] = pd.Series(list(np.asarray(column.array)), index=frame.index, dtype=object)
        elif dense_rows and column.dtype == object and len(column) and _nested(column.iloc[0]):
            frame[name] = pd.Series([dense(value) for value in column], index=frame.index, dtype=object)
    return frame


def _nested(value) -> bool:
    import numpy as np

    return isinstance(value, np.ndarray) and value.dtype == object


def dense(values):
    """A numeric array from a column of (possibly nested) arrays, as pandas reads list columns."""
    import numpy as np

    if isinstance(values, np.ndarray) and values.dtype == object:
        if len(values) and isinstance(values[0], np.ndarray) and values[0].dtype != object:
            return np.stack(values)  # rows of plain arrays: one stack, no per-row recursion
        return np.stack([dense(value) for value in values])
    return np.ascontiguousarray(values)
