"""`flywheel collect`: a session of episodes in the rig, registered as one new dataset version.

Workers are processes (one pybullet client each); worker w runs episodes w, w + K, ... and writes its own
dataset part; the parts are joined in episode order. Ctrl-C (or an error) stops the session: the episode in
progress is dropped and the finished ones are registered.
"""

from __future__ import annotations

import multiprocessing
import signal
import threading
import time
import traceback
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

from flywheel.errors import FlywheelError, UsageError
from flywheel.store.records import Lineage
from flywheel.store.refs import validate_name
from flywheel.store.staging import CommitResult, staging
from flywheel.store.store import Store


@dataclass(frozen=True)
class CollectRequest:
    mode: str
    episodes: int
    into: str
    objects: str = "seen"
    scene: str = "random"
    seed: int = 0
    workers: int = 1
    operator: str = "scripted"
    copilot: str | None = None  # default: the mode's
    embodiment: str = "xhand"
    resolution: int = 128
    cameras: tuple[str, ...] = ("left", "right", "wrist")
    occluded: tuple[str, ...] = ()
    renderer: str = "auto"
    max_seconds: float = 25.0
    record_grid: bool = True
    gui: bool = False
    sim: str | None = None
    message: str = ""
    user: str = ""


@dataclass
class EpisodeSummary:
    index: int
    success: bool
    reason: str
    frames: int
    wall_s: float
    operator_active_s: float


@dataclass
class SessionReport:
    commit: CommitResult | None = None
    episodes: list[EpisodeSummary] = field(default_factory=list)
    wall_s: float = 0.0
    renderer: str | None = None
    interrupted: bool = False
    error: str | None = None

    @property
    def successes(self) -> int:
        return sum(e.success for e in self.episodes)

    @property
    def frames(self) -> int:
        return sum(e.frames for e in self.episodes)

    def summary(self) -> dict[str, Any]:
        hours = self.wall_s / 3600 if self.wall_s else None
        return {"episodes": len(self.episodes), "successes": self.successes,
                "success_rate": self.successes / len(self.episodes) if self.episodes else None,
                "demos_per_hour": len(self.episodes) / hours if hours else None,
                "successful_demos_per_hour": self.successes / hours if hours else None,
                "operator_active_s": round(sum(e.operator_active_s for e in self.episodes), 2),
                "frames": self.frames, "frames_per_second": self.frames / self.wall_s if self.wall_s else None,
                "wall_s": round(self.wall_s, 2), "renderer": self.renderer, "interrupted": self.interrupted,
                "error": self.error,
                "version": self.commit.version.key if self.commit else None}


def validate_request(request: CollectRequest) -> None:
    from flywheel.rig.cameras import CameraSetup
    from flywheel.rig.copilots import make_copilot
    from flywheel.rig.embodiment import embodiment
    from flywheel.rig.modes import mode
    from flywheel.rig.objects import load_object_set
    from flywheel.rig.operators import operator_kind
    from flywheel.rig.scenes import SCENES

    validate_name(request.into)
    mode(request.mode)
    embodiment(request.embodiment)
    if request.episodes < 1:
        raise UsageError(f"--episodes {request.episodes}: collect at least one episode")
    if request.workers < 1:
        raise UsageError(f"--workers {request.workers}: at least one worker")
    if request.scene not in SCENES:
        raise UsageError(f"unknown scene {request.scene!r}; choose one of {', '.join(SCENES)}")
    if request.workers > 1 and operator_kind(request.operator) != "scripted":
        raise UsageError(f"--workers {request.workers}: only the scripted operator can run several rigs at once")
    CameraSetup(request.resolution, request.cameras, frozenset(request.occluded), request.renderer)
    load_object_set(request.objects, sim=Path(request.sim) if request.sim else None)
    make_copilot(request.copilot or mode(request.mode).default_copilot)
    operator_kind(request.operator)  # the operator itself opens sockets or the terminal: built by the worker


