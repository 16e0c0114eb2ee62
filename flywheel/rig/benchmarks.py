"""Named evaluation benchmarks: the fixed settings `flywheel eval --benchmark NAME` runs.

A benchmark is a TOML file under `sim/benchmarks/` (or any path) that fixes what `flywheel report` compares
between iterations: the task (a collection mode's instruction and success judgement), the object set, the
scene, the embodiment, occluded cameras, the trial count, the first seed and the time limit. Evaluating
every iteration on one named benchmark makes their reports comparable by construction.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from flywheel.errors import UsageError

EVAL_MODES = ("shared-autonomy", "teleop", "force-control")


@dataclass(frozen=True)
class Benchmark:
    """One benchmark's fixed settings."""

    name: str
    description: str
    trials: int
    seed: int
    mode: str = "shared-autonomy"
    objects: str = "seen"
    scene: str = "random"
    embodiment: str = "xhand"
    occluded: tuple[str, ...] = ()
    max_seconds: float = 20.0

    def settings(self) -> dict[str, Any]:
        """The evaluation request's values this benchmark fixes."""
        values = asdict(self)
        del values["name"], values["description"]
        return values


_KEYS = {f.name: f for f in fields(Benchmark) if f.name != "name"}
_REQUIRED = ("description", "trials", "seed")


def benchmark_folder(sim: Path | None = None) -> Path:
    from flywheel.rig.objects import sim_folder  # numpy: not for the CLI's start-up

    return (sim or sim_folder()) / "benchmarks"


def load_benchmark(which: str, *, sim: Path | None = None) -> Benchmark:
    """The benchmark named `which` in sim/benchmarks/, or the one in the TOML file `which`."""
    path = Path(which) if which.endswith(".toml") else benchmark_folder(sim) / f"{which}.toml"
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        known = ", ".join(b.name for b in benchmarks(sim)) or "none"
        raise UsageError(f"benchmark {which!r}: {path} does not exist; known benchmarks: {known} "
                         "(or give a TOML file)") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise UsageError(f"{path}: not a readable TOML benchmark ({error})") from None
    return _parse(path, data)


def benchmarks(sim: Path | None = None) -> list[Benchmark]:
    """Every benchmark in sim/benchmarks/, by name."""
    folder = benchmark_folder(sim)
    return [load_benchmark(str(path)) for path in sorted(folder.glob("*.toml"))] if folder.is_dir() else []


DEFAULT = Benchmark(name="", description="flywheel eval without flags", trials=30, seed=10_000)


def request_settings(benchmark: str | None, given: Mapping[str, Any]) -> dict[str, Any]:
    """An evaluation request's fixed settings (and its `benchmark` name): those of the named benchmark, which
    none of `given` may change, so that its reports compare; without one, the defaults with `given` over them."""
    if benchmark is None:
        return {**DEFAULT.settings(), **given}
    if given:
        flag = "--" + {"occluded": "occlude"}.get(next(iter(given)), next(iter(given))).replace("_", "-")
        raise UsageError(f"{flag} with --benchmark {benchmark}: a benchmark's settings are fixed, so that its reports "
                         "compare; drop the flag, or evaluate without --benchmark")
    found = load_benchmark(benchmark)
    return {**found.settings(), "benchmark": found.name}


def _parse(path: Path, data: dict[str, Any]) -> Benchmark:
    unknown = sorted(set(data) - set(_KEYS))
    if unknown:
        raise UsageError(f"{path}: unknown setting {unknown[0]!r}; a benchmark sets {', '.join(_KEYS)}")
    missing = [key for key in _REQUIRED if key not in data]
    if missing:
        raise UsageError(f"{path}: no {missing[0]!r}; a benchmark needs {', '.join(_REQUIRED)}")
    values: dict[str, Any] = {}
    for key, value in data.items():
        values[key] = _checked(path, key, value)
    if values["trials"] < 1:
        raise UsageError(f"{path}: trials = {values['trials']}; a benchmark runs at least one trial")
    if values["seed"] < 0:
        raise UsageError(f"{path}: seed = {values['seed']}; scene seeds are non-negative integers")
    if values.get("max_seconds", 1.0) <= 0:
        raise UsageError(f"{path}: max_seconds = {values['max_seconds']}; a trial needs a positive time limit")
    if values.get("mode", "shared-autonomy") not in EVAL_MODES:
        raise UsageError(f"{path}: mode = {values['mode']!r}; choose one of {', '.join(EVAL_MODES)}")
    return Benchmark(name=path.stem, **values)


def _checked(path: Path, key: str, value: Any) -> Any:
    kind = _KEYS[key].type
    if kind == "int" and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind == "float" and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if kind == "str" and isinstance(value, str):
        return value
    if kind.startswith("tuple") and isinstance(value, list) and all(isinstance(v, str) for v in value):
        return tuple(value)
    wanted = {"int": "a whole number", "float": "a number", "str": "text"}.get(kind, "a list of camera names")
    raise UsageError(f"{path}: {key} = {value!r}; it must be {wanted}")
