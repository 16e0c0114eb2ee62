import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.errors import NotFoundError, UsageError
from flywheel.store.refs import Reference, count_back, looks_like_id_prefix, parse_reference, sequence_number, validate_name, validate_tag

names = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,40}", fullmatch=True)


@given(name=names, selector=st.one_of(st.none(), names.filter(lambda selector: selector != "latest")),
       back=st.integers(min_value=0, max_value=10**6))
def test_parse_roundtrips_every_valid_reference(name, selector, back):
    ref = Reference(name, selector, back)
    assert parse_reference(str(ref)) == ref
    assert parse_reference(str(ref.base)) == Reference(name, selector)


def test_a_tilde_counts_versions_back_as_git_does():
    assert parse_reference("D_uni~") == parse_reference("D_uni~1") == Reference("D_uni", None, 1)
    assert parse_reference("D_uni@latest~2") == Reference("D_uni", None, 2)
    assert parse_reference("D_uni@best~0") == Reference("D_uni", "best")


@given(sequences=st.sets(st.integers(min_value=1, max_value=40), min_size=1, max_size=12), data=st.data())
def test_counting_back_skips_the_numbers_that_were_removed(sequences, data):
    ordered = sorted(sequences)
    position = data.draw(st.integers(min_value=0, max_value=len(ordered) - 1))
    back = data.draw(st.integers(min_value=0, max_value=len(ordered)))
    ref = Reference("D", f"v{ordered[position]}", back)
    if back > position:
        with pytest.raises(NotFoundError, match=rf"^D@v{ordered[position]}~{back}: D has {position} versions? before "
                                                rf"v{ordered[position]}; see `log D`$"):
            count_back(ref, ordered[position], list(sequences), listing="log D")
    else:
        assert count_back(ref, ordered[position], list(sequences), listing="log D") == ordered[position - back]


def test_latest_names_the_newest_version_and_cannot_be_a_tag():
    assert parse_reference("D_uni@latest") == parse_reference("D_uni") == Reference("D_uni", None)
    with pytest.raises(UsageError, match="NAME@latest always means the newest version; choose another tag"):
        validate_tag("latest")  # a tag of that name pointed at an old version while the messages said "latest is v5"


@given(text=st.text(min_size=1, max_size=30).filter(lambda t: "@" not in t))
def test_names_with_unsafe_characters_are_refused(text):
    unsafe = any(c in text for c in "/\\ \n\t:*?") or text.startswith((".", "-", "_"))
    if unsafe:
        with pytest.raises(UsageError):
            validate_name(text)


@pytest.mark.parametrize("bad", ["", "../x", "/abs/path", "a/b", "..", ".flywheel", "-rf", "x y", "D@", "@v1", "a@b@c",
                                 "D~~", "D~x", "D~-1", "D~1~1", "~1", "D@~1", "D~1@v2"])
def test_bad_references_are_refused_with_a_clear_message(bad):
    with pytest.raises(UsageError) as caught:
        parse_reference(bad)
    assert "\n" not in str(caught.value)


def test_sequence_selectors_and_id_prefixes():
    assert sequence_number("v12") == 12
    assert sequence_number("v1x") is None
    assert looks_like_id_prefix("3fa9")
    assert not looks_like_id_prefix("3fa")
    assert not looks_like_id_prefix("best")


@given(n=st.integers(min_value=0, max_value=10**6))
def test_version_numbers_cannot_be_tags(n):
    with pytest.raises(UsageError):
        validate_tag(f"v{n}")


def test_overlong_names_are_refused():
    with pytest.raises(UsageError):
        validate_name("a" * 101)
