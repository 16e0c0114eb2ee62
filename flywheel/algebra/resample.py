"""`flywheel resample`: a new frame rate. A rate that divides the source's keeps every k-th frame (videos
re-timed by timestamp, nothing re-encoded); any other whole rate, up or down, is interpolated on request
(`flywheel.algebra.interpolate`)."""

from __future__ import annotations

from flywheel.algebra.derive import derive_version
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.writer import EpisodePick
from flywheel.errors import UsageError
from flywheel.store.staging import CommitResult
from flywheel.store.store import Store


def decimation_step(source_fps: float, target_fps: float, *, interpolate: bool = False) -> int | None:
    """The k with source_fps = k * target_fps; None where only interpolation reaches `target_fps` and it was
    asked for; otherwise a clear refusal."""
    if not target_fps > 0:
        raise UsageError(f"--fps {target_fps:g}: must be positive")
    if not float(target_fps).is_integer():  # 10 / 4 = 2.5 fps decimated, and LeRobot's tools expect whole rates
        raise UsageError(f"--fps {target_fps:g}: give a whole number of frames per second (LeRobot records fps as "
                         "an integer)")
    if target_fps == source_fps:
        raise UsageError(f"--fps {target_fps:g}: the dataset is already at {source_fps:g} fps")
    step = source_fps / target_fps
    if target_fps < source_fps and abs(step - round(step)) <= 1e-9:
        return round(step)
    if interpolate:
        return None
    if target_fps > source_fps:
        raise UsageError(
            f"--fps {target_fps:g}: raising the rate (the dataset is at {source_fps:g} fps) invents frames; "
            "pass --interpolate to interpolate the numbers and repeat the nearest camera frames (re-encodes video)"
        )
    divisors = [f"{source_fps / k:g}" for k in range(2, int(source_fps) + 1) if (source_fps / k).is_integer()]
    # an NTSC rate (29.97) has no whole divisor: only interpolation reaches a whole rate from it
    choices = f"choose one of {', '.join(divisors)}, or pass" if divisors else "no whole rate does; pass"
    raise UsageError(
        f"--fps {target_fps:g} does not divide {source_fps:g} fps; {choices} "
        "--interpolate to interpolate the numbers and take the nearest camera frames (re-encodes video)"
    )


def resample_version(store: Store, reference: str, *, fps: float, into: str, interpolate: bool = False,
                     message: str = "", user: str = "") -> CommitResult:
    source = SourceVersion(store, store.resolve(reference))
    step = decimation_step(float(source.info["fps"]), float(fps), interpolate=interpolate)
    if step is None:
        from flywheel.algebra.interpolate import interpolated_version

        # decimation_step refused any rate that is not a positive whole number
        return interpolated_version(store, source, fps=int(fps), into=into, message=message, user=user)
    picks = [EpisodePick(source, index) for index in sorted(source.records)]
    return derive_version(store, into, picks, operation="resample", message=message, user=user, fps=fps,
                          frame_step=step, params={"source": str(source.version.key), "fps": fps, "step": step})
