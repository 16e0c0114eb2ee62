"""Collection sessions: real scripted sessions recorded into the store, loaded back with LeRobot."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flywheel.errors import UsageError
from flywheel.rig.modes import PICK_PLACE
from flywheel.rig.session import CollectRequest, collect
from flywheel.samples import quiet_native_stderr
from flywheel.store.store import Store
from flywheel.tables import read_parquet

pytestmark = pytest.mark.slow


def _episode_columns(store, version, episode: int) -> dict[str, np.ndarray]:
    root = store.path(version)
    import pandas as pd

    table = pd.concat([read_parquet(path) for path in sorted((root / "data").rglob("*.parquet"))])
    rows = table[table["episode_index"] == episode]
    return {name: np.stack([np.asarray(v) for v in rows[name]]) for name in
            ("observation.state", "action", "observation.tactile.force", "observation.effort", "intervention")}


def test_session_yields_a_dataset_lerobot_loads(rig_session, assert_stats):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    store, report = rig_session
    version = report.commit.version
    assert_stats(store, str(version.key))  # wrist 2 hardly moves: float32 sums would lose its std
    assert len(report.episodes) == 2 and version.summary.episodes == 2
    dataset = LeRobotDataset(repo_id="local/D_uni", root=store.path(version), video_backend="pyav")
    assert dataset.meta.fps == 30 and dataset.num_episodes == 2
    item = dataset[5]
    assert tuple(item["observation.state"].shape) == (18,) and tuple(item["action"].shape) == (18,)
    assert tuple(item["observation.tactile.force"].shape) == (5, 3)
    assert tuple(item["observation.tactile.grid"].shape) == (5, 10, 12, 3)
    assert tuple(item["observation.images.wrist"].shape) == (3, 32, 32)
    assert dataset.meta.features["observation.images.wrist"]["info"]["video.codec"] == "h264"  # the rig's default
    assert item["task"] == PICK_PLACE
    names = dataset.meta.features["observation.state"]["names"]
    assert names[:6] == ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]
    assert names[6] == "thumb_rota1" and len(names) == 18


def test_session_episodes_carry_metadata_and_outcomes(rig_session):
    store, report = rig_session
    records = store.catalog.episodes(report.commit.version.key)
    for index, record in enumerate(records):
        meta = record.metadata
        assert meta["source"] == "sim" and meta["mode"] == "shared-autonomy" and meta["operator"] == "scripted"
        assert meta["scene"] == "random" and meta["seed"] == index and meta["object_set"] == "seen"
        assert meta["embodiment"] == "xhand" and meta["copilot"] == "force"
        assert meta["success"] is report.episodes[index].success and isinstance(meta["outcome"], str)
    assert report.successes >= 1  # the scripted operator with the force copilot places seen objects
    columns = _episode_columns(store, report.commit.version, 0)
    assert set(np.unique(columns["intervention"])) == {1}  # a (simulated) human drives the arm throughout
    assert columns["observation.tactile.force"][:, :, 2].max() > 1.0  # the grasp is felt
    summary = report.summary()
    assert summary["episodes"] == 2 and summary["demos_per_hour"] > 0 and summary["operator_active_s"] > 0


def test_same_seed_same_episode_in_fresh_processes(tmp_path, flywheel_process):
    """Two `flywheel collect` runs of the same seed record identical frames (each a fresh process)."""
    columns = []
    for run in ("a", "b"):
        result = flywheel_process("--store", str(tmp_path / run), "collect", "--mode", "shared-autonomy",
                                  "--episodes", "1", "--seed", "1", "--into", "D_x", "--resolution", "32",
                                  "--renderer", "tiny", *(["--json"] if run == "a" else []))
        assert result.returncode == 0, result.stderr
        if run == "b":  # progress lines reach stderr while the encoder's native banner does not
            assert "  episode    0 " in result.stderr and "Svt" not in result.stderr
        with Store.open(tmp_path / run) as opened:
            columns.append(_episode_columns(opened, opened.catalog.latest("D_x"), 0))
    _assert_same_frames(columns[0], columns[1])


def test_a_session_into_an_existing_name_appends(rig_session, rig_request, store, assert_stats):
    reference_store, reference = rig_session
    request = CollectRequest(**{**rig_request, "episodes": 1, "seed": 1, "into": "D_x"})
    with quiet_native_stderr():
        first = collect(store, request)
        second = collect(store, dataclasses.replace(request, seed=7))
    appended = second.commit.version
    assert appended.key.seq == 2 and appended.summary.episodes == 2
    assert [p.key for p in appended.parents] == [first.commit.version.key]
    assert [r.metadata["seed"] for r in store.catalog.episodes(appended.key)] == [1, 7]
    assert_stats(store, str(appended.key))
    # the same seed records the same episode, whatever ran before it in this process
    _assert_same_frames(_episode_columns(store, first.commit.version, 0),
                        _episode_columns(reference_store, reference.commit.version, 1))


def test_a_disturbed_session_records_the_operators_actions_while_the_arm_wanders(rig_session, rig_request, store):
    """Same seed with and without: the operator's actions agree through the approach, the arm's joints do not."""
    reference_store, reference = rig_session
    request = CollectRequest(**{**rig_request, "episodes": 1, "into": "D_dart", "disturbance_m": 0.03})
    with quiet_native_stderr():
        version = collect(store, request).commit.version
    assert store.catalog.episodes(version.key)[0].metadata["disturbance_m"] == 0.03
    clean = _episode_columns(reference_store, reference.commit.version, 0)
    disturbed = _episode_columns(store, version, 0)
    approach = slice(0, 30)  # the first second: the operator heads for the hover point above the object
    assert np.allclose(disturbed["action"][approach, :6], clean["action"][approach, :6], atol=1e-6)
    gap = np.abs(disturbed["observation.state"][approach, :6] - clean["observation.state"][approach, :6]).max()
    assert gap > 0.01, gap


def test_a_session_the_existing_name_cannot_take_is_refused_before_it_runs(store, rig_request, tmp_path):
    from flywheel.errors import ConflictError
    from flywheel.samples import SampleSpec, create_sample_dataset
    from flywheel.store.add import add_dataset

    with quiet_native_stderr():
        add_dataset(store, "D_x", create_sample_dataset(tmp_path / "src", SampleSpec(episodes=1, frames_per_episode=4)))
    with pytest.raises(ConflictError, match=r"--into D_x: cannot append to D_x@v1: feature 'control.arm' is "
                                            r"missing from D_x@v1"):
        collect(store, CollectRequest(**{**rig_request, "into": "D_x"}))
    assert store.catalog.latest("D_x").key.seq == 1 and not list(store.layout.sessions.glob("*"))


def test_a_session_into_an_existing_name_keeps_its_video_codec(store, rig_request):
    from flywheel.errors import ConflictError
    from flywheel.rig.session import stored_video_codecs

    request = CollectRequest(**{**rig_request, "episodes": 1, "into": "D_x"})
    with quiet_native_stderr():
        collect(store, dataclasses.replace(request, video_codec="av1"))
        appended = collect(store, request).commit.version  # no codec named: NAME's
    assert appended.summary.episodes == 2 and stored_video_codecs(store, appended) == {"av1"}
    with pytest.raises(ConflictError, match=r"cannot append to D_x@v2: its videos are av1, this session's h264"):
        collect(store, dataclasses.replace(request, video_codec="h264"))
    assert store.catalog.latest("D_x").key.seq == 2


def _assert_same_frames(mine: dict, theirs: dict) -> None:
    for name in theirs:
        assert np.array_equal(mine[name], theirs[name]), name


def test_two_workers_record_the_same_episodes_in_order(rig_session, rig_request, store):
    reference_store, reference = rig_session
    with quiet_native_stderr():
        report = collect(store, CollectRequest(**{**rig_request, "workers": 2, "into": "D_w"}))
    assert [e.index for e in report.episodes] == [0, 1]
    mine = store.catalog.episodes(report.commit.version.key)
    theirs = reference_store.catalog.episodes(reference.commit.version.key)
    for key in ("seed", "scene", "object", "session_episode", "success"):
        assert [e.metadata[key] for e in mine] == [e.metadata[key] for e in theirs], key
    for episode in (0, 1):
        _assert_same_frames(_episode_columns(store, report.commit.version, episode),
                            _episode_columns(reference_store, reference.commit.version, episode))


def test_ctrl_c_keeps_the_finished_episodes(store, rig_request):
    def interrupt_after_first(episode) -> None:
        os.kill(os.getpid(), signal.SIGINT)  # as a user's Ctrl-C: handled by the session, not raised

    with quiet_native_stderr():
        report = collect(store, CollectRequest(**{**rig_request, "episodes": 4, "into": "D_int"}),
                         on_episode=interrupt_after_first)
    # the episode in progress when Ctrl-C lands is dropped (on a loaded machine that may be the third)
    finished = len(report.episodes)
    assert report.interrupted and 1 <= finished < 4
    assert [e.index for e in report.episodes] == list(range(finished))
    assert report.commit.version.summary.episodes == finished


def test_gui_without_a_display_is_refused(store, rig_request, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(UsageError, match="--gui needs a display"):
        collect(store, CollectRequest(**{**rig_request, "gui": True}))
    monkeypatch.setenv("DISPLAY", ":0")
    with pytest.raises(UsageError, match="one window shows one rig"):
        collect(store, CollectRequest(**{**rig_request, "gui": True, "workers": 2}))


@pytest.mark.skipif(not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")),
                    reason="pybullet's GUI needs a display; none is set here")
def test_a_session_with_the_gui_records_an_episode(store, rig_request):
    with quiet_native_stderr():
        report = collect(store, CollectRequest(**{**rig_request, "episodes": 1, "gui": True, "into": "D_gui"}))
    assert report.commit.version.summary.episodes == 1 and report.renderer == "tiny"


def test_collect_refuses_to_fork_from_a_process_that_used_egl(store, rig_request, monkeypatch):
    from flywheel.rig import cameras

    monkeypatch.setattr(cameras, "EGL_PROCESSES", {os.getpid()})
    with pytest.raises(UsageError, match="drawn with the EGL renderer"):
        collect(store, CollectRequest(**{**rig_request, "episodes": 1, "into": "D_egl"}))
    assert store.catalog.latest("D_egl") is None and not list(store.layout.sessions.iterdir())


@pytest.mark.parametrize("change, message", [
    ({"episodes": 0}, "--episodes 0"),
    ({"mode": "juggling"}, "unknown mode"),
    ({"objects": "nowhere.toml"}, "nowhere.toml"),
    ({"resolution": 16}, "at least 32 px"),
    ({"resolution": 100_000}, "--resolution 100000: at most 4096 px"),
    ({"resolution": 33}, r"--resolution 33: give an even number of px \(the video encoders need one\), e.g. 34"),
    ({"copilot": "force:abc"}, r"copilot 'force:abc': the gain 'abc' is not a number of 1/N, 0 or more"),
    ({"copilot": "force:-1"}, "the gain '-1' is not a number"),
    ({"copilot": "force:nan"}, "the gain 'nan' is not a number"),
    ({"takeover_after": 3.0}, "--takeover-after 3: only --mode corrective hands over from a policy"),
    ({"seed": -1}, r"--seed -1: scene seeds are non-negative integers \(episode i uses SEED \+ i\)"),
    ({"video_codec": "vp9"}, "unknown video codec 'vp9'; choose one of av1, h264"),
    ({"workers": 2, "operator": "keyboard"}, "only the scripted operator"),
    ({"into": "bad name"}, "bad name"),
    ({"max_seconds": -1.0}, "--max-seconds -1: give a positive time limit"),
    ({"max_seconds": float("inf")}, "--max-seconds inf"),
    ({"operator": "scripted:jittery"}, "scripted:steady"),
    ({"disturbance_m": 0.5}, r"--disturbance 0.5: give the offset's standard deviation in metres, from 0 \(off\)"),
    ({"mode": "handheld", "disturbance_m": 0.03}, "the free-floating hand .* has no arm: drop --disturbance"),
])
def test_bad_requests_fail_before_anything_runs(store, rig_request, change, message):
    with pytest.raises(UsageError, match=message):
        collect(store, CollectRequest(**{**rig_request, **change}))
    assert store.catalog.latest("D_uni") is None


def test_a_worker_killed_mid_episode_loses_only_that_episode(store, rig_request, monkeypatch):
    monkeypatch.setenv("FLYWHEEL_TEST_CRASH_AT", "rig-episode-1")  # kill -9 ten frames into episode 1
    with quiet_native_stderr():
        report = collect(store, CollectRequest(**{**rig_request, "episodes": 3, "workers": 2, "into": "D_crash"}))
    assert "worker 1 died" in report.error
    assert [e.index for e in report.episodes] == [0, 2]
    version = report.commit.version
    assert [r.metadata["seed"] for r in store.catalog.episodes(version.key)] == [0, 2]


def _wait_until_unlocked(store_root: Path, timeout: float = 60.0) -> list[Path]:
    """The session journals left in the store, once no process holds them (the orphaned worker has stopped)."""
    import fcntl

    deadline = time.monotonic() + timeout
    journals = sorted((store_root / ".flywheel" / "sessions").iterdir())
    for journal in journals:
        while True:
            with open(journal / "lock") as handle:
                try:
                    fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    assert time.monotonic() < deadline, f"{journal} stayed locked"
                    time.sleep(0.2)
    return journals


def test_a_killed_session_process_loses_only_the_episode_in_progress(tmp_path, flywheel_process, rig_session):
    """kill -9 of `flywheel collect` itself after its first episode: the next collect registers that episode."""
    reference_store, reference = rig_session
    root = tmp_path / "datasets"
    common = ["--mode", "shared-autonomy", "--resolution", "32", "--renderer", "tiny", "--seed", "0"]
    killed = flywheel_process("--store", str(root), "collect", *common, "--episodes", "4", "--into", "D_k",
                              env={"FLYWHEEL_TEST_CRASH_AT": "session-after-episode-0"})
    assert killed.returncode == -signal.SIGKILL
    assert len(_wait_until_unlocked(root)) == 1
    with Store.open(root) as opened:
        assert opened.catalog.latest("D_k") is None  # nothing registered yet
    after = flywheel_process("--store", str(root), "collect", *common, "--episodes", "1", "--into", "D_next")
    assert after.returncode == 0, after.stderr
    assert "registered the finished episodes of an interrupted session as D_k@v1" in after.stdout
    with Store.open(root) as opened:
        recovered = opened.catalog.latest("D_k")
        # episode 0 and whatever the orphaned worker finished before it noticed; never the one it dropped
        finished = recovered.summary.episodes
        assert 1 <= finished < 4 and recovered.lineage.params["recovered"] is True
        assert [r.metadata["seed"] for r in opened.catalog.episodes(recovered.key)] == list(range(finished))
        _assert_same_frames(_episode_columns(opened, recovered, 0),
                            _episode_columns(reference_store, reference.commit.version, 0))
    assert not list((root / ".flywheel" / "sessions").iterdir())


def test_a_session_killed_after_registering_is_not_registered_twice(tmp_path, flywheel_process):
    root = tmp_path / "datasets"
    common = ["--mode", "shared-autonomy", "--resolution", "32", "--renderer", "tiny", "--episodes", "1"]
    killed = flywheel_process("--store", str(root), "collect", *common, "--into", "D_k",
                              env={"FLYWHEEL_TEST_CRASH_AT": "session-registered"})
    assert killed.returncode == -signal.SIGKILL
    assert len(_wait_until_unlocked(root)) == 1  # the journal outlived its registered version
    after = flywheel_process("--store", str(root), "collect", *common, "--into", "D_next", "--json")
    assert after.returncode == 0, after.stderr
    assert json.loads(after.stdout)["recovered"] == []
    with Store.open(root) as opened:
        assert [v.key.seq for v in opened.catalog.versions("D_k")] == [1]
    assert not list((root / ".flywheel" / "sessions").iterdir())


def test_a_scripted_session_imports_no_torch(workspace):
    """Only a learned copilot or policy needs torch; the recording writes LeRobot's format without it."""
    probe = ("import sys, runpy\nsys.argv = ['flywheel', 'collect', *sys.argv[1:]]\n"
             "try:\n    runpy.run_module('flywheel', run_name='__main__')\nexcept SystemExit as e:\n    code = e.code\n"
             "print('HEAVY=' + ','.join(m for m in ('torch', 'lerobot.datasets.utils') if m in sys.modules), "
             "file=sys.stderr)\n")
    done = subprocess.run([sys.executable, "-c", probe, "--mode", "force-control", "--episodes", "1", "--resolution",
                           "32", "--renderer", "tiny", "--into", "D_light"], cwd=workspace, capture_output=True, text=True)
    assert "collected 1 episode(s)" in done.stdout, done.stderr
    assert done.stderr.rstrip().endswith("HEAVY="), done.stderr


def test_the_collect_command_refuses_a_disturbance_out_of_range_in_one_line(cli, workspace):
    code, _, err = cli("collect", "--mode", "shared-autonomy", "--episodes", "1", "--into", "D_x",
                       "--disturbance", "-0.02")
    assert code != 0 and "--disturbance -0.02: give the offset's standard deviation" in err
    assert len(err.strip().splitlines()) == 1
