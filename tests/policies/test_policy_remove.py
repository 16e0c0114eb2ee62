"""Removing trained policy versions: refused while something names them, numbers never reused."""

import json
import os
import re
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flywheel.errors import ConflictError, NotFoundError
from flywheel.iteration import IterationPlan, IterationState
from flywheel.lineage import lineage
from flywheel.policies.registry import PolicyRegistry
from flywheel.policies.remove import TRASH, policy_uses, remove_policy
from flywheel.policies.transfer import transfer_policies
from flywheel.rig.journal import SessionJournal
from flywheel.store.records import Lineage
from flywheel.store.remove import remove_version
from flywheel.store.store import Store
from flywheel.store.transfer import transfer


@pytest.fixture
def used(trained, rig_session, tmp_path, version_like):
    """A store and a private copy of `trained`'s policies, where D_corr was collected with pi_uni@v1 and an
    unfinished iterate turn from hand@v1 has collected D_hand_corr."""
    shutil.copytree(trained[0], tmp_path / "policies")
    registry = PolicyRegistry(tmp_path / "policies")
    with Store.open(tmp_path / "datasets") as store:
        transfer(rig_session[0], store, [str(rig_session[1].commit.version.key)])
        uni = store.resolve("D_uni")
        version_like(store, "D_corr", like=uni, operation="collect",
                     params={"mode": "corrective", "policy": "pi_uni@v1", "copilot": "force"})
        plan = IterationPlan(policy="hand@v1", recipe="lstm", training_data="D_uni@v1", training_data_id=uni.id,
                             corrections="D_hand_corr", union="D_hand", episodes=2, collect_seed=50000,
                             takeover_after=20.0, benchmark="pick-place-seen", steps=2, batch_size=2, seed=0,
                             learning_rate=None)
        (registry.root / ".iterations" / "hand").mkdir(parents=True)
        turn = IterationState(registry.root / ".iterations" / "hand" / "from-v1.json", plan)
        corrections = version_like(store, "D_hand_corr", like=uni, operation="collect",
                                   params={"mode": "corrective", "policy": "hand@v1"})
        turn.record("collect", {"version": str(corrections.key), "id": corrections.id})
        yield store, registry, turn


def test_removal_is_refused_while_named_and_forced_removal_retires_the_number(used):
    store, registry, turn = used
    with pytest.raises(ConflictError, match=r"pi_uni@v1 is still named: D_corr@v1 was collected with it; --force"):
        remove_policy(store, registry, "pi_uni@v1")
    with pytest.raises(ConflictError, match=r"hand@v1 is still named: D_hand_corr@v1 was collected with it "
                                            r"\(and 1 more\)"):
        remove_policy(store, registry, "hand")
    (collected, turn_use) = policy_uses(store, registry, registry.resolve("hand"))
    assert re.fullmatch(r"the unfinished turn .*from-v1.json uses it \(finish it: flywheel iterate hand@v1\)", turn_use)
    assert [v.label for v in registry.versions()] == ["hand@v1", "pi_uni@v1"]  # refusals change nothing

    (registry.root / TRASH / "cut-short").mkdir(parents=True)  # what a removal killed mid-way leaves
    removed = remove_policy(store, registry, "pi_uni@v1", force=True)
    assert removed.label == "pi_uni@v1" and not removed.path.exists()
    assert [v.label for v in registry.versions()] == ["hand@v1"] and not any((registry.root / TRASH).iterdir())
    with pytest.raises(NotFoundError, match=r"no version of pi_uni is left in .* \(every one was removed\)"):
        registry.resolve("pi_uni")
    with pytest.raises(NotFoundError, match=r"hand has no version v2 \(latest is v1\)"):
        registry.resolve("hand@v2")
    assert lineage(store, registry, "D_corr").links[-1].note.startswith("not in ")  # named, marked missing

    staged = registry.staging()
    shutil.copytree(registry.resolve("hand@v1").path, staged, dirs_exist_ok=True)
    again = registry.register("pi_uni", staged, registry.resolve("hand@v1").card)
    assert again.label == "pi_uni@v2" and list(registry.retired("pi_uni")) == [1]  # v1 named other weights
    preview = transfer_policies(registry, PolicyRegistry(registry.root.parent / "empty"), ["pi_uni"], dry_run=True)
    assert preview.copied == ["pi_uni@v2"]

    turn.record("merge", {})
    for stage in ("train", "evaluate", "report"):
        turn.record(stage, {"policy": "hand@v2"} if stage == "train" else {})
    assert policy_uses(store, registry, registry.resolve("hand@v1")) == [collected]  # a finished turn holds nothing


