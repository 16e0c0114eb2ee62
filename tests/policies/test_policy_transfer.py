"""Pushing and pulling trained policy versions between policies folders."""

import json
import shutil

import pytest

from flywheel.errors import ConflictError, IntegrityError, NotFoundError, UsageError
from flywheel.policies.registry import PolicyRegistry
from flywheel.policies.transfer import _copy, manifest, open_policies, transfer_policies


@pytest.fixture
def here(trained, tmp_path):
    """A private copy of the trained policies (pi_uni@v1, hand@v1), so tests may change it."""
    root, _, _ = trained
    shutil.copytree(root, tmp_path / "here")
    return PolicyRegistry(tmp_path / "here")


def test_push_copies_versions_unchanged_and_once(here, tmp_path):
    there = open_policies(tmp_path / "there", create=True)
    report = transfer_policies(here, there, ["pi_uni", "hand@v1", "pi_uni@v1"])
    assert report.copied == ["pi_uni@v1", "hand@v1"] and report.present == [] and report.bytes_copied > 0
    for label in report.copied:
        assert manifest(there.resolve(label).path) == manifest(here.resolve(label).path)
        assert there.resolve(label).card == here.resolve(label).card
    again = transfer_policies(here, there, ["pi_uni"])
    assert again.copied == [] and again.present == ["pi_uni@v1"]
    back = transfer_policies(there, open_policies(tmp_path / "laptop", create=True), ["hand"])
    assert back.copied == ["hand@v1"]


def test_a_diverged_version_is_refused_unless_renumbered(here, trained, tmp_path):
    root, _, _ = trained
    shutil.copytree(root, tmp_path / "there")
    there = PolicyRegistry(tmp_path / "there")
    card = there.resolve("pi_uni@v1").path / "card.json"
    card.write_text(card.read_text().replace('"steps": 4', '"steps": 5'))  # another run of the same name
    with pytest.raises(ConflictError, match=r"pi_uni@v1 in .* holds other files.*--renumber"):
        transfer_policies(here, there, ["hand", "pi_uni"])
    assert [v.label for v in there.versions()] == ["hand@v1", "pi_uni@v1"]  # nothing copied, not even hand
    preview = transfer_policies(here, there, ["pi_uni"], renumber=True, dry_run=True)
    assert [v.label for v in there.versions()] == ["hand@v1", "pi_uni@v1"]
    report = transfer_policies(here, there, ["pi_uni"], renumber=True)
    assert report.renumbered == {"pi_uni@v1": "pi_uni@v2"} == preview.renumbered
    assert (preview.copied, preview.bytes_copied) == (report.copied, report.bytes_copied)
    moved = there.resolve("pi_uni@v2")
    assert moved.card["version"] == "v2" and moved.card["datasets"] == here.resolve("pi_uni@v1").card["datasets"]


def test_a_file_changed_while_copying_registers_nothing(here, tmp_path):
    there = open_policies(tmp_path / "there", create=True)
    version = here.resolve("hand")
    files = manifest(version.path)
    weights = version.path / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[::-1])
    with pytest.raises(IntegrityError, match="model.safetensors: changed while it was copied"):
        _copy(version, files, there, seq=version.seq)
    assert there.versions() == [] and not any((there.root / ".staging").iterdir())


def test_what_is_not_a_policies_folder_is_refused(here, tmp_path):
    crowded = tmp_path / "crowded"
    crowded.mkdir()
    (crowded / "notes.txt").write_text("not policies")
    with pytest.raises(UsageError, match="holds no policies and is not empty"):
        open_policies(crowded, create=True)
    with pytest.raises(NotFoundError, match="no policies folder there"):
        open_policies(tmp_path / "missing", create=False)
    with pytest.raises(UsageError, match="both ends"):
        transfer_policies(here, PolicyRegistry(here.root), ["hand"])


def test_policy_push_and_pull_commands(cli, workspace, here, tmp_path, monkeypatch):
    shared = tmp_path / "shared-policies"
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(here.root))
    monkeypatch.setenv("FLYWHEEL_REMOTE_POLICIES", str(shared))
    code, out, _ = cli("policies", "push", "pi_uni", "--dry-run")
    assert code == 0 and "would copy pi_uni@v1" in out and not shared.exists()
    code, out, _ = cli("policies", "push", "pi_uni", "--json")
    assert code == 0 and json.loads(out)["copied"] == ["pi_uni@v1"] and json.loads(out)["folder"] == str(shared)
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(tmp_path / "rig-policies"))
    code, out, _ = cli("policies", "pull", "pi_uni@v1")
    assert code == 0 and "copied pi_uni@v1" in out
    assert cli("policies", "show", "pi_uni@v1")[0] == 0
    code, _, err = cli("policies", "pull", "hand", "--from", str(tmp_path / "nowhere"))
    assert code == 4 and err.count("\n") == 1 and "no policies folder there" in err
    code, _, err = cli("policies", "push", "pi_uni", "--to", str(tmp_path / "rig-policies" / "copy"))
    assert code != 0 and "lies inside" in err and not (tmp_path / "rig-policies" / "copy").exists()


