"""The π0-style CPU VLA as a LeRobot plugin: found by LeRobot's plugin discovery, built by its factory,
trained a few real steps on a store version, saved and loaded as safetensors, and run closed-loop style."""

import pytest
import torch

from flywheel.samples import SampleSpec, create_sample_dataset, quiet_native_stderr
from flywheel.store.add import add_dataset


@pytest.fixture(scope="module")
def vla_source(tmp_path_factory):
    with quiet_native_stderr():
        return create_sample_dataset(tmp_path_factory.mktemp("vla") / "src",
                                     SampleSpec(episodes=2, frames_per_episode=12, seed=4, cameras=("left", "wrist")))


def _policy_and_data(root, **overrides):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()  # imports installed lerobot_policy_* distributions, as lerobot-train does
    config_class = PreTrainedConfig.get_choice_class("flywheel_vla")
    options = dict(device="cpu", chunk_size=4, n_action_steps=2, dim=64, heads=4, layers=1, image_size=32,
                   push_to_hub=False, num_steps=4)
    config = config_class(**{**options, **overrides})
    meta = LeRobotDatasetMetadata("test/vla", root=root)
    torch.manual_seed(0)
    policy = make_policy(config, ds_meta=meta)
    preprocess, postprocess = make_pre_post_processors(config, dataset_stats=meta.stats)
    dataset = LeRobotDataset("test/vla", root=root, video_backend="pyav",
                             delta_timestamps={"action": [i / meta.fps for i in range(config.chunk_size)]})
    return policy, preprocess, postprocess, dataset


@pytest.mark.parametrize("ahfe", [False, True])
def test_vla_trains_through_lerobot_and_round_trips(store, tmp_path, vla_source, ahfe, private_temp):
    version = add_dataset(store, "D_uni", vla_source).version
    policy, preprocess, postprocess, dataset = _policy_and_data(store.path(version), ahfe=ahfe)
    assert type(policy).__name__ == "FlywheelVLAPolicy"
    loader = torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=True,
                                         generator=torch.Generator().manual_seed(0))
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    logs = []
    for _, batch in zip(range(3), loader):
        loss, info = policy.forward(preprocess(batch))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        logs.append(info)
    expected = {"loss", "l_main", "l_arm", "l_hand"} if ahfe else {"loss", "l_main"}
    assert all(set(info) == expected and torch.isfinite(torch.tensor(info["loss"])) for info in logs)
    policy.save_pretrained(tmp_path / "checkpoint")
    assert (tmp_path / "checkpoint" / "model.safetensors").is_file()
    loaded = type(policy).from_pretrained(tmp_path / "checkpoint")
    assert all(torch.equal(a, b) for a, b in zip(policy.state_dict().values(), loaded.state_dict().values()))
    loaded.eval()
    frame = {k: v for k, v in dataset[0].items() if not k.startswith("action")}
    action = postprocess(loaded.select_action(preprocess(frame)))
    assert action.shape == (1, 18) and torch.isfinite(action).all()
    assert len(loaded._queue) == 1  # n_action_steps=2: one action served, one queued


def test_ahfe_limbs_must_fit_the_action(store, vla_source):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    config = PreTrainedConfig.get_choice_class("flywheel_vla")(ahfe=True, arm_dims=10, hand_dims=12, push_to_hub=False)
    from lerobot.configs.types import FeatureType, PolicyFeature

    config.output_features = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(18,))}
    with pytest.raises(ValueError, match="exceed the action"):
        config.validate_features()


