"""Where a dataset version or a policy came from, or what came of it: the flywheel's loop as a tree.

Dataset versions link to their parents (merge, filter, ...); a collection session links to the trained
policies that acted in it (the corrective policy, a learned copilot), which its lineage names by exact
version; a policy links to the dataset versions its card says it was trained on. Upwards (ancestors) a
tree answers "which bytes and which policies is this made of"; downwards (descendants), "what was derived
from, trained on or collected with this". A node reached twice is expanded once and marked the next time.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from flywheel.errors import FlywheelError
from flywheel.policies.registry import PolicyRegistry, PolicyVersion
from flywheel.store.records import Version
from flywheel.store.store import Store

DATASET, POLICY = "dataset", "policy"
POLICY_PARAMS = ("policy", "copilot")  # collect's parameters that name a trained policy
_LEARNED_PREFIXES = ("lstm:", "vla:")


@dataclass
class LineageNode:
    """One dataset version or policy in the tree, with what it links to in the tree's direction."""

    kind: str  # DATASET | POLICY
    label: str  # NAME@vN
    detail: str  # the operation (datasets) or recipe and steps (policies), in words
    id: str | None = None  # a dataset version's id
    note: str = ""  # "shown above" for a node already expanded; why a linked node is missing
    links: list[LineageNode] = field(default_factory=list)

    # A year of sessions appended to one name is a chain hundreds of versions deep: every walk below is a
    # loop over an explicit stack, never a recursion (which Python stops at about a thousand frames).

    def to_json(self) -> dict[str, Any]:
        """The tree as a flat list of nodes in drawing order (`nodes[0]` is this one), each naming its links by
        position: nested objects a chain of hundreds of versions deep would exceed JSON readers' own depth
        limits (Python's json stops at about a thousand levels)."""
        order = list(self._preorder())
        position = {id(node): index for index, node in enumerate(order)}
        return {"nodes": [{"kind": node.kind, "ref": node.label, "id": node.id, "detail": node.detail,
                           "note": node.note or None, "links": [position[id(link)] for link in node.links]}
                          for node in order]}

    def lines(self) -> Iterator[str]:
        """The tree as text, one node per line, drawn as `tree` draws folders, except that a node's only link
        continues in its column, so that a long chain of versions stays a column rather than a staircase."""
        stack = [(self, "", "")]  # (node, what precedes its label, the prefix of its links' lines)
        while stack:
            node, lead, prefix = stack.pop()
            yield f"{lead}{node._line()}"
            if len(node.links) == 1:
                stack.append((node.links[0], prefix, prefix))
                continue
            for position in reversed(range(len(node.links))):
                last = position == len(node.links) - 1
                stack.append((node.links[position], prefix + ("└── " if last else "├── "),
                              prefix + ("    " if last else "│   ")))

    def _line(self) -> str:
        kind = "policy " if self.kind == POLICY else ""
        ident = f"  {self.id[:12]}" if self.id else ""
        note = f"  ({self.note})" if self.note else ""
        return f"{kind}{self.label}{ident}  {self.detail}{note}".rstrip()

    def _preorder(self) -> Iterator[LineageNode]:
        stack = [self]
        while stack:
            node = stack.pop()
            yield node
            stack.extend(reversed(node.links))


_Target = tuple[str, Any]  # (DATASET, Version) | (POLICY, PolicyVersion) | ("node", a LineageNode not expanded)


