"""Peak memory of long imports: does `flywheel import` hold what it imports, or about one data file of it?

    python benchmarks/bench_long_import.py [--files 16] [--seconds 60]

Writes `--files` MCAP recordings of `--seconds` each (arm JointStates at 100 Hz; a 5 x 10 x 12 x 3 taxel
grid and a 64 x 64 camera at 30 Hz: the grid is 216 kB a second, what fills memory), then imports the
first quarter, the first half and all of them, each in a fresh `flywheel import` process, and prints wall
time, peak resident memory and the data files written. Then it merges the full import with itself
(`--keep-duplicates`) and prints the same. Last, a day's append: one more recording imported into the full
import's store, against importing it alone into a fresh store, and against the same append with the
version's statistics summaries deleted from the cache (what every append did before they existed: read
the whole version for the global statistics). Recordings are cached in benchmarks/.cache/long_import.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

CACHE = Path(__file__).resolve().parent / ".cache" / "long_import"
MAPPING = """
fps = 30
task = "pick"
[features."observation.state"]
sources = [{ topic = "/arm/joint_states", field = "position" }]
[features."observation.tactile.grid"]
sources = [{ topic = "/hand/taxels", field = "data" }]
shape = [5, 10, 12, 3]
[features."observation.images.wrist"]
sources = [{ topic = "/wrist/image" }]
"""


def write_recording(path: Path, *, seconds: float, seed: int) -> None:
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    from flywheel.sample_recordings import ARM, START_NS, _as_dict

    types = get_typestore(Stores.ROS2_HUMBLE)
    T = types.types
    rng = np.random.default_rng(seed)
    start = START_NS + seed * 10**12

    def header(t: int):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9),
                                        frame_id="base")

    with open(path, "wb") as stream:
        writer = Writer(stream)
        schemas = {name: writer.register_msgdef(name, types.generate_msgdef(name, ros_version=2)[0]) for name in
                   ("sensor_msgs/msg/JointState", "std_msgs/msg/Float32MultiArray", "sensor_msgs/msg/Image")}

        def write(topic: str, kind: str, message, t: int) -> None:
            writer.write_message(topic, schemas[kind], _as_dict(message), log_time=t, publish_time=t)

        for k in range(int(seconds * 100)):
            t = start + k * 10_000_000
            write("/arm/joint_states", "sensor_msgs/msg/JointState", T["sensor_msgs/msg/JointState"](
                header=header(t), name=ARM, position=rng.normal(size=6), velocity=np.zeros(6), effort=np.zeros(6)), t)
            if k % 3:
                continue
            layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
            write("/hand/taxels", "std_msgs/msg/Float32MultiArray", T["std_msgs/msg/Float32MultiArray"](
                layout=layout, data=rng.random(1800, dtype=np.float32)), t)
            image = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
            write("/wrist/image", "sensor_msgs/msg/Image", T["sensor_msgs/msg/Image"](
                header=header(t), height=64, width=64, encoding="rgb8", is_bigendian=0, step=192,
                data=image.reshape(-1)), t)
        writer.finish()


def command(args: list[str]) -> tuple[float, float]:
    """Wall seconds and peak resident MB of one `flywheel` command."""
    done = subprocess.run(["/usr/bin/time", "-f", "%e %M", sys.executable, "-m", "flywheel", "--quiet", *args],
                          capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(done.stderr)
    seconds, kilobytes = done.stderr.strip().splitlines()[-1].split()
    return float(seconds), float(kilobytes) / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--files", type=int, default=16)
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    CACHE.mkdir(parents=True, exist_ok=True)
    recordings = []
    for index in range(args.files + 1):  # the last one is the day's append
        path = CACHE / f"take_{index:03d}_{args.seconds:g}s.mcap"
        if not path.exists():
            print(f"  writing {path.name}", flush=True)
            write_recording(path, seconds=args.seconds, seed=index)
        recordings.append(str(path))
    grid_mb = args.seconds * 30 * 1800 * 4 / 2**20
    with tempfile.TemporaryDirectory(prefix="flywheel-bench-") as scratch:
        mapping = Path(scratch) / "mapping.toml"
        mapping.write_text(MAPPING)
        print(f"\nimport of {args.seconds:g} s recordings ({grid_mb:.0f} MB of float32 taxel grid each)")
        for count in sorted({max(1, args.files // 4), max(1, args.files // 2), args.files}):
            store = Path(scratch) / f"store_{count}"
            seconds, peak = command(["--store", str(store), "import", *recordings[:count], "--mapping", str(mapping),
                                     "--into", "D"])
            files = len(list((store / "D" / "v1" / "data").rglob("*.parquet")))
            print(f"  {count:3d} files ({count * grid_mb:5.0f} MB of grid): {seconds:6.1f} s, peak {peak:6.0f} MB, "
                  f"{files} data file(s)")
        seconds, peak = command(["--store", str(store), "merge", "D", "D", "--keep-duplicates", "--into", "M"])
        print(f"  merge of that import with itself ({2 * args.files * grid_mb:.0f} MB of grid): {seconds:6.1f} s, "
              f"peak {peak:6.0f} MB")
        append_day(Path(scratch), store, recordings[-1], mapping, files=args.files)


def append_day(scratch: Path, store: Path, recording: str, mapping: Path, *, files: int) -> None:
    import shutil

    importing = ["import", recording, "--mapping", str(mapping), "--into", "D"]
    alone, alone_peak = command(["--store", str(scratch / "store_alone"), *importing])
    # the same append twice, from the same version: first without its summaries (read in full), then with them
    unsummarised = scratch / "store_unsummarised"
    shutil.copytree(store, unsummarised, symlinks=True)
    shutil.rmtree(unsummarised / ".flywheel" / "cache" / "stats")
    without, without_peak = command(["--store", str(unsummarised), *importing])
    with_summaries, with_peak = command(["--store", str(store), *importing])
    print(f"\nappending one more recording to the {files}-recording version")
    print(f"  imported alone into a fresh store:        {alone:6.1f} s, peak {alone_peak:6.0f} MB")
    print(f"  appended, the version read in full:      {without:6.1f} s, peak {without_peak:6.0f} MB "
          f"({without / alone:.2f}x of alone)")
    print(f"  appended, the version's summaries used:  {with_summaries:6.1f} s, peak {with_peak:6.0f} MB "
          f"({with_summaries / alone:.2f}x of alone; {without / with_summaries:.2f}x faster than read in full)")


if __name__ == "__main__":
    main()
