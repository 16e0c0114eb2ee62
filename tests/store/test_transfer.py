"""Pushing and pulling versions, with their history, between two stores."""

import json
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flywheel.errors import ConflictError, IntegrityError, NotFoundError, UsageError
from flywheel.store.add import add_dataset
from flywheel.store.store import Store
from flywheel.store.transfer import ancestry_order, open_remote, transfer
from flywheel.store.verify import verify


@pytest.fixture
def merged_store(algebra_store):
    """The algebra store plus D_ab = D_a ∪ D_b: a version with two parents."""
    from flywheel.algebra.merge import merge_versions

    merge_versions(algebra_store, ["D_a", "D_b"], into="D_ab")
    return algebra_store


@pytest.fixture
def remote(tmp_path):
    with open_remote(tmp_path / "remote", create=True) as opened:
        yield opened


def _snapshot(store):
    """What the catalog says about every version, as comparable values."""
    return {str(v.key): (v.id, v.lineage, [str(p.key) for p in v.parents], store.catalog.episodes(v.key))
            for v in store.catalog.versions()}


def test_push_carries_the_version_and_its_history(merged_store, remote):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    report = transfer(merged_store, remote, ["D_ab"])
    assert [str(key) for key in report.copied] == ["D_a@v1", "D_b@v1", "D_ab@v1"]
    assert report.present == [] and report.renumbered == {}
    assert report.bytes_linked > 0  # the merge shares its parents' video bodies: each body crosses once
    assert report.bytes_copied + report.bytes_linked == sum(v.bytes for v in merged_store.catalog.versions())
    assert _snapshot(remote) == _snapshot(merged_store)  # ids, lineage (user, time), parents, episode records
    assert verify(remote).ok
    here = merged_store.resolve("D_ab")
    there = LeRobotDataset("local/D_ab", root=remote.path(remote.resolve("D_ab@v1")), video_backend="pyav")
    assert there.num_episodes == here.summary.episodes and there.num_frames == here.summary.frames


def test_name_patterns_are_matched_against_the_sending_stores_names(merged_store, remote, tmp_path):
    report = transfer(merged_store, remote, ["D_a*"])  # D_a and D_ab; D_ab brings D_b, its parent
    assert [str(key) for key in report.copied] == ["D_a@v1", "D_b@v1", "D_ab@v1"]
    with Store.open(tmp_path / "back") as back:
        pulled = transfer(remote, back, ["D_?"])
        assert [str(key) for key in pulled.copied] == ["D_a@v1", "D_b@v1"]
        with pytest.raises(UsageError, match=r"'E\*' matches no dataset name; the store has D_a, D_ab, D_b"):
            transfer(remote, back, ["E*"])
    assert verify(remote, ["D_a*"]).versions == ["D_a@v1", "D_ab@v1"]


def test_a_dry_run_reports_what_the_transfer_then_does_and_writes_nothing(merged_store, remote):
    preview = transfer(merged_store, remote, ["D_ab"], dry_run=True)
    assert remote.catalog.versions() == [] and not any(remote.layout.objects.iterdir())
    done = transfer(merged_store, remote, ["D_ab"])
    assert (preview.copied, preview.bytes_copied, preview.bytes_linked) == (done.copied, done.bytes_copied,
                                                                            done.bytes_linked)
    again = transfer(merged_store, remote, ["D_ab"], dry_run=True)
    assert again.copied == [] and len(again.present) == 3


def test_a_second_transfer_copies_nothing_and_pulling_back_gives_the_same_ids(merged_store, remote, tmp_path):
    transfer(merged_store, remote, ["D_ab"])
    again = transfer(merged_store, remote, ["D_ab", "D_a"])
    assert again.copied == [] and [str(key) for key in again.present] == ["D_a@v1", "D_b@v1", "D_ab@v1"]
    assert again.bytes_copied == 0
    with Store.open(tmp_path / "laptop") as laptop:
        transfer(remote, laptop, ["D_ab@v1"])
        assert _snapshot(laptop) == _snapshot(merged_store)


