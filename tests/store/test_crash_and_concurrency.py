"""kill -9 at any moment of `add` leaves a consistent store; concurrent writers all succeed."""

import json
import random
import signal
import subprocess
import sys
import time

import pytest

from flywheel.store.add import add_dataset
from flywheel.store.staging import CRASH_ENV
from flywheel.store.store import Store
from flywheel.store.verify import verify


def _store_is_consistent(root):
    """Reopen as a new process would: only complete versions listed, verify passes; the next write cleans up."""
    with Store.open(root) as store:
        versions = store.catalog.versions()
        for version in versions:
            assert store.path(version).is_dir()
        assert verify(store).ok
        return store, [str(v.key) for v in versions]


@pytest.mark.parametrize("point", ["ingest", "after-rename", "after-commit"])
def test_kill_at_each_step_of_add_leaves_a_store_that_verifies(tmp_path, workspace, sample_source, other_source,
                                                              flywheel_process, point):
    assert flywheel_process("datasets", "add", "D_uni", str(sample_source), cwd=workspace).returncode == 0
    killed = flywheel_process("datasets", "add", "D_uni", str(other_source), cwd=workspace, env={CRASH_ENV: point})
    assert killed.returncode == -signal.SIGKILL
    store, listed = _store_is_consistent(workspace / "datasets")
    expected = ["D_uni@v1", "D_uni@v2"] if point == "after-commit" else ["D_uni@v1"]
    assert listed == expected
    if point == "after-rename":
        assert (workspace / "datasets" / "D_uni" / "v2").exists()  # the uncatalogued leftover, invisible
    # the next writer cleans what the killed one left and still numbers correctly
    again = flywheel_process("datasets", "add", "D_uni", str(other_source), "--json", cwd=workspace)
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["version"] == "v2"
    with Store.open(workspace / "datasets") as reopened:
        assert list(reopened.layout.staging.iterdir()) == []
        assert verify(reopened).ok


def test_kill_at_random_moments_of_add(tmp_path, workspace, sample_source, variant):
    big = variant(sample_source, tmp_path / "big", "big", extra_bytes=64 * 2**20)
    rng = random.Random(1234)
    for attempt in range(6):
        child = subprocess.Popen([sys.executable, "-m", "flywheel", "--quiet", "datasets", "add", "D_big", str(big)],
                                 cwd=workspace, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.1, 4.0))
        child.send_signal(signal.SIGKILL)
        child.wait()
        _, listed = _store_is_consistent(workspace / "datasets")
        assert listed in ([], ["D_big@v1"]), listed


def test_concurrent_writers_all_succeed_with_distinct_numbers(tmp_path, workspace, sample_source, variant):
    sources = [variant(sample_source, tmp_path / f"s{i}", f"writer {i}") for i in range(4)]
    writers = [
        subprocess.Popen([sys.executable, "-m", "flywheel", "--quiet", "datasets", "add", "D_uni", str(src), "--json"],
                         cwd=workspace, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for src in sources
    ]
    results = [w.communicate(timeout=300) for w in writers]
    assert [w.returncode for w in writers] == [0, 0, 0, 0], [err for _, err in results]
    seqs = sorted(json.loads(out)["seq"] for out, _ in results)
    assert seqs == [1, 2, 3, 4]
    store, listed = _store_is_consistent(workspace / "datasets")
    assert len(listed) == 4


def test_writers_in_one_process_share_the_store_safely(store, sample_source, other_source):
    first = add_dataset(store, "D_a", sample_source).version
    with Store.open(store.root) as second_connection:
        second = add_dataset(second_connection, "D_a", other_source).version
    assert (first.seq, second.seq) == (1, 2)


@pytest.mark.parametrize("point", ["after-rename", "after-commit"])
def test_kill_during_a_merge_leaves_a_store_that_verifies(workspace, sample_source, other_source, flywheel_process,
                                                          point):
    for name, source in (("D_a", sample_source), ("D_b", other_source)):
        assert flywheel_process("datasets", "add", name, str(source), cwd=workspace).returncode == 0
    killed = flywheel_process("merge", "D_a", "D_b", "--into", "D_ab", cwd=workspace, env={CRASH_ENV: point})
    assert killed.returncode == -signal.SIGKILL
    _, listed = _store_is_consistent(workspace / "datasets")
    assert ("D_ab@v1" in listed) == (point == "after-commit")
    again = flywheel_process("merge", "D_a", "D_b", "--into", "D_ab", "--json", cwd=workspace)
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["version"] == "v1"
