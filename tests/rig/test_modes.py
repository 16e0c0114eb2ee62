"""Every collection mode and the second embodiment record a loadable episode with the right features."""

from __future__ import annotations

import pytest

from flywheel.rig.features import CONTROL_SOURCES
from flywheel.rig.session import CollectRequest, collect
from flywheel.samples import quiet_native_stderr
from flywheel.tables import read_parquet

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
