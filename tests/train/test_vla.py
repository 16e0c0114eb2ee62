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


def test_an_action_without_the_arm_joints_is_refused():
    features = {"observation.state": {"names": list(ARM_JOINTS)}, "action": {"names": ["target_x", "grip"]}}
    with pytest.raises(UsageError, match=r"has no arm joints of the state's"):
        arm_references(features, hand=True)
