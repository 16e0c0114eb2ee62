"""`flywheel collect`: a session of episodes in the rig, registered as one new dataset version.

Workers are processes (one pybullet client each); worker w runs episodes w, w + K, ... and writes each
finished episode into the session's journal (`flywheel.rig.journal`); the parts are joined in episode order.
Ctrl-C (or an error) stops the session: the episode in progress is dropped and the finished ones are
registered; if the session process itself dies, the next session registers them.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import threading
import time
import traceback
import uuid
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

from flywheel.disk_space import disk_full, is_out_of_space
from flywheel.errors import ConflictError, FlywheelError, UsageError
from flywheel.rig.modes import DEFAULT_TAKEOVER_S, mode
from flywheel.store.records import Lineage
from flywheel.store.refs import validate_name
from flywheel.store.staging import CommitResult, crashpoint, staging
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
    resolution: int | None = None  # camera images are PX x PX; default: the policy's in corrective mode, else 128
    cameras: tuple[str, ...] = ("left", "right", "wrist")
    occluded: tuple[str, ...] = ()
    renderer: str = "auto"
    video_codec: str | None = None  # default: what NAME's latest version holds, else DEFAULT_VIDEO_CODEC
    max_seconds: float = 25.0
    record_grid: bool = True
    gui: bool = False
    sim: str | None = None
    policies: str | None = None  # where policies (--policy, --copilot lstm:NAME) are looked up
    policy: str | None = None  # corrective mode: the trained policy that drives until the corrector takes over
    takeover_after: float | None = None  # corrective mode: the policy's time alone (simulated s; default 20)
    disturbance_m: float = 0.0  # DART: the executed arm target's offset during the reach (flywheel.rig.disturbance)
    message: str = ""
    user: str = ""


# The rig records H.264 unless told otherwise: a worker's encoders then cost a fifth of its own CPU instead
# of two fifths (README, Performance); `--video-codec av1` records LeRobot's default.
DEFAULT_VIDEO_CODEC = "h264"


@dataclass
class EpisodeSummary:
    index: int
    success: bool
    reason: str
    frames: int
    wall_s: float
    operator_active_s: float
    takeover: str | None = None  # corrective sessions: the watch's rule that handed over (None: the policy finished)


@dataclass
class SessionReport:
    commit: CommitResult | None = None
    episodes: list[EpisodeSummary] = field(default_factory=list)
    wall_s: float = 0.0
    renderer: str | None = None
    interrupted: bool = False
    error: str | None = None
    recovered: list[CommitResult] = field(default_factory=list)  # interrupted sessions registered first
    mode_policy_drives: bool = False  # a corrective session: its summary says what the policy did alone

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
                "error": self.error, "corrective": self.corrective(),
                "version": str(self.commit.version.key) if self.commit else None}

    def corrective(self) -> dict[str, Any] | None:
        """What the policy of a corrective session did alone and what the corrections added; None otherwise."""
        if not self.mode_policy_drives:
            return None
        taken = [e for e in self.episodes if e.takeover is not None]
        rules = sorted({e.takeover for e in taken})
        return {"policy_successes": sum(e.success for e in self.episodes if e.takeover is None),
                "taken_over": len(taken), "corrected_successes": sum(e.success for e in taken),
                "takeovers": {rule: sum(e.takeover == rule for e in taken) for rule in rules}}


DEFAULT_RESOLUTION = 128
LEARNED_COPILOTS = ("lstm", "vla")  # copilots that are trained policies, named as KIND:POLICY[@vN]


def resolved(request: CollectRequest) -> CollectRequest:
    """`request` with its defaults settled: a learned copilot and, in corrective mode, the policy pinned to
    their exact versions (the lineage and every episode name them); the resolution, unless given, the
    policy's, else 128 px."""
    kind, _, argument = (request.copilot or "").partition(":")
    if kind in LEARNED_COPILOTS and argument and request.policies:
        from flywheel.policies.registry import PolicyRegistry

        label = PolicyRegistry(Path(request.policies)).resolve(argument).label
        request = replace(request, copilot=f"{kind}:{label}")
    if mode(request.mode).policy_drives and request.policy and request.policies:
        from flywheel.rig.policy_driver import driver_spec

        spec = driver_spec(Path(request.policies), request.policy)
        return replace(request, policy=spec.label,
                       resolution=spec.resolution if request.resolution is None else request.resolution,
                       takeover_after=DEFAULT_TAKEOVER_S if request.takeover_after is None else request.takeover_after)
    return request if request.resolution is not None else replace(request, resolution=DEFAULT_RESOLUTION)


