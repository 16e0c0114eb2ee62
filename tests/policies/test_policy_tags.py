"""Tags on policy versions: `pi_uni@deployed`, moved, removed, carried by push and pull."""

import json
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flywheel.errors import ConflictError, IntegrityError, NotFoundError, UsageError
from flywheel.policies.registry import PolicyRegistry
from flywheel.policies.remove import remove_policy
from flywheel.policies.tags import TAGS_FILE, tag_policy, untag_policy
from flywheel.policies.transfer import open_policies, transfer_policies
from flywheel.store.store import Store


def test_a_tag_names_a_version_and_moves(registered_policies, tmp_path):
    registry = registered_policies(tmp_path / "policies", 3)
    first = tag_policy(registry, "p@v1", "deployed")
    assert (first.version.label, first.version.tags, first.previous) == ("p@v1", ("deployed",), None)
    assert registry.resolve("p@deployed").label == "p@v1"
    moved = tag_policy(registry, "p", "deployed")
    assert moved.version.label == "p@v3" and moved.previous.label == "p@v1"
    assert tag_policy(registry, "p@v3", "deployed").previous is None  # already there: nothing moved
    assert registry.resolve("p@deployed~1").label == "p@v2"
    tag_policy(registry, "p@deployed~2", "first")
    assert [(v.label, v.tags) for v in registry.versions()] == [("p@v1", ("first",)), ("p@v2", ()),
                                                                 ("p@v3", ("deployed",))]
    assert untag_policy(registry, "p", "deployed") == 3
    with pytest.raises(NotFoundError, match=r"p has no version or tag 'deployed' \(its tags: first; latest is v3\)"):
        registry.resolve("p@deployed")
    with pytest.raises(NotFoundError, match=r"p has no tag 'deployed' \(its tags: first\)"):
        untag_policy(registry, "p", "deployed")


@pytest.mark.parametrize("tag, problem", [("v2", "reserved for version numbers"), ("latest", "always means the newest"),
                                          ("a b", "invalid tag"), ("", "empty tag")])
def test_a_tag_that_could_not_be_told_from_a_version_is_refused(registered_policies, tmp_path, tag, problem):
    registry = registered_policies(tmp_path / "policies", 2)
    with pytest.raises(UsageError, match=problem):
        tag_policy(registry, "p@v1", tag)
    assert not (registry.root / "p" / TAGS_FILE).exists()


def test_a_damaged_tags_file_is_named_in_one_line(registered_policies, tmp_path):
    registry = registered_policies(tmp_path / "policies", 1)
    tag_policy(registry, "p", "deployed")
    for text in ("{bad", '{"deployed": "v1"}', '["deployed"]', '{"deployed": true}'):
        (registry.root / "p" / TAGS_FILE).write_text(text)
        with pytest.raises(IntegrityError, match=r"p/.tags.json: damaged policy tags .*policies tag"):
            registry.resolve("p@deployed")
        with pytest.raises(IntegrityError, match="damaged policy tags"):
            tag_policy(registry, "p", "other")
    assert registry.resolve("p@v1").label == "p@v1"  # listing and numbers do not need the tags
    assert [v.tags for v in registry.versions()] == [()]


def test_a_tag_left_on_a_missing_folder_says_so(registered_policies, tmp_path):
    registry = registered_policies(tmp_path / "policies", 2)
    tag_policy(registry, "p@v1", "deployed")
    shutil.rmtree(registry.root / "p" / "v1")  # by hand, not through `policies rm`
    with pytest.raises(NotFoundError, match=r"p@deployed names v1, which .* does not hold; point the tag elsewhere"):
        registry.resolve("p@deployed")


def test_verify_names_a_damaged_tags_file_and_a_tag_on_a_missing_version(registered_policies, cli, workspace):
    registry = registered_policies(workspace / "policies", 3, name="pi")
    registered_policies(workspace / "policies", 1, name="other")
    tag_policy(registry, "pi@v1", "deployed")
    tag_policy(registry, "pi@v3", "best")
    assert registry.tag_problems("pi") == [] and cli("policies", "verify")[0] == 0
    shutil.rmtree(registry.root / "pi" / "v1")  # by hand, not through `policies rm`
    assert [kind for kind, _ in registry.tag_problems("pi")] == ["dangling"]
    code, out, err = cli("policies", "verify", "--json")
    report = json.loads(out)
    assert code != 0 and err.count("\n") == 1 and not report["ok"]
    assert [(p["name"], p["version"], p["kind"]) for p in report["problems"]] == [("pi", None, "dangling")]
    assert "pi@deployed names v1, which is not here" in report["problems"][0]["path"]
    assert cli("policies", "verify", "other")[0] == 0  # only the names asked about
    (registry.root / "pi" / TAGS_FILE).write_text("{bad")
    code, out, _ = cli("policies", "verify", "pi@v3")
    assert code != 0 and "damaged" in out and "damaged policy tags" in out
    assert "verified 1 policy version(s): 1 problem(s)" in out


