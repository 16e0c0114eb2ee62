"""`flywheel resample`: a lower frame rate by keeping every k-th frame (videos re-timed by timestamp)."""

from __future__ import annotations

from flywheel.algebra.derive import derive_version
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.writer import EpisodePick
from flywheel.errors import UsageError
from flywheel.store.staging import CommitResult
from flywheel.store.store import Store


def decimation_step(source_fps: float, target_fps: float) -> int:
    """The k with source_fps = k * target_fps, or a clear refusal."""
    if target_fps <= 0:
        raise UsageError(f"--fps {target_fps:g}: must be positive")
    if target_fps >= source_fps:
        raise UsageError(
            f"--fps {target_fps:g}: only lowering the rate is supported (the dataset is at {source_fps:g} fps); "
            "raising it would invent camera frames"
        )
    step = source_fps / target_fps
    if abs(step - round(step)) > 1e-9:
        divisors = [f"{source_fps / k:g}" for k in range(2, int(source_fps) + 1) if (source_fps / k).is_integer()]
        raise UsageError(
            f"--fps {target_fps:g} does not divide {source_fps:g} fps; choose one of {', '.join(divisors)}"
        )
    return round(step)


def resample_version(store: Store, reference: str, *, fps: float, into: str, message: str = "", user: str = "") -> CommitResult:
    source = SourceVersion(store, store.resolve(reference))
    step = decimation_step(float(source.info["fps"]), float(fps))
    picks = [EpisodePick(source, index) for index in sorted(source.records)]
    short = [i for i in source.records if source.records[i].length < step]
    if short:
        raise UsageError(f"episode {short[0]} has fewer than {step} frames; it would be empty at {fps:g} fps")
    return derive_version(store, into, picks, operation="resample", message=message, user=user, fps=fps,
                          frame_step=step, params={"source": str(source.version.key), "fps": fps, "step": step})
