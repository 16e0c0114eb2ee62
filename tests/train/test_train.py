"""Training recipes on real store versions, the policy registry and its cards."""

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from flywheel.errors import UsageError
from flywheel.policies.registry import PolicyRegistry
from flywheel.samples import SampleSpec, create_sample_dataset, quiet_native_stderr
from flywheel.store.add import add_dataset
from flywheel.train.run import TrainSettings, train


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
    assert registry.resolve("copilot@latest").seq == 2


def test_fewer_than_ten_episodes_hold_none_out_and_report_no_validation_loss(store, tmp_path, long_source):
    from flywheel.algebra.split import Part, split_version

    add_dataset(store, "D_lstm", long_source)
    split_version(store, "D_lstm", parts=[Part("D_few", 0.5), Part("D_rest", 0.5)], seed=0)
    version = train(store, PolicyRegistry(tmp_path / "policies"), "lstm", ["D_few"], into="copilot",
                    settings=TrainSettings(steps=3, batch_size=4))
    assert version.card["losses"]["validation"] is None  # not the training loss under another name


@pytest.mark.parametrize("error, message", [
    (RuntimeError("[enforce fail at alloc_cpu.cpp:127] err == 0. DefaultCPUAllocator: can't allocate memory: you "
                  "tried to allocate 33856000000 bytes. Error code 12 (Cannot allocate memory)"), r"\(it asked for 31.5 GiB\)"),
    (torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 20.00 GiB."), r"\(it asked for 20.00 GiB\)"),
])
def test_running_out_of_memory_names_the_batch_size(store, tmp_path, long_source, monkeypatch, error, message):
    from flywheel.train.recipes import LstmRecipe

    def raising(failure):
        def batch(*args, **kwargs):
            raise failure  # as torch raises it for a batch too large for the machine
        return batch

    add_dataset(store, "D_lstm", long_source)
    registry = PolicyRegistry(tmp_path / "policies")
    monkeypatch.setattr(LstmRecipe, "batch", raising(error))
    with pytest.raises(UsageError, match=f"^--batch-size 4: out of memory on cpu {message}; lower --batch-size$"):
        train(store, registry, "lstm", ["D_lstm"], into="copilot", settings=TrainSettings(steps=3, batch_size=4))
    monkeypatch.setattr(LstmRecipe, "batch", raising(RuntimeError("shape mismatch")))
    with pytest.raises(RuntimeError, match="shape mismatch"):  # any other failure is not called memory
        train(store, registry, "lstm", ["D_lstm"], into="copilot", settings=TrainSettings(steps=3, batch_size=4))
    assert registry.versions("copilot") == []


def test_several_data_references_are_merged_into_a_recorded_version(store, tmp_path, long_source, variant):
    add_dataset(store, "D_a", long_source)
    add_dataset(store, "D_b", variant(long_source, tmp_path / "b", "other"))
    version = train(store, PolicyRegistry(tmp_path / "p"), "cae", ["D_a", "D_b"], into="tactile",
                    settings=TrainSettings(steps=3, batch_size=4))
    union = store.resolve("tactile.data")
    assert version.card["datasets"] == [{"ref": str(union.key), "id": union.id}]
    assert [p.key for p in union.parents] == [store.resolve("D_a").key, store.resolve("D_b").key]


def test_data_references_that_differ_in_other_features_are_unioned_on_those_they_share(cli, workspace, long_source,
                                                                                        tmp_path, variant):
    """An lstm reads no camera: a version without one trains beside one with it (the union leaves it out)."""
    assert cli("datasets", "add", "D_a", str(long_source))[0] == 0
    assert cli("datasets", "add", "D_b", str(variant(long_source, tmp_path / "b", "other")))[0] == 0
    assert cli("select", "D_b", "--drop", "observation.images.wrist", "--into", "D_b_blind")[0] == 0
    code, out, err = cli("train", "lstm", "--data", "D_a", "D_b_blind", "--into", "copilot", "--steps", "3",
                         "--batch-size", "2")
    assert code == 0 and "the training union left out of D_a@v1: observation.images.wrist" in out, err
    code, out, _ = cli("policies", "show", "copilot", "--json")
    union = json.loads(out)["datasets"][0]["ref"]
    assert union == "copilot.data@v1"
    shown = json.loads(cli("datasets", "show", union, "--json")[1])
    assert "observation.images.wrist" not in shown["features"] and shown["episodes"] == 2 * json.loads(
        cli("datasets", "show", "D_a", "--json")[1])["episodes"]
    code, out, _ = cli("train", "lstm", "--data", "D_a", "D_b", "--into", "copilot", "--steps", "3",
                       "--batch-size", "2", "--json")  # the same features: nothing left out
    assert code == 0 and json.loads(out)["left_out_features"] == {}
    code, out, _ = cli("train", "lstm", "--data", union, "--into", "again", "--steps", "3", "--batch-size", "2")
    assert code == 0 and "left out" not in out  # one --data, a merge of its own: no union made here


def test_recipes_refuse_missing_features_and_unknown_names(store, tmp_path, sample_source):
    add_dataset(store, "D_short", sample_source)
    registry = PolicyRegistry(tmp_path / "p")
    with pytest.raises(UsageError, match=r"no feature 'observation.tactile.grid'.*\(the rig records it unless "
                                         r"`collect --no-grid`"):
        train(store, registry, "cae", ["D_short"], into="x")
    with pytest.raises(UsageError, match="no feature 'observation.tactile.grid'"):
        train(store, registry, "cae", ["D_short", "D_short"], into="x")
    assert "x.data" not in store.catalog.names()  # refused before the union was recorded
    with pytest.raises(UsageError, match="no episode has 16 frames"):
        train(store, registry, "lstm", ["D_short"], into="x")
    with pytest.raises(UsageError, match=r"--tactile-encoder is for the hand recipes \(hand-vla, pi0-hand\), not 'lstm'"):
        train(store, registry, "lstm", ["D_short"], into="x", settings=TrainSettings(tactile_encoder="cae"))
    with pytest.raises(UsageError, match="tactile_encoder needs the raw taxel grid"):
        train(store, registry, "hand-vla", ["D_short"], into="x",
              settings=TrainSettings(steps=1, tactile_encoder=_cae(store, registry)))
    with pytest.raises(UsageError, match="unknown recipe 'nope'; available: lstm, cae, uni, uni-ahfe, hand-vla, pi0-uni"):
        train(store, registry, "nope", ["D_short"], into="x")
    with pytest.raises(UsageError, match="--pretrained is for the π0 recipes .* 'uni' always starts from a fresh"):
        train(store, registry, "uni", ["D_short"], into="x", settings=TrainSettings(pretrained="lerobot/pi0_base"))
    assert [v.name for v in registry.versions()] == ["tactile"]  # only the encoder the hand-vla check needed


def test_a_vla_recipe_names_the_feature_a_dataset_lacks(store, tmp_path):
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    # an imported recording without a commanded-joints topic: no 'action' (it said "'action' does not name
    # each of its values")
    names = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]
    dataset = LeRobotDataset.create(repo_id="test/noaction", fps=30, root=tmp_path / "noaction", use_videos=False,
                                    features={"observation.state": {"dtype": "float32", "shape": (6,), "names": names}})
    for _ in range(3):
        dataset.add_frame({"observation.state": np.zeros(6, dtype=np.float32), "task": "reach"})
    dataset.save_episode()
    dataset.finalize()
    add_dataset(store, "D_noaction", tmp_path / "noaction")
    with pytest.raises(UsageError, match=r"^D_noaction@v1 has no feature 'action' \(it has .*observation.state.*"
                                         r"\(the rig records it; an import maps it from the command topic"):
        train(store, PolicyRegistry(tmp_path / "p"), "uni-ahfe", ["D_noaction"], into="x",
              settings=TrainSettings(steps=1))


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
def test_vla_recipes_train_through_the_plugin_and_report_each_loss(store, tmp_path, long_source, recipe,
                                                                    private_temp):
    add_dataset(store, "D_uni", long_source)
    version = train(store, PolicyRegistry(tmp_path / "p"), recipe, ["D_uni"], into=f"pi_{recipe}",
                    settings=TrainSettings(steps=3, batch_size=4, seed=1))
    losses = version.card["losses"]
    assert losses["validation"] is not None and losses["validation"] > 0  # one of 10 episodes held out
    assert version.card["config"]["policy_type"] == "flywheel_vla" and version.card["config"]["ahfe"] == (recipe == "uni-ahfe")
    assert "l_main_last" in losses and (("l_arm_last" in losses and "l_hand_last" in losses) == (recipe == "uni-ahfe"))
    held = {k for k in losses if k.startswith("validation_")}  # each part on the held-out episodes too
    assert held == ({"validation_l_main", "validation_l_arm", "validation_l_hand"} if recipe == "uni-ahfe"
                    else {"validation_l_main"})
    if recipe == "uni-ahfe":
        expected = losses["validation_l_main"] + 0.5 * (losses["validation_l_arm"] + losses["validation_l_hand"])
        assert losses["validation"] == pytest.approx(expected, rel=1e-5)  # L = L_main + λ (L_hand + L_arm)
    for name in ("config.json", "model.safetensors", "card.json"):
        assert (version.path / name).is_file(), name
    from lerobot_policy_flywheel.modeling_flywheel_vla import FlywheelVLAPolicy

    loaded = FlywheelVLAPolicy.from_pretrained(version.path)
    assert loaded.config.ahfe == (recipe == "uni-ahfe")
    # the chunk is predicted relative to the arm's and the hand's joints, each scaled by its measured size
    config = version.card["config"]
    assert config["action_reference"] == list(range(18))
    assert len(config["relative_scale"]) == 18 and all(v > 0 for v in config["relative_scale"])
    assert loaded.relative.scale.tolist() == pytest.approx(config["relative_scale"])
    from lerobot.processor import PolicyProcessorPipeline

    post = PolicyProcessorPipeline.from_pretrained(version.path, "policy_postprocessor.json")
    stats = next(step for step in post.steps if hasattr(step, "stats")).stats
    state = json.loads((store.path(store.resolve("D_uni")) / "meta" / "stats.json").read_text())["observation.state"]
    assert stats["action"]["mean"].tolist() == pytest.approx(state["mean"], rel=1e-6)
    assert stats["action"]["std"].tolist() == pytest.approx(state["std"], rel=1e-6)