def validate_request(request: CollectRequest) -> None:
    from flywheel.rig.cameras import CameraSetup
    from flywheel.rig.copilots import make_copilot
    from flywheel.rig.disturbance import check_disturbance
    from flywheel.rig.embodiment import embodiment
    from flywheel.rig.episode import check_time_limit
    from flywheel.rig.objects import load_object_set
    from flywheel.rig.operators import operator_kind
    from flywheel.rig.scenes import SCENES, check_seed
    from flywheel.video_codecs import video_codec

    validate_name(request.into)
    mode(request.mode)
    embodiment(request.embodiment)
    if request.episodes < 1:
        raise UsageError(f"--episodes {request.episodes}: collect at least one episode")
    if request.workers < 1:
        raise UsageError(f"--workers {request.workers}: at least one worker")
    check_seed(request.seed)
    check_time_limit(request.max_seconds)
    check_disturbance(request.disturbance_m, floating_hand=mode(request.mode).floating_hand)
    if request.scene not in SCENES:
        raise UsageError(f"unknown scene {request.scene!r}; choose one of {', '.join(SCENES)}")
    if request.gui and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UsageError("--gui needs a display and DISPLAY is not set; run without --gui (headless) or set DISPLAY")
    if request.gui and request.workers > 1:
        raise UsageError(f"--gui with --workers {request.workers}: one window shows one rig; use --workers 1")
    if request.workers > 1 and operator_kind(request.operator) != "scripted":
        raise UsageError(f"--workers {request.workers}: only the scripted operator can run several rigs at once")
    CameraSetup(request.resolution, request.cameras, frozenset(request.occluded), request.renderer)
    if request.video_codec is not None:
        video_codec(request.video_codec)
    load_object_set(request.objects, sim=Path(request.sim) if request.sim else None)
    if request.policies:  # registered before the workers fork, so they see it too
        from flywheel.rig.copilots import register_copilot
        from flywheel.rig.learned import lstm_copilot_factory, vla_copilot_factory

        register_copilot("lstm", lstm_copilot_factory(Path(request.policies)))
        register_copilot("vla", vla_copilot_factory(Path(request.policies)))
    make_copilot(request.copilot or mode(request.mode).default_copilot)
    operator_kind(request.operator)  # the operator itself opens sockets or the terminal: built by the worker
    validate_policy(request)


def validate_policy(request: CollectRequest) -> None:
    """A corrective session names a policy that can drive this rig as it records; no other mode takes one."""
    from flywheel.rig.takeover import check_budget

    if not mode(request.mode).policy_drives:
        if request.policy is not None:
            raise UsageError(f"--policy {request.policy}: only --mode corrective runs a policy; drop --policy or "
                             "collect with --mode corrective")
        if request.takeover_after is not None:
            raise UsageError(f"--takeover-after {request.takeover_after:g}: only --mode corrective hands over from a "
                             "policy; drop --takeover-after or collect with --mode corrective")
        return
    if request.policy is None:
        raise UsageError("--mode corrective needs the policy to correct: add --policy NAME[@vN] (a uni or uni-ahfe "
                         "policy, see `flywheel policies list`)")
    if not request.policies:
        raise UsageError("--mode corrective: no policy registry given; run inside a workspace or give --workspace")
    check_budget(request.takeover_after)
    from flywheel.rig.policy_driver import driver_spec

    spec = driver_spec(Path(request.policies), request.policy)
    missing = [camera for camera in spec.cameras if camera not in request.cameras]
    if missing:
        raise UsageError(f"--policy {spec.label} reads camera {missing[0]!r}, which this session does not record "
                         f"(it records {', '.join(request.cameras)})")
    if request.resolution != spec.resolution:
        raise UsageError(f"--resolution {request.resolution}: policy {spec.label} reads {spec.resolution} px images; "
                         f"collect with --resolution {spec.resolution} (or leave it out)")


