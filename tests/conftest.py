"""Fixtures shared by every test: small real LeRobot datasets, stores and workspaces."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import settings

# property tests check behaviour, never speed: no per-example deadline on a loaded 2-core machine
settings.register_profile("flywheel", deadline=None)
settings.load_profile("flywheel")

from flywheel.samples import SampleSpec, create_sample_dataset, quiet_native_stderr
from flywheel.store.store import Store
from flywheel.workspace import init_workspace

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def sample_source(tmp_path_factory) -> Path:
    """A finalized LeRobot v3.0 dataset with a video feature; never modify it (use `source_copy`)."""
    root = tmp_path_factory.mktemp("samples") / "sample_a"
    with quiet_native_stderr():
        return create_sample_dataset(root, SampleSpec(episodes=2, frames_per_episode=10, seed=0), repo_id="test/a")


@pytest.fixture(scope="session")
def other_source(tmp_path_factory) -> Path:
    """A second dataset with the same schema and different content."""
    root = tmp_path_factory.mktemp("samples") / "sample_b"
    with quiet_native_stderr():
        return create_sample_dataset(root, SampleSpec(episodes=3, frames_per_episode=8, seed=7), repo_id="test/b")


@pytest.fixture(scope="session")
def long_source(tmp_path_factory) -> Path:
    """Ten 20-frame episodes with taxel grids: long enough for the LSTM's window, enough to hold some out."""
    root = tmp_path_factory.mktemp("long") / "src"
    with quiet_native_stderr():
        return create_sample_dataset(root, SampleSpec(episodes=10, frames_per_episode=20, seed=3, tactile_grid=True))


@pytest.fixture(scope="session")
def multi_file_sources(tmp_path_factory) -> tuple[Path, Path]:
    """Two datasets laid out as a large one is, in small: episodes spread over several data and video files in
    several chunk folders (1 MB files, two per chunk; incompressible camera noise and taxel grids fill them)."""
    folder = tmp_path_factory.mktemp("multi_file")
    spec = SampleSpec(episodes=6, frames_per_episode=40, image_size=96, tactile_grid=True, files_size_mb=1,
                      chunks_size=2, camera_noise=256)
    with quiet_native_stderr():
        return tuple(create_sample_dataset(folder / name, dataclasses.replace(spec, seed=seed), repo_id=f"test/{name}")
                     for name, seed in (("a", 0), ("b", 1)))


@pytest.fixture(scope="session")
def two_task_source(tmp_path_factory) -> Path:
    """Two 10-frame episodes whose first five frames are one task ("reach") and last five another ("grasp")."""
    with quiet_native_stderr():
        return create_sample_dataset(tmp_path_factory.mktemp("tasks") / "src",
                                     SampleSpec(episodes=2, frames_per_episode=10, task="reach", second_task="grasp"))


@pytest.fixture(scope="session")
def single_frame_source(tmp_path_factory) -> Path:
    """Two episodes of one frame each: LeRobot stores their n-d statistics in the feature's shape, (5, 3)."""
    with quiet_native_stderr():
        return create_sample_dataset(tmp_path_factory.mktemp("single") / "src",
                                     SampleSpec(episodes=2, frames_per_episode=1, seed=5), repo_id="test/single")


@pytest.fixture(scope="session")
def motors_source(tmp_path_factory) -> Path:
    """The sample dataset with its value names in the `{"motors": [...]}` form of LeRobot's older datasets."""
    root = tmp_path_factory.mktemp("motors") / "src"
    with quiet_native_stderr():
        create_sample_dataset(root, SampleSpec(episodes=2, frames_per_episode=10, seed=0), repo_id="test/motors")
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    for key in ("observation.state", "action"):
        info["features"][key]["names"] = {"motors": info["features"][key]["names"]}
    info_path.write_text(json.dumps(info, indent=4))
    return root


