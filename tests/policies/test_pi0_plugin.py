"""LeRobot's π0 with Flywheel's tactile tokens and AHFE (plugin type flywheel_pi0).

The whole model needs lerobot[pi]'s patched transformers (not on PyPI) and a GPU; those tests skip here.
What Flywheel adds to π0 is tested without it: the config against a real dataset's features, where the
tactile tokens sit in the action expert's attention, the AHFE head starting as π0's head, the loss
weights and which checkpoints load.
"""

import pytest
import torch

from flywheel.policies.pi0_support import pi0_available
from flywheel.samples import SampleSpec, create_sample_dataset, quiet_native_stderr

needs_pi0 = pytest.mark.skipif(not pi0_available(),
                               reason="LeRobot's π0 needs lerobot[pi]'s patched transformers (not on PyPI), "
                                      "the PaliGemma tokenizer and a GPU-sized machine")


@pytest.fixture(scope="module")
def two_camera_meta(tmp_path_factory):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    with quiet_native_stderr():
        root = create_sample_dataset(tmp_path_factory.mktemp("pi0") / "src",
                                     SampleSpec(episodes=2, frames_per_episode=8, seed=5, cameras=("left", "wrist")))
    return LeRobotDatasetMetadata("test/pi0", root=root)


def _config(meta, **options):
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.utils import dataset_to_policy_features
    from lerobot.utils.import_utils import register_third_party_plugins
    from lerobot.configs.policies import PreTrainedConfig

    register_third_party_plugins()
    config = PreTrainedConfig.get_choice_class("flywheel_pi0")(device="cpu", push_to_hub=False, **options)
    features = dataset_to_policy_features(meta.features)
    # as LeRobot's make_policy fills them in
    config.output_features = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    config.input_features = {k: f for k, f in features.items() if k not in config.output_features}
    return config


def test_lerobot_finds_the_pi0_plugin_by_name():
    import importlib

    from lerobot.policies.factory import get_policy_class
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    policy_class = get_policy_class("flywheel_pi0")
    assert policy_class.__name__ == "FlywheelPI0Policy" and policy_class.name == "flywheel_pi0"
    from lerobot.policies.pi0.modeling_pi0 import PI0Policy

    assert issubclass(policy_class, PI0Policy)  # LeRobot's π0 itself, not a look-alike
    # LeRobot's factory finds the processors by module and function name
    processors = importlib.import_module(policy_class.config_class.__module__.replace("configuration_", "processor_"))
    assert callable(processors.make_flywheel_pi0_pre_post_processors)


def test_the_config_keeps_the_chosen_cameras_and_checks_the_limbs(two_camera_meta, tmp_path, private_temp):
    config = _config(two_camera_meta, cameras=["wrist"])
    config.validate_features()
    assert list(config.image_features) == ["observation.images.wrist"]  # what π0's image preprocessing reads
    assert config.freeze_vision_encoder and config.image_size == 224
    assert set(config.consumed_features) == {"observation.images.wrist", "observation.state",
                                             "observation.tactile.force"}
    config._save_pretrained(tmp_path)  # config.json, as a saved policy holds it
    from lerobot.configs.policies import PreTrainedConfig

    loaded = PreTrainedConfig.from_pretrained(tmp_path)
    assert type(loaded) is type(config) and loaded.cameras == ["wrist"] and list(loaded.image_features) == list(config.image_features)
    with pytest.raises(ValueError, match="camera 'top' is not among the dataset's images"):
        _config(two_camera_meta, cameras=["top"]).validate_features()
    with pytest.raises(ValueError, match=r"AHFE limbs \(6 arm \+ 13 hand\) exceed the action's 18"):
        _config(two_camera_meta, ahfe=True, hand_dims=13).validate_features()
    with pytest.raises(ValueError, match="tactile_encoder needs the raw taxel grid"):
        _config(two_camera_meta, tactile_encoder=True).validate_features()


