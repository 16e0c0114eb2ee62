"""Global statistics in bounded memory: spilled and computed in two passes, they are one pass's."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from flywheel.algebra.frame_stats import FrameValues
from flywheel.algebra.stats import numeric_stats


def assert_same_stats(found: dict, frames: np.ndarray) -> None:
    """Min, max, count and the histogram quantiles as one pass gives them; mean and std those of the values
    (float64: one pass sums float32 data in float32 and loses a near-constant channel's std)."""
    expected = numeric_stats(frames)
    assert found.keys() == expected.keys()
    channels = frames.reshape(-1, frames.shape[-1] if frames.ndim > 1 else 1).astype(np.float64)
    truth = {"mean": channels.mean(axis=0), "std": channels.std(axis=0)}
    for stat, value in expected.items():
        assert np.shape(found[stat]) == np.shape(value), stat
        if stat in truth:
            np.testing.assert_allclose(np.reshape(found[stat], -1), truth[stat], rtol=1e-9, atol=1e-12, err_msg=stat)
            np.testing.assert_allclose(found[stat], value, rtol=1e-9, atol=1e-12, err_msg=stat)
        else:
            np.testing.assert_array_equal(found[stat], value, err_msg=stat)


SHAPES = [(), (1,), (6,), (5, 3), (2, 4, 3)]


@settings(max_examples=40, deadline=None)
@given(shape=st.sampled_from(SHAPES), batches=st.lists(st.integers(1, 40), min_size=2, max_size=6),
       dtype=st.sampled_from(["float32", "float64", "int64"]), seed=st.integers(0, 2**16))
def test_spilled_statistics_are_one_pass_statistics(tmp_path_factory, shape, batches, dtype, seed):
    rng = np.random.default_rng(seed)
    parts = [(rng.normal(3.0, 2.0, (n, *shape)) * (100 if dtype == "int64" else 1)).astype(dtype) for n in batches]
    scratch = tmp_path_factory.mktemp("scratch")
    # tiny chunks: many steps per pass, and the two-pass path throughout
    with FrameValues(scratch, budget_bytes=1, chunk_bytes=64) as values:
        for part in parts:
            values.add("x", part)
        assert values.spilled
        found = values.statistics()["x"]
    assert_same_stats(found, np.concatenate(parts))
    assert not list(scratch.iterdir())  # close removed the spill


def test_values_under_the_budget_stay_in_memory_and_give_numeric_stats_exactly(tmp_path):
    rng = np.random.default_rng(0)
    parts = [rng.normal(size=(50, 4)).astype(np.float32) for _ in range(3)]
    with FrameValues(tmp_path) as values:
        for part in parts:
            values.add("state", part)
        assert not values.spilled
        found = values.statistics()["state"]
    expected = numeric_stats(np.concatenate(parts))
    for stat in expected:
        np.testing.assert_array_equal(found[stat], expected[stat])
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("budget_bytes", [None, 0], ids=["in memory", "spilled"])
def test_a_near_constant_float32_channel_keeps_its_std_on_every_path(tmp_path, budget_bytes):
    """A wrist joint held near -pi/2, moving by about a milliradian: LeRobot's float32 sums give it a std of
    0 or several times too large (normalisation divides by it); every path here gives the values' own."""
    from flywheel.lerobot_stats import compute_stats

    rng = np.random.default_rng(3)
    joints = np.stack([-np.pi / 2 + rng.normal(0, 6e-4, 600), rng.normal(0, 1, 600),
                       np.full(600, 0.1)], axis=1).astype(np.float32)  # the last one constant
    truth = joints.astype(np.float64).std(axis=0)
    lerobot = compute_stats().get_feature_stats(joints, axis=0, keepdims=False)["std"]
    assert abs(lerobot[0] - truth[0]) > 0.1 * truth[0]  # what this guards against
    with FrameValues(tmp_path, budget_bytes=budget_bytes, chunk_bytes=256) as values:
        values.add("state", joints[:250])
        values.add("state", joints[250:])
        found = values.statistics()["state"]
        summary = values.summaries["state"]
    for stats in (found, numeric_stats(joints), summary.statistics()):
        np.testing.assert_allclose(stats["std"][:2], truth[:2], rtol=1e-6)
        assert stats["std"][2] == 0.0 and stats["mean"][2] == np.float32(0.1)  # constant: exactly


def test_spilling_keeps_each_feature_apart_and_in_order(tmp_path):
    rng = np.random.default_rng(1)
    grid = [rng.uniform(0, 1.5, (30, 5, 10, 12, 3)).astype(np.float32) for _ in range(2)]
    index = [np.arange(0, 30), np.arange(30, 60)]
    with FrameValues(tmp_path, budget_bytes=grid[0].nbytes, chunk_bytes=256) as values:
        for g, i in zip(grid, index):
            values.add("grid", g)
            values.add("index", i)
        assert values.spilled
        found = values.statistics()
    assert_same_stats(found["grid"], np.concatenate(grid))
    assert_same_stats(found["index"], np.concatenate(index))


@pytest.mark.parametrize("frames", [1, 2])
def test_one_or_two_spilled_frames_are_reduced_as_lerobot_reduces_them(tmp_path, frames):
    values = np.arange(frames * 15, dtype=np.float32).reshape(frames, 5, 3)
    with FrameValues(tmp_path, budget_bytes=0) as collected:
        collected.add("force", values)
        found = collected.statistics()["force"]
    if frames == 1:  # a (3,) reduction, not the feature's shape (stats.numeric_stats)
        expected = numeric_stats(values)
        for stat in expected:
            np.testing.assert_array_equal(found[stat], expected[stat])
    else:
        assert_same_stats(found, values)


def test_a_merge_past_the_memory_budget_has_the_statistics_from_scratch_and_leaves_no_spill(
        algebra_store, monkeypatch, assert_stats):
    from flywheel.algebra import frame_stats
    from flywheel.algebra.merge import merge_versions

    spilled = []
    original = FrameValues._spill_held

    def spill(self):
        spilled.append(True)
        original(self)

    monkeypatch.setattr(frame_stats, "MEMORY_BUDGET_BYTES", 1024)
    monkeypatch.setattr(frame_stats, "CHUNK_BYTES", 512)
    monkeypatch.setattr(FrameValues, "_spill_held", spill)
    merge_versions(algebra_store, ["D_a", "D_b"], into="D_ab")
    assert spilled
    assert_stats(algebra_store, "D_ab")
    assert not list(algebra_store.layout.staging.iterdir())


def _summary_of(tmp_path, frames: np.ndarray, *, budget_bytes: int | None = None):
    with FrameValues(tmp_path, budget_bytes=budget_bytes, chunk_bytes=64) as values:
        values.add("x", frames)
        values.statistics()
        return values.summaries.get("x")


@settings(max_examples=40, deadline=None)
@given(shape=st.sampled_from(SHAPES), first=st.integers(2, 40), later=st.lists(st.integers(0, 30), min_size=1, max_size=4),
       dtype=st.sampled_from(["float32", "float64", "int64", "bool"]), spilled=st.booleans(), seed=st.integers(0, 2**16))
def test_a_summary_extended_by_frames_within_its_range_is_one_pass_over_all_of_them(
        tmp_path_factory, shape, first, later, dtype, spilled, seed):
    rng = np.random.default_rng(seed)

    def frames(n):
        values = rng.normal(3.0, 2.0, (n, *shape)) * (100 if dtype == "int64" else 1)
        return (values > 3.0) if dtype == "bool" else values.astype(dtype)

    base = frames(first)
    summary = _summary_of(tmp_path_factory.mktemp("base"), base, budget_bytes=0 if spilled else None)
    channels = base.reshape(-1, shape[-1] if shape else 1)
    low, high = channels.min(axis=0), channels.max(axis=0)
    parts = [np.clip(frames(n), low, high).astype(base.dtype) for n in later]  # within the summary's range
    for part in parts:
        summary = summary.extended(part)
    assert_same_stats(summary.statistics(), np.concatenate([base, *parts]))


def test_a_summary_refuses_frames_outside_its_range_and_of_another_kind(tmp_path):
    base = np.array([[0.0, 1.0], [2.0, 3.0]], dtype=np.float32)
    summary = _summary_of(tmp_path, base)
    assert summary.extended(np.array([[2.5, 1.0]], dtype=np.float32)) is None  # above one channel's max
    assert summary.extended(np.array([[1.0, 0.5]], dtype=np.float32)) is None  # below the other's min
    assert summary.extended(np.array([[np.nan, 2.0]], dtype=np.float32)) is None
    assert summary.extended(np.array([[1.0, 2.0]], dtype=np.float64)) is None
    assert summary.extended(np.array([1.0, 2.0], dtype=np.float32)) is None
    assert summary.extended(np.array([[1.0, 2.0]], dtype=np.float32)).frames == 3


@pytest.mark.parametrize("within", [True, False])
def test_values_after_a_base_summary_read_the_base_again_only_when_outside_its_range(tmp_path, within):
    rng = np.random.default_rng(2)
    base = rng.uniform(0, 1, (40, 5, 3)).astype(np.float32)
    added = rng.uniform(0.2, 0.8 if within else 1.5, (25, 5, 3)).astype(np.float32)
    read = []

    def base_values(keys):
        read.append(keys)
        yield {"force": base[:15]}
        yield {"force": base[15:]}

    with FrameValues(tmp_path, base={"force": _summary_of(tmp_path, base)}, base_values=base_values) as values:
        values.add("force", added)
        found = values.statistics()["force"]
        extended = values.summaries["force"]
    assert read == ([] if within else [["force"]])
    if within:
        assert_same_stats(found, np.concatenate([base, added]))
    else:  # one pass over the base's values read again and the added ones
        expected = numeric_stats(np.concatenate([base, added]))
        for stat in expected:
            np.testing.assert_array_equal(found[stat], expected[stat])
    assert_same_stats(extended.statistics(), np.concatenate([base, added]))
