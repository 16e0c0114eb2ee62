"""Episode metadata: frame ranges follow the frames an operation keeps."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from flywheel.episode_meta import remap_frame_ranges


def test_ranges_move_onto_the_kept_frames_and_empty_ones_are_dropped():
    kept = np.arange(4, 10)[::2]  # a trim to 4:10, then every other frame: source frames 4, 6, 8
    metadata = {"failure_frames": [5, 9], "recovery_frames": [[0, 4], [8, 10]], "operator": "alice"}
    assert remap_frame_ranges(metadata, kept) == {"failure_frames": [1, 3], "recovery_frames": [[2, 3]],
                                                  "operator": "alice"}
    assert remap_frame_ranges({"failure_frames": [0, 3], "recovery_frames": None}, kept) == {
        "failure_frames": None, "recovery_frames": None}


@given(
    st.lists(st.floats(0, 500, allow_nan=False), min_size=1, max_size=60).map(sorted),
    st.lists(st.tuples(st.integers(0, 500), st.integers(1, 60)), min_size=1, max_size=4),
)
def test_a_remapped_range_holds_exactly_the_output_frames_whose_source_frame_it_held(positions, ranges):
    source = [[start, start + width] for start, width in ranges]
    remapped = remap_frame_ranges({"recovery_frames": source}, positions)["recovery_frames"] or []
    expected = [[j for j, p in enumerate(positions) if start <= p < end] for start, end in source]
    assert [list(range(*r)) for r in remapped] == [frames for frames in expected if frames]


@given(st.lists(st.sampled_from(["success", "operator", "seed", "note"]), min_size=1, max_size=6))
def test_a_key_given_twice_is_refused_and_keys_given_once_are_kept_in_order(keys):
    import pytest

    from flywheel.episode_meta import parse_assignments
    from flywheel.errors import UsageError

    texts = [f"{key}={index}" for index, key in enumerate(keys)]
    if len(set(keys)) < len(keys):  # the later value used to win silently
        with pytest.raises(UsageError, match="is given [0-9]+ times .*; give it once"):
            parse_assignments(texts)
    else:
        assert parse_assignments(texts) == tuple((key, index) for index, key in enumerate(keys))