def _damage(path):
    path.write_bytes(path.read_bytes()[:-7])


def test_the_card_records_each_file_and_a_change_is_named(here):
    version = here.resolve("pi_uni")
    recorded = {path for path, _, _ in version.card["files"]}
    assert "model.safetensors" in recorded and "config.json" in recorded and "card.json" not in recorded
    assert here.problems(version) == []
    _damage(version.path / "model.safetensors")
    (version.path / "config.json").unlink()
    (version.path / "notes.txt").write_text("mine")
    assert here.problems(version) == [("missing", "config.json"), ("changed", "model.safetensors"),
                                      ("extra", "notes.txt")]
    legacy = {key: value for key, value in version.card.items() if key != "files"}
    (version.path / "card.json").write_text(json.dumps(legacy))
    assert here.problems(here.resolve("pi_uni")) is None  # registered before cards recorded files


@pytest.mark.parametrize("damage", ["weights", "card", "lost weights"])
def test_pull_restores_a_damaged_copy_of_the_same_version(here, tmp_path, damage):
    from flywheel.rig.policy_driver import load_driver

    there = open_policies(tmp_path / "there", create=True)
    transfer_policies(here, there, ["pi_uni"])
    version = here.resolve("pi_uni@v1")
    intact = manifest(version.path)
    target = {"weights": "model.safetensors", "card": "card.json", "lost weights": "model.safetensors"}[damage]
    if damage == "lost weights":
        (version.path / target).unlink()
    else:
        _damage(version.path / target)
    if damage == "weights":  # what the damage looks like to whoever loads it, and the way out it names
        with pytest.raises(IntegrityError, match="policy files missing or damaged .*`flywheel policies pull`"):
            load_driver(here.root, "pi_uni", instruction="pick")
    dry = transfer_policies(there, here, ["pi_uni@v1"], dry_run=True)  # a damaged card does not stop it
    assert dry.restored == ["pi_uni@v1"] and dry.renumbered == {}
    report = transfer_policies(there, here, ["pi_uni@v1"])
    assert report.restored == ["pi_uni@v1"] and report.copied == ["pi_uni@v1"]
    assert manifest(here.resolve("pi_uni@v1").path) == intact and here.problems(here.resolve("pi_uni@v1")) == []
    assert [v.label for v in here.versions("pi_uni")] == ["pi_uni@v1"]
    assert not any((here.root / ".staging").iterdir())
    load_driver(here.root, "pi_uni", instruction="pick")


def test_a_damaged_version_is_not_pushed(here, tmp_path):
    _damage(here.resolve("hand").path / "model.safetensors")
    with pytest.raises(IntegrityError, match=r"hand/v1/model.safetensors: changed since hand@v1 was registered"):
        transfer_policies(here, open_policies(tmp_path / "there", create=True), ["hand"])


def test_policies_verify_and_a_restoring_pull_on_the_command_line(cli, workspace, here, tmp_path, monkeypatch):
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(here.root))
    code, out, _ = cli("policies", "verify", "--json")
    assert code == 0 and json.loads(out)["ok"] and json.loads(out)["versions"] == ["hand@v1", "pi_uni@v1"]
    assert cli("policies", "push", "hand", "--to", str(tmp_path / "there"))[0] == 0
    _damage(here.resolve("hand").path / "model.safetensors")
    code, out, err = cli("policies", "verify")
    assert code == 7 and "changed    hand@v1  model.safetensors" in out and "policies pull REF --from DIR" in out
    assert "policies verify found 1 problem(s)" in err
    code, out, _ = cli("policies", "pull", "hand@v1", "--from", str(tmp_path / "there"))
    assert code == 0 and "restored hand@v1 over its damaged or incomplete copy" in out
    assert cli("policies", "verify", "hand")[0] == 0


def test_a_version_folder_that_lost_its_card_keeps_its_number(tmp_path):
    registry = PolicyRegistry(tmp_path / "policies")
    for weights in (b"one", b"two"):
        staged = registry.staging()
        (staged / "model.safetensors").write_bytes(weights)
        registry.register("p", staged, {"recipe": "lstm"})
    (registry.root / "p" / "v2" / "card.json").unlink()
    staged = registry.staging()
    (staged / "model.safetensors").write_bytes(b"three")
    assert registry.register("p", staged, {"recipe": "lstm"}).label == "p@v3"  # v2's folder is still there
