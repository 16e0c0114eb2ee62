"""`flywheel datasets stats`: the stored statistics element by element, named as the feature names them."""

from __future__ import annotations

import json

import pytest

from flywheel.algebra.stats_view import SHOWN, stored_stats
from flywheel.errors import UsageError
from flywheel.store.add import add_dataset


def test_each_element_is_named_by_its_joint_with_the_stored_figures(store, tmp_path, held_wrist_folder):
    added = add_dataset(store, "D_held", held_wrist_folder(tmp_path / "held", spread=0.3)).version
    stats = json.loads((store.path(added) / "meta" / "stats.json").read_text())
    rows = stored_stats(store, added)
    assert [(r.feature, r.element) for r in rows] == [("observation.state", "wrist_2"), ("observation.state", "elbow")]
    for at, row in enumerate(rows):
        assert row.count == 600
        assert row.values == {stat: stats["observation.state"][stat][at] for stat in SHOWN}
    positional = {r.feature for r in stored_stats(store, added, positional=True)}
    assert positional == {"observation.state", "timestamp", "frame_index", "episode_index", "index", "task_index"}


def test_cameras_are_per_channel_and_an_unknown_feature_is_named(store, sample_source):
    added = add_dataset(store, "D_a", sample_source).version
    rows = stored_stats(store, added, features=["observation.images.wrist", "observation.tactile.force"])
    assert [r.element for r in rows] == ["channel 0", "channel 1", "channel 2", "[0]", "[1]", "[2]"]
    with pytest.raises(UsageError, match=r"--feature 'observation.nope': D_a@v1 has no such feature; it has "
                                         r"observation.state, "):
        stored_stats(store, added, features=["observation.nope"])


def test_the_stats_command_prints_a_table_per_feature_and_json(cli, workspace, tmp_path, held_wrist_folder):
    cli("datasets", "add", "D_held", str(held_wrist_folder(tmp_path / "held", spread=0.3)))
    code, out, _ = cli("datasets", "stats", "D_held")
    lines = out.splitlines()
    assert code == 0 and lines[0] == "observation.state (2 value(s), 600 frames)"
    assert lines[1].split() == ["ELEMENT", "MEAN", "STD", "MIN", "MAX", "Q01", "Q50", "Q99"]
    stored = json.loads((workspace / "datasets" / "D_held" / "v1" / "meta" / "stats.json").read_text())
    assert lines[2].split()[:2] == ["wrist_2", f"{stored['observation.state']['mean'][0]:.4g}"]
    code, out, _ = cli("datasets", "stats", "D_held", "--feature", "observation.state", "--json")
    elements = json.loads(out)["elements"]
    assert code == 0 and [e["element"] for e in elements] == ["wrist_2", "elbow"] and elements[0]["count"] == 600
    code, _, err = cli("datasets", "stats", "D_held", "--feature", "nope")
    assert code == 2 and "--feature 'nope'" in err
