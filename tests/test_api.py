"""The Python API: a workspace's versions and policies, found as the command finds them."""

import subprocess
import sys
import types

import numpy as np
import pytest

import flywheel
from flywheel.api import usable_video_backend
from flywheel.algebra.episodes import set_metadata
from flywheel.errors import NotFoundError, WorkspaceError
from flywheel.store.add import add_dataset


def test_versions_load_as_lerobot_datasets_from_the_workspace(workspace, sample_source, other_source, cli):
    assert cli("datasets", "add", "D_uni", str(sample_source), "--quiet")[0] == 0
    assert cli("datasets", "add", "D_uni", str(other_source), "--quiet")[0] == 0
    assert flywheel.dataset_path("D_uni~1") == workspace / "datasets" / "D_uni" / "v1"
    dataset = flywheel.lerobot_dataset("D_uni@v1", video_backend="pyav")
    assert (dataset.repo_id, dataset.num_episodes, dataset.num_frames) == ("local/D_uni", 2, 20)
    one = flywheel.lerobot_dataset("D_uni", episodes=[2], video_backend="pyav")  # LeRobot's own options pass on
    assert one.num_frames == 8 and int(one[0]["episode_index"]) == 2
    whole = flywheel.lerobot_dataset("D_uni", video_backend="pyav")
    np.testing.assert_array_equal(one[0]["observation.state"].numpy(), whole[16]["observation.state"].numpy())
    with pytest.raises(NotFoundError, match="D_uni~2: D_uni has 1 version before v2"):
        flywheel.dataset_path("D_uni~2")
    # without a backend named, one that decodes here (LeRobot's own default fails where torchcodec cannot load)
    default = flywheel.lerobot_dataset("D_uni")
    assert default.video_backend == usable_video_backend()
    np.testing.assert_array_equal(default[3]["observation.images.wrist"].numpy(),
                                  whole[3]["observation.images.wrist"].numpy())


def test_the_default_video_backend_is_torchcodec_only_where_it_loads(monkeypatch):
    usable_video_backend.cache_clear()
    try:
        monkeypatch.setitem(sys.modules, "torchcodec.decoders", None)  # importing it raises ImportError
        assert usable_video_backend() == "pyav"
        usable_video_backend.cache_clear()
        for name in ("torchcodec", "torchcodec.decoders"):  # a torchcodec whose library loads
            monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
        assert usable_video_backend() == "torchcodec"
    finally:
        usable_video_backend.cache_clear()


def test_episodes_across_the_store_and_a_store_named_without_a_workspace(store, sample_source, other_source,
                                                                         tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no flywheel.toml here or above
    monkeypatch.delenv("FLYWHEEL_WORKSPACE", raising=False)
    add_dataset(store, "D_a", sample_source)
    add_dataset(store, "D_b", other_source)
    set_metadata(store, "D_b", episodes=[1], values={"success": False})
    failed = flywheel.episodes("D_*", where="success == false", store=store.root)
    assert [(found.version, found.record.index) for found in failed] == [("D_b@v2", 1)]
    assert len(flywheel.episodes(["D_a", "D_b~1"], store=store.root)) == 5
    with flywheel.open_store(store=store.root) as opened:
        assert opened.resolve("D_b").summary.episodes == 3
    with pytest.raises(WorkspaceError, match="no flywheel.toml in"):
        flywheel.dataset_path("D_a")


def test_policies_resolve_by_reference(trained, tmp_path, monkeypatch):
    from flywheel.workspace import init_workspace

    root, _, _ = trained
    folder = init_workspace(tmp_path / "ws")
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(root))
    assert flywheel.policy_path("pi_uni", workspace=folder) == root / "pi_uni" / "v1"
    assert flywheel.open_policies(workspace=folder).resolve("pi_uni@v1").card["recipe"].startswith("uni")


def test_importing_flywheel_loads_nothing_heavy():
    code = "import sys, flywheel; flywheel.__version__; print(any(m in sys.modules for m in ('torch', 'lerobot', 'flywheel.api')))"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "False"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        flywheel.nope
