"""`flywheel eval`: a trained policy drives arm and hand in the rig, in closed loop, over fixed-seed trials.

Trial i uses scene seed SEED + i, so two policies evaluated with the same request meet the same objects in the
same poses. The policy acts at the recording rate (30 Hz) on the observation a session would record; a
trial ends when the judge says it succeeded (checked every half second) or at the time limit.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, field
from glob import escape as glob_escape
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from flywheel.errors import UsageError

SUCCESS_CHECK_FRAMES = 15


@dataclass(frozen=True)
class EvalRequest:
    policy: str
    policies: str  # the policy registry's folder
    trials: int = 30
    seed: int = 10_000
    mode: str = "shared-autonomy"  # the task (instruction and success judgement) of this collection mode
    objects: str = "seen"
    scene: str = "random"
    embodiment: str = "xhand"
    renderer: str = "auto"
    occluded: tuple[str, ...] = ()
    max_seconds: float = 20.0
    sim: str | None = None
    policy_options: tuple[tuple[str, Any], ...] = ()  # inference settings over the policy's config
    device: str = "cpu"  # where the policy runs (cuda for π0 policies); the rig always runs on the CPU
    benchmark: str | None = None  # the named benchmark (sim/benchmarks/) whose settings these are


class TrialOutcome(NamedTuple):
    success: bool
    reason: str
    frames: int
    sim_seconds: float
    closest_m: float  # nearest the tool centre point came to the object: how far off a failed reach was
    touched: bool  # the hand touched the object at some recorded frame
    lifted_m: float  # highest the object rose above its start


@dataclass(frozen=True)
class TrialResult:
    trial: int
    seed: int
    object: str
    cell: Any
    inverted: bool
    success: bool
    reason: str
    frames: int
    sim_seconds: float
    closest_m: float
    touched: bool
    lifted_m: float
    wall_s: float


LIFTED_M = 0.02  # how far the object must rise for a trial to count as lifted in the summary


@dataclass
class EvalReport:
    policy: str
    request: dict[str, Any]
    trials: list[TrialResult] = field(default_factory=list)
    wall_s: float = 0.0
    provenance: dict[str, Any] = field(default_factory=dict)  # from the policy's card: recipe, steps, datasets

    @property
    def successes(self) -> int:
        return sum(t.success for t in self.trials)

    @property
    def touched(self) -> int:
        return sum(t.touched for t in self.trials)

    @property
    def lifted(self) -> int:
        """Trials in which the object rose more than LIFTED_M off the table."""
        return sum(t.lifted_m > LIFTED_M for t in self.trials)

    @property
    def median_closest_m(self) -> float | None:
        return float(np.median([t.closest_m for t in self.trials])) if self.trials else None

    def summary(self) -> dict[str, Any]:
        count = len(self.trials)
        return {"policy": self.policy, "trials": count, "successes": self.successes,
                "success_rate": self.successes / count if count else None, "touched": self.touched,
                "lifted": self.lifted, "median_closest_m": self.median_closest_m, "wall_s": round(self.wall_s, 2),
                "request": self.request, "provenance": self.provenance, "results": [asdict(t) for t in self.trials]}

    def write(self, path: Path) -> None:
        """The summary as the JSON file `flywheel eval --report` writes and `flywheel report` reads."""
        from flywheel.atomic_files import replace_text

        replace_text(path, json.dumps(self.summary(), indent=2) + "\n")  # whole or not at all: CI reads it


def evaluate(request: EvalRequest, *, on_trial: Callable[[TrialResult], None] | None = None) -> EvalReport:
    """Run every trial of `request` and report each outcome."""
    from flywheel.rig.episode import check_time_limit
    from flywheel.rig.modes import mode
    from flywheel.rig.objects import load_object_set
    from flywheel.rig.policy_driver import load_driver
    from flywheel.rig.scenes import SCENES, check_seed

    chosen = mode(request.mode)
    if chosen.floating_hand:
        raise UsageError(f"--mode {request.mode}: closed-loop evaluation drives the arm; choose an arm mode")
    if request.trials < 1:
        raise UsageError(f"--trials {request.trials}: run at least one trial")
    check_seed(request.seed)
    check_time_limit(request.max_seconds)
    if request.scene not in SCENES:
        raise UsageError(f"unknown scene {request.scene!r}; choose one of {', '.join(SCENES)}")
    objects = load_object_set(request.objects, sim=Path(request.sim) if request.sim else None)
    driver = load_driver(Path(request.policies), request.policy, instruction=chosen.instruction,
                         options=dict(request.policy_options), device=request.device)
    # the request as it ran: the policy by its exact version, not `pi` or `pi~1`, which name another one later
    report = EvalReport(driver.label, {**{k: v for k, v in asdict(request).items() if k != "policies"},
                                       "policy": driver.label},
                        provenance=policy_provenance(Path(request.policies), driver.label))  # the exact version
    with running_evaluation(Path(request.policies), driver.label):  # `policies rm` refuses it meanwhile
        world = build_world(request, driver)
        started = time.perf_counter()
        try:
            for trial in range(request.trials):
                result = _trial(world, driver, request, chosen, objects, trial=trial)
                report.trials.append(result)
                if on_trial is not None:
                    on_trial(result)
        finally:
            report.wall_s = time.perf_counter() - started
            world.close()
    return report


def _trial(world, driver, request: EvalRequest, chosen, objects, *, trial: int) -> TrialResult:
    from flywheel.rig.scenes import make_scene

    seed = request.seed + trial
    scene = make_scene(request.scene, objects, seed)
    begun = time.perf_counter()
    outcome = run_trial(world, driver, scene, script=chosen.script, max_seconds=request.max_seconds, seed=seed)
    target = scene.target
    return TrialResult(trial, seed, target.object.id, scene.cell, target.inverted, outcome.success, outcome.reason,
                       outcome.frames, round(outcome.sim_seconds, 3), round(outcome.closest_m, 4), outcome.touched,
                       round(outcome.lifted_m, 4), round(time.perf_counter() - begun, 2))


RUNNING = ".evaluations"  # in the policies folder: one lock file per running evaluation, named LABEL#ID


@contextmanager
def running_evaluation(policies: Path, label: str) -> Iterator[None]:
    """Mark `label` as driven by this process for the block (an flock the kernel drops if the process dies)."""
    from flywheel.locks import held_exclusively

    with ExitStack() as marks:
        try:
            marks.enter_context(held_exclusively(policies / RUNNING / f"{label}#{uuid.uuid4().hex}", busy="",
                                                 remove=True))
        except OSError:
            pass  # a read-only policies folder (a shared mount): nothing can be removed from it either
        yield


def running_evaluations(policies: Path, label: str) -> int:
    """How many live processes evaluate `label` now; the marks of dead ones are cleared."""
    from flywheel.locks import is_held

    live = 0
    for mark in (policies / RUNNING).glob(f"{glob_escape(label)}#*"):
        if is_held(mark):
            live += 1
        else:
            mark.unlink(missing_ok=True)
    return live


def live_evaluation_marks(policies: Path) -> list[tuple[str, Path]]:
    """(policy label, mark) of every evaluation running now, read only (dead marks are left for the next eval)."""
    from flywheel.locks import is_held

    marks = sorted((policies / RUNNING).glob("*#*")) if (policies / RUNNING).is_dir() else []
    return [(mark.name.rpartition("#")[0], mark) for mark in marks if is_held(mark)]


def policy_provenance(policies: Path, reference: str) -> dict[str, Any]:
    """What a report should say about the policy it evaluated: its card's recipe, training and datasets."""
    from flywheel.policies.registry import PolicyRegistry

    card = PolicyRegistry(policies).resolve(reference).card
    return {key: card.get(key) for key in ("recipe", "steps", "seed", "created", "flywheel_version", "datasets")}


