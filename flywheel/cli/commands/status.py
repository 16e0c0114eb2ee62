"""`flywheel status`: the workspace's datasets and policies, and the work in flight or cut short."""

from __future__ import annotations

from flywheel.cli.context import Context
from flywheel.cli.parsing import add_command


def register(subparsers, common) -> None:
    cmd = add_command(subparsers, "status", help="what the workspace holds, and collection sessions, training runs "
                      "and iterate turns that are running or were interrupted (with the command that finishes each)",
                      example="flywheel status --json", common=common, json_output=True)
    cmd.set_defaults(handler=run_status)


def run_status(ctx: Context) -> int:
    from flywheel.cli.formatting import human_bytes
    from flywheel.status import workspace_status

    status = workspace_status(ctx.store, ctx.config.policies_root)

    def human() -> None:
        print(f"datasets  {status.datasets} ({_versions(status.versions)}, {human_bytes(status.bytes)})  {ctx.store.root}")
        print(f"policies  {status.policies} ({_versions(status.policy_versions)}, {human_bytes(status.policy_bytes)})  "
              f"{ctx.config.policies_root}")
        if status.frame_cache_bytes or status.frame_cache_limit is not None:
            bound = ("no bound (cache.frames_limit)" if status.frame_cache_limit is None
                     else f"at most {human_bytes(status.frame_cache_limit)} (cache.frames_limit)")
            print(f"frames    {human_bytes(status.frame_cache_bytes)} decoded for training, {bound}")
        if not status.unfinished:
            print("nothing running or interrupted")
        for item in status.unfinished:
            kept = f" ({human_bytes(item.bytes)})" if item.bytes else ""
            print(f"{item.kind:<9} {item.state}: {item.what}\n          -> {item.finish}\n          at {item.path}{kept}")

    ctx.emit(status.to_json(), human)
    return 0


def _versions(count: int) -> str:
    return f"{count} version{'' if count == 1 else 's'}"