@pytest.fixture(scope="session")
def bframe_source(tmp_path_factory) -> Path:
    """Three 30-frame episodes whose video is H.264 with B-frames (x264's medium preset, a keyframe every
    12 frames), as cameras and other tools record it: packets come in decode order, not in frame order."""
    import av

    root = tmp_path_factory.mktemp("bframes") / "src"
    with quiet_native_stderr():
        create_sample_dataset(root, SampleSpec(episodes=3, frames_per_episode=30, image_size=64, seed=4),
                              repo_id="test/bframes")
    video = next(root.glob("videos/*/*/*.mp4"))
    with av.open(str(video)) as source:
        frames = [frame.to_ndarray(format="rgb24") for frame in source.decode(video=0)]
    encoded = video.with_suffix(".h264.mp4")
    with av.open(str(encoded), "w", format="mp4") as output:
        stream = output.add_stream("libx264", rate=30, options={"g": "12", "bf": "3", "preset": "medium"})
        stream.width, stream.height, stream.pix_fmt = 64, 64, "yuv420p"
        for pixels in frames:
            output.mux(stream.encode(av.VideoFrame.from_ndarray(pixels, format="rgb24")))
        output.mux(stream.encode())
    encoded.replace(video)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"]["observation.images.wrist"]["info"]["video.codec"] = "h264"
    info_path.write_text(json.dumps(info, indent=4))
    return root


