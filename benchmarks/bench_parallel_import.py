"""`flywheel import --workers N` against the same import in one process, on the same recordings.

    python benchmarks/bench_parallel_import.py [--files 8] [--seconds 30] [--workers 2] [--rounds 2]

Writes (or reuses, from benchmarks/.cache/long_import) `--files` MCAP recordings of `--seconds` each, the
ones `bench_long_import.py` writes (arm JointStates at 100 Hz, a 5 x 10 x 12 x 3 taxel grid and a 64 x 64
camera at 30 Hz), and imports them into fresh stores with one process and with `--workers`, alternating,
`--rounds` times, each a fresh `flywheel import` process. Prints each wall time, the ratio of the best of
each, and whether both made the same episodes (content hashes, in order).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_long_import import CACHE, MAPPING, write_recording  # noqa: E402 - the same recordings


def timed_import(store: Path, recordings: list[str], mapping: Path, workers: int) -> float:
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "flywheel", "--quiet", "--store", str(store), "import", *recordings,
                           "--mapping", str(mapping), "--into", "D", "--workers", str(workers)],
                          capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(done.stderr)
    return time.perf_counter() - started


def content_hashes(store: Path) -> list[str]:
    done = subprocess.run([sys.executable, "-m", "flywheel", "--store", str(store), "episodes", "D", "--json"],
                          capture_output=True, text=True, check=True)
    return [row["content_hash"] for row in json.loads(done.stdout)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--files", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    CACHE.mkdir(parents=True, exist_ok=True)
    recordings = []
    for index in range(args.files):
        path = CACHE / f"take_{index:03d}_{args.seconds:g}s.mcap"
        if not path.exists():
            print(f"  writing {path.name}", flush=True)
            write_recording(path, seconds=args.seconds, seed=index)
        recordings.append(str(path))
    with tempfile.TemporaryDirectory(prefix="flywheel-bench-") as scratch:
        mapping = Path(scratch) / "mapping.toml"
        mapping.write_text(MAPPING)
        print(f"import of {args.files} recordings of {args.seconds:g} s")
        times: dict[int, list[float]] = {1: [], args.workers: []}
        for round_ in range(args.rounds):
            for workers in (1, args.workers):
                store = Path(scratch) / f"store_{round_}_{workers}"
                times[workers].append(timed_import(store, recordings, mapping, workers))
                print(f"  round {round_ + 1}, {workers} worker(s): {times[workers][-1]:6.1f} s", flush=True)
        same = content_hashes(Path(scratch) / "store_0_1") == content_hashes(Path(scratch) / f"store_0_{args.workers}")
        one, many = min(times[1]), min(times[args.workers])
        print(f"best: one process {one:.1f} s, {args.workers} workers {many:.1f} s: {one / many:.2f}x; "
              f"the same episodes in the same order: {same}")


if __name__ == "__main__":
    main()
