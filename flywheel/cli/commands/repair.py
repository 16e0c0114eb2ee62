"""`flywheel datasets repair`: restore versions' damaged or missing files from intact copies."""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path

from flywheel.cli.context import Context
from flywheel.cli.formatting import human_bytes
from flywheel.errors import IntegrityError


def add_repair_verb(verb) -> None:
    repair = verb("repair", "restore the damaged or missing files `verify` finds from an intact copy: another file "
                  "of this store holding the same bytes, or another store (--from, default [remote] path)",
                  "flywheel datasets repair D_uni --from /mnt/team/flywheel", run_repair, True)
    repair.add_argument("references", metavar="REF", nargs="*", help="versions to check (default: all)")
    repair.add_argument("--from", dest="remote", metavar="DIR", type=Path,
                        help="a store to take intact copies from (default: [remote] path in flywheel.toml, if set)")
    repair.add_argument("--dry-run", action="store_true", help="say what would be restored from where; write nothing")
    repair.add_argument("--quick", action="store_true", help="look for damage as `verify --quick` does: only in files "
                        "changed since they were last found intact")
    repair.add_argument("--move-extra", metavar="DIR", type=Path, help="move the files no manifest lists out of the "
                        "version folders, into DIR/NAME/v<seq>/... (nothing is deleted)")
    repair.set_defaults(direction="pull")


def run_repair(ctx: Context) -> int:
    from flywheel.cli.transfer import other_end
    from flywheel.store.repair import repair
    from flywheel.store.transfer import open_remote

    configured = ctx.config.remote_root
    root = None
    if ctx.args.remote is not None or configured is not None:
        root = other_end(ctx.args, configured, local=ctx.store.root, other="store", setting="remote.path")
    opened = open_remote(root, create=False, progress=ctx.config.progress) if root is not None else nullcontext()
    with opened as donor:
        report = repair(ctx.store, ctx.args.references, donor=donor, dry_run=ctx.args.dry_run, quick=ctx.args.quick,
                        move_extra_to=ctx.args.move_extra)
    ctx.emit(_json(report), lambda: _print(report, root))
    if not report.ok:
        left = len(report.unrepaired) + len(report.extra)
        raise IntegrityError(f"repair left {left} problem(s) in {ctx.store.root}")
    return 0


def _json(report) -> dict:
    def restoration(r) -> dict:
        return {"sha256": r.sha256, "size": r.size, "files": r.files,
                "from": str(r.source) if r.source is not None else None}

    return {"ok": report.ok, "dry_run": report.dry_run, "versions": report.versions,
            "restored": [restoration(r) for r in report.restored],
            "unrepaired": [restoration(r) for r in report.unrepaired],
            "extra": [{"version": p.version, "path": p.path} for p in report.extra],
            "moved": [{"version": m.version, "path": m.path, "to": str(m.to)} for m in report.moved]}


def _print(report, donor_root: Path | None) -> None:
    verb = "would restore" if report.dry_run else "restored"
    for r in report.restored:
        others = f" (and {len(r.files) - 1} more version file(s) holding it)" if len(r.files) > 1 else ""
        print(f"{verb} {r.files[0]}{others}, {human_bytes(r.size)}, from {r.source}")
    elsewhere = f" or in {donor_root}" if donor_root is not None else ""
    for r in report.unrepaired:
        print(f"cannot restore {r.files[0]}: no intact copy in this store{elsewhere}; give --from a store that "
              "holds the version (one `flywheel datasets push` filled)")
    for p in report.extra:
        print(f"left {p.version}/{p.path} as it is: no manifest lists it (`--move-extra DIR` moves such files out)")
    for m in report.moved:
        print(f"{'would move' if report.dry_run else 'moved'} {m.version}/{m.path}, which no manifest lists, to {m.to}")
    files = sum(len(r.files) for r in report.restored)
    state = "ok" if report.ok else f"{len(report.unrepaired) + len(report.extra)} problem(s) left"
    print(f"checked {len(report.versions)} version(s): {verb} {files} version file(s) ({len(report.restored)} "
          f"distinct content(s)){' (nothing written)' if report.dry_run else ''}; {state}")