@pytest.fixture(scope="session")
def hevc_source(tmp_path_factory) -> Path:
    """Two 30-frame episodes recorded by LeRobot with `vcodec="hevc"`: x265 opens its GOPs (frames shown
    before a keyframe refer to the GOP before it)."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("hevc") / "src"
    camera = {"dtype": "video", "shape": (64, 64, 3), "names": ["height", "width", "channels"]}
    with quiet_native_stderr():
        dataset = LeRobotDataset.create(repo_id="test/hevc", fps=30, root=root, vcodec="hevc", features={
            "observation.images.wrist": camera, "action": {"dtype": "float32", "shape": (2,), "names": None}})
        scene = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
        for _ in range(2):
            for frame in range(30):
                dataset.add_frame({"observation.images.wrist": np.roll(scene, frame, axis=1),
                                   "action": np.zeros(2, np.float32), "task": "pan"})
            dataset.save_episode()
        dataset.finalize()
    return root


@pytest.fixture(scope="session")
def image_sources(tmp_path_factory) -> tuple[Path, Path]:
    """Two datasets of the same schema whose camera is stored as images in the data files (use_videos=False)."""
    folder = tmp_path_factory.mktemp("images")
    return tuple(create_sample_dataset(folder / name, SampleSpec(episodes=episodes, frames_per_episode=frames, seed=seed,
                                                                 camera_dtype="image"), repo_id=f"test/{name}")
                 for name, episodes, frames, seed in (("a", 2, 10, 0), ("b", 3, 8, 7)))


@pytest.fixture(scope="session")
def v21_source(tmp_path_factory) -> Path:
    """Three 12-frame episodes with two cameras in LeRobot v2.1's layout (`flywheel.sample_legacy`), beside a
    README; never modify it (copy it)."""
    from flywheel.sample_legacy import create_v21_sample

    legacy = create_v21_sample(tmp_path_factory.mktemp("v21") / "v21", SampleSpec(
        episodes=3, frames_per_episode=12, seed=11, cameras=("wrist", "scene")), repo_id="test/v21")
    (legacy / "README.md").write_text("recorded with LeRobot 0.3\n")
    return legacy


@pytest.fixture
def held_wrist_folder():
    """Writes, with LeRobot's own recorder, two 300-frame episodes of a wrist held at -pi/2 that moves by `spread`
    and a joint that moves: LeRobot's float32 sums lose the wrist's std when `spread` is small."""
    def write(root: Path, *, spread: float) -> Path:
        import numpy as np
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        features = {"observation.state": {"dtype": "float32", "shape": (2,), "names": ["wrist_2", "elbow"]}}
        with quiet_native_stderr():
            dataset = LeRobotDataset.create(repo_id="test/held", fps=30, root=root, features=features,
                                            use_videos=False)
            rng = np.random.default_rng(0)
            for _ in range(2):
                for _ in range(300):
                    state = np.array([-np.pi / 2 + rng.normal(0, spread), rng.normal(0, 1)], dtype=np.float32)
                    dataset.add_frame({"observation.state": state, "task": "hold"})
                dataset.save_episode()
            dataset.finalize()
        return root

    return write


@pytest.fixture
def source_copy(sample_source, tmp_path) -> Path:
    """A private, writable copy of `sample_source` that a test may damage."""
    destination = tmp_path / "source_copy"
    shutil.copytree(sample_source, destination)
    return destination


def _variant(source: Path, destination: Path, marker: str, *, extra_bytes: int = 0) -> Path:
    """A copy of `source` made distinct by one extra file (datasets may carry extra files, e.g. notes)."""
    shutil.copytree(source, destination)
    (destination / "NOTES.txt").write_text(marker)
    if extra_bytes:
        (destination / "blob.bin").write_bytes(os.urandom(extra_bytes))
    return destination


@pytest.fixture
def variant():
    return _variant


def _write_through(path: Path, *, at: int = 10, keep_time: bool = False) -> None:
    """Flip one byte of a stored file in place, as a root process can (read-only bits do not stop it): every
    version sharing the body by hard link changes; with `keep_time`, its modification time is put back."""
    before = os.stat(path)
    os.chmod(path, 0o644)
    with open(path, "r+b") as stream:
        stream.seek(at)
        byte = stream.read(1)
        stream.seek(at)
        stream.write(bytes([byte[0] ^ 0xFF]))
    if keep_time:
        os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns))


@pytest.fixture
def write_through():
    return _write_through


@pytest.fixture
def store(tmp_path) -> Store:
    with Store.open(tmp_path / "datasets") as opened:
        yield opened


@pytest.fixture
def workspace(tmp_path, monkeypatch) -> Path:
    """A fresh workspace, made the current directory, with no FLYWHEEL_* variables in the way."""
    for name in list(os.environ):
        if name.startswith("FLYWHEEL_"):
            monkeypatch.delenv(name)
    folder = init_workspace(tmp_path / "ws")
    monkeypatch.chdir(folder)
    return folder


def _run_flywheel(*args: str, cwd: Path | None = None, env: dict[str, str] | None = None,
                  timeout: float = 300) -> subprocess.CompletedProcess:
    """The CLI in a child process (for exit codes, imports and crash tests)."""
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("FLYWHEEL_")}
    full_env.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "flywheel", *args], cwd=cwd, env=full_env,
        capture_output=True, text=True, timeout=timeout,
    )


@pytest.fixture
def flywheel_process():
    return _run_flywheel


@pytest.fixture
def algebra_store(store, sample_source, other_source):
    """A store holding D_a (2 episodes x 10 frames) and D_b (3 episodes x 8 frames), same schema."""
    from flywheel.store.add import add_dataset

    add_dataset(store, "D_a", sample_source)
    add_dataset(store, "D_b", other_source)
    return store


@pytest.fixture
def cli(capsys):
    """Run `flywheel ARGS...` in this process; returns (exit code, stdout, stderr)."""
    from flywheel.cli.main import main

    def run(*args: str) -> tuple[int, str, str]:
        code = main(list(args))
        out, err = capsys.readouterr()
        return code, out, err

    return run


def _load(store, ref):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/x", root=store.path(store.resolve(ref)), video_backend="pyav")


def _float64_moment(values, stat: str):
    import numpy as np

    channels = np.asarray(values, dtype=np.float64).reshape(-1, values.shape[-1] if values.ndim > 1 else 1)
    return channels.mean(axis=0) if stat == "mean" else channels.std(axis=0)


def _assert_stats_from_scratch(store, ref, video_key="observation.images.wrist"):
    """stats.json and every episode's stats equal LeRobot's own computation over the output's frames, with the
    mean and std of stats.json the values' own (float64)."""
    from lerobot.datasets.compute_stats import aggregate_feature_stats, get_feature_stats

    import json

    import numpy as np
    import pandas as pd

    from flywheel.tables import read_parquet

    dataset = _load(store, ref)
    stored = json.loads((dataset.root / "meta" / "stats.json").read_text())
    rows = pd.concat([read_parquet(p) for p in sorted((dataset.root / "meta" / "episodes").glob("*/*.parquet"))])
    rows = rows.sort_values("episode_index").to_dict("records")
    table = dataset.hf_dataset.with_format("numpy")
    for key, feature in dataset.meta.features.items():
        if feature["dtype"] in ("video", "image", "string"):
            continue
        values = np.asarray(table[key])
        if values.ndim > 2 and len(values) == 1:  # a one-frame dataset: reduced like several (stats.numeric_stats)
            expected = {**get_feature_stats(values.reshape(-1, values.shape[-1]), axis=0, keepdims=False),
                        "count": np.array([1])}
        else:
            expected = get_feature_stats(values, axis=0, keepdims=values.ndim == 1)
        for stat, value in expected.items():
            found = np.asarray(stored[key][stat]).reshape(np.shape(value))
            if stat in ("mean", "std"):  # the values' own (stats.mean_and_std), not LeRobot's float32 sums'
                value = _float64_moment(values, stat).reshape(np.shape(value))
                np.testing.assert_allclose(found, value, rtol=1e-7, atol=1e-9, err_msg=f"{ref} {key} {stat}")
                continue
            np.testing.assert_allclose(found, value, rtol=1e-5, atol=1e-6, err_msg=f"{ref} {key} {stat}")
        episodes = np.asarray(table["episode_index"])
        for index in range(dataset.meta.total_episodes):
            part = values[episodes == index]
            if part.ndim > 2 and len(part) == 1:  # LeRobot keeps one frame's shape; reduced like several frames
                per_episode = {**get_feature_stats(part[0], axis=0, keepdims=False), "count": np.array([1])}
            else:
                per_episode = get_feature_stats(part, axis=0, keepdims=part.ndim == 1)
            assert np.shape(per_episode["mean"]) == np.shape(expected["mean"]), f"{ref} {key} episode {index}"
            row = rows[index]
            for stat in ("mean", "std", "min", "max", "count", "q01", "q50", "q99"):
                stored_stat = np.asarray(row[f"stats/{key}/{stat}"]).reshape(np.shape(per_episode[stat]))
                if stat in ("mean", "std") and not np.allclose(stored_stat, per_episode[stat], rtol=1e-5, atol=1e-6):
                    # an episode carried unchanged keeps the statistics its source had (LeRobot's, where
                    # LeRobot wrote it); those Flywheel computes are the values' own (stats.mean_and_std)
                    np.testing.assert_allclose(stored_stat, _float64_moment(part, stat).reshape(np.shape(per_episode[stat])),
                                               rtol=1e-7, atol=1e-9, err_msg=f"{ref} {key} episode {index} {stat}")
                else:
                    np.testing.assert_allclose(stored_stat, per_episode[stat], rtol=1e-5, atol=1e-6)
    if video_key not in dataset.meta.features:  # a version without that camera (select --drop)
        assert video_key not in stored and not any(name.startswith(f"stats/{video_key}/") for name in rows[0])
        return
    per_episode_video = [
        {s: np.asarray(rows[i][f"stats/{video_key}/{s}"], dtype=float).reshape(-1 if s == "count" else (-1, 1, 1))
         for s in ("mean", "std", "min", "max", "count")}
        for i in range(dataset.meta.total_episodes)
    ]
    pooled = aggregate_feature_stats(per_episode_video)
    for stat in ("mean", "std", "min", "max"):
        np.testing.assert_allclose(np.asarray(stored[video_key][stat]).reshape(-1), pooled[stat].reshape(-1), rtol=1e-6)