def test_tactile_tokens_join_the_state_block_of_the_expert_suffix():
    from lerobot.policies.pi0.modeling_pi0 import make_att_2d_masks

    from lerobot_policy_flywheel.modeling_flywheel_pi0 import with_context_tokens

    batch, width, prefix, chunk, tactile = 2, 8, 3, 4, 2
    suffix = torch.randn(batch, 1 + chunk, width)  # π0's suffix: the state token, then the action tokens
    pad = torch.ones(batch, 1 + chunk, dtype=torch.bool)
    att = torch.tensor([1, 1] + [0] * (chunk - 1), dtype=torch.float32).expand(batch, -1)
    tokens = torch.randn(batch, tactile, width)
    embs, pad, att = with_context_tokens(suffix, pad, att, tokens)
    assert torch.equal(embs[:, -chunk:], suffix[:, 1:])  # π0 reads its action tokens off the end
    assert torch.equal(embs[:, 0], suffix[:, 0]) and torch.equal(embs[:, 1:1 + tactile], tokens)
    full_pad = torch.cat([torch.ones(batch, prefix, dtype=torch.bool), pad], dim=1)
    full_att = torch.cat([torch.zeros(batch, prefix), att], dim=1)
    sees = make_att_2d_masks(full_pad, full_att)[0]  # [query, key]
    image, state, touch, action = slice(0, prefix), prefix, slice(prefix + 1, prefix + 1 + tactile), slice(-chunk, None)
    assert not sees[image, state].any() and not sees[image, touch].any()
    assert sees[touch, image].all() and sees[touch, state].all() and sees[state, touch].all()
    assert not sees[touch, action].any() and not sees[state, action].any()
    assert sees[action, touch].all() and sees[action, image].all()


def test_the_ahfe_head_starts_as_pi0s_output_projection():
    from lerobot_policy_flywheel.modeling_flywheel_pi0 import EnhancedActionHead

    torch.manual_seed(0)
    pi0_head = torch.nn.Linear(16, 32)
    head = EnhancedActionHead(16, 32, arm=range(6), hand=range(6, 18), weight=0.5)
    shared = torch.randn(3, 5, 16)
    assert not torch.allclose(head(shared), pi0_head(shared))
    head.adopt(pi0_head.weight, pi0_head.bias)
    main = head(shared)
    torch.testing.assert_close(main, pi0_head(shared), rtol=0, atol=1e-6)
    assert set(head.predictions) == {"main", "arm", "hand"} and head.predictions["main"] is main
    # the enhancement still reaches H_main through gradients: the z_arm, z_hand columns learn
    main.sum().backward()
    assert head.ahfe.main_head.weight.grad[:, 16:].abs().sum() > 0


def test_the_loss_covers_supervised_values_of_real_chunk_steps():
    from lerobot_policy_flywheel.modeling_flywheel_pi0 import loss_weights, supervised_weights

    hand = list(range(6, 18))
    values = supervised_weights(18, 32, hand)
    assert values.tolist() == [0.0] * 6 + [1.0] * 12 + [0.0] * 14
    assert supervised_weights(18, 32, None).sum() == 18  # π0's padding to 32 carries no loss
    is_pad = torch.tensor([[False, False, True], [False, True, True]])
    weights = loss_weights(values, is_pad, batch=2, steps=3)
    assert weights.shape == (2, 3, 32)
    assert weights[0, :2].sum() == 24 and weights[0, 2].sum() == 0 and weights[1, 1:].sum() == 0


def test_pi0_weights_load_with_flywheels_parts_fresh_and_nothing_else_missing():
    from lerobot_policy_flywheel.modeling_flywheel_pi0 import check_checkpoint_keys

    pi0 = {"model.state_proj.weight", "model.paligemma_with_expert.paligemma.lm_head.weight"}
    added = {"model.tactile.observation_tactile_force.0.weight", "model.action_out_proj.ahfe.main_head.weight"}
    own = pi0 | added
    assert check_checkpoint_keys(own, pi0, source="lerobot/pi0_base") is False  # π0's own: ours start fresh
    assert check_checkpoint_keys(own, own, source="saved") is True  # a saved flywheel_pi0 policy
    with pytest.raises(ValueError, match=r"base: not π0 weights .*1 keys missing.*'model.state_proj.weight'"):
        check_checkpoint_keys(own, pi0 - {"model.state_proj.weight"}, source="base")
    with pytest.raises(ValueError, match=r"unexpected 'model.other.weight'"):
        check_checkpoint_keys(own, pi0 | {"model.other.weight"}, source="base")
    with pytest.raises(ValueError, match="some of Flywheel's tactile/AHFE weights but not"):
        check_checkpoint_keys(own, pi0 | {"model.tactile.observation_tactile_force.0.weight"}, source="saved")


