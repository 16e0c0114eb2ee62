"""Flywheel: a data-flywheel tool for dexterous robot learning, centred on a versioned dataset store.

The Python API (`flywheel.api`) is importable from here: `flywheel.lerobot_dataset("D_uni@v2")`,
`flywheel.episodes("D_*", where=...)`, `flywheel.dataset_path(...)`, `flywheel.open_store()`, ...
"""

__version__ = "0.1.0"

API = ("open_store", "open_policies", "dataset_path", "lerobot_dataset", "episodes", "policy_path")
__all__ = ["__version__", *API]


def __getattr__(name: str):
    # loaded on first use: `flywheel --version` and the reading commands stay free of the store's imports
    if name in API:
        from flywheel import api

        return getattr(api, name)
    raise AttributeError(f"module 'flywheel' has no attribute {name!r}")
