"""Which features combine: names in another order are other values; other names alone say nothing."""

import json
import shutil

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.algebra.compat import feature_difference
from flywheel.algebra.episode_view import episode_view
from flywheel.algebra.merge import merge_versions
from flywheel.errors import ConflictError
from flywheel.store.add import add_dataset

JOINTS = ["shoulder_pan", "shoulder_lift", "elbow", "thumb_rota1", "thumb_bend"]


def _vector(names):
    return {"state": {"dtype": "float32", "shape": (len(names),), "names": names}}


def _difference(a, b):
    return feature_difference(a, b, a_label="A@v1", b_label="B@v1")


@given(st.permutations(JOINTS))
def test_the_same_joints_in_another_order_are_refused_naming_one(order):
    found = _difference(_vector(JOINTS), _vector(list(order)))
    if list(order) == JOINTS:
        assert found is None
    else:
        moved = next(name for name, other in zip(JOINTS, order) if name != other)
        assert found == (f"feature 'state' orders its values differently: {moved!r} is value {JOINTS.index(moved)} "
                         f"in A@v1 and value {list(order).index(moved)} in B@v1")


def test_other_names_unnamed_values_and_axis_names_pass():
    real_robot = [f"right_{name}" for name in JOINTS]
    assert _difference(_vector(JOINTS), _vector(real_robot)) is None
    assert _difference(_vector(JOINTS), {"state": {"dtype": "float32", "shape": (5,), "names": None}}) is None
    axes = {"force": {"dtype": "float32", "shape": (5, 3), "names": ["finger", "axis"]}}
    assert _difference(axes, {"force": {"dtype": "float32", "shape": (5, 3), "names": ["axis", "finger"]}}) is None


def test_names_in_lerobots_older_motors_form_are_read_as_value_names():
    motors = {"state": {"dtype": "float32", "shape": (5,), "names": {"motors": JOINTS}}}
    swapped = {"state": {"dtype": "float32", "shape": (5,), "names": {"motors": [JOINTS[1], JOINTS[0], *JOINTS[2:]]}}}
    assert _difference(motors, swapped) == ("feature 'state' orders its values differently: 'shoulder_pan' is value 0 "
                                            "in A@v1 and value 1 in B@v1")
    assert _difference(motors, _vector(JOINTS)) is None
    assert _difference(_vector(JOINTS), swapped) is not None


def test_the_sample_datasets_name_their_joints_as_the_rig_records_them():
    from flywheel.rig.embodiment import XHAND
    from flywheel.rig.features import session_features
    from flywheel.samples import contract_features

    rig = session_features(XHAND, floating=False, cameras=("wrist",), resolution=32)
    samples = contract_features(image_size=32, cameras=("wrist",))
    for key in ("observation.state", "action", "observation.effort"):
        assert samples[key]["names"] == rig[key]["names"], key


def test_a_merge_of_older_named_datasets_refuses_their_joints_in_another_order(store, motors_source, tmp_path):
    swapped = tmp_path / "swapped"
    shutil.copytree(motors_source, swapped)
    info = json.loads((swapped / "meta" / "info.json").read_text())
    motors = info["features"]["observation.state"]["names"]["motors"]
    motors[0], motors[1] = motors[1], motors[0]
    (swapped / "meta" / "info.json").write_text(json.dumps(info))
    add_dataset(store, "D_old", motors_source)
    add_dataset(store, "D_swapped", swapped)
    with pytest.raises(ConflictError, match="'shoulder_pan' is value 0 in D_old@v1 and value 1 in D_swapped@v1"):
        merge_versions(store, ["D_old", "D_swapped"], into="D_mixed")
    view = episode_view(store, "D_old", episode=0)
    assert view.feature("observation.state").names[:2] == ["shoulder_pan", "shoulder_lift"]  # each value's name
