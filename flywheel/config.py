"""The effective configuration: flywheel.toml, overridden by FLYWHEEL_* variables, overridden by flags."""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flywheel.byte_sizes import parse_byte_size
from flywheel.errors import WorkspaceError

CONFIG_FILE = "flywheel.toml"
WORKSPACE_ENV = "FLYWHEEL_WORKSPACE"
DEFAULTS: dict[str, Any] = {
    "store.path": "datasets",
    "policies.path": "policies",
    "user.name": "",
    "ui.progress": True,
    "remote.path": "",
    "remote.policies": "",
    "cache.frames_limit": "",
}
_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off", ""}


REQUIRED_PATHS = ("store.path", "policies.path")
BYTE_SIZES = ("cache.frames_limit",)


CACHE_ENV = "FLYWHEEL_CACHE_DIR"


def user_cache_dir() -> Path:
    """This user's cache folder for what Flywheel derives outside any workspace ($FLYWHEEL_CACHE_DIR, else
    $XDG_CACHE_HOME/flywheel, else ~/.cache/flywheel)."""
    root = os.environ.get(CACHE_ENV)
    return Path(root) if root else Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "flywheel"


def env_name(key: str) -> str:
    """`store.path` -> `FLYWHEEL_STORE_PATH`."""
    return "FLYWHEEL_" + key.replace(".", "_").upper()


@dataclass(frozen=True)
class Setting:
    """One configuration value and where it came from."""

    key: str
    value: Any
    origin: str


@dataclass(frozen=True)
class Config:
    """A workspace and its effective settings."""

    workspace: Path
    settings: Mapping[str, Setting]

    def value(self, key: str) -> Any:
        return self.settings[key].value

    def _path(self, key: str) -> Path:
        path = Path(os.path.expanduser(str(self.value(key))))
        return path if path.is_absolute() else self.workspace / path

    @property
    def store_root(self) -> Path:
        return self._path("store.path")

    @property
    def policies_root(self) -> Path:
        return self._path("policies.path")

    def _optional_path(self, key: str) -> Path | None:
        return self._path(key) if str(self.value(key)).strip() else None

    @property
    def remote_root(self) -> Path | None:
        """The default store to push to and pull from; None when `remote.path` is empty."""
        return self._optional_path("remote.path")

    @property
    def remote_policies(self) -> Path | None:
        """The default policies folder to push to and pull from; None when `remote.policies` is empty."""
        return self._optional_path("remote.policies")

    @property
    def user(self) -> str:
        return str(self.value("user.name"))

    @property
    def progress(self) -> bool:
        return bool(self.value("ui.progress"))

    @property
    def frame_cache_limit(self) -> int | None:
        """The bytes decoded training frames may take in the store's cache; None: no bound."""
        text = str(self.value("cache.frames_limit")).strip()
        return parse_byte_size(text) if text else None


def find_workspace(start: Path) -> Path | None:
    """The nearest folder at or above `start` holding a flywheel.toml, like git finds .git."""
    start = start.absolute()
    for folder in (start, *start.parents):
        if (folder / CONFIG_FILE).is_file():
            return folder
    return None


def locate_workspace(explicit: str | None, *, env: Mapping[str, str], cwd: Path) -> Path:
    """`--workspace`, else $FLYWHEEL_WORKSPACE, else the nearest flywheel.toml upwards."""
    chosen = explicit or env.get(WORKSPACE_ENV)
    if chosen:
        folder = Path(chosen).expanduser().absolute()
        if not (folder / CONFIG_FILE).is_file():
            source = "--workspace" if explicit else WORKSPACE_ENV
            raise WorkspaceError(f"{folder}: no {CONFIG_FILE} there (from {source}); run `flywheel init {folder}` first")
        return folder
    found = find_workspace(cwd)
    if found is None:
        raise WorkspaceError(
            f"no {CONFIG_FILE} in {cwd.absolute()} or any parent; run `flywheel init` or pass --workspace DIR"
        )
    return found