def refuse_unappendable(store: Store, request: CollectRequest) -> set[str]:
    """Before any episode runs: refuse a session into an existing NAME whose latest version has other features
    (another resolution, camera set, hand, mode or Flywheel version) or another video codec, which could not be
    appended at the end. Returns that version's video codecs (none for a new NAME)."""
    from flywheel.algebra.compat import feature_difference
    from flywheel.lerobot_info import DEFAULT_FEATURES
    from flywheel.rig.cameras import CameraSetup
    from flywheel.rig.embodiment import embodiment
    from flywheel.rig.features import session_features

    latest = store.catalog.latest(request.into)
    if latest is None:
        return set()
    cameras = CameraSetup(request.resolution, tuple(request.cameras), frozenset(request.occluded), request.renderer)
    recorded = session_features(embodiment(request.embodiment), floating=mode(request.mode).floating_hand,
                                cameras=cameras.names, resolution=cameras.resolution, grid=request.record_grid)
    stored = {name: {"dtype": info.dtype, "shape": tuple(info.shape)}
              for name, info in latest.summary.features.items() if name not in DEFAULT_FEATURES}
    difference = feature_difference(stored, recorded, a_label=latest.key, b_label="this session")
    held = stored_video_codecs(store, latest)
    if not difference and request.video_codec is not None and held - {request.video_codec}:
        difference = f"its videos are {', '.join(sorted(held))}, this session's {request.video_codec}"
    if difference:
        raise ConflictError(f"--into {request.into}: cannot append to {latest.key}: {difference}; collect with its "
                            f"settings or into a new NAME (then `flywheel merge` reports what differs)")
    return held


def stored_video_codecs(store: Store, version) -> set[str]:
    """The video codecs (info.json's video.codec) of `version`'s cameras."""
    import json

    info = json.loads((store.path(version) / "meta" / "info.json").read_text())
    return {feature["info"]["video.codec"] for feature in info["features"].values()
            if feature["dtype"] == "video" and "video.codec" in feature.get("info", {})}


def session_codec(request: CollectRequest, held: set[str]) -> str:
    """The codec this session records: the one asked for; else the one NAME's latest version holds (`held`);
    else h264."""
    if request.video_codec is not None:
        return request.video_codec
    return next(iter(held)) if len(held) == 1 else DEFAULT_VIDEO_CODEC


def collect(store: Store, request: CollectRequest, *, on_episode: Callable[[EpisodeSummary], None] | None = None
            ) -> SessionReport:
    """Run the session and register what was recorded (also after Ctrl-C); raises only when nothing was.

    Interrupted sessions found in the store's journals (their process died) are registered first.
    """
    from flywheel.algebra.append import commit_episodes
    from flywheel.rig.journal import SessionJournal, recover_sessions

    request = resolved(request)
    validate_request(request)
    store.refuse_if_read_only()  # before the workers record minutes of episodes it could not keep
    report = SessionReport(recovered=recover_sessions(store), mode_policy_drives=mode(request.mode).policy_drives)
    held = refuse_unappendable(store, request)
    request = replace(request, video_codec=session_codec(request, held))
    session_id = uuid.uuid4().hex
    params = {k: v for k, v in asdict(request).items() if k not in ("message", "user", "gui", "policies")}
    lineage = Lineage(operation="collect", params={**params, "session": session_id}, message=request.message,
                      user=request.user)
    journal = SessionJournal.start(store, session_id, into=request.into, lineage=lineage)
    started = time.perf_counter()
    try:
        parts = _run_workers(request, journal.path, report, on_episode)
        report.wall_s = time.perf_counter() - started
        if not parts:
            raise FlywheelError(report.error or "the session recorded no episode; nothing was created")
        with staging(store) as area:
            report.commit = commit_episodes(store, area, parts, latest=store.catalog.latest(request.into),
                                            into=request.into, lineage=lineage)
        crashpoint("session-registered")
    finally:
        journal.close()
    return report