def collect(store: Store, request: CollectRequest, *, on_episode: Callable[[EpisodeSummary], None] | None = None
            ) -> SessionReport:
    """Run the session and register what was recorded (also after Ctrl-C); raises only when nothing was."""
    validate_request(request)
    report = SessionReport()
    latest = store.catalog.latest(request.into)
    started = time.perf_counter()
    with staging(store) as area:
        order = None
        if request.workers == 1:
            with _stop_on_ctrl_c(report) as stop:
                part = _run_inline(request, area.path, report, on_episode, stop)
            parts = [part] if part is not None else []
        else:
            parts, order = _run_workers(request, area.path, report, on_episode)
        report.wall_s = time.perf_counter() - started
        if not parts:
            raise FlywheelError(report.error or "the session recorded no episode; nothing was created")
        lineage = Lineage(operation="collect", params={k: v for k, v in asdict(request).items()
                                                          if k not in ("message", "user", "gui")},
                          message=request.message, user=request.user)
        from flywheel.algebra.append import commit_episodes

        report.commit = commit_episodes(store, area, parts, latest=latest, into=request.into, lineage=lineage,
                                        order=order)
    return report


@contextmanager
def _stop_on_ctrl_c(report: SessionReport) -> Iterator[threading.Event]:
    """An event that Ctrl-C sets (instead of raising) while the session runs in the main thread."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(*_) -> None:
        stop.set()
        report.interrupted = True

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_inline(request, root: Path, report: SessionReport, on_episode, stop: threading.Event):
    """One worker in this process; Ctrl-C ends the session after dropping the episode in progress."""
    from flywheel.rig.worker import run_part

    result = run_part(request, list(range(request.episodes)), root, should_stop=stop.is_set,
                      on_episode=lambda s: (report.episodes.append(s), on_episode and on_episode(s)),
                      catch_interrupt=True)
    report.renderer, report.interrupted = result.renderer, report.interrupted or result.interrupted
    report.error = result.error
    return result.part


def _run_workers(request, root: Path, report: SessionReport, on_episode):
    import lerobot.datasets.video_utils  # noqa: F401 - imported once here, shared by the forked workers

    context = multiprocessing.get_context("fork")
    stop = context.Event()
    results = context.Queue()
    processes = []
    for worker in range(request.workers):
        indices = list(range(worker, request.episodes, request.workers))
        if not indices:
            continue
        process = context.Process(target=_worker_main, args=(request, indices, root / f"part-{worker}", stop, results),
                                  daemon=True)
        process.start()
        processes.append(process)
    parts, finished = {}, 0
    previous = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, lambda *_: (stop.set(), setattr(report, "interrupted", True)))
    try:
        while finished < len(processes):
            kind, payload = results.get()
            if kind == "episode":
                report.episodes.append(payload)
                if on_episode:
                    on_episode(payload)
            elif kind == "done":
                finished += 1
                worker_result = payload
                report.renderer = report.renderer or worker_result.renderer
                report.error = report.error or worker_result.error
                if worker_result.part is not None:
                    parts[worker_result.first_index] = worker_result.part
    finally:
        signal.signal(signal.SIGINT, previous)
        for process in processes:
            process.join()
    report.episodes.sort(key=lambda e: e.index)
    return _in_episode_order(parts)


def _in_episode_order(parts: dict[int, Any]) -> tuple[list, list[tuple[int, int]]]:
    """The workers' parts and the (part, episode) order that puts their interleaved episodes in session order."""
    listed = [parts[key] for key in sorted(parts)]
    by_index = {metadata["session_episode"]: (p, position)
                for p, part in enumerate(listed) for position, metadata in enumerate(part.metadata)}
    return listed, [by_index[index] for index in sorted(by_index)]


def _worker_main(request, indices, root, stop, results) -> None:
    from flywheel.rig.worker import WorkerResult, run_part

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent turns Ctrl-C into `stop`
    try:
        result = run_part(request, indices, root, should_stop=stop.is_set,
                          on_episode=lambda s: results.put(("episode", s)), catch_interrupt=False)
    except BaseException as error:  # noqa: BLE001 - reported to the parent, which registers the other parts
        result = WorkerResult(part=None, renderer=None, interrupted=False, first_index=indices[0],
                              error=f"worker {indices[0]}: {error}" if isinstance(error, FlywheelError)
                              else f"worker {indices[0]}: {traceback.format_exc().strip().splitlines()[-1]}")
    results.put(("done", result))
