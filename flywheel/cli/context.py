"""What a command handler gets: parsed arguments plus the workspace, config and store, opened on demand."""

from __future__ import annotations

import json
import os
import sys
from argparse import Namespace
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from flywheel.config import Config, config_here
from flywheel.store.store import Store


@dataclass
class Context:
    """Per-invocation state shared by command handlers."""

    args: Namespace
    env: dict[str, str] = field(default_factory=lambda: dict(os.environ))
    _store: Store | None = None

    @property
    def json(self) -> bool:
        return bool(getattr(self.args, "json", False))

    @property
    def quiet(self) -> bool:
        return bool(getattr(self.args, "quiet", False))

    @cached_property
    def config(self) -> Config:
        return config_here(getattr(self.args, "workspace", None), env=self.env, cwd=Path.cwd(),
                           overrides=self.overrides(), store_given=bool(getattr(self.args, "store", None)))

    def overrides(self) -> dict[str, tuple[Any, str]]:
        """Settings given as flags, with the flag that gave them."""
        found: dict[str, tuple[Any, str]] = {}
        if getattr(self.args, "store", None):
            found["store.path"] = (str(Path(self.args.store).absolute()), "--store")
        if self.quiet:
            found["ui.progress"] = (False, "--quiet")
        return found

    @property
    def store(self) -> Store:
        if self._store is None:
            self._store = Store.of_workspace(self.config, progress=self.config.progress)
        return self._store

    @property
    def opened_store(self) -> bool:
        return self._store is not None

    @property
    def config_loaded(self) -> bool:
        return "config" in self.__dict__  # the cached_property has run

    def close(self) -> None:
        if self._store is not None:
            self._store.close()

    def emit(self, data: Any, human: Callable[[], None]) -> None:
        """Print `data` as JSON under --json, else run the human-readable printer."""
        if self.json:
            json.dump(data, sys.stdout, indent=2, sort_keys=False, default=str)
            sys.stdout.write("\n")
        else:
            human()

    def say(self, text: str) -> None:
        """An informational line for people; silent under --quiet and --json."""
        if not self.quiet and not self.json:
            print(text)