@pytest.fixture
def assert_stats():
    """Check that a version's stats.json and per-episode statistics equal LeRobot's computation from scratch."""
    return _assert_stats_from_scratch


RIG_SESSION = dict(mode="shared-autonomy", episodes=2, into="D_uni", resolution=32, seed=0, renderer="tiny")


@pytest.fixture(scope="session")
def rig_request() -> dict:
    """The keyword arguments of `rig_session`'s CollectRequest, for tests that record comparable sessions."""
    return dict(RIG_SESSION)


@pytest.fixture(scope="session")
def rig_session(tmp_path_factory):
    """A real scripted shared-autonomy session (2 episodes, 32 px cameras) recorded into a fresh store."""
    from flywheel.rig.session import CollectRequest, collect

    with Store.open(tmp_path_factory.mktemp("rig") / "datasets") as opened, quiet_native_stderr():
        report = collect(opened, CollectRequest(**RIG_SESSION))
        yield opened, report


@pytest.fixture(scope="session")
def trained(rig_session, tmp_path_factory):
    """(policies folder, a uni-ahfe policy and an lstm policy) trained a few steps on `rig_session`."""
    from flywheel.policies.registry import PolicyRegistry
    from flywheel.train.run import TrainSettings, train

    store, report = rig_session
    root = tmp_path_factory.mktemp("policies")
    data = [str(report.commit.version.key)]
    vla = train(store, PolicyRegistry(root), "uni-ahfe", data, into="pi_uni", settings=TrainSettings(steps=4, batch_size=4))
    lstm = train(store, PolicyRegistry(root), "lstm", data, into="hand", settings=TrainSettings(steps=2, batch_size=2))
    return root, vla, lstm


