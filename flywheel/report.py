"""`flywheel report`: evaluation reports of successive iterations compared on one fixed benchmark.

Each input is the JSON `flywheel eval --report` writes. They must come from the same benchmark (task,
objects, scene, embodiment, occlusion, trial count, first seed, time limit), so that trial i of every
report met the same scene. Each iteration's success rate gets a Wilson 95 % interval; successive
iterations are compared trial by trial (paired: same seeds), with McNemar's exact test on the trials whose
outcome changed.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flywheel.errors import GateFailed, UsageError

BENCHMARK_FIELDS = ("mode", "objects", "scene", "embodiment", "occluded", "trials", "seed", "max_seconds")
Z_95 = 1.959963984540054


@dataclass(frozen=True)
class Iteration:
    """One evaluation report: which policy, trained on what, and how each trial ended."""

    source: str  # the report file
    policy: str
    trained_on: tuple[str, ...]  # dataset versions, from the policy's card as the report recorded it
    recipe: str | None
    settings: tuple[tuple[str, Any], ...]  # inference settings (`flywheel eval --set`)
    outcomes: tuple[bool, ...]  # trial i's success
    touched: int
    lifted: int
    median_closest_m: float | None

    @property
    def successes(self) -> int:
        return sum(self.outcomes)

    @property
    def rate(self) -> float:
        return self.successes / len(self.outcomes)

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, len(self.outcomes))


@dataclass(frozen=True)
class Change:
    """From one iteration to the next, trial by trial."""

    gained: tuple[int, ...]  # seeds that failed before and succeed now
    lost: tuple[int, ...]
    p_value: float  # McNemar's exact test: how likely this split of the changed trials is by chance


@dataclass(frozen=True)
class Comparison:
    benchmark: dict[str, Any]
    iterations: tuple[Iteration, ...]
    changes: tuple[Change, ...]  # changes[k]: iteration k to iteration k + 1

    def to_json(self) -> dict[str, Any]:
        rows = []
        for k, it in enumerate(self.iterations):
            change = self.changes[k - 1] if k else None
            rows.append({"iteration": k + 1, "report": it.source, "policy": it.policy, "recipe": it.recipe,
                         "trained_on": list(it.trained_on), "settings": [list(s) for s in it.settings],
                         "trials": len(it.outcomes), "successes": it.successes, "success_rate": it.rate,
                         "interval_95": list(it.interval), "touched": it.touched, "lifted": it.lifted,
                         "median_closest_m": it.median_closest_m,
                         "vs_previous": None if change is None else {"gained": list(change.gained),
                                                                     "lost": list(change.lost),
                                                                     "p_value": change.p_value}})
        return {"benchmark": self.benchmark, "iterations": rows}


def wilson_interval(successes: int, trials: int, *, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a success rate (sound at 0 / n and n / n, unlike the normal one)."""
    rate = successes / trials
    centre = (rate + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(rate * (1 - rate) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends, where rounding would move them
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def mcnemar_exact(gained: int, lost: int) -> float:
    """Two-sided exact McNemar p-value: the binomial probability of a split at least this uneven."""
    changed = gained + lost
    if changed == 0:
        return 1.0
    tail = sum(math.comb(changed, i) for i in range(min(gained, lost) + 1)) / 2**changed
    return min(1.0, 2 * tail)


def read_iteration(path: Path) -> tuple[Iteration, dict[str, Any], tuple[int, ...]]:
    """One report file as an iteration, with its benchmark and its trials' seeds; a malformed one is an error."""
    try:
        report = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UsageError(f"{path}: no such report; write one with flywheel eval POLICY --report {path}") from None
    except (OSError, ValueError) as error:
        raise UsageError(f"{path}: not a JSON evaluation report ({error})") from None
    try:
        request, results = report["request"], report["results"]
        benchmark = {name: request[name] for name in BENCHMARK_FIELDS}
        benchmark["name"] = request.get("benchmark")  # a label: reports compare by the settings themselves
        seeds = tuple(int(r["seed"]) for r in results)
        outcomes = tuple(bool(r["success"]) for r in results)
        provenance = report.get("provenance") or {}
        iteration = Iteration(
            source=str(path), policy=str(report["policy"]),
            trained_on=tuple(d["ref"] for d in provenance.get("datasets", [])), recipe=provenance.get("recipe"),
            settings=tuple(tuple(s) for s in request.get("policy_options", [])), outcomes=outcomes,
            touched=int(report["touched"]), lifted=int(report["lifted"]), median_closest_m=report["median_closest_m"])
    except KeyError as error:
        raise UsageError(f"{path}: field {error} is missing; is it a `flywheel eval --report` file?") from None
    except (TypeError, ValueError, AttributeError) as error:  # a list, or a field of another type
        raise UsageError(f"{path}: not laid out as a `flywheel eval --report` file ({error})") from None
    if not outcomes or len(outcomes) != benchmark["trials"]:
        raise UsageError(f"{path}: holds {len(outcomes)} trial results for a request of {benchmark['trials']} trials")
    return iteration, benchmark, seeds


def compare_reports(paths: list[Path]) -> Comparison:
    """The iterations of `paths`, in the order given (oldest first), on the benchmark they share."""
    if not paths:
        raise UsageError("give at least one report, e.g. flywheel report eval_v1.json eval_v2.json")
    iterations, changes = [], []
    first_benchmark, first_seeds = None, None
    for path in paths:
        iteration, benchmark, seeds = read_iteration(path)
        if first_benchmark is None:
            first_benchmark, first_seeds = benchmark, seeds
        else:
            for name in BENCHMARK_FIELDS:
                if benchmark[name] != first_benchmark[name]:
                    raise UsageError(f"{path}: {name} {benchmark[name]!r} differs from {paths[0]}'s "
                                     f"{first_benchmark[name]!r}; compare reports of one benchmark")
            if seeds != first_seeds:
                raise UsageError(f"{path}: its trials ran other seeds than {paths[0]}'s; compare reports of one benchmark")
            previous = iterations[-1]
            gained = tuple(s for s, was, now in zip(seeds, previous.outcomes, iteration.outcomes) if now and not was)
            lost = tuple(s for s, was, now in zip(seeds, previous.outcomes, iteration.outcomes) if was and not now)
            changes.append(Change(gained, lost, mcnemar_exact(len(gained), len(lost))))
        iterations.append(iteration)
    return Comparison(first_benchmark, tuple(iterations), tuple(changes))


def checked_threshold(fail_below: float | None) -> float | None:
    """A --fail-below value as given, or a clear refusal when it is not a success rate."""
    if fail_below is not None and not 0 <= fail_below <= 1:
        raise UsageError(f"--fail-below {fail_below:g}: a success rate between 0 and 1, e.g. 0.8")
    return fail_below


def check_gates(comparison: Comparison, *, fail_below: float | None = None, fail_on_regression: bool = False) -> None:
    """Raise GateFailed, naming the gate, when the newest iteration does not pass it."""
    newest = comparison.iterations[-1]
    if checked_threshold(fail_below) is not None and newest.rate < fail_below:
        raise GateFailed(f"{newest.policy}: {newest.successes}/{len(newest.outcomes)} ({newest.rate:.0%}) is below "
                         f"--fail-below {fail_below:g}")
    if fail_on_regression and comparison.changes:
        change = comparison.changes[-1]
        if len(change.lost) > len(change.gained) and change.p_value < 0.05:
            raise GateFailed(f"{newest.policy}: lost {len(change.lost)} trials and gained {len(change.gained)} against "
                             f"{comparison.iterations[-2].policy} (McNemar p = {change.p_value:.3f} < 0.05)")
