"""A saved policy's config.json read into its LeRobot config class, leaving nothing behind in the temp folder.

LeRobot 0.4.4's `PreTrainedConfig.from_pretrained` parses the file twice, the second time from a
`NamedTemporaryFile(delete=False)` that it never removes: every policy load (each evaluation worker, each
corrective session, each check of `--set`) left a JSON file in the temp folder, about a thousand per test run.
Its first parse already gives the config (the second only applies command-line overrides, which Flywheel
never passes), so that is the one made here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from flywheel.errors import IntegrityError

CONFIG = "config.json"


def read_policy_config(config_file: Path) -> Any:
    """The `PreTrainedConfig` subclass instance `config_file` describes (its `type` picks the class)."""
    import draccus
    from draccus.utils import DraccusException
    from lerobot.configs.policies import PreTrainedConfig

    try:
        with draccus.config_type("json"):
            return draccus.parse(PreTrainedConfig, str(config_file), args=[])
    except (OSError, ValueError, DraccusException) as error:
        raise _unreadable(config_file, error) from None


def read_config_fields(config_file: Path) -> dict[str, Any]:
    """config.json as plain JSON (what it names, without importing LeRobot), refused as `read_policy_config`
    refuses it where it is not an object."""
    try:
        fields = json.loads(Path(config_file).read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise _unreadable(config_file, error) from None
    if not isinstance(fields, dict):
        kind = {list: "an array", str: "a string", bool: "a boolean", type(None): "null"}.get(type(fields), "a number")
        raise _unreadable(config_file, ValueError(f"{kind}, not a JSON object"))
    return fields


def _unreadable(config_file: Path, error: Exception) -> IntegrityError:
    reason = str(error).splitlines()[0] if str(error) else type(error).__name__
    return IntegrityError(f"{config_file}: not a readable policy config ({reason}); bring the version back with "
                          "`flywheel policies pull`, or retrain it")
