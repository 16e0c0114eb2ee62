"""`flywheel init`: create a workspace (flywheel.toml, datasets/, policies/)."""

from __future__ import annotations

from pathlib import Path

from flywheel.config import CONFIG_FILE, default_config_text, load_config
from flywheel.errors import ConflictError
from flywheel.store.store import Store


def init_workspace(folder: Path) -> Path:
    """Create a workspace in `folder` (created if missing); refuses to overwrite an existing one."""
    folder = Path(folder).absolute()
    if folder.exists() and not folder.is_dir():
        raise ConflictError(f"{folder}: exists and is not a folder")
    config_path = folder / CONFIG_FILE
    if config_path.exists():
        raise ConflictError(f"{config_path}: already a Flywheel workspace; nothing changed")
    folder.mkdir(parents=True, exist_ok=True)
    config_path.write_text(default_config_text(), encoding="utf-8")
    config = load_config(folder, env={})
    config.policies_root.mkdir(parents=True, exist_ok=True)
    Store.open(config.store_root).close()
    return folder