def _run_workers(request, root: Path, report: SessionReport, on_episode) -> list:
    """Fork the rig processes (worker w runs episodes w, w + K, ...); the finished episodes' parts in order.

    Ctrl-C stops the workers after their episode in progress (dropped); a worker that dies (a native crash,
    kill -9) loses only its episode in progress, and the session still registers every finished episode.
    """
    from flywheel.algebra.append import inspected
    from flywheel.rig.cameras import egl_used_here
    from flywheel.rig.worker import preload_worker_modules

    if egl_used_here():
        raise UsageError("this process has drawn with the EGL renderer, and rig workers forked from it can hang "
                         "(EGL's driver threads do not survive a fork); collect from a fresh process")

    preload_worker_modules(learned=bool(request.policy) or
                           (request.copilot or "").partition(":")[0] in LEARNED_COPILOTS)
    context = multiprocessing.get_context("fork")
    stop, results = context.Event(), context.Queue()
    processes = _start_workers(context, request, root, stop=stop, results=results)
    parts, running = {}, set(processes)
    spare_core = len(os.sched_getaffinity(0)) > len(processes)
    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, lambda *_: (stop.set(), setattr(report, "interrupted", True)))
    try:
        while running:
            try:
                worker, kind, payload = results.get(timeout=0.5)
            except queue.Empty:
                for worker in [w for w in running if processes[w].exitcode is not None]:
                    running.discard(worker)  # died without saying goodbye
                    report.error = report.error or (f"worker {worker} died (exit code {processes[worker].exitcode}); "
                                                    f"its episode in progress was lost")
                continue
            if kind == "episode":
                summary, part = payload
                report.episodes.append(summary)
                # where a core is left over by the workers, the part is inspected (validated, content-hashed)
                # there while they run on, rather than serially at registration; where none is, inspecting
                # now would only take the workers' cores
                parts[summary.index] = inspected(part) if spare_core else part
                crashpoint(f"session-after-episode-{summary.index}")
                if on_episode:
                    on_episode(summary)
            elif kind == "error":
                report.error = report.error or f"worker {worker}: {payload}"
            elif kind == "done":
                running.discard(worker)
                report.renderer = report.renderer or payload
    finally:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, previous)
        for process in processes.values():
            process.join()
    report.episodes.sort(key=lambda e: e.index)
    return [parts[index] for index in sorted(parts)]


def _start_workers(context, request, root: Path, *, stop, results) -> dict:
    """One started rig process per worker (at most one per episode), by worker number."""
    processes = {}
    for worker in range(min(request.workers, request.episodes)):
        indices = list(range(worker, request.episodes, request.workers))
        processes[worker] = context.Process(target=_worker_main, args=(worker, request, indices, root, stop, results),
                                            daemon=True)
        processes[worker].start()
    return processes


def _place(worker: int, workers: int) -> None:
    """Give worker `worker` a core of its own and its video encoders the cores no worker uses.

    Encoders scheduled freely on the workers' cores slowed the simulation by a third (SVT-AV1's threads
    contend for the core that renders). With a core per worker and one to spare, the encoders share the
    spare cores; with as many workers as cores, each worker's encoders run on the next worker's core.
    """
    from flywheel.video_encoder import place_encoders

    cpus = sorted(os.sched_getaffinity(0))
    own = cpus[worker % len(cpus)]
    os.sched_setaffinity(0, {own})
    spare = cpus[workers:] if workers < len(cpus) else [cpus[(worker + 1) % len(cpus)]]
    place_encoders(frozenset(spare))


def _worker_main(worker: int, request, indices, root, stop, results) -> None:
    from flywheel.rig.worker import run_part

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent turns Ctrl-C into `stop`
    _place(worker, request.workers)
    parent = os.getppid()
    renderer = None
    try:
        # a session whose process died stops too: the finished episodes wait in the journal for recovery
        renderer = run_part(request, indices, root, should_stop=lambda: stop.is_set() or os.getppid() != parent,
                            report=lambda kind, payload: results.put((worker, kind, payload)))
    except BaseException as error:  # noqa: BLE001 - reported to the parent, which registers the finished episodes
        results.put((worker, "error", str(error) if isinstance(error, FlywheelError)
                     else str(disk_full(root, doing="recording")) if is_out_of_space(error)
                     else traceback.format_exc().strip().splitlines()[-1]))
    results.put((worker, "done", renderer))
