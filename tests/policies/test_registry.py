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