def test_lerobot_train_finds_the_plugin_outside_flywheel(store, tmp_path, vla_source):
    import subprocess
    import sys
    from pathlib import Path

    root = store.path(add_dataset(store, "D_uni", vla_source).version)
    command = [str(Path(sys.executable).parent / "lerobot-train"), "--policy.type=flywheel_vla", "--policy.ahfe=true",
               "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.dim=64", "--policy.layers=1",
               "--policy.image_size=32", "--policy.chunk_size=4", "--policy.n_action_steps=4",
               "--dataset.repo_id=local/D_uni", f"--dataset.root={root}", "--dataset.video_backend=pyav", "--steps=2",
               "--batch_size=2", "--num_workers=0", "--save_freq=2", "--eval_freq=0", "--wandb.enable=false",
               f"--output_dir={tmp_path / 'run'}"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    checkpoint = tmp_path / "run" / "checkpoints" / "last" / "pretrained_model"
    assert (checkpoint / "model.safetensors").is_file() and '"type": "flywheel_vla"' in (checkpoint / "config.json").read_text()


def test_a_feature_constant_in_the_data_does_not_blow_up_normalisation():
    import numpy as np

    from lerobot_policy_flywheel.processor_flywheel_vla import MIN_STD, floored_stats

    stats = {"action": {"mean": np.zeros(3), "std": np.array([1e-6, 0.5, 0.0])},
             "observation.state": {"mean": torch.zeros(2), "std": torch.tensor([2.0, 1e-7])},
             "observation.images.wrist": {"mean": np.zeros(3)}}
    floored = floored_stats(stats)
    assert floored["action"]["std"].tolist() == [MIN_STD, 0.5, MIN_STD]
    assert floored["observation.state"]["std"].tolist() == pytest.approx([2.0, MIN_STD])
    assert stats["action"]["std"][0] == 1e-6  # the caller's statistics are left alone


@pytest.fixture(scope="module")
def located_source(tmp_path_factory):
    with quiet_native_stderr():
        return create_sample_dataset(tmp_path_factory.mktemp("located") / "src",
                                     SampleSpec(episodes=2, frames_per_episode=12, seed=5, cameras=("left", "wrist"),
                                                object_pose=True))


def test_the_object_head_trains_the_cameras_and_is_not_needed_to_act(store, located_source):
    from flywheel.rig.features import OBJECT_POSE

    version = add_dataset(store, "D_uni", located_source).version
    policy, preprocess, postprocess, dataset = _policy_and_data(store.path(version), object_feature=OBJECT_POSE,
                                                                object_weight=2.0)
    batch = preprocess(next(iter(torch.utils.data.DataLoader(dataset, batch_size=4))))
    loss, info = policy.forward(batch)
    assert set(info) == {"loss", "l_main", "l_object"}
    assert info["loss"] == pytest.approx(info["l_main"] + 2.0 * info["l_object"], rel=1e-5)
    # the object loss alone reaches the image encoder, not the action expert
    policy.zero_grad()
    policy._locate(policy._camera_tokens(batch)).sum().backward()
    assert policy.cnn[0].weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in policy.expert.parameters())
    policy.eval()
    frame = {k: v for k, v in dataset[0].items() if not k.startswith("action") and k != OBJECT_POSE}
    assert OBJECT_POSE not in policy.config.consumed_features and OBJECT_POSE in policy.config.training_features
    assert torch.isfinite(postprocess(policy.select_action(preprocess(frame)))).all()


def test_teacher_forcing_gives_the_object_token_the_ground_truth_only_while_training(store, located_source):
    from flywheel.rig.features import OBJECT_POSE

    version = add_dataset(store, "D_uni", located_source).version
    policy, preprocess, _, dataset = _policy_and_data(store.path(version), object_feature=OBJECT_POSE,
                                                      object_token_truth_noise=0.0)
    policy.train()
    batch = preprocess(next(iter(torch.utils.data.DataLoader(dataset, batch_size=4))))
    truth = batch[OBJECT_POSE][:, :3]
    located = policy._locate(policy._camera_tokens(batch))
    assert not torch.allclose(located, truth)
    assert torch.equal(policy._object_token_input(batch, located), truth)
    policy.config.object_token_truth_noise = 0.5
    noised = policy._object_token_input(batch, located)
    assert 0.2 < (noised - truth).std().item() < 1.0  # twelve draws of N(0, 0.5)
    loss, info = policy.forward(batch)
    loss.backward()
    assert policy.object_head[0].weight.grad.abs().sum() > 0 and info["l_object"] > 0  # still supervised
    policy.eval()  # validation and acting read the cameras' estimate
    assert torch.equal(policy._object_token_input(batch, located), located)
    with pytest.raises(ValueError, match="object_token_truth_noise needs object_feature"):
        _policy_and_data(store.path(version), object_token_truth_noise=0.2)
    for bad in (-1, float("inf"), True):
        with pytest.raises(ValueError, match=f"object_token_truth_noise {bad!r} must be a finite number, at least 0"):
            _policy_and_data(store.path(version), object_feature=OBJECT_POSE, object_token_truth_noise=bad)


