import pytest

from flywheel.errors import UsageError
from flywheel.rig.embodiment import ARM_JOINTS, embodiment
from flywheel.rig.features import session_features
from flywheel.train.vla import arm_references


@pytest.mark.parametrize("hand", ["xhand", "ryh2"])
def test_references_point_each_action_value_at_its_own_joint_in_the_state(hand):
    features = session_features(embodiment(hand), floating=False, cameras=(), resolution=32, grid=False)
    action, state = features["action"]["names"], features["observation.state"]["names"]
    arm_only = arm_references(features)
    assert arm_only == list(range(6)) + [-1] * (len(action) - 6)
    both = arm_references(features, hand=True)
    assert both[:6] == list(range(6))
    # each hand value points at its own joint, also where the hand reports passive joints it does not command
    assert [state[j] for j in both[6:]] == action[6:]
    assert (len(state) > len(action)) == (hand == "ryh2")


def _vector(names):
    return {"dtype": "float32", "shape": (len(names),), "names": names}


def test_an_action_without_the_arm_joints_is_refused():
    features = {"observation.state": _vector(list(ARM_JOINTS)), "action": _vector(["target_x", "grip"])}
    with pytest.raises(UsageError, match=r"has no arm joints of the state's"):
        arm_references(features, hand=True)


def test_values_are_found_by_name_in_either_form_and_unnamed_ones_are_refused():
    joints = list(ARM_JOINTS) + ["grip"]
    older = {"observation.state": {**_vector(joints), "names": {"motors": joints}}, "action": _vector(joints)}
    assert arm_references(older) == list(range(6)) + [-1]
    unnamed = {"observation.state": _vector(joints), "action": {**_vector(joints), "names": None}}
    with pytest.raises(UsageError, match=r"'action' does not name each of its values \(meta/info.json features.action"):
        arm_references(unnamed)