def test_a_tied_tensor_stored_once_loads_both_of_its_keys():
    from lerobot_policy_flywheel.modeling_flywheel_pi0 import _tied_keys, check_checkpoint_keys

    embedding, head = torch.nn.Embedding(10, 4), torch.nn.Linear(4, 10, bias=False)
    head.weight = embedding.weight  # as PaliGemma ties its output head to the token embedding
    model = torch.nn.ModuleDict({"embed": embedding, "head": head, "other": torch.nn.Linear(2, 2)})
    own = model.state_dict()
    tied = _tied_keys(own)
    assert tied == [["embed.weight", "head.weight"]]
    check_checkpoint_keys(own, set(own) - {"head.weight"}, source="saved", tied=tied)  # no error: both load
    with pytest.raises(ValueError, match="missing 'head.weight'"):
        check_checkpoint_keys(own, set(own) - {"head.weight"}, source="saved")


def test_a_missing_base_checkpoint_is_one_line(tmp_path):
    from lerobot_policy_flywheel.modeling_flywheel_pi0 import WEIGHTS, _checkpoint_file

    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"empty: no model.safetensors in that folder, and the Hub could not give one"):
        _checkpoint_file(tmp_path / "empty", WEIGHTS, local_files_only=True)


@needs_pi0
@pytest.mark.parametrize("ahfe", [False, True])
def test_pi0_trains_acts_and_round_trips(two_camera_meta, tmp_path, ahfe):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    config = _config(two_camera_meta, ahfe=ahfe, chunk_size=4, n_action_steps=2,
                     device="cuda" if torch.cuda.is_available() else "cpu")
    config.input_features, config.output_features = {}, {}
    policy = make_policy(config, ds_meta=two_camera_meta)  # no pretrained_path: π0's modules initialised fresh
    preprocess, postprocess = make_pre_post_processors(config, dataset_stats=two_camera_meta.stats)
    dataset = LeRobotDataset("test/pi0", root=two_camera_meta.root, video_backend="pyav",
                             delta_timestamps={"action": [i / two_camera_meta.fps for i in range(4)]})
    batch = preprocess(torch.utils.data.default_collate([dataset[0], dataset[5]]))
    loss, logs = policy.forward(batch)
    loss.backward()
    assert set(logs) == ({"loss", "l_main", "l_arm", "l_hand"} if ahfe else {"loss", "l_main"})
    assert policy.model.tactile["observation_tactile_force"][0].weight.grad is not None
    assert all(p.grad is None for p in policy.model.paligemma_with_expert.paligemma.vision_tower.parameters())
    policy.save_pretrained(tmp_path / "saved")
    loaded = type(policy).from_pretrained(tmp_path / "saved", config=policy.config)
    assert all(torch.equal(a, b) for a, b in zip(policy.state_dict().values(), loaded.state_dict().values()))
    chunk = loaded.predict_action_chunk(batch)
    assert chunk.shape == (2, 4, 18)


@pytest.mark.skipif(pi0_available(), reason="lerobot[pi]'s patched transformers are installed: π0 policies run here")
def test_a_pi0_policy_is_refused_up_front_where_pi0_cannot_run(turn_workspace, cli):
    """A π0 policy pulled onto a machine without lerobot[pi]: eval, a corrective session and a turn each say so
    in one line before anything runs, rather than failing inside LeRobot or a rig worker."""
    import json
    import shutil

    from flywheel.policies.registry import PolicyRegistry
    from flywheel.store.store import Store

    registry = PolicyRegistry(turn_workspace / "policies")
    uni = registry.resolve("pi_uni@v1")
    staged = registry.staging()
    shutil.copytree(uni.path, staged, dirs_exist_ok=True)
    card = {**uni.card, "recipe": "pi0-uni-ahfe", "config": {**uni.card["config"], "policy_type": "flywheel_pi0"}}
    label = registry.register("pi0", staged, card).label
    workspace = ("--workspace", str(turn_workspace))
    for command in (("eval", label, "--trials", "1"),
                    ("collect", "--mode", "corrective", "--policy", label, "--episodes", "1", "--into", "D_c"),
                    ("iterate", label, "--benchmark", str(turn_workspace / "short.toml"), "--episodes", "1")):
        code, _, err = cli(*workspace, *command)
        assert code == 2 and err.count("\n") == 1, (command, err)
        assert f"policy {label} is a π0 policy ('pi0-uni-ahfe' recipe)" in err and "lerobot[pi]==0.4.4" in err
    with Store.open(turn_workspace / "datasets") as store:
        assert store.catalog.versions("D_c") == [] and store.catalog.versions("D_pi0_corr") == []
    assert not (turn_workspace / "policies" / ".iterations" / "pi0").exists() or not any(
        (turn_workspace / "policies" / ".iterations" / "pi0").glob("from-v*.json"))
    assert json.loads((registry.resolve(label).path / "card.json").read_text())["recipe"] == "pi0-uni-ahfe"