def build_world(request: EvalRequest, driver):
    """A headless rig with the cameras, resolution and hand a policy was trained on."""
    from flywheel.rig.cameras import CAMERAS, CameraSetup
    from flywheel.rig.embodiment import embodiment
    from flywheel.rig.world import RigConfig, World

    unknown = [c for c in driver.cameras if c not in CAMERAS]
    if unknown:
        raise UsageError(f"policy {driver.label} reads camera {unknown[0]!r}, which the rig does not have "
                         f"(it has {', '.join(CAMERAS)})")
    cameras = CameraSetup(driver.resolution, driver.cameras, frozenset(request.occluded), request.renderer)
    return World(RigConfig(embodiment(request.embodiment), floating_hand=False, cameras=cameras,
                           sim=Path(request.sim) if request.sim else None))


def run_trial(world, driver, scene, *, script: str, max_seconds: float, seed: int = 0) -> TrialOutcome:
    """One closed-loop trial: the judge's verdict and how close the policy came."""
    from flywheel.rig.episode import RECORD_HZ, recorded_frame
    from flywheel.rig.features import CONTROL_SOURCES
    from flywheel.rig.policy_driver import drive
    from flywheel.rig.success import judge
    from flywheel.rig.world import PHYSICS_HZ

    world.reset(scene)
    driver.reset(seed)
    policy_code = np.array([CONTROL_SOURCES.index("policy")], dtype=np.int64)
    grid = "observation.tactile.grid" in driver.inputs
    frames, tick = 0, 0
    start_z, closest, touched, lifted = world.object_pose(0)[0][2], np.inf, False, 0.0
    for tick in range(int(max_seconds * PHYSICS_HZ)):
        if tick % (PHYSICS_HZ // RECORD_HZ) == 0:
            position = world.object_pose(0)[0]
            closest = min(closest, float(np.linalg.norm(position - world.tcp_pose()[:3, 3])))
            touched = touched or world.hand_touches(0)
            lifted = max(lifted, float(position[2] - start_z))
            frame = recorded_frame(world, world.tcp_pose(), policy_code, policy_code, np.zeros(1, dtype=np.int64),
                                   grip=0.0, grid=grid)
            drive(world, driver, frame)
            frames += 1
            if frames % SUCCESS_CHECK_FRAMES == 0 and judge(world, script)[0]:
                break
        world.step()
    success, reason = judge(world, script)
    return TrialOutcome(success, reason, frames, (tick + 1) / PHYSICS_HZ, closest, touched, lifted)
