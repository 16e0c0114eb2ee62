"""A trained LSTM policy plugged into the rig as the hand copilot."""

from __future__ import annotations

import numpy as np
import pytest

from flywheel.errors import NotFoundError, UsageError
from flywheel.rig.copilots import HandView, make_copilot, register_copilot
from flywheel.rig.embodiment import RYH2, XHAND
from flywheel.rig.learned import lstm_copilot_factory
from flywheel.rig.session import CollectRequest, collect
from flywheel.samples import quiet_native_stderr
from flywheel.train.recipes import _triggered_spans

pytestmark = pytest.mark.slow


def test_triggered_spans():
    assert _triggered_spans(np.array([0, 1, 1, 0, 0, 1, 1, 1]), 8) == [slice(1, 3), slice(5, 8)]
    assert _triggered_spans(None, 5) == [slice(0, 5)]
    assert _triggered_spans(np.zeros(4), 4) == []


@pytest.fixture(scope="module")
def lstm_policy(rig_session, tmp_path_factory):
    """An LSTM copilot trained for a few steps on the rig session's triggered spans."""
    from flywheel.policies.registry import PolicyRegistry
    from flywheel.train.run import TrainSettings, train

    store, report = rig_session
    root = tmp_path_factory.mktemp("policies")
    version = train(store, PolicyRegistry(root), "lstm", [str(report.commit.version.key)], into="hand",
                    settings=TrainSettings(steps=3, batch_size=4, seed=0))
    return root, version


def test_lstm_copilot_acts_only_while_triggered(lstm_policy):
    root, version = lstm_policy
    register_copilot("lstm", lstm_copilot_factory(root))
    copilot = make_copilot("lstm:hand")
    assert copilot.name == "lstm:hand@v1" and copilot.rate_hz == 30.0
    copilot.reset(XHAND)
    q = XHAND.open_pose()
    view = HandView(0.0, q, q, np.zeros(12), np.zeros((5, 3)), 1.0)
    targets = [copilot.act(view) for _ in range(20)]  # more steps than the window
    lower, upper = XHAND.limits()
    assert all(t.shape == (12,) and np.all(t >= lower) and np.all(t <= upper) for t in targets)
    assert np.allclose(copilot.act(view._replace(grip=0.0)), XHAND.open_pose())
    with pytest.raises(UsageError, match="ryh2 hand has 6 actuated"):
        copilot.reset(RYH2)
    with pytest.raises(NotFoundError, match="no policy named 'nobody'"):
        make_copilot("lstm:nobody")


def test_a_session_runs_with_the_lstm_copilot(lstm_policy, store, rig_request):
    root, _ = lstm_policy
    request = CollectRequest(**{**rig_request, "mode": "force-control", "episodes": 1, "into": "D_lstm_eval",
                                "copilot": "lstm:hand", "policies": str(root), "record_grid": False})
    with quiet_native_stderr():
        report = collect(store, request)
    record = store.catalog.episodes(report.commit.version.key)[0]
    assert record.metadata["copilot"] == "lstm:hand@v1" and record.metadata["mode"] == "force-control"
