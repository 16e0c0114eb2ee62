"""Reading LeRobot's parquet files into pandas the same way whether or not HF `datasets` is loaded.

Once `datasets` is imported it turns fixed-shape array columns (e.g. a (5, 3) tactile feature) into
its own pandas extension dtype, which pandas cannot filter; those columns become plain object columns
of numpy arrays here, as they are without `datasets`.
"""

from __future__ import annotations

from pathlib import Path


def read_parquet(path: Path, columns: list[str] | None = None):
    import numpy as np
    import pandas as pd
    from pandas.api.types import is_extension_array_dtype

    frame = pd.read_parquet(path, columns=columns)
    for name in frame.columns:
        if is_extension_array_dtype(frame[name].dtype) and type(frame[name].dtype).__module__.startswith("datasets"):
            frame[name] = pd.Series(list(np.asarray(frame[name].array)), index=frame.index, dtype=object)
    return frame


def dense(values):
    """A numeric array from a column of (possibly nested) arrays, as pandas reads list columns."""
    import numpy as np

    if isinstance(values, np.ndarray) and values.dtype == object:
        return np.stack([dense(value) for value in values])
    return np.ascontiguousarray(values)
