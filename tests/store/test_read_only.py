"""A store on a read-only mount (a shared export, a container volume mounted :ro): read, never written."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap

import pytest

from flywheel.store.add import add_dataset
from flywheel.store.store import Store
from flywheel.store.verify import verify


def _read_only_mounts_available(folder) -> bool:
    """Whether this process can bind-mount `folder` read-only in a private mount namespace (root's unshare)."""
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "--mount", "sh", "-c", f"mount --bind '{folder}' '{folder}' && "
                            f"mount -o remount,bind,ro '{folder}'"], capture_output=True)
    return probe.returncode == 0


DRIVER = textwrap.dedent('''
    import json, os, subprocess, sys
    from flywheel.store.store import Store
    from flywheel.config import user_cache_dir
    commands = json.loads(sys.argv[1])
    results = [subprocess.run([sys.executable, "-m", "flywheel", *c], capture_output=True, text=True)
               for c in commands]
    with Store.open(sys.argv[2]) as store:
        opened = [store.read_only, str(store.cache) == str(user_cache_dir())]
    print(json.dumps({"runs": [[r.returncode, r.stdout, r.stderr] for r in results], "opened": opened}))
''')


def test_a_store_on_a_read_only_mount_is_read_and_every_write_refused(workspace, sample_source, tmp_path):
    store_root = workspace / "datasets"
    with Store.open(store_root) as store:
        add_dataset(store, "D_a", sample_source)
    if not _read_only_mounts_available(store_root):
        pytest.skip("mounting the store read-only needs a private mount namespace (`unshare --mount`, as root)")
    exported, cache = tmp_path / "exported", tmp_path / "cache"
    reads = [["datasets", "list", "--json"], ["episodes", "D_a", "--json"], ["datasets", "verify"],
             ["datasets", "export", "D_a", str(exported)], ["diff", "D_a", "D_a", "--json"], ["datasets", "gc", "--dry-run"],
             ["train", "hand-vla", "--data", "D_a", "--into", "pi", "--steps", "1", "--batch-size", "2", "-q"]]
    writes = [["merge", "D_a", "D_a", "--into", "D_x"], ["datasets", "gc"], ["datasets", "tag", "D_a", "good"],
              ["datasets", "rm", "D_a"], ["datasets", "add", "D_b", str(sample_source)],
              ["collect", "--mode", "force-control", "--episodes", "1", "--into", "D_rig", "--renderer", "tiny",
               "--resolution", "32"]]
    # policies and the frame cache are written elsewhere, as they would be beside a read-only store
    policies = tmp_path / "policies"
    (workspace / "flywheel.toml").write_text((workspace / "flywheel.toml").read_text().replace(
        'path = "policies"', f'path = "{policies}"'))
    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    inside = subprocess.run(
        ["unshare", "--mount", "sh", "-c", f"mount --bind '{store_root}' '{store_root}' && mount -o remount,bind,ro "
         f"'{store_root}' && exec \"$0\" \"$@\"", sys.executable, str(script), json.dumps(reads + writes),
         str(store_root)], capture_output=True, text=True, cwd=workspace,
        env={**os.environ, "FLYWHEEL_CACHE_DIR": str(cache)}, timeout=600)
    assert inside.returncode == 0, inside.stderr
    answer = json.loads(inside.stdout)
    runs = answer["runs"]
    for command, (code, _, err) in zip(reads, runs):
        assert code == 0, (command, err)  # each failed opening the store ('.flywheel/lock: Read-only file system')
    assert [v["name"] for v in json.loads(runs[0][1])] == ["D_a"] and (exported / "meta" / "info.json").is_file()
    assert any((cache / "frames").rglob("*.npy"))  # decoded frames cached per user, not in the store
    assert (policies / "pi" / "v1" / "card.json").is_file()
    for command, (code, _, err) in zip(writes, runs[len(reads):]):
        assert code == 6 and err == (f"flywheel: error: {store_root}: the store is read-only here (a read-only mount, "
                                     "or no write permission); it can be read, and written where it is writable, or "
                                     "give --store a writable one\n"), (command, err)
    assert answer["opened"] == [True, True]
    with Store.open(store_root) as store:  # writable again outside the namespace, and as it was
        assert [str(v.key) for v in store.catalog.versions()] == ["D_a@v1"] and verify(store, []).ok
