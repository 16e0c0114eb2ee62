"""Action chunks relative to the state: the mapping round-trips, statistics are shared, scales are measured."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from flywheel.policies.relative import RelativeActions, relative_scale, share_state_statistics, state_references


@st.composite
def _mapping(draw):
    state_width = draw(st.integers(1, 6))
    width = draw(st.integers(1, 8))
    reference = draw(st.lists(st.integers(-1, state_width - 1), min_size=width, max_size=width))
    scale = draw(st.lists(st.floats(1e-3, 10.0), min_size=width, max_size=width))
    return state_width, reference, scale


@settings(max_examples=60, deadline=None)
@given(_mapping(), st.integers(1, 4), st.integers(1, 5), st.integers(0, 2**31 - 1))
def test_encode_then_decode_is_the_identity_and_absolute_values_pass_through(mapping, batch, horizon, seed):
    state_width, reference, scale = mapping
    generator = torch.Generator().manual_seed(seed)
    actions = torch.randn(batch, horizon, len(reference), generator=generator, dtype=torch.float64)
    state = torch.randn(batch, state_width, generator=generator, dtype=torch.float64)
    relative = RelativeActions(reference, scale).double()
    encoded = relative.encode(actions, state)
    assert torch.allclose(relative.decode(encoded, state), actions, atol=1e-9)
    for i, j in enumerate(reference):
        expected = actions[..., i] - state[:, None, j] if j >= 0 else actions[..., i]
        assert torch.allclose(encoded[..., i], expected / scale[i], atol=1e-9)


def test_a_chunk_that_holds_the_state_encodes_to_zero():
    state = torch.tensor([[0.3, -1.2, 0.5]])
    relative = RelativeActions([0, 1, -1], [0.1, 0.2, 1.0])
    held = torch.tensor([[[0.3, -1.2, 0.9]] * 4])
    assert torch.allclose(relative.encode(held, state)[..., :2], torch.zeros(1, 4, 2))
    with pytest.raises(ValueError, match="3 positive values"):
        relative.set_scale([0.1, 0.0, 1.0])


def test_references_follow_names_and_statistics_are_shared():
    references = state_references(["a", "b", "grip"], ["b", "a", "grip"], relative=("a", "b"))
    assert references == [1, 0, -1]
    stats = {"action": {"mean": np.array([1.0, 2.0, 3.0]), "std": np.array([0.1, 0.2, 0.3]), "min": np.zeros(3)},
             "observation.state": {"mean": np.array([5.0, 6.0, 7.0]), "std": np.array([0.5, 0.6, 0.7])}}
    shared = share_state_statistics(stats, references)
    assert shared["action"]["mean"].tolist() == [6.0, 5.0, 3.0] and shared["action"]["std"].tolist() == [0.6, 0.5, 0.3]
    assert stats["action"]["mean"].tolist() == [1.0, 2.0, 3.0]  # the input is not modified
    assert shared["action"]["min"] is stats["action"]["min"]
    with pytest.raises(ValueError, match="observation.state"):
        share_state_statistics({"action": stats["action"]}, references)


def test_relative_scale_is_the_rms_of_the_chunks_as_training_samples_them():
    # one episode of 3 frames; chunks of 2 repeat the last action past the end, as the batches do
    actions = np.array([[1.0, 9.0], [2.0, 9.0], [4.0, 9.0]])
    states = np.array([[0.0], [1.0], [3.0]])
    scale = relative_scale(actions, states, reference=[0, -1], state_std=np.array([2.0]),
                           chunk_starts=np.array([0, 1, 2]), chunk_ends=np.array([3, 3, 3]), chunk=2)
    relative = np.array([[1, 2], [1, 3], [1, 1]]) / 2.0  # (action[t + k] - state[t]) / std
    assert scale == pytest.approx([float(np.sqrt(np.mean(relative ** 2))), 1.0])