def test_a_diverged_history_is_refused_before_anything_is_copied(merged_store, remote, other_source):
    add_dataset(remote, "D_a", other_source)  # D_a@v1 there is other content
    before = _snapshot(remote)
    objects_before = sorted(remote.layout.objects.rglob("*"))
    with pytest.raises(ConflictError, match=r"D_a@v1 in .* is other content .*--renumber"):
        transfer(merged_store, remote, ["D_ab"])
    assert _snapshot(remote) == before
    assert sorted(remote.layout.objects.rglob("*")) == objects_before
    assert not any(remote.layout.staging.iterdir())

    preview = transfer(merged_store, remote, ["D_ab"], renumber=True, dry_run=True)
    assert _snapshot(remote) == before
    report = transfer(merged_store, remote, ["D_ab"], renumber=True)
    assert {str(k): str(v) for k, v in report.renumbered.items()} == {"D_a@v1": "D_a@v2"} == \
        {str(k): str(v) for k, v in preview.renumbered.items()}
    assert remote.resolve("D_a@v2").id == merged_store.resolve("D_a@v1").id
    assert [str(p.key) for p in remote.resolve("D_ab").parents] == ["D_a@v2", "D_b@v1"]
    assert verify(remote).ok


def test_a_number_removed_there_still_names_its_content(merged_store, remote, sample_source, other_source):
    from flywheel.store.remove import remove_version

    transfer(merged_store, remote, ["D_a"])
    remove_version(remote, "D_a@v1")
    assert [str(k) for k in transfer(merged_store, remote, ["D_a"]).copied] == ["D_a@v1"]  # the same content returns
    add_dataset(remote, "D_c", other_source)
    remove_version(remote, "D_c@v1")
    add_dataset(merged_store, "D_c", sample_source)  # D_c@v1 here is other content than the one removed there
    with pytest.raises(ConflictError, match=r"D_c@v1 in .* was \(removed since\) other content .*--renumber"):
        transfer(merged_store, remote, ["D_c"])
    preview = transfer(merged_store, remote, ["D_c"], renumber=True, dry_run=True)
    report = transfer(merged_store, remote, ["D_c"], renumber=True)
    assert {str(k): str(v) for k, v in report.renumbered.items()} == {"D_c@v1": "D_c@v2"} == \
        {str(k): str(v) for k, v in preview.renumbered.items()}
    assert verify(remote).ok


