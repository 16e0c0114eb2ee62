"""Shapes and losses of the policy building blocks; a few real optimisation steps each."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from flywheel.policies.ahfe import ArmHandFeatureEnhancement
from flywheel.policies.cae import TactileAutoencoder, pad_grid
from flywheel.policies.flow import euler_sample, noisy_actions, velocity_target
from flywheel.policies.lstm import LstmGraspPolicy, LstmPolicyConfig


def test_lstm_policy_shapes_loss_and_learning():
    torch.manual_seed(0)
    policy = LstmGraspPolicy()
    window = torch.randn(8, 10, 39)
    actions, (hidden, cell) = policy(window)
    assert actions.shape == (8, 10, 12) and hidden.shape == (1, 8, 256)
    with pytest.raises(ValueError, match="expected 39"):
        policy(torch.randn(2, 3, 40))
    target = torch.tanh(window[..., :12])  # a learnable map from joint positions to targets
    parts = policy.loss(window, target)
    assert torch.isclose(parts["loss"], parts["mse"] + policy.config.weight_decay * parts["l2"])
    assert parts["l2"] > 0
    without = LstmGraspPolicy(LstmPolicyConfig(weight_decay=0.0)).loss(window, target)
    assert torch.equal(without["loss"], without["mse"])
    optimizer = torch.optim.Adam(policy.parameters(), lr=3e-3)
    first = float(policy.loss(window, target)["mse"].detach())
    for _ in range(30):
        optimizer.zero_grad()
        policy.loss(window, target)["loss"].backward()
        optimizer.step()
    assert float(policy.loss(window, target)["mse"].detach()) < first / 2


def test_tactile_autoencoder_pads_encodes_and_reconstructs():
    torch.manual_seed(0)
    grid = torch.rand(4, 5, 10, 12, 3) * 15  # 4 frames x 5 fingertips
    padded = pad_grid(grid, scale=15.0)
    assert padded.shape == (20, 3, 16, 16)
    assert torch.all(padded[:, :, :3] == 0) and torch.all(padded[:, :, 13:] == 0)  # zero rows around the grid
    assert torch.allclose(padded[:, :, 3:13, 2:14], grid.reshape(-1, 10, 12, 3).permute(0, 3, 1, 2) / 15)
    model = TactileAutoencoder()
    reconstruction, latent = model(padded)
    assert latent.shape == (20, 128) and reconstruction.shape == padded.shape
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = float(model.loss(padded).detach())
    for _ in range(40):
        optimizer.zero_grad()
        model.loss(padded).backward()
        optimizer.step()
    assert float(model.loss(padded).detach()) < first / 2
    with pytest.raises(ValueError, match="expected"):
        pad_grid(torch.zeros(2, 10, 11, 3), scale=1.0)


def test_ahfe_auxiliary_heads_only_see_their_limbs():
    torch.manual_seed(0)
    arm, hand = list(range(6)), list(range(6, 18))
    module = ArmHandFeatureEnhancement(64, 32, arm=arm, hand=hand, weight=0.3)  # 32 = a fixed max action dim
    shared = torch.randn(5, 64, requires_grad=True)
    predictions = module(shared)
    assert {k: v.shape for k, v in predictions.items()} == {k: (5, 32) for k in ("main", "arm", "hand")}
    target = torch.randn(5, 32)
    parts = module.loss(predictions, target)
    assert torch.isclose(parts["loss"], parts["main"] + 0.3 * (parts["arm"] + parts["hand"]))
    changed = target.clone()
    changed[:, hand] += 10.0
    changed[:, 18:] -= 5.0  # padding beyond both limbs
    again = module.loss(predictions, changed)
    assert torch.isclose(again["arm"], parts["arm"])  # L_arm ignores hand and padding targets
    changed = target.clone()
    changed[:, arm] += 10.0
    assert torch.isclose(module.loss(predictions, changed)["hand"], parts["hand"])
    # the arm head's outputs at hand indices get no gradient from L_arm
    arm_out = module(shared)["arm"]
    arm_out.retain_grad()
    module.loss({"main": predictions["main"].detach(), "arm": arm_out, "hand": predictions["hand"].detach()},
                target)["arm"].backward()
    assert torch.all(arm_out.grad[:, hand] == 0) and torch.any(arm_out.grad[:, arm] != 0)
    with pytest.raises(ValueError, match="overlap"):
        ArmHandFeatureEnhancement(64, 32, arm=[0, 1], hand=[1, 2])


@settings(deadline=None, max_examples=25)
@given(steps=st.integers(1, 20), seed=st.integers(0, 1000))
def test_euler_sampling_with_the_true_velocity_recovers_the_actions(steps, seed):
    generator = torch.Generator().manual_seed(seed)
    actions = torch.randn(3, 4, 18, generator=generator, dtype=torch.float64)
    noise = torch.randn(3, 4, 18, generator=generator, dtype=torch.float64)
    tau = torch.rand(3, generator=generator, dtype=torch.float64)
    mixed = noisy_actions(actions, noise, tau)
    assert torch.allclose(mixed, tau[:, None, None] * actions + (1 - tau[:, None, None]) * noise)
    # along the straight path the velocity is constant, so Euler is exact for any number of steps
    sampled = euler_sample(lambda current, t: velocity_target(actions, noise), noise, steps=steps)
    assert torch.allclose(sampled, actions)


def test_spatial_softmax_finds_where_an_activation_is():
    from flywheel.policies.vision import SpatialSoftmax, image_encoder

    maps = torch.full((2, 1, 5, 9), -30.0)
    maps[0, 0, 0, 8] = 30.0  # top right
    maps[1, 0, 4, 0] = 30.0  # bottom left
    points = SpatialSoftmax()(maps)
    assert torch.allclose(points, torch.tensor([[1.0, -1.0], [-1.0, 1.0]]), atol=1e-4)
    assert image_encoder(32)(torch.rand(3, 3, 48, 48)).shape == (3, 32)
