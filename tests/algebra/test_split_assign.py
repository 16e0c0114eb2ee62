from hypothesis import given
from hypothesis import strategies as st

from flywheel.algebra.split import Part, assign

fractions = st.lists(st.floats(min_value=0.05, max_value=1.0), min_size=1, max_size=4).filter(lambda f: sum(f) <= 1.0)


@given(count=st.integers(0, 200), fractions=fractions, seed=st.integers(0, 2**31),
       strata=st.one_of(st.none(), st.integers(1, 4)))
def test_assignment_is_a_deterministic_partition_sized_by_fraction(count, fractions, seed, strata):
    parts = [Part(f"p{i}", f) for i, f in enumerate(fractions)]
    labels = {i: i % strata for i in range(count)} if strata else None
    chosen = assign(list(range(count)), parts, seed=seed, strata=labels)
    assert chosen == assign(list(range(count)), parts, seed=seed, strata=labels)
    flat = [i for part in chosen for i in part]
    assert len(flat) == len(set(flat)) and set(flat) <= set(range(count))
    groups = strata or 1
    for part, members in zip(parts, chosen):
        assert members == sorted(members)
        assert abs(len(members) - part.fraction * count) <= groups
    if abs(sum(fractions) - 1.0) < 1e-9:
        assert len(flat) == count