def test_a_policy_a_collection_session_acts_with_is_kept_while_it_runs_and_after_it_was_cut_short(used):
    store, registry, _ = used
    copilot = Lineage(operation="collect", params={"mode": "shared-autonomy", "copilot": "vla:pi_uni@v1"})
    rule = Lineage(operation="collect", params={"mode": "shared-autonomy", "copilot": "force"})
    journal = SessionJournal.start(store, "s-copilot", into="D_more", lineage=copilot)
    SessionJournal.start(store, "s-rule", into="D_rule", lineage=rule).close()
    kept = SessionJournal.start(store, "s-rule-running", into="D_rule", lineage=rule)
    running = policy_uses(store, registry, registry.resolve("pi_uni@v1"))
    assert running[1:] == [f"the running collection into D_more ({journal.path}) acts with it"]
    os.close(journal.lock_fd)  # the session's process is gone; its journal stays for the next collect
    assert policy_uses(store, registry, registry.resolve("pi_uni@v1"))[1:] == [
        f"the interrupted collection into D_more ({journal.path}) acts with it (`flywheel datasets recover` registers it)"]
    assert "D_more" not in " ".join(policy_uses(store, registry, registry.resolve("hand@v1")))
    remove_version(store, "D_corr@v1", policies=registry)  # the session is now all that names pi_uni@v1
    with pytest.raises(ConflictError, match=r"pi_uni@v1 is still named: the interrupted collection into D_more"):
        remove_policy(store, registry, "pi_uni@v1")
    kept.close()


def test_a_policy_under_evaluation_is_kept_while_the_evaluation_runs(used):
    from flywheel.rig.evaluate import RUNNING, running_evaluation

    store, registry, _ = used
    remove_version(store, "D_corr@v1", policies=registry)  # an evaluation is then all that could name pi_uni@v1
    with running_evaluation(registry.root, "pi_uni@v1"):  # what `flywheel eval` holds while its trials run
        assert policy_uses(store, registry, registry.resolve("pi_uni@v1")) == [
            "1 running evaluation(s) (`flywheel eval`) drive it"]
        assert policy_uses(store, registry, registry.resolve("hand@v1"))[-1].startswith("the unfinished turn")
        with pytest.raises(ConflictError, match=r"pi_uni@v1 is still named: 1 running evaluation\(s\)"):
            remove_policy(store, registry, "pi_uni@v1")  # was removed from under the running evaluation
    (registry.root / RUNNING / "pi_uni@v1#dead").touch()  # the mark of an evaluation whose process died
    assert policy_uses(store, registry, registry.resolve("pi_uni@v1")) == []
    assert list((registry.root / RUNNING).iterdir()) == []
    assert remove_policy(store, registry, "pi_uni@v1").label == "pi_uni@v1"


def test_policies_rm_command(used, cli, monkeypatch):
    store, registry, _ = used
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(registry.root))
    code, _, err = cli("--store", str(store.root), "policies", "rm", "pi_uni@v1")
    assert code == 6 and err.count("\n") == 1 and "D_corr@v1 was collected with it" in err
    code, _, err = cli("--store", str(store.root), "policies", "rm", "pi_uni@v7")
    assert code == 4 and "pi_uni has no version v7" in err
    code, out, _ = cli("--store", str(store.root), "policies", "rm", "pi_uni@v1", "--force", "--json")
    assert code == 0 and json.loads(out)["removed"] == "pi_uni@v1"
    code, out, _ = cli("--store", str(store.root), "policies", "list", "--json")
    listed = json.loads(out)
    assert code == 0 and [entry["name"] for entry in listed] == ["hand"]
    hand = registry.resolve("hand")
    assert listed[0]["bytes"] == hand.bytes > (hand.path / "model.safetensors").stat().st_size


def test_a_policys_training_data_is_removed_only_when_forced(used, cli, monkeypatch):
    store, registry, _ = used
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(registry.root))
    with pytest.raises(ConflictError, match=r"D_uni@v1 is still needed: hand@v1 was trained on it \(and 2 more\); "
                                            r"--force"):
        remove_version(store, "D_uni@v1", policies=registry)
    with pytest.raises(ConflictError, match=r"D_hand_corr@v1 is still needed: the unfinished turn .*from-v1.json "
                                            r"uses it \(finish it: flywheel iterate hand@v1\)"):
        remove_version(store, "D_hand_corr@v1", policies=registry)
    assert store.resolve("D_uni@v1") and store.resolve("D_hand_corr@v1")
    code, _, err = cli("--store", str(store.root), "datasets", "rm", "D_uni@v1")
    assert code == 6 and err.count("\n") == 1 and "hand@v1 was trained on it" in err
    code, out, _ = cli("--store", str(store.root), "datasets", "rm", "D_uni@v1", "--force", "--json")
    assert code == 0 and json.loads(out)["removed"] == "D_uni@v1"
    trained_on = lineage(store, registry, "pi_uni@v1", policy=True).links
    assert [(node.label, node.note.startswith("not in ")) for node in trained_on] == [("D_uni@v1", True)]


