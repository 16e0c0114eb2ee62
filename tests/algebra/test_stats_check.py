"""A folder LeRobot wrote keeps its stats.json; `datasets add` names the channels whose std is not the frames'."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flywheel.algebra.filter import filter_version
from flywheel.algebra.stats_check import std_mismatches
from flywheel.samples import quiet_native_stderr
from flywheel.store.add import add_dataset


def test_an_added_folder_whose_std_lerobot_lost_is_named_and_a_derived_version_has_the_frames_own(store, tmp_path,
                                                                                                 held_wrist_folder):
    with quiet_native_stderr():
        folder = held_wrist_folder(tmp_path / "held", spread=6e-4)
        added = add_dataset(store, "D_held", folder).version
    frames = np.concatenate([np.asarray(v) for v in _state_column(store, added)]).reshape(-1, 2).astype(np.float64)
    (mismatch,) = std_mismatches(store, added)  # the elbow's std survives float32 sums
    assert (mismatch.feature, mismatch.element) == ("observation.state", "wrist_2")
    assert mismatch.frames == pytest.approx(frames[:, 0].std(), rel=1e-6)
    stored = json.loads((store.path(added) / "meta" / "stats.json").read_text())["observation.state"]["std"][0]
    assert mismatch.stored == stored and abs(stored - mismatch.frames) > 0.01 * mismatch.frames
    derived = filter_version(store, "D_held", where="true", into="D_held").version
    assert std_mismatches(store, derived) == []


def test_a_folder_whose_std_is_right_gets_no_note(cli, workspace, tmp_path, held_wrist_folder):
    with quiet_native_stderr():
        folder = held_wrist_folder(tmp_path / "moving", spread=0.3)
    code, out, _ = cli("datasets", "add", "D_moving", str(folder), "--json")
    assert code == 0 and json.loads(out)["std_mismatches"] == []


def test_the_add_command_says_which_std_and_how_to_get_the_frames_own(cli, workspace, tmp_path, held_wrist_folder):
    with quiet_native_stderr():
        folder = held_wrist_folder(tmp_path / "held", spread=6e-4)
    code, out, _ = cli("datasets", "add", "D_held", str(folder))
    assert code == 0
    assert "note: its stats.json std is not its frames' for observation.state wrist_2 " in out
    assert "`flywheel restat D_held@v1 --into D_held`" in out
    code, out, _ = cli("datasets", "show", "D_held")  # said wherever the version is shown
    assert code == 0 and out.rstrip().splitlines()[-1].startswith("note: its stats.json std is not its frames'")
    assert cli("restat", "D_held", "--into", "D_held")[0] == 0
    code, out, _ = cli("datasets", "show", "D_held", "--json")
    assert code == 0 and json.loads(out)["std_mismatches"] == []


def _state_column(store, version):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/held", root=store.path(version)).hf_dataset.with_format("numpy")["observation.state"]


def test_a_summary_that_does_not_describe_the_version_is_not_compared(store, tmp_path, held_wrist_folder):
    import dataclasses

    from flywheel.algebra.summary_cache import read_summaries, save_summaries

    with quiet_native_stderr():
        added = add_dataset(store, "D_held", held_wrist_folder(tmp_path / "held", spread=6e-4)).version
    assert std_mismatches(store, added)
    summaries, _ = read_summaries(store, added)
    state = summaries["observation.state"]
    save_summaries(store, added, {**summaries, "observation.state": dataclasses.replace(state, low=state.low - 1)})
    assert std_mismatches(store, added) == []  # its min is not the version's: some other frames'
