"""Every collection mode and the second embodiment record a loadable episode with the right features."""

from __future__ import annotations

import numpy as np
import pytest

from flywheel.rig.features import CONTROL_SOURCES
from flywheel.rig.session import CollectRequest, collect
from flywheel.samples import quiet_native_stderr
from flywheel.tables import dense, read_parquet

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("mode, embodiment, state, action, arm, hand", [
    ("force-control", "xhand", 18, 18, "script", "copilot"),
    ("teleop", "xhand", 18, 18, "operator", "operator"),
    ("handheld", "xhand", 12, 19, None, "copilot"),
    ("shared-autonomy", "ryh2", 17, 12, "operator", "copilot"),
])
def test_mode_records_its_features_and_who_commanded(store, rig_request, mode, embodiment, state, action, arm, hand):
    request = CollectRequest(**{**rig_request, "mode": mode, "embodiment": embodiment, "episodes": 1,
                                "into": "D_mode", "record_grid": False})
    with quiet_native_stderr():
        report = collect(store, request)
    version = report.commit.version
    features = version.summary.features
    assert features["observation.state"].shape == (state,) and features["action"].shape == (action,)
    assert ("observation.hand_pose" in features) == (mode == "handheld")
    assert "observation.tactile.grid" not in features
    record = store.catalog.episodes(version.key)[0]
    assert record.metadata["mode"] == mode and record.metadata["embodiment"] == embodiment
    table = read_parquet(next((store.path(version) / "data").rglob("*.parquet")))
    if arm is not None:
        assert set(table["control.arm"]) == {CONTROL_SOURCES.index(arm)}
    assert set(table["control.hand"]) == {CONTROL_SOURCES.index(hand)}
    assert set(table["intervention"]) == {0 if mode == "force-control" else 1}
    assert isinstance(record.metadata["success"], bool)
    # the ground truth of the object to pick: where the scene put it, until something moves it
    from flywheel.rig.features import OBJECT_POSE
    from flywheel.rig.objects import load_object_set
    from flywheel.rig.scenes import make_scene

    placement = make_scene(record.metadata["scene"], load_object_set("seen"), record.metadata["seed"]).target
    first = dense(table[OBJECT_POSE].to_numpy())[0]
    assert features[OBJECT_POSE].shape == (7,)
    assert first[:2] == pytest.approx([placement.x, placement.y], abs=0.01)
    assert np.linalg.norm(first[3:]) == pytest.approx(1.0, abs=1e-4)