@settings(max_examples=25, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(steps=st.lists(st.one_of(st.just("train"), st.integers(min_value=0, max_value=5)), max_size=12))
def test_numbers_only_grow_whatever_is_trained_and_removed(steps, tmp_path_factory):
    """Any sequence of registrations and removals (an integer removes the version at that position, if any)."""
    root = tmp_path_factory.mktemp("numbers")
    registry = PolicyRegistry(root / "policies")
    used = []
    with Store.open(root / "datasets") as store:
        for step in steps:
            present = registry.versions("p")
            if step == "train":
                staged = registry.staging()
                (staged / "model.safetensors").write_bytes(b"weights")
                made = registry.register("p", staged, {"recipe": "lstm", "steps": 1, "datasets": []})
                assert all(made.seq > earlier for earlier in used)
                used.append(made.seq)
            elif step < len(present):
                remove_policy(store, registry, present[step].label)
            left = [v.seq for v in registry.versions("p")]
            assert left == sorted(set(used) - set(registry.retired("p")))
            if left:  # `p~N` is the version N before the newest among those left, as `policies list` shows them
                assert [registry.resolve(f"p~{back}").seq for back in range(len(left))] == left[::-1]
                with pytest.raises(NotFoundError, match=rf"p~{len(left)}: p has {len(left) - 1} versions? before"):
                    registry.resolve(f"p~{len(left)}")


def _tiny_policy(registry: PolicyRegistry, name: str, weights: bytes) -> str:
    staged = registry.staging()
    (staged / "model.safetensors").write_bytes(weights)
    return registry.register(name, staged, {"recipe": "lstm", "steps": 1, "datasets": []}).label


def test_a_removed_number_takes_back_its_own_files_from_another_folder_and_no_others(tmp_path):
    here, team, other = (PolicyRegistry(tmp_path / folder) for folder in ("here", "team", "other"))
    _tiny_policy(here, "p", b"ours")
    _tiny_policy(here, "p", b"later")
    transfer_policies(here, team, ["p@v1"])
    _tiny_policy(other, "p", b"theirs")  # another folder's p@v1: other weights under the same number
    with Store.open(tmp_path / "datasets") as store:
        remove_policy(store, here, "p@v1")
        with pytest.raises(NotFoundError, match=r"p has no version v1 \(it was removed\)"):
            here.resolve("p@v1")
        for dry_run in (True, False):
            with pytest.raises(ConflictError, match=r"p@v1 in .*here was removed there and held other files: .*"
                                                    r"--renumber"):
                transfer_policies(other, here, ["p@v1"], dry_run=dry_run)
        assert transfer_policies(team, here, ["p@v1"]).copied == ["p@v1"]  # its own files return to the number
        assert (here.resolve("p@v1").path / "model.safetensors").read_bytes() == b"ours"
        assert transfer_policies(team, here, ["p@v1"]).present == ["p@v1"]
        assert transfer_policies(other, here, ["p@v1"], renumber=True).renumbered == {"p@v1": "p@v3"}

        remove_policy(store, here, "p@v1")
        (here.root / "p" / ".retired").write_text("1\n", encoding="utf-8")  # as removals recorded it before
        with pytest.raises(ConflictError, match=r"p@v1 in .*here was removed there \(its files were not recorded\)"):
            transfer_policies(team, here, ["p@v1"])
        assert [v.label for v in here.versions("p")] == ["p@v2", "p@v3"] and _tiny_policy(here, "p", b"new") == "p@v4"
        for label in ("p@v2", "p@v3", "p@v4"):
            remove_policy(store, here, label)
        with pytest.raises(NotFoundError, match=r"no version of p is left in .*here \(every one was removed\)"):
            here.resolve("p")


def test_an_evaluation_from_a_read_only_policies_folder_runs_unmarked(tmp_path, monkeypatch):
    import flywheel.locks
    from flywheel.rig.evaluate import running_evaluation, running_evaluations

    def read_only(path, **_):  # what a read-only mount answers (permission bits do not stop root, who runs CI)
        raise PermissionError(13, "Read-only file system", str(path))

    monkeypatch.setattr(flywheel.locks, "held_exclusively", read_only)
    ran = []
    with running_evaluation(tmp_path / "shared", "pi_uni@v1"):  # the evaluation goes on, unmarked
        ran.append(running_evaluations(tmp_path / "shared", "pi_uni@v1"))
    assert ran == [0]


def test_a_damaged_version_removed_can_take_back_its_intact_files(tmp_path):
    from flywheel.policies.registry import manifest, registered_files

    here, team = PolicyRegistry(tmp_path / "here"), PolicyRegistry(tmp_path / "team")
    staged = here.staging()
    (staged / "model.safetensors").write_bytes(b"ours")
    (staged / "z.json").write_text("{}")
    (staged / "a").mkdir()
    (staged / "a" / "b.json").write_text("{}")  # walk order: a folder's files, then its folders
    version = here.register("p", staged, {"recipe": "lstm"})
    assert registered_files(version) == manifest(version.path)
    transfer_policies(here, team, ["p@v1"])
    os.chmod(weights := version.path / "model.safetensors", 0o644)
    weights.write_bytes(b"damaged")
    assert registered_files(version) != manifest(version.path)
    with Store.open(tmp_path / "datasets") as store:
        remove_policy(store, here, "p@v1")
    assert transfer_policies(team, here, ["p@v1"]).copied == ["p@v1"]  # what was registered, not the damage
    assert (here.resolve("p@v1").path / "model.safetensors").read_bytes() == b"ours"
