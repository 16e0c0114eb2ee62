"""LeRobot's own statistics code, imported without the 4 s its module's one import costs.

`lerobot.datasets.compute_stats` (get_feature_stats, RunningQuantileStats, aggregate_feature_stats,
sample_indices: numpy only) imports a single name from `lerobot.datasets.utils`, the image loader
`load_image_as_numpy`; that module imports torch, torchvision and HF datasets at its top, about 4 of
the 8 s a `flywheel merge` took here. Every derived version's statistics come from compute_stats, so it
is loaded with a stand-in for that one name, which imports the real loader only if it is ever called.
The stand-in is gone from `sys.modules` as soon as compute_stats holds it: a later `import
lerobot.datasets.utils` (LeRobotDataset, training) gets the real module, and compute_stats is LeRobot's
code, unchanged. Where the real module is already loaded, or compute_stats ever asks for more than that
name, it is imported the ordinary way.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import Any

_MODULE = "lerobot.datasets.compute_stats"
_UTILS = "lerobot.datasets.utils"


def compute_stats() -> types.ModuleType:
    """LeRobot's `lerobot.datasets.compute_stats` module."""
    if _MODULE in sys.modules or _UTILS in sys.modules:
        return importlib.import_module(_MODULE)
    stand_in = types.ModuleType(_UTILS, "stands in for lerobot.datasets.utils while compute_stats is imported")
    stand_in.load_image_as_numpy = _load_image_as_numpy
    sys.modules[_UTILS] = stand_in
    try:
        return importlib.import_module(_MODULE)
    except ImportError:  # another LeRobot whose compute_stats needs more of utils: import it for real
        sys.modules.pop(_MODULE, None)
        _forget(stand_in)
        return importlib.import_module(_MODULE)
    finally:
        _forget(stand_in)


def _forget(stand_in: types.ModuleType) -> None:
    if sys.modules.get(_UTILS) is stand_in:
        del sys.modules[_UTILS]
    package = sys.modules.get("lerobot.datasets")
    if package is not None and getattr(package, "utils", None) is stand_in:
        delattr(package, "utils")


def _load_image_as_numpy(*args: Any, **kwargs: Any) -> Any:
    from lerobot.datasets.utils import load_image_as_numpy

    return load_image_as_numpy(*args, **kwargs)
