"""Importing an MCAP recording against merely reading it, measured in one run on this machine.

    python benchmarks/bench_import.py [--mb 1000]

Writes (once, cached in benchmarks/.cache) an MCAP file of about --mb megabytes with three 320x240 RGB
cameras at 30 Hz, arm and hand JointStates at 100 Hz and a tactile array at 200 Hz, then prints:
- non-video part: `flywheel import` of the numeric topics vs iterating and decoding the same messages
  with the mcap reader and mcap_ros2's decoder, best of five runs each (ratio, lower is better; the target
  is at most 1.5), and the same reader with rosbags' CDR deserialiser, which Flywheel decodes ROS 2 with;
  and, to show where the margin comes from, Flywheel's own reading of those messages (through the
  file's message indexes, which skips the camera bytes) without the rest of the import;
- video part: the import's extra time for the three cameras vs PyAV encoding the same frames alone
  (libsvtav1, as LeRobot encodes);
- memory: the peak RSS of a fresh `flywheel import` process (cameras included) for this file and for one a
  quarter its size; streaming means it does not grow with the file.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CACHE = Path(__file__).resolve().parent / ".cache"
REPEATS = 5
WIDTH, HEIGHT = 320, 240
CAMERAS = ("left", "right", "wrist")
NUMERIC_MAPPING = '''
fps = 30
task = "pick up the object on the table and place it in the box"
[features."observation.state"]
sources = [{ topic = "/arm/joint_states", field = "position" }, { topic = "/hand/joint_states", field = "position" }]
[features."observation.effort"]
sources = [{ topic = "/hand/joint_states", field = "effort" }]
[features."observation.tactile.force"]
sources = [{ topic = "/hand/tactile", field = "data" }]
shape = [5, 3]
'''
CAMERA_MAPPING = "".join(f'[features."observation.images.{c}"]\nsources = [{{ topic = "/{c}/image_raw" }}]\n' for c in CAMERAS)


def generate(path: Path, megabytes: float) -> Path:
    if path.exists():
        return path
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    print(f"  writing {path.name} (~{megabytes:g} MB)...", flush=True)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    seconds = megabytes * 2**20 / (len(CAMERAS) * 30 * WIDTH * HEIGHT * 3)
    rng = np.random.default_rng(0)
    base = rng.integers(0, 200, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    partial = path.with_suffix(".partial")
    from mcap.writer import CompressionType

    with open(partial, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.NONE)  # so the file is about --mb large
        schema = {k: writer.register_msgdef(k, ts.generate_msgdef(k, ros_version=2)[0])
                  for k in ("sensor_msgs/msg/JointState", "sensor_msgs/msg/Image", "std_msgs/msg/Float32MultiArray")}
        events = [(t, "fast") for t in range(0, int(seconds * 1e9), 10_000_000)]
        events += [(t, "tactile") for t in range(5_000_000, int(seconds * 1e9), 10_000_000)]
        events += [(t, "camera") for t in range(0, int(seconds * 1e9), 33_333_333)]
        for t, kind in sorted(events):
            stamp = {"sec": t // 10**9, "nanosec": t % 10**9}
            header = {"stamp": stamp, "frame_id": ""}
            if kind in ("fast", "tactile"):
                writer.write_message("/hand/tactile", schema["std_msgs/msg/Float32MultiArray"],
                                     {"layout": {"dim": [], "data_offset": 0}, "data": rng.random(15).tolist()},
                                     log_time=t, publish_time=t)
            if kind == "fast":
                for topic, joints in (("/arm/joint_states", 6), ("/hand/joint_states", 12)):
                    writer.write_message(topic, schema["sensor_msgs/msg/JointState"], {
                        "header": header, "name": [f"j{i}" for i in range(joints)], "position": rng.random(joints).tolist(),
                        "velocity": [0.0] * joints, "effort": rng.random(joints).tolist()}, log_time=t, publish_time=t)
            if kind == "camera":
                frame = np.roll(base, t // 33_333_333, axis=1)
                for camera in CAMERAS:
                    writer.write_message(f"/{camera}/image_raw", schema["sensor_msgs/msg/Image"], {
                        "header": header, "height": HEIGHT, "width": WIDTH, "encoding": "rgb8", "is_bigendian": 0,
                        "step": WIDTH * 3, "data": frame.tobytes()}, log_time=t, publish_time=t)
        writer.finish()
    partial.rename(path)
    return path


def timed(function, *args, **kwargs):
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return time.perf_counter() - start, result


def read_all(path: Path, topics: list[str] | None) -> int:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    count = 0
    with open(path, "rb") as stream:
        for _ in make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=topics):
            count += 1
    return count


def read_all_with_rosbags(path: Path, topics: list[str] | None) -> int:
    """The mcap reader, each message decoded by rosbags' CDR deserialiser (what Flywheel decodes ROS 2 with)."""
    from mcap.reader import make_reader

    from flywheel.importers.readers import RosbagsDecoderFactory

    count = 0
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[RosbagsDecoderFactory("cdr")])
        for _ in reader.iter_decoded_messages(topics=topics):
            count += 1
    return count


def read_with_flywheel(path: Path, topics: list[str]) -> int:
    from flywheel.importers.readers import McapRecording

    recording = McapRecording(path)
    try:
        return sum(1 for _ in recording.messages(topics))
    finally:
        recording.close()


