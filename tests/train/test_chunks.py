"""The decoded-frame cache and chunk batches give what LeRobotDataset gives, at the policy's image size."""

import numpy as np
import pytest
import torch

from flywheel.algebra.source import SourceVersion
from flywheel.samples import SampleSpec, create_sample_dataset, quiet_native_stderr
from flywheel.store.add import add_dataset
from flywheel.train.chunks import load_chunk_samples
from flywheel.train.frames import cached_frames, resize_frames

WRIST = "observation.images.wrist"


@pytest.fixture(scope="module")
def two_camera_source(tmp_path_factory):
    with quiet_native_stderr():
        return create_sample_dataset(tmp_path_factory.mktemp("cams") / "src",
                                     SampleSpec(episodes=3, frames_per_episode=14, seed=4, image_size=32,
                                                cameras=("wrist", "left")))


@pytest.fixture
def stored(store, two_camera_source):
    add_dataset(store, "D_uni", two_camera_source)
    return SourceVersion(store, store.resolve("D_uni"))


def _lerobot(root, **kwargs):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("flywheel/test", root=root, video_backend="pyav", **kwargs)


def test_cached_frames_match_lerobot_decoding_resized(stored, store):
    dataset = _lerobot(stored.root)
    for key in (WRIST, "observation.images.left"):
        cached = cached_frames(stored, key, size=24, cache_root=store.layout.cache, cache_id=stored.version.id)
        assert cached.shape == (dataset.meta.total_frames, 3, 24, 24) and cached.dtype == np.uint8
        for index in (0, 13, 14, 27, 41):  # episode starts and ends
            decoded = (dataset[index][key] * 255).round().to(torch.uint8).numpy()[None]
            assert np.abs(cached[index].astype(int) - resize_frames(decoded, 24)[0].astype(int)).max() <= 1


def test_a_camera_stored_as_images_is_cached_as_lerobot_reads_it(store, image_sources):
    add_dataset(store, "I_b", image_sources[1])
    stored = SourceVersion(store, store.resolve("I_b"))
    dataset = _lerobot(stored.root)
    for size in (32, 20):
        cached = cached_frames(stored, WRIST, size=size, cache_root=store.layout.cache, cache_id=stored.version.id)
        assert cached.shape == (dataset.meta.total_frames, 3, size, size)
        for index in range(dataset.meta.total_frames):  # exact: images are not lossy-coded like the videos
            expected = resize_frames((dataset[index][WRIST] * 255).round().to(torch.uint8).numpy()[None], size)[0]
            assert np.array_equal(cached[index], expected), (size, index)


def test_cache_is_built_once_and_survives_reopening(stored, store, monkeypatch):
    first = cached_frames(stored, WRIST, size=16, cache_root=store.layout.cache, cache_id=stored.version.id)
    import flywheel.train.frames as frames

    monkeypatch.setattr(frames, "decode_feature", lambda *a, **k: pytest.fail("decoded again"))
    again = cached_frames(stored, WRIST, size=16, cache_root=store.layout.cache, cache_id=stored.version.id)
    assert np.array_equal(first, again)
    assert not [p for p in (store.layout.cache / "frames").rglob(".*")]  # no partial file left behind


def test_chunk_batches_equal_lerobot_items_with_action_chunks(stored, store):
    chunk, fps = 5, 30
    dataset = _lerobot(stored.root, delta_timestamps={"action": [i / fps for i in range(chunk)]})
    samples = load_chunk_samples(stored, features=[WRIST, "observation.state", "observation.tactile.force", "action"],
                                 image_size=32, chunk=chunk, episodes=[0, 2], cache_root=store.layout.cache,
                                 cache_id=stored.version.id)
    assert len(samples) == 28  # episodes 0 and 2 only
    picks = torch.tensor([0, 10, 13, 14, 27])  # positions: episode 0's end pads, episode 2's first and last
    batch = samples.batch(picks)
    for row, frame in enumerate(samples.frames[picks].tolist()):
        item = dataset[frame]
        assert torch.equal(batch["action"][row], item["action"])
        assert torch.equal(batch["action_is_pad"][row], item["action_is_pad"])
        assert torch.equal(batch["observation.state"][row], item["observation.state"])
        assert torch.equal(batch["observation.tactile.force"][row], item["observation.tactile.force"])
        assert (batch[WRIST][row] - item[WRIST]).abs().max() <= 1 / 255 + 1e-6
        assert batch["task"][row] == item["task"]
    assert batch["action_is_pad"][2].tolist() == [False, True, True, True, True]  # last frame of episode 0