def test_an_arm_policy_trains_on_a_dataset_whose_camera_is_stored_as_images(store, tmp_path, image_sources):
    add_dataset(store, "I_b", image_sources[1])
    version = train(store, PolicyRegistry(tmp_path / "p"), "uni-ahfe", ["I_b"], into="pi_images",
                    settings=TrainSettings(steps=2, batch_size=4, seed=1))
    config = json.loads((version.path / "config.json").read_text())
    assert config["input_features"]["observation.images.wrist"]["type"] == "VISUAL"
    assert np.isfinite(version.card["losses"]["train_last"]) and np.isfinite(version.card["losses"]["l_main_last"])


def test_arm_recipes_learn_to_locate_the_object_where_the_rig_recorded_it(store, tmp_path):
    from flywheel.rig.features import OBJECT_POSE

    with quiet_native_stderr():
        source = create_sample_dataset(tmp_path / "src", SampleSpec(episodes=10, frames_per_episode=8, seed=6,
                                                                    object_pose=True))
    add_dataset(store, "D_located", source)
    version = train(store, PolicyRegistry(tmp_path / "p"), "uni-ahfe", ["D_located"], into="located",
                    settings=TrainSettings(steps=2, batch_size=4, seed=1))
    assert version.card["config"]["object_feature"] == OBJECT_POSE and version.card["config"]["sample_average"] == 1
    assert "temporal_ensemble" in version.card["config"] and version.card["config"]["temporal_ensemble"] is None
    losses = version.card["losses"]
    assert losses["l_object_last"] > 0 and losses["validation_l_object"] > 0
    # `--set object_feature=null` turns it off (datasets without the ground truth never turn it on)
    assert "l_object_last" not in train(store, PolicyRegistry(tmp_path / "q"), "uni-ahfe", ["D_located"], into="x",
                                        settings=TrainSettings(steps=1, batch_size=4, seed=1,
                                                               policy_options=(("object_feature", None),))).card["losses"]


