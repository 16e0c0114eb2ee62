"""Every operation's output trains a few real steps of LeRobot's ACT policy on CPU."""

import pytest
import torch

from flywheel.algebra.filter import filter_version
from flywheel.algebra.merge import merge_versions
from flywheel.algebra.resample import resample_version
from flywheel.algebra.select import select_features
from flywheel.algebra.split import Part, split_version
from flywheel.algebra.trim import trim_version


def train_act_steps(root, *, steps=2):
    """A tiny ACT (no pretrained backbone: nothing may be downloaded) trained for `steps` batches."""
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.utils import dataset_to_policy_features
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(0)
    meta = LeRobotDatasetMetadata("test/train", root=root)
    features = dataset_to_policy_features(meta.features)
    outputs = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    inputs = {k: f for k, f in features.items() if k == "observation.state" or f.type is FeatureType.VISUAL}
    chunk = 4
    config = ACTConfig(input_features=inputs, output_features=outputs, chunk_size=chunk, n_action_steps=chunk,
                       pretrained_backbone_weights=None, dim_model=32, dim_feedforward=64, n_heads=2,
                       n_encoder_layers=1, n_decoder_layers=1, latent_dim=8, device="cpu")
    policy = ACTPolicy(config)
    preprocess, _ = make_pre_post_processors(config, dataset_stats=meta.stats)
    dataset = LeRobotDataset("test/train", root=root, video_backend="pyav",
                             delta_timestamps={"action": [i / meta.fps for i in range(chunk)]})
    loader = torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=True, num_workers=0)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    losses = []
    for step, batch in zip(range(steps), loader):
        loss, _ = policy.forward(preprocess(batch))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert len(losses) == steps and all(torch.isfinite(torch.tensor(losses)))
    return losses


@pytest.mark.slow
def test_outputs_of_every_operation_train_with_act(algebra_store):
    store = algebra_store
    outputs = [
        merge_versions(store, ["D_a", "D_b"], into="D_ab").commit.version,
        filter_version(store, "D_b", where="episode_index != 1", into="D_f").version,
        split_version(store, "D_b", parts=[Part("D_s", 0.7)], seed=0)[0].version,
        trim_version(store, "D_b", cuts={0: (1, 7)}, into="D_t").version,
        resample_version(store, "D_a", fps=15, into="D_r").version,
        select_features(store, "D_a", keep=["observation.state", "action", "observation.images.wrist"],
                        into="D_sel").version,
    ]
    for version in outputs:
        train_act_steps(store.path(version))


@pytest.mark.slow
def test_a_trimmed_dataset_whose_camera_is_stored_as_images_trains_with_act(store, image_sources):
    """ACT normalises its camera input with the output's image statistics: they must be in stats.json."""
    from flywheel.store.add import add_dataset

    add_dataset(store, "I_a", image_sources[0])
    train_act_steps(store.path(trim_version(store, "I_a", cuts={0: (1, 9)}, into="I_t").version))
