"""The lineage tree: dataset versions, the policies that collected them, the datasets those were trained on."""

import json

import pytest

from flywheel.lineage import lineage
from flywheel.policies.registry import PolicyRegistry
from flywheel.store.store import Store
from flywheel.store.transfer import transfer


@pytest.fixture
def loop(trained, rig_session, tmp_path, version_like):
    """One turn of the flywheel in a store: D_uni, a corrective session by pi_uni (trained on D_uni), a
    force-control session with the LSTM copilot `hand`, and their union D_next."""
    root, vla, lstm = trained
    with Store.open(tmp_path / "datasets") as store:
        transfer(rig_session[0], store, [str(rig_session[1].commit.version.key)])
        uni = store.resolve("D_uni")
        corr = version_like(store, "D_corr", like=uni, operation="collect",
                            params={"mode": "corrective", "policy": vla.label, "copilot": "force"})
        hand = version_like(store, "D_hand", like=uni, operation="collect",
                            params={"mode": "force-control", "copilot": f"lstm:{lstm.label}"})
        version_like(store, "D_next", like=uni, operation="merge", params={}, parents=[uni, corr, hand])
        yield store, PolicyRegistry(root), vla, lstm


def _labels(node):
    return [link.label for link in node.links]


def test_ancestors_cross_into_the_policies_that_collected_the_data(loop):
    store, registry, vla, lstm = loop
    tree = lineage(store, registry, "D_next")
    assert tree.label == "D_next@v1" and tree.detail.startswith("merge")
    assert _labels(tree) == ["D_uni@v1", "D_corr@v1", "D_hand@v1"]
    uni, corr, hand = tree.links
    assert _labels(corr) == [vla.label] and corr.links[0].kind == "policy"  # the copilot "force" is a rule
    assert _labels(corr.links[0]) == ["D_uni@v1"] and corr.links[0].links[0].note == "shown above"
    assert _labels(hand) == [lstm.label] and hand.links[0].links[0].note == "shown above"
    text = list(tree.lines())
    assert text[0].startswith("D_next@v1  ") and f"├── D_corr@v1  {corr.id[:12]}  collect corrective · " in text[2]
    assert text[3] == f"│   policy {vla.label}  uni-ahfe, 4 steps"  # D_corr's only link continues in its column
    nodes = json.loads(json.dumps(tree.to_json()))["nodes"]
    assert [nodes[i]["ref"] for i in nodes[0]["links"]] == ["D_uni@v1", "D_corr@v1", "D_hand@v1"]
    assert nodes[nodes[nodes[0]["links"][1]]["links"][0]]["ref"] == vla.label


def test_descendants_follow_training_and_collection(loop):
    store, registry, vla, lstm = loop
    down = lineage(store, registry, "D_uni", descendants=True)
    assert _labels(down) == ["D_next@v1", lstm.label, vla.label]  # derived versions, then policies by name
    assert [_labels(policy) for policy in down.links[1:]] == [["D_hand@v1"], ["D_corr@v1"]]
    assert down.links[2].links[0].links[0].note == "shown above"  # D_next, reached again through pi_uni
    collected = lineage(store, registry, vla.label, policy=True, descendants=True)
    assert _labels(collected) == ["D_corr@v1"] and _labels(collected.links[0]) == ["D_next@v1"]


def test_versions_with_one_content_under_two_names_are_two_nodes(loop, version_like):
    store, registry, _, _ = loop
    uni = store.resolve("D_uni")
    kept = version_like(store, "D_all", like=uni, operation="filter", params={"where": "true"}, parents=[uni],
                        same_content=True)
    assert kept.id == uni.id  # a filter that keeps every episode: the same bytes, so the same id
    tree = lineage(store, registry, "D_all")
    assert tree.detail.startswith("filter where true") and _labels(tree) == ["D_uni@v1"] and tree.links[0].note == ""
    assert _labels(lineage(store, registry, "D_all", descendants=True)) == []  # the policies were trained on D_uni


def test_a_policy_or_dataset_that_is_not_here_is_named_not_fatal(loop, tmp_path, version_like):
    store, registry, vla, _ = loop
    uni = store.resolve("D_uni")
    version_like(store, "D_elsewhere", like=uni, operation="collect",
                 params={"mode": "corrective", "policy": "gone@v3"})
    tree = lineage(store, registry, "D_elsewhere")
    assert tree.links[0].label == "gone@v3" and tree.links[0].note.startswith("not in ")
    version_like(store, "D_unpinned", like=uni, operation="collect",
                 params={"mode": "force-control", "copilot": "lstm:hand"})
    unpinned = lineage(store, registry, "D_unpinned").links[0]
    assert (unpinned.label, unpinned.note, unpinned.links) == ("hand", "version not recorded", [])
    with Store.open(tmp_path / "empty") as empty:
        orphan = lineage(empty, registry, vla.label, policy=True)
        assert orphan.links[0].label == "D_uni@v1" and orphan.links[0].note.startswith("not in ")


def test_lineage_commands(loop, cli, monkeypatch):
    store, registry, vla, _ = loop
    monkeypatch.setenv("FLYWHEEL_POLICIES_PATH", str(registry.root))
    code, out, _ = cli("--store", str(store.root), "datasets", "lineage", "D_next")
    assert code == 0 and out.splitlines()[0].startswith("D_next@v1") and f"policy {vla.label}" in out
    code, out, _ = cli("--store", str(store.root), "policies", "lineage", vla.label, "--down", "--json")
    nodes = json.loads(out)["nodes"]
    assert code == 0 and nodes[nodes[0]["links"][0]]["ref"] == "D_corr@v1"
    code, _, err = cli("--store", str(store.root), "datasets", "lineage", "D_nope")
    assert code == 4 and "no dataset named 'D_nope'" in err


def test_a_chain_of_hundreds_of_versions_is_drawn_as_a_column_and_read_back_as_json(store, sample_source, cli):
    from flywheel.algebra.episodes import set_metadata
    from flywheel.store.add import add_dataset

    add_dataset(store, "D_uni", sample_source)
    for session in range(700):  # a year of sessions appended to one name (it hit Python's recursion limit)
        set_metadata(store, "D_uni", episodes=[0], values={"session": session})
    registry = PolicyRegistry(store.root.parent / "policies")
    up = list(lineage(store, registry, "D_uni").lines())
    assert len(up) == 701 and up[0].startswith("D_uni@v701  ") and up[-1].startswith("D_uni@v1  ")
    assert all(line.startswith("D_uni@v") for line in up)  # no staircase of indentation
    down = list(lineage(store, registry, "D_uni@v1", descendants=True).lines())
    assert down[0].startswith("D_uni@v1  ") and down[-1].startswith("D_uni@v701  ")
    code, out, _ = cli("--store", str(store.root), "datasets", "lineage", "D_uni", "--json")
    nodes = json.loads(out)["nodes"]  # a nested form was too deep for json itself to read back
    assert code == 0 and len(nodes) == 701 and nodes[0]["links"] == [1] and nodes[-1]["links"] == []
