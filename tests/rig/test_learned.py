"""A trained LSTM policy plugged into the rig as the hand copilot."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flywheel.errors import NotFoundError, UsageError
from flywheel.rig.copilots import HandView, make_copilot, register_copilot
from flywheel.rig.embodiment import RYH2, XHAND
from flywheel.rig.learned import VlaHandCopilot, lstm_copilot_factory
from flywheel.rig.session import CollectRequest, collect
from flywheel.samples import quiet_native_stderr
from flywheel.train.recipes import _triggered_spans

pytestmark = pytest.mark.slow


def test_triggered_spans():
    assert _triggered_spans(np.array([0, 1, 1, 0, 0, 1, 1, 1]), 8) == [slice(1, 3), slice(5, 8)]
    assert _triggered_spans(None, 5) == [slice(0, 5)]
    assert _triggered_spans(np.zeros(4), 4) == []


def _trained_on_the_session(rig_session, tmp_path_factory, recipe: str, into: str, steps: int):
    """(policies root, version) of `recipe` trained `steps` steps on the rig session, in a registry of its own."""
    from flywheel.policies.registry import PolicyRegistry
    from flywheel.train.run import TrainSettings, train

    store, report = rig_session
    root = tmp_path_factory.mktemp(f"policies-{recipe}")
    version = train(store, PolicyRegistry(root), recipe, [str(report.commit.version.key)], into=into,
                    settings=TrainSettings(steps=steps, batch_size=4, seed=0))
    return root, version


@pytest.fixture(scope="module")
def lstm_policy(rig_session, tmp_path_factory):
    """An LSTM copilot trained for a few steps on the rig session's triggered spans."""
    return _trained_on_the_session(rig_session, tmp_path_factory, "lstm", "hand", steps=3)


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
    assert report.commit.version.lineage.params["copilot"] == "lstm:hand@v1"  # pinned: lineage names the version


@pytest.fixture(scope="module")
def hand_vla_policy(rig_session, tmp_path_factory):
    """A hand VLA (wrist camera, state, touch; hand action values only) trained two steps on the rig session."""
    return _trained_on_the_session(rig_session, tmp_path_factory, "hand-vla", "pi_hand", steps=2)


def test_the_hand_vla_copilot_sees_the_recorded_frame(hand_vla_policy, rig_session):
    from flywheel.rig.learned import vla_copilot_factory
    from flywheel.tables import read_parquet

    root, version = hand_vla_policy
    register_copilot("vla", vla_copilot_factory(root))
    copilot = make_copilot("vla:pi_hand")
    assert copilot.name == "vla:pi_hand@v1" and copilot.rate_hz == 30.0
    copilot.reset(XHAND)
    store, report = rig_session
    row = read_parquet(next((store.path(report.commit.version) / "data").rglob("*.parquet"))).iloc[40]
    frame = {key: np.asarray(row[key], dtype=np.float32) for key in
             ("observation.state", "observation.tactile.force", "observation.effort")}
    frame["observation.tactile.force"] = frame["observation.tactile.force"].reshape(5, 3)
    frame["observation.images.wrist"] = np.zeros((32, 32, 3), dtype=np.uint8)
    q = XHAND.open_pose()
    view = HandView(0.0, q, q, np.zeros(12), np.zeros((5, 3)), 1.0, frame, "pick")
    target = copilot.act(view)
    lower, upper = XHAND.limits()
    assert target.shape == (12,) and np.all(target >= lower) and np.all(target <= upper)
    assert np.allclose(copilot.act(view._replace(grip=0.0)), XHAND.open_pose())
    assert np.allclose(copilot.act(view._replace(frame=None)), XHAND.open_pose())  # nothing seen yet
    small = {**frame, "observation.images.wrist": np.zeros((64, 64, 3), dtype=np.uint8)}
    with pytest.raises(UsageError, match="trained on observation.images.wrist of shape"):
        make_copilot("vla:pi_hand").act(view._replace(frame=small))
    with pytest.raises(UsageError, match="needs a hand-vla one"):
        VlaHandCopilot(dataclasses.replace(version, card={**version.card, "recipe": "lstm"}))


def test_a_session_runs_with_the_hand_vla_copilot(hand_vla_policy, store, rig_request):
    root, _ = hand_vla_policy
    request = CollectRequest(**{**rig_request, "episodes": 1, "into": "D_vla", "copilot": "vla:pi_hand",
                                "policies": str(root)})
    with quiet_native_stderr():
        report = collect(store, request)
    assert report.error is None and len(report.episodes) == 1
    record = store.catalog.episodes(report.commit.version.key)[0]
    assert record.metadata["copilot"] == "vla:pi_hand@v1" and record.metadata["mode"] == "shared-autonomy"


def test_a_hand_policy_is_refused_as_an_arm_driver_and_pointed_to_its_use(hand_vla_policy):
    from flywheel.rig.policy_driver import drivable

    root, _ = hand_vla_policy
    with pytest.raises(UsageError, match=r"pi_hand@v1 \(hand-vla recipe\) cannot drive the arm and hand; .* \(a "
                                         r"hand-vla policy is a hand copilot: flywheel collect --copilot vla:pi_hand@v1\)"):
        drivable(root, "pi_hand")
