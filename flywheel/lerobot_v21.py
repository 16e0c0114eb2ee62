"""LeRobot v2.1 datasets (one data and one video file per episode, JSON-lines metadata): checked, then converted
to v3.0 by LeRobot 0.4.4's own converter into a folder of ours, so `datasets add` takes them as they are.

LeRobot's converter (`lerobot.datasets.v30.convert_dataset_v21_to_v30`) replaces the dataset folder it is
given and may reach for the hub; its parts read one folder and write another, which is how they are used
here. They trust the layout: episodes are numbered by the sorted order of the files found and matched to the
JSON lines by position, so a gap or a stray file would silently pair the wrong rows, videos and statistics.
`check_legacy` therefore proves the layout first and names the first file that breaks it. The rows the
converter copies as they are meet v3.0's checks after it, and `explain_invalid` then names the v2.1 file.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flywheel.disk_space import disk_full, is_out_of_space
from flywheel.errors import InvalidDatasetError

LEGACY_VERSION = "v2.1"
INFO = "meta/info.json"
EPISODES = "meta/episodes.jsonl"
EPISODE_STATS = "meta/episodes_stats.jsonl"
TASKS = "meta/tasks.jsonl"
# what LeRobot's `convert_info` reads or deletes; a v2.1 info.json written by LeRobot has them all
INFO_FIELDS = ("fps", "features", "total_episodes", "total_frames", "total_chunks", "total_videos", "chunks_size",
               "data_path", "video_path")
# the folders the conversion replaces; anything else in the dataset's folder (a README) is kept as it is
CONVERTED_FOLDERS = ("data", "videos", "meta", "images")


@dataclass(frozen=True)
class LegacyDataset:
    """A v2.1 folder whose layout `check_legacy` proved."""

    root: Path
    data_files: tuple[str, ...]  # episode by episode, relative to root
    lengths: tuple[int, ...]


def codebase_version(root: Path) -> str | None:
    """The `codebase_version` of `root/meta/info.json`, or None when it cannot be read (the v3.0 checks say why)."""
    try:
        info = json.loads((root / INFO).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return info.get("codebase_version") if isinstance(info, dict) else None


def check_legacy(root: Path) -> LegacyDataset:
    """Raise InvalidDatasetError naming the first file or field of `root` that LeRobot's converter would misread."""
    info = _read_info(root)
    total = info["total_episodes"]
    episodes = _json_lines(root, EPISODES, ("episode_index", "length", "tasks"))
    stats = _json_lines(root, EPISODE_STATS, ("episode_index", "stats"))
    tasks = _json_lines(root, TASKS, ("task_index", "task"))
    for relative, rows in ((EPISODES, episodes), (EPISODE_STATS, stats)):
        indices = [row["episode_index"] for row in rows]
        if indices != list(range(total)):
            raise InvalidDatasetError(
                f"{root / relative}: lists episodes {_span(indices)}, expected 0 to {total - 1} in order "
                f"(total_episodes in {INFO} is {total})")
    known_tasks = {row["task"] for row in tasks}
    for row in episodes:
        length = row["length"]
        if isinstance(length, bool) or not isinstance(length, int) or length < 1 or not isinstance(row["tasks"], list):
            raise InvalidDatasetError(f"{root / EPISODES}: episode {row['episode_index']} has length {length!r} and "
                                      f"tasks {row['tasks']!r}; expected a positive whole number and a list")
        unknown = [task for task in row["tasks"] if task not in known_tasks]
        if unknown:
            raise InvalidDatasetError(f"{root / EPISODES}: episode {row['episode_index']} has task {unknown[0]!r}, "
                                      f"which {TASKS} does not list")
    video_keys = tuple(sorted(key for key, feature in info["features"].items()
                              if isinstance(feature, dict) and feature.get("dtype") == "video"))
    if video_keys and not isinstance(info["video_path"], str):
        raise InvalidDatasetError(f"{root / INFO}: field 'video_path' is {info['video_path']!r}, but video features "
                                  "need its path template")
    data_files = [_legacy_path(root, info, "data_path", episode) for episode in range(total)]
    _check_files(root, "data", "*/*.parquet", data_files)
    for key in video_keys:
        _check_files(root, "videos", f"*/{key}/*.mp4",
                     [_legacy_path(root, info, "video_path", episode, video_key=key) for episode in range(total)])
    return LegacyDataset(root=root, data_files=tuple(data_files), lengths=tuple(row["length"] for row in episodes))