def test_other_episodes_share_the_loaded_arrays(stored, store):
    samples = load_chunk_samples(stored, features=["observation.state", "action"], image_size=32, chunk=3,
                                 episodes=[1], cache_root=store.layout.cache, cache_id=stored.version.id)
    held = samples.of_episodes([2, 0])
    assert samples.frames.tolist() == list(range(14, 28))
    assert held.frames.tolist() == [*range(0, 14), *range(28, 42)]
    assert held.numeric["action"] is samples.numeric["action"]  # read once, not again per subset


def test_first_frame_features_read_the_episode_start_and_pad_the_later_frames(stored, store):
    samples = load_chunk_samples(stored, features=["observation.state", "action"], image_size=32, chunk=2,
                                 episodes=[0, 2], cache_root=store.layout.cache, cache_id=stored.version.id,
                                 first_frames={"observation.state": 3})
    picks = torch.tensor([0, 2, 3, 13, 14, 17])  # episode 0's frames 0, 2, 3, 13; episode 2's frames 0 and 3
    batch = samples.batch(picks)
    state = samples.numeric["observation.state"]
    assert torch.equal(batch["observation.state"][:4], state[[0] * 4])
    assert torch.equal(batch["observation.state"][4:], state[[28, 28]])
    assert batch["observation.state_is_pad"].tolist() == [False, False, True, True, False, True]
    assert samples.of_episodes([1]).first_frames == {"observation.state": 3}  # held-out sets pad alike
    assert "observation.state_is_pad" not in load_chunk_samples(
        stored, features=["observation.state", "action"], image_size=32, chunk=2, episodes=[0],
        cache_root=store.layout.cache, cache_id=stored.version.id).batch(torch.tensor([3]))


def test_median_images_are_the_per_pixel_median_of_the_sample_frames(stored, store):
    samples = load_chunk_samples(stored, features=[WRIST, "observation.state", "action"], image_size=32, chunk=2,
                                 episodes=[1, 2], cache_root=store.layout.cache, cache_id=stored.version.id)
    every = samples.median_images(count=1000, seed=0)[WRIST]
    frames = np.asarray(samples.images[WRIST][samples.frames.numpy()], dtype=np.float64)
    assert every.shape == (3, 32, 32) and every.dtype == torch.float32
    assert np.allclose(every.numpy(), np.median(frames, axis=0) / 255.0, atol=1e-6)
    assert torch.equal(samples.median_images(count=5, seed=3)[WRIST], samples.median_images(count=5, seed=3)[WRIST])
    assert not torch.equal(samples.median_images(count=5, seed=3)[WRIST], every)


def _age(path, seconds_ago):
    import os
    import time

    os.utime(path, (time.time() - seconds_ago,) * 2)


def test_a_limit_removes_the_least_recently_used_frames_of_other_versions(stored, store):
    frames_root = store.layout.cache / "frames"

    def cache(cache_id, key=WRIST, limit=None):
        return cached_frames(stored, key, size=16, cache_root=store.layout.cache, cache_id=cache_id, limit=limit)

    first, second = cache("first"), cache("second")
    one = (frames_root / "first" / f"{WRIST}-16.npy").stat().st_size
    _age(frames_root / "first" / f"{WRIST}-16.npy", 200)
    _age(frames_root / "second" / f"{WRIST}-16.npy", 100)
    cache("first")  # used again: now the more recent of the two
    mapped = cache("third", limit=2 * one)
    assert sorted(p.name for p in frames_root.iterdir()) == ["first", "third"]  # "second"'s folder went with it
    assert np.array_equal(np.asarray(second), np.asarray(mapped))  # a mapping of a removed file still reads
    cache("third", key="observation.images.left", limit=one)  # this version alone takes twice the limit
    assert sorted(p.name for p in (frames_root / "third").iterdir()) == ["observation.images.left-16.npy",
                                                                         f"{WRIST}-16.npy"]
    assert not (frames_root / "first").exists()
    assert np.array_equal(np.asarray(cache("first")), np.asarray(first))  # decoded again where it was removed


def test_without_a_limit_nothing_is_removed(stored, store):
    for cache_id in ("a", "b", "c"):
        cached_frames(stored, WRIST, size=16, cache_root=store.layout.cache, cache_id=cache_id)
    assert len(list((store.layout.cache / "frames").glob("*/*.npy"))) == 3


def test_the_workspace_frame_limit_reaches_the_store(cli, workspace):
    import json

    import flywheel

    (workspace / "flywheel.toml").write_text('[cache]\nframes_limit = "1.5 GB"\n')
    assert json.loads(cli("config", "--json")[1])["settings"]["cache.frames_limit"]["value"] == "1.5 GB"
    with flywheel.open_store() as opened:
        assert opened.frame_cache_limit == 1_500_000_000