def encode_with_pyav(path: Path, scratch: Path) -> int:
    """PyAV alone: decode the camera messages and encode each camera to AV1 (libsvtav1, yuv420p)."""
    import av
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    outputs, streams, frames = {}, {}, 0
    with open(path, "rb") as source:
        reader = make_reader(source, decoder_factories=[DecoderFactory()])
        for _, channel, _, message in reader.iter_decoded_messages(topics=[f"/{c}/image_raw" for c in CAMERAS]):
            if channel.topic not in outputs:
                outputs[channel.topic] = av.open(str(scratch / f"{len(outputs)}.mp4"), "w")
                stream = outputs[channel.topic].add_stream("libsvtav1", rate=30)
                stream.width, stream.height, stream.pix_fmt = WIDTH, HEIGHT, "yuv420p"
                stream.options = {"g": "2", "crf": "30", "preset": "12"}  # LeRobot's libsvtav1 options
                streams[channel.topic] = stream
            image = np.frombuffer(bytes(message.data), dtype=np.uint8).reshape(HEIGHT, WIDTH, 3)
            for packet in streams[channel.topic].encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                outputs[channel.topic].mux(packet)
            frames += 1
    for topic, container in outputs.items():
        for packet in streams[topic].encode():
            container.mux(packet)
        container.close()
    return frames


PEAK_RSS = """
import resource, sys
from flywheel.importers.mapping import load_mapping
from flywheel.importers.run import import_recordings
from flywheel.samples import quiet_native_stderr
from flywheel.store.store import Store
with Store.open(sys.argv[1]) as store, quiet_native_stderr():
    import_recordings(store, [sys.argv[2]], load_mapping(sys.argv[3]), into="everything")
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024)
"""


def peak_rss_mb(recording: Path, mapping: Path, store: Path) -> int:
    """Peak resident memory (MB) of a fresh process importing `recording` (its encoder processes are apart)."""
    done = subprocess.run([sys.executable, "-c", PEAK_RSS, str(store), str(recording), str(mapping)],
                          capture_output=True, text=True, check=True)
    return int(done.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mb", type=float, default=1000.0, help="size of the generated MCAP file")
    args = parser.parse_args()

    from flywheel.importers.mapping import load_mapping
    from flywheel.importers.run import import_recordings
    from flywheel.samples import quiet_native_stderr
    from flywheel.store.store import Store

    import lerobot.datasets.lerobot_dataset  # noqa: F401 - imports are paid before timing, as for the baseline
    import lerobot.datasets.utils  # noqa: F401

    CACHE.mkdir(exist_ok=True)
    recording = generate(CACHE / f"import_{args.mb:g}.mcap", args.mb)
    size = recording.stat().st_size / 2**20
    numeric_topics = ["/arm/joint_states", "/hand/joint_states", "/hand/tactile"]
    with tempfile.TemporaryDirectory(prefix="flywheel-bench-") as scratch:
        scratch = Path(scratch)
        (scratch / "numeric.toml").write_text(NUMERIC_MAPPING)
        (scratch / "all.toml").write_text(NUMERIC_MAPPING + CAMERA_MAPPING)
        read_all(recording, numeric_topics)  # warm the page cache for both sides
        # best of REPEATS for both sides, alternating: this machine's timings wander by 20 % from run to run;
        # each import into a store of its own, so none finds the others' files already stored
        reads, imports, own_reads, rosbags_reads = [], [], [], []
        for attempt in range(REPEATS):
            reads.append(timed(read_all, recording, numeric_topics))
            rosbags_reads.append(timed(read_all_with_rosbags, recording, numeric_topics))
            own_reads.append(timed(read_with_flywheel, recording, numeric_topics))
            assert own_reads[-1][1] == reads[-1][1], "both read the same messages"
            with Store.open(scratch / f"numeric-{attempt}") as store, quiet_native_stderr():
                imports.append(timed(import_recordings, store, [str(recording)],
                                     load_mapping(scratch / "numeric.toml"), into="numeric")[0])
        read_numeric, count = min(reads)[0], reads[0][1]
        import_numeric = min(imports)
        with Store.open(scratch / "store") as store, quiet_native_stderr():
            import_all, report = timed(import_recordings, store, [str(recording)], load_mapping(scratch / "all.toml"),
                                       into="everything")
            pyav, frames = timed(encode_with_pyav, recording, scratch)
        print(f"\nMCAP file of {size:.0f} MB ({count} numeric messages, {frames} camera frames, "
              f"{report.commit.version.summary.frames} dataset frames)")
        print(f"  mcap reader, decode numeric topics   {read_numeric:8.2f} s   (mcap_ros2's decoder)")
        print(f"  the same, rosbags' CDR deserialiser  {min(rosbags_reads)[0]:8.2f} s   (what flywheel decodes with)")
        print(f"  flywheel's reader alone (indexed)    {min(own_reads)[0]:8.2f} s")
        print(f"  flywheel import, numeric features    {import_numeric:8.2f} s   ratio {import_numeric / read_numeric:5.2f}")
        video = import_all - import_numeric
        print(f"  flywheel import, + three cameras     {import_all:8.2f} s   (video part {video:.2f} s)")
        print(f"  PyAV alone, decode + encode cameras  {pyav:8.2f} s   video part / PyAV {video / pyav:5.2f}")
        smaller = generate(CACHE / f"import_{args.mb / 4:g}.mcap", args.mb / 4)
        for path in (smaller, recording):
            peak = peak_rss_mb(path, scratch / "all.toml", scratch / f"rss-{path.stem}")
            print(f"  peak RSS of `flywheel import` (cameras too), {path.stat().st_size / 2**20:5.0f} MB file  {peak:6d} MB")


if __name__ == "__main__":
    main()