def convert_legacy(dataset: LegacyDataset, target: Path, *, scratch: Path, store_root: Path,
                   progress: bool = False) -> None:
    """Write the v3.0 form of `dataset` into the existing folder `target` (of the store at `store_root`) with
    LeRobot's converter; its temporary files (a concatenation's, HF datasets' cache) go to `scratch`, removed
    after."""
    import lerobot.datasets.v30.convert_dataset_v21_to_v30 as v30
    from lerobot.datasets.utils import DEFAULT_DATA_FILE_SIZE_IN_MB, DEFAULT_VIDEO_FILE_SIZE_IN_MB

    root = dataset.root
    try:
        with _private_temporaries(scratch), _quiet(progress):
            v30.convert_info(root, target, DEFAULT_DATA_FILE_SIZE_IN_MB, DEFAULT_VIDEO_FILE_SIZE_IN_MB)
            v30.convert_tasks(root, target)
            data = v30.convert_data(root, target, DEFAULT_DATA_FILE_SIZE_IN_MB)
            videos = v30.convert_videos(root, target, DEFAULT_VIDEO_FILE_SIZE_IN_MB)
            v30.convert_episodes_metadata(root, target, data, videos)
        _order_stats(target)
    except InvalidDatasetError:
        raise
    except Exception as error:  # a third-party converter: whatever it raises, the user gets one line naming the folder
        if is_out_of_space(error):
            raise disk_full(store_root, doing=f"converting {root} from LeRobot v2.1") from None
        reason = re.sub(r"^\[Errno -?\d+\] ", "", str(error).splitlines()[0]) if str(error) else type(error).__name__
        raise InvalidDatasetError(f"{root}: LeRobot's v2.1 to v3.0 conversion failed: {reason}") from error


def _order_stats(root: Path) -> None:
    """Write the converted stats.json with its features in info.json's order. LeRobot's `aggregate_stats` gathers
    them in a set, whose order changes with each process's string hashing: the same folder converted twice
    gave two different files, so two versions where one was expected."""
    from lerobot.datasets.utils import write_json

    path = root / "meta" / "stats.json"
    stats = json.loads(path.read_text(encoding="utf-8"))
    features = json.loads((root / INFO).read_text(encoding="utf-8"))["features"]
    order = [key for key in features if key in stats] + sorted(set(stats) - set(features))
    path.unlink()
    write_json({key: stats[key] for key in order}, path)


def explain_invalid(dataset: LegacyDataset, error: InvalidDatasetError) -> InvalidDatasetError:
    """The error to report when the v3.0 checks refuse the converted form of `dataset`: the v2.1 episode file
    whose rows caused it where one did (the converter copies rows as they are), else `error` marked as found in
    the conversion. Reading every episode's rows first would cost about a third of the conversion again."""
    try:
        _check_rows(dataset.root, dataset.data_files, dataset.lengths)
    except InvalidDatasetError as culprit:
        return culprit
    return InvalidDatasetError(f"{error} (found in the v3.0 form LeRobot's converter made of this v2.1 folder)")


def _read_info(root: Path) -> dict[str, Any]:
    path = root / INFO
    info = json.loads(path.read_text(encoding="utf-8"))  # readable: `codebase_version` read it
    for field in INFO_FIELDS:
        if field not in info:
            raise InvalidDatasetError(f"{path}: field {field!r} is missing (LeRobot v2.1 writes it; the converter "
                                      "needs it)")
    if not isinstance(info["features"], dict) or not info["features"]:
        raise InvalidDatasetError(f"{path}: field 'features' must be a non-empty object")
    for field in ("total_episodes", "chunks_size"):
        value = info[field]
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InvalidDatasetError(f"{path}: field {field!r} is {value!r}; expected a positive whole number")
    return info


def _json_lines(root: Path, relative: str, fields: tuple[str, ...]) -> list[dict[str, Any]]:
    path = root / relative
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise InvalidDatasetError(f"{path}: missing; a LeRobot v2.1 dataset has it") from None
    except (OSError, UnicodeDecodeError) as error:
        raise InvalidDatasetError(f"{path}: unreadable ({error})") from None
    rows = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError as error:
            raise InvalidDatasetError(f"{path}, line {number}: not JSON ({error})") from None
        missing = [field for field in fields if not isinstance(row, dict) or field not in row]
        if missing:
            raise InvalidDatasetError(f"{path}, line {number}: field {missing[0]!r} is missing")
        rows.append(row)
    return rows