def test_first_frames_supervise_the_object_head_and_acting_keeps_the_first_estimate(store, located_source):
    from flywheel.rig.features import OBJECT_POSE

    version = add_dataset(store, "D_uni", located_source).version
    policy, preprocess, _, dataset = _policy_and_data(store.path(version), object_feature=OBJECT_POSE,
                                                      object_token_truth_noise=0.0, object_first_frames=2)
    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=4)))
    batch[f"{OBJECT_POSE}_is_pad"] = torch.tensor([False, True, True, False])  # passes LeRobot's preprocessor
    batch = preprocess(batch)
    policy.eval()
    located = policy._locate(policy._camera_tokens(batch))
    errors = (located - batch[OBJECT_POSE][:, :3]).pow(2).mean(dim=-1)
    assert policy._object_loss(batch, located).item() == pytest.approx(errors[[0, 3]].mean().item(), rel=1e-5)
    del batch[f"{OBJECT_POSE}_is_pad"]  # LeRobotDataset batches: every frame supervises
    assert policy._object_loss(batch, located).item() == pytest.approx(errors.mean().item(), rel=1e-5)

    calls = []
    locate = policy._locate
    policy._locate = lambda cameras: calls.append(1) or locate(cameras)
    frames = [{k: v for k, v in dataset[i].items() if not k.startswith("action") and k != OBJECT_POSE}
              for i in range(5)]
    policy.reset()
    for frame in frames:  # n_action_steps 2: chunks at frames 0, 2 and 4, one estimate
        policy.select_action(preprocess(frame))
    assert len(calls) == 1
    policy.reset()
    policy.select_action(preprocess(frames[3]))
    assert len(calls) == 2  # a new episode estimates again
    for option, message in ((dict(), "object_first_frames needs object_feature"),
                            (dict(object_feature=OBJECT_POSE), "object_first_frames needs object_token_truth_noise")):
        with pytest.raises(ValueError, match=message):
            _policy_and_data(store.path(version), object_first_frames=2, **option)
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match=f"object_first_frames {bad!r} must be a whole number, at least 1"):
            _policy_and_data(store.path(version), object_feature=OBJECT_POSE, object_token_truth_noise=0.1,
                             object_first_frames=bad)