def test_a_tagged_version_is_not_removed_even_with_force(registered_policies, tmp_path):
    registry = registered_policies(tmp_path / "policies", 2)
    tag_policy(registry, "p@v1", "deployed")
    with Store.open(tmp_path / "datasets") as store:
        with pytest.raises(ConflictError, match=r"p@v1 is tagged \(deployed\); untag it first: flywheel policies "
                                                r"untag p deployed"):
            remove_policy(store, registry, "p@v1", force=True)
        assert registry.resolve("p@v1").path.is_dir()
        untag_policy(registry, "p", "deployed")
        assert remove_policy(store, registry, "p@v1").label == "p@v1"
    assert [v.label for v in registry.versions()] == ["p@v2"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(steps=st.lists(st.tuples(st.sampled_from(["tag", "untag"]), st.sampled_from(["a", "b", "c"]),
                                st.integers(min_value=1, max_value=3)), max_size=12))
def test_tags_agree_with_a_model_over_any_sequence_of_moves(registered_policies, tmp_path_factory, steps):
    registry = registered_policies(tmp_path_factory.mktemp("policies"), 3)
    model: dict[str, int] = {}
    for verb, tag, seq in steps:
        if verb == "tag":
            before = model.get(tag)
            move = tag_policy(registry, f"p@v{seq}", tag)
            assert (move.previous.seq if move.previous else None) == (before if before != seq else None)
            model[tag] = seq
        elif tag in model:
            assert untag_policy(registry, "p", tag) == model.pop(tag)
        else:
            with pytest.raises(NotFoundError):
                untag_policy(registry, "p", tag)
    for tag, seq in model.items():
        assert registry.resolve(f"p@{tag}").seq == seq
    assert {v.seq: v.tags for v in registry.versions()} == {
        seq: tuple(sorted(tag for tag, held in model.items() if held == seq)) for seq in (1, 2, 3)}


def test_push_with_tags_sets_them_there_and_refuses_a_tag_on_other_weights(registered_policies, tmp_path):
    here = registered_policies(tmp_path / "here", 2)
    tag_policy(here, "p@v1", "deployed")
    there = open_policies(tmp_path / "there", create=True)
    plain = transfer_policies(here, there, ["p@v2"])
    assert plain.tagged == [] and there.resolve("p@v2").tags == ()
    preview = transfer_policies(here, there, ["p@deployed"], tags=True, dry_run=True)
    assert preview.tagged == [("p@v1", "deployed")] and not (there.root / "p" / TAGS_FILE).exists()
    report = transfer_policies(here, there, ["p@deployed"], tags=True)
    assert report.copied == ["p@v1"] and report.tagged == [("p@v1", "deployed")]
    assert there.resolve("p@deployed").label == "p@v1"
    assert transfer_policies(here, there, ["p@v1"], tags=True).tagged == []  # already tagged there
    tag_policy(there, "p@v2", "deployed")  # the other folder moved it on
    with pytest.raises(ConflictError, match=r"tag p@deployed in .* names p@v2, not the weights of p@v1 here"):
        transfer_policies(here, there, ["p@v1"], tags=True)


def test_a_renumbered_version_does_not_take_the_tag_its_old_number_holds_there(registered_policies, tmp_path):
    here = registered_policies(tmp_path / "here", 1)
    there = registered_policies(tmp_path / "there", 1, run="there")  # p@v1 there holds other weights
    tag_policy(here, "p", "deployed")
    tag_policy(there, "p", "deployed")
    with pytest.raises(ConflictError, match="names p@v1, not the weights of p@v1 here"):
        transfer_policies(here, there, ["p"], renumber=True, tags=True)
    assert [v.label for v in there.versions()] == ["p@v1"]  # refused before anything was copied
    untag_policy(there, "p", "deployed")
    report = transfer_policies(here, there, ["p"], renumber=True, tags=True)
    assert report.renumbered == {"p@v1": "p@v2"} and report.tagged == [("p@v2", "deployed")]
    assert there.resolve("p@deployed").label == "p@v2"


def test_policy_tag_commands(registered_policies, cli, workspace, tmp_path):
    registered_policies(workspace / "policies", 2, name="pi")
    code, out, _ = cli("policies", "tag", "pi@v1", "deployed")
    assert code == 0 and out == "tagged pi@v1 as deployed\n"
    code, out, _ = cli("policies", "tag", "pi", "deployed", "--json")
    assert code == 0 and json.loads(out) == {"tag": "deployed", "version": "pi@v2", "moved_from": "pi@v1"}
    code, out, _ = cli("policies", "list")
    assert code == 0 and "TAGS" in out.splitlines()[0] and " deployed " in out.splitlines()[2]
    code, out, _ = cli("policies", "list", "--json")
    assert [entry["tags"] for entry in json.loads(out)] == [[], ["deployed"]]
    code, out, _ = cli("policies", "show", "pi@deployed")
    assert code == 0 and out.splitlines()[:2] == ["pi@v2  lstm, 1 step (from a fresh start)", "  tags       deployed"]
    assert json.loads(cli("policies", "show", "pi@deployed", "--json")[1])["version"] == "v2"
    assert cli("policies", "path", "pi@deployed~1")[1].strip().endswith("pi/v1")
    code, _, err = cli("policies", "rm", "pi@v2", "--force")
    assert code != 0 and err.count("\n") == 1 and "untag it first: flywheel policies untag pi deployed" in err
    code, _, err = cli("policies", "show", "pi@staging")
    assert code == 4 and "no version or tag 'staging' (its tags: deployed" in err
    code, out, _ = cli("policies", "untag", "pi", "deployed")
    assert code == 0 and out == "removed tag deployed from pi@v2\n"
    code, _, err = cli("policies", "untag", "pi", "deployed")
    assert code == 4 and err.count("\n") == 1


def test_policy_push_with_tags_on_the_command_line(registered_policies, cli, workspace, tmp_path):
    registered_policies(workspace / "policies", 1, name="pi")
    cli("policies", "tag", "pi", "deployed")
    code, out, _ = cli("policies", "push", "pi@deployed", "--to", str(tmp_path / "team"), "--tags", "--dry-run")
    assert code == 0 and "would tag pi@v1 as deployed" in out
    code, out, _ = cli("policies", "push", "pi@deployed", "--to", str(tmp_path / "team"), "--tags", "--json")
    assert code == 0 and json.loads(out)["tagged"] == ["pi@deployed -> pi@v1"]
    assert PolicyRegistry(tmp_path / "team").resolve("pi@deployed").label == "pi@v1"
