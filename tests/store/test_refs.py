import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.errors import UsageError
from flywheel.store.refs import Reference, looks_like_id_prefix, parse_reference, sequence_number, validate_name, validate_tag

names = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,40}", fullmatch=True)


@given(name=names, selector=st.one_of(st.none(), names.filter(lambda selector: selector != "latest")))
def test_parse_roundtrips_every_valid_reference(name, selector):
    ref = Reference(name, selector)
    assert parse_reference(str(ref)) == ref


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


@pytest.mark.parametrize("bad", ["", "../x", "/abs/path", "a/b", "..", ".flywheel", "-rf", "x y", "D@", "@v1", "a@b@c"])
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