def test_first_frame_supervision_and_backgrounds_are_set_up_by_training(store, tmp_path):
    from flywheel.algebra.source import SourceVersion
    from flywheel.train.chunks import load_chunk_samples
    from flywheel.train.data import split_episodes
    from flywheel.train.vla import BACKGROUND_FRAMES

    with quiet_native_stderr():
        source = create_sample_dataset(tmp_path / "src", SampleSpec(episodes=6, frames_per_episode=8, seed=6,
                                                                    object_pose=True))
    stored = add_dataset(store, "D_located", source).version
    options = (("image_size", 32), ("object_token_truth_noise", 0.1), ("object_first_frames", 3),
               ("background_residual", True))
    version = train(store, PolicyRegistry(tmp_path / "p"), "uni-ahfe", ["D_located"], into="first",
                    settings=TrainSettings(steps=2, batch_size=4, seed=1, policy_options=options))
    config = version.card["config"]
    assert config["object_first_frames"] == 3 and config["background_residual"] is True
    assert version.card["losses"]["l_object_last"] >= 0
    training, _ = split_episodes(6, seed=1)
    readable = SourceVersion(store, stored)
    samples = load_chunk_samples(readable, features=list(readable.camera_keys), image_size=32, chunk=2,
                                 episodes=training, cache_root=store.cache, cache_id=stored.id)
    medians = samples.median_images(count=BACKGROUND_FRAMES, seed=1)
    assert len(medians) == len(readable.camera_keys) > 0
    saved = load_file(str(version.path / "model.safetensors"))["backgrounds"]
    assert torch.equal(saved, torch.stack([medians[key] for key in sorted(medians)]))


