"""Name patterns in references (`D_day*`): expanded against the store's names, in name order."""

import fnmatch
import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.errors import UsageError
from flywheel.store.add import add_dataset
from flywheel.store.patterns import expand_patterns


class _Names:
    """Just enough of a Store for `expand_patterns`: a catalog that lists names."""

    def __init__(self, names):
        self.catalog = self
        self._names = sorted(names)

    def names(self):
        return self._names


name_text = st.text(alphabet="abD_01", min_size=1, max_size=6).filter(lambda n: n[0] != "_")


@given(names=st.sets(name_text, min_size=1, max_size=12), prefix=st.text(alphabet="abD_01", max_size=3),
       selector=st.sampled_from(["", "@v1", "@reviewed", "~1", "@reviewed~2"]))
def test_a_prefix_pattern_is_every_name_with_that_prefix_in_order(names, prefix, selector):
    store = _Names(names)
    matching = [name for name in sorted(names) if name.startswith(prefix)]
    if not matching:
        with pytest.raises(UsageError, match="matches no dataset name"):
            expand_patterns(store, [f"{prefix}*{selector}"])
        return
    assert expand_patterns(store, [f"{prefix}*{selector}"]) == [f"{name}{selector}" for name in matching]
    # plain references pass through, also repeated; one both named and matched comes once, where first given
    first = matching[0]
    assert expand_patterns(store, [f"{first}{selector}", f"{prefix}*{selector}"]) == [
        f"{name}{selector}" for name in matching]
    assert expand_patterns(store, [first, first]) == [first, first]


def test_the_version_being_made_is_never_matched_and_a_miss_lists_the_names():
    store = _Names(["D_day01", "D_day02", "D_month", "D_uni"])
    assert expand_patterns(store, ["D_*"], leave_out="D_month") == ["D_day01", "D_day02", "D_uni"]
    assert expand_patterns(store, ["D_day0[12]", "D_uni@v3"]) == ["D_day01", "D_day02", "D_uni@v3"]
    with pytest.raises(UsageError, match=r"^'D_mo\*' matches no dataset name besides D_month; the store has D_day01, "):
        expand_patterns(store, ["D_mo*"], leave_out="D_month")
    assert all(fnmatch.fnmatchcase(n, "D_day*") for n in expand_patterns(store, ["D_day*"]))


def test_merge_and_train_take_patterns_and_lineage_keeps_them(store, cli, sample_source, other_source, long_source,
                                                               variant, tmp_path):
    from flywheel.algebra.merge import merge_versions
    from flywheel.policies.registry import PolicyRegistry
    from flywheel.train.run import TrainSettings, train

    add_dataset(store, "D_day01", sample_source)
    add_dataset(store, "D_day02", other_source)
    merged = merge_versions(store, ["D_day*"], into="D_days").commit.version
    assert [str(p.key) for p in merged.parents] == ["D_day01@v1", "D_day02@v1"]
    assert merged.lineage.params["patterns"] == ["D_day*"]
    code, out, err = cli("--store", str(store.root), "merge", "D_*", "--into", "D_days", "--json")
    assert code == 0, err  # D_days itself is not among its inputs: the same two, the same content
    assert json.loads(out)["id"] == merged.id
    code, _, err = cli("--store", str(store.root), "merge", "D_x*", "D_day01", "--into", "D_y")
    assert code == 2 and "'D_x*' matches no dataset name; the store has D_day01, D_day02, D_days" in err

    add_dataset(store, "T_a", long_source)
    add_dataset(store, "T_b", variant(long_source, tmp_path / "b", "other"))
    train(store, PolicyRegistry(tmp_path / "p"), "cae", ["T_*"], into="enc", settings=TrainSettings(steps=1, batch_size=4))
    union = store.resolve("enc.data")
    assert [str(p.key) for p in union.parents] == ["T_a@v1", "T_b@v1"]
