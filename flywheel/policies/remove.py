"""`policies rm`: remove a trained policy version; its number is retired, never given to other weights.

Evaluation reports, iteration records and collected datasets' lineage name policies by `NAME@vN`, so a
removed number that came back for a later training would make them name weights they never saw. The
numbers removed are kept in `NAME/.retired` (`PolicyRegistry.retire`), which registration reads, each with
a fingerprint of its files: a pull may bring those same files back to their number, and no others.
"""

from __future__ import annotations

import os
import shutil
import uuid

from flywheel.errors import ConflictError
from flywheel.lineage import policies_in, policies_named
from flywheel.policies.registry import PolicyRegistry, PolicyVersion, fingerprint, registered_files
from flywheel.policies.tags import read_tags
from flywheel.store.store import Store

TRASH = ".trash"


def policy_uses(store: Store, registry: PolicyRegistry, version: PolicyVersion) -> list[str]:
    """What still names this policy version: dataset versions collected with it, collection sessions running
    with it or cut short (the next collect registers their episodes), evaluations running it, unfinished
    iterate turns."""
    from flywheel.iteration import unfinished_turns
    from flywheel.rig.evaluate import running_evaluations
    from flywheel.rig.journal import sessions_on_disk

    uses = [f"{dataset.key} was collected with it" for dataset in store.catalog.versions()
            if version.label in policies_named(dataset)]
    for session in sessions_on_disk(store):
        if version.label in policies_in(session.record.get("operation", ""), session.record.get("params", {})):
            uses.append(f"the {'running' if session.running else 'interrupted'} collection into {session.into} "
                        f"({session.path}) acts with it" + ("" if session.running else
                                                            " (`flywheel datasets recover` registers it)"))
    evaluations = running_evaluations(registry.root, version.label)
    if evaluations:
        uses.append(f"{evaluations} running evaluation(s) (`flywheel eval`) drive it")
    for turn in unfinished_turns(registry.root, version.name):
        if version.label in (turn.plan.policy, turn.done.get("train", {}).get("policy")):
            uses.append(f"the unfinished turn {turn.path} uses it (finish it: flywheel iterate {turn.plan.policy})")
    return uses


def remove_policy(store: Store, registry: PolicyRegistry, reference: str, *, force: bool = False) -> PolicyVersion:
    """Remove one policy version; refused while it is tagged, and while a dataset's lineage or an unfinished
    turn names it unless `force` (lineage then marks it as not in this workspace)."""
    version = registry.resolve(reference)
    uses = policy_uses(store, registry, version)
    if uses and not force:
        more = f" (and {len(uses) - 1} more)" if len(uses) > 1 else ""
        raise ConflictError(f"{version.label} is still named: {uses[0]}{more}; --force removes it all the same "
                            "(lineage then shows it as missing)")
    # so the same weights, and only they, may come back to it: those registered, even where these are damaged
    files = fingerprint(registered_files(version))
    doomed = registry.root / TRASH / uuid.uuid4().hex
    with registry.locked():
        if not version.path.is_dir():
            return version  # removed by another process while this one checked
        # as for datasets, --force does not lift this: a tag is a name someone still reaches the version by
        tags = sorted(tag for tag, seq in read_tags(registry.root, version.name).items() if seq == version.seq)
        if tags:
            raise ConflictError(f"{version.label} is tagged ({', '.join(tags)}); untag it first: "
                                f"flywheel policies untag {version.name} {tags[0]}")
        for leftover in (registry.root / TRASH).glob("*"):  # of a removal cut short before it deleted them
            shutil.rmtree(leftover, ignore_errors=True)
        registry.retire(version.name, version.seq, files)
        doomed.parent.mkdir(exist_ok=True)
        os.rename(version.path, doomed)  # one rename: the version is there, whole, or gone
    shutil.rmtree(doomed, ignore_errors=True)
    return version