def test_background_residual_reads_each_image_beside_its_difference_from_the_background(store, tmp_path,
                                                                                       vla_source):
    version = add_dataset(store, "D_uni", vla_source).version
    policy, preprocess, _, dataset = _policy_and_data(store.path(version), background_residual=True)
    assert policy.cnn[0].in_channels == 6 and policy.backgrounds.shape == (2, 3, 32, 32)
    batch = preprocess(next(iter(torch.utils.data.DataLoader(dataset, batch_size=2))))
    before = policy._camera_tokens(batch)
    backgrounds = torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    policy.set_backgrounds(backgrounds)
    after = policy._camera_tokens(batch)
    assert all(not torch.allclose(a, b) for a, b in zip(before, after))
    # the residual planes are what changed: with their weights zeroed, the background no longer matters
    with torch.no_grad():
        policy.cnn[0].weight[:, 3:] = 0
    policy.set_backgrounds(torch.zeros(2, 3, 32, 32))
    unweighted = policy._camera_tokens(batch)
    policy.set_backgrounds(backgrounds)
    assert all(torch.allclose(a, b) for a, b in zip(unweighted, policy._camera_tokens(batch)))
    policy.save_pretrained(tmp_path / "checkpoint")
    assert torch.equal(type(policy).from_pretrained(tmp_path / "checkpoint").backgrounds, backgrounds)
    with pytest.raises(ValueError, match=r"backgrounds of shape \(1, 3, 32, 32\); the policy reads \(2, 3, 32, 32\)"):
        policy.set_backgrounds(torch.zeros(1, 3, 32, 32))
    plain, *_ = _policy_and_data(store.path(version))
    assert plain.cnn[0].in_channels == 3 and not hasattr(plain, "backgrounds")
    with pytest.raises(ValueError, match="set_backgrounds needs a config with background_residual"):
        plain.set_backgrounds(backgrounds)
    with pytest.raises(ValueError, match="background_residual 'yes' must be true or false"):
        _policy_and_data(store.path(version), background_residual="yes")


def test_an_object_feature_the_dataset_lacks_is_refused(store, vla_source):
    version = add_dataset(store, "D_uni", vla_source).version
    with pytest.raises(ValueError, match="object_feature 'observation.sim.object_pose' is not a pose feature"):
        _policy_and_data(store.path(version), object_feature="observation.sim.object_pose")


def test_sample_average_acts_on_the_mean_of_that_many_flow_samples(store, vla_source):
    version = add_dataset(store, "D_uni", vla_source).version
    policy, preprocess, _, dataset = _policy_and_data(store.path(version), sample_average=3,
                                                      action_reference=list(range(6)) + [-1] * 12)
    policy.eval()
    batch = preprocess(next(iter(torch.utils.data.DataLoader(dataset, batch_size=2))))
    torch.manual_seed(0)
    averaged = policy.predict_action_chunk(batch)
    policy.config.sample_average = 1
    repeated = {k: v.repeat_interleave(3, dim=0) if isinstance(v, torch.Tensor) else [t for t in v for _ in range(3)]
                for k, v in batch.items() if k == "task" or isinstance(v, torch.Tensor)}
    torch.manual_seed(0)
    each = policy.predict_action_chunk(repeated)
    assert averaged.shape == (2, 4, 18)
    assert torch.allclose(averaged, each.reshape(2, 3, 4, 18).mean(dim=1), atol=1e-5)
    assert not torch.allclose(each[0], each[1])  # the draws differ; their mean is what is executed


def test_temporal_ensemble_predicts_every_n_action_steps_and_blends_the_chunks(store, vla_source):
    from flywheel.policies.ensemble import TemporalEnsemble

    version = add_dataset(store, "D_uni", vla_source).version
    policy, preprocess, _, dataset = _policy_and_data(store.path(version), temporal_ensemble=0.1, n_action_steps=1)
    policy.eval()
    batch = preprocess(next(iter(torch.utils.data.DataLoader(dataset, batch_size=1))))
    policy.reset()
    torch.manual_seed(1)
    executed = [policy.select_action(batch) for _ in range(3)]
    torch.manual_seed(1)
    chunks = [policy.predict_action_chunk(batch) for _ in range(3)]  # a fresh chunk at each step
    expected = TemporalEnsemble(0.1)
    for action, chunk in zip(executed, chunks):
        expected.add(chunk)
        assert torch.allclose(action, expected.step(), atol=1e-6)
    assert not torch.allclose(executed[1], chunks[1][:, 0])  # blended with the older chunk's prediction
    for bad in ("yes", float("inf"), True):
        with pytest.raises(ValueError, match=f"temporal_ensemble {bad!r} must be a finite number"):
            _policy_and_data(store.path(version), temporal_ensemble=bad)