def _legacy_path(root: Path, info: dict[str, Any], field: str, episode: int, **extra: str) -> str:
    template = info[field]
    try:
        return template.format(episode_chunk=episode // info["chunks_size"], episode_index=episode, **extra)
    except (AttributeError, KeyError, IndexError, ValueError) as error:
        raise InvalidDatasetError(f"{root / INFO}: {field} {template!r} is not a v2.1 path template "
                                  f"({type(error).__name__}: {error})") from None


def _check_files(root: Path, folder: str, pattern: str, expected: list[str]) -> None:
    """The converter takes `folder`'s files matching `pattern` in sorted order as episodes 0, 1, ...: they must be
    exactly the files the templates name, in that order."""
    found = sorted(str(path.relative_to(root)) for path in (root / folder).glob(pattern))
    missing = [relative for relative in expected if not (root / relative).is_file()]
    if missing:
        raise InvalidDatasetError(f"{root / missing[0]}: missing ({len(missing)} of the {len(expected)} episodes' "
                                  "files are); every episode needs its file")
    unseen = [relative for relative in expected if relative not in set(found)]
    if unseen:
        raise InvalidDatasetError(f"{root / unseen[0]}: LeRobot's converter looks for {folder}/{pattern} and would "
                                  "not see it; v2.1 keeps episode files one chunk folder deep")
    extra = sorted(set(found) - set(expected))
    if extra:
        raise InvalidDatasetError(f"{root / extra[0]}: a file no episode names; LeRobot's converter would take it "
                                  "as an episode: move it out of the dataset folder")
    if found != expected:
        raise InvalidDatasetError(f"{root / folder}: its files sort in another order than their episodes "
                                  f"({found[0]} ...), which LeRobot's converter relies on")


def _check_rows(root: Path, data_files: tuple[str, ...], lengths: tuple[int, ...]) -> None:
    """Each episode's file holds its `length` rows, of its own episode, numbered on from the episode before."""
    import numpy as np

    from flywheel.tables import UnreadableTable, read_parquet

    first = 0
    for episode, (relative, length) in enumerate(zip(data_files, lengths)):
        try:
            rows = read_parquet(root / relative, columns=["episode_index", "index"])
        except UnreadableTable as error:  # also a file without those columns
            raise InvalidDatasetError(f"{root / relative}: unreadable parquet ({error.reason})") from None
        wanted = np.arange(first, first + length)
        if len(rows) != length:
            raise InvalidDatasetError(f"{root / relative}: {len(rows)} rows, but {EPISODES} gives episode {episode} "
                                      f"length {length}")
        if (rows["episode_index"].to_numpy() != episode).any() or not np.array_equal(rows["index"].to_numpy(), wanted):
            raise InvalidDatasetError(f"{root / relative}: its rows are not episode {episode}'s frames {first} to "
                                      f"{first + length - 1} (columns episode_index and index)")
        first += length


def _span(indices: list[int]) -> str:
    if not indices:
        return "none"
    shown = ", ".join(str(index) for index in indices[:5])
    return shown + (", ..." if len(indices) > 5 else "")


@contextlib.contextmanager
def _private_temporaries(scratch: Path) -> Iterator[None]:
    """Route the converter's temporary files (video concatenation's, HF datasets' generator cache, which would
    otherwise stay in ~/.cache/huggingface) into `scratch`, on the store's disk, and remove them after."""
    import shutil

    import datasets.config

    scratch.mkdir(parents=True, exist_ok=False)
    saved = tempfile.tempdir, datasets.config.HF_DATASETS_CACHE
    tempfile.tempdir, datasets.config.HF_DATASETS_CACHE = str(scratch), scratch / "hf-datasets"
    try:
        yield
    finally:
        tempfile.tempdir, datasets.config.HF_DATASETS_CACHE = saved
        shutil.rmtree(scratch, ignore_errors=True)


@contextlib.contextmanager
def _quiet(progress: bool) -> Iterator[None]:
    """Keep libav's and SVT's notes off the terminal; the converter's progress bars stay on it when `progress`
    and it is one (as Flywheel's own bars do)."""
    from flywheel.samples import quiet_native_stderr

    shown = progress and sys.stderr.isatty()
    with quiet_native_stderr() as terminal:
        with contextlib.redirect_stderr(terminal if shown else io.StringIO()):
            yield
