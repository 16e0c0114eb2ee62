"""Training recipes on real store versions, the policy registry and its cards."""

import json

import pytest
from safetensors.torch import load_file

from flywheel.errors import UsageError
from flywheel.policies.registry import PolicyRegistry
from flywheel.samples import SampleSpec, create_sample_dataset, quiet_native_stderr
from flywheel.store.add import add_dataset
from flywheel.train.run import TrainSettings, train


@pytest.fixture(scope="module")
def long_source(tmp_path_factory):
    with quiet_native_stderr():
        return create_sample_dataset(tmp_path_factory.mktemp("long") / "src",
                                     SampleSpec(episodes=10, frames_per_episode=20, seed=3, tactile_grid=True))


def test_lstm_recipe_trains_registers_and_is_deterministic(store, tmp_path, long_source):
    add_dataset(store, "D_lstm", long_source)
    registry = PolicyRegistry(tmp_path / "policies")
    settings = TrainSettings(steps=12, batch_size=4, seed=5)
    first = train(store, registry, "lstm", ["D_lstm"], into="copilot", settings=settings)
    second = train(store, registry, "lstm", ["D_lstm"], into="copilot", settings=settings)
    assert (first.seq, second.seq) == (1, 2)
    card = first.card
    assert card["recipe"] == "lstm" and card["steps"] == 12 and card["init"] == "fresh"
    assert card["datasets"] == [{"ref": "D_lstm@v1", "id": store.resolve("D_lstm").id}]
    assert card["losses"]["validation"] is not None and len(card["losses"]["train_every_10"]) == 2
    a, b = load_file(str(first.path / "model.safetensors")), load_file(str(second.path / "model.safetensors"))
    assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a)  # same seed, same weights
    assert registry.resolve("copilot").seq == 2 and registry.resolve("copilot@v1").path == first.path


def test_several_data_references_are_merged_into_a_recorded_version(store, tmp_path, long_source, variant):
    add_dataset(store, "D_a", long_source)
    add_dataset(store, "D_b", variant(long_source, tmp_path / "b", "other"))
    version = train(store, PolicyRegistry(tmp_path / "p"), "cae", ["D_a", "D_b"], into="tactile",
                    settings=TrainSettings(steps=3, batch_size=4))
    union = store.resolve("tactile.data")
    assert version.card["datasets"] == [{"ref": str(union.key), "id": union.id}]
    assert [p.key for p in union.parents] == [store.resolve("D_a").key, store.resolve("D_b").key]


def test_recipes_refuse_missing_features_and_unknown_names(store, tmp_path, sample_source):
    add_dataset(store, "D_short", sample_source)
    registry = PolicyRegistry(tmp_path / "p")
    with pytest.raises(UsageError, match="no feature 'observation.tactile.grid'"):
        train(store, registry, "cae", ["D_short"], into="x")
    with pytest.raises(UsageError, match="no episode has 16 frames"):
        train(store, registry, "lstm", ["D_short"], into="x")
    with pytest.raises(UsageError, match="not implemented yet"):
        train(store, registry, "hand-vla", ["D_short"], into="x")
    with pytest.raises(UsageError, match="unknown recipe 'nope'; available: lstm, cae, uni, uni-ahfe"):
        train(store, registry, "nope", ["D_short"], into="x")
    assert registry.versions() == []


def test_train_and_policies_commands(cli, workspace, long_source):
    assert cli("datasets", "add", "D_lstm", str(long_source))[0] == 0
    code, out, _ = cli("train", "lstm", "--data", "D_lstm", "--into", "copilot", "--steps", "5", "--batch-size", "2",
                       "--json")
    assert code == 0 and json.loads(out)["version"] == "v1"
    assert "copilot@v1" in cli("policies", "list")[1]
    assert json.loads(cli("policies", "show", "copilot", "--json")[1])["recipe"] == "lstm"
    assert cli("policies", "path", "copilot@v1")[1].strip().endswith("policies/copilot/v1")
    code, _, err = cli("policies", "show", "nope")
    assert code == 4 and "no policy named 'nope'" in err


@pytest.mark.parametrize("recipe", ["uni", "uni-ahfe"])
def test_vla_recipes_train_through_the_plugin_and_report_each_loss(store, tmp_path, long_source, recipe):
    add_dataset(store, "D_uni", long_source)
    version = train(store, PolicyRegistry(tmp_path / "p"), recipe, ["D_uni"], into=f"pi_{recipe}",
                    settings=TrainSettings(steps=3, batch_size=4, seed=1))
    losses = version.card["losses"]
    assert losses["validation"] is not None and losses["validation"] > 0  # one of 10 episodes held out
    assert version.card["config"]["policy_type"] == "flywheel_vla" and version.card["config"]["ahfe"] == (recipe == "uni-ahfe")
    assert "l_main_last" in losses and (("l_arm_last" in losses and "l_hand_last" in losses) == (recipe == "uni-ahfe"))
    for name in ("config.json", "model.safetensors", "card.json"):
        assert (version.path / name).is_file(), name
    from lerobot_policy_flywheel.modeling_flywheel_vla import FlywheelVLAPolicy

    loaded = FlywheelVLAPolicy.from_pretrained(version.path)
    assert loaded.config.ahfe == (recipe == "uni-ahfe")


def test_pi0_recipes_say_what_is_missing(store, tmp_path, sample_source):
    add_dataset(store, "D_uni", sample_source)
    with pytest.raises(UsageError, match=r"lerobot\[pi\]"):
        train(store, PolicyRegistry(tmp_path / "p"), "pi0-uni-ahfe", ["D_uni"], into="x")