@dataclass
class _Graph:
    store: Store
    registry: PolicyRegistry
    descendants: bool
    expanded: set[tuple[str, str]] = field(default_factory=set)
    _policies: list[PolicyVersion] | None = None

    @property
    def policies(self) -> list[PolicyVersion]:
        if self._policies is None:
            self._policies = self.registry.versions()
        return self._policies

    def tree(self, root: _Target) -> LineageNode:
        """The tree from `root`, expanded depth first in link order (so "shown above" marks the later visit)."""
        top = LineageNode("", "", "")
        stack: list[tuple[LineageNode, _Target]] = [(top, root)]
        while stack:
            parent, (kind, item) = stack.pop()
            node, targets = self._expand(kind, item)
            parent.links.append(node)
            stack.extend((node, target) for target in reversed(targets))
        return top.links[0]

    def _expand(self, kind: str, item: Any) -> tuple[LineageNode, list[_Target]]:
        if kind == "node":
            return item, []
        if kind == DATASET:
            node = LineageNode(DATASET, str(item.key), dataset_detail(item), id=item.id)
            seen = self._seen(DATASET, str(item.key))  # by place: a filter that keeps all has its source's id
        else:
            node = LineageNode(POLICY, item.label, policy_detail(item))
            seen = self._seen(POLICY, item.label)
        if seen:
            node.note = "shown above"
            return node, []
        return node, self._dataset_links(item) if kind == DATASET else self._policy_links(item)

    def _dataset_links(self, version: Version) -> list[_Target]:
        if self.descendants:
            derived = [(DATASET, self.store.resolve(str(child))) for child in self.store.catalog.children(version.key)]
            trained = [(POLICY, policy) for policy in self.policies
                       if any(_names(entry, version) for entry in policy.card.get("datasets", []))]
            return derived + trained
        parents = [(DATASET, self.store.resolve(str(parent.key))) for parent in version.parents]
        return parents + [self._policy_by_label(label) for label in policies_named(version)]

    def _policy_links(self, version: PolicyVersion) -> list[_Target]:
        if self.descendants:
            return [(DATASET, dataset) for dataset in self.store.catalog.versions()
                    if version.label in policies_named(dataset)]
        return [self._dataset_by_entry(entry) for entry in version.card.get("datasets", [])]

    def _seen(self, kind: str, identity: str) -> bool:
        key = (kind, identity)
        seen = key in self.expanded
        self.expanded.add(key)
        return seen

    def _policy_by_label(self, label: str) -> _Target:
        if "@" not in label:  # recorded before copilots were pinned: the latest version may not be the one
            return "node", LineageNode(POLICY, label, "", note="version not recorded")
        try:
            return POLICY, self.registry.resolve(label)
        except FlywheelError:  # removed, or trained in another workspace
            return "node", LineageNode(POLICY, label, "", note=f"not in {self.registry.root}")

    def _dataset_by_entry(self, entry: dict[str, Any]) -> _Target:
        ref, version_id = str(entry.get("ref", "?")), entry.get("id")
        name = ref.split("@", 1)[0]
        found = self.store.catalog.by_id(name, version_id) if version_id else None
        if found is None:
            return "node", LineageNode(DATASET, ref, "", id=version_id, note=f"not in {self.store.root}")
        return DATASET, found


def _names(entry: dict[str, Any], version: Version) -> bool:
    """Whether a card's dataset entry is this version: its id, under its name (a filter that keeps all
    episodes has its source's id)."""
    return entry.get("id") == version.id and str(entry.get("ref", "")).split("@", 1)[0] == version.name


def policies_trained_on(registry: PolicyRegistry, version: Version) -> list[str]:
    """The policy versions whose cards say they were trained on this dataset version."""
    return [policy.label for policy in registry.versions()
            if any(_names(entry, version) for entry in policy.card.get("datasets", []))]


def policies_named(version: Version) -> list[str]:
    """The exact policy versions a dataset version's lineage says acted in its collection."""
    return policies_in(version.lineage.operation, version.lineage.params)


def policies_in(operation: str, params: dict[str, Any]) -> list[str]:
    """The exact policy versions an operation's parameters name as acting (only a collection has them)."""
    found = []
    for key in POLICY_PARAMS:
        value = params.get(key) if operation == "collect" else None
        if not isinstance(value, str) or not value:
            continue
        if key == "copilot":
            if not value.startswith(_LEARNED_PREFIXES):
                continue  # a rule (force-adaptive, synergy), not a trained policy
            value = value.split(":", 1)[1]
        found.append(value)
    return found


def dataset_detail(version: Version) -> str:
    params = version.lineage.params
    words = [version.lineage.operation]
    if version.lineage.operation == "collect" and params.get("mode"):
        words.append(str(params["mode"]))
    if params.get("where"):
        words.append(f"where {params['where']}")
    episodes = version.summary.episodes
    words.append(f"· {episodes} episode{'s' if episodes != 1 else ''}")
    return " ".join(words)


def policy_detail(version: PolicyVersion) -> str:
    return f"{version.card.get('recipe', '?')}, {version.card.get('steps', '?')} steps"


def lineage(store: Store, registry: PolicyRegistry, reference: str, *, policy: bool = False,
            descendants: bool = False) -> LineageNode:
    """The tree from the dataset version `reference` names (a policy version when `policy`), up or down."""
    graph = _Graph(store, registry, descendants)
    return graph.tree((POLICY, registry.resolve(reference)) if policy else (DATASET, store.resolve(reference)))
