"""ACT's temporal ensembling: the executed action is the weighted mean of the live chunks' predictions."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from flywheel.policies.ensemble import TemporalEnsemble


def _chunk(start: int, horizon: int = 3) -> torch.Tensor:
    """The chunk predicted at step `start`: the value 10 * start + h for step start + h."""
    return torch.tensor([[[10.0 * start + h] for h in range(horizon)]])


def test_each_step_blends_what_every_live_chunk_predicts_for_it():
    ensemble, w = TemporalEnsemble(0.5), math.exp(-0.5)
    executed = []
    for step in range(4):
        assert ensemble.due
        ensemble.add(_chunk(step))
        executed.append(ensemble.step().item())
    assert executed[0] == 0.0
    assert executed[1] == pytest.approx((1 + 10 * w) / (1 + w))  # the oldest chunk weighs 1, the next e^-0.5
    assert executed[2] == pytest.approx((2 + 11 * w + 20 * w * w) / (1 + w + w * w))
    assert executed[3] == pytest.approx((12 + 21 * w + 30 * w * w) / (1 + w + w * w))  # chunk 0 has run out
    ensemble.reset()
    ensemble.add(_chunk(4))
    assert ensemble.step().item() == 40.0  # a fresh start: only the new chunk


def test_chunks_every_interval_overlap_only_where_both_reach():
    ensemble = TemporalEnsemble(0.0, interval=2)
    executed = []
    for step in range(5):
        if ensemble.due:
            ensemble.add(_chunk(step, horizon=3))
        executed.append(ensemble.step().item())
    # chunks at steps 0, 2 and 4; step 2 is predicted by chunks 0 (2) and 2 (20), step 4 by chunks 2 (22) and 4 (40)
    assert executed == pytest.approx([0.0, 1.0, 11.0, 21.0, 31.0])


@settings(max_examples=40, deadline=None)
@given(st.floats(-2, 2), st.integers(1, 6), st.integers(1, 12), st.integers(1, 6))
def test_chunks_that_agree_are_executed_unchanged(coefficient, horizon, steps, interval):
    ensemble = TemporalEnsemble(coefficient, interval=min(interval, horizon))
    path = torch.linspace(-1, 1, steps + horizon)
    for step in range(steps):
        if ensemble.due:
            ensemble.add(torch.stack([path[step:step + horizon], -path[step:step + horizon]], dim=-1)[None])
        assert torch.allclose(ensemble.step(), torch.tensor([[path[step], -path[step]]]), atol=1e-6)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="temporal_ensemble nan must be a finite number"):
        TemporalEnsemble(float("nan"))
    with pytest.raises(ValueError, match=r"interval between chunks \(0\) must be at least 1"):
        TemporalEnsemble(0.01, interval=0)
    with pytest.raises(RuntimeError, match="no chunk predicted yet"):
        TemporalEnsemble(0.01).step()