def test_pi0_recipes_say_what_is_missing(store, tmp_path, sample_source):
    add_dataset(store, "D_uni", sample_source)
    with pytest.raises(UsageError, match=r"lerobot\[pi\]"):
        train(store, PolicyRegistry(tmp_path / "p"), "pi0-uni-ahfe", ["D_uni"], into="x")


@pytest.mark.parametrize("recipe", ["lstm", "uni-ahfe"])
def test_a_run_killed_mid_way_resumes_to_the_uninterrupted_weights(workspace, flywheel_process, long_source, recipe):
    assert flywheel_process("datasets", "add", "D", str(long_source), cwd=workspace).returncode == 0
    common = ["train", recipe, "--data", "D", "--steps", "8", "--batch-size", "4", "--checkpoint-every", "3", "--json"]
    whole = flywheel_process(*common, "--into", "whole", cwd=workspace)
    assert whole.returncode == 0, whole.stderr
    killed = flywheel_process(*common, "--into", "cut", cwd=workspace, env={"FLYWHEEL_TEST_CRASH_AT": "train-step-7"})
    assert killed.returncode == -9
    assert (next((workspace / "policies" / ".runs").glob("cut-*")) / "latest").read_text() == "step-00000006"
    resumed = flywheel_process(*common, "--into", "cut", "--resume", cwd=workspace)
    assert resumed.returncode == 0, resumed.stderr
    card = json.loads(resumed.stdout)
    assert card["resumed"] is True and card["losses"]["train_last"] == json.loads(whole.stdout)["losses"]["train_last"]
    a = load_file(str(workspace / "policies" / "whole" / "v1" / "model.safetensors"))
    b = load_file(str(workspace / "policies" / "cut" / "v1" / "model.safetensors"))
    # equal up to float rounding: under CPU load the BLAS may split reductions differently between processes
    assert a.keys() == b.keys() and all(torch.allclose(a[k].double(), b[k].double(), rtol=1e-5, atol=1e-7) for k in a)
    assert not list((workspace / "policies" / ".runs").iterdir())  # finished runs leave no checkpoints


def test_resume_without_an_interrupted_run_says_so(store, tmp_path, long_source):
    add_dataset(store, "D", long_source)
    with pytest.raises(UsageError, match="--resume: no interrupted run with these settings"):
        train(store, PolicyRegistry(tmp_path / "p"), "lstm", ["D"], into="x",
              settings=TrainSettings(steps=3, batch_size=2, resume=True))


def _cae(store, registry, source=None) -> str:
    """A cae policy trained one step (on `source`, else on a fresh sample with taxel grids); its label."""
    if source is None:
        with quiet_native_stderr():
            source = create_sample_dataset(registry.root.parent / "grid-src", SampleSpec(tactile_grid=True, seed=9))
    add_dataset(store, "D_grid", source)
    return train(store, registry, "cae", ["D_grid"], into="tactile", settings=TrainSettings(steps=1, batch_size=2)).label


def test_hand_vla_reads_the_wrist_and_tactile_latents_and_learns_only_the_hand(store, tmp_path, long_source,
                                                                              private_temp):
    from lerobot_policy_flywheel.modeling_flywheel_vla import FlywheelVLAPolicy

    registry = PolicyRegistry(tmp_path / "p")
    encoder = _cae(store, registry, long_source)
    add_dataset(store, "D_hand", long_source)
    version = train(store, registry, "hand-vla", ["D_hand"], into="pi_hand",
                    settings=TrainSettings(steps=2, batch_size=4, tactile_encoder=encoder))
    config = version.card["config"]
    assert config["cameras"] == ["wrist"] and config["action_indices"] == list(range(6, 18))
    assert config["tactile_encoder"] is True and config["tactile_encoder_policy"]["ref"] == "tactile@v1"
    policy = FlywheelVLAPolicy.from_pretrained(version.path)
    assert policy.action_weights.nonzero().flatten().tolist() == list(range(6, 18))
    cae = load_file(str(registry.resolve(encoder).path / "model.safetensors"))
    frozen = policy.tactile_encoder.state_dict()
    assert frozen and all(torch.equal(frozen[k], cae[f"encoder.{k}"]) for k in frozen)  # frozen through training
    assert "observation.tactile.grid" in policy.config.consumed_features
    assert not any("left" in k for k in policy.config.consumed_features)


