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


def test_add_names_the_features_whose_quantiles_lerobot_averaged_as_verify_stats_does(store, tmp_path,
                                                                                      held_wrist_folder):
    from flywheel.algebra.restat import restat_version
    from flywheel.algebra.stats_audit import audit_stats
    from flywheel.algebra.stats_check import quantiles_off
    from flywheel.dataset_files import LEROBOT_COLUMNS

    added = add_dataset(store, "D_held", held_wrist_folder(tmp_path / "held", spread=0.3)).version
    from_summaries = quantiles_off(store, added)
    from_frames = {d.feature for d in audit_stats(store, added).deviations
                   if d.stat.startswith("q") and d.feature not in LEROBOT_COLUMNS}
    assert from_summaries == ["observation.state"] and set(from_summaries) == from_frames
    assert quantiles_off(store, restat_version(store, "D_held", into="D_held").version) == []


def test_one_episode_keeps_its_own_quantiles_so_add_says_nothing(cli, workspace, tmp_path):
    from flywheel.samples import SampleSpec, create_sample_dataset

    with quiet_native_stderr():
        folder = create_sample_dataset(tmp_path / "one", SampleSpec(episodes=1, frames_per_episode=30))
    code, out, _ = cli("datasets", "add", "D_one", str(folder), "--json")
    assert code == 0 and json.loads(out)["quantiles_off"] == []
    with quiet_native_stderr():
        two = create_sample_dataset(tmp_path / "two", SampleSpec(episodes=2, frames_per_episode=30))
    code, out, _ = cli("datasets", "add", "D_two", str(two))
    assert code == 0 and "note: its stats.json quantiles are not its frames' for observation.state, " in out