def config_here(explicit: str | None, *, env: Mapping[str, str], cwd: Path, overrides: Mapping[str, Any],
                store_given: bool) -> Config:
    """The settings a command (or the Python API) run in `cwd` uses: the workspace `locate_workspace` finds, or,
    where there is none and a store folder was named (`store_given`), the defaults with that store."""
    try:
        workspace = locate_workspace(explicit, env=env, cwd=cwd)
    except WorkspaceError:
        if not store_given:
            raise
        workspace = cwd
    return load_config(workspace, env=env, overrides=overrides)


def load_config(workspace: Path, *, env: Mapping[str, str], overrides: Mapping[str, Any] | None = None) -> Config:
    """Combine defaults, the workspace's flywheel.toml, the environment and command-line overrides."""
    settings = {key: Setting(key, value, "default") for key, value in DEFAULTS.items()}
    config_path = workspace / CONFIG_FILE
    for key, value in _read_file(config_path).items():
        settings[key] = Setting(key, _coerce(key, value, origin=str(config_path)), str(config_path))
    for key in DEFAULTS:
        name = env_name(key)
        if name in env:
            settings[key] = Setting(key, _coerce(key, env[name], origin=name), f"env {name}")
    for key, (value, flag) in (overrides or {}).items():
        settings[key] = Setting(key, _coerce(key, value, origin=flag), f"flag {flag}")
    return Config(workspace=workspace, settings=settings)


def _read_file(path: Path) -> dict[str, Any]:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {}
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise WorkspaceError(f"{path}: invalid TOML ({error}); fix or recreate it with `flywheel init`") from None
    flat: dict[str, Any] = {}
    for section, table in data.items():
        if not isinstance(table, dict):
            raise WorkspaceError(f"{path}: '{section}' must be a [section]; known settings: {', '.join(DEFAULTS)}")
        for name, value in table.items():
            key = f"{section}.{name}"
            if key not in DEFAULTS:
                raise WorkspaceError(f"{path}: unknown setting {key!r}; known settings: {', '.join(DEFAULTS)}")
            flat[key] = value
    return flat


def _coerce(key: str, value: Any, *, origin: str) -> Any:
    default = DEFAULTS[key]
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in _TRUE:
            return True
        if text in _FALSE:
            return False
        raise WorkspaceError(f"{origin}: {key} must be true or false, not {value!r}")
    if not isinstance(value, str):
        raise WorkspaceError(f"{origin}: {key} must be a string, not {value!r}")
    if key in BYTE_SIZES and value.strip():
        try:
            parse_byte_size(value)
        except ValueError as invalid:
            raise WorkspaceError(f"{origin}: {key}: {invalid}; empty means no bound") from None
    if key in REQUIRED_PATHS and not value.strip():  # "" named the workspace itself, store and all
        raise WorkspaceError(f"{origin}: {key} is empty; give a folder (the default is {DEFAULTS[key]!r})")
    return value


def default_config_text() -> str:
    """The flywheel.toml that `flywheel init` writes."""
    return (
        "# Flywheel workspace. Every setting can be overridden by FLYWHEEL_<SECTION>_<KEY> and by flags.\n"
        "[store]\n"
        'path = "datasets"      # the versioned dataset store (relative to this file)\n\n'
        "[policies]\n"
        'path = "policies"      # trained policies\n\n'
        "[user]\n"
        'name = ""              # recorded in lineage; empty means the login name\n\n'
        "[ui]\n"
        "progress = true        # progress bars on a terminal\n\n"
        "[remote]\n"
        'path = ""              # the store `datasets push` / `pull` use without --to / --from (e.g. a shared mount)\n'
        'policies = ""          # the policies folder `policies push` / `pull` use without --to / --from\n\n'
        "[cache]\n"
        'frames_limit = ""      # most bytes of frames `train` keeps decoded, e.g. "50GB" (least recently used '
        "go first); empty: no bound\n"
    )