@pytest.fixture
def registered_policies():
    """A factory: a policies folder at ROOT holding COUNT versions of NAME, each a small file of its own (`run`
    tells two trainings' weights apart) registered as a training registers its weights; for what the registry
    does with versions, not what the weights do."""
    from flywheel.policies.registry import PolicyRegistry

    def make(root: Path, count: int, name: str = "p", run: str = "here") -> PolicyRegistry:
        registry = PolicyRegistry(root)
        for number in range(count):
            staged = registry.staging()
            (staged / "model.safetensors").write_bytes(f"{run}: weights {number}".encode())
            registry.register(name, staged, {"recipe": "lstm", "steps": number, "datasets": [],
                                             "created": "2026-12-24T00:00:00+00:00"})
        return registry

    return make


@pytest.fixture
def turn_workspace(workspace, rig_session, trained):
    """A workspace holding `trained`'s policies (a private copy) and the version they were trained on, with a
    two-trial benchmark spec: what `flywheel iterate` turns."""
    from flywheel.store.transfer import transfer

    rig_store, report = rig_session
    with Store.open(workspace / "datasets") as store:
        transfer(rig_store, store, [str(report.commit.version.key)])
    shutil.rmtree(workspace / "policies")
    shutil.copytree(trained[0], workspace / "policies")
    (workspace / "short.toml").write_text('description = "two short trials"\ntrials = 2\nseed = 10000\n'
                                          'max_seconds = 2.0\n')
    return workspace


@pytest.fixture
def version_like():
    """Makes a version with another version's files (and a note, unless `same_content`) and the given lineage,
    as a merge or a collection session would record it, without running one."""
    from flywheel.store.records import Lineage
    from flywheel.store.staging import commit, staging

    def make(store, name, *, like, operation, params, parents=(), same_content=False):
        with staging(store) as area:
            for entry in store.catalog.files(like.key):
                area.link(entry)
            if not same_content:
                (area.path / "NOTES.txt").write_text(name)
            return commit(store, area, name, summary=like.summary, episodes=store.catalog.episodes(like.key),
                          lineage=Lineage(operation, params), parents=list(parents)).version

    return make


@pytest.fixture(scope="session")
def rig_world():
    """One headless rig (arm + XHand) for physics and sensing tests; tests reset it with their own scene."""
    from flywheel.rig.cameras import CameraSetup
    from flywheel.rig.embodiment import XHAND
    from flywheel.rig.world import RigConfig, World

    world = World(RigConfig(XHAND, cameras=CameraSetup(resolution=32, renderer="tiny")))
    yield world
    world.close()


@pytest.fixture
def write_report():
    """Write an evaluation report as `flywheel eval --report` does, with the given trial outcomes."""
    from flywheel.rig.evaluate import EvalReport, EvalRequest, TrialResult

    def write(path, outcomes, *, policy="pi@v1", seed=10_000, datasets=("D_uni@v1",), **request):
        asked = EvalRequest(policy=policy, policies="unused", trials=len(outcomes), seed=seed, **request)
        trials = [TrialResult(i, seed + i, "mug", None, False, won, "placed" if won else "the object is not in the box",
                              90, 3.0, 0.01 if won else 0.1, won, 0.1 if won else 0.0, 1.0)
                  for i, won in enumerate(outcomes)]
        report = EvalReport(policy, {k: v for k, v in vars(asked).items() if k != "policies"}, trials,
                            provenance={"recipe": "uni-ahfe", "datasets": [{"id": "abc", "ref": d} for d in datasets]})
        report.write(path)
        return path

    return write


@pytest.fixture
def private_temp(tmp_path, monkeypatch):
    """The temp folder every tempfile call uses during the test, empty at its start (torch may put a cache
    folder of its own there on import); also for tests that call LeRobot's own config loading on purpose,
    which leaves a file there per call."""
    folder = tmp_path / "temp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder
