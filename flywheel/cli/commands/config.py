"""`flywheel config`: the effective configuration and where each value comes from."""

from __future__ import annotations

from flywheel.cli.context import Context
from flywheel.cli.formatting import table
from flywheel.cli.parsing import add_command


def register(subparsers, common) -> None:
    parser = add_command(subparsers, "config", help="print the effective configuration (file < FLYWHEEL_* env < flags)",
                         example="FLYWHEEL_UI_PROGRESS=0 flywheel config --json", common=common, json_output=True)
    parser.set_defaults(handler=run)


def run(ctx: Context) -> int:
    config = ctx.config
    data = {
        "workspace": str(config.workspace),
        "settings": {key: {"value": s.value, "origin": s.origin} for key, s in config.settings.items()},
        "resolved": {"store": str(config.store_root), "policies": str(config.policies_root)},
    }

    def human() -> None:
        print(f"workspace  {config.workspace}")
        rows = [(key, repr(s.value), s.origin) for key, s in config.settings.items()]
        print(table(rows, ("SETTING", "VALUE", "FROM")))

    ctx.emit(data, human)
    return 0
