"""The policy registry meets damaged versions: each is named in one line, never a traceback."""

import shutil

import pytest

from flywheel.errors import IntegrityError
from flywheel.policies.registry import PolicyRegistry


@pytest.fixture
def policies(trained, tmp_path):
    """A private copy of `trained`'s policies (pi_uni@v1, hand@v1), to damage."""
    return PolicyRegistry(shutil.copytree(trained[0], tmp_path / "policies"))


@pytest.mark.parametrize("text, problem", [("{bad", "Expecting property name"), ("[1]", "not a JSON object")])
def test_a_damaged_card_is_named(policies, text, problem):
    card = policies.root / "hand" / "v1" / "card.json"
    card.chmod(0o644)
    card.write_text(text)
    for read in (policies.versions, lambda: policies.resolve("hand")):  # was a JSONDecodeError traceback
        with pytest.raises(IntegrityError, match=rf"hand/v1/card.json: unreadable policy card \({problem}.*policies pull"):
            read()


@pytest.mark.parametrize("damage", ["missing", "truncated"])
def test_missing_or_damaged_weights_are_named_when_loaded(policies, damage):
    from flywheel.rig.learned import LstmCopilot
    from flywheel.rig.policy_driver import load_driver

    for name in ("pi_uni", "hand"):
        weights = policies.resolve(name).path / "model.safetensors"
        weights.chmod(0o644)
        weights.unlink() if damage == "missing" else weights.write_bytes(b"garbage")
    with pytest.raises(IntegrityError, match=r"pi_uni/v1: policy files missing or damaged \(.*\); bring the version"):
        load_driver(policies.root, "pi_uni", instruction="pick")  # was FileNotFoundError / SafetensorError
    with pytest.raises(IntegrityError, match=r"hand/v1: policy files missing or damaged"):
        LstmCopilot(policies.resolve("hand").path, policies.resolve("hand").card)


def test_name_patterns_expand_over_the_policies_held(registered_policies, tmp_path):
    from flywheel.errors import UsageError

    registry = registered_policies(tmp_path / "policies", 2, name="pi_uni")
    registered_policies(tmp_path / "policies", 1, name="pi_hand")
    registered_policies(tmp_path / "policies", 1, name="lstm")
    assert registry.names() == ["lstm", "pi_hand", "pi_uni"]
    assert registry.expand(["pi_*"]) == ["pi_hand", "pi_uni"]
    assert registry.expand(["lstm", "pi_*~1", "lstm"]) == ["lstm", "pi_hand~1", "pi_uni~1", "lstm"]
    with pytest.raises(UsageError, match=r"^'hand\*' matches no policy name; there are lstm, pi_hand, pi_uni$"):
        registry.expand(["hand*"])


def test_policies_list_takes_names_and_patterns(registered_policies, cli, workspace):
    import json

    registered_policies(workspace / "policies", 2, name="pi_uni")
    registered_policies(workspace / "policies", 1, name="lstm")
    code, out, _ = cli("policies", "list", "pi_*", "--json")
    assert code == 0 and [entry["name"] + "@" + entry["version"] for entry in json.loads(out)] == ["pi_uni@v1", "pi_uni@v2"]
    assert len(cli("policies", "list")[1].splitlines()) == 4
    for names, message in ((["pi_uni@v1"], "policies list takes names"), (["nope"], "no policy named 'nope'"),
                           (["x*"], "matches no policy name")):
        code, _, err = cli("policies", "list", *names)
        assert code != 0 and err.count("\n") == 1 and message in err
    code, out, _ = cli("policies", "push", "pi_*", "--to", str(workspace / ".." / "team"), "--dry-run")
    assert code == 0 and "would copy pi_uni@v2" in out and "pi_uni@v1" not in out