def test_training_keeps_decoded_frames_within_the_workspace_limit(cli, workspace, long_source, monkeypatch):
    stale = workspace / "datasets" / ".flywheel" / "cache" / "frames" / "an_older_version"
    stale.mkdir(parents=True)
    (stale / "observation.images.wrist-40.npy").write_bytes(b"x" * 1000)
    monkeypatch.setenv("FLYWHEEL_CACHE_FRAMES_LIMIT", "1kB")
    assert cli("datasets", "add", "D_cli", str(long_source))[0] == 0
    code, out, _ = cli("train", "uni", "--data", "D_cli", "--into", "cli", "--steps", "1", "--batch-size", "2",
                       "--set", "image_size=16", "--json")
    assert code == 0, out
    frames = workspace / "datasets" / ".flywheel" / "cache" / "frames"
    assert [p.name for p in frames.iterdir()] == [json.loads(out)["datasets"][0]["id"]]  # its own, over the limit, kept
    assert json.loads(cli("datasets", "du", "--json")[1])["frame_cache_limit"] == 1000
    assert "training keeps its decoded frames under 1000 B (cache.frames_limit)" in cli("datasets", "du")[1]


def test_vla_settings_and_learning_rate_come_from_the_command_line(cli, workspace, store, tmp_path, long_source):
    add_dataset(store, "D_uni", long_source)
    version = train(store, PolicyRegistry(tmp_path / "p"), "uni", ["D_uni"], into="small",
                    settings=TrainSettings(steps=1, batch_size=2, learning_rate=5e-4,
                                           policy_options=(("image_size", 40), ("num_steps", 3))))
    assert version.card["config"]["image_size"] == 40 and version.card["config"]["num_steps"] == 3
    assert version.card["learning_rate"] == 5e-4
    with pytest.raises(UsageError, match="--set imagesize: not a flywheel_vla setting; known: .*image_size"):
        train(store, PolicyRegistry(tmp_path / "p"), "uni", ["D_uni"], into="x",
              settings=TrainSettings(steps=1, policy_options=(("imagesize", 40),)))
    with pytest.raises(UsageError, match="--set configures the VLA recipes"):
        train(store, PolicyRegistry(tmp_path / "p"), "lstm", ["D_uni"], into="x",
              settings=TrainSettings(steps=1, policy_options=(("image_size", 40),)))
    with pytest.raises(UsageError, match="n_action_steps 9 exceeds chunk_size"):
        train(store, PolicyRegistry(tmp_path / "p"), "uni", ["D_uni"], into="x",
              settings=TrainSettings(steps=1, policy_options=(("n_action_steps", 9), ("chunk_size", 4))))
    for name, value, message in (("image_size", 4, "image_size 4 must be a whole number, at least 8 px"),
                                 ("image_size", 0, "at least 8 px"), ("dim", 0, "dim 0 must be a whole number"),
                                 ("heads", 0, "heads 0 must be"), ("n_action_steps", 0, "n_action_steps 0 must be")):
        with pytest.raises(UsageError, match=message):  # were tracebacks from torch, or a zero division
            train(store, PolicyRegistry(tmp_path / "p"), "uni", ["D_uni"], into="x",
                  settings=TrainSettings(steps=1, policy_options=((name, value),)))
    with pytest.raises(UsageError, match=r"--batch-size 1000000: more than the \d+ training samples of D_uni@v1"):
        train(store, PolicyRegistry(tmp_path / "p"), "uni", ["D_uni"], into="x",
              settings=TrainSettings(steps=1, batch_size=10**6))  # the kernel killed such a run for memory
    with pytest.raises(UsageError, match="invalid policy name 'bad name'"):
        train(store, PolicyRegistry(tmp_path / "p"), "uni", ["D_uni"], into="bad name", settings=TrainSettings(steps=1))
    assert cli("datasets", "add", "D_cli", str(long_source))[0] == 0
    code, out, _ = cli("train", "uni", "--data", "D_cli", "--into", "cli", "--steps", "1", "--batch-size", "2",
                       "--lr", "2e-4", "--set", "cameras=[\"wrist\"]", "--set", "dim=32", "--json")
    card = json.loads(out)
    assert code == 0 and card["config"]["cameras"] == ["wrist"] and card["config"]["dim"] == 32
    assert card["learning_rate"] == 2e-4
    code, _, err = cli("train", "uni", "--data", "D_cli", "--into", "cli", "--set", "dim")
    assert code != 0 and "'dim': expected key=value, e.g. image_size=64" in err
