"""`datasets verify --stats`: every stored statistic against the statistics of the version's own frames."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.algebra.filter import filter_version
from flywheel.algebra.merge import merge_versions
from flywheel.algebra.stats_audit import audit_stats, deviating_elements
from flywheel.store.add import add_dataset
from flywheel.store.verify import verify


def test_a_version_flywheel_wrote_has_its_frames_statistics(algebra_store):
    merged = merge_versions(algebra_store, ["D_a", "D_b"], into="D_ab").commit.version
    audit = audit_stats(algebra_store, merged)
    assert audit.ok, audit.groups()
    assert (audit.episodes, audit.frames) == (5, 2 * 10 + 3 * 8)
    assert {"observation.state", "observation.tactile.force", "task_index"} <= set(audit.numeric)
    assert audit.cameras == ["observation.images.wrist"]


def test_a_wrong_statistic_is_named_by_file_feature_statistic_and_element(store, sample_source, tmp_path):
    folder = tmp_path / "edited"
    shutil.copytree(sample_source, folder)
    path = folder / "meta" / "stats.json"
    stats = json.loads(path.read_text())
    state = stats["observation.state"]
    state["mean"][1] += 0.05 * state["std"][1]  # 5 % of its std: what normalisation would see
    stats["observation.images.wrist"]["max"][2] = [[0.5]]
    stats["intervention"]["count"] = [stats["intervention"]["count"][0] - 1]
    del stats["observation.effort"]
    path.write_text(json.dumps(stats))
    audit = audit_stats(store, add_dataset(store, "D_edited", folder).version)
    found = {(d.feature, d.stat, d.element) for d in audit.deviations if not d.stat.startswith("q")}
    assert found == {("observation.state", "mean", "shoulder_lift"), ("observation.images.wrist", "max", "channel 2"),
                     ("intervention", "count", ""), ("observation.effort", "missing", "")}
    assert audit.deviations[0].describe() == "observation.effort: no statistics stored"  # worst first
    assert not audit.ok


def test_lerobots_lost_std_is_found_in_stats_json_and_in_each_episode(store, tmp_path, held_wrist_folder):
    added = add_dataset(store, "D_held", held_wrist_folder(tmp_path / "held", spread=6e-4)).version
    audit = audit_stats(store, added)
    (std,) = [d for d in audit.deviations if d.stat == "std"]  # the elbow's survives float32 sums
    frames = _state(store, added)
    assert (std.feature, std.element) == ("observation.state", "wrist_2")
    assert std.frames == pytest.approx(frames[:, 0].std(), rel=1e-7)
    (episodes,) = [g for g in audit.episode_deviations if g.stat == "std"]
    assert (episodes.feature, episodes.episodes, episodes.worst.element) == ("observation.state", 2, "wrist_2")
    groups = {(g.where, g.stat): g for g in audit.groups()}
    (quantiles,) = [g for g in audit.groups() if g.stat.startswith("q")]  # LeRobot averaged them: said once
    assert quantiles.where == "meta/stats.json" and quantiles.stat == ", ".join(
        sorted({d.stat for d in audit.deviations if d.stat.startswith("q")}))
    assert groups["meta/episodes", "std"].describe().startswith("std off its frames' for 1 feature(s) in 2 episode(s);")
    assert groups["meta/stats.json", "std"].describe().startswith("std off its frames' for 1 feature(s); worst std "
                                                                   "of observation.state wrist_2 ")


def test_verify_checks_the_statistics_of_intact_versions_only(store, tmp_path, held_wrist_folder, sample_source):
    damaged = add_dataset(store, "D_held", held_wrist_folder(tmp_path / "held", spread=6e-4)).version
    intact = filter_version(store, str(add_dataset(store, "D_a", sample_source).version.key), where="true",
                            into="D_m")
    table = next((store.path(damaged) / "data").rglob("*.parquet"))
    os.chmod(table, 0o644)
    table.write_bytes(table.read_bytes()[:-10])
    assert verify(store).audits == []  # only with `stats`
    report = verify(store, stats=True)
    assert {audit.version for audit in report.audits} == {"D_a@v1", str(intact.version.key)}
    assert {p.kind for p in report.problems if p.version == "D_held@v1"} == {"changed"}


def test_the_verify_command_lists_each_statistic_off_and_the_way_to_the_frames_own(cli, workspace, tmp_path,
                                                                                    held_wrist_folder):
    cli("datasets", "add", "D_held", str(held_wrist_folder(tmp_path / "held", spread=6e-4)))
    code, out, _ = cli("datasets", "verify", "--stats", "D_held")
    assert code == 7
    lines = out.splitlines()
    assert any(line.startswith("stats      D_held@v1  meta/episodes: std off its frames' for 1 feature(s) in 2 "
                               "episode(s); worst episode ") and "wrist_2" in line for line in lines)
    assert "statistics of 1 against their frames: " in out and "`flywheel restat D_held@v1 --into D_held`" in out
    code, out, _ = cli("datasets", "verify", "--stats", "D_held", "--json")
    (audit,) = json.loads(out)["stats"]
    assert code == 7 and audit["ok"] is False and audit["episodes"] == 2 and audit["frames"] == 600
    assert {"feature": "observation.state", "stat": "std", "element": "wrist_2"}.items() <= next(
        d for d in audit["deviations"] if d["stat"] == "std").items()
    assert cli("restat", "D_held", "--into", "D_held")[0] == 0
    code, out, _ = cli("datasets", "verify", "--stats", "D_held")
    assert code == 0 and out.rstrip().endswith("statistics of 1 against their frames: ok")


def _state(store, version) -> np.ndarray:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    table = LeRobotDataset("test/held", root=store.path(version)).hf_dataset.with_format("numpy")
    return np.asarray(table["observation.state"], dtype=np.float64)


channels = st.integers(min_value=1, max_value=5)
values = st.floats(min_value=-100, max_value=100, allow_nan=False)
spreads = st.floats(min_value=0, max_value=10, allow_nan=False)


@given(st.data(), channels)
def test_an_element_moved_past_its_tolerance_is_found_and_one_moved_less_is_not(data, width):
    mean = np.array(data.draw(st.lists(values, min_size=width, max_size=width)))
    std = np.array(data.draw(st.lists(spreads, min_size=width, max_size=width)))
    truth = {"mean": mean, "std": std, "min": mean - 3 * std, "max": mean + 3 * std, "q50": mean,
             "count": np.array([100])}
    stat = data.draw(st.sampled_from(["mean", "std", "min", "max", "q50", "count"]))
    at = data.draw(st.integers(min_value=0, max_value=(0 if stat == "count" else width - 1)))
    precision = 1e-6 * max(1.0, abs(float(mean[at] if stat == "std" else truth[stat][at])))
    # the documented tolerances: a percent of the frames' std for what normalisation reads, float32 otherwise
    share = 0.0 if stat in ("min", "max", "count") else 0.01 * float(std[at])
    far, near = 2 * (share + precision) + (1 if stat == "count" else 0), 0.4 * (share + precision)
    for shift, expected in ((far, [(stat, at)]), (near if stat != "count" else 0, [])):
        stored = {name: value.copy() for name, value in truth.items()}
        stored[stat] = stored[stat].astype(np.float64)
        stored[stat][at] += shift
        assert [(off.stat, off.element) for off in deviating_elements(stored, truth)] == expected


def test_a_nan_or_a_statistic_of_another_size_is_off():
    truth = {"mean": np.zeros(3), "std": np.ones(3)}
    (nan,) = deviating_elements({"mean": np.array([0.0, np.nan, 0.0]), "std": np.ones(3)}, truth)
    assert (nan.stat, nan.element, nan.severity) == ("mean", 1, float("inf"))
    (shape,) = deviating_elements({"mean": np.zeros(2), "std": np.ones(3)}, truth)
    assert (shape.stat, shape.stored, shape.frames) == ("shape", 2, 3)


def test_episodes_without_a_features_statistics_are_counted(store, sample_source, tmp_path):
    from flywheel.dataset_files import write_table
    from flywheel.tables import read_arrow_backed

    folder = tmp_path / "bare"
    shutil.copytree(sample_source, folder)
    (table_path,) = (folder / "meta" / "episodes").rglob("*.parquet")
    table = read_arrow_backed(table_path)  # cells as stored (a plain read nests the tasks' lists)
    write_table(table[[c for c in table.columns if not c.startswith("stats/observation.effort/")]], table_path)
    audit = audit_stats(store, add_dataset(store, "D_bare", folder).version)
    (missing,) = [g for g in audit.groups() if g.where == "meta/episodes" and g.stat == "missing"]
    assert missing.describe() == "observation.effort: no statistics stored in 2 episode(s)"
