"""`flywheel import --workers N`: N forked processes import their share of the files at once, each into a
dataset part of its own, and the parts become one version with the episodes in the files' order.

Decoding messages and encoding video are Python and codec work bound to one core each; files are
independent, so a process per share scales with cores. Each process skips, undecoded, the files the version
added to holds and repeats among its own files, as one import does; a file repeating one of another share is
imported there and then left out, so the version is the one a single process makes. Processes touch only
their part folder, never the store's catalog.
"""

from __future__ import annotations

import multiprocessing
import pickle
import queue
from pathlib import Path
from typing import Any

from flywheel.algebra.append import WrittenPart
from flywheel.errors import FlywheelError
from flywheel.importers.known import recording_size


def share_files(paths: list[Path], workers: int) -> list[list[Path]]:
    """The files in at most `workers` runs of consecutive files of about equal bytes (a file goes to the share its
    middle byte falls in). Consecutive runs keep the
    output's episodes in the parts' order, so the first part's data files come out as written and are linked
    rather than rewritten."""
    sizes = [recording_size(path) or 0 for path in paths]
    target = sum(sizes) / max(1, workers)
    shares: list[list[Path]] = [[]]
    load = 0
    for path, size in zip(paths, sizes):
        if shares[-1] and load + size / 2 > target * len(shares) and len(shares) < workers:
            shares.append([])
        shares[-1].append(path)
        load += size
    return shares


def import_in_parallel(job, paths: list[Path], root: Path, *, workers: int):
    """(parts, report) of importing `paths` with `workers` processes, each into a folder under `root`; the
    report lists files in the given order. A bad file (without `skip_bad`) stops every process and raises."""
    from flywheel.importers.run import ImportReport

    shares = share_files(paths, workers)
    context = multiprocessing.get_context("fork")  # the job (its mapping, an opener) is inherited, not pickled
    stop, results = context.Event(), context.Queue()
    processes = [context.Process(target=_worker_main, args=(job, share, root / f"part-{w}", stop, results, w),
                                 daemon=True) for w, share in enumerate(shares)]
    for process in processes:
        process.start()
    done: dict[int, tuple[WrittenPart | None, Any]] = {}
    try:
        while len(done) < len(processes):
            try:
                worker, kind, payload = results.get(timeout=0.5)
            except queue.Empty:
                _check_alive(processes, done)
                continue
            if kind == "error":
                stop.set()
                raise payload
            done[worker] = payload
    finally:
        stop.set()
        for process in processes:
            process.join(timeout=60)
            if process.is_alive():
                process.terminate()
    parts = [done[w][0] for w in sorted(done) if done[w][0] is not None]
    report = ImportReport()
    for name in ("imported", "skipped", "bad", "recovered"):
        getattr(report, name).extend(item for w in sorted(done) for item in getattr(done[w][1], name))
    _skip_repeats_across_shares(parts, report, added_to=str(job.latest.key) if job.latest else job.into)
    position = {str(path): i for i, path in enumerate(paths)}
    for name in ("imported", "skipped", "bad", "recovered"):
        getattr(report, name).sort(key=lambda item: position[item if isinstance(item, str) else item[0]])
    return parts, report


def _skip_repeats_across_shares(parts: list[WrittenPart], report, *, added_to: str) -> None:
    """A file whose content another share imported first is skipped as one process would have (its episodes
    are left out of the version): each share found repeats among its own files only."""
    hashes: dict[str, str] = {}
    episodes: dict[str, int] = {}
    for part in parts:
        for metadata in part.metadata:
            hashes[metadata["source_file"]] = metadata["source_hash"]
            episodes[metadata["source_file"]] = episodes.get(metadata["source_file"], 0) + 1
    first: dict[str, str] = {}
    for file in list(report.imported):
        earlier = first.setdefault(hashes[file], file)
        if earlier != file:
            report.imported.remove(file)
            report.skipped.append((file, f"already imported into {added_to} (from {earlier})"))
    report.episodes = sum(episodes[file] for file in report.imported)


def _check_alive(processes, done) -> None:
    for worker, process in enumerate(processes):
        if worker not in done and process.exitcode is not None:
            raise FlywheelError(f"import worker {worker} died (exit code {process.exitcode}) before it finished; "
                                "nothing was registered (run the import again, or with fewer --workers)")


def _worker_main(job, share: list[Path], root: Path, stop, results, worker: int) -> None:
    from flywheel.algebra.append import inspected
    from flywheel.importers.run import import_files

    try:
        part, report = import_files(job, share, root, should_stop=stop.is_set, one_of_several=True)
        if part is not None:  # inspected here, in parallel
            part = inspected(part)
        results.put((worker, "done", (part, report)))
    except BaseException as error:  # noqa: BLE001 - said to the parent, which stops the others
        results.put((worker, "error", error if _picklable(error) else FlywheelError(str(error))))
    finally:
        results.close()
        results.join_thread()  # what was put reaches the parent before this process ends


def _picklable(error: BaseException) -> bool:
    try:
        pickle.loads(pickle.dumps(error))
    except Exception:  # noqa: BLE001 - any failure to round-trip
        return False
    return True