def test_a_damaged_body_is_not_carried(algebra_store, remote):
    version = algebra_store.resolve("D_a")
    entry = next(e for e in algebra_store.catalog.files(version.key) if e.path.startswith("data/"))
    damaged = algebra_store.path(version) / entry.path
    os.chmod(damaged, 0o644)
    with open(damaged, "r+b") as stream:  # same size, one byte flipped
        stream.seek(entry.size // 2)
        byte = stream.read(1)
        stream.seek(entry.size // 2)
        stream.write(bytes([byte[0] ^ 0xFF]))
    with pytest.raises(IntegrityError, match=r"data/.*content changed since it was stored"):
        transfer(algebra_store, remote, ["D_a"])
    assert remote.catalog.versions() == []
    assert not remote.layout.object_path(entry.sha256).exists()
    assert transfer(algebra_store, remote, ["D_b"]).copied  # the undamaged one still goes
    damaged.unlink()
    with pytest.raises(IntegrityError, match=r"data/.*missing from the store; run `flywheel datasets verify D_a@v1`"):
        transfer(algebra_store, remote, ["D_a"])
    assert [str(v.key) for v in remote.catalog.versions()] == ["D_b@v1"]


def test_what_is_not_a_store_is_refused(algebra_store, tmp_path):
    crowded = tmp_path / "crowded"
    crowded.mkdir()
    (crowded / "notes.txt").write_text("not a store")
    with pytest.raises(UsageError, match="not a Flywheel store and not empty"):
        open_remote(crowded, create=True)
    with pytest.raises(NotFoundError, match="no Flywheel store there"):
        open_remote(tmp_path / "missing", create=False)
    assert not (tmp_path / "missing").exists()
    with pytest.raises(UsageError, match="both ends"):
        transfer(algebra_store, algebra_store, ["D_a"])
    with open_remote(tmp_path / "fresh", create=True) as fresh, pytest.raises(NotFoundError, match="D_zz"):
        transfer(algebra_store, fresh, ["D_zz"])


@st.composite
def histories(draw):
    """A random version graph: node i's parents are some of the nodes before it; some nodes are asked for."""
    size = draw(st.integers(1, 12))
    parents = {i: draw(st.lists(st.integers(0, i - 1), unique=True, max_size=3)) if i else [] for i in range(size)}
    roots = draw(st.lists(st.integers(0, size - 1), min_size=1, max_size=4))
    return parents, roots


@given(histories())
def test_ancestry_order_puts_every_parent_first_once(history):
    parents, roots = history
    ordered = ancestry_order(roots, lambda node: parents[node])
    closure, pending = set(), list(roots)
    while pending:
        node = pending.pop()
        if node not in closure:
            closure.add(node)
            pending.extend(parents[node])
    assert len(ordered) == len(set(ordered)) and set(ordered) == closure
    position = {node: i for i, node in enumerate(ordered)}
    assert all(position[parent] < position[node] for node in ordered for parent in parents[node])


def test_push_and_pull_commands(cli, workspace, sample_source, tmp_path):
    shared = tmp_path / "shared"
    config = workspace / "flywheel.toml"
    config.write_text(config.read_text().replace('[remote]\npath = ""', f'[remote]\npath = "{shared}"'))
    assert cli("datasets", "add", "D_uni", str(sample_source), "--tag", "baseline")[0] == 0
    code, out, _ = cli("datasets", "push", "D_uni@baseline", "--json")
    assert code == 0
    pushed = json.loads(out)
    assert pushed["copied"] == ["D_uni@v1"] and pushed["store"] == str(shared) and pushed["bytes_copied"] > 0
    code, out, _ = cli("datasets", "push", "D_uni")
    assert code == 0 and "0 version(s) copied, 1 already there" in out
    code, out, _ = cli("datasets", "push", "D_uni", "--to", str(tmp_path / "new"), "--dry-run")
    assert code == 0 and "would copy D_uni@v1" in out and not (tmp_path / "new").exists()

    laptop = tmp_path / "laptop"
    code, out, _ = cli("--store", str(laptop), "datasets", "pull", "D_uni@v1", "--from", str(shared))
    assert code == 0 and "copied D_uni@v1" in out
    code, out, err = cli("--store", str(laptop), "datasets", "pull", "D_uni@v2", "--from", str(shared))
    assert code != 0 and err.count("\n") == 1 and "D_uni has no version v2" in err
    code, _, err = cli("datasets", "pull", "D_uni", "--from", str(tmp_path / "nowhere"))
    assert code != 0 and "no Flywheel store there" in err
    inner = workspace / "datasets" / "mirror"  # a store there would sit where a dataset named mirror goes
    code, _, err = cli("datasets", "push", "D_uni", "--to", str(inner))
    assert code != 0 and "lies inside" in err and "push to a store outside it" in err and not inner.exists()


def test_a_number_taken_while_the_version_was_built_is_refused(algebra_store, other_source):
    from flywheel.store.records import Lineage
    from flywheel.store.staging import commit, staging

    held = algebra_store.resolve("D_a")
    with staging(algebra_store) as area, pytest.raises(ConflictError, match="D_b@v1 already exists"):
        for entry in algebra_store.catalog.files(held.key):
            area.link(entry)
        commit(algebra_store, area, "D_b", summary=held.summary, episodes=algebra_store.catalog.episodes(held.key),
               lineage=Lineage("copy"), seq=1)
    assert [str(v.key) for v in algebra_store.catalog.versions()] == ["D_a@v1", "D_b@v1"]
    assert algebra_store.resolve("D_b").id != held.id


@pytest.mark.parametrize("point", ["ingest", "after-rename", "after-commit"])
def test_a_killed_push_leaves_whole_versions_and_a_rerun_finishes_it(merged_store, tmp_path, flywheel_process, point):
    from flywheel.store.staging import CRASH_ENV

    shared = tmp_path / "shared"
    push = ("--store", str(merged_store.root), "datasets", "push", "D_ab", "--to", str(shared))
    killed = flywheel_process(*push, env={CRASH_ENV: point})
    assert killed.returncode == -9
    with open_remote(shared, create=False) as remote:
        assert [str(v.key) for v in remote.catalog.versions()] == (["D_a@v1"] if point == "after-commit" else [])
        assert verify(remote).ok
    again = flywheel_process(*push, "--json")
    assert again.returncode == 0, again.stderr
    done = json.loads(again.stdout)
    assert done["copied"] == (["D_b@v1", "D_ab@v1"] if point == "after-commit" else ["D_a@v1", "D_b@v1", "D_ab@v1"])
    with open_remote(shared, create=False) as remote:
        assert _snapshot(remote) == _snapshot(merged_store) and verify(remote).ok
        assert not any(remote.layout.staging.iterdir())


def _commit_text(store, name, body, parents):
    """A small version of two text files (one body shared by every version), with the given parents."""
    from flywheel.store.records import DatasetSummary, Lineage
    from flywheel.store.staging import commit, staging

    with staging(store) as area:
        (area.path / "data.txt").write_text(body)
        (area.path / "shared.txt").write_text("the same bytes in every version")
        summary = DatasetSummary("v3.0", 30.0, 0, 0, {}, ())
        return commit(store, area, name, summary=summary, episodes=[], lineage=Lineage("derive", {"body": body}),
                      parents=parents).version


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(history=histories())
def test_any_history_arrives_whole_and_each_body_crosses_once(history, tmp_path_factory):
    parents, roots = history
    scratch = tmp_path_factory.mktemp("histories")
    with Store.open(scratch / "here") as source, Store.open(scratch / "there") as target:
        versions = {}
        for node in range(len(parents)):
            versions[node] = _commit_text(source, f"D_{node % 3}", f"node {node}", [versions[p] for p in parents[node]])
        report = transfer(source, target, [str(versions[root].key) for root in roots])
        closure = set(ancestry_order(roots, lambda node: parents[node]))
        carried = {str(versions[node].key) for node in closure}
        assert sorted(map(str, report.copied)) == sorted(carried) and report.present == []
        assert _snapshot(target) == {key: value for key, value in _snapshot(source).items() if key in carried}
        bodies = {e.sha256: e.size for node in closure for e in source.catalog.files(versions[node].key)}
        assert report.bytes_copied == sum(bodies.values()) and verify(target).ok


def test_tags_travel_when_asked_and_a_tag_on_other_content_is_refused(merged_store, remote, tmp_path, other_source):
    from flywheel.store.tag import tag_version

    tag_version(merged_store, "D_ab@v1", "release")
    tag_version(merged_store, "D_a@v1", "raw")
    transfer(merged_store, remote, ["D_ab"])
    assert all(not v.tags for v in remote.catalog.versions())  # tags stay unless asked for
    preview = transfer(merged_store, remote, ["D_ab"], tags=True, dry_run=True)
    assert [(str(k), t) for k, t in preview.tagged] == [("D_a@v1", "raw"), ("D_ab@v1", "release")]
    assert all(not v.tags for v in remote.catalog.versions())
    done = transfer(merged_store, remote, ["D_ab"], tags=True)
    assert done.tagged == preview.tagged and remote.resolve("D_ab@release").id == merged_store.resolve("D_ab").id
    assert transfer(merged_store, remote, ["D_ab"], tags=True).tagged == []

    with open_remote(tmp_path / "elsewhere", create=True) as elsewhere:
        add_dataset(elsewhere, "D_ab", other_source)
        tag_version(elsewhere, "D_ab@v1", "release")
        before = _snapshot(elsewhere)
        with pytest.raises(ConflictError, match=r"tag D_ab@release in .* names D_ab@v1 .* here D_ab@v1"):
            transfer(merged_store, elsewhere, ["D_ab"], renumber=True, tags=True)
        assert _snapshot(elsewhere) == before
