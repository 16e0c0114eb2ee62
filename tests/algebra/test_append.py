"""Registering written parts: a part inspected as it arrives (what a session does while its workers run)
commits to the same version as one inspected at registration."""

import shutil

from flywheel.algebra.append import WrittenPart, commit_episodes, inspected
from flywheel.lerobot_format import inspect_dataset
from flywheel.store.records import Lineage
from flywheel.store.staging import staging
from flywheel.store.store import Store


def _parts(sample_source, other_source, tmp_path):
    roots = [shutil.copytree(source, tmp_path / name) for source, name in ((sample_source, "a"), (other_source, "b"))]
    return [WrittenPart(root, [{"operator": f"op{i}", "episode": e} for e in range(len(inspect_dataset(root).episodes))],
                        f"part {i}") for i, root in enumerate(roots)]


def _commit(root, parts):
    with Store.open(root) as store, staging(store) as area:
        version = commit_episodes(store, area, parts, latest=None, into="D", lineage=Lineage(operation="collect")).version
        return version.id, [(e.content_hash, e.length, e.metadata) for e in store.catalog.episodes(version.key)]


def test_a_part_inspected_on_arrival_commits_as_at_registration(sample_source, other_source, tmp_path):
    parts = _parts(sample_source, other_source, tmp_path)
    early = [inspected(part) for part in parts]
    assert all(part.scan is not None for part in early)
    assert [e.content_hash for e in early[1].scan.episodes] == [e.content_hash for e in inspect_dataset(parts[1].root).episodes]
    assert _commit(tmp_path / "late", parts) == _commit(tmp_path / "early", early)


def test_a_part_that_does_not_inspect_is_left_for_registration_to_report(sample_source, tmp_path):
    root = shutil.copytree(sample_source, tmp_path / "broken")
    (root / "meta" / "info.json").unlink()
    part = WrittenPart(root, [], "broken part")
    assert inspected(part) is part
