"""`flywheel status`: what the workspace holds, and the work that is still in flight or was cut short.

Read-only: it registers, resumes and removes nothing, and says for each unfinished piece of work the
command that finishes it. Collection sessions, training runs and `flywheel iterate` turns each leave a
record on disk while they run (a journal, checkpoints, a turn record); one whose process is gone is
listed as interrupted. A running `flywheel eval` is listed too (it has nothing to resume).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flywheel.locks import is_held
from flywheel.store.layout import FRAMES_FOLDER, frame_files
from flywheel.store.store import Store


@dataclass(frozen=True)
class Unfinished:
    """One piece of work in flight (`running`) or cut short (`interrupted`), and how to finish it."""

    kind: str  # session, training, turn, evaluation
    state: str  # running, interrupted
    what: str
    finish: str
    path: str
    bytes: int = 0  # what it keeps on disk (a training run's checkpoints)


@dataclass(frozen=True)
class WorkspaceStatus:
    datasets: int
    versions: int
    bytes: int
    policies: int
    policy_versions: int
    policy_bytes: int
    unfinished: list[Unfinished] = field(default_factory=list)
    frame_cache_bytes: int = 0  # frames decoded for training, in the store's cache
    frame_cache_limit: int | None = None  # cache.frames_limit (None: no bound)

    def to_json(self) -> dict[str, Any]:
        return {"datasets": self.datasets, "versions": self.versions, "bytes": self.bytes, "policies": self.policies,
                "policy_versions": self.policy_versions, "policy_bytes": self.policy_bytes,
                "frame_cache_bytes": self.frame_cache_bytes, "frame_cache_limit": self.frame_cache_limit,
                "unfinished": [vars(u) for u in self.unfinished]}


def workspace_status(store: Store, policies_root: Path) -> WorkspaceStatus:
    from flywheel.policies.registry import PolicyRegistry

    versions = store.catalog.versions()
    policies = PolicyRegistry(policies_root).versions()
    names = {version.id: str(version.key) for version in versions}
    unfinished = [*_sessions(store), *_training_runs(Path(policies_root), names), *_turns(Path(policies_root)),
                  *_evaluations(Path(policies_root))]
    return WorkspaceStatus(datasets=len({v.name for v in versions}), versions=len(versions),
                           bytes=sum(v.bytes for v in versions), policies=len({p.name for p in policies}),
                           policy_versions=len(policies), policy_bytes=sum(p.bytes for p in policies),
                           unfinished=unfinished, frame_cache_bytes=_frame_cache_bytes(store),
                           frame_cache_limit=store.frame_cache_limit)


def _frame_cache_bytes(store: Store) -> int:
    return sum(size for _, size, _ in frame_files(store.cache / FRAMES_FOLDER))


def _sessions(store: Store) -> list[Unfinished]:
    from flywheel.rig.journal import sessions_on_disk

    return [Unfinished("session", "running" if session.running else "interrupted",
                       f"collection into {session.into}: {session.episodes} finished "
                       f"episode{'s' if session.episodes != 1 else ''}",
                       "wait for it to end (it registers its episodes)" if session.running else
                       "`flywheel datasets recover` (or the next collect or iterate) registers them as a version "
                       f"of {session.into}", str(session.path))
            for session in sessions_on_disk(store)]


def _training_runs(policies_root: Path, names: dict[str, str]) -> list[Unfinished]:
    from flywheel.policies.registry import folder_bytes
    from flywheel.train import LATEST, RUN_FILE, RUNS, run_lock

    found = []
    for run in sorted((policies_root / RUNS).iterdir()) if (policies_root / RUNS).is_dir() else ():
        pointer = run / LATEST
        if not pointer.is_file():
            continue
        checkpoint = run / pointer.read_text(encoding="utf-8").strip()
        step = _json(checkpoint / "logs.json").get("step", "?")
        identity = _json(checkpoint / RUN_FILE)  # empty for runs interrupted before runs recorded it
        into = identity.get("into", run.name.rpartition("-")[0])
        size = folder_bytes(run)
        if is_held(run_lock(run)):
            found.append(Unfinished("training", "running", f"{identity.get('recipe', 'a run')} into {into}: "
                                    f"checkpoint at step {step}", f"wait for it (it registers the next {into})",
                                    str(run), size))
        elif not identity:
            found.append(Unfinished("training", "interrupted", f"a run into {into} (settings not recorded): "
                                    f"checkpoint at step {step}", f"flywheel train RECIPE --data REF --into {into} "
                                    "--resume, with that run's settings", str(run), size))
        else:
            found.append(_resumable(run, identity, names, into=into, step=step, size=size))
    return found


def _resumable(run: Path, identity: dict[str, Any], names: dict[str, str], *, into: str, step: Any,
               size: int) -> Unfinished:
    data = names.get(identity.get("data", ""), "(a version no longer in this store)")
    flags = "".join(f" --{flag} {identity[key]}" for key, flag in
                    (("batch_size", "batch-size"), ("seed", "seed"), ("learning_rate", "lr"), ("device", "device"),
                     ("tactile", "tactile-encoder"), ("pretrained", "pretrained"))
                    if identity.get(key) is not None)
    flags += "".join(f" --set {key}={json.dumps(value)}" for key, value in identity.get("options", []))
    return Unfinished("training", "interrupted", f"{identity['recipe']} into {into} on {data}: checkpoint at step "
                      f"{step}", f"flywheel train {identity['recipe']} --data {data} --into {into}{flags} "
                      f"--steps {identity.get('steps', 'N')} --resume", str(run), size)


def _json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def _turns(policies_root: Path) -> list[Unfinished]:
    from flywheel.iteration import LOCK, STAGES, unfinished_turns

    found, unreadable = [], []
    for turn in unfinished_turns(policies_root, unreadable=unreadable):
        following = next(stage for stage in STAGES if stage not in turn.done)
        running = is_held(turn.path.parent / LOCK)
        found.append(Unfinished("turn", "running" if running else "interrupted",
                                f"flywheel iterate from {turn.plan.policy}: next stage {following}",
                                "wait for it" if running else f"flywheel iterate {turn.plan.policy}", str(turn.path)))
    return found + [Unfinished("turn", "interrupted", f"unreadable record ({why})", "remove it", str(record))
                    for record, why in unreadable]


def _evaluations(policies_root: Path) -> list[Unfinished]:
    from flywheel.rig.evaluate import live_evaluation_marks

    return [Unfinished("evaluation", "running", f"flywheel eval of {label}",
                       f"wait for it to end (`flywheel policies rm {label}` is refused meanwhile)", str(mark))
            for label, mark in live_evaluation_marks(policies_root)]
