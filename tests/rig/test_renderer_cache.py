"""`--renderer auto` times the renderers once per machine and remembers the choice across processes."""

from __future__ import annotations

import json

import pytest

from flywheel.config import CACHE_ENV
from flywheel.rig import renderer_cache, world as world_module
from flywheel.rig.cameras import CameraSetup
from flywheel.rig.embodiment import XHAND
from flywheel.rig.objects import load_object_set
from flywheel.rig.scenes import make_scene
from flywheel.rig.world import RigConfig, World, choose_renderer
from flywheel.samples import quiet_native_stderr

CONFIG = RigConfig(XHAND, cameras=CameraSetup(resolution=32, renderer="auto"))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(world_module, "_CHOSEN", {})  # as in a fresh process
    # EGL's driver threads would stay in this test process, and later tests fork rig workers from it
    monkeypatch.setattr(world_module, "load_egl", lambda client: False)
    return tmp_path / "cache" / renderer_cache.FILE_NAME


def _scene():
    return make_scene("random", load_object_set("seen"), 0)


def _no_probe(monkeypatch):
    def refuse(*_args, **_kwargs):
        raise AssertionError("the renderers were timed again")

    monkeypatch.setattr(world_module, "World", refuse)


def test_the_first_choice_is_timed_and_remembered_for_the_next_process(cache, monkeypatch):
    with quiet_native_stderr((1, 2)):
        chosen = choose_renderer(CONFIG, _scene())
    assert chosen == "tiny"  # the only one that loads here
    entries = json.loads(cache.read_text())
    assert list(entries.values()) == [chosen] and "xhand|floating=False|32px" in next(iter(entries))
    monkeypatch.setattr(world_module, "_CHOSEN", {})
    _no_probe(monkeypatch)
    assert choose_renderer(CONFIG, _scene()) == chosen


def test_other_cameras_are_timed_on_their_own(cache, monkeypatch):
    key = renderer_cache.choice_key(world_module._choice_key(CONFIG))
    renderer_cache.remember(key, "tiny")
    other = RigConfig(XHAND, cameras=CameraSetup(resolution=64, renderer="auto"))
    assert renderer_cache.recall(renderer_cache.choice_key(world_module._choice_key(other))) is None
    assert renderer_cache.recall(key) == "tiny"


def test_an_unreadable_cache_is_timed_again_and_rewritten(cache):
    cache.parent.mkdir(parents=True)
    cache.write_text("{not json")
    with quiet_native_stderr((1, 2)):
        chosen = choose_renderer(CONFIG, _scene())
    assert list(json.loads(cache.read_text()).values()) == [chosen]


def test_a_remembered_egl_that_no_longer_loads_falls_back_to_tiny_and_is_forgotten(cache, monkeypatch):
    key = renderer_cache.choice_key(world_module._choice_key(CONFIG))
    renderer_cache.remember(key, "egl")  # and then, say, the GPU driver went away: EGL no longer loads
    world = World(CONFIG)
    try:
        with quiet_native_stderr((1, 2)):
            world.reset(_scene())
            assert world.renderer.name == "tiny" and world.render()["left"].shape == (32, 32, 3)
    finally:
        world.close()
    assert renderer_cache.recall(key) is None


def test_a_named_renderer_is_never_looked_up(cache, monkeypatch):
    _no_probe(monkeypatch)
    tiny = RigConfig(XHAND, cameras=CameraSetup(resolution=32, renderer="tiny"))
    assert choose_renderer(tiny, _scene()) == "tiny" and not cache.exists()
